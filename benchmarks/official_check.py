"""A training store through the official release's layout and back; prints JSON.

    .venv/bin/python benchmarks/official_check.py [--store runs/quick/grid/gear_assembly/train.zarr]
        [--actions tracked] [--out FILE]

Exports ``--store`` with ``export_official_store`` into a temporary folder, reads the export
with ``read_official_store`` and compares every episode with the store's: the images (equal or
not), and the largest differences of the image and F/T stamps (s, on each episode's clock), the
F/T (N and Nm), the start-frame trajectory's positions (m) and the actions (the tracked steps,
or with ``--actions commanded`` the commanded ones against ``target_action``); with the
export's and the import's seconds and the export's size.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from manipforce_lite.export_official import export_official_store
from manipforce_lite.files import write_json_atomic
from manipforce_lite.geometry import transform_from_pose7
from manipforce_lite.importers import read_official_store
from manipforce_lite.recording import RecordingStore


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", default="runs/quick/grid/gear_assembly/train.zarr")
    parser.add_argument("--actions", choices=["tracked", "commanded"], default="tracked")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    store = RecordingStore.open(args.store)
    worst = {"images_equal": True, "image_stamps_s": 0.0, "ft_stamps_s": 0.0, "ft_n_and_nm": 0.0,
             "positions_m": 0.0, "actions_m_and_6d": 0.0}
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        out = export_official_store(store, Path(tmp) / "release.zarr", actions=args.actions)
        export_s = time.perf_counter() - started
        size_mb = sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) / 1e6
        started = time.perf_counter()
        back = read_official_store(out)
        import_s = time.perf_counter() - started
    reference = "action" if args.actions == "tracked" else "target_action"
    for e, episode in enumerate(back):
        original = store.episode(e)
        worst["images_equal"] &= all(np.array_equal(episode[camera].data, original[camera].data)
                                     for camera in ("cam_wide", "cam_close"))
        t0 = min(original["cam_wide"].time_s[0], original["ft"].time_s[0])
        for key, stream in (("image_stamps_s", "cam_wide"), ("ft_stamps_s", "ft")):
            worst[key] = max(worst[key], float(np.abs(episode[stream].time_s - (original[stream].time_s - t0)).max()))
        ft_error = float(np.abs(episode["ft"].data - original["ft"].data).max())
        worst["ft_n_and_nm"] = max(worst["ft_n_and_nm"], ft_error)
        T = transform_from_pose7(original["tcp_pose"].data)
        relative = np.einsum("ij,njk->nik", np.linalg.inv(T[0]), T)
        back_T = transform_from_pose7(episode["tcp_pose"].data)
        worst["positions_m"] = max(worst["positions_m"], float(np.abs(back_T[:, :3, 3] - relative[:, :3, 3]).max()))
        actions = original[reference].data.copy()
        actions[:, 9] = original["gripper_width"].data[1:]  # the release keeps the jaws' state, not the command
        action_error = float(np.abs(episode["action"].data - actions).max())
        worst["actions_m_and_6d"] = max(worst["actions_m_and_6d"], action_error)
    result = {"store": str(store.path), "episodes": len(store), "actions": args.actions, "export_s": export_s,
              "import_s": import_s, "export_mb": size_mb, "largest_differences": worst}
    print(json.dumps(result, indent=2))
    if args.out:
        write_json_atomic(args.out, result)


if __name__ == "__main__":
    main()
