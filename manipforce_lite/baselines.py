"""Baselines that say what a success rate means: the best blind script of a task, found by
searching the task's family of open-loop scripts on development seeds.

A task tests perception only if no open-loop script solves it. Each task declares a family
(``task.blind_family``: a dataclass whose ``SPACE`` bounds its parameters, and whose
``actions()`` are the script's TCP-frame deltas); :func:`search_blind_scripts` samples it with
a scrambled Sobol sequence, runs every point on a few development seeds, reruns the best ones
on more, and returns the best script. Only that script is then evaluated on report seeds, like
any trained policy (``evaluate.evaluate_policy`` with :func:`blind_policy`).
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from .gravity import ToolParams

__all__ = ["blind_policy", "blind_trial", "sample_blind_scripts", "search_blind_scripts", "search_growth",
           "load_blind_script"]


def blind_policy(script, n_action_steps: int = 8):
    """A policy that executes ``script``'s actions whatever it observes (``sim.rollout.ReplayPolicy``)."""
    from .sim.rollout import ReplayPolicy

    return ReplayPolicy(script.actions(), n_action_steps)


def blind_trial(policy, collector, seed: int, tool: ToolParams, max_duration_s: float = float("inf"), executor=None):
    """One trial of a blind policy (:func:`blind_policy`) in ``collector``'s scene: it lasts the
    script and a second to settle, within ``max_duration_s``; the ``sim.rollout.RolloutResult``.
    ``executor``: a RolloutSpec whose delta scales and gripper vote apply (default: none)."""
    from .sim.rollout import RolloutSpec, rollout

    spec = dataclasses.replace(executor or RolloutSpec(), n_action_steps=policy.n_action_steps,
                               max_duration_s=min(policy.duration_s + 1.0, max_duration_s))
    policy.reset()
    return rollout(policy, collector.task, seed, tool, spec, collector=collector)


def sample_blind_scripts(family: type, n_points: int, seed: int) -> list:
    """``n_points`` scripts of ``family`` spread over its ``SPACE`` (scrambled Sobol, seeded)."""
    from scipy.stats import qmc

    names = list(family.SPACE)
    low = np.array([family.SPACE[k][0] for k in names])
    high = np.array([family.SPACE[k][1] for k in names])
    # A power of two keeps the Sobol sequence balanced; extra points are dropped.
    n = 1 << max(int(np.ceil(np.log2(max(n_points, 1)))), 0)
    points = qmc.scale(qmc.Sobol(len(names), scramble=True, seed=seed).random(n), low, high)[:n_points]
    return [family(**{k: float(v) for k, v in zip(names, row)}) for row in points]


def _task(task):
    from .sim.tasks import get_task

    return get_task(task) if isinstance(task, str) else task


def _run_scripts(task, scripts: list, seeds: list[int], tool: dict, max_duration_s: float,
                 n_action_steps: int, executor=None) -> list[tuple[int, int]]:
    """(strict, lenient) successes of each script over ``seeds``: one process's share of a search."""
    from .sim.collect import Collector

    tool_params = ToolParams.from_dict(tool)
    counts = []
    with Collector(_task(task), None) as collector:
        for script in scripts:
            policy = blind_policy(script, n_action_steps)
            strict = lenient = 0
            for seed in seeds:
                result = blind_trial(policy, collector, seed, tool_params, max_duration_s, executor)
                strict, lenient = strict + result.success, lenient + result.lenient_success
            counts.append((strict, lenient))
    return counts


def _evaluate_points(task, scripts, seeds, tool, max_duration_s, n_action_steps, workers, executor=None) -> list:
    if workers <= 1 or len(scripts) < 4 * workers:  # a process costs seconds to start
        return _run_scripts(task, scripts, seeds, tool.to_dict(), max_duration_s, n_action_steps, executor)

    shares = [scripts[k::workers] for k in range(workers)]
    # spawn, not fork: the parent may hold torch threads and GL contexts.
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(_run_scripts, task, share, seeds, tool.to_dict(), max_duration_s, n_action_steps,
                               executor) for share in shares]
        results = [f.result() for f in futures]
    counts = [None] * len(scripts)
    for k, share_counts in enumerate(results):
        counts[k::workers] = share_counts
    return counts


def search_blind_scripts(task, seeds: list[int], tool: ToolParams, *, n_points: int = 128,
                         first_seeds: int = 4, keep: int = 16, max_duration_s: float = 15.0,
                         n_action_steps: int = 8, seed: int = 0, workers: int = 1, prefixes: Sequence[int] = (),
                         executor=None):
    """Search the blind family of ``task`` (a name, or a task object with its own config) on
    development ``seeds`` (successive halving).

    Every one of ``n_points`` Sobol points runs on the first ``first_seeds`` seeds; the ``keep``
    best (strict, then lenient successes) run on all ``seeds``; the best of those over all seeds
    is the blind baseline. Returns (best script, pandas DataFrame of every point: its parameters,
    ``stage1_successes``, ``stage1_lenient`` and, for the kept ones, ``successes``, ``lenient``
    and ``trials`` over all seeds). ``workers`` > 1 runs the points in that many processes.

    ``prefixes``: smaller searches to measure beside it (e.g. 128, 256, 512 of 1024 points): the
    first n points of a scrambled Sobol sequence are a balanced set of their own, and the ``keep``
    best of each prefix run the second stage too (:func:`search_growth` reads how the best found
    grew with the number of points); the best of every point that ran it is returned.
    ``executor``: a RolloutSpec whose delta scales and gripper vote every trial runs under (its
    ``n_action_steps`` replaces ``n_action_steps``), as the policies' trials do.
    """
    import pandas as pd

    seeds = [int(s) for s in seeds]
    if len(seeds) < first_seeds or first_seeds < 1 or keep < 1:
        raise ValueError(f"need 1 <= first_seeds <= len(seeds) and keep >= 1, got {first_seeds}, {len(seeds)}, {keep}")
    family = _task(task).blind_family
    scripts = sample_blind_scripts(family, n_points, seed)
    if executor is not None:
        n_action_steps = executor.n_action_steps
    stage1 = _evaluate_points(task, scripts, seeds[:first_seeds], tool, max_duration_s, n_action_steps, workers,
                              executor)
    table = pd.DataFrame([dataclasses.asdict(s) for s in scripts])
    table["stage1_successes"] = [c[0] for c in stage1]
    table["stage1_lenient"] = [c[1] for c in stage1]
    if any(not 1 <= n <= n_points for n in prefixes):
        raise ValueError(f"prefixes {prefixes} must lie in 1..n_points ({n_points})")
    kept = list(dict.fromkeys(i for n in (*prefixes, n_points) for i in _top(table.iloc[:n], keep)))
    stage2 = _evaluate_points(task, [scripts[i] for i in kept], seeds, tool, max_duration_s, n_action_steps, workers,
                              executor)
    for column in ("successes", "lenient", "trials"):
        table[column] = pd.NA
    for i, (strict, lenient) in zip(kept, stage2):
        table.loc[i, ["successes", "lenient", "trials"]] = [strict, lenient, len(seeds)]
    ranked = table.loc[kept].sort_values(["successes", "lenient"], ascending=False, kind="stable")
    return scripts[int(ranked.index[0])], table


def _top(table, keep: int) -> list[int]:
    """The indices of the ``keep`` best points of a search table by their first stage (strict,
    then lenient successes; ties in point order)."""
    return list(table.sort_values(["stage1_successes", "stage1_lenient"], ascending=False, kind="stable").index[:keep])


def search_growth(table, keep: int, sizes: Sequence[int]):
    """How the best script found grew with the search's size: for each n of ``sizes``, the best
    second-stage successes among the ``keep`` best first-stage points of the first n (a pandas
    DataFrame: ``n_points``, ``successes``, ``trials``, ``rate``). Each prefix's kept points must
    have run the second stage (:func:`search_blind_scripts` with ``prefixes``)."""
    import pandas as pd

    rows = []
    for n in sizes:
        kept = table.loc[_top(table.iloc[:n], keep)]
        if kept["successes"].isna().any():
            raise ValueError(f"the {keep} best of the first {n} points did not all run the second stage: "
                             f"search with prefixes including {n}")
        top = kept.sort_values(["successes", "lenient"], ascending=False, kind="stable").iloc[0]
        rows.append({"n_points": int(n), "successes": int(top["successes"]), "trials": int(top["trials"]),
                     "rate": int(top["successes"]) / int(top["trials"])})
    return pd.DataFrame(rows)


def load_blind_script(task_name: str, path: str | Path):
    """The script a search saved as JSON (its parameters) for ``task_name``'s family."""
    from .sim.tasks import get_task

    values = json.loads(Path(path).read_text())
    family = get_task(task_name).blind_family
    unknown = set(values) - {f.name for f in dataclasses.fields(family)}
    if unknown:
        raise ValueError(f"{path}: not parameters of {family.__name__}: {sorted(unknown)}")
    return family(**values)
