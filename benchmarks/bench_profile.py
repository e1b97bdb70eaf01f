"""Where the time goes: a head's training step and a policy's trial, by part; prints JSON.

    .venv/bin/python benchmarks/bench_profile.py [--task battery_insertion] [--steps 20] [--trials 2]
        [--duration 4] [--threads 2] [--ft-patch 1] [--head-only] [--out FILE]

Head step: the grid's head (the lite FMT on a frozen CNN's cached features, without dropout, a
2-layer diffusion decoder, the task's F/T window: 101 samples for a 0.5 s window) at batch 64 on
a synthetic store (``--ft-patch 4``: F/T tokens of 4 samples each, the ``ft_patch_4`` recipe),
the seconds of a step spent loading the batch, in each block's forward (the
F/T encoder, the fusion, the diffusion head), in the backward pass and in the optimizer.

Trial: the same policy (random weights) driving the task, the seconds spent in the physics
(the controller and MuJoCo's steps), rendering the wrist cameras, assembling observations (the
F/T window and its gravity compensation), the policy's calls (inference) and the rest (the
executor, the task's bookkeeping), planning every 8 frames and every frame; and the policy's
inference in milliseconds per sample at batch 1, 4, 8 and 16 (what batched trials save).
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

import manipforce_lite  # noqa: F401  (first: offscreen GL back end)
from manipforce_lite.config import DEVELOPMENT_SEEDS, get_profile
from manipforce_lite.files import write_json_atomic
from manipforce_lite.gravity import ToolParams
from manipforce_lite.grid import GridSpec
from manipforce_lite.model import FMTConfig, FMTPolicy
from manipforce_lite.sim import device, env
from manipforce_lite.sim.collect import Collector, RecorderSpec
from manipforce_lite.sim.rollout import RolloutSpec, rollout
from manipforce_lite.sim.tasks import get_task
from manipforce_lite.windowing import Normalizer

TOOL = ToolParams(0.7, np.array([0.01, 0.01, 0.03]))


class Timers:
    """Seconds per named part; ``part(name)`` times a block, ``wrap(owner, attr, name)`` a method."""

    def __init__(self):
        self.seconds = defaultdict(float)

    @contextmanager
    def part(self, name: str):
        started = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] += time.perf_counter() - started

    def wrap(self, owner, attribute: str, name: str):
        original = getattr(owner, attribute)

        def timed(*args, **kwargs):
            with self.part(name):
                return original(*args, **kwargs)
        setattr(owner, attribute, timed)
        return original


def _grid_config(task: str, **overrides) -> FMTConfig:
    """The FMTConfig of the full grid's heads of ``task``."""
    return FMTConfig.preset("lite", **{**GridSpec.from_profile(get_profile("full")).head_model(task), **overrides})


def _grid_policy(task: str) -> FMTPolicy:
    """A policy of the full grid's head of ``task`` with random weights, acting on a tiny action scale."""
    normalizer = Normalizer(np.r_[np.zeros(9), 0.04], np.r_[np.full(9, 1e-4), 1e-4], np.zeros(6), np.ones(6))
    return FMTPolicy(_grid_config(task), normalizer).eval()


def head_step(task: str, steps: int, ft_patch: int = 1) -> dict:
    """Seconds per step of the grid's head at batch 64, by part (see the module docstring)."""
    from manipforce_lite.model import FeatureWindowDataset
    from manipforce_lite.variants import load_episodes
    from manipforce_lite.windowing import WindowDataset

    from bench_train import _synthetic_store

    config = _grid_config(task, freeze_backbone=True, ft_patch=ft_patch)
    with tempfile.TemporaryDirectory() as tmp:
        episodes = load_episodes(_synthetic_store(Path(tmp) / "train.zarr"))
    normalizer = Normalizer.fit(episodes)
    policy = FMTPolicy(config, normalizer)
    data = FeatureWindowDataset(WindowDataset(episodes, config.window_spec(), normalizer, image_px=config.image_px,
                                              train=True), policy.image_encoder, n_shifted_copies=1, seed=0)
    loader = torch.utils.data.DataLoader(data, batch_size=64, shuffle=True, drop_last=True)
    optimizer = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-4)
    timers = Timers()
    for block in ("ft_encoder", "fusion", "head"):
        module = getattr(policy, block)
        module.register_forward_pre_hook(lambda m, a, name=block: timers.seconds.__setitem__(
            f"_{name}_start", time.perf_counter()))
        module.register_forward_hook(lambda m, a, o, name=block: timers.seconds.__setitem__(
            f"forward {name}", timers.seconds[f"forward {name}"] + time.perf_counter() - timers.seconds[f"_{name}_start"]))
    batches = iter(loader)
    for step in range(steps + 2):
        if step == 2:  # the first steps warm up the allocator and the kernels
            timers.seconds.clear()
            started = time.perf_counter()
        with timers.part("data loading"):
            try:
                batch = next(batches)
            except StopIteration:
                batches = iter(loader)
                batch = next(batches)
        with timers.part("forward"):
            loss = policy.compute_loss(batch)
        with timers.part("backward"):
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
        with timers.part("optimizer"):
            optimizer.step()
    total = time.perf_counter() - started
    parts = {k: round(v / steps, 4) for k, v in timers.seconds.items() if not k.startswith("_")}
    parts["forward, outside the blocks"] = round(parts["forward"] - sum(parts[f"forward {b}"] for b in
                                                                        ("ft_encoder", "fusion", "head")), 4)
    return {"ft samples per window": config.n_ft, "ft tokens per window": config.n_ft_tokens,
            "seconds per step": round(total / steps, 4),
            "seconds per step, by part": parts}


def trial(task: str, trials: int, duration_s: float, n_action_steps: int) -> dict:
    """Seconds per simulated second of a trial, by part (see the module docstring)."""
    policy = _grid_policy(task)
    config = policy.config
    timers = Timers()
    originals = [(device.Device, "step", timers.wrap(device.Device, "step", "physics")),
                 (Collector, "render_wrist", timers.wrap(Collector, "render_wrist", "rendering")),
                 (env.ManipForceEnv, "observation", timers.wrap(env.ManipForceEnv, "observation", "observation")),
                 (FMTPolicy, "predict_action", timers.wrap(FMTPolicy, "predict_action", "inference"))]
    simulated = wall = 0.0
    try:
        with Collector(get_task(task), RecorderSpec(wrist_px=config.image_px)) as scene:
            rollout(policy, scene.task, DEVELOPMENT_SEEDS.start, TOOL, RolloutSpec(max_duration_s=0.2), collector=scene)
            timers.seconds.clear()
            for k in range(trials):
                torch.manual_seed(k)
                started = time.perf_counter()
                result = rollout(policy, scene.task, DEVELOPMENT_SEEDS.start + k, TOOL,
                                 RolloutSpec(max_duration_s=duration_s, n_action_steps=n_action_steps), collector=scene)
                wall += time.perf_counter() - started
                simulated += result.duration_s
    finally:
        for owner, attribute, original in originals:
            setattr(owner, attribute, original)
    parts = dict(timers.seconds)
    # Rendering runs inside the physics' sampling, the observation's F/T inside nothing else: the rest is the loop's.
    parts["the rest"] = wall - sum(parts.values())
    return {"wall seconds per simulated second": round(wall / simulated, 3),
            "share by part": {k: round(v / wall, 3) for k, v in parts.items()}}


def inference(task: str, batches=(1, 4, 8, 16), calls: int = 5) -> dict:
    """Milliseconds per sample of the grid's policy's ``predict_action`` at each batch size."""
    policy = _grid_policy(task)
    config = policy.config
    out = {}
    for n in batches:
        px = config.image_px
        obs = {"cam_wide": torch.rand(n, 2, 3, px, px), "cam_close": torch.rand(n, 2, 3, px, px),
               "ft": torch.randn(n, config.n_ft, 6)}
        policy.predict_action(obs)
        started = time.perf_counter()
        for _ in range(calls):
            policy.predict_action(obs)
        out[f"batch {n}"] = round((time.perf_counter() - started) / calls / n * 1000, 1)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="battery_insertion")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--trials", type=int, default=2)
    parser.add_argument("--duration", type=float, default=4.0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--ft-patch", type=int, default=1, help="F/T samples per token of the head")
    parser.add_argument("--head-only", action="store_true", help="time the head's step alone, no trials")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    out = {"machine": platform.machine(), "threads": args.threads, "task": args.task,
           "head step at batch 64": head_step(args.task, args.steps, args.ft_patch)}
    if not args.head_only:
        out["inference, ms per sample"] = inference(args.task)
        for k in (8, 1):
            out[f"trial, a plan every {k} frames"] = trial(args.task, args.trials, args.duration, k)
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        write_json_atomic(Path(args.out), out)


if __name__ == "__main__":
    main()
