"""Windowing speed, on one core; prints JSON.

    .venv/bin/python benchmarks/bench_windowing.py [--store runs/quick/grid/gear_assembly/train.zarr] [--out FILE]

Without a training store it builds synthetic episodes (30 Hz images, 200 Hz F/T, 96 px frames).
Measures: windows/s from in-memory arrays without images, one window at a time
(``WindowDataset.window`` minus the image gather) and vectorized over all anchors; and
samples/s of the torch dataset with images (the issue's targets: 20,000 and 1,000).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch

from manipforce_lite.files import write_json_atomic
from manipforce_lite.recording import RecordingStore
from manipforce_lite.windowing import (EpisodeArrays, Normalizer, WindowDataset, WindowSpec, action_chunk,
                                       image_indices, select_ft)


def _synthetic(n_episodes: int = 8, seconds: float = 8.0) -> list[EpisodeArrays]:
    rng = np.random.default_rng(0)
    out = []
    for e in range(n_episodes):
        t_img = np.arange(0.01, seconds, 1 / 30)
        t_ft = np.arange(0.0, seconds, 1 / 200)
        out.append(EpisodeArrays(t_img, {"cam_wide": rng.integers(0, 255, (len(t_img), 96, 96, 3), dtype=np.uint8),
                                         "cam_close": rng.integers(0, 255, (len(t_img), 96, 96, 3), dtype=np.uint8)},
                                 t_ft, rng.normal(size=(len(t_ft), 6)), rng.normal(size=(len(t_img) - 1, 10)), f"s{e}"))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", default=None)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    start = time.perf_counter()
    if args.store:
        store = RecordingStore.open(args.store)
        episodes = [EpisodeArrays.from_store(store, i) for i in range(len(store))]
    else:
        episodes = _synthetic()
    load_s = time.perf_counter() - start
    spec = WindowSpec(ft_rate_hz=120)  # below the native rate: the anti-aliasing path
    normalizer = Normalizer.fit(episodes)
    dataset = WindowDataset(episodes, spec, normalizer, image_px=96, train=True)
    n = len(dataset)

    # One window at a time, no images: F/T, frame indices, action chunk.
    start = time.perf_counter()
    for i in range(20_000):
        e, anchor = dataset.index[i % n]
        arrays = episodes[e]
        select_ft(arrays, arrays.image_time_s[anchor:anchor + 1], spec)
        image_indices(np.array([anchor]), spec)
        action_chunk(arrays.action, np.array([anchor]), spec, 0.0)
    single = 20_000 / (time.perf_counter() - start)
    # Vectorized over every anchor of every episode.
    start = time.perf_counter()
    total = 0
    for _ in range(10):
        for e, arrays in enumerate(episodes):
            anchors = dataset.index[dataset.index[:, 0] == e, 1]
            select_ft(arrays, arrays.image_time_s[anchors], spec)
            image_indices(anchors, spec)
            action_chunk(arrays.action, anchors, spec, 0.0)
            total += len(anchors)
    vectorized = total / (time.perf_counter() - start)
    # Torch samples with both cameras, augmentation on.
    start = time.perf_counter()
    for i in range(2000):
        dataset[i % n]
    with_images = 2000 / (time.perf_counter() - start)
    result = {"machine": platform.machine(), "episodes": len(episodes), "windows": n,
              "source": args.store or "synthetic", "load_and_preprocess_s": load_s,
              "windows_per_s_single_no_images": single, "windows_per_s_vectorized_no_images": vectorized,
              "samples_per_s_with_images": with_images}
    print(json.dumps(result, indent=2))
    if args.out:
        write_json_atomic(args.out, result)


if __name__ == "__main__":
    main()
