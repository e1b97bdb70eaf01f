"""Evaluation: trials in simulation (a policy, or the expert), success rates with honest
confidence intervals, and paired contrasts between two methods run on the same seeds.

Every trials table has one row per seed with the same columns, whoever ran it: ``seed``,
``success`` (strict: the task's own count, e.g. the gear *placed*), ``lenient_success`` (the end
state only), ``damage`` (what broke, or empty), ``time_to_success_s``, ``mean_force_n``,
``peak_force_n``, ``duration_s``, ``released_s`` and the task's other events (peak loads and
their limits, ``event_s`` when the decisive event happened); a policy's rows also say whether
that event fell inside an F/T window the policy was shown (``event_observed``, empty without an
event). Tables and figures show strict success; the CSVs keep both.
"""

from __future__ import annotations

import functools
import time

import numpy as np

__all__ = ["wilson_interval", "mcnemar_exact", "stratified_mcnemar", "mcnemar_power", "detectable_effect",
           "evaluate_policy", "evaluate_expert", "summarize", "paired_successes", "paired_contrast"]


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


def mcnemar_exact(a, b) -> dict:
    """Exact McNemar test of two methods' successes on the same seeds.

    ``a``, ``b``: (n,) booleans, trial k of both on the same seed. Only discordant pairs carry
    information: under the null hypothesis (equal success probabilities) each of the
    ``a_only + b_only`` discordant pairs goes either way with probability 1/2, so the two-sided
    p-value is an exact binomial test of ``a_only`` among them (1.0 without discordant pairs).
    Paired, it can call a difference that two independent Wilson intervals cannot.
    """
    from scipy.stats import binomtest

    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    if a.shape != b.shape or a.ndim != 1 or not len(a):
        raise ValueError(f"need two equally long 1-D success arrays, got {a.shape} and {b.shape}")
    a_only, b_only = int(np.sum(a & ~b)), int(np.sum(~a & b))
    p = binomtest(a_only, a_only + b_only, 0.5).pvalue if a_only + b_only else 1.0
    return {"pairs": len(a), "both": int(np.sum(a & b)), "a_only": a_only, "b_only": b_only,
            "neither": int(np.sum(~a & ~b)), "p_value": float(p)}


def stratified_mcnemar(strata) -> dict:
    """Exact McNemar test of two methods over strata of pairs (one stratum per training seed:
    each seed's two policies on the same report seeds).

    ``strata``: a sequence of ``(a, b)``, each two (n_k,) boolean arrays as :func:`mcnemar_exact`
    takes. Conditional on each stratum's discordant pairs, under the null hypothesis (in every
    stratum the two methods succeed equally often) each discordant pair goes either way with
    probability 1/2 whatever the stratum's own rates, so ``a_only`` summed over the strata is
    binomial among all discordant pairs: the exact conditional counterpart of the
    Cochran-Mantel-Haenszel test for matched pairs. A seed whose policies happen to be good or
    bad shifts its concordant pairs, never the test. Also returns each stratum's counts
    (``per_stratum``) and the spread of the difference in success rates across them.
    """
    from scipy.stats import binomtest

    parts = [mcnemar_exact(a, b) for a, b in strata]
    if not parts:
        raise ValueError("need at least one stratum of pairs")
    a_only, b_only = sum(p["a_only"] for p in parts), sum(p["b_only"] for p in parts)
    p = binomtest(a_only, a_only + b_only, 0.5).pvalue if a_only + b_only else 1.0
    differences = [(p_["a_only"] - p_["b_only"]) / p_["pairs"] for p_ in parts]
    return {"pairs": sum(p_["pairs"] for p_ in parts), "a_only": a_only, "b_only": b_only, "p_value": float(p),
            "difference": (a_only - b_only) / sum(p_["pairs"] for p_ in parts),
            "difference_range": (min(differences), max(differences)), "per_stratum": parts}


@functools.lru_cache(maxsize=64)
def _critical_counts(n_pairs: int, alpha: float) -> np.ndarray:
    """(n_pairs + 1,) for n = 0..n_pairs discordant pairs, the largest a_only that the two-sided
    exact binomial test (as :func:`mcnemar_exact`) rejects at ``alpha`` (-1: none does); by
    symmetry ``a_only >= n - that`` rejects too."""
    from scipy.stats import binom

    out = np.full(n_pairs + 1, -1)
    for n in range(1, n_pairs + 1):
        k = np.arange(n // 2 + 1)
        rejected = np.flatnonzero(np.minimum(1.0, 2 * binom.cdf(k, n, 0.5)) <= alpha)
        out[n] = rejected[-1] if len(rejected) else -1
    return out


def mcnemar_power(n_pairs: int, effect: float, discordant_rate: float, alpha: float = 0.05) -> float:
    """The exact McNemar test's power (probability of p <= ``alpha``) over ``n_pairs`` pairs when
    two methods' success rates differ by ``effect`` and a pair is discordant with probability
    ``discordant_rate`` (at least ``effect``: a difference of 0.2 needs 20 % of pairs to differ).

    Exact: the discordant pairs are binomial(n_pairs, discordant_rate) and, among them, the
    better method's wins binomial with probability (discordant_rate + effect) / (2 discordant_rate).
    """
    from scipy.stats import binom

    effect, rate = abs(float(effect)), float(discordant_rate)
    if not (n_pairs >= 1 and 0 <= effect <= rate <= 1 and 0 < alpha < 1):
        raise ValueError(f"need n_pairs >= 1, 0 <= effect <= discordant_rate <= 1 and 0 < alpha < 1, got "
                         f"{n_pairs}, {effect}, {rate}, {alpha}")
    if rate == 0:
        return 0.0
    win = (rate + effect) / (2 * rate)
    n = np.arange(n_pairs + 1)
    low = _critical_counts(int(n_pairs), float(alpha))
    some = low >= 0
    reject = np.zeros(n_pairs + 1)
    # a_only <= low (the worse method wins) or a_only >= n - low (the better one does)
    reject[some] = binom.cdf(low[some], n[some], win) + binom.sf(n[some] - low[some] - 1, n[some], win)
    return float(np.sum(binom.pmf(n, n_pairs, rate) * reject))


def detectable_effect(n_pairs: int, discordant_rate: float, alpha: float = 0.05, power: float = 0.8) -> float | None:
    """The smallest difference in success rates (0.01 steps) that the exact McNemar test over
    ``n_pairs`` pairs detects with ``power`` at ``alpha``, pairs being discordant at the observed
    ``discordant_rate`` or, where the difference needs more, just as often as the difference
    itself (the least discordance it can have); None if not even a difference of 1 is."""
    for effect in np.arange(0.01, 1.0001, 0.01):
        if mcnemar_power(n_pairs, effect, max(discordant_rate, effect), alpha) >= power:
            return round(float(effect), 2)
    return None


def paired_successes(trials_a, trials_b, column: str = "success") -> tuple[np.ndarray, np.ndarray]:
    """Two trials tables' ``column`` as (n,) booleans in the same seed order (a's); ValueError
    naming the seeds when they were not run on the same ones, each once."""
    seeds_a, seeds_b = list(trials_a["seed"]), list(trials_b["seed"])
    if sorted(seeds_a) != sorted(seeds_b) or len(set(seeds_a)) != len(seeds_a):
        only = sorted(set(seeds_a) ^ set(seeds_b))
        raise ValueError(f"a paired contrast needs both methods on the same seeds, each once; differing: {only[:5]}")
    return (trials_a.set_index("seed").loc[seeds_a, column].astype(bool).to_numpy(),
            trials_b.set_index("seed").loc[seeds_a, column].astype(bool).to_numpy())


def paired_contrast(trials_a, trials_b, column: str = "success") -> dict:
    """McNemar (:func:`mcnemar_exact`) of two trials tables run on the same seeds, with both
    success rates; ValueError naming the seeds when they were not run on the same ones."""
    a, b = paired_successes(trials_a, trials_b, column)
    return {"rate_a": float(a.mean()), "rate_b": float(b.mean()), **mcnemar_exact(a, b)}


def _row(seed: int, success: bool, lenient: bool, events: dict, **values) -> dict:
    damage = events.get("damage")
    return {"seed": int(seed), "success": bool(success), "lenient_success": bool(lenient), "damage": damage or "",
            **values, **{k: v for k, v in events.items() if k != "damage"}}


def _task(task):
    from .sim.tasks import get_task

    return get_task(task) if isinstance(task, str) else task


def evaluate_policy(policy, task, seeds, tool, spec=None, *, ft_donors=None, timing: bool = False,
                    n_envs: int = 1, inference_batch: int | None = None, collectors=None, progress: bool = False):
    """Run ``policy`` on ``task`` (a name, or a task object) for each seed (development or report
    seeds, never a demonstration's): a pandas DataFrame, one row per trial (module docstring).

    ``ft_donors``: episodes whose F/T trial k is shown instead of its own (donor k modulo their
    number), for ``spec.ft_source == "other_trial"``. Each trial seeds torch's RNG (the diffusion
    noise) with its seed, so it can be rerun alone with the same result. ``n_envs`` > 1 runs that
    many trials at once, their inference batched (``rollout_batch``; an FMTPolicy only): the same
    statistics, several times cheaper, not bit-identical to trials alone unless every call is
    padded to ``inference_batch`` rows (then any ``n_envs`` gives the same trials). ``collectors``:
    compiled scenes to reuse (at the policy's image size; as many as ``n_envs``), left open.
    ``timing`` adds each trial's cost (it varies by machine): ``policy_calls``, ``inference_s``
    and ``wall_s`` (with ``n_envs`` > 1, its share of its batch's)."""
    import pandas as pd
    from tqdm.auto import tqdm

    from .sim.collect import Collector, RecorderSpec
    from .sim.rollout import RolloutSpec

    spec = spec or RolloutSpec()
    if spec.ft_source == "other_trial" and not ft_donors:
        raise ValueError("ft_source 'other_trial' needs ft_donors (other trials' F/T)")
    seeds = [int(s) for s in seeds]
    n_envs = len(collectors) if collectors else n_envs
    if n_envs < 1 or (inference_batch is not None and inference_batch < n_envs):
        raise ValueError(f"n_envs must be at least 1 and inference_batch (if any) at least n_envs, got n_envs "
                         f"{n_envs}, inference_batch {inference_batch}")
    name = task if isinstance(task, str) else task.name
    recorder = RecorderSpec(wrist_px=policy.config.image_px) if getattr(policy, "observes", True) else None
    own = not collectors
    if own:
        collectors = [Collector(_task(task), recorder) for _ in range(min(n_envs, len(seeds)) or 1)]
    elif any(c.task.name != name for c in collectors):
        raise ValueError(f"the collectors' scenes are of {sorted({c.task.name for c in collectors})}, not {name}")
    donors = [ft_donors[k % len(ft_donors)] for k in range(len(seeds))] if spec.ft_source == "other_trial" \
        else [None] * len(seeds)
    rows, alone = [], n_envs == 1 and inference_batch is None
    try:
        bar = tqdm(total=len(seeds), disable=not progress, desc=f"evaluating on {name}", unit="trial", mininterval=1.0)
        for first in range(0, len(seeds), n_envs):
            group = seeds[first:first + n_envs]
            started = time.perf_counter()
            results = _run_trials(policy, collectors[:len(group)], group, tool, spec, donors[first:first + n_envs],
                                  inference_batch, alone)
            wall_s = (time.perf_counter() - started) / len(group)
            for seed, r in zip(group, results):
                cost = {"policy_calls": r.policy_calls, "inference_s": r.inference_s, "wall_s": wall_s} if timing else {}
                rows.append({**_row(seed, r.success, r.lenient_success, r.events, time_to_success_s=r.time_to_success_s,
                                    mean_force_n=r.mean_force_n, peak_force_n=r.peak_force_n, duration_s=r.duration_s,
                                    released_s=r.released_s), "event_observed": r.event_observed, **cost})
            bar.update(len(group))
        bar.close()
    finally:
        for collector in collectors if own else []:
            collector.close()
    return pd.DataFrame(rows)


def _run_trials(policy, collectors, seeds, tool, spec, donors, inference_batch, alone: bool):
    """The RolloutResults of ``seeds``, one per collector: ``alone``, one trial (torch seeded with
    its seed, the policy reset), else batched (``rollout_batch``, even a batch of one)."""
    import torch

    from .sim.rollout import rollout, rollout_batch

    if alone:
        torch.manual_seed(seeds[0])
        if hasattr(policy, "reset"):
            policy.reset()
        return [rollout(policy, collectors[0].task, seeds[0], tool, spec, collector=collectors[0], ft_donor=donors[0])]
    return rollout_batch(policy, collectors, seeds, tool, spec, inference_batch=inference_batch,
                         ft_donors=donors if donors[0] is not None else None)


def evaluate_expert(task, seeds, *, approach_scale: float = 1.0, progress: bool = False):
    """The scripted demonstrator of ``task`` (a name or a task object) (privileged: it acts at 200 Hz on the true contact
    wrench) on ``seeds``, approaching the first contact at ``approach_scale`` of its own speed
    (``Collector.run``): the same columns as :func:`evaluate_policy`; forces are the true
    contact it felt, ``released_s`` when it began letting go."""
    import pandas as pd
    from tqdm.auto import tqdm

    from .sim.collect import Collector

    rows = []
    task = _task(task)
    with Collector(task, None) as collector:
        for seed in tqdm(list(seeds), disable=not progress, desc=f"expert on {task.name}", unit="trial", mininterval=1.0):
            r = collector.run(int(seed), approach_scale=approach_scale)
            released = dict(r.phases).get("release")
            rows.append(_row(seed, r.success, r.lenient_success, r.events, time_to_success_s=r.time_to_success_s,
                             mean_force_n=r.mean_force_n, peak_force_n=r.peak_force_n, duration_s=r.duration_s,
                             released_s=released))
    return pd.DataFrame(rows)


def summarize(trials) -> dict:
    """Strict success rate with its Wilson 95 % interval, the lenient rate, how often each kind of
    damage happened, force statistics, and the mean time to success (None without a success)."""
    n, k = len(trials), int(trials["success"].sum())
    low, high = wilson_interval(k, n)
    ok = trials["success"].astype(bool)
    lenient = int(trials["lenient_success"].sum()) if "lenient_success" in trials else None
    # A CSV whose damage column is all empty reads back as float NaN.
    damage = trials["damage"].astype(object).where(trials["damage"].notna(), "") if "damage" in trials else None
    return {"trials": n, "successes": k, "success_rate": k / n, "ci95_low": low, "ci95_high": high,
            "lenient_successes": lenient, "lenient_rate": lenient / n if lenient is not None else None,
            "damage": {str(kind): int(count) for kind, count in damage[damage != ""].value_counts().items()}
            if damage is not None else {},
            "mean_force_n": float(trials["mean_force_n"].mean()), "peak_force_n": float(trials["peak_force_n"].max()),
            "time_to_success_s": float(trials.loc[ok, "time_to_success_s"].mean()) if ok.any() else None,
            "events_observed": _observed_fraction(trials)}


def _observed_fraction(trials) -> float | None:
    if "event_observed" not in trials:
        return None
    seen = trials["event_observed"].dropna().astype(bool)  # a CSV's empty cells read as NaN
    return float(seen.mean()) if len(seen) else None
