"""Trials spread over a machine's cores: a chapter's own checks (the expert on development
seeds, the F/T diagnostics) run in worker processes as a grid's trials cells do, one torch
thread each, and come back in seed order.

Every trial derives from its seed alone (its scene, its hidden limits, its diffusion noise), so
a block of seeds cut into chunks gives the trials of the whole block; the one thing a chunk
must be told is where it starts, for ``ft_donors`` (trial k of a block shows donor k).
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor

__all__ = ["map_in_processes", "seed_chunks", "spread_trials"]


def seed_chunks(seeds: Sequence[int], parts: int, ft_donors: Sequence | None = None) -> list[dict]:
    """``seeds`` cut into at most ``parts`` consecutive chunks, as keyword arguments of
    :func:`~manipforce_lite.evaluate.evaluate_policy` (``seeds``, and ``ft_donors`` turned so
    that each chunk's trial k still shows the donor the whole block's trial would)."""
    if parts < 1:
        raise ValueError(f"parts must be at least 1, got {parts}")
    seeds = [int(s) for s in seeds]
    parts = max(1, min(parts, len(seeds)))
    bounds = [round(k * len(seeds) / parts) for k in range(parts + 1)]
    chunks = []
    for start, stop in zip(bounds[:-1], bounds[1:]):
        chunk: dict = {"seeds": seeds[start:stop]}
        if ft_donors is not None:
            turn = start % len(ft_donors)
            chunk["ft_donors"] = list(ft_donors[turn:]) + list(ft_donors[:turn])
        chunks.append(chunk)
    return chunks


def map_in_processes(function: Callable, calls: Sequence[dict], workers: int) -> list:
    """``function(**call)`` for each of ``calls``, in order, on ``workers`` spawned processes of
    one torch thread each (``workers`` 1: here, in this process). ``function`` and the calls'
    values must pickle (a policy does: its parameters travel by value)."""
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if workers == 1 or len(calls) <= 1:
        return [function(**call) for call in calls]
    with ProcessPoolExecutor(min(workers, len(calls)), mp_context=multiprocessing.get_context("spawn"),
                             initializer=_one_thread) as pool:
        return list(pool.map(_call, [function] * len(calls), calls))


def spread_trials(evaluate: Callable, calls: Sequence[dict], workers: int) -> list:
    """``evaluate(**call)`` (:func:`~manipforce_lite.evaluate.evaluate_policy` or
    :func:`~manipforce_lite.evaluate.evaluate_expert`: a DataFrame a trial a row) for each of
    ``calls``, every call's ``seeds`` cut into ``workers`` chunks (:func:`seed_chunks`, its
    ``ft_donors`` turned with them) and all the chunks run in one pool
    (:func:`map_in_processes`): one DataFrame per call, its rows in seed order."""
    import pandas as pd

    owners, chunks = [], []
    for k, call in enumerate(calls):
        for chunk in seed_chunks(call["seeds"], workers, call.get("ft_donors")):
            owners.append(k)
            chunks.append({**call, **chunk})
    frames = map_in_processes(evaluate, chunks, workers)
    return [pd.concat([f for owner, f in zip(owners, frames) if owner == k], ignore_index=True)
            for k in range(len(calls))]


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


def _call(function: Callable, call: dict):
    return function(**call)
