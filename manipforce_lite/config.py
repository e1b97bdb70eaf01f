"""Run profiles and the kit's paths.

A profile sets every size that decides how long a chapter runs, so the same notebook proves
its code paths in seconds (``smoke``, used by ``make test``), shows real trends in minutes
(``quick``, used by ``make reproduce``), fits each chapter into a lab class on quick's shipped
trainings (``class``) or runs at paper scale (``full``). Each chapter owns
one small dataclass of sizes; a :class:`Profile` bundles them with a seed.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path

__all__ = ["GravitySizes", "TrackingSizes", "DemoSizes", "TrainSizes", "EvalSizes", "Recipe", "Profile",
           "PROFILES", "get_profile", "repo_root", "hardware_dir", "data_dir", "runs_dir", "SeedRange",
           "DEMO_SEEDS", "DEVELOPMENT_SEEDS", "REPORT_SEEDS", "RETIRED_SEEDS", "SEED_RANGES"]


@dataclass(frozen=True)
class SeedRange:
    """A block of episode seeds kept for one purpose.

    Attributes:
        name: what the seeds are for.
        start: the first seed. size: how many seeds the block holds.
    """

    name: str
    start: int
    size: int

    def seeds(self, n: int, offset: int = 0) -> list[int]:
        """``n`` seeds of the block from ``start + offset``; ValueError past the block's end (the
        next block's seeds are someone else's)."""
        if n < 0 or offset < 0 or offset + n > self.size:
            raise ValueError(f"{self.name} seeds hold {self.size} seeds from {self.start}: "
                             f"{n} from offset {offset} do not fit")
        return list(range(self.start + offset, self.start + offset + n))

    def __contains__(self, seed: int) -> bool:
        return self.start <= seed < self.start + self.size


# The seeds protocol. Every episode of the kit (a task's randomization, the expert's variation,
# the sensors' noise) derives from its seed, so disjoint blocks keep purposes apart:
#   DEMO_SEEDS         recorded demonstrations (training data)
#   DEVELOPMENT_SEEDS  tuning and debugging: a design change (a task, an expert, a model, a
#                      blind script's search) is judged here, and so are the notebooks'
#                      exploratory cells (notebook 03's expert check, notebook 08's examples)
#   REPORT_SEEDS       the tables of notebook 08 and the README, and nothing else: never looked
#                      at while tuning, and run only under a committed protocol
#                      (manipforce_lite.protocol). Each profile reports on its own part of it.
#   RETIRED_SEEDS      report seeds that were looked at before a design was final: only an
#                      archive registered after the fact may hold results on them.
DEMO_SEEDS = SeedRange("demonstration", 0, 50_000)
DEVELOPMENT_SEEDS = SeedRange("development", 50_000, 50_000)
REPORT_SEEDS = SeedRange("report", 901_000, 99_000)
RETIRED_SEEDS = (
    # Reported the tasks of earlier versions and were looked at while they were redesigned.
    SeedRange("retired report (earlier task versions)", 100_000, 1_000),
    # Quick's gear results on 900000-900019 were committed before the full profile's sizes were cut
    # and its frozen-encoder recipe adopted, so the full grid on them reran results already seen.
    SeedRange("retired report (seen before the design was final)", 900_000, 1_000),
)
SEED_RANGES = (DEMO_SEEDS, DEVELOPMENT_SEEDS, REPORT_SEEDS)


@dataclass(frozen=True)
class GravitySizes:
    """Sizes of chapter 01 (gravity compensation).

    Attributes:
        n_calibration_poses: static poses used to identify the tool (>= 3 non-collinear ones).
        hold_s: how long the device rests in each pose, seconds.
        move_s: how long each move between poses takes, seconds.
    """

    n_calibration_poses: int
    hold_s: float
    move_s: float

    def __post_init__(self) -> None:
        if self.n_calibration_poses < 3:
            raise ValueError(f"n_calibration_poses must be >= 3, got {self.n_calibration_poses}")
        if self.hold_s <= 0 or self.move_s <= 0:
            raise ValueError(f"hold_s and move_s must be positive, got {self.hold_s}, {self.move_s}")


@dataclass(frozen=True)
class TrackingSizes:
    """Sizes of chapter 02 (ArUco calibration and tracking).

    Attributes:
        n_calibration_views: ChArUco images for the tracker's intrinsics (>= 5).
        duration_s: length of the tracked path at 30 Hz, seconds.
        n_waypoints: poses the path visits.
    """

    n_calibration_views: int
    duration_s: float
    n_waypoints: int

    def __post_init__(self) -> None:
        if self.n_calibration_views < 5:
            raise ValueError(f"n_calibration_views must be >= 5, got {self.n_calibration_views}")
        if self.duration_s <= 0 or self.n_waypoints < 2:
            raise ValueError(f"need duration_s > 0 and n_waypoints >= 2, got {self.duration_s}, {self.n_waypoints}")


@dataclass(frozen=True)
class DemoSizes:
    """Sizes of chapter 03 (demonstrations).

    Attributes:
        n_demos: demonstrations recorded per task (the paper: about 100).
        n_success_seeds: seeds the expert runs on, unrecorded, for its success rate.
        wrist_px: wrist image size, and the lite model's input (quick and full: 64; the paper: 256).
        dart_amplitude_m, dart_amplitude_deg, dart_fraction: noise injected into the demonstrator's
            executed target while it records, so demonstrations show recovery (DART): the RMS size of
            each perturbation's translation (m) and rotation (deg), and the fraction of the time
            perturbed (:class:`~manipforce_lite.sim.collect.TargetNoise`; zero: none).
    """

    n_demos: int
    n_success_seeds: int
    wrist_px: int
    dart_amplitude_m: float = 0.0
    dart_amplitude_deg: float = 0.0
    dart_fraction: float = 0.0

    def __post_init__(self) -> None:
        if self.n_demos < 1 or self.n_success_seeds < 1 or self.wrist_px < 16 or self.dart_amplitude_m < 0 \
                or self.dart_amplitude_deg < 0 or not 0 <= self.dart_fraction <= 1:
            raise ValueError(f"invalid demonstration sizes: {self}")

    def target_noise(self):
        """The DART noise of these sizes, a :class:`~manipforce_lite.sim.collect.TargetNoise`."""
        from .sim.collect import TargetNoise

        return TargetNoise(self.dart_amplitude_m, self.dart_amplitude_deg, self.dart_fraction)


@dataclass(frozen=True)
class TrainSizes:
    """Sizes of chapters 06-07 (training, ablations), the experiment grid's trainings.

    Attributes:
        steps, batch_size: optimizer steps and windows per step (the official code: 64) of each task's
            one end-to-end RGB-only run, whose image encoder every policy keeps frozen.
        lr: peak learning rate (the official code: 1e-4, over far more steps).
        warmup_steps: linear warm-up before the cosine decay.
        n_training_seeds: how many times FMT and RGB-only are trained, from different seeds, so
            their spread across training runs can be reported (1: no spread).
        n_variant_training_seeds: the same for the ``rgb_proprio`` check, the ablations and the rates
            (each contrast with FMT is then stratified by training seed).
        head_steps, head_batch_size: every policy (FMT, RGB-only, the checks and the ablations),
            trained on that frozen encoder (its features cached): the fusion, the F/T encoder and
            a lighter head only (``manipforce_lite.grid``).
    """

    steps: int
    batch_size: int
    lr: float
    warmup_steps: int
    n_training_seeds: int = 1
    n_variant_training_seeds: int = 1
    head_steps: int = 2000
    head_batch_size: int = 64

    def __post_init__(self) -> None:
        if min(self.steps, self.batch_size, self.n_training_seeds, self.n_variant_training_seeds, self.head_steps,
               self.head_batch_size) < 1 \
                or self.lr <= 0 or self.warmup_steps < 0:
            raise ValueError(f"invalid training sizes: {self}")


@dataclass(frozen=True)
class EvalSizes:
    """Sizes of chapter 08 (evaluation in MuJoCo).

    Attributes:
        n_trials: report seeds of every method of the grid (Table I's, the ablations, the rates, the
            blind script, the expert), the same ones, so contrasts are paired (the paper: 20 per task).
        n_diagnostic_trials: report seeds of each force-use diagnostic (the first of Table I's).
        max_duration_s: time limit of a trial, seconds.
        n_blind_points: open-loop scripts the blind search tries (Sobol points of the family).
        n_blind_first_seeds: development seeds every point runs on.
        n_blind_keep, n_blind_seeds: the best points rerun on this many development seeds.
        n_blind_prefixes: smaller searches measured inside the search (the first n points each,
            their ``n_blind_keep`` best rerun too), so the report says how the best found grew.
        report_start: the first report seed (``n_trials`` from it, in :data:`REPORT_SEEDS`); each
            profile has its own, so no profile's results are seen before another's report.
    """

    n_trials: int
    n_diagnostic_trials: int
    max_duration_s: float
    n_blind_points: int = 128
    n_blind_first_seeds: int = 4
    n_blind_keep: int = 16
    n_blind_seeds: int = 16
    n_blind_prefixes: tuple[int, ...] = ()
    report_start: int = 901_000

    def __post_init__(self) -> None:
        if self.report_start not in REPORT_SEEDS or self.report_start + self.n_trials - 1 not in REPORT_SEEDS:
            raise ValueError(f"report seeds {self.report_start}.. ({self.n_trials}) must lie in {REPORT_SEEDS}")
        if min(self.n_trials, self.n_diagnostic_trials, self.n_blind_points,
               self.n_blind_first_seeds, self.n_blind_keep) < 1 or self.max_duration_s <= 0 \
                or self.n_blind_seeds < self.n_blind_first_seeds \
                or any(not self.n_blind_keep <= n < self.n_blind_points for n in self.n_blind_prefixes):
            raise ValueError(f"invalid evaluation sizes: {self}")


@dataclass(frozen=True)
class Recipe:
    """How a profile's policies are trained and executed beyond its sizes: the levers of
    :class:`~manipforce_lite.grid.GridSpec` a recipe chooses on development seeds
    (``docs/results.md``, "Choosing the recipe"), the same for every method of a task. The defaults
    are the kit's first recipe; a profile that departs from them says why beside the value.

    Attributes:
        executor, task_executors: how every method's trials are executed, and per task
            (``GridSpec.executor``, ``task_executors``).
        head_horizon, head_ft_patch: actions predicted, F/T samples per token.
        head_action_quantile, head_action_mu, head_event_repeats: the action range's quantile and
            compander, the event-weighted windows (``GridSpec.head_<name>``); ``task_head_options``
            the same per task; ``task_head_steps`` a task's head steps.
        ft_windows_s, fine_tune_tasks, anchored_tasks: per task, the F/T window, end-to-end
            fine-tuning and anchored actions.
        demo_approach_scales: per task, the demonstrator's pace where the first contact may begin.
    """

    executor: str = "replan_8"
    task_executors: tuple[tuple[str, str], ...] = ()
    head_horizon: int = 8
    head_ft_patch: int = 1
    head_action_quantile: float = 0.0
    head_action_mu: float = 0.0
    head_event_repeats: int = 0
    task_head_options: tuple[tuple[str, str, float], ...] = ()
    task_head_steps: tuple[tuple[str, int], ...] = ()
    ft_windows_s: tuple[tuple[str, float], ...] = ()
    fine_tune_tasks: tuple[str, ...] = ()
    anchored_tasks: tuple[str, ...] = ()
    demo_approach_scales: tuple[tuple[str, float], ...] = ()

    def grid_fields(self) -> dict:
        """These levers as GridSpec fields (their names are the same); validated there."""
        return dataclasses.asdict(self)


MAIN_TASK = "gear_assembly"  # the task `make reproduce` walks through every chapter


@dataclass(frozen=True)
class Profile:
    """A named set of sizes with the seed every random draw of a run derives from."""

    name: str
    seed: int
    gravity: GravitySizes
    tracking: TrackingSizes
    demos: DemoSizes
    training: TrainSizes
    evaluation: EvalSizes
    tasks: tuple[str, ...] = (MAIN_TASK,)  # what `reproduce` runs: every chapter on the first, 03-08 on the rest
    # The experiment grid (manipforce_lite.grid): Table I on ``tasks``, the ablations of Fig. 7
    # on ``ablation_tasks`` and the F/T rates of Fig. 8 on ``rate_tasks``.
    ablation_tasks: tuple[str, ...] = ()
    rate_tasks: tuple[str, ...] = ()
    recipe: Recipe = Recipe()
    # How the chapters run the grid's cells (runner.notebook_grid): ``workers`` of them at once, in
    # worker processes, a training taking ``train_cpus`` of those cores. Neither is a cell setting:
    # a cell's marker records its torch threads.
    workers: int = 1
    train_cpus: int = 2

    def __post_init__(self) -> None:
        if self.workers < 1 or self.train_cpus < 1:
            raise ValueError(f"profile {self.name!r}: workers and train_cpus must be at least 1, "
                             f"got {self.workers} and {self.train_cpus}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


_QUICK = Profile("quick", seed=0,
                 gravity=GravitySizes(n_calibration_poses=8, hold_s=1.0, move_s=1.5),
                 tracking=TrackingSizes(n_calibration_views=30, duration_s=12.0, n_waypoints=8),
                 demos=DemoSizes(n_demos=60, n_success_seeds=50, wrist_px=64),
                 training=TrainSizes(steps=4000, batch_size=32, lr=3e-4, warmup_steps=200),
                 evaluation=EvalSizes(n_trials=20, n_diagnostic_trials=20, max_duration_s=12.0, report_start=902_000),
                 ablation_tasks=(MAIN_TASK,), rate_tasks=(MAIN_TASK,),
                 # Two cells at once on 2 cores, two heads side by side on one thread each: 1.35 times the
                 # heads an hour on gear (benchmarks/bench_heads_side_by_side.py), two trials cells twice
                 # the trials (benchmarks/bench_rollout.py); the smoke profile's cells take seconds, less
                 # than starting a worker does.
                 workers=2, train_cpus=1)

PROFILES: dict[str, Profile] = {
    "smoke": Profile("smoke", seed=0,
                     gravity=GravitySizes(n_calibration_poses=4, hold_s=0.6, move_s=0.8),
                     tracking=TrackingSizes(n_calibration_views=8, duration_s=2.0, n_waypoints=3),
                     demos=DemoSizes(n_demos=2, n_success_seeds=4, wrist_px=64),
                     training=TrainSizes(steps=4, batch_size=4, lr=3e-4, warmup_steps=1,
                                         head_steps=2, head_batch_size=4),
                     evaluation=EvalSizes(n_trials=1, n_diagnostic_trials=1, max_duration_s=0.5,
                                          n_blind_points=2, n_blind_first_seeds=1, n_blind_keep=1, n_blind_seeds=1,
                                          report_start=903_000),
                     ablation_tasks=(MAIN_TASK,), rate_tasks=(MAIN_TASK,)),
    "quick": _QUICK,
    # Quick's demonstrations and trainings, taken from a pack of quick's trained gear cells that the kit
    # ships (data/packs/class, manipforce_lite.pack) so that each chapter run alone fits a lab class: a
    # class records the demonstrations (03) and runs every trial itself, on report seeds of its own. Its
    # blind search and its F/T diagnostics are half quick's, so chapter 08 alone fits the class too.
    "class": dataclasses.replace(_QUICK, name="class", evaluation=EvalSizes(
        n_trials=20, n_diagnostic_trials=10, max_duration_s=12.0, n_blind_points=64, n_blind_keep=8,
        report_start=904_000)),
    # Quick's sizes on every task, every policy from three training seeds and 50 report seeds (150 pairs per
    # contrast: an exact McNemar test then detects a difference of 0.2 in success rates with about 80 %
    # power at the discordance the tasks show); the paper's 100 demonstrations at 256 px and end-to-end
    # training of every variant would take days here.
    "full": Profile("full", seed=0,
                    gravity=GravitySizes(n_calibration_poses=24, hold_s=2.0, move_s=2.0),
                    tracking=TrackingSizes(n_calibration_views=60, duration_s=40.0, n_waypoints=24),
                    demos=DemoSizes(n_demos=60, n_success_seeds=200, wrist_px=64),
                    training=TrainSizes(steps=4000, batch_size=32, lr=3e-4, warmup_steps=200,
                                        n_training_seeds=3, n_variant_training_seeds=3),
                    # The blind script searched at 8 times quick's points, its second stage on twice the
                    # seeds: a 256-point search already found scripts 2-3 times as good as 128 points did.
                    evaluation=EvalSizes(n_trials=50, n_diagnostic_trials=20, max_duration_s=15.0,
                                         n_blind_points=1024, n_blind_seeds=32, n_blind_prefixes=(128, 256, 512),
                                         report_start=901_000),
                    tasks=(MAIN_TASK, "lan_plug_insertion", "open_lid", "battery_insertion", "box_flipping",
                           "battery_disassembly"),
                    # Fig. 7's tasks (gear, box flipping, open lid); Fig. 8's rates on those and the plug, box
                    # flipping its control case (slow forces).
                    ablation_tasks=(MAIN_TASK, "box_flipping", "open_lid"),
                    rate_tasks=(MAIN_TASK, "box_flipping", "open_lid", "lan_plug_insertion"),
                    # As its registered grid runs (`grid --profile full --workers 2`): a training alone on 2 cores.
                    workers=2,
                    # Chosen on development seeds 52000-52039, every method alike (docs/results.md, "Choosing
                    # the recipe"); gear, the LAN plug, open lid and box flipping keep the first recipe: no
                    # lever measured raised FMT there (open lid: 37/40 with steps, 0/40 anchored; box
                    # flipping: 4/40 with steps, 0-4/40 with every lever).
                    recipe=Recipe(
                        # Battery insertion: the companded action range keeps the press's small steps and
                        # the eased press at the click; with 4000 head steps FMT seats 10/40 under replan_8,
                        # against 0/40 with the first recipe and RGB-only's 0/40.
                        task_head_options=(("battery_insertion", "action_mu", 20.0),),
                        task_head_steps=(("battery_insertion", 4000),),
                        # Battery disassembly: each chunk states the press on the floor itself, so FMT stops
                        # on it: 9/40, against 1/40 with steps (28 trays overloaded) and RGB-only's 0/40.
                        anchored_tasks=("battery_disassembly",))),
}


def get_profile(name: str, seed: int | None = None) -> Profile:
    """The profile called ``name`` ('smoke', 'quick', 'class' or 'full'), with ``seed`` if given."""
    try:
        profile = PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown profile {name!r}; choose one of {sorted(PROFILES)}") from None
    return profile if seed is None else dataclasses.replace(profile, seed=int(seed))


def repo_root() -> Path:
    """The kit's checkout (the folder holding notebooks/, hardware/, data/)."""
    return Path(__file__).resolve().parents[1]


def hardware_dir() -> Path:
    """hardware/ of the checkout, or $MANIPFORCE_HARDWARE_DIR for a rig of your own."""
    return Path(os.environ.get("MANIPFORCE_HARDWARE_DIR", repo_root() / "hardware"))


def data_dir() -> Path:
    """data/: small sample data shipped with the kit."""
    return repo_root() / "data"




def runs_dir(profile: str | Profile, task: str = MAIN_TASK) -> Path:
    """Where executed notebooks, figures and results go: runs/<profile>/ for the main task,
    runs/<profile>/<task>/ for each other task ($MANIPFORCE_RUNS_DIR replaces runs/)."""
    name = profile.name if isinstance(profile, Profile) else str(profile)
    folder = Path(os.environ.get("MANIPFORCE_RUNS_DIR", repo_root() / "runs")) / name
    return folder if task == MAIN_TASK else folder / task
