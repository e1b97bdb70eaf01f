"""The paper's three experiments as one grid of cells, run in pieces and resumed across days.

Table I (each task: FMT, the RGB-only baseline, the ``rgb_proprio`` check, the blind script and
the privileged expert), the ablations of Fig. 7 (30 Hz F/T, no embeddings, no cross-attention)
and the F/T-rate study of Fig. 8 (30/60/120/200 Hz) are cells of five kinds, per task, each
kind a class of :mod:`manipforce_lite.cells`:

=========  =========================================================  ==========================
kind       what it does                                               what it writes
=========  =========================================================  ==========================
demos      records the demonstrations and processes them              ``demos.zarr``, ``train.zarr``
blind      searches the task's blind script family (development       ``blind.json``, ``blind_search.csv``
           seeds)
encoder    trains RGB-only end to end once; its image encoder is      ``encoder/``
           then frozen for every policy of the task (the official
           code freezes DINOv2)
train      trains one policy (``<variant>_seed<k>``, RGB-only          ``<variant>_seed<k>/``
           included) on the frozen encoder's cached features
           (:mod:`manipforce_lite.model.feature_cache`)
trials     runs one method on the report seeds                        ``trials/<method>.csv``
=========  =========================================================  ==========================

A cell is done when its marker (``done/<cell>.json``: its settings, the stamps of the cells it
needs, its run time) is there and its settings match; a cell whose settings or inputs changed
runs again, and so does everything downstream of it. Every output is written atomically (stores
commit episode by episode, training checkpoints and swaps its policy folder, CSVs are replaced
whole), so an interrupted grid continues where it stopped: run the same command again.

With a ``results_dir`` (the CLI's default: ``data/results/<profile>/``), each finished cell's
small summary (its marker, and the blind script, the training history or the trials CSV) is
copied there as it completes, with a ``manifest.json`` (commit, command, machine, seeds). A
grid on a fresh machine with those summaries (a checkout where they were committed) counts
their cells as done and recomputes only what a cell still to run needs: blind scripts and
trials are restored from the summary, demonstrations and policies are recorded or trained
again with the same settings and seeds (and keep their stamp, so what was measured on them
stays valid). ``Grid.run(budget_s=...)`` stops before a cell that would not finish within the
budget, so a long grid runs in pieces of a few hours. ``Grid.run`` runs the cells one after
another in this process; :func:`manipforce_lite.cluster.run_on_ray` runs the same plan on a Ray
cluster, and :func:`~manipforce_lite.cluster.run_in_processes` in worker processes of this
machine, each cell as soon as what it needs is done and its CPUs are free.

Every method of a task runs on the same report seeds, so each contrast with FMT is paired, and
stratified by training seed (:func:`manipforce_lite.evaluate.stratified_mcnemar`).

What makes the summaries trustworthy: report trials run only under a committed protocol file
that matches the spec (:mod:`manipforce_lite.protocol`); each marker records where its cell ran
and on what code (:mod:`manipforce_lite.provenance`) and the sha256 of its summary files, the
manifest each marker's sha256, and :meth:`Grid.verify` (run by :meth:`Grid.run`,
:meth:`Grid.status` and :meth:`Grid.tables`) names any file edited, missing or added
(:mod:`manipforce_lite.results`); :meth:`Grid.forget` is how a cell is redone there.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from .cells import KINDS, Cell, plan_cells
from .config import DEVELOPMENT_SEEDS, REPORT_SEEDS, RETIRED_SEEDS
from .costs import CostModel
from .gravity import ToolParams
from .protocol import Protocol, ProtocolError, spec_dict
from .provenance import cell_code, git_state, machine, provenance
from .records import CellRecords, marker_name
from .recording import RecordingStore
from .report import grid_tables, grid_trials, write_grid_tables
from .results import verify_results
from .sim.collect import TargetNoise
from .sim.rollout import executor_options
from .sim.tasks import TASKS
from .train import TrainSpec, resolve_device
from .variants import RATE_VARIANTS_HZ, VARIANTS, model_overrides

if TYPE_CHECKING:
    from .cluster import CellResources

__all__ = ["BlindSearchSizes", "GridSpec", "Cell", "Grid", "RATE_VARIANTS_HZ"]

@dataclass(frozen=True)
class BlindSearchSizes:
    """The blind search of each task (:func:`manipforce_lite.baselines.search_blind_scripts`) on
    development seeds ``DEVELOPMENT_SEEDS.seeds(n_seeds, offset=1000)``; ``prefixes``: smaller
    searches measured inside it (:func:`~manipforce_lite.baselines.search_growth`)."""

    n_points: int = 128
    first_seeds: int = 4
    keep: int = 16
    n_seeds: int = 16
    prefixes: tuple[int, ...] = ()


# The head-training options a task may set for itself (GridSpec.task_head_options): the head_<name> fields.
HEAD_OPTIONS = ("action_quantile", "action_mu", "event_repeats")


@dataclass(frozen=True)
class GridSpec:
    """What the grid measures, and at what scale.

    Attributes:
        tasks: the tasks of Table I (every cell kind runs on each).
        ablation_tasks: the tasks of Fig. 7 (a subset of ``tasks``), with ``ablations``.
        rate_tasks: the tasks of Fig. 8 (a subset of ``tasks``), with ``rates`` (FMT is 200 Hz).
        n_training_seeds: FMT and RGB-only heads are trained from seeds ``seed`` .. ``seed + n - 1``
            (the seed draws the validation split, the head's weights and its noise), on the same
            frozen encoder.
        n_variant_training_seeds: the ablations, the rates and ``rgb_proprio`` likewise, from
            ``seed`` .. ``seed + n - 1`` (at most ``n_training_seeds``: each is paired with FMT's
            policy of the same training seed).
        n_demos: demonstrations recorded per task (seeds 0 ..), at ``wrist_px``, the executed target
            perturbed by ``demo_noise`` (DART; none by default).
        demo_approach_scales: (task, scale) pairs: that task's demonstrator approaches the first
            contact at this fraction of its own speed (``Collector.run(approach_scale=)``), in its
            demonstrations and in the expert's trials alike.
        encoder: the task's one end-to-end RGB-only run (seed ``seed``), whose image encoder every
            policy of the task keeps frozen.
        head: every policy (RGB-only included), on the frozen encoder's cached features, with
            ``head_dropout`` and ``head_decoder_layers`` (the lighter head measured in
            ``benchmarks/bench_train.py``), predicting ``head_horizon`` actions (the encoder's 8 by
            default; the executor runs at most that many of them), taking ``head_ft_patch`` F/T
            samples per token (1, the paper's, by default; FMTConfig.ft_patch), with the F/T
            window's padded samples zeroed where ``head_mask_ft_padding`` is set
            (FMTConfig.mask_ft_padding; off by default), its action range between the
            ``head_action_quantile`` quantiles of the demonstrated steps (0, their extremes, by
            default), the steps companded with ``head_action_mu`` first (0: not; windowing.Normalizer),
            each window from ``head_event_lead_s`` before a demonstration's decisive event to the
            end of its answer drawn ``head_event_repeats`` extra times (0: not;
            windowing.OversampledWindows).
        task_head_options: (task, option, value) triples: that task's heads trained with the
            option (``action_quantile``, ``action_mu`` or ``event_repeats``: the ``head_<option>``
            fields) at that value instead of the grid's (a recipe chosen per task).
        task_head_steps: (task, steps) pairs: that task's heads trained for that many steps instead
            of ``head``'s (the rest of ``head`` as it is: :meth:`head_training`).
        ft_windows_s: (task, window s) pairs: the F/T window of that task's policies instead of the
            task's own (``Task.ft_window_s``).
        anchored_tasks: the tasks whose heads learn anchored actions, not steps (``train_variant``).
        fine_tune_tasks: the tasks whose heads train the image encoder too, end to end from the
            frozen encoder's weights, at ``head``'s sizes (no cached features: several times slower).
        n_trials: report seeds per method, the same for every method of a task: ``report_start`` ..
            ``report_start + n_trials - 1``, in :data:`~manipforce_lite.config.REPORT_SEEDS` (or, for an
            archive registered after the fact, a block of :data:`~manipforce_lite.config.RETIRED_SEEDS`).
        max_duration_s: a trial's time limit.
        executor: how every policy's trials are executed, blind scripts' included: a name of
            :data:`~manipforce_lite.sim.rollout.EXECUTOR_OPTIONS` (``replan_<k>``, ``vote_<k>`` for any k).
        task_executors: (task, executor) pairs: that task's trials, every method's alike, run
            under that executor instead (a jaw vote that holds a cell may tear a lid's handle).
        trial_envs: a trained policy's trials run this many at once, their inference batched
            (``evaluate_policy(n_envs=...)``: several times cheaper where inference dominates).
            Without ``trial_inference_batch`` the results are those of this number, not
            bit-identical to trials run one at a time.
        trial_inference_batch: every policy call of a trained policy's trials padded to this
            many rows (at least ``trial_envs``; None: unpadded), so a trial's result is the same
            whatever trials share its calls and whatever ``trial_envs``, which then only sets the
            speed (``rollout_batch``).
        blind: the blind search's sizes.
        seed: the grid's seed (training seeds, the blind search's Sobol points).
    """

    tasks: tuple[str, ...]
    ablation_tasks: tuple[str, ...] = ()
    ablations: tuple[str, ...] = ("ft_30hz", "no_embeddings", "no_cross_attention")
    rate_tasks: tuple[str, ...] = ()
    rates: tuple[str, ...] = ("ft_30hz", "ft_60hz", "ft_120hz")
    n_training_seeds: int = 3
    n_variant_training_seeds: int = 1
    n_demos: int = 60
    wrist_px: int = 64
    demo_noise: TargetNoise = TargetNoise()
    demo_approach_scales: tuple[tuple[str, float], ...] = ()
    encoder: TrainSpec = TrainSpec(steps=4000, batch_size=32, lr=3e-4, warmup_steps=200, val_every=400,
                                   checkpoint_every=400)
    head: TrainSpec = TrainSpec(steps=2000, batch_size=64, lr=3e-4, warmup_steps=200, val_every=200,
                                checkpoint_every=200)
    head_dropout: float = 0.0
    head_decoder_layers: int = 2
    head_horizon: int = 8
    head_ft_patch: int = 1
    head_mask_ft_padding: bool = False
    head_action_quantile: float = 0.0
    head_action_mu: float = 0.0
    head_event_repeats: int = 0
    head_event_lead_s: float = 1.0
    task_head_options: tuple[tuple[str, str, float], ...] = ()
    task_head_steps: tuple[tuple[str, int], ...] = ()
    ft_windows_s: tuple[tuple[str, float], ...] = ()
    fine_tune_tasks: tuple[str, ...] = ()
    anchored_tasks: tuple[str, ...] = ()
    n_trials: int = 20
    max_duration_s: float = 15.0
    executor: str = "replan_8"
    task_executors: tuple[tuple[str, str], ...] = ()
    trial_envs: int = 1
    trial_inference_batch: int | None = None
    blind: BlindSearchSizes = BlindSearchSizes()
    seed: int = 0
    report_start: int = REPORT_SEEDS.start

    def __post_init__(self) -> None:
        unknown = [t for t in (*self.tasks, *self.ablation_tasks, *self.rate_tasks) if t not in TASKS]
        if unknown or not self.tasks:
            raise ValueError(f"grid tasks must be some of {sorted(TASKS)}, got unknown {unknown} (tasks {self.tasks})")
        for name, subset in (("ablation_tasks", self.ablation_tasks), ("rate_tasks", self.rate_tasks)):
            if not set(subset) <= set(self.tasks):
                raise ValueError(f"{name} {subset} must be among the Table I tasks {self.tasks}")
        bad = [v for v in (*self.ablations, *self.rates) if v not in VARIANTS]
        if bad or not set(self.rates) <= set(RATE_VARIANTS_HZ):
            raise ValueError(f"unknown variants {bad} or rates {self.rates} (rates: {sorted(RATE_VARIANTS_HZ)})")
        if min(self.n_training_seeds, self.n_variant_training_seeds, self.n_demos, self.n_trials, self.head_horizon,
               self.head_ft_patch, self.trial_envs) < 1 \
                or self.n_variant_training_seeds > self.n_training_seeds or self.max_duration_s <= 0 \
                or (self.trial_inference_batch is not None and self.trial_inference_batch < self.trial_envs) \
                or not 0.0 <= self.head_action_quantile < 0.5 or self.head_action_mu < 0 \
                or self.head_event_repeats < 0 or self.head_event_lead_s < 0:
            raise ValueError(f"invalid grid sizes: {self}")
        _check_per_task_choices(self)
        last = self.report_start + self.n_trials - 1
        if not any(self.report_start in block and last in block for block in (REPORT_SEEDS, *RETIRED_SEEDS)):
            raise ValueError(f"report seeds {self.report_start}-{last} must lie in one block of {REPORT_SEEDS} "
                             f"or of the retired {RETIRED_SEEDS}")

    @classmethod
    def from_dict(cls, raw: dict) -> "GridSpec":
        """The spec a JSON dict holds (:func:`manipforce_lite.protocol.spec_dict`, a manifest's
        ``spec``); fields it lacks take their defaults."""
        unknown = set(raw) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown grid spec fields {sorted(unknown)}")
        values = dict(raw)
        for name in ("tasks", "ablation_tasks", "ablations", "rate_tasks", "rates", "fine_tune_tasks", "anchored_tasks"):
            if name in values:
                values[name] = tuple(values[name])
        for name, kind in (("task_executors", str), ("ft_windows_s", float), ("demo_approach_scales", float),
                           ("task_head_steps", int)):
            if name in values:
                values[name] = tuple((task, kind(v)) for task, v in values[name])
        if "task_head_options" in values:
            values["task_head_options"] = tuple((t, str(o), float(v)) for t, o, v in values["task_head_options"])
        for name in ("encoder", "head"):
            if name in values:
                train = dict(values[name])
                if "betas" in train:
                    train["betas"] = tuple(train["betas"])
                values[name] = TrainSpec(**train)
        if "blind" in values:
            values["blind"] = BlindSearchSizes(**{**values["blind"], "prefixes": tuple(values["blind"].get("prefixes", ()))})
        if "demo_noise" in values:
            values["demo_noise"] = TargetNoise(**values["demo_noise"])
        return cls(**values)

    def executor_of(self, task: str) -> str:
        """The executor's name that ``task``'s trials run under (``task_executors``, else ``executor``)."""
        return dict(self.task_executors).get(task, self.executor)

    def rollout_spec(self, task: str):
        """The RolloutSpec every trial of ``task`` runs under (its executor, ``max_duration_s``)."""
        name = self.executor_of(task)
        return executor_options(task, self.max_duration_s, [name])[name]

    @property
    def retired(self) -> bool:
        """Whether the report seeds are retired ones (an archive's)."""
        return any(self.report_start in block for block in RETIRED_SEEDS)

    @classmethod
    def from_profile(cls, profile) -> "GridSpec":
        """The grid of a :class:`~manipforce_lite.config.Profile`: its tasks, ablation and rate
        tasks, demonstrations, training sizes (``steps`` / ``batch_size`` for the RGB-only runs,
        ``head_steps`` / ``head_batch_size`` for the rest), training seeds, report trials, blind
        search and recipe (:class:`~manipforce_lite.config.Recipe`)."""
        t, e = profile.training, profile.evaluation
        every = lambda steps: max(steps // 10, 1)  # noqa: E731  (validation and checkpoints ten times a run)
        return cls(tasks=profile.tasks, ablation_tasks=profile.ablation_tasks, rate_tasks=profile.rate_tasks,
                   n_training_seeds=t.n_training_seeds, n_demos=profile.demos.n_demos, wrist_px=profile.demos.wrist_px,
                   demo_noise=profile.demos.target_noise(),
                   encoder=TrainSpec(steps=t.steps, batch_size=t.batch_size, lr=t.lr, warmup_steps=t.warmup_steps,
                                     val_every=every(t.steps), checkpoint_every=every(t.steps)),
                   head=TrainSpec(steps=t.head_steps, batch_size=t.head_batch_size, lr=t.lr,
                                  warmup_steps=min(t.warmup_steps, t.head_steps // 4),
                                  val_every=every(t.head_steps), checkpoint_every=every(t.head_steps)),
                   n_trials=e.n_trials, max_duration_s=e.max_duration_s,
                   blind=BlindSearchSizes(e.n_blind_points, e.n_blind_first_seeds, e.n_blind_keep, e.n_blind_seeds,
                                          tuple(e.n_blind_prefixes)),
                   seed=profile.seed, n_variant_training_seeds=t.n_variant_training_seeds, report_start=e.report_start,
                   **profile.recipe.grid_fields())

    def policies(self, task: str) -> list[tuple[str, int]]:
        """(variant, training seed) of every policy trained on ``task`` (each a head on the task's
        frozen encoder)."""
        return [(variant, seed) for variant in self.variants(task) for seed in self.training_seeds(variant)]

    def variants(self, task: str) -> list[str]:
        """The variants trained on ``task``: RGB-only, FMT, ``rgb_proprio``, then its ablations and rates."""
        extra = (self.ablations if task in self.ablation_tasks else ()) + (self.rates if task in self.rate_tasks else ())
        return ["rgb_only", "fmt", "rgb_proprio"] + [v for v in dict.fromkeys(extra) if v != "fmt"]

    def training_seeds(self, variant: str) -> list[int]:
        """The training seeds of ``variant`` (FMT and RGB-only: ``n_training_seeds``; the others:
        ``n_variant_training_seeds``; the untrained ``expert`` and ``blind``: none)."""
        if variant in ("expert", "blind"):
            return []
        n = self.n_training_seeds if variant in ("fmt", "rgb_only") else self.n_variant_training_seeds
        return [self.seed + k for k in range(n)]

    def for_task(self, task: str) -> "GridSpec":
        """The cells of ``task`` alone, with the same sizes (for a task outside ``tasks``: its
        Table I cells, no ablations or rates); their settings, so their results, are those of
        the whole grid's."""
        mine = lambda pairs: tuple(pair for pair in pairs if pair[0] == task)  # noqa: E731
        only = lambda names: tuple(t for t in names if t == task)  # noqa: E731
        return dataclasses.replace(
            self, tasks=(task,), ablation_tasks=only(self.ablation_tasks), rate_tasks=only(self.rate_tasks),
            fine_tune_tasks=only(self.fine_tune_tasks), anchored_tasks=only(self.anchored_tasks),
            ft_windows_s=mine(self.ft_windows_s), task_executors=mine(self.task_executors),
            demo_approach_scales=mine(self.demo_approach_scales), task_head_options=mine(self.task_head_options),
            task_head_steps=mine(self.task_head_steps))

    def head_training(self, task: str) -> TrainSpec:
        """How ``task``'s heads train: ``head``, with that task's own steps of ``task_head_steps``."""
        steps = dict(self.task_head_steps).get(task)
        return self.head if steps is None else dataclasses.replace(self.head, steps=steps)

    def encoder_model(self, task: str) -> dict:
        """The FMTConfig overrides of ``task``'s end-to-end encoder run: its image size and the
        task's own F/T window (``Task.ft_window_s``)."""
        return model_overrides(self.wrist_px, TASKS[task].ft_window_s)

    def head_model(self, task: str) -> dict:
        """The :class:`~manipforce_lite.model.config.FMTConfig` overrides of the heads trained on
        ``task``'s frozen encoder: the task's image size and F/T window and the lighter head. Pass
        them to ``train_variant`` to train a head that compares with the grid's."""
        model = {**self.encoder_model(task), "dropout": self.head_dropout,
                 "decoder_layers": self.head_decoder_layers}
        # The recipe's levers enter only where they are set, so grids trained before they existed keep their cells.
        if self.head_horizon != 8:
            model["horizon"] = self.head_horizon
        if self.head_ft_patch != 1:
            model["ft_patch"] = self.head_ft_patch
        if self.head_mask_ft_padding:
            model["mask_ft_padding"] = True
        model.update({"ft_window_s": w for t, w in self.ft_windows_s if t == task})
        return model

    def head_options(self, task: str) -> dict:
        """``train_variant``'s options of ``task``'s heads besides the model's: the action range's
        quantile and compander, the event-weighted windows (the grid's, or the task's own of
        ``task_head_options``), the actions, only those set, so grids trained before they existed keep their cells."""
        options = {"action_quantile": self.head_action_quantile, "action_mu": self.head_action_mu,
                   "event_repeats": self.head_event_repeats, "actions": "anchored" if task in self.anchored_tasks else ""}
        options.update({option: value for t, option, value in self.task_head_options if t == task})
        options["event_repeats"] = int(options["event_repeats"])
        if options["event_repeats"]:  # the lead means nothing without repeats
            options["event_lead_s"] = self.head_event_lead_s
        return {name: value for name, value in options.items() if value}

    def report_seeds(self) -> list[int]:
        """The seeds every trials cell runs on."""
        return list(range(self.report_start, self.report_start + self.n_trials))


def _check_task_pairs(spec: GridSpec, field: str, valid: Callable[[object], bool], what: str) -> None:
    """ValueError unless ``spec``'s (task, value) pairs ``field`` name its tasks, each once, with valid values."""
    pairs = getattr(spec, field)
    named = [t for t, _ in pairs]
    if not set(named) <= set(spec.tasks) or len(set(named)) < len(named) or not all(valid(v) for _, v in pairs):
        raise ValueError(f"{field} {pairs} must name tasks of {spec.tasks}, each once, with {what}")


def _check_per_task_choices(spec: GridSpec) -> None:
    """ValueError unless each per-task choice of ``spec`` (F/T window, fine-tuning, anchored actions,
    demonstrator's approach, head option, executor) names one of its tasks, once, with a valid value."""
    tuned = [t for t, _ in spec.ft_windows_s] + list(spec.fine_tune_tasks) + list(spec.anchored_tasks)
    if not set(tuned) <= set(spec.tasks) or any(w <= 0 for _, w in spec.ft_windows_s):
        raise ValueError(f"ft_windows_s {spec.ft_windows_s}, fine_tune_tasks {spec.fine_tune_tasks} and anchored_tasks "
                         f"{spec.anchored_tasks} must name tasks of {spec.tasks}, with positive windows")
    for task, option, value in spec.task_head_options:
        if task not in spec.tasks or option not in HEAD_OPTIONS or value < 0 \
                or (option == "action_quantile" and value >= 0.5) or (option == "event_repeats" and value != int(value)):
            raise ValueError(f"task_head_options: ({task!r}, {option!r}, {value}) must name a task of {spec.tasks}, "
                             f"one of {HEAD_OPTIONS} and a valid value for it")
    _check_task_pairs(spec, "demo_approach_scales", lambda s: 0.0 < s <= 1.0, "scales in (0, 1]")
    _check_task_pairs(spec, "task_head_steps", lambda steps: steps >= 1, "at least one step")
    _check_task_pairs(spec, "task_executors", lambda name: True, "an executor each")
    if len({(t, o) for t, o, _ in spec.task_head_options}) < len(spec.task_head_options):
        raise ValueError(f"task_head_options {spec.task_head_options}: each task's option once")
    for task in spec.tasks:
        name = spec.executor_of(task)
        if executor_options(task, spec.max_duration_s, [name])[name].n_action_steps > spec.head_horizon:
            # (and an unknown executor is refused there)
            raise ValueError(f"executor {name} of {task} runs more actions a call than the heads' horizon "
                             f"{spec.head_horizon}")


def _manifest_header(spec: GridSpec, about: dict) -> dict:
    """What a results folder's manifest says of the run: ``about``, this checkout's commit, the
    machine, and the report and blind-search seeds' ranges."""
    report, blind = spec.report_seeds(), DEVELOPMENT_SEEDS.seeds(spec.blind.n_seeds, offset=1000)
    here = git_state()
    return {**about, "commit": here["commit"], "dirty": here["dirty"], "machine": machine(),
            "report_seeds": [report[0], report[-1]], "blind_search_seeds": [blind[0], blind[-1]]}


def _with_needs(names: set[str], by_name: dict[str, Cell], keep: Callable[[str], bool]) -> set[str]:
    """The cells of ``names`` that ``keep`` accepts, and what they need, transitively, as far as
    ``keep`` accepts it."""
    out: set[str] = set()
    stack = list(names)
    while stack:
        name = stack.pop()
        if name in out or not keep(name):
            continue
        out.add(name)
        stack.extend(by_name[name].needs)
    return out


class Grid:
    """The cells of ``spec`` under ``root`` (one folder per task), their state and their run.

    ``results_dir``: where each finished cell's summary goes, and where a cell counts as done
    from when its outputs are not under ``root``; ``about``: what its manifest says of the run
    besides commit and machine (the profile, the command); ``protocol``: the protocol file report
    trials run under (default ``results_dir/protocol.json``); ``device``: where trainings and the
    policies' trials run (not a cell setting: a marker records it); ``prior``: earlier grids'
    results folders, most relevant first, whose recorded run times estimate this grid's until it
    has its own (:mod:`~manipforce_lite.costs`); ``workers``: cores that :meth:`run` fills with
    cells in worker processes (:func:`~manipforce_lite.cluster.run_in_processes`; 1: one cell after
    another in this process), each kind of cell taking the cores ``resources`` gives it
    (:class:`~manipforce_lite.cluster.CellResources`; None: its defaults, a training on 2). Cell
    kinds: :mod:`~manipforce_lite.cells`.

    >>> grid = Grid(spec, "runs/grid/quick", results_dir="data/results/quick")  # doctest: +SKIP
    >>> grid.run(budget_s=2.5 * 3600)                                             # doctest: +SKIP
    >>> grid.tables()["table_i"]                                                  # doctest: +SKIP
    """

    def __init__(self, spec: GridSpec, root: str | Path, results_dir: str | Path | None = None,
                 about: dict | None = None, protocol: str | Path | None = None, device: str = "cpu",
                 prior: str | Path | Sequence[str | Path] | None = None, workers: int = 1,
                 resources: CellResources | None = None):
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self.spec, self.root, self.device, self.workers = spec, Path(root), device, workers
        self.resources = resources
        priors = [] if prior is None else [prior] if isinstance(prior, (str, Path)) else prior
        self.priors = tuple(Path(p) for p in priors)
        self.results_dir = Path(results_dir) if results_dir is not None else None
        self.protocol_path = Path(protocol) if protocol is not None else \
            self.results_dir / "protocol.json" if self.results_dir is not None else None
        self.about = dict(about or {})
        self.progress = False  # a progress bar inside each cell (Grid.run's ``progress``)

    @property
    def records(self) -> CellRecords:
        """The cells' markers and summaries (built on use: ``root`` and ``results_dir`` may be reassigned)."""
        return CellRecords(self.root, self.results_dir)

    # --- the plan ---
    def cells(self) -> list[Cell]:
        """Every cell, each after the cells it needs (:func:`~manipforce_lite.cells.plan_cells`)."""
        return plan_cells(self.spec)

    def task_dir(self, task: str) -> Path:
        return self.root / task

    def stores(self, task: str) -> tuple[Path, Path]:
        """(raw, training) store of ``task``'s demonstrations (what the demos cell writes)."""
        return self.task_dir(task) / "demos.zarr", self.task_dir(task) / "train.zarr"

    def store(self, task: str):
        """``task``'s training store (a RecordingStore)."""
        return RecordingStore.open(self.stores(task)[1])

    def trials_path(self, task: str, method: str) -> Path:
        return self.task_dir(task) / "trials" / f"{method}.csv"

    def settings(self, cell: Cell) -> dict:
        """What a cell's result depends on: its own settings (its kind's) and the stamps of the cells it needs."""
        stamps = {name: marker["stamp"] if (marker := self.marker(name)) else None for name in cell.needs}
        # As the marker holds them (JSON: tuples become lists), so the two compare equal.
        return json.loads(json.dumps({"cell": cell.name, **KINDS[cell.kind].settings(self, cell), "needs": stamps}))

    def marker(self, name: str) -> dict | None:
        """The marker that counts of the cell called ``name``: the summary's (what was measured),
        else the one under ``root``; None if the cell has not run."""
        return self.records.marker(name)

    def is_done(self, cell: Cell) -> bool:
        """Whether the cell's result, with its current settings, is there (under ``root`` or summarized)."""
        marker = self.marker(cell.name)
        return marker is not None and marker["settings"] == self.settings(cell)

    def is_local(self, cell: Cell) -> bool:
        """Whether the cell's outputs, with its current settings, are under ``root`` (what a cell needing it reads)."""
        local, summary = self.records.local(cell.name), self.records.summary(cell.name)
        return local is not None and local["settings"] == self.settings(cell) and \
            (summary is None or summary["stamp"] == local["stamp"])

    def status(self) -> list[tuple[Cell, bool]]:
        """(cell, done) for every cell, in plan order (after :meth:`verify`)."""
        self.verify()
        return [(cell, self.is_done(cell)) for cell in self.cells()]

    # --- pre-registration and tamper evidence ---
    def protocol(self):
        """The grid's :class:`~manipforce_lite.protocol.Protocol`, or None without a protocol file."""
        path = self.protocol_path
        return Protocol.load(path) if path is not None and path.exists() else None

    def check_protocol(self) -> None:
        """ProtocolError unless report trials may run: a protocol file that matches the spec
        (:meth:`~manipforce_lite.protocol.Protocol.check`)."""
        if self.protocol_path is None:
            raise ProtocolError("report trials run only under a committed protocol: give the grid a results_dir "
                                "holding protocol.json, or protocol=<file>")
        Protocol.load(self.protocol_path).check(self.spec, self.protocol_path)

    def verify(self) -> None:
        """:func:`~manipforce_lite.results.verify_results` on ``results_dir`` (nothing without one):
        ResultsError naming a summary file or marker edited, missing or added, or a manifest of another grid."""
        if self.results_dir is not None and self.results_dir.exists():
            verify_results(self.results_dir, {marker_name(c.name): c.name for c in self.cells()}, spec_dict(self.spec))

    def forget(self, names: Collection[str]) -> None:
        """Drop the cells called ``names`` (markers and summaries) and rewrite the manifest, so they
        run again: how a cell in a results folder is redone without reading as tampered with."""
        by_name = {c.name: c for c in self.cells()}
        unknown = set(names) - set(by_name)
        if unknown:
            raise ValueError(f"no cells called {sorted(unknown)} in this grid")
        self.verify()
        for name in names:
            self.records.drop(name, self.summary_files(by_name[name]))
        if self.results_dir is not None and (self.results_dir / "manifest.json").exists():
            self._write_manifest()

    # --- running ---
    def plan(self, only: str | Collection[str] | None = None) -> list[tuple[Cell, bool]]:
        """(cell, fresh) for each cell a :meth:`run` would run, in plan order. Fresh: not done and
        asked for (``only``: a substring of their names, or a collection of names) or needed by
        those, or downstream of a fresh cell. The others rebuild, under ``root`` and keeping
        their stamp, the outputs of a done cell that a fresh cell reads."""
        cells = self.cells()
        by_name = {c.name: c for c in cells}
        if only is not None and not isinstance(only, str):
            unknown = set(only) - set(by_name)
            if unknown:
                raise ValueError(f"no cells called {sorted(unknown)} in this grid (its cells: Grid.cells())")
        asked = {c.name for c in cells if only is None or (only in c.name if isinstance(only, str) else c.name in only)}
        wanted = _with_needs(asked, by_name, lambda name: True)
        fresh: set[str] = set()
        for cell in cells:  # in plan order, so a cell sees whether what it needs is fresh
            if cell.name in wanted and (not self.is_done(cell) or fresh.intersection(cell.needs)):
                fresh.add(cell.name)
        needed = {need for name in fresh for need in by_name[name].needs} - fresh
        rebuild = _with_needs(needed, by_name, lambda name: name not in fresh and not self.is_local(by_name[name]))
        return [(c, c.name in fresh) for c in cells if c.name in fresh or c.name in rebuild]

    def pending(self, only: str | Collection[str] | None = None) -> list[Cell]:
        """The cells a :meth:`run` would run, in plan order (see :meth:`plan`)."""
        return [cell for cell, _ in self.plan(only)]

    def run(self, only: str | Collection[str] | None = None, log: Callable[[str], None] = print,
            budget_s: float | None = None, progress: bool = False, workers: int | None = None) -> list[Cell]:
        """Run the :meth:`pending` cells; returns those that ran. Each finished cell's marker (and
        summary) is written at once, so an interruption loses at most the running cell (not its
        training checkpoints). With ``budget_s``, a cell whose estimate would end past the budget
        is not started (the first always is). ``progress``: a progress bar inside each cell.
        With ``workers`` (default: the grid's) above 1, the cells run in worker processes, as many
        at once as their CPUs fit in that many cores; their progress bars are the workers' own."""
        self.progress = progress
        if (workers or self.workers) > 1:
            from .cluster import CellResources, run_in_processes  # cluster imports grid

            return run_in_processes(self, only, log, n_cpus=workers or self.workers,
                                    resources=self.resources or CellResources(), budget_s=budget_s)
        self.verify()
        todo = self.plan(only)
        if any(KINDS[cell.kind].reports and fresh for cell, fresh in todo):
            self.check_protocol()
        return _run_in_order(self, todo, log, budget_s)

    def run_cell(self, cell: Cell) -> tuple[str, float, dict]:
        """Run one cell's work here (a cluster worker's job), its outputs under ``root``, no marker:
        (the line saying what came out, its run time in s, its provenance)."""
        started = time.perf_counter()
        detail = self._run_cell(cell)
        seconds = time.perf_counter() - started
        where = provenance(KINDS[cell.kind].code_groups, cell.task)
        where["torch_threads"] = torch.get_num_threads()  # floating-point reductions depend on it
        device = resolve_device(self.device)
        if device != "cpu" and KINDS[cell.kind].uses_device(cell):
            where["device"] = f"{device} ({torch.cuda.get_device_name(torch.device(device))})"
        return detail, seconds, where

    def _run_cell(self, cell: Cell) -> str:
        """The cell's work (its kind's ``run``); a line saying what came out."""
        return KINDS[cell.kind].run(self, cell)

    def finish(self, cell: Cell, fresh: bool, settings: dict, detail: str, seconds: float, where: dict) -> str:
        """Record a cell that ran with ``settings``: its marker and, if fresh, its summary, the
        manifest and the tables. A rebuilt cell keeps its summary's stamp (what was measured stays
        valid) and its marker's ``rebuilt`` says which of its summary files came out otherwise
        (:meth:`~manipforce_lite.records.CellRecords.differs_from_summary`: a training is
        reproduced step for step only on the same kind of machine). Returns a line saying so
        ("" for a fresh cell)."""
        kind = KINDS[cell.kind]
        stamp = time.time_ns() if fresh else self.records.summary(cell.name)["stamp"]
        marker = {"settings": settings, "seconds": seconds, "stamp": stamp,
                  "work": {"units": kind.work(self.spec, cell), "unit": kind.unit}, "result": detail,
                  "provenance": where}
        note = ""
        if not fresh:
            files = self.summary_files(cell)
            differs = self.records.differs_from_summary(files)
            marker["rebuilt"] = {"differs_from_summary": differs}
            note = (f"rebuilt, but unlike its summary: {', '.join(differs)}" if differs else
                    f"rebuilt as its summary records ({', '.join(files)} the same)" if files else "")
        self.records.write_local(cell.name, marker)
        if fresh and self.records.summarize(cell.name, self.summary_files(cell), marker):
            self._write_manifest()
            if KINDS[cell.kind].reports:  # the three tables, as far as the grid has got
                self.write_tables()
        return note

    def summary_files(self, cell: Cell) -> list[str]:
        """The cell's small outputs that its summary keeps (paths under ``root``)."""
        return [f"{cell.task}/{f.format(method=cell.method)}" for f in KINDS[cell.kind].summary_files]

    def adopt(self, base_root: str | Path, kinds: Collection[str] = ("demos", "blind", "encoder", "train"),
              same_code: bool = True) -> list[str]:
        """Take another grid's finished cells of ``kinds`` (under ``base_root``: a study's grid, say;
        never report trials) wherever a cell of this grid that is not done has the same settings
        (so the same stamps of the cells it needs) and, with ``same_code``, ran on the code of this
        checkout (each group its kind depends on: what pooling checks). Their outputs (the kind's ``shareable``) are
        hard-linked (the kit replaces files, never writes into them, so neither grid changes the
        other's); their markers, provenance included, are copied and summarized in ``results_dir``.
        Returns the names of the cells taken, in plan order."""
        base, adopted = CellRecords(Path(base_root), None), []
        for cell in self.cells():  # in plan order: a cell's settings hold the stamps of those it needs
            kind, theirs = KINDS[cell.kind], base.local(cell.name)
            if cell.kind not in kinds or not kind.shareable or theirs is None or self.is_done(cell) \
                    or theirs["settings"] != self.settings(cell) \
                    or same_code and theirs.get("provenance", {}).get("code") != cell_code(kind.code_groups, cell.task):
                continue
            for name in (pattern.format(method=cell.method) for pattern in kind.shareable):
                _link(Path(base_root) / cell.task / name, self.task_dir(cell.task) / name)
            self.records.write_local(cell.name, theirs)
            self.records.summarize(cell.name, self.summary_files(cell), theirs)
            adopted.append(cell.name)
        if adopted and self.results_dir is not None:
            self._write_manifest()
        return adopted

    def summarize_local(self) -> list[str]:
        """Summarize in ``results_dir`` the cells done under ``root`` with their current settings that
        it lacks: a run without a results folder, the chapters' (:func:`~manipforce_lite.runner.notebook_grid`)
        say, shipped with the provenance of every cell. Report trials are taken only under the
        committed protocol, as they ran. Returns the names taken, in plan order."""
        if self.results_dir is None:
            raise ValueError("summarize_local needs a results_dir to write the summaries into")
        self.verify()
        cells = [c for c in self.cells() if self.records.summary(c.name) is None and self.is_local(c)]
        if any(KINDS[c.kind].reports for c in cells):
            self.check_protocol()
        for cell in cells:
            self.records.summarize(cell.name, self.summary_files(cell), self.records.local(cell.name))
        if cells:
            self._write_manifest()
        return [c.name for c in cells]

    def take_marker(self, cell: Cell, marker: dict) -> None:
        """Record another grid's ``marker`` as ``cell``'s, under ``root`` and as its summary where the
        grid keeps summaries: for a cell whose outputs here are known to be the ones that marker
        describes (a shipped pack's demonstrations, recorded again: :mod:`manipforce_lite.pack`)."""
        self.records.write_local(cell.name, marker)
        if self.records.summarize(cell.name, self.summary_files(cell), marker):
            self._write_manifest()

    @staticmethod
    def restores(cell: Cell, fresh: bool) -> bool:
        """Whether a planned cell is rebuilt by copying its summary back (a done blind or trials
        cell: its summary is all it writes) rather than by running it."""
        return not fresh and KINDS[cell.kind].restorable

    def restore(self, cell: Cell) -> None:
        """Rebuild a done cell under ``root`` from its summary (see :meth:`restores`)."""
        self.records.restore(cell.name, self.summary_files(cell))

    def _write_manifest(self) -> None:
        """``results_dir/manifest.json`` (:meth:`CellRecords.write_manifest`, :mod:`manipforce_lite.results`)."""
        self.records.write_manifest([c.name for c in self.cells()], _manifest_header(self.spec, self.about),
                                    spec_dict(self.spec))

    # --- cost (manipforce_lite.costs) ---
    def seconds_per_unit(self) -> dict[str, float]:
        """:meth:`~manipforce_lite.costs.CostModel.seconds_per_unit` of this grid's cells."""
        return CostModel(self).seconds_per_unit()

    def estimate_s(self, cell: Cell, rates: dict[str, float] | None = None) -> float:
        """:meth:`~manipforce_lite.costs.CostModel.estimate_s`: a cell's expected run time (s)."""
        return CostModel(self).estimate_s(cell, rates)

    # --- what the cells share ---
    def tool(self, task: str):
        """The ToolParams identified in ``task``'s demonstrations (its policies' F/T compensation)."""
        return ToolParams.from_dict(self.store(task).meta(0)["tool"])

    # --- results (manipforce_lite.report) ---
    def trials(self, task: str, method: str):
        """:func:`~manipforce_lite.report.grid_trials`: a finished trials cell's table, or None."""
        return grid_trials(self, task, method)

    def tables(self) -> dict:
        """Table I, Fig. 7 and Fig. 8 from the trials that have run (:func:`manipforce_lite.report.grid_tables`)."""
        return grid_tables(self)

    def write_tables(self, out_dir: str | Path | None = None, tables: dict | None = None) -> dict[str, Path]:
        """:func:`~manipforce_lite.report.write_grid_tables`: the tables as CSVs and markdown in
        ``out_dir`` (default: ``results_dir``, else the grid's root); their paths."""
        return write_grid_tables(self, out_dir, tables)


def _link(source: Path, target: Path) -> None:
    """``target`` as a hard-linked copy of ``source`` (a file or a folder), replacing what is there;
    copied where the two lie on different filesystems (a shipped pack and a grid elsewhere)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    if source.is_dir():
        shutil.rmtree(target, ignore_errors=True)
        shutil.copytree(source, target, copy_function=_link_or_copy)
    elif source.exists():
        target.unlink(missing_ok=True)
        _link_or_copy(source, target)


def _link_or_copy(source: str | Path, target: str | Path) -> None:
    try:
        os.link(source, target)
    except OSError:  # EXDEV: another filesystem; EPERM: one without hard links
        shutil.copy2(source, target)


def _run_in_order(grid: Grid, todo: list[tuple[Cell, bool]], log: Callable[[str], None],
                  budget_s: float | None) -> list[Cell]:
    """:meth:`Grid.run`'s loop here, one planned cell after another (see there)."""
    ran = []
    started_run = time.perf_counter()
    for k, (cell, fresh) in enumerate(todo):
        rates = grid.seconds_per_unit()
        cost_s = [0.0 if grid.restores(c, f) else grid.estimate_s(c, rates) for c, f in todo[k:]]
        if budget_s is not None and ran and time.perf_counter() - started_run + cost_s[0] > budget_s:
            log(f"stopping before {cell.name}: about {cost_s[0] / 60:.0f} min would pass the budget of "
                f"{budget_s / 3600:.1f} h; run again to continue")
            break
        how = "" if fresh else ", rebuilt from its summary's settings"
        log(f"[{k + 1}/{len(todo)}] {cell.name} (about {cost_s[0] / 60:.0f} min; {sum(cost_s) / 3600:.1f} h "
            f"left with it{how})")
        if grid.restores(cell, fresh):
            grid.restore(cell)
            log("    restored from the summary")
        else:
            settings = grid.settings(cell)
            detail, seconds, where = grid.run_cell(cell)
            note = grid.finish(cell, fresh, settings, detail, seconds, where)
            log(f"    done in {seconds:.0f} s: {detail}")
            if note:
                log(f"    {note}")
        ran.append(cell)
    return ran
