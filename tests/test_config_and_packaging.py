import dataclasses
import json
import os
import re
import signal
import socket
import subprocess
import time
import tomllib
import urllib.request
from pathlib import Path

import pytest
import yaml

from manipforce_lite.config import PROFILES, get_profile, repo_root, runs_dir


def test_profiles_grow_from_smoke_to_full():
    assert list(PROFILES) == ["smoke", "quick", "class", "full"]
    sizes = [PROFILES[name].gravity for name in ("smoke", "quick", "full")]
    assert sizes[0].n_calibration_poses <= sizes[1].n_calibration_poses <= sizes[2].n_calibration_poses
    assert sizes[0].hold_s <= sizes[1].hold_s <= sizes[2].hold_s


def test_the_class_profile_trains_what_quick_trains_and_reports_on_its_own_seeds():
    from manipforce_lite.grid import Grid, GridSpec

    quick, lab = (PROFILES[name] for name in ("quick", "class"))
    assert (lab.gravity, lab.tracking, lab.demos, lab.training, lab.recipe) == \
        (quick.gravity, quick.tracking, quick.demos, quick.training, quick.recipe)
    grids = [Grid(GridSpec.from_profile(p), "/nonexistent") for p in (quick, lab)]
    trained = [[(c.name, g.settings(c)) for c in g.cells() if c.kind in ("demos", "encoder", "train")] for g in grids]
    assert trained[0] == trained[1] and len(trained[0]) == 10  # the pack of quick's cells is the class's
    assert lab.evaluation.report_start != quick.evaluation.report_start
    assert lab.evaluation.n_blind_points < quick.evaluation.n_blind_points  # chapter 08 alone fits a class


def test_the_full_blind_search_is_the_issues_size_and_measures_its_growth():
    from manipforce_lite.config import EvalSizes
    from manipforce_lite.grid import GridSpec

    blind = GridSpec.from_profile(PROFILES["full"]).blind
    assert (blind.n_points, blind.n_seeds, blind.prefixes) == (1024, 32, (128, 256, 512))
    assert GridSpec.from_profile(PROFILES["quick"]).blind.prefixes == ()
    for prefixes in ((8,), (128,)):  # fewer points than are kept; the whole search itself
        with pytest.raises(ValueError, match="invalid evaluation sizes"):
            EvalSizes(n_trials=1, n_diagnostic_trials=1, max_duration_s=1.0, n_blind_points=128,
                      n_blind_prefixes=prefixes)


def test_get_profile_and_seed_override():
    assert get_profile("quick", seed=5).seed == 5
    assert get_profile("quick").seed == PROFILES["quick"].seed
    with pytest.raises(ValueError, match="unknown profile 'fast'"):
        get_profile("fast")


def test_runs_dir_can_be_redirected(monkeypatch, tmp_path):
    assert runs_dir("smoke") == repo_root() / "runs" / "smoke"
    monkeypatch.setenv("MANIPFORCE_RUNS_DIR", str(tmp_path))
    assert runs_dir(PROFILES["full"]) == tmp_path / "full"
    # The main task's chapters write into the profile's folder, every other task into its own.
    assert runs_dir("quick", "gear_assembly") == tmp_path / "quick"
    assert runs_dir("quick", "lan_plug_insertion") == tmp_path / "quick" / "lan_plug_insertion"


def _name(requirement: str) -> str:
    return re.split(r"[<>=!~\[ ;]", requirement, maxsplit=1)[0].lower()


def test_environment_yml_mirrors_pyproject():
    project = tomllib.loads((repo_root() / "pyproject.toml").read_text())["project"]
    wanted = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        wanted += extra
    env = yaml.safe_load((repo_root() / "environment.yml").read_text())
    pip_list = next(d["pip"] for d in env["dependencies"] if isinstance(d, dict))
    assert sorted(pip_list) == sorted(set(wanted))  # an extra may repeat another's (test holds lerobot's)


def test_pins_and_forbidden_packages():
    deps = tomllib.loads((repo_root() / "pyproject.toml").read_text())["project"]["dependencies"]
    assert "torch==2.13.0" in deps
    assert "mujoco==4.0.1" in deps
    assert any(d.startswith("opencv-python-headless>=5.1,<5.2") for d in deps)
    assert not {"timm", "torchvision"} & {_name(d) for d in deps}
    makefile = (repo_root() / "Makefile").read_text()
    assert makefile.index("torch==2.13.0") < makefile.index('-e ".[test]"')  # torch first


def test_seed_ranges_are_disjoint_and_bounded():
    from manipforce_lite.config import DEMO_SEEDS, DEVELOPMENT_SEEDS, PROFILES, REPORT_SEEDS, RETIRED_SEEDS, SEED_RANGES

    blocks = sorted(SEED_RANGES + RETIRED_SEEDS, key=lambda r: r.start)
    for first, second in zip(blocks, blocks[1:]):
        assert first.start + first.size <= second.start, (first, second)
    assert REPORT_SEEDS.seeds(3) == [901_000, 901_001, 901_002]
    assert DEVELOPMENT_SEEDS.seeds(2, offset=10) == [50_010, 50_011]
    assert 901_005 in REPORT_SEEDS
    assert 901_005 not in DEVELOPMENT_SEEDS
    # The seeds looked at before a design was final are retired: in no block a grid may report on.
    for seed in (100_000, 900_000, 900_019):
        assert all(seed not in block for block in SEED_RANGES)
        assert any(seed in block for block in RETIRED_SEEDS)
    # Each profile reports on seeds of its own.
    reports = [set(range(p.evaluation.report_start, p.evaluation.report_start + p.evaluation.n_trials))
               for p in PROFILES.values()]
    assert all(not a & b for k, a in enumerate(reports) for b in reports[k + 1:])
    with pytest.raises(ValueError, match="must lie in"):
        dataclasses.replace(PROFILES["quick"].evaluation, report_start=900_000)
    with pytest.raises(ValueError, match="demonstration seeds hold 50000 seeds"):
        DEMO_SEEDS.seeds(10, offset=49_995)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_make_lab_serves_the_notebooks_with_the_kits_environment_as_kernel():
    """`make lab`, headless: the server answers at /lab, and its default kernel runs the kit's venv."""
    port = _free_port()
    args = f"--no-browser --port={port} --ServerApp.token= --ServerApp.password= --ServerApp.ip=127.0.0.1"
    server = subprocess.Popen(["make", "--no-print-directory", "lab", f"LAB_ARGS={args}"], cwd=repo_root(),
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline, status = time.monotonic() + 90, None
        while time.monotonic() < deadline and server.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/lab", timeout=2) as response:
                    status = response.status
                    break
            except OSError:
                time.sleep(0.5)
        assert status == 200, server.stderr.read().decode()[-2000:] if server.poll() is not None else "no answer"
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/kernelspecs", timeout=5) as response:
            specs = json.load(response)
        default = specs["kernelspecs"][specs["default"]]["spec"]
        # The native kernel ("python": the server's own interpreter), and the server is the venv's.
        assert default["argv"][0] == "python"
        assert default["language"] == "python"
        children = Path(f"/proc/{server.pid}/task/{server.pid}/children").read_text().split()
        commands = [Path(f"/proc/{c}/cmdline").read_bytes().replace(b"\0", b" ").decode() for c in children]
        assert any(str(repo_root() / ".venv" / "bin" / "jupyter") in c or ".venv/bin/jupyter" in c for c in commands), commands
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
