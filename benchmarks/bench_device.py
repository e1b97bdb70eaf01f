"""Speed of the simulated device and of gravity compensation; prints JSON (and writes it with --out).

    .venv/bin/python benchmarks/bench_device.py [--seconds 20] [--out runs/bench_device.json]

Numbers: physics steps per second of the bare device scene, of a recording with F/T and IMU at
200 Hz (the loop notebook 01 runs), the real-time factor of that recording, and samples per
second of identify_tool / compensate / estimate_gravity.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import manipforce_lite  # noqa: F401  (first: offscreen GL back end)
import mujoco
import numpy as np

from manipforce_lite import gravity
from manipforce_lite.files import write_json_atomic
from manipforce_lite.sim.device import Device, build_device_scene
from manipforce_lite.sim.motions import WaypointMotion, tilt_test_poses
from manipforce_lite.sim.sensors import record


def _timed(fn, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per measurement")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()

    model = build_device_scene().compile()
    data = mujoco.MjData(model)
    device = Device(model, data)
    device.settle(0.5)
    n_steps = int(args.seconds / model.opt.timestep)

    def bare():
        for _ in range(n_steps):
            mujoco.mj_step(model, data)

    motion = WaypointMotion(tuple(tilt_test_poses(device.target_pose())), hold_s=1.0, move_s=2.0)
    log_box = {}

    def recording():
        log_box["log"] = record(device, motion, args.seconds, seed=0)

    t_bare = _timed(bare)
    t_record = _timed(recording, repeat=1)  # a recording moves the device: time it once
    log = log_box["log"]
    g = log.truth["gravity_ft"]
    tool = gravity.ToolParams(0.7, np.array([0.01, 0.01, 0.03]))
    n = len(log.wrench_raw)
    t_comp = _timed(lambda: gravity.compensate(log.wrench_raw, g, tool), repeat=20)
    t_filter = _timed(lambda: gravity.estimate_gravity(log.imu_times_s, log.accel_mps2, log.gyro_rad_s))
    poses = np.linspace(0, n - 1, 24).astype(int)
    t_identify = _timed(lambda: gravity.identify_tool(g[poses], log.wrench_raw[poses]), repeat=20)

    results = {
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
        "simulated_s": args.seconds,
        "bare_physics_steps_per_s": n_steps / t_bare,
        "recording_steps_per_s": n_steps / t_record,
        "recording_real_time_factor": args.seconds / t_record,
        "compensate_samples_per_s": n / t_comp,
        "estimate_gravity_samples_per_s": n / t_filter,
        "identify_tool_24_poses_ms": 1000 * t_identify,
    }
    print(json.dumps(results, indent=2))
    if args.out:
        write_json_atomic(args.out, results)


if __name__ == "__main__":
    main()
