"""FMT speed and size on the CPU, random weights; prints JSON.

    .venv/bin/python benchmarks/bench_model.py [--repeats 5] [--threads 2] [--out FILE]

Paper preset (DINOv2-B at 256 px, d = 768, 7-layer decoder): parameter counts per block,
`predict_action` at batch 1 with 16 DDIM steps (median), and its floor, the backbone's own
forward on the four images (two cameras x two frames). Lite preset: `predict_action` at batch 1
and a training step (forward, backward, AdamW) at batch 32.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch

from manipforce_lite.files import write_json_atomic
from manipforce_lite.model import FMTConfig, FMTPolicy
from manipforce_lite.windowing import Normalizer

NORMALIZER = Normalizer(np.zeros(10), np.ones(10), np.zeros(6), np.ones(6))


def _obs(config: FMTConfig, batch: int) -> dict:
    obs = {k: torch.rand(batch, config.n_obs_frames, 3, config.image_px, config.image_px) for k in ("cam_wide", "cam_close")}
    obs["ft"] = torch.randn(batch, config.n_ft, 6)
    return obs


def _median_s(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    result = {"machine": platform.machine(), "threads": args.threads, "torch": torch.__version__}

    paper = FMTPolicy(FMTConfig.preset("paper"), NORMALIZER).eval()
    obs = _obs(paper.config, 1)
    images = torch.cat([obs["cam_wide"][0], obs["cam_close"][0]])
    with torch.no_grad():
        floor = _median_s(lambda: paper.image_encoder.backbone(pixel_values=images), args.repeats)
    result["paper"] = {"observation_tokens": paper.config.n_obs_tokens, "parameters": paper.parameter_counts(),
                       "predict_action_s": _median_s(lambda: paper.predict_action(obs), args.repeats),
                       "backbone_four_images_s": floor}
    del paper

    lite = FMTPolicy(FMTConfig.preset("lite"), NORMALIZER)
    lite.eval()
    obs = _obs(lite.config, 1)
    predict = _median_s(lambda: lite.predict_action(obs), args.repeats * 4)
    lite.train()
    batch = _obs(lite.config, 32)
    batch["action"] = torch.randn(32, lite.config.horizon, 10)
    batch["action_is_pad"] = torch.zeros(32, lite.config.horizon, dtype=torch.bool)
    optimizer = torch.optim.AdamW(lite.parameters(), lr=1e-4)

    def step():
        loss = lite.compute_loss(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    train = _median_s(step, args.repeats * 2)
    result["lite"] = {"observation_tokens": lite.config.n_obs_tokens, "parameters": lite.parameter_counts(),
                      "predict_action_s": predict, "train_step_batch32_s": train, "train_samples_per_s": 32 / train}
    print(json.dumps(result, indent=2))
    if args.out:
        write_json_atomic(args.out, result)


if __name__ == "__main__":
    main()
