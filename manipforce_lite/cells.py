"""The grid's kinds of cell, one class each: which cells of a task it plans, what a cell's result
depends on (its settings), what it costs, how it runs and what of it the summary keeps.

:class:`~manipforce_lite.grid.Grid` plans, records and schedules cells without knowing their
kinds; adding a kind is one :class:`CellKind` subclass, placed in :data:`KINDS` after the kinds
whose cells it needs (``docs/extending.md``).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

from .baselines import blind_policy, load_blind_script, search_blind_scripts
from .config import DEVELOPMENT_SEEDS
from .evaluate import evaluate_expert, evaluate_policy, summarize
from .files import write_bytes_atomic, write_json_atomic
from .hardware import load_hardware
from .model import load_policy
from .processing import process_store
from .sim.collect import RecorderSpec, collect_demonstrations
from .train import TrainSpec, resolve_device
from .variants import train_variant

if TYPE_CHECKING:
    from .grid import Grid, GridSpec

__all__ = ["Cell", "CellKind", "Demos", "Blind", "Encoder", "Train", "Trials", "KINDS", "method_name", "plan_cells"]


@dataclass(frozen=True)
class Cell:
    """One piece of the grid: ``kind`` (a name of :data:`KINDS`) on ``task``; ``method`` names the
    policy of a train or trials cell (``<variant>_seed<k>``, or ``blind`` / ``expert`` for trials)."""

    kind: str
    task: str
    method: str = ""
    variant: str = ""
    training_seed: int = 0
    needs: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        return "/".join(p for p in (self.task, self.kind, self.method) if p)


def method_name(variant: str, seed: int) -> str:
    """A trained policy's name: ``<variant>_seed<k>``."""
    return f"{variant}_seed{seed}"


def _executor_setting(spec: GridSpec, task: str) -> dict:
    # A lever added to the spec enters only where it is set, so cells run before it existed stay done.
    name = spec.executor_of(task)
    return {"executor": name} if name != "replan_8" else {}


def _approach_scale(spec: GridSpec, task: str) -> float:
    """The fraction of its own approach speed ``task``'s demonstrator moves at (1: its own)."""
    return dict(spec.demo_approach_scales).get(task, 1.0)


def _approach_setting(spec: GridSpec, task: str) -> dict:
    scale = _approach_scale(spec, task)
    return {"approach_scale": scale} if scale != 1.0 else {}


def plan_cells(spec: GridSpec) -> list[Cell]:
    """Every cell of ``spec``, each after the cells it needs (task by task, kind by kind: :data:`KINDS`)."""
    cells = []
    for task in spec.tasks:
        planned: dict[str, list[Cell]] = {}
        for name, kind in KINDS.items():
            planned[name] = kind.cells(spec, task, planned)
            cells += planned[name]
    return cells


class CellKind:
    """What a kind of cell is. Class attributes: ``name``; ``unit``, the unit of work its run time is
    measured in, and ``prior_s``, seconds per unit on 2 cores measured on the quick gear grid (the
    estimate until a grid has run cells of the kind); ``summary_files``, its small outputs under
    the task's folder (``{method}`` filled in) that go to the summary; ``restorable``: whether the
    summary is all it writes, so a done cell is copied back rather than run again; ``cpus``: the
    CPUs (and torch threads) a cluster task of it asks for; ``reports``: its cells are report
    trials, run only under a committed protocol, each finished one redrawing the tables (and on
    a cluster a share of a GPU is enough for them: inference only); ``shareable``: outputs under
    the task's folder (``{method}`` filled in) that another grid may hard-link where its cell's
    settings are the same (:meth:`~manipforce_lite.grid.Grid.adopt`)."""

    name: ClassVar[str]
    unit: ClassVar[str]
    prior_s: ClassVar[float]
    summary_files: ClassVar[tuple[str, ...]] = ()
    restorable: ClassVar[bool] = False
    cpus: ClassVar[int] = 1
    code_groups: ClassVar[tuple[str, ...]] = ()
    reports: ClassVar[bool] = False
    shareable: ClassVar[tuple[str, ...]] = ()

    def cells(self, spec: GridSpec, task: str, planned: dict[str, list[Cell]]) -> list[Cell]:
        """This kind's cells of ``task``, given the cells of the kinds before it (``planned``: kind -> cells)."""
        raise NotImplementedError

    def settings(self, grid: Grid, cell: Cell) -> dict:
        """What the cell's result depends on besides the stamps of the cells it needs."""
        raise NotImplementedError

    def work(self, spec: GridSpec, cell: Cell) -> float:
        """The cell's work, in ``unit``."""
        raise NotImplementedError

    def run(self, grid: Grid, cell: Cell) -> str:
        """Do the cell's work under ``grid.root`` (no marker); a line saying what came out."""
        raise NotImplementedError

    def rate_group(self, cell: Cell) -> str | None:
        """Which of the kind's cells share a rate beyond the task (a variant, a method), None: none."""
        return None

    def uses_device(self, cell: Cell) -> bool:
        """Whether the cell's work runs on the grid's ``device`` (a training, a policy's inference)."""
        return False

    def cell(self, task: str, method: str = "") -> Cell:
        """This kind's cell of ``task`` and ``method`` (as a marker's file name gives them)."""
        return Cell(self.name, task, method)


class Demos(CellKind):
    """Records the demonstrations and processes them: ``demos.zarr``, ``train.zarr``."""

    name, unit, prior_s = "demos", "demo", 2.0
    code_groups = ("task", "sim", "data")
    shareable = ("demos_sizes.json", "demos.zarr", "train.zarr")

    def cells(self, spec, task, planned):
        return [Cell("demos", task)]

    @staticmethod
    def sizes(spec: GridSpec, task: str) -> dict:
        """What ``task``'s demonstrations depend on (the noise and the demonstrator's pace only where
        they are set, so grids recorded before they existed keep their cells)."""
        noise = {"demo_noise": dataclasses.asdict(spec.demo_noise)} if spec.demo_noise.active else {}
        targets = {"target_poses": True} if task in spec.anchored_tasks else {}  # processed with the commanded TCP
        return {"n_demos": spec.n_demos, "wrist_px": spec.wrist_px, **noise, **_approach_setting(spec, task), **targets}

    def settings(self, grid, cell):
        return self.sizes(grid.spec, cell.task)

    def work(self, spec, cell):
        return spec.n_demos

    def run(self, grid, cell):
        folder, sizes = grid.task_dir(cell.task), self.sizes(grid.spec, cell.task)
        recording = folder / "demos_sizes.json"
        # An interrupted recording of the same sizes continues (collect skips the seeds it has);
        # one of other sizes starts again. The processed store is always made afresh.
        if not recording.exists() or json.loads(recording.read_text()) != sizes:
            shutil.rmtree(folder / "demos.zarr", ignore_errors=True)
            write_json_atomic(recording, sizes)
        shutil.rmtree(folder / "train.zarr", ignore_errors=True)
        raw_path, train_path = grid.stores(cell.task)
        raw = collect_demonstrations(cell.task, grid.spec.n_demos, raw_path,
                                     recorder=RecorderSpec(wrist_px=grid.spec.wrist_px), noise=grid.spec.demo_noise,
                                     approach_scale=_approach_scale(grid.spec, cell.task), progress=grid.progress)
        store = process_store(raw, train_path, load_hardware())
        return f"{len(store)} successful of {grid.spec.n_demos} demonstrations"


class Blind(CellKind):
    """Searches the task's blind script family on development seeds: ``blind.json``, ``blind_search.csv``."""

    name, unit, prior_s = "blind", "blind_trial", 0.35
    summary_files, restorable, cpus = ("blind.json", "blind_search.csv"), True, 2  # the search's two workers
    shareable = summary_files
    code_groups = ("task", "sim", "data", "executor", "blind")

    def cells(self, spec, task, planned):
        return [Cell("blind", task, needs=(planned["demos"][0].name,))]

    def settings(self, grid, cell):
        s = grid.spec
        own = {**dataclasses.asdict(s.blind), "max_duration_s": s.max_duration_s, "seed": s.seed,
               **_executor_setting(s, cell.task)}
        if not s.blind.prefixes:
            del own["prefixes"]
        return own

    def work(self, spec, cell):
        b = spec.blind  # at most each prefix's own kept points rerun
        return b.n_points * b.first_seeds + b.keep * (1 + len(b.prefixes)) * (b.n_seeds - b.first_seeds)

    def run(self, grid, cell):
        b = grid.spec.blind
        best, table = search_blind_scripts(cell.task, DEVELOPMENT_SEEDS.seeds(b.n_seeds, offset=1000),
                                           grid.tool(cell.task), n_points=b.n_points, first_seeds=b.first_seeds,
                                           keep=b.keep, max_duration_s=grid.spec.max_duration_s, seed=grid.spec.seed,
                                           executor=grid.spec.rollout_spec(cell.task), workers=2, prefixes=b.prefixes)
        folder = grid.task_dir(cell.task)
        write_bytes_atomic(folder / "blind_search.csv", table.to_csv(index=False).encode())
        write_json_atomic(folder / "blind.json", dataclasses.asdict(best))
        kept = table.dropna(subset=["successes"])
        return f"best {int(kept['successes'].max())}/{b.n_seeds} development seeds"


class _Training(CellKind):
    """A training run of a variant (an encoder or a head), on ``train_spec``'s sizes."""

    cpus, code_groups = 2, ("data", "model")

    def train_spec(self, spec: GridSpec, task: str) -> TrainSpec:
        raise NotImplementedError

    def model_overrides(self, spec: GridSpec, cell: Cell) -> dict:
        """The cell's FMTConfig overrides."""
        raise NotImplementedError

    def fine_tunes(self, spec: GridSpec, cell: Cell) -> bool:
        return False

    def options(self, spec: GridSpec, task: str) -> dict:
        """``train_variant``'s options besides the model's for ``task``'s cells (only those set:
        cells trained before an option existed keep their settings)."""
        return {}

    def settings(self, grid, cell):
        train = dataclasses.replace(self.train_spec(grid.spec, cell.task), seed=cell.training_seed)
        own = {"variant": cell.variant, "train": dataclasses.asdict(train), **self.model_overrides(grid.spec, cell),
               **self.options(grid.spec, cell.task)}
        if self.fine_tunes(grid.spec, cell):
            own["fine_tune_encoder"] = True
        return own

    def work(self, spec, cell):
        train = self.train_spec(spec, cell.task)
        return train.steps * train.batch_size

    def uses_device(self, cell):
        return True

    def train(self, grid: Grid, cell: Cell, folder: Path, encoder: Path | None) -> str:
        train = dataclasses.replace(self.train_spec(grid.spec, cell.task), seed=cell.training_seed, device=grid.device)
        _, history = train_variant(grid.store(cell.task), cell.variant, folder, train, fresh_if_changed=True,
                                   progress=grid.progress, image_encoder_from=encoder,
                                   fine_tune_encoder=self.fine_tunes(grid.spec, cell),
                                   **self.options(grid.spec, cell.task), **self.model_overrides(grid.spec, cell))
        val = history["val_loss"][-1] if history["val_loss"] else None
        return f"{len(history['loss'])} steps, {history['seconds']:.0f} s" + (f", validation loss {val:.4f}" if val else "")


class Encoder(_Training):
    """Trains RGB-only end to end once per task; its image encoder is then frozen for every policy
    of the task (the official code freezes DINOv2): ``encoder/``."""

    name, unit, prior_s = "encoder", "encoder_window", 0.14 / 32
    summary_files = ("encoder/history.json",)
    shareable = ("encoder",)

    def cells(self, spec, task, planned):
        return [Cell("encoder", task, variant="rgb_only", training_seed=spec.seed, needs=(planned["demos"][0].name,))]

    def train_spec(self, spec, task):
        return spec.encoder

    def model_overrides(self, spec, cell):
        return spec.encoder_model(cell.task)

    def run(self, grid, cell):
        return self.train(grid, cell, grid.task_dir(cell.task) / "encoder", None)


class Train(_Training):
    """Trains one policy (``<variant>_seed<k>``, RGB-only included) on the frozen encoder's cached
    features (:mod:`manipforce_lite.model.feature_cache`): ``<variant>_seed<k>/``."""

    name, unit, prior_s = "train", "head_window", 0.11 / 64
    summary_files, shareable = ("{method}/history.json",), ("{method}",)

    def cells(self, spec, task, planned):
        needs = (planned["demos"][0].name, planned["encoder"][0].name)
        return [Cell("train", task, method_name(variant, seed), variant, seed, needs=needs)
                for variant, seed in spec.policies(task)]

    def train_spec(self, spec, task):
        return spec.head_training(task)

    def model_overrides(self, spec, cell):
        return spec.head_model(cell.task)

    def fine_tunes(self, spec, cell):
        return cell.task in spec.fine_tune_tasks

    def options(self, spec, task):
        return spec.head_options(task)

    def rate_group(self, cell):
        return cell.variant  # an RGB-only head costs a fraction of FMT's

    def run(self, grid, cell):
        folder = grid.task_dir(cell.task)
        return self.train(grid, cell, folder / cell.method, folder / "encoder" / "policy")

    def cell(self, task: str, method: str = "") -> Cell:
        return Cell(self.name, task, method, method.rsplit("_seed", 1)[0])


class Trials(CellKind):
    """Runs one method (the expert, the blind script or a trained policy) on the report seeds:
    ``trials/<method>.csv``."""

    name, unit, prior_s = "trials", "trial", 2.0
    summary_files, restorable, reports = ("trials/{method}.csv",), True, True
    code_groups = ("task", "sim", "data", "executor", "blind", "model")

    @staticmethod
    def untrained(cell: Cell) -> bool:
        return cell.method in ("expert", "blind")

    def cells(self, spec, task, planned):
        demos = planned["demos"][0].name
        return [Cell("trials", task, "expert"), Cell("trials", task, "blind", needs=(demos, planned["blind"][0].name)),
                *(Cell("trials", task, c.method, needs=(demos, c.name)) for c in planned["train"])]

    def settings(self, grid, cell):
        s = grid.spec
        own = {"n_trials": s.n_trials, "report_start": s.report_start, "max_duration_s": s.max_duration_s,
               **_executor_setting(s, cell.task)}
        if cell.method == "expert":  # the demonstrator of the task's demonstrations
            own.update(_approach_setting(s, cell.task))
        if not self.untrained(cell):
            if s.trial_inference_batch is not None:  # then trial_envs is a speed, not a setting
                own["trial_inference_batch"] = s.trial_inference_batch
            elif s.trial_envs != 1:
                own["trial_envs"] = s.trial_envs
        return own

    def work(self, spec, cell):
        return spec.n_trials

    def rate_group(self, cell):
        return cell.method if self.untrained(cell) else "policy"

    def uses_device(self, cell):
        return not self.untrained(cell)

    def run(self, grid, cell):
        s, seeds, spec = grid.spec, grid.spec.report_seeds(), grid.spec.rollout_spec(cell.task)
        if cell.method == "expert":
            trials = evaluate_expert(cell.task, seeds, approach_scale=_approach_scale(s, cell.task), progress=grid.progress)
        elif cell.method == "blind":
            script = load_blind_script(cell.task, grid.task_dir(cell.task) / "blind.json")
            trials = evaluate_policy(blind_policy(script, spec.n_action_steps), cell.task, seeds, grid.tool(cell.task),
                                     spec, progress=grid.progress)
        else:
            policy = load_policy(grid.task_dir(cell.task) / cell.method / "policy",
                                 map_location=resolve_device(grid.device)).eval()
            trials = evaluate_policy(policy, cell.task, seeds, grid.tool(cell.task), spec, progress=grid.progress,
                                     n_envs=s.trial_envs, inference_batch=s.trial_inference_batch)
        write_bytes_atomic(grid.trials_path(cell.task, cell.method), trials.to_csv(index=False).encode())
        summary = summarize(trials)
        return f"{summary['successes']}/{summary['trials']}" + (f", damage {summary['damage']}" if summary["damage"] else "")


# In plan order: a kind's cells may need only those of the kinds before it.
KINDS: dict[str, CellKind] = {kind.name: kind for kind in (Demos(), Blind(), Encoder(), Train(), Trials())}
