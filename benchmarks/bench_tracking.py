"""Speed of marker tracking at the tracker's resolution, on one core; prints JSON.

    .venv/bin/python benchmarks/bench_tracking.py [--frames 60] [--out runs/bench_tracking.json]

Renders a path of tracker frames (1280 x 720) once, then times, with OpenCV limited to one
thread: marker detection with edge refinement, the joint cube PnP, and both together (the
issue's target: at least 30 frames/s). Rendering speed is printed for reference.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import manipforce_lite  # noqa: F401  (first: offscreen GL back end)
import cv2
import numpy as np

from manipforce_lite import tracking
from manipforce_lite.files import write_json_atomic
from manipforce_lite.markers import CameraCalibration
from manipforce_lite.sim.motions import WaypointMotion
from manipforce_lite.sim.tracker import TrackingRig, tracking_waypoints


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    with TrackingRig() as rig:
        motion = WaypointMotion(tuple(tracking_waypoints(0, 6)), hold_s=0.2, move_s=1.0)
        times = np.linspace(0, motion.duration_s, args.frames)
        images = []
        start = time.perf_counter()
        for t in times:
            rig.device.place(motion(t), 0.05)
            images.append(rig.render())
        render_s = time.perf_counter() - start
        calibration = CameraCalibration.ideal(rig.camera().K, rig.tracker.width_px, rig.tracker.height_px)
        layout = rig.layout

    detector = tracking.MarkerDetector(layout.dictionary)
    start = time.perf_counter()
    detections = [detector.detect(image) for image in images]
    detect_s = time.perf_counter() - start
    start = time.perf_counter()
    observations = [tracking.estimate_cube_pose(d, calibration, layout) for d in detections]
    pose_s = time.perf_counter() - start
    plain = tracking.MarkerDetector(layout.dictionary, refine_edges=False)
    start = time.perf_counter()
    for image in images:
        plain.detect(image)
    plain_s = time.perf_counter() - start

    n = len(images)
    results = {
        "machine": platform.machine(), "opencv": cv2.__version__, "threads": cv2.getNumThreads(),
        "image": f"{images[0].shape[1]}x{images[0].shape[0]}", "frames": n,
        "detections_with_pose": sum(bool(o) for o in observations),
        "render_fps": n / render_s,
        "detect_fps": n / detect_s,
        "detect_without_edge_refinement_fps": n / plain_s,
        "cube_pose_only_fps": n / pose_s,
        "cube_pose_end_to_end_fps": n / (detect_s + pose_s),
    }
    print(json.dumps(results, indent=2))
    if args.out:
        write_json_atomic(args.out, results)


if __name__ == "__main__":
    main()
