import dataclasses
import json

import numpy as np
import pandas as pd
import pytest
import torch

from manipforce_lite.config import DEVELOPMENT_SEEDS
from manipforce_lite.gravity import ToolParams
from manipforce_lite.model import FMTConfig, FMTPolicy, save_policy
from manipforce_lite.sim.env import GripperVote
from manipforce_lite.study import EXECUTOR_OPTIONS, executor_options, executor_table, run_executor_study
from manipforce_lite.windowing import Normalizer

SEEDS = DEVELOPMENT_SEEDS.seeds(2, offset=2000)


class TrainedGrid:
    """What a study reads of a grid: its policies' folders and each task's identified tool."""

    def __init__(self, root):
        self.root = root

    def task_dir(self, task):
        return self.root / task

    def tool(self, task):
        return ToolParams(0.7, np.array([0.01, 0.01, 0.03]))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A grid whose gear FMT is a small policy of random weights."""
    grid = TrainedGrid(tmp_path_factory.mktemp("study_grid"))
    torch.manual_seed(0)
    norm = Normalizer(np.zeros(10), np.full(10, 0.001), np.zeros(6), np.ones(6))
    policy = FMTPolicy(FMTConfig(image_px=32, lite_grid=2, d_model=32, n_heads=2, decoder_layers=1,
                                 decoder_heads=2, num_inference_steps=2), norm)
    save_policy(policy, grid.task_dir("gear_assembly") / "fmt_seed0" / "policy")
    return grid


def test_executor_options_name_the_issue_executors():
    options = executor_options("open_lid", max_duration_s=3.0)
    assert tuple(options) == EXECUTOR_OPTIONS
    assert [options[f"replan_{k}"].n_action_steps for k in (8, 4, 2, 1)] == [8, 4, 2, 1]
    assert (options["ensemble"].n_action_steps, options["ensemble"].ensemble_decay) == (1, 0.01)
    assert options["official"].position_scale_z == 3.0
    assert options["official"].gripper_vote == GripperVote(window=10)
    assert options["vote"].position_scale_z == 1.0
    assert options["vote"].gripper_vote.window == 10
    assert [options[f"vote_{k}"].n_action_steps for k in (4, 2)] == [4, 2]
    assert options["vote_2"].gripper_vote == options["vote"].gripper_vote
    assert all(spec.max_duration_s == 3.0 for spec in options.values())
    assert executor_options("gear_assembly", 1.0, ["replan_3"])["replan_3"].n_action_steps == 3
    with pytest.raises(ValueError, match="unknown executor"):
        executor_options("gear_assembly", 1.0, ["fastest"])


def test_a_study_runs_each_executor_once_and_tabulates_it_against_the_baseline(trained, tmp_path):
    grid, out, lines = trained, tmp_path / "study", []
    options = executor_options("gear_assembly", 0.2, ["replan_8", "replan_2"])
    files = run_executor_study(grid, ["gear_assembly"], ["fmt_seed0"], options, SEEDS, out, log=lines.append)
    assert [f.relative_to(out).as_posix() for f in files] == ["gear_assembly/fmt_seed0/replan_8.csv",
                                                              "gear_assembly/fmt_seed0/replan_2.csv"]
    assert len(lines) == 2
    trials = pd.read_csv(files[1])
    assert list(trials["seed"]) == SEEDS
    assert (trials["policy_calls"] == 4).all()  # 7 frames (0.2 s of 33-step frames), a chunk every 2
    about = json.loads(files[1].with_suffix(".json").read_text())
    assert about["spec"]["n_action_steps"] == 2
    assert about["seeds"] == SEEDS
    # A rerun finds everything done; a changed executor reruns that one only.
    run_executor_study(grid, ["gear_assembly"], ["fmt_seed0"], options, SEEDS, out, log=lines.append)
    assert len(lines) == 2
    options["replan_2"] = dataclasses.replace(options["replan_2"], max_duration_s=0.1)
    run_executor_study(grid, ["gear_assembly"], ["fmt_seed0"], options, SEEDS, out, log=lines.append)
    assert len(lines) == 3
    assert "replan_2" in lines[-1]
    assert about["policy"] == "gear_assembly/fmt_seed0/policy"  # by where it lies in the grid, not the machine's path
    # A changed policy (its config, which holds its weights' sha256) runs again under every executor.
    config = grid.task_dir("gear_assembly") / "fmt_seed0" / "policy" / "config.json"
    config.write_text(config.read_text() + "\n")
    run_executor_study(grid, ["gear_assembly"], ["fmt_seed0"], options, SEEDS, out, log=lines.append)
    assert len(lines) == 5
    table = executor_table(out)
    assert list(table["executor"]) == ["replan_8", "replan_2"]
    base, other = table.iloc[0], table.iloc[1]
    assert pd.isna(base["p_vs_baseline"])
    assert other["p_vs_baseline"] == 1.0  # no discordant pairs: nothing succeeds
    assert other["trials"] == 2
    assert other["policy_calls_per_trial"] == 2
    assert other["wall_s_per_trial"] > 0


def test_a_study_refuses_report_seeds_and_names_an_untrained_policy(trained, tmp_path):
    options = executor_options("gear_assembly", 0.2, ["replan_8"])
    with pytest.raises(ValueError, match="development seeds only"):
        run_executor_study(trained, ["gear_assembly"], ["fmt_seed0"], options, [901_000], tmp_path)
    with pytest.raises(FileNotFoundError, match="gear_assembly/train/rgb_only_seed0"):
        run_executor_study(trained, ["gear_assembly"], ["rgb_only_seed0"], options, SEEDS, tmp_path)


def test_a_fork_shares_the_demonstrations_and_encoders_its_heads_would_retrain_on(tmp_path, monkeypatch):
    from manipforce_lite.grid import Grid, GridSpec
    from manipforce_lite.study import fork_grid
    from manipforce_lite.train import TrainSpec

    def run_cell(self, cell):  # stands in for recording and training: the files the cells leave
        folder = self.task_dir(cell.task)
        if cell.kind == "demos":
            for store in ("demos.zarr", "train.zarr"):
                (folder / store).mkdir(parents=True)
                (folder / store / "index.json").write_text(cell.name)
            (folder / "demos_sizes.json").write_text("{}")
        elif cell.kind == "encoder":
            (folder / "encoder").mkdir(parents=True)
            (folder / "encoder" / "history.json").write_text("{}")
        return "ok"

    monkeypatch.setattr(Grid, "_run_cell", run_cell)
    tiny = GridSpec(tasks=("gear_assembly",), n_training_seeds=1, n_demos=2,
                    encoder=TrainSpec(steps=2, batch_size=4), head=TrainSpec(steps=2, batch_size=4))
    base = Grid(tiny, tmp_path / "base")
    base.run(only=["gear_assembly/encoder"], log=lambda line: None)
    longer = fork_grid(base, dataclasses.replace(tiny, head_horizon=16), tmp_path / "horizon16")
    pending = {c.name for c in longer.pending(["gear_assembly/train/fmt_seed0"])}
    assert pending == {"gear_assembly/train/fmt_seed0"}  # its demos and encoder are the base's
    shared = longer.task_dir("gear_assembly") / "train.zarr" / "index.json"
    assert shared.stat().st_ino == (base.task_dir("gear_assembly") / "train.zarr" / "index.json").stat().st_ino
    # The base's measured run times price the fork's cells (its encoder's rate, not the quick gear constant's).
    assert longer.priors == (base.root,)
    assert "prior/encoder_window/gear_assembly" in longer.seconds_per_unit()
    with pytest.raises(ValueError, match="folder of its own"):
        fork_grid(base, tiny, tmp_path / "base")
    more = fork_grid(base, dataclasses.replace(tiny, n_demos=3), tmp_path / "more_demos")
    assert {c.kind for c in more.pending(["gear_assembly/train/fmt_seed0"])} == {"demos", "encoder", "train"}
    assert not (tmp_path / "more_demos" / "gear_assembly" / "train.zarr").exists()


def test_recipes_change_one_lever_of_the_grid_for_every_task(tmp_path):
    from manipforce_lite.config import get_profile
    from manipforce_lite.grid import GridSpec
    from manipforce_lite.study import RECIPES, recipe_spec

    full = GridSpec.from_profile(get_profile("full"))
    assert recipe_spec(full, "current") == full
    assert recipe_spec(full, "horizon16").head_horizon == 16
    assert recipe_spec(full, "head_steps_4000").head == dataclasses.replace(full.head, steps=4000)
    assert recipe_spec(full, "dart").demo_noise.active
    assert recipe_spec(full, "demos_100").n_demos == 100
    assert dict(recipe_spec(full, "ft_window_1s").ft_windows_s) == {task: 1.0 for task in full.tasks}
    assert recipe_spec(full, "fine_tune").fine_tune_tasks == full.tasks
    assert recipe_spec(full, "slow_approach").demo_approach_scales == (("battery_disassembly", 0.4),)
    assert recipe_spec(full.for_task("open_lid"), "slow_approach") == full.for_task("open_lid")  # no such task there
    masked = recipe_spec(full, "ft_pad_mask")
    assert masked.head_model("open_lid")["mask_ft_padding"] is True
    assert "mask_ft_padding" not in full.head_model("open_lid")
    # The robust action range reaches the heads' training, not the encoder's, and only where it is set.
    from manipforce_lite.cells import KINDS, Cell
    from manipforce_lite.grid import Grid

    robust = Grid(recipe_spec(full, "robust_actions"), tmp_path / "robust")
    head, encoder = Cell("train", "open_lid", "fmt_seed0", "fmt", 0), Cell("encoder", "open_lid", variant="rgb_only")
    assert KINDS["train"].settings(robust, head)["action_quantile"] == 0.01
    assert "action_quantile" not in KINDS["encoder"].settings(robust, encoder)
    assert "action_quantile" not in KINDS["train"].settings(Grid(full, tmp_path / "current"), head)
    weighted = KINDS["train"].settings(Grid(recipe_spec(full, "event_windows"), tmp_path / "events"), head)
    assert (weighted["event_repeats"], weighted["event_lead_s"]) == (4, 1.0)
    assert "event_lead_s" not in KINDS["train"].settings(Grid(full, tmp_path / "current"), head)
    changed = {name: {f.name for f in dataclasses.fields(full) if getattr(recipe_spec(full, name), f.name)
                      != getattr(full, f.name)} for name in RECIPES}
    combined = {"companded_event_windows": ("companded_actions", "event_windows"),
                "ft_patch_4_steps_1200": ("ft_patch_4", "head_steps_4000"),
                "anchored_slow_approach": ("anchored_actions", "slow_approach"),
                "companded_steps_4000": ("companded_actions", "head_steps_4000")}  # two levers, each also alone
    assert all(len(fields) == 1 for name, fields in changed.items() if name not in ("current", *combined))
    for name, (first, second) in combined.items():
        assert changed[name] == changed[first] | changed[second], name
    assert recipe_spec(full, "ft_patch_4_steps_1200").head.steps == 1200
    with pytest.raises(ValueError, match="unknown recipe"):
        recipe_spec(full, "bigger")


def test_recipes_are_compared_policy_by_policy_on_the_same_seeds(tmp_path):
    from manipforce_lite.study import markdown_study, recipe_table

    def trials(folder, successes):
        path = folder / "box_flipping" / "fmt_seed0" / "replan_8.csv"
        path.parent.mkdir(parents=True)
        pd.DataFrame({"seed": [50_000 + k for k in range(len(successes))], "success": successes,
                      "lenient_success": successes, "damage": "", "mean_force_n": 1.0, "peak_force_n": 2.0,
                      "time_to_success_s": 1.0, "wall_s": 3.0, "inference_s": 1.0, "policy_calls": 10}).to_csv(path)

    trials(tmp_path / "current", [False] * 10)
    trials(tmp_path / "dart", [True] * 8 + [False] * 2)
    table = recipe_table({"current": tmp_path / "current", "dart": tmp_path / "dart"})
    assert list(table["recipe"]) == ["current", "dart"]
    assert list(table["successes"]) == [0, 8]
    assert table["difference_vs_baseline"].iloc[1] == pytest.approx(0.8)
    assert table["p_vs_baseline"].iloc[1] == pytest.approx(2 / 2 ** 8)  # 8 discordant pairs, all one way
    lines = markdown_study(table).splitlines()
    assert lines[0].startswith("| task | recipe | executor | fmt_seed0 successes | fmt_seed0 p |")
    assert lines[2] == "| box_flipping | current | replan_8 | 0/10 |  |  | 3.0 (1.0) |  |  |  |  |"
    assert lines[3].startswith("| box_flipping | dart | replan_8 | 8/10 | 0.0078 |")


def test_the_demonstrator_under_noise_is_counted_per_setting():
    from manipforce_lite.sim.collect import TargetNoise
    from manipforce_lite.study import demonstrator_under_noise

    table = demonstrator_under_noise("box_flipping", {"none": None, "large": TargetNoise(0.01, 0.0, 1.0)}, [3])
    assert list(table["noise"]) == ["none", "large"]
    assert list(table["trials"]) == [1, 1]
    assert table["successes"].iloc[0] == 1
    assert table["failures"].iloc[0] == ""
    assert table["successes"].iloc[1] == 0
    assert table["failures"].iloc[1] == "unplaced 1"  # 10 mm of noise all the time: never flipped
