"""Heads one at a time on two threads, or two at once on one thread each; prints JSON.

    .venv/bin/python benchmarks/bench_heads_side_by_side.py [--grid runs/full/grid] [--task gear_assembly]
        [--profile full] [--variant fmt] [--steps 200] [--out FILE]

Trains ``--variant``'s head as the profile's grid trains it (its ``head_training`` recipe, model
and options, on the task's frozen encoder: the grid's ``<task>/encoder/policy`` and
``<task>/train.zarr``, so that grid's encoder cell must have run), cut to ``--steps`` steps and
without validation: (a) one head alone with 2 torch threads, as a grid's training cell runs
today (``cpus = 2``); (b) two heads started together, each in its own process with 1 thread.
Each run's wall time covers the whole ``train_variant`` call (loading, the frozen encoder's
feature cache, the steps) and ``train_s`` the steps alone. ``heads_per_s_ratio`` is (b)'s
throughput over (a)'s: above 1, two one-thread heads side by side train more heads an hour.
Run it with nothing else on the CPU.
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


def train_one(grid_root: str, task: str, profile: str, variant: str, steps: int, threads: int, out: str) -> dict:
    """One head of the profile's recipe, ``steps`` steps, on ``threads`` torch threads."""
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
                               image_encoder_from=folder / "encoder" / "policy", **options, **spec.head_model(task))
    return {"threads": threads, "wall_s": time.perf_counter() - started, "train_s": history["seconds"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", default="runs/full/grid")
    parser.add_argument("--task", default="gear_assembly")
    parser.add_argument("--profile", default="full")
    parser.add_argument("--variant", default="fmt")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--threads", type=int, default=None, help=argparse.SUPPRESS)  # a child's
    parser.add_argument("--into", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    if not (Path(args.grid) / args.task / "encoder" / "policy").exists():
        raise SystemExit(f"{Path(args.grid) / args.task / 'encoder' / 'policy'}: no trained encoder; run the grid's "
                         f"{args.task}/encoder cell first")
    common = [args.grid, args.task, args.profile, args.variant, args.steps]
    if args.threads is not None:
        print(json.dumps(train_one(*common, args.threads, args.into)))
        return

    def children(n: int, threads: int, tmp: str) -> tuple[float, list[dict]]:
        command = [sys.executable, __file__, "--grid", args.grid, "--task", args.task, "--profile", args.profile,
                   "--variant", args.variant, "--steps", str(args.steps), "--threads", str(threads)]
        started = time.perf_counter()
        runs = [subprocess.Popen([*command, "--into", f"{tmp}/{threads}_{k}"], stdout=subprocess.PIPE, text=True)
                for k in range(n)]
        outputs = [run.communicate()[0] for run in runs]
        if any(run.returncode for run in runs):
            raise SystemExit("a training process failed (its error is above)")
        return time.perf_counter() - started, [json.loads(out.strip().splitlines()[-1]) for out in outputs]

    with tempfile.TemporaryDirectory() as tmp:
        alone_s, alone = children(1, 2, tmp)
        pair_s, pair = children(2, 1, tmp)
    result = {"machine": platform.machine(), "task": args.task, "profile": args.profile, "variant": args.variant,
              "steps": args.steps, "one_head_two_threads": {"elapsed_s": alone_s, **alone[0]},
              "two_heads_one_thread_each": {"elapsed_s": pair_s, "heads": pair},
              "heads_per_s_ratio": 2 * alone_s / pair_s,
              "train_steps_per_s_ratio": 2 * alone[0]["train_s"] / max(h["train_s"] for h in pair)}
    print(json.dumps(result, indent=2))
    if args.out:
        from manipforce_lite.files import write_json_atomic

        write_json_atomic(args.out, result)


if __name__ == "__main__":
    main()
