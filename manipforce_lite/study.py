"""Development-seed studies of the recipe: the same trained policies run under several executors.

A study never touches report seeds: it is how a recipe is chosen before a protocol is
registered (``manipforce_lite.protocol``). The policies are a grid's (:class:`~manipforce_lite.
grid.Grid` trains them deterministically: ``Grid.run(only=[...train cells])`` on a machine
that lacks them), each executor a :class:`~manipforce_lite.sim.rollout.RolloutSpec`. Every
(task, policy, executor) runs on the same development seeds, so executors compare paired,
and its trials go to ``out_dir/<task>/<policy>/<executor>.csv`` beside the spec they ran
under (``.json``): a rerun skips what has run under the same spec, so a study resumes where
it stopped and reruns what changed.

>>> options = executor_options("gear_assembly", max_duration_s=15.0)            # doctest: +SKIP
>>> run_executor_study(grid, ["gear_assembly"], ["fmt_seed0"], options,
...                    DEVELOPMENT_SEEDS.seeds(40, offset=2000), "runs/study/executor")  # doctest: +SKIP
>>> executor_table("runs/study/executor", baseline="replan_8")                   # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from pathlib import Path

import pandas as pd

from .baselines import blind_policy, load_blind_script
from .config import DEVELOPMENT_SEEDS
from .evaluate import evaluate_policy, paired_contrast, summarize
from .files import write_bytes_atomic, write_json_atomic
from .grid import Grid
from .model import load_policy
from .protocol import spec_dict
from .provenance import sha256_file
from .sim.collect import Collector, RecorderSpec, TargetNoise
from .sim.env import RolloutSpec
from .sim.rollout import EXECUTOR_OPTIONS, executor_options
from .sim.tasks import get_task

__all__ = ["EXECUTOR_OPTIONS", "RECIPES", "executor_options", "recipe_spec", "fork_grid",
           "demonstrator_under_noise", "run_executor_study", "executor_table", "recipe_table", "markdown_study"]

# The recipe's levers, each one change of the grid's spec that trains every policy alike (FMT and
# RGB-only): demonstrations that show recovery (DART) or more of them, a longer action horizon, longer
# head training, a longer F/T window, the image encoder fine-tuned with the head; and one lever of
# cost, F/T tokens of 4 samples (a cheaper FMT head where a long window's samples dominate the
# tokens; RGB-only, which has no F/T tokens, trains as before), and with it 1200 head steps, not 2000
# (together about a third of a head's time, if it trains as well); and the F/T window's padded samples
# zeroed (the slots before the stream's first sample, which otherwise repeat it); and the heads'
# action range from the 1 % and 99 % quantiles of the demonstrated steps, not their extremes (on
# battery insertion 1-2 frames an episode, the press eased in one frame at the click, move the
# commanded target 1-6 mm along the cell's axis against the 0.05 mm a frame of the press, so the
# min-max range left the press 1.7 % of it; the steps beyond are clipped); and the same steps companded
# instead of clipped (on battery insertion mu = 20 spreads the press's steps along the cell's axis
# over 9.5 % of the range, against 1.1 % min-max and 26 % clipped, and keeps the eased press, 1-6 mm
# in a frame, which the clip cuts to 0.16 mm); and the windows from 1 s before each demonstration's
# decisive event to the end of its answer drawn 4 extra times an epoch (on battery insertion about
# 1.4 s of a 10 s demonstration: the press into the click and the ease after it, where FMT, which
# sees the click in every trial, presses on); and those two together (the companded press reaches
# the click, the weighted windows teach what follows it). DART's noise is one
# the demonstrator still meets on demonstration seeds 0-9 of the tasks it is most sensitive on (the
# expert with it, against without: battery insertion 7/10 and 7/10, box flipping 7/10 and 10/10, open
# lid 10/10 and 10/10; 0.5 deg of rotation broke battery insertion, 3/10): 1 mm, no rotation, 30 % of
# the time. And battery disassembly's demonstrator paced for a policy that runs each 8-frame chunk
# (267 ms) open loop: its descent in the gap at 0.4 of its own 8-12 mm/s, so a chunk that starts just
# above the floor carries the blade 0.9-1.3 mm past it (1.3-1.9 N through the hand's 1500 N/m), not
# 2.1-3.2 mm (3-5 N), against a floor limit of 2-4 N; on demonstration seeds 0-59 it still succeeds
# 60/60, its longest demonstration 11.2 s of the 15 s limit (8.1 s at its own pace). And each action
# the commanded target of its frame in the TCP frame tracked when the chunk was planned, not a step
# of it (the anchored actions of UMI's relative trajectories, on the commanded target): in contact the
# target leads the tool by the press (a 2 N press through the hand's 1500 N/m: 1.3 mm), which a
# chunk of steps states only as their sum, and a chunk's steps, accumulated chunk after chunk, never
# see the lead they add up to; an anchored chunk states the press itself, and FMT, which feels it,
# can correct it every chunk. And both together on battery disassembly, whose anchored heads stop
# short of the floor where the step-wise ones overloaded it.
RECIPES = {
    "current": {},
    "dart": {"demo_noise": {"amplitude_m": 0.001, "amplitude_deg": 0.0, "fraction": 0.3}},
    "demos_100": {"n_demos": 100},
    "horizon16": {"head_horizon": 16},
    "ft_patch_4": {"head_ft_patch": 4},
    "ft_patch_4_steps_1200": {"head_ft_patch": 4, "head": {"steps": 1200}},
    "ft_pad_mask": {"head_mask_ft_padding": True},
    "robust_actions": {"head_action_quantile": 0.01},
    "companded_actions": {"head_action_mu": 20.0},
    "event_windows": {"head_event_repeats": 4},
    "companded_event_windows": {"head_action_mu": 20.0, "head_event_repeats": 4},
    "head_steps_4000": {"head": {"steps": 4000}},
    "companded_steps_4000": {"head_action_mu": 20.0, "head": {"steps": 4000}},
    "ft_window_1s": {"ft_windows_s": 1.0},
    "fine_tune": {"fine_tune_tasks": True},
    "slow_approach": {"demo_approach_scales": {"battery_disassembly": 0.4}},
    "anchored_actions": {"anchored_tasks": True},
    "anchored_slow_approach": {"anchored_tasks": True, "demo_approach_scales": {"battery_disassembly": 0.4}},
}


def recipe_spec(base, name: str):
    """``base`` (a GridSpec) with the lever :data:`RECIPES` names: nested fields are replaced field
    by field (``head.steps``), a per-task lever applies to every task of ``base``."""
    if name not in RECIPES:
        raise ValueError(f"unknown recipe {name!r}; choose among {sorted(RECIPES)}")
    changes = {}
    for field, value in RECIPES[name].items():
        if field == "head":
            value = dataclasses.replace(base.head, **value)
        elif field == "demo_noise":
            value = TargetNoise(**value)
        elif field == "ft_windows_s":
            value = tuple((task, float(value)) for task in base.tasks)
        elif field in ("fine_tune_tasks", "anchored_tasks"):  # every task of the base
            value = tuple(base.tasks)
        elif field == "demo_approach_scales":  # only where the task is the base's
            value = tuple((task, float(v)) for task, v in value.items() if task in base.tasks)
        changes[field] = value
    return dataclasses.replace(base, **changes)


def demonstrator_under_noise(task: str, noises: dict, seeds: Sequence[int]):
    """How often the demonstrator still succeeds with DART noise on its executed target: one row
    per named :class:`~manipforce_lite.sim.collect.TargetNoise` of ``noises`` (None: without),
    with successes of ``seeds`` (demonstration seeds: what a recording would keep) and what broke
    in the others (pandas DataFrame)."""
    rows = []
    with Collector(get_task(task), None) as collector:
        for name, noise in noises.items():
            results = [collector.run(int(seed), noise) for seed in seeds]
            broken = [r.events.get("damage") or "unplaced" for r in results if not r.success]
            rows.append({"task": task, "noise": name, "successes": sum(r.success for r in results),
                         "trials": len(results), "failures": "; ".join(f"{k} {broken.count(k)}" for k in sorted(set(broken)))})
    return pd.DataFrame(rows)


def fork_grid(base, spec, root: str | Path):
    """A :class:`~manipforce_lite.grid.Grid` of ``spec`` under ``root`` that starts from ``base``'s
    finished demonstrations and encoders wherever its own cells have the same settings: their
    outputs and markers are hard-linked (the kit replaces files, never writes into them, so
    neither grid changes the other's), and a lever on the heads retrains only the heads. Its run
    times are estimated from ``base``'s measured ones, then from ``base``'s own priors."""
    if Path(root).resolve() == base.root.resolve():
        raise ValueError(f"{root}: a fork needs a folder of its own, not its base's")
    grid = Grid(spec, root, prior=(base.root, *base.priors))
    grid.adopt(base.root, kinds=("demos", "encoder"), same_code=False)  # a lever's study, not a report
    return grid


def run_executor_study(grid, tasks: Sequence[str], methods: Sequence[str], options: dict[str, RolloutSpec] | Callable,
                       seeds: Sequence[int], out_dir: str | Path, n_envs: int = 1, inference_batch: int | None = None,
                       log: Callable[[str], None] = print, progress: bool = False) -> list[Path]:
    """Run each trained policy ``methods`` (``<variant>_seed<k>``, the grid's train cells) of each
    task under each executor on ``seeds`` (development seeds only: ValueError otherwise), with
    :func:`~manipforce_lite.evaluate.evaluate_policy`'s timing columns. ``options``: a dict of
    named specs, or a function of the task giving one (:func:`executor_options`). ``n_envs``:
    trials run at once, their inference batched (a study's results are those of its ``n_envs``,
    or, with ``inference_batch``, of that padding whatever ``n_envs``: ``evaluate_policy``).
    The method ``blind`` is the grid's searched open-loop script (its blind cell), run one trial
    at a time, the baseline beside the policies on the same seeds. Returns the trials files
    written or found; a policy the grid has not trained is an error naming its cell."""
    outside = [s for s in seeds if s not in DEVELOPMENT_SEEDS]
    if outside:
        raise ValueError(f"a study runs on development seeds only ({DEVELOPMENT_SEEDS}); got {outside[:5]}")
    out_dir, written = Path(out_dir), []
    for task in tasks:
        specs = options(task) if callable(options) else options
        collectors = []  # the task's scenes, for every policy and executor, compiled when first needed
        for method in methods:
            blind = method == "blind"  # the grid's searched open-loop script: it observes nothing, one trial at a time
            folder = grid.task_dir(task) / ("blind.json" if blind else f"{method}/policy")
            if not (folder if blind else folder / "config.json").exists():
                cell = f"{task}/blind" if blind else f"{task}/train/{method}"
                raise FileNotFoundError(f"{folder}: not there; run its cell first: Grid.run(only=['{cell}'])")
            policy = None
            for name, spec in specs.items():
                path = out_dir / task / method / f"{name}.csv"
                # The policy by where it lies in the grid and by content (its config holds its weights' sha256), so
                # a study's trials stay current when the grid's folder moves and run again when the policy changes.
                about = {"task": task, "method": method, "executor": name, "seeds": [int(s) for s in seeds],
                         "spec": spec_dict(spec), "policy": str(folder.relative_to(grid.root)),
                         "policy_sha256": sha256_file(folder if blind else folder / "config.json")}
                # With padding, it decides the results, not the trials at once.
                about.update({"inference_batch": inference_batch} if inference_batch is not None and not blind
                             else {"n_envs": 1 if blind else n_envs})
                info = path.with_suffix(".json")
                if path.exists() and info.exists() and {k: v for k, v in json.loads(info.read_text()).items()
                                                        if k != "seconds"} == about:
                    written.append(path)
                    continue
                if blind:
                    script = blind_policy(load_blind_script(task, folder), spec.n_action_steps)
                    trials = evaluate_policy(script, task, seeds, grid.tool(task), spec, timing=True, progress=progress)
                else:
                    policy = policy or load_policy(folder).eval()
                    collectors = _scenes(collectors, task, policy.config.image_px, min(n_envs, len(seeds)))
                    trials = evaluate_policy(policy, task, seeds, grid.tool(task), spec, timing=True,
                                             collectors=collectors, inference_batch=inference_batch, progress=progress)
                write_bytes_atomic(path, trials.to_csv(index=False).encode())
                write_json_atomic(info, {**about, "seconds": float(trials["wall_s"].sum())})
                log(f"{task} {method} {name}: {int(trials['success'].sum())}/{len(trials)}, "
                    f"{trials['wall_s'].mean():.1f} s per trial")
                written.append(path)
        for collector in collectors:
            collector.close()
    return written


def _scenes(collectors: list, task: str, wrist_px: int, n: int) -> list:
    """``collectors`` if they render ``wrist_px`` images, else ``n`` new scenes of ``task`` that do
    (the old ones closed)."""
    if collectors and collectors[0].recorder.wrist_px == wrist_px:
        return collectors
    for collector in collectors:
        collector.close()
    return [Collector(get_task(task), RecorderSpec(wrist_px=wrist_px)) for _ in range(n)]


def executor_table(out_dir: str | Path, baseline: str = "replan_8"):
    """One row per (task, method, executor) of a study's trials (pandas DataFrame): successes,
    rate and Wilson 95 % interval, damage counts, per-trial seconds (wall clock, of them in the
    policy's calls) and policy calls, and the exact McNemar test against ``baseline`` on the
    same seeds (``difference_vs_baseline``, ``p_vs_baseline``; empty where it has not run)."""
    rows, out_dir = [], Path(out_dir)
    for path in sorted(out_dir.glob("*/*/*.csv")):
        task, method, name = path.parent.parent.name, path.parent.name, path.stem
        trials = pd.read_csv(path)
        s = summarize(trials)
        row = {"task": task, "method": method, "executor": name, "successes": s["successes"], "trials": s["trials"],
               "success_rate": s["success_rate"], "ci95_low": s["ci95_low"], "ci95_high": s["ci95_high"],
               "damage": "; ".join(f"{k} {v}" for k, v in sorted(s["damage"].items())),
               "wall_s_per_trial": float(trials["wall_s"].mean()),
               "inference_s_per_trial": float(trials["inference_s"].mean()),
               "policy_calls_per_trial": float(trials["policy_calls"].mean()),
               "difference_vs_baseline": None, "p_vs_baseline": None}
        reference = path.with_name(f"{baseline}.csv")
        if name != baseline and reference.exists():
            contrast = paired_contrast(trials, pd.read_csv(reference))
            row["difference_vs_baseline"] = contrast["rate_a"] - contrast["rate_b"]
            row["p_vs_baseline"] = contrast["p_value"]
        rows.append(row)
    order = {name: k for k, name in enumerate(EXECUTOR_OPTIONS)}
    table = pd.DataFrame(rows)
    if len(table):
        table = table.sort_values(["task", "method", "executor"], key=lambda c: c.map(order).fillna(99)
                                  if c.name == "executor" else c, kind="stable").reset_index(drop=True)
    return table


def recipe_table(out_dirs: dict[str, str | Path], executor: str = "replan_8", baseline: str = "current"):
    """:func:`executor_table`'s rows of one ``executor`` for each recipe's study (``out_dirs``:
    recipe name -> its trials folder), with a ``recipe`` column; ``difference_vs_baseline`` and
    ``p_vs_baseline`` contrast each with the ``baseline`` recipe's policy of the same task and
    method, on the same seeds."""
    rows = []
    for recipe, folder in out_dirs.items():
        table = executor_table(folder)
        if not len(table):
            continue
        for _, row in table[table["executor"] == executor].iterrows():
            row = {"recipe": recipe, **row.to_dict(), "difference_vs_baseline": None, "p_vs_baseline": None}
            mine = Path(folder) / row["task"] / row["method"] / f"{executor}.csv"
            theirs = Path(out_dirs.get(baseline, "")) / row["task"] / row["method"] / f"{executor}.csv"
            if recipe != baseline and baseline in out_dirs and theirs.exists():
                contrast = paired_contrast(pd.read_csv(mine), pd.read_csv(theirs))
                row["difference_vs_baseline"] = contrast["rate_a"] - contrast["rate_b"]
                row["p_vs_baseline"] = contrast["p_value"]
            rows.append(row)
    return pd.DataFrame(rows)


def markdown_study(table, methods: Sequence[str] = ("fmt_seed0", "rgb_only_seed0")) -> str:
    """An :func:`executor_table` (or :func:`recipe_table`) as one markdown table: a row per task
    and executor (and recipe), per method its successes, the McNemar p-value against the
    baseline, the damage and the seconds per trial (of them in the policy's calls)."""
    keys = [k for k in ("task", "recipe", "executor") if k in table.columns]
    header = keys + [f"{m} {what}" for m in methods for what in ("successes", "p", "damage", "s/trial")]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for key, group in table.groupby(keys, sort=False):
        cells = list(key if isinstance(key, tuple) else (key,))
        for method in methods:
            rows = group[group["method"] == method]
            if not len(rows):
                cells += [""] * 4
                continue
            r = rows.iloc[0]
            p = "" if pd.isna(r["p_vs_baseline"]) else f"{r['p_vs_baseline']:.2g}"
            cells += [f"{r['successes']}/{r['trials']}", p, r["damage"] or "",
                      f"{r['wall_s_per_trial']:.1f} ({r['inference_s_per_trial']:.1f})"]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"
