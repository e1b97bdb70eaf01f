import os
import re

import numpy as np
import pandas as pd
import pytest

from manipforce_lite.config import data_dir
from manipforce_lite.cli import main
from manipforce_lite.gravity import ToolParams
from manipforce_lite.processing import TRAINING_SCHEMA
from manipforce_lite.recording import Episode, RecordingStore, Stream

TOOL = ToolParams(0.7, np.array([0.01, 0.01, 0.03]), np.array([0.8, -0.6, 1.1]), np.array([0.16, -0.12, 0.04]))


def _training_store(path, n_episodes=3, px=96, meta=None):
    rng = np.random.default_rng(0)
    store = RecordingStore.create(path, TRAINING_SCHEMA, name="training")
    for e in range(n_episodes):
        t_img = np.arange(0.02, 0.8, 1 / 30)
        t_ft = np.arange(0.0, 0.8, 1 / 200)
        n = len(t_img)
        action = np.concatenate([rng.normal(size=(n - 1, 3)) * 0.001, np.tile([1.0, 0, 0, 0, 1, 0], (n - 1, 1)),
                                 np.full((n - 1, 1), 0.04)], axis=1)
        streams = {"tcp_pose": Stream(t_img, np.tile([0, 0, 0, 1.0, 0, 0, 0], (n, 1))),
                   "action": Stream(t_img[:-1], action), "target_action": Stream(t_img[:-1], action * 1.5),
                   "target_tcp_pose": Stream(t_img, np.tile([0, 0, -0.001, 1.0, 0, 0, 0], (n, 1))),  # 1 mm ahead
                   "ft": Stream(t_ft, rng.normal(size=(len(t_ft), 6))),
                   "cam_wide": Stream(t_img, rng.integers(0, 255, (n, px, px, 3), dtype=np.uint8)),
                   "cam_close": Stream(t_img, rng.integers(0, 255, (n, px, px, 3), dtype=np.uint8))}
        store.append(Episode(streams, {"seed": e, "tool": TOOL.to_dict(), **(meta or {})}))
    return store


def test_train_then_evaluate_from_the_command_line(tmp_path, capsys):
    _training_store(tmp_path / "train.zarr")
    assert main(["train", "--data", str(tmp_path / "train.zarr"), "--out", str(tmp_path / "run"), "--steps", "3",
                 "--batch", "8", "--variant", "rgb_only"]) == 0
    assert (tmp_path / "run" / "policy" / "config.json").exists()
    assert '"use_ft": false' in (tmp_path / "run" / "policy" / "config.json").read_text()
    assert '"image_px": 96' in (tmp_path / "run" / "policy" / "config.json").read_text()  # the store's images
    assert main(["evaluate", "--policy", str(tmp_path / "run" / "policy"), "--trials", "1", "--tool-from",
                 str(tmp_path / "train.zarr"), "--out", str(tmp_path / "trials.csv"), "--max-duration", "0.3"]) == 0
    trials = pd.read_csv(tmp_path / "trials.csv")
    assert len(trials) == 1
    assert trials["seed"][0] == 50_000
    assert not trials["success"][0]  # a development seed
    assert "gear_assembly: 0/1" in capsys.readouterr().out


def test_train_on_a_frozen_encoder_with_a_longer_ft_window_and_a_lighter_head(tmp_path):
    import json

    _training_store(tmp_path / "train.zarr", px=32)
    assert main(["train", "--data", str(tmp_path / "train.zarr"), "--out", str(tmp_path / "rgb"), "--steps", "2",
                 "--batch", "8", "--variant", "rgb_only"]) == 0
    assert main(["train", "--data", str(tmp_path / "train.zarr"), "--out", str(tmp_path / "fmt"), "--steps", "2",
                 "--batch", "8", "--image-encoder-from", str(tmp_path / "rgb" / "policy"), "--ft-window-s", "0.1",
                 "--dropout", "0", "--decoder-layers", "2", "--ft-decimate"]) == 0
    import torch

    assert json.loads(torch.load(tmp_path / "fmt" / "last.pt", weights_only=True)["train_spec"])["checkpoint_every"] == 100
    config = json.loads((tmp_path / "fmt" / "policy" / "config.json").read_text())
    assert config["freeze_backbone"]
    assert config["ft_window_s"] == 0.1
    assert config["use_ft"]
    assert config["dropout"] == 0.0
    assert config["decoder_layers"] == 2
    assert config["ft_antialias"] is False
    rgb = json.loads((tmp_path / "rgb" / "policy" / "config.json").read_text())
    assert rgb["dropout"] == 0.1
    assert rgb["decoder_layers"] == 4  # the preset's, when not asked


def test_blind_search_and_the_baselines_from_the_command_line(tmp_path, capsys):
    _training_store(tmp_path / "train.zarr", n_episodes=1)
    assert main(["search-blind", "--out", str(tmp_path / "blind.json"), "--tool-from", str(tmp_path / "train.zarr"),
                 "--points", "2", "--first-seeds", "1", "--keep", "1", "--seeds", "1", "--max-duration", "1.0",
                 "--prefixes", "1"]) == 0
    out = capsys.readouterr().out
    assert "best of 2 scripts" in out
    assert (tmp_path / "blind.csv").exists()
    assert "best found by search size: 1 points 0/1, 2 points 0/1" in out
    report = ["evaluate", "--blind", str(tmp_path / "blind.json"), "--trials", "1", "--tool-from",
              str(tmp_path / "train.zarr"), "--out", str(tmp_path / "blind_trials.csv"), "--max-duration", "1.0",
              "--seeds", "report"]
    assert main(report) == 2  # report seeds only under a committed protocol
    assert "--seeds report runs only under a committed protocol" in capsys.readouterr().err
    assert main(report + ["--protocol", str(data_dir() / "results" / "quick" / "protocol.json")]) == 0
    assert pd.read_csv(tmp_path / "blind_trials.csv")["seed"][0] == 902_000  # quick's own block
    assert main(["evaluate", "--expert", "--trials", "1", "--tool-from", str(tmp_path / "train.zarr"),
                 "--out", str(tmp_path / "expert.csv")]) == 0
    assert bool(pd.read_csv(tmp_path / "expert.csv")["success"][0])


def test_collect_then_process_another_task(tmp_path, capsys):
    raw, train = tmp_path / "plug_demos.zarr", tmp_path / "plug_train.zarr"
    assert main(["collect", "--task", "lan_plug_insertion", "--episodes", "1", "--out", str(raw), "--wrist-px", "16"]) == 0
    assert "1 demonstrations (1 successful)" in capsys.readouterr().out
    assert main(["process", "--raw", str(raw), "--out", str(train)]) == 0
    assert "1 training episodes" in capsys.readouterr().out
    store = RecordingStore.open(train)
    assert len(store) == 1
    assert store.meta(0)["task"] == "lan_plug_insertion"
    assert "tool" in store.meta(0)
    assert store.stream(0, "cam_wide").data.shape[1:] == (16, 16, 3)


def test_grid_status_lists_the_cells_and_runs_nothing(tmp_path, capsys):
    assert main(["grid", "--profile", "smoke", "--root", str(tmp_path), "--results", "none", "--status"]) == 0
    out = capsys.readouterr().out
    assert "      gear_assembly/demos\n" in out
    assert "      gear_assembly/trials/fmt_seed0\n" in out
    assert "0 of 21 cells done; about" in out
    assert "by task: gear_assembly 0/21\n" in out
    assert "estimated then / recorded" not in out  # none has run: then and now are the same estimate
    then, now = re.search(r"the whole grid: ([\d.]+) h at the prior's rates alone .*, ([\d.]+) h now", out).groups()
    assert then == now
    assert not any(tmp_path.iterdir())  # nothing recorded, trained or written


def test_grid_status_on_a_fresh_root_counts_what_it_rebuilds(tmp_path, capsys, monkeypatch):
    from test_grid import TINY, _fake_run, registered

    from manipforce_lite.grid import Grid

    monkeypatch.setattr(Grid, "_run_cell", _fake_run([]))
    grid = registered(Grid(TINY, tmp_path / "runs", results_dir=tmp_path / "results"))
    grid.run(log=lambda line: None)
    fresh = ["--root", str(tmp_path / "fresh"), "--results", str(grid.results_dir), "--status"]
    assert main(["grid", *fresh]) == 0
    out = capsys.readouterr().out
    assert "about 0.0 h of work left\n" in out  # every cell done: nothing to rebuild for
    Grid(TINY, tmp_path / "fresh", results_dir=grid.results_dir).forget(["gear_assembly/trials/fmt_seed0"])
    assert main(["grid", *fresh]) == 0
    out = capsys.readouterr().out
    # FMT's trials read its policy, which reads the encoder and the demonstrations: three rebuilt.
    assert re.search(r"h of work left, of which [\d.]+ h rebuild 3 done cells' demonstrations or policies", out)


def test_grid_tables_prints_the_shipped_summaries_as_markdown(tmp_path, capsys, monkeypatch):
    from test_grid import TINY, _fake_run, registered

    from manipforce_lite.grid import Grid

    monkeypatch.setattr(Grid, "_run_cell", _fake_run([]))
    grid = registered(Grid(TINY, tmp_path / "runs", results_dir=tmp_path / "results"))
    grid.run(log=lambda line: None)
    # The results' own grid (from their protocol) without --profile; nothing runs.
    assert main(["grid", "--root", str(tmp_path / "own"), "--results", str(grid.results_dir), "--tables"]) == 0
    out = capsys.readouterr().out
    assert f"| gear_assembly | 0/{TINY.n_trials} (" in out
    assert "cells ran at 1 commits: " in out
    assert not (tmp_path / "own").exists()
    # A profile whose spec is not the results' is refused, naming the file, without a traceback.
    assert main(["grid", "--profile", "smoke", "--root", str(tmp_path / "own"), "--results", str(grid.results_dir),
                 "--tables"]) == 2
    assert "results/manifest.json: the manifest of another grid" in capsys.readouterr().err


def test_grid_refuses_a_device_it_lacks_and_a_budget_on_a_cluster(tmp_path):
    root = ["--profile", "smoke", "--root", str(tmp_path / "runs"), "--results", "none"]
    with pytest.raises(SystemExit, match="device 'cuda:3': torch sees"):
        main(["grid", *root, "--device", "cuda:3"])
    for extra in (["--hours", "1"], ["--workers", "2"]):
        with pytest.raises(SystemExit, match="--hours and --workers are a local run's"):
            main(["grid", *root, "--executor", "ray", *extra])
    assert not (tmp_path / "runs").exists()


def test_grid_train_cpus_sets_what_a_training_takes_among_the_workers(tmp_path, monkeypatch):
    from manipforce_lite import cli

    grids = []
    monkeypatch.setattr(cli, "_run_grid", lambda grid, args: grids.append(grid))
    root = ["--profile", "smoke", "--root", str(tmp_path / "runs"), "--results", "none"]
    assert main(["grid", *root, "--workers", "2", "--train-cpus", "1"]) == 0
    assert main(["grid", *root]) == 0
    assert (grids[0].workers, grids[0].resources.train, grids[0].resources.encoder) == (2, 1, 2)
    assert "--train-cpus=1" in grids[0].about["command"]
    assert (grids[1].workers, grids[1].resources) == (1, None)


def test_grid_summarize_needs_a_results_folder_and_runs_nothing(tmp_path):
    with pytest.raises(SystemExit, match="--summarize needs a results folder"):
        main(["grid", "--profile", "smoke", "--root", str(tmp_path / "runs"), "--results", "none", "--summarize"])
    assert not (tmp_path / "runs").exists()


def test_grid_register_writes_the_protocol_once(tmp_path, capsys):
    from manipforce_lite.protocol import Protocol

    assert main(["grid", "--profile", "smoke", "--results", str(tmp_path), "--register"]) == 0
    protocol = Protocol.load(tmp_path / "protocol.json")
    assert protocol.registered == "before"
    assert protocol.spec().report_start == 903_000
    assert {"task": "gear_assembly", "method": "no_embeddings", "against": "fmt"} in protocol.contrasts
    (tmp_path / "gear_assembly" / "done").mkdir(parents=True)
    (tmp_path / "gear_assembly" / "done" / "trials_expert.json").write_text("{}")
    with pytest.raises(SystemExit, match="holds report trials already"):
        main(["grid", "--profile", "smoke", "--results", str(tmp_path), "--register"])


def test_an_output_on_a_filesystem_that_refuses_writes_is_refused_before_any_trial(tmp_path, capsys, monkeypatch):
    import errno
    import tempfile

    def read_only(*args, **kwargs):  # what a read-only mount answers, whatever the permission bits say
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(tempfile, "TemporaryFile", read_only)
    with pytest.raises(SystemExit):
        main(["evaluate", "--expert", "--tool-from", str(tmp_path / "t.zarr"), "--out", str(tmp_path / "out" / "e.csv")])
    assert f"cannot write {tmp_path}/out/e.csv: {tmp_path}: Read-only file system" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, message", [
    (["collect", "--episodes", "0", "--out", "{tmp}/s.zarr"], "argument --episodes: must be at least 1, got 0"),
    (["collect", "--episodes", "2", "--task", "gear", "--out", "{tmp}/s.zarr"], "argument --task: invalid choice: 'gear'"),
    (["collect", "--episodes", "2", "--wrist-px", "0", "--out", "{tmp}/s.zarr"], "argument --wrist-px: must be at least 16"),
    (["evaluate", "--expert", "--trials", "0", "--tool-from", "{tmp}/t.zarr", "--out", "{tmp}/e.csv"],
     "argument --trials: must be at least 1, got 0"),
    (["evaluate", "--expert", "--max-duration", "0", "--tool-from", "{tmp}/t.zarr", "--out", "{tmp}/e.csv"],
     "argument --max-duration: must be positive, got 0"),
    (["evaluate", "--expert", "--tool-from", "{tmp}/t.zarr", "--out", "{tmp}"], "is a folder, not a file"),
    (["evaluate", "--expert", "--tool-from", "{tmp}/t.zarr", "--out", "{tmp}/notes.txt/sub/e.csv"],
     "notes.txt is not a writable folder"),
    (["train", "--data", "{tmp}/t.zarr", "--out", "{tmp}/run", "--steps", "10", "--val-fraction", "1"],
     "argument --val-fraction: must be in [0, 1), got 1"),
    (["train", "--data", "{tmp}/t.zarr", "--out", "{tmp}/run", "--steps", "10", "--checkpoint-every", "0"],
     "argument --checkpoint-every: must be at least 1, got 0"),
    (["search-blind", "--out", "{tmp}/b.json", "--tool-from", "{tmp}/t.zarr", "--points", "0"],
     "argument --points: must be at least 1, got 0"),
    (["train", "--data", "{tmp}/t.zarr", "--out", "{tmp}/run", "--steps", "10", "--device", "tpu"],
     "argument --device: device 'tpu': choose cpu, cuda, cuda:<n> or auto"),
    (["evaluate", "--expert", "--tool-from", "{tmp}/t.zarr", "--out", "{tmp}/e.csv", "--device", "cuda:7"],
     "argument --device: device 'cuda:7': torch sees"),
])
def test_bad_arguments_are_refused_before_any_work(tmp_path, capsys, argv, message):
    (tmp_path / "notes.txt").write_text("a file where a folder would be")
    with pytest.raises(SystemExit) as exit_info:
        main([a.replace("{tmp}", str(tmp_path)) for a in argv])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]  # nothing created


def test_study_runs_a_grids_policy_under_each_executor_and_prints_the_table(tmp_path, capsys):
    import torch

    from manipforce_lite.model import FMTConfig, FMTPolicy, save_policy
    from manipforce_lite.windowing import Normalizer

    root, out = tmp_path / "grid", tmp_path / "study"
    _training_store(root / "gear_assembly" / "train.zarr", n_episodes=1, px=32)
    torch.manual_seed(0)
    offset, scale = np.r_[np.zeros(9), 0.05], np.r_[np.full(9, 0.001), 0.01]  # widths 40-60 mm
    policy = FMTPolicy(FMTConfig(image_px=32, lite_grid=2, d_model=32, n_heads=2, decoder_layers=1, decoder_heads=2,
                                 num_inference_steps=2), Normalizer(offset, scale, np.zeros(6), np.ones(6)))
    save_policy(policy, root / "gear_assembly" / "fmt_seed0" / "policy")
    argv = ["study", "--profile", "smoke", "--root", str(root), "--out", str(out), "--tasks", "gear_assembly",
            "--methods", "fmt_seed0", "--executors", "replan_8,vote", "--seeds", "1"]
    assert main(argv) == 0
    printed = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in printed[:2]] == ["gear_assembly fmt_seed0 replan_8", "gear_assembly fmt_seed0 vote"]
    lines = printed[2:]
    assert lines[0].split()[:5] == ["task", "method", "executor", "successes", "trials"]
    assert [line.split()[2] for line in lines[1:]] == ["replan_8", "vote"]
    assert sorted(p.name for p in (out / "gear_assembly" / "fmt_seed0").iterdir()) == \
        ["replan_8.csv", "replan_8.json", "vote.csv", "vote.json"]
    assert main(argv + ["--table", "--markdown"]) == 0
    assert capsys.readouterr().out.splitlines()[2].startswith("| gear_assembly | replan_8 | 0/1 |")
    assert main(argv[:-6] + ["--tasks", "open_lid", "--table"]) == 0  # --tasks keeps a table's rows to those tasks
    assert "nothing has run" in capsys.readouterr().out
    # The blind script beside the policy on the same seeds: the grid's blind.json, one trial at a time.
    import dataclasses
    import json

    from manipforce_lite.sim.tasks import get_task

    (root / "gear_assembly" / "blind.json").write_text(json.dumps(dataclasses.asdict(get_task("gear_assembly").blind_family())))
    assert main(argv[:-6] + ["--methods", "fmt_seed0,blind", "--executors", "replan_8", "--seeds", "1"]) == 0
    printed = capsys.readouterr().out
    assert "gear_assembly blind replan_8: 0/1" in printed
    assert json.loads((out / "gear_assembly" / "blind" / "replan_8.json").read_text())["n_envs"] == 1
    assert main(["study", "--out", str(tmp_path / "empty"), "--table"]) == 0
    assert "nothing has run" in capsys.readouterr().out
