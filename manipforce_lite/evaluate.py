"""Evaluation: trials of a policy in simulation, success rates with honest confidence intervals."""

from __future__ import annotations

import numpy as np

__all__ = ["wilson_interval", "evaluate_policy", "summarize"]


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval (95 % for z = 1.96) of a success rate from ``successes`` of ``trials``.

    Unlike the normal approximation it stays inside [0, 1] and is sensible at 0/n and n/n,
    which small evaluations (20 trials per task in the paper) hit often.
    """
    if trials <= 0 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials and trials > 0, got {successes}/{trials}")
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * np.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def evaluate_policy(policy, task_name: str, seeds, tool, spec=None, *, progress: bool = False):
    """Run ``policy`` on ``task_name`` for each seed (evaluation seeds, disjoint from the
    demonstrations'); returns a pandas DataFrame, one row per trial: seed, success,
    time_to_success_s, mean_force_n, peak_force_n, duration_s, released_s (when the gripper let go,
    or NaN: letting go too early is how most failures look).

    Each trial seeds torch's RNG (the diffusion noise) with its seed, so a trial can be rerun
    alone (for a video) and gives the same result."""
    import pandas as pd
    import torch
    from tqdm import tqdm

    from .sim.collect import Collector, RecorderSpec
    from .sim.rollout import RolloutSpec, rollout
    from .sim.tasks import get_task

    spec = spec or RolloutSpec()
    rows = []
    with Collector(get_task(task_name), RecorderSpec(wrist_px=policy.config.image_px)) as collector:
        for seed in tqdm(list(seeds), disable=not progress, desc=f"evaluating on {task_name}", unit="trial"):
            torch.manual_seed(int(seed))
            result = rollout(policy, collector.task, int(seed), tool, spec, collector=collector)
            rows.append({"seed": int(seed), "success": result.success, "time_to_success_s": result.time_to_success_s,
                         "mean_force_n": result.mean_force_n, "peak_force_n": result.peak_force_n,
                         "duration_s": result.duration_s, "released_s": result.released_s})
    return pd.DataFrame(rows)


def summarize(trials) -> dict:
    """Success rate with its Wilson 95 % interval, force statistics, and the mean time to success
    (None without a success) of a trials DataFrame."""
    n, k = len(trials), int(trials["success"].sum())
    low, high = wilson_interval(k, n)
    ok = trials["success"].astype(bool)
    return {"trials": n, "successes": k, "success_rate": k / n, "ci95_low": low, "ci95_high": high,
            "mean_force_n": float(trials["mean_force_n"].mean()), "peak_force_n": float(trials["peak_force_n"].max()),
            "time_to_success_s": float(trials.loc[ok, "time_to_success_s"].mean()) if ok.any() else None}
