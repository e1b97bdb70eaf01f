"""Demonstration collection speed, on one core; prints JSON.

    .venv/bin/python benchmarks/bench_collect.py [--task gear_assembly] [--episodes 6] [--physics-episodes 6]
        [--out runs/bench_collect.json]

Times `Collector.run` (scene built once, as `collect_demonstrations` does) for a task, on the
demonstration seeds: physics only (no recording; with the MuJoCo warnings raised over
``--physics-episodes``, a stability check: 0 expected), recording with both 96 px wrist cameras and
the tracker from ground truth + noise (the target: at least 5x real time), and recording with
the tracker from rendered 1280 x 720 frames. Also the compressed store size per demo-minute.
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

from manipforce_lite.config import DEMO_SEEDS
from manipforce_lite.files import write_json_atomic
from manipforce_lite.recording import RecordingStore
from manipforce_lite.sim.collect import Collector, RecorderSpec
from manipforce_lite.sim.tasks import get_task


def _speed(task: str, recorder, seeds):
    """(x real time, the episodes' results, MuJoCo warnings raised over them)."""
    with Collector(get_task(task), recorder) as collector:
        start = time.perf_counter()
        results, warnings = [], 0
        for seed in seeds:
            results.append(collector.run(seed))
            warnings += sum(int(w.number) for w in collector.data.warning)  # reset with the next episode
        wall = time.perf_counter() - start
    return sum(r.duration_s for r in results) / wall, results, warnings


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="gear_assembly")
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--physics-episodes", type=int, default=6)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    seeds = DEMO_SEEDS.seeds(args.episodes)
    physics, unrecorded, warnings = _speed(args.task, None, DEMO_SEEDS.seeds(args.physics_episodes))
    recorded, results, _ = _speed(args.task, RecorderSpec(wrist_px=96), seeds)
    rendered, _, _ = _speed(args.task, RecorderSpec(wrist_px=96, tracker="rendered"), seeds[:2])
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
        "machine": platform.machine(), "task": args.task, "episodes": len(seeds),
        "physics_only_x_real_time": physics,
        "physics_episodes": len(unrecorded), "physics_successes": sum(r.success for r in unrecorded),
        "mujoco_warnings": warnings,
        "recording_truth_tracker_x_real_time": recorded,
        "recording_rendered_tracker_x_real_time": rendered,
        "store_mb_per_demo_minute_96px": mb_per_minute,
    }
    print(json.dumps(output, indent=2))
    if args.out:
        write_json_atomic(args.out, output)


if __name__ == "__main__":
    main()
