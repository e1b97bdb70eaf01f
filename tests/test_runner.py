import json

import pytest

from manipforce_lite.evaluate import wilson_interval
from manipforce_lite.runner import grid_tables, notebook_grid, notebook_paths, results_table, run_notebook


def _summary(k, n, force, lenient=None):
    low, high = wilson_interval(k, n)
    return {"trials": n, "successes": k, "success_rate": k / n, "ci95_low": low, "ci95_high": high,
            "lenient_rate": (lenient if lenient is not None else k) / n, "mean_force_n": force, "peak_force_n": 3 * force}


def test_results_table_reads_notebook_08(tmp_path):
    assert results_table(tmp_path) == ""  # notebook 08 has not run
    results = {"profile": "quick", "seed": 0, "task": "gear_assembly", "report_seeds": [900_000, 900_019],
               "paper_table_1": {"fmt": 0.95, "rgb_only": 0.35},
               "table_1": {"blind script": _summary(1, 20, 4.0), "RGB-only": _summary(4, 20, 1.5, lenient=9),
                           "FMT": _summary(15, 20, 3.2)},
               "table_1_contrasts": {"blind script": {"p_value": 0.0001}, "RGB-only": {"p_value": 0.0023}},
               "ablations": {"F/T 30 Hz": _summary(5, 10, 2.0)}, "ablation_contrasts": {"F/T 30 Hz": {"p_value": 0.5}},
               "diagnostics": {"zeroed": _summary(1, 20, 6.0)}, "diagnostic_contrasts": {"zeroed": {"p_value": 0.001}}}
    (tmp_path / "08_mujoco_evaluation.json").write_text(json.dumps(results))
    lines = results_table(tmp_path).splitlines()
    assert "profile quick, seed 0" in lines[0]
    assert "900000-900019" in lines[0]
    fmt = next(line for line in lines if line.startswith("Table I: FMT"))
    assert fmt.split()[3:5] == ["0.75", f"{wilson_interval(15, 20)[0]:.2f}-{wilson_interval(15, 20)[1]:.2f}"]
    assert fmt.split()[-1] == "0.95"
    assert "20" in fmt.split()
    rgb = next(line for line in lines if line.startswith("Table I: RGB-only")).split()
    assert rgb[-2:] == ["0.0023", "0.35"]
    assert "0.45" in rgb  # p vs FMT, the paper; the lenient rate 9/20
    assert any(line.startswith("ablation: F/T 30 Hz") and "0.5000" in line for line in lines)
    assert any(line.startswith("FMT, F/T zeroed") for line in lines)


def test_notebook_paths_are_in_chapter_order(tmp_path):
    for name in ("02_b.ipynb", "01_a.ipynb", "notes.ipynb", "10_c.ipynb"):
        (tmp_path / name).write_text("{}")
    assert [p.name for p in notebook_paths(tmp_path)] == ["01_a.ipynb", "02_b.ipynb", "10_c.ipynb"]
    with pytest.raises(ValueError, match="unknown profile"):
        from manipforce_lite.runner import run_notebook

        run_notebook(tmp_path / "01_a.ipynb", "fast", tmp_path)


def test_task_chapters_and_their_stores(tmp_path):
    paths = notebook_paths()
    with pytest.raises(ValueError, match="takes no task"):
        run_notebook(paths[0], "smoke", tmp_path, task="lan_plug_insertion")  # 01 calibrates the rig
    # The chapters run the cells of their task in the profile's grid, where `manipforce-lite grid` runs them all.
    from manipforce_lite.config import get_profile, runs_dir

    quick = get_profile("quick")
    grid = notebook_grid(quick, None, "lan_plug_insertion")
    assert grid.root == runs_dir("quick") / "grid"
    assert grid.spec.tasks == ("lan_plug_insertion",)
    assert grid.spec.ablation_tasks == grid.spec.rate_tasks == ()  # quick runs them on gear only
    assert grid.stores("lan_plug_insertion") == (grid.root / "lan_plug_insertion" / "demos.zarr",
                                                  grid.root / "lan_plug_insertion" / "train.zarr")
    gear = notebook_grid(quick, tmp_path, "gear_assembly")
    assert gear.root == tmp_path / "grid"
    assert gear.spec.rate_tasks == ("gear_assembly",)
    # Quick's chapters run two cells at once, two heads side by side; smoke's one after another.
    assert (gear.workers, gear.resources.train, gear.resources.encoder) == (2, 1, 2)
    smoke = notebook_grid(get_profile("smoke"), tmp_path)
    assert (smoke.workers, smoke.resources.train) == (1, 2)


def test_a_profile_refuses_fewer_than_one_core():
    import dataclasses

    from manipforce_lite.config import get_profile

    for field in ("workers", "train_cpus"):
        with pytest.raises(ValueError, match="profile 'quick': workers and train_cpus must be at least 1"):
            dataclasses.replace(get_profile("quick"), **{field: 0})


def test_reproduce_runs_every_chapter_on_the_first_task_and_the_task_chapters_on_the_rest(monkeypatch, tmp_path):
    from manipforce_lite import runner
    from manipforce_lite.config import get_profile
    from manipforce_lite.sim.tasks import TASKS

    ran = []
    monkeypatch.setattr(runner, "run_notebook", lambda path, profile, out, seed=None, task=None, progress=False:
                        ran.append((path.name[:2], task)) or tmp_path / path.name)
    runner.run_all("quick", tmp_path)
    main = [(f"{k:02d}", None) for k in range(1, 9)] + [("00", None)]  # the index last, with this run's times
    assert ran == main  # quick: gear assembly only
    ran.clear()
    runner.run_all("full", tmp_path)
    others = get_profile("full").tasks[1:]
    assert set(get_profile("full").tasks) == set(TASKS)
    assert ran[:9] == main
    assert ran[9:] == [(f"{k:02d}", name) for name in others for k in range(3, 9)]
    ran.clear()
    runner.run_all("full", tmp_path, task="open_lid", only="08")
    assert ran == [("08", "open_lid")]


def test_grid_tables_are_the_own_grid_once_it_has_every_task_else_the_shipped_ones(tmp_path, monkeypatch):
    import pandas as pd

    from test_grid import _fake_run, registered

    from manipforce_lite.config import get_profile
    from manipforce_lite.grid import Grid, GridSpec

    smoke = get_profile("smoke")
    spec = GridSpec.from_profile(smoke)
    own, shipped = tmp_path / "own", tmp_path / "shipped"
    tables, source = grid_tables(smoke, own, shipped)  # nothing run, nothing shipped: the own empty grid
    assert source == f"this machine's grid ({own})"
    assert len(tables["table_i"]) == 0
    monkeypatch.setattr(Grid, "_run_cell", _fake_run([]))  # every trial fails
    registered(Grid(spec, tmp_path / "shipped_runs", results_dir=shipped)).run(log=lambda line: None)
    tables, source = grid_tables(smoke, own, shipped)
    commit = json.loads((shipped / "manifest.json").read_text())["commit"]
    assert source.startswith(f"SHIPPED results ({shipped}, commit {str(commit)[:10]}, ")
    assert tables["table_i"]["trials"].tolist() == [spec.n_trials] * 5  # expert, blind, RGB-only, FMT, RGB + pose
    grid = Grid(spec, own)
    for task in spec.tasks:  # the own grid has every task now: it replaces the shipped
        path = grid.trials_path(task, "fmt_seed0")
        path.parent.mkdir(parents=True, exist_ok=True)
        pd.DataFrame({"seed": spec.report_seeds(), "success": True, "lenient_success": True, "damage": "",
                      "mean_force_n": 0.0, "peak_force_n": 0.0, "time_to_success_s": None}).to_csv(path, index=False)
    tables, source = grid_tables(smoke, own, shipped)
    assert source.startswith("this machine's grid")
    assert tables["table_i"]["successes"].tolist() == [spec.n_trials]


def test_the_chapter_table_counts_goals_and_exercises_and_reads_run_times(tmp_path):
    from manipforce_lite.runner import chapter_table

    (tmp_path / "06_training.json").write_text('{"runtime_s": 41.5}')
    table = chapter_table(tmp_path).set_index("chapter")
    assert len(table) == 8
    assert table["learning goals"].min() >= 2
    row = table.loc[next(c for c in table.index if c.startswith("06"))]
    assert row["exercises"] == 2
    assert row["last run [s]"] == 41.5
    assert table["last run [s]"].isna().sum() == 7
