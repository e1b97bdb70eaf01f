"""Notebook hygiene, and every notebook run top to bottom by papermill in the smoke profile."""

import json
import re

import nbformat
import numpy as np
import pytest

from manipforce_lite.recording import RecordingStore
from manipforce_lite.runner import notebook_paths, run_notebook

NOTEBOOKS = notebook_paths()
CHAPTERS = {int(p.name[:2]): p for p in NOTEBOOKS}  # 0: the index


def test_there_are_notebooks():
    assert [p.name for p in NOTEBOOKS] == ["00_index.ipynb", "01_gravity_compensation.ipynb", "02_aruco_calibration.ipynb",
                                           "03_demonstrations.ipynb", "04_dataset_windowing.ipynb",
                                           "05_fmt_model.ipynb", "06_training.ipynb", "07_ablations.ipynb",
                                           "08_mujoco_evaluation.ipynb"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_hygiene(path):
    nb = nbformat.read(path, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert not any(c.outputs or c.execution_count for c in code), "commit notebooks without outputs"
    tagged = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(tagged) == 1, "exactly one cell tagged 'parameters'"
    assert "profile =" in tagged[0].source
    assert ("task =" in tagged[0].source) == (path.name >= "03_")  # chapters 03-08 run on any task
    first = nb.cells[0]
    assert first.cell_type == "markdown"
    assert "learning goals" in first.source.lower()
    assert "what to try" in nb.cells[-1].source.lower()


# The longest notebook tests first: under pytest-xdist they start at once (conftest sorts the
# notebook tests before the rest, keeping this order).
@pytest.mark.notebook
def test_chapters_03_to_08_run_on_another_task(tmp_path):
    """The task parameter: every task chapter runs on box flipping, into its own stores; its
    chapter 03 sets its slow force spectrum beside a transient task's (the LAN plug's)."""
    for path in (p for p in NOTEBOOKS if p.name >= "03_"):
        run_notebook(path, "smoke", tmp_path, task="box_flipping")
    demos = json.loads((tmp_path / "03_demonstrations.json").read_text())
    assert demos["task"] == "box_flipping"
    assert demos["event"] == "tip"
    assert demos["demonstrations_successful"] == demos["demonstrations"]
    assert demos["expert_success"]["rate"] == 1.0
    spectra = demos["force_spectra"]
    assert spectra["box_flipping"]["power_below_5hz"] > 0.9
    assert spectra["box_flipping"]["event_power_above_5hz_over_noise"] < 3.0
    assert spectra["lan_plug_insertion"]["event_power_above_5hz_over_noise"] > 30.0
    assert (tmp_path / "03_force_spectra.png").stat().st_size > 0
    store = RecordingStore.open(tmp_path / "grid" / "box_flipping" / "train.zarr")
    assert {store.meta(i)["task"] for i in range(len(store))} == {"box_flipping"}
    evaluation = json.loads((tmp_path / "08_mujoco_evaluation.json").read_text())
    assert evaluation["task"] == "box_flipping"
    assert evaluation["table_1"]["expert (privileged)"]["success_rate"] == 1.0
    # Run without the reference answers, every exercise's check refuses the empty answer.
    for path in (p for p in NOTEBOOKS if p.name >= "03_"):
        verdicts = json.loads((tmp_path / f"{path.stem}.json").read_text())["exercises"]
        assert len(verdicts) == 2, (path.name, verdicts)
        assert set(verdicts.values()) == {"not answered yet"}, (path.name, verdicts)


@pytest.mark.notebook
def test_chapters_01_and_02_refuse_the_empty_answers(tmp_path):
    """The chapters before the task ones, run without the reference answers: each of their
    exercises' checks says so (their smoke tests run the same checks with the references)."""
    for number in (1, 2):
        run_notebook(CHAPTERS[number], "smoke", tmp_path)
        verdicts = json.loads((tmp_path / f"{CHAPTERS[number].stem}.json").read_text())["exercises"]
        assert len(verdicts) == 2, (number, verdicts)
        assert set(verdicts.values()) == {"not answered yet"}, (number, verdicts)


@pytest.mark.notebook
@pytest.mark.parametrize("task", ["battery_insertion", "battery_disassembly"])
def test_demonstrations_chapter_runs_on_the_transient_tasks(tmp_path, task):
    """Chapter 03 (where the task shows: its event, its limits) on two more transient tasks: a
    moment's event (the battery's click) and a pull's with two limits (the clip's pop; the lid's
    pop is the same path, a pull with one limit). Chapters 04-08 read only the stores and are run
    on another task above."""
    run_notebook(CHAPTERS[3], "smoke", tmp_path, task=task)
    demos = json.loads((tmp_path / "03_demonstrations.json").read_text())
    assert demos["task"] == task
    assert demos["event"] in ("pop", "click")
    assert demos["demonstrations_successful"] == demos["demonstrations"]
    assert demos["expert_success"]["rate"] == 1.0
    # The pops (0.2 mm, 0.6 mm) and the click (0.05 deg) are all but invisible to the wrist cameras.
    assert max(demos["event_pixels_over_30_grey_levels"]["64_px"]["cam_close"]) < 20
    assert (tmp_path / "03_event_ft.png").stat().st_size > 0


@pytest.mark.notebook
def test_00_index_lists_every_chapter_with_its_exercises(tmp_path):
    (tmp_path / "04_dataset_windowing.json").write_text(json.dumps({"runtime_s": 12.3}))  # as if 04 had run
    out = run_notebook(CHAPTERS[0], "smoke", tmp_path)
    nb = nbformat.read(out, as_version=4)
    table = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert "8 chapters" in table
    assert "(1 of the chapters have run there)" in table
    html = "".join(o.get("data", {}).get("text/html", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert "08 · Robot execution in MuJoCo" in html
    assert "<td>12</td>" in html
    # The six-week plan assigns every exercise the reference answers hold.
    plan = next(c.source for c in nb.cells if c.cell_type == "markdown" and c.source.startswith("## A six-week plan"))
    answers = {name for path in (CHAPTERS[0].parent / "solutions").glob("ch0*.py")
               for name in re.findall(r"^def (\w+)\(", path.read_text(), re.M)}
    assert len(answers) == 16
    assert {name for name in answers if f"`{name}`" not in plan} == set()


def test_01_gravity_compensation_smoke(tmp_path):
    run_notebook(CHAPTERS[1], "smoke", tmp_path, parameters={"solutions": True})
    results = json.loads((tmp_path / "01_gravity_compensation.json").read_text())
    assert results["exercises"]["pick_three"].startswith("correct"), results["exercises"]  # the reference answer
    assert results["exercises"]["identify"].startswith("correct"), results["exercises"]
    assert results["profile"] == "smoke"
    assert results["seed"] == 0
    # Identification from the smoke profile's few short rests still meets the targets.
    assert results["mass_error_pct"] < 2.0
    assert results["com_error_mm"] < 2.0
    # The tilt test reaches the paper's raw magnitudes and compensation removes them.
    assert 6.5 < results["raw_peak_force_n"] < 9.0
    assert results["compensated_peak_force_n"] < 0.3 * results["raw_peak_force_n"]
    for name in ("01_device.png", "01_fig4_compensation.png", "01_tool.json", "01_gravity_compensation.ipynb"):
        assert (tmp_path / name).stat().st_size > 0


@pytest.mark.notebook
def test_02_aruco_calibration_smoke(tmp_path):
    run_notebook(CHAPTERS[2], "smoke", tmp_path, parameters={"solutions": True})
    results = json.loads((tmp_path / "02_aruco_calibration.json").read_text())
    assert results["exercises"]["intrinsics_from_fovy"].startswith("correct"), results["exercises"]  # the reference
    assert results["exercises"]["project"].startswith("correct"), results["exercises"]
    assert results["profile"] == "smoke"
    assert results["frames"] > 30
    # Even eight calibration views and a short path meet the targets.
    assert results["intrinsics"]["fx_error_pct"] < 0.5
    assert results["intrinsics"]["rms_px"] < 0.5
    assert results["cube_joint"]["detection rate"] > 0.7
    assert results["cube_joint"]["median [mm]"] < 1.5
    assert results["cube_joint"]["median [deg]"] < 0.3
    for name in ("02_tracking_error.png", "02_frames.html", "print/device_markers.pdf", "print/charuco_board.png"):
        assert (tmp_path / name).stat().st_size > 0


@pytest.mark.notebook
def test_03_demonstrations_smoke(tmp_path):
    run_notebook(CHAPTERS[3], "smoke", tmp_path, parameters={"solutions": True})
    results = json.loads((tmp_path / "03_demonstrations.json").read_text())
    assert results["exercises"]["noise_psd"].startswith("correct"), results["exercises"]  # the reference answer
    assert results["exercises"]["stream_clock"].startswith("correct"), results["exercises"]
    assert results["profile"] == "smoke"
    assert results["demonstrations"] == 2
    assert results["demonstrations_successful"] == 2
    assert results["expert_success"]["rate"] == 1.0
    assert results["expert_success"]["damage"] == {}
    assert results["expert_success"]["seeds"][0] == 50_000
    # What the wrist cameras see of the 4 mm drop: a few pixels at the profile's 64 px, more at 256.
    assert results["task"] == "gear_assembly"
    assert results["event"] == "drop"
    drop = results["event_pixels_over_30_grey_levels"]
    assert max(drop["64_px"]["cam_close"]) < 50 < min(drop["256_px"]["cam_close"])
    assert results["integration_error"] < 1e-9
    assert results["free_space_ft_peak_n"] < 1.0
    assert results["tcp_error_mm"]["truth_tracker_median"] < 1.0
    assert results["tcp_error_mm"]["rendered_tracker_median"] < 1.5
    # Box flipping's force signature is slow, the gear's is not: nothing above 5 Hz but the sensor's
    # noise within 0.25 s of the box's tip, hundreds of times the noise at the gear's drop.
    spectra = results["force_spectra"]
    assert set(spectra) == {"box_flipping", "gear_assembly"}
    assert spectra["box_flipping"]["power_below_5hz"] > 0.9
    assert spectra["box_flipping"]["event_power_above_5hz_over_noise"] < 3.0
    assert spectra["gear_assembly"]["event_power_above_5hz_over_noise"] > 30.0
    assert abs(results["tool_mass_kg"] - 0.7) / 0.7 < 0.02
    for name in ("03_streams.png", "03_demo.gif", "03_actions.png", "03_event_ft.png"):
        assert (tmp_path / name).stat().st_size > 0
    store = RecordingStore.open(tmp_path / "grid" / "gear_assembly" / "demos.zarr")  # the experiment grid's demos cell
    assert store.validate() == []
    assert [store.meta(i)["kind"] for i in range(len(store))][0] == "calibration"


@pytest.mark.notebook
def test_04_dataset_windowing_smoke(tmp_path):
    run_notebook(CHAPTERS[4], "smoke", tmp_path, parameters={"solutions": True})  # standalone: records its own demos
    results = json.loads((tmp_path / "04_dataset_windowing.json").read_text())
    assert results["exercises"]["boxcar_height"].startswith("correct"), results["exercises"]  # the reference answer
    assert results["exercises"]["window_by_time"].startswith("correct"), results["exercises"]
    assert results["t_ft_per_rate"] == {"30": 2, "60": 3, "120": 5, "200": 8}
    assert results["train_episodes"] >= 1
    assert results["train_windows"] > 50
    assert results["index_shortcut_future_fraction"] > 0  # the shortcut's bug is real on this data
    spike = results["spike_seen_n"]
    assert spike["200 Hz"] > 9
    assert spike["30 Hz anti-aliased"] > 2
    assert results["batch_shapes"]["ft"] == [16, 8, 6]
    assert results["batch_shapes"]["action"] == [16, 8, 10]
    assert (tmp_path / "04_normalizer.json").stat().st_size > 0


@pytest.mark.notebook
def test_05_fmt_model_smoke(tmp_path):
    run_notebook(CHAPTERS[5], "smoke", tmp_path, parameters={"solutions": True})
    results = json.loads((tmp_path / "05_fmt_model.json").read_text())
    assert results["exercises"]["n_tokens"].startswith("correct"), results["exercises"]  # the reference answer
    assert results["exercises"]["ddim_step"].startswith("correct"), results["exercises"]
    from manipforce_lite.config import get_profile

    side = get_profile("smoke").demos.wrist_px // 16  # the model notebook 06 trains: one token per 16 px
    assert results["lite_observation_tokens"] == 2 * 2 * side ** 2 + 8
    assert results["paper_observation_tokens"] == 1032
    variants = results["variants"]
    assert variants["RGB-only"]["F/T tokens"] == 0
    assert variants["F/T at 30 Hz"]["F/T tokens"] == 2
    assert not variants["no cross-attention"]["image tokens change with F/T"]
    assert variants["FMT"]["image tokens change with F/T"]
    assert 85 < results["parameters_m"]["paper"]["image_encoder (frozen)"] < 88
    assert np.isfinite(results["loss_random_weights"])


@pytest.fixture(scope="module")
def chapters_dir(tmp_path_factory):
    """One folder for chapters 06-08, run in order as `make reproduce` does (each also runs alone)."""
    return tmp_path_factory.mktemp("chapters_06_08")


@pytest.mark.notebook
@pytest.mark.xdist_group("chapters_06_08")
def test_06_training_smoke(chapters_dir):
    run_notebook(CHAPTERS[6], "smoke", chapters_dir, parameters={"solutions": True})
    results = json.loads((chapters_dir / "06_training.json").read_text())
    assert results["exercises"]["first_step_averaging"].startswith("correct"), results["exercises"]  # the reference
    assert results["exercises"]["diffusion_loss"].startswith("correct"), results["exercises"]
    encoder = "RGB-only end to end (the encoder)"
    assert set(results["models"]) == {encoder, "FMT", "RGB-only", "RGB + tracked pose"}
    assert results["actions"] == "commanded"
    assert results["models"][encoder]["steps"] == 4  # TrainSizes.steps; the heads: head_steps
    for model in results["models"].values():
        assert model["steps"] in (2, 4)
        assert np.isfinite(model["val_loss"])
        assert model["reloaded predicts the same"]
        assert model["holds the encoder"]
        assert model["last.pt [MB]"] > 0
        assert model["policy/ [MB]"] > 0
    heads = {k: v for k, v in results["models"].items() if k != encoder}
    assert all(v["steps"] == 2 and v["trained [M]"] < v["parameters [M]"] for v in heads.values())  # the encoder is frozen
    assert results["models"]["RGB-only"]["parameters [M]"] < results["models"]["FMT"]["parameters [M]"]
    assert results["models"]["RGB-only"]["parameters [M]"] < results["models"]["RGB + tracked pose"]["parameters [M]"]
    for name in ("06_loss_curves.png", "grid/gear_assembly/fmt_seed0/policy/model.safetensors", "grid/gear_assembly/encoder/last.pt",
                 "grid/gear_assembly/rgb_proprio_seed0/policy/config.json"):
        assert (chapters_dir / name).stat().st_size > 0


@pytest.mark.notebook
@pytest.mark.xdist_group("chapters_06_08")
def test_07_ablations_smoke(chapters_dir):
    run_notebook(CHAPTERS[7], "smoke", chapters_dir, parameters={"solutions": True})
    results = json.loads((chapters_dir / "07_ablations.json").read_text())
    assert results["exercises"]["n_ft"].startswith("correct"), results["exercises"]  # the reference answer
    assert results["exercises"]["cross_attention_parameters"].startswith("correct"), results["exercises"]
    assert results["t_ft_per_rate"] == {"30 Hz": 2, "60 Hz": 3, "120 Hz": 5, "200 Hz": 8}
    assert results["in_fig_7"]
    assert results["in_fig_8"]  # smoke runs both on gear, as quick does
    variants = results["variants"]
    assert [variants[k]["T_ft"] for k in ("F/T 30 Hz", "F/T 60 Hz", "F/T 120 Hz", "FMT")] == [2, 3, 5, 8]
    assert len(variants) == 6
    assert all(v["steps"] == 2 and np.isfinite(v["validation loss"]) for v in variants.values())
    assert results["folders"]["FMT"] == "fmt_seed0"  # notebook 06's FMT is the reference
    assert (chapters_dir / "grid" / "gear_assembly" / "no_cross_attention_seed0" / "policy" / "config.json").exists()


@pytest.mark.notebook
@pytest.mark.xdist_group("chapters_06_08")
def test_08_mujoco_evaluation_smoke(chapters_dir):
    run_notebook(CHAPTERS[8], "smoke", chapters_dir, parameters={"solutions": True})
    results = json.loads((chapters_dir / "08_mujoco_evaluation.json").read_text())
    assert results["exercises"]["mcnemar_p"].startswith("correct"), results["exercises"]  # the reference answer
    assert results["exercises"]["accumulate"].startswith("correct"), results["exercises"]
    assert results["report_seeds"] == [903_000, 903_000]  # report seeds, never demonstration or development seeds
    methods = ["blind script", "RGB-only", "RGB + tracked pose", "FMT", "expert (privileged)"]
    assert list(results["table_1"]) == methods
    for label in methods:
        summary = results["table_1"][label]
        assert summary["trials"] == 1
        assert 0.0 <= summary["ci95_low"] <= summary["ci95_high"] <= 1.0
        assert summary["lenient_rate"] is not None
    assert set(results["table_1_contrasts"]) == set(methods) - {"FMT"}
    assert all(0.0 <= c["p_value"] <= 1.0 and c["pairs"] == 1 for c in results["table_1_contrasts"].values())
    trials = chapters_dir / "grid" / "gear_assembly" / "trials"  # one grid cell per method
    for name in ("fmt_seed0", "rgb_only_seed0", "rgb_proprio_seed0", "blind", "expert", "ft_30hz_seed0"):
        assert (trials / f"{name}.csv").stat().st_size > 0
    # The blind baseline: searched on development seeds, its best script kept with the search's table.
    assert results["blind_search"]["seeds"][0] >= 50_000
    assert results["blind_search"]["seeds"][1] < 100_000
    assert set(results["blind_search"]["script"]) == {"slide_mm", "slide_s", "turn_deg", "turn_rate_deg_s", "press_mm",
                                                      "hold_s"}
    assert (chapters_dir / "grid" / "gear_assembly" / "blind_search.csv").stat().st_size > 0
    assert len(results["ablations"]) == 6
    assert set(results["ablation_contrasts"]) == set(results["ablations"]) - {"FMT"}
    assert set(results["diagnostics"]) == {"measured", "zeroed", "shuffled", "other_trial"}  # RolloutSpec.ft_source
    assert set(results["diagnostic_contrasts"]) == {"zeroed", "shuffled", "other_trial"}
    assert set(results["replays"]) == {"tracked TCP", "commanded target"}
    assert all((chapters_dir / v["gif"]).stat().st_size > 0 for v in results["videos"].values())
    assert results["videos"]  # at least one rollout to watch
    # The whole grid's tables: smoke has no shipped results, so this machine's, over the task it ran.
    assert results["grid_tables_source"].startswith("this machine's grid")
    assert (chapters_dir / "08_grid.png").stat().st_size > 0
