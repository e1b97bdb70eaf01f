"""Demonstration collection speed, on one core; prints JSON.

    .venv/bin/python benchmarks/bench_collect.py [--episodes 6] [--out runs/bench_collect.json]

Times `Collector.run` (scene built once, as `collect_demonstrations` does) for gear assembly:
physics only (no recording), recording with both 96 px wrist cameras and the tracker from
ground truth + noise (the issue's target: at least 5x real time), and recording with the
tracker from rendered 1280 x 720 frames. Also the compressed store size per demo-minute.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import tempfile
import time
from pathlib import Path

import manipforce_lite  # noqa: F401  (first: offscreen GL back end)
import cv2

from manipforce_lite.files import write_json_atomic
from manipforce_lite.recording import RecordingStore
from manipforce_lite.sim.collect import Collector, RecorderSpec
from manipforce_lite.sim.tasks import get_task


def _speed(recorder, seeds):
    with Collector(get_task("gear_assembly"), recorder) as collector:
        start = time.perf_counter()
        results = [collector.run(seed) for seed in seeds]
        wall = time.perf_counter() - start
    return sum(r.duration_s for r in results) / wall, results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    seeds = list(range(args.episodes))
    physics, _ = _speed(None, seeds)
    recorded, results = _speed(RecorderSpec(wrist_px=96), seeds)
    rendered, _ = _speed(RecorderSpec(wrist_px=96, tracker="rendered"), seeds[:2])
    folder = Path(tempfile.mkdtemp())
    try:
        store = RecordingStore.create(folder / "demos.zarr")
        for r in results:
            store.append(r.episode)
        minutes = sum(r.duration_s for r in results) / 60
        mb_per_minute = store.nbytes_stored() / 1e6 / minutes
    finally:
        shutil.rmtree(folder)
    output = {
        "machine": platform.machine(), "episodes": len(seeds),
        "physics_only_x_real_time": physics,
        "recording_truth_tracker_x_real_time": recorded,
        "recording_rendered_tracker_x_real_time": rendered,
        "store_mb_per_demo_minute_96px": mb_per_minute,
    }
    print(json.dumps(output, indent=2))
    if args.out:
        write_json_atomic(args.out, output)


if __name__ == "__main__":
    main()
