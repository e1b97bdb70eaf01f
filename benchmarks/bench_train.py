"""Training speed: end to end against a frozen, cached image encoder, side by side; prints JSON.

    .venv/bin/python benchmarks/bench_train.py [--store runs/quick/grid/gear_assembly/train.zarr] [--steps 30]
        [--batches 32,64] [--threads 2] [--lighter] [--out FILE]

On a training store (default: quick's gear store; without one, a synthetic store of 20
episodes of 8 s at 64 px), for the lite FMT at the store's image size: seconds per optimizer
step and windows per second, (a) end to end (images through the CNN, forward and backward, as
``train_variant`` trains by default) and (b) on the cached features of a frozen CNN
(``train_variant(image_encoder_from=...)``), each at every batch size asked for; the time to
build the cache (the CNN over every frame and its shifted copies, once per store); and the
seconds-to-trained-policy both imply for quick's recipe (4000 steps at batch 32). With
``--lighter``, (c): the cached run again without dropout and with a 2-layer diffusion decoder.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from manipforce_lite.files import write_json_atomic
from manipforce_lite.model import FeatureWindowDataset, FMTPolicy
from manipforce_lite.recording import RecordingStore
from manipforce_lite.variants import image_size_overrides, load_episodes, variant_config
from manipforce_lite.windowing import Normalizer, WindowDataset


def _synthetic_store(path: Path) -> RecordingStore:
    from manipforce_lite.processing import TRAINING_SCHEMA
    from manipforce_lite.recording import Episode, Stream

    rng = np.random.default_rng(0)
    store = RecordingStore.create(path, TRAINING_SCHEMA, name="synthetic")
    for e in range(20):
        t_img, t_ft = np.arange(0.02, 8.0, 1 / 30), np.arange(0.0, 8.0, 1 / 200)
        n = len(t_img)
        action = np.concatenate([rng.normal(size=(n - 1, 3)) * 1e-3, np.tile([1.0, 0, 0, 0, 1, 0], (n - 1, 1)),
                                 np.full((n - 1, 1), 0.04)], axis=1)
        streams = {"tcp_pose": Stream(t_img, np.tile([0, 0, 0, 1.0, 0, 0, 0], (n, 1))),
                   "action": Stream(t_img[:-1], action), "target_action": Stream(t_img[:-1], action),
                   "ft": Stream(t_ft, rng.normal(size=(len(t_ft), 6))),
                   **{cam: Stream(t_img, rng.integers(0, 255, (n, 64, 64, 3), dtype=np.uint8))
                      for cam in ("cam_wide", "cam_close")}}
        store.append(Episode(streams, {"seed": e}))
    return store


def _seconds_per_step(policy: FMTPolicy, dataset, batch_size: int, steps: int) -> float:
    """Median seconds of one optimizer step (batch assembly, forward, backward, AdamW)."""
    trainable = [p for p in policy.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(trainable, lr=1e-4)
    policy.train()
    order = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(0))
    times = []
    for k in range(steps + 2):
        start = time.perf_counter()
        batch = dataset.batch(order[k * batch_size:(k + 1) * batch_size])  # as train() assembles them
        loss = policy.compute_loss(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if k >= 2:  # warm-up
            times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", default="runs/quick/grid/gear_assembly/train.zarr")
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--batches", default="32,64")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--lighter", action="store_true", help="also: cached, dropout 0, 2 decoder layers")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        store = RecordingStore.open(args.store) if Path(args.store).exists() else _synthetic_store(Path(tmp) / "s.zarr")
        episodes = load_episodes(store)
        px = int(episodes[0].images["cam_wide"].shape[1])
        normalizer = Normalizer.fit(episodes)
        result = {"machine": platform.machine(), "threads": args.threads, "store": str(store.path),
                  "episodes": len(episodes), "image_px": px}
        runs = [("end_to_end", {}), ("cached", {"freeze_backbone": True})]
        if args.lighter:
            runs.append(("cached_lighter", {"freeze_backbone": True, "dropout": 0.0, "decoder_layers": 2}))
        for name, overrides in runs:
            result[name] = {}
            torch.manual_seed(0)
            config = variant_config("fmt", **overrides, **image_size_overrides(px))
            policy = FMTPolicy(config, normalizer)
            dataset = WindowDataset(episodes, config.window_spec(), normalizer, image_px=px, train=True)
            if config.freeze_backbone:
                start = time.perf_counter()
                dataset = FeatureWindowDataset(dataset, policy.image_encoder, n_shifted_copies=3)
                result["cache_build_s"] = time.perf_counter() - start
                result["cache_mb"] = dataset.nbytes() / 2 ** 20
            result["windows"] = len(dataset)
            for batch_size in (int(b) for b in args.batches.split(",")):
                s = _seconds_per_step(policy, dataset, batch_size, args.steps)
                result[name][str(batch_size)] = {
                    "s_per_step": s, "windows_per_s": batch_size / s}
    e2e, cached = result["end_to_end"]["32"]["s_per_step"], result["cached"]["32"]["s_per_step"]
    result["quick_recipe_s"] = {"end_to_end": 4000 * e2e, "cached": 4000 * cached + result["cache_build_s"]}
    result["speedup_at_batch_32"] = e2e / cached
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        write_json_atomic(args.out, result)


if __name__ == "__main__":
    main()
