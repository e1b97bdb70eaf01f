"""Heads one at a time on two threads, or two at once on one thread each; prints JSON.

    .venv/bin/python benchmarks/bench_heads_side_by_side.py [--grid runs/full/grid] [--task gear_assembly]
        [--profile full] [--variant fmt] [--steps 200] [--ft-patches 1,4] [--out FILE]

Trains ``--variant``'s head as the profile's grid trains it (its ``head_training`` recipe, model
and options, on the task's frozen encoder: the grid's ``<task>/encoder/policy`` and
``<task>/train.zarr``, so that grid's encoder cell must have run), cut to ``--steps`` steps and
without validation: (a) one head alone with 2 torch threads, as a grid's training cell runs
today (``cpus = 2``); (b) two heads started together, each in its own process with 1 thread.
Each run's ``elapsed_s`` is its process's, from start to exit (the interpreter's start and
imports included), ``wall_s`` the ``train_variant`` call's (loading, the frozen encoder's
feature cache, the steps) and ``train_s`` the steps alone; the ratios use ``elapsed_s``. ``heads_per_s_ratio`` is (b)'s
throughput over (a)'s: above 1, two one-thread heads side by side train more heads an hour.
With ``--ft-patches 1,4`` both are measured for each F/T patch size (``FMTConfig.ft_patch``: 4
samples a token), and ``seconds_per_head`` sets each way's time per head (alone: its elapsed
time; side by side: half the pair's) against the first patch size's alone. Run it with nothing
else on the CPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def train_one(grid_root: str, task: str, profile: str, variant: str, steps: int, ft_patch: int, threads: int,
              out: str) -> dict:
    """One head of the profile's recipe, ``steps`` steps, F/T patches of ``ft_patch`` samples, on
    ``threads`` torch threads."""
    import torch

    torch.set_num_threads(threads)
    from manipforce_lite.config import get_profile
    from manipforce_lite.grid import GridSpec
    from manipforce_lite.recording import RecordingStore
    from manipforce_lite.variants import train_variant

    spec = GridSpec.from_profile(get_profile(profile))
    folder = Path(grid_root) / task
    train = dataclasses.replace(spec.head_training(task), steps=steps, val_every=10 ** 9, checkpoint_every=10 ** 9)
    options = {key: value for key, value in spec.head_options(task).items() if value}
    started = time.perf_counter()
    _, history = train_variant(RecordingStore.open(folder / "train.zarr"), variant, out, train, progress=False,
                               image_encoder_from=folder / "encoder" / "policy", **options,
                               **{**spec.head_model(task), "ft_patch": ft_patch})
    return {"threads": threads, "wall_s": time.perf_counter() - started, "train_s": history["seconds"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", default="runs/full/grid")
    parser.add_argument("--task", default="gear_assembly")
    parser.add_argument("--profile", default="full")
    parser.add_argument("--variant", default="fmt")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--ft-patches", default="1", help="comma-separated F/T patch sizes, each measured both ways")
    parser.add_argument("--ft-patch", type=int, default=1, help=argparse.SUPPRESS)  # a child's
    parser.add_argument("--threads", type=int, default=None, help=argparse.SUPPRESS)  # a child's
    parser.add_argument("--into", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    if not (Path(args.grid) / args.task / "encoder" / "policy").exists():
        raise SystemExit(f"{Path(args.grid) / args.task / 'encoder' / 'policy'}: no trained encoder; run the grid's "
                         f"{args.task}/encoder cell first")
    if args.threads is not None:
        print(json.dumps(train_one(args.grid, args.task, args.profile, args.variant, args.steps, args.ft_patch,
                                   args.threads, args.into)))
        return

    def children(n: int, threads: int, ft_patch: int, tmp: str) -> tuple[float, list[dict]]:
        command = [sys.executable, __file__, "--grid", args.grid, "--task", args.task, "--profile", args.profile,
                   "--variant", args.variant, "--steps", str(args.steps), "--threads", str(threads),
                   "--ft-patch", str(ft_patch)]
        started = time.perf_counter()
        runs = [subprocess.Popen([*command, "--into", f"{tmp}/{ft_patch}_{threads}_{k}"], stdout=subprocess.PIPE,
                                 text=True) for k in range(n)]
        outputs = [run.communicate()[0] for run in runs]
        if any(run.returncode for run in runs):
            raise SystemExit("a training process failed (its error is above)")
        return time.perf_counter() - started, [json.loads(out.strip().splitlines()[-1]) for out in outputs]

    result = {"machine": platform.machine(), "task": args.task, "profile": args.profile, "variant": args.variant,
              "steps": args.steps, "ft_patch": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for ft_patch in (int(p) for p in args.ft_patches.split(",")):
            alone_s, alone = children(1, 2, ft_patch, tmp)
            pair_s, pair = children(2, 1, ft_patch, tmp)
            result["ft_patch"][str(ft_patch)] = {
                "one_head_two_threads": {"elapsed_s": alone_s, **alone[0]},
                "two_heads_one_thread_each": {"elapsed_s": pair_s, "heads": pair},
                "heads_per_s_ratio": 2 * alone_s / pair_s,
                "train_steps_per_s_ratio": 2 * alone[0]["train_s"] / max(h["train_s"] for h in pair)}
    runs = list(result["ft_patch"].values())
    reference = runs[0]["one_head_two_threads"]["elapsed_s"]
    result["seconds_per_head"] = {
        f"ft_patch_{p}": {"alone": r["one_head_two_threads"]["elapsed_s"],
                          "side_by_side": r["two_heads_one_thread_each"]["elapsed_s"] / 2,
                          "alone_vs_first": r["one_head_two_threads"]["elapsed_s"] / reference,
                          "side_by_side_vs_first": r["two_heads_one_thread_each"]["elapsed_s"] / 2 / reference}
        for p, r in result["ft_patch"].items()}
    print(json.dumps(result, indent=2))
    if args.out:
        from manipforce_lite.files import write_json_atomic

        write_json_atomic(args.out, result)


if __name__ == "__main__":
    main()
