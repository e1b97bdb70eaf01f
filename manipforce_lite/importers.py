"""Import of the official ManipForce release's zarr layout into the kit's training format.

The release stores, in one zarr v2 group, every episode concatenated:

    handeye_cam_1, handeye_cam_2   (N, H, W, 3) uint8 wrist images
    action                         (N, 8): delta position (3), delta quaternion x y z w (4), gripper
    img_timestamps                 (N,) wall-clock times as YYYYMMDDHHMMSSmmm digit numbers
    ft_data, ft_timestamps         (M, 6), (M,) the F/T stream and its times, same digit format
    meta/episode_ends              (E,) end row of each episode in the image arrays
    meta/episode_ft_ends           (E,) end row of each episode in the F/T arrays

Timestamps become float64 seconds on each episode's clock (zero at its earliest sample); actions
become the kit's 10-D form (delta position, rotation_6d of the delta rotation, gripper); the
TCP trajectory, which the release does not store, is the integral of the actions from the
identity. Digit timestamps stored as float64 lose precision (2e16 > 2^53): they come out
quantized to a few milliseconds, which the importer reports rather than hides.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import zarr
from scipy.spatial.transform import Rotation

from .geometry import integrate_pose_deltas, make_transform, pose7_from_transform, rotation_6d_from_matrix
from .processing import TRAINING_SCHEMA
from .recording import Episode, RecordingStore, Stream

__all__ = ["digits_to_milliseconds", "digits_to_seconds", "read_official_store", "import_official_store"]

_KEYS = ("handeye_cam_1", "handeye_cam_2", "action", "img_timestamps", "ft_data", "ft_timestamps",
         "meta/episode_ends", "meta/episode_ft_ends")


def digits_to_milliseconds(stamps: np.ndarray) -> np.ndarray:
    """YYYYMMDDHHMMSSmmm digit numbers (int, or float as the release stores them) -> int64
    milliseconds since the POSIX epoch, exactly (no float rounding on the way)."""
    stamps = np.asarray(stamps)
    out = np.empty(len(stamps), np.int64)
    for i, value in enumerate(stamps):
        text = f"{int(round(float(value))) if stamps.dtype.kind == 'f' else int(value):017d}"
        try:
            moment = dt.datetime.strptime(text[:14], "%Y%m%d%H%M%S").replace(tzinfo=dt.timezone.utc)
        except ValueError:
            raise ValueError(f"timestamp {i} ({value!r}) is not a YYYYMMDDHHMMSSmmm number") from None
        out[i] = int(moment.timestamp()) * 1000 + int(text[14:17])
    return out


def digits_to_seconds(stamps: np.ndarray) -> np.ndarray:
    """YYYYMMDDHHMMSSmmm digit numbers -> POSIX seconds (float64)."""
    return digits_to_milliseconds(stamps) / 1000.0


def read_official_store(path: str | Path) -> list[Episode]:
    """The release's episodes as kit training episodes (streams of processing.TRAINING_SCHEMA,
    except truth_tcp_pose, which a real recording has not)."""
    path = Path(path)
    try:
        group = zarr.open_group(str(path), mode="r")
    except Exception as e:
        raise ValueError(f"{path}: not a zarr store ({e})") from None
    missing = [k for k in _KEYS if k not in group]
    if missing:
        raise ValueError(f"{path}: not in the official layout, missing {missing}")
    ends, ft_ends = np.asarray(group["meta/episode_ends"][:]), np.asarray(group["meta/episode_ft_ends"][:])
    if len(ends) != len(ft_ends):
        raise ValueError(f"{path}: {len(ends)} image episode ends but {len(ft_ends)} F/T episode ends")
    episodes = []
    start, ft_start = 0, 0
    for e, (end, ft_end) in enumerate(zip(ends, ft_ends)):
        img_ms = digits_to_milliseconds(group["img_timestamps"][start:end])
        ft_ms = digits_to_milliseconds(group["ft_timestamps"][ft_start:ft_end])
        t0 = min(img_ms[0], ft_ms[0])
        img_t, ft_t = (img_ms - t0) / 1000.0, (ft_ms - t0) / 1000.0
        raw_action = np.asarray(group["action"][start:end], dtype=np.float64)
        for name, t in (("img_timestamps", img_t), ("ft_timestamps", ft_t)):
            bad = np.flatnonzero(np.diff(t) <= 0)
            if len(bad):
                raise ValueError(f"{path}, episode {e}, {name}: not increasing at index {bad[0] + 1}")
        dR = Rotation.from_quat(raw_action[:, 3:7]).as_matrix()  # x y z w, scipy's order
        actions = np.concatenate([raw_action[:, :3], rotation_6d_from_matrix(dR), raw_action[:, 7:8]], axis=1)[:-1]
        p, R = integrate_pose_deltas(np.zeros(3), np.eye(3), raw_action[:-1, :3], dR[:-1])
        streams = {
            "cam_wide": Stream(img_t, np.asarray(group["handeye_cam_1"][start:end])),
            "cam_close": Stream(img_t, np.asarray(group["handeye_cam_2"][start:end])),
            "tcp_pose": Stream(img_t, pose7_from_transform(make_transform(R, p))),
            "gripper_width": Stream(img_t, raw_action[:, 7].copy()),
            "action": Stream(img_t[:-1], actions),
            "ft": Stream(ft_t, np.asarray(group["ft_data"][ft_start:ft_end], dtype=np.float64)),
        }
        resolution = float(np.min(np.diff(np.unique(np.concatenate([img_t, ft_t]))))) if len(img_t) > 1 else 0.0
        episodes.append(Episode(streams, {"source": str(path), "episode": e, "timestamp_resolution_s": resolution}))
        start, ft_start = end, ft_end
    return episodes


def import_official_store(path: str | Path, out_path: str | Path) -> RecordingStore:
    """Convert the release's store at ``path`` into a kit training store at ``out_path``."""
    out = RecordingStore.create(out_path, TRAINING_SCHEMA, name="training")
    for episode in read_official_store(path):
        out.append(episode)
    return out
