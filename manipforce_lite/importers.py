"""Import of the official ManipForce release's zarr stores into the kit's training format.

The layout is the one the release's converter writes (``scripts/processing/change_to_zarr.py``
of gist-ailab/ManipForce, checked against its commits 0471289 and b7935cc, which agree): a zarr
v2 directory store with two groups and every episode concatenated along axis 0.

    data/handeye_cam_1        (N, H, W, 3) uint8 RGB, the hand-eye camera (1280 x 800, 30 Hz)
    data/handeye_cam_2        (N, H, W, 3) uint8 RGB, the additional camera (640 x 480)
    data/action               (N, 8) float32: position step to the next frame in the current
                              frame's axes (m), rotation step R_i^-1 R_i+1 as a quaternion
                              x y z w, gripper state (1 open, 0 closed); the last frame's
                              step is the identity
    data/state                (N, 7) float32: position minus the first frame's (tracker axes,
                              m), rotation R_0^-1 R_i as a quaternion x y z w
    data/pose_wrt_start       (N, 7) float32: the same relative to state[0]
    data/ft_data              (M, 6) float32: Fx Fy Fz Tx Ty Tz, gravity-compensated at capture
                              (200 Hz), minus a per-episode mean unless disabled
    data/img_timestamps       (N,) float64 and
    data/ft_timestamps        (M,) float64: wall-clock stamps as YYYYMMDDHHMMSSmmm digits
    meta/episode_ends         (E,) int64 cumulative image rows (= meta/episode_img_ends)
    meta/episode_ft_ends      (E,) int64 cumulative F/T rows
    meta attributes           total_img_steps, total_ft_steps, episodes, episode_gripping_biases

What the import does with it:

- Stamps become float64 seconds on each episode's clock (zero at its earliest sample), parsed
  exactly. Stored as float64, 17-digit stamps are rounded to multiples of 4 ms (they exceed 2^53):
  a stamp at :59.998 or :59.999 reads :60.000, which carries into the next minute, and samples
  closer than 4 ms apart (a 500 Hz sensor) can share a stamp; such ties are spread evenly
  between their neighbours, and the episode records the stamps' resolution.
- Actions become the kit's 10-D form: the position step, rotation_6d of the rotation step and
  the gripper's opening after the step, in metres, mapped explicitly from the binary state
  (``gripper_open_m``, ``gripper_closed_m``).
- The TCP trajectory comes from ``state``. Its positions are differences in the tracker's axes
  and its rotations are relative to the first frame's, so the start's orientation in the
  tracker, R_0, is what relates the two; the actions' position steps, R_i^T (p_i+1 - p_i),
  determine it (a least-squares rotation over the episode, Kabsch), and the trajectory is
  stored in the start frame, consistent with the actions. Without ``state`` (or without motion
  to determine R_0) it is the integral of the actions from the identity.

Bad input is a ValueError that names the array and the episode.
"""

from __future__ import annotations

import datetime as dt
import warnings
from pathlib import Path

import numpy as np
import zarr
from scipy.spatial.transform import Rotation

from .geometry import integrate_pose_deltas, make_transform, pose7_from_transform, rotation_6d_from_matrix
from .processing import TRAINING_SCHEMA
from .recording import Episode, RecordingStore, Stream

__all__ = ["digits_to_milliseconds", "digits_to_seconds", "read_official_store", "import_official_store",
           "start_orientation"]

_REQUIRED = ("data/handeye_cam_1", "data/handeye_cam_2", "data/action", "data/img_timestamps", "data/ft_data",
             "data/ft_timestamps", "meta/episode_ends", "meta/episode_ft_ends")
# How far an episode's F/T may start or end from its images, in image periods (the two recorders
# start and stop within a frame or two of each other).
MAX_SPAN_OFFSET_FRAMES = 3
_MIN_DIGIT_STAMP = 10 ** 16  # YYYYMMDDHHMMSSmmm: 17 digits from the year 1000 on


def digits_to_milliseconds(stamps: np.ndarray, name: str = "timestamps") -> np.ndarray:
    """YYYYMMDDHHMMSSmmm digit numbers (int, or float64 as the release stores them) -> int64
    milliseconds since the POSIX epoch. Exact: no float arithmetic on the way, and the seconds
    field may read 60 (a float64 stamp rounded up from :59.998), which carries into the minute."""
    stamps = np.asarray(stamps)
    out = np.empty(len(stamps), np.int64)
    for i, value in enumerate(stamps):
        number = int(value)  # a float64 holds an integer exactly here: int() of it is exact
        rest, ms = divmod(number, 1000)
        rest, second = divmod(rest, 100)
        rest, minute = divmod(rest, 100)
        rest, hour = divmod(rest, 100)
        rest, day = divmod(rest, 100)
        year, month = divmod(rest, 100)
        try:
            if not (number >= _MIN_DIGIT_STAMP and second <= 60 and minute <= 59 and hour <= 23):
                raise ValueError
            moment = dt.datetime(year, month, day, hour, minute, tzinfo=dt.timezone.utc) + dt.timedelta(seconds=second)
        except ValueError:
            hint = " (stamps regenerated from 0, as the release's --regenerate-ft-timestamps writes them, are not " \
                   "on the images' clock)" if 0 <= number < _MIN_DIGIT_STAMP else ""
            raise ValueError(f"{name}[{i}] ({value!r}) is not a YYYYMMDDHHMMSSmmm stamp{hint}") from None
        out[i] = int(moment.timestamp()) * 1000 + ms
    return out


def digits_to_seconds(stamps: np.ndarray, name: str = "timestamps") -> np.ndarray:
    """YYYYMMDDHHMMSSmmm digit numbers -> POSIX seconds (float64)."""
    return digits_to_milliseconds(stamps, name) / 1000.0


def _untie(ms: np.ndarray, where: str) -> tuple[np.ndarray, float]:
    """(N,) int64 milliseconds that may repeat (quantized stamps of a fast stream) -> strictly
    increasing float64 milliseconds, each run of equal stamps spread evenly up to the next
    stamp (the last run over the median step); and the stamps' resolution (ms). A stamp that
    goes back in time is a ValueError naming its index."""
    steps = np.diff(ms)
    if np.any(steps < 0):
        i = int(np.argmax(steps < 0)) + 1
        raise ValueError(f"{where}: stamp {i} ({ms[i]} ms) is earlier than stamp {i - 1} ({ms[i - 1]} ms)")
    positive = steps[steps > 0]
    resolution = float(np.gcd.reduce(positive)) if len(positive) else 0.0
    if len(positive) == len(steps):
        return ms.astype(np.float64), resolution
    if not len(positive):
        raise ValueError(f"{where}: all {len(ms)} stamps are equal")
    out = ms.astype(np.float64)
    starts = np.flatnonzero(np.r_[True, steps > 0])  # first index of each run of equal stamps
    ends = np.r_[starts[1:], len(ms)]
    typical = float(np.median(positive))
    for start, end in zip(starts, ends):
        if end - start > 1:
            span = (ms[end] - ms[start]) if end < len(ms) else typical * (end - start)
            out[start:end] = ms[start] + span * np.arange(end - start) / (end - start)
    return out, resolution


def _episode_bounds(ends: np.ndarray, n_rows: int, name: str, path: Path) -> list[tuple[int, int]]:
    """[start, end) rows per episode from cumulative ends; ValueError naming the array and the
    episode for an end that decreases, an empty episode, or ends past or short of the data."""
    ends = np.asarray(ends)
    if ends.ndim != 1 or not len(ends) or ends.dtype.kind not in "iu":
        raise ValueError(f"{path}/{name}: expected a non-empty 1-D integer array, got {ends.dtype} {ends.shape}")
    bounds, start = [], 0
    for e, end in enumerate(int(v) for v in ends):
        if end < start:
            raise ValueError(f"{path}/{name}: episode {e} ends at row {end}, before its start {start} (decreasing ends)")
        if end == start:
            raise ValueError(f"{path}/{name}: episode {e} is empty (rows {start}-{end})")
        bounds.append((start, end))
        start = end
    if start != n_rows:
        raise ValueError(f"{path}/{name}: the last episode ends at row {start}, but the data hold {n_rows} rows "
                         f"({'past' if start > n_rows else 'short of'} the data)")
    return bounds


def start_orientation(positions: np.ndarray, rotations_rel: np.ndarray, steps_local: np.ndarray) -> np.ndarray | None:
    """R_0, the start's orientation in the tracker, from a trajectory stored as the release's
    ``state`` and its actions' position steps: (N, 3) positions relative to the start in tracker
    axes, (N, 3, 3) rotations R_0^-1 R_i, (N-1, 3) steps R_i^T (p_i+1 - p_i). The steps say
    R_0^T (p_i+1 - p_i) = R_0^-1 R_i step_i; the least-squares R_0 (Kabsch). None where the
    motion spans less than two directions (R_0 is then not determined)."""
    world = np.diff(positions, axis=0)  # p_i+1 - p_i, tracker axes
    start = np.einsum("nij,nj->ni", rotations_rel[:-1], steps_local)  # the same step, start axes
    keep = np.linalg.norm(world, axis=1) > 1e-6
    if keep.sum() < 3 or np.linalg.svd(world[keep], compute_uv=False)[1] < 1e-4 * np.linalg.norm(world[keep]):
        return None
    # R_0^T world_i = start_i: the rotation taking world to start, R_0^T = V U^T of their covariance.
    U, _, Vt = np.linalg.svd(world[keep].T @ start[keep])
    sign = np.sign(np.linalg.det(Vt.T @ U.T))
    R0_T = Vt.T @ np.diag([1.0, 1.0, sign]) @ U.T
    return R0_T.T


# What the release's gripper states 1 (open) and 0 (closed) stand for, in m, where a store does not say.
GRIPPER_OPEN_M, GRIPPER_CLOSED_M = 0.08, 0.0


def read_official_store(path: str | Path, *, gripper_open_m: float | None = None,
                        gripper_closed_m: float | None = None) -> list[Episode]:
    """The release's episodes as kit training episodes (streams of processing.TRAINING_SCHEMA,
    except truth_tcp_pose, which a real recording has not). ``gripper_open_m`` /
    ``gripper_closed_m``: the opening the release's gripper state 1 (open) and 0 (closed) stand
    for; states in between (interpolated frames) map linearly. None: what the store's
    ``meta`` attributes say (an export of the kit's records them), else 0.08 m and 0."""
    path = Path(path)
    group = _open_release(path)
    data = group["data"]
    attrs = dict(group["meta"].attrs)
    gripper_open_m = gripper_open_m if gripper_open_m is not None else attrs.get("gripper_open_m", GRIPPER_OPEN_M)
    gripper_closed_m = gripper_closed_m if gripper_closed_m is not None else \
        attrs.get("gripper_closed_m", GRIPPER_CLOSED_M)
    n_img, n_ft = data["handeye_cam_1"].shape[0], data["ft_data"].shape[0]
    img_bounds = _episode_bounds(group["meta/episode_ends"][:], n_img, "meta/episode_ends", path)
    ft_bounds = _episode_bounds(group["meta/episode_ft_ends"][:], n_ft, "meta/episode_ft_ends", path)
    if len(img_bounds) != len(ft_bounds):
        raise ValueError(f"{path}: {len(img_bounds)} episodes in meta/episode_ends, {len(ft_bounds)} in "
                         f"meta/episode_ft_ends")
    biases = attrs.get("episode_gripping_biases")
    episodes = []
    for e, ((start, end), (ft_start, ft_end)) in enumerate(zip(img_bounds, ft_bounds)):
        where = f"{path}, episode {e}"
        img_ms = digits_to_milliseconds(data["img_timestamps"][start:end], f"{where}, data/img_timestamps")
        ft_ms = digits_to_milliseconds(data["ft_timestamps"][ft_start:ft_end], f"{where}, data/ft_timestamps")
        (img_ms, img_res), (ft_ms, ft_res) = (_untie(img_ms, f"{where}, data/img_timestamps"),
                                              _untie(ft_ms, f"{where}, data/ft_timestamps"))
        t0 = min(img_ms[0], ft_ms[0])
        img_t, ft_t = (img_ms - t0) / 1000.0, (ft_ms - t0) / 1000.0
        _check_spans(img_t, ft_t, where)
        raw = np.asarray(data["action"][start:end], dtype=np.float64)
        ft = np.asarray(data["ft_data"][ft_start:ft_end], dtype=np.float64)
        for name, values in (("action", raw), ("ft_data", ft)):
            bad = ~np.isfinite(values).all(axis=1)
            if bad.any():
                raise ValueError(f"{where}, data/{name}: row {start if name == 'action' else ft_start}"
                                 f"+{int(np.argmax(bad))} is not finite")
        dR = Rotation.from_quat(raw[:, 3:7]).as_matrix()  # x y z w, scipy's order
        width = gripper_closed_m + np.clip(raw[:, 7], 0.0, 1.0) * (gripper_open_m - gripper_closed_m)
        actions = np.concatenate([raw[:-1, :3], rotation_6d_from_matrix(dR[:-1]), width[1:, None]], axis=1)
        p, R = _trajectory(data, start, end, raw, dR, where)
        streams = {
            "cam_wide": Stream(img_t, np.asarray(data["handeye_cam_1"][start:end])),
            "cam_close": Stream(img_t, np.asarray(data["handeye_cam_2"][start:end])),
            "tcp_pose": Stream(img_t, pose7_from_transform(make_transform(R, p))),
            "gripper_width": Stream(img_t, width),
            "action": Stream(img_t[:-1], actions),
            "ft": Stream(ft_t, ft),
        }
        meta = {"source": str(path), "episode": e, "timestamp_resolution_s": max(img_res, ft_res) / 1000.0,
                "gripper_open_m": gripper_open_m, "gripper_closed_m": gripper_closed_m}
        if biases is not None and e < len(biases) and biases[e] is not None:
            meta["ft_gripping_bias_subtracted"] = [float(v) for v in biases[e]]
        episodes.append(Episode(streams, meta))
    return episodes


def _open_release(path: Path):
    """The release's zarr group at ``path``, checked: its arrays there, with matching row counts
    and row shapes; ValueError naming the array otherwise."""
    try:
        group = zarr.open_group(str(path), mode="r")
    except Exception as e:
        raise ValueError(f"{path}: not a zarr store ({e})") from None
    missing = [k for k in _REQUIRED if k not in group]
    if missing:
        flat = "handeye_cam_1" in group and "data" not in group
        raise ValueError(f"{path}: not in the release's layout, missing {missing}"
                         + (" (the release keeps its arrays under data/)" if flat else ""))
    data = group["data"]
    n_img, n_ft = data["handeye_cam_1"].shape[0], data["ft_data"].shape[0]
    for name, rows in (("handeye_cam_2", n_img), ("action", n_img), ("img_timestamps", n_img),
                       ("ft_timestamps", n_ft), *((k, n_img) for k in ("state",) if k in data)):
        if data[name].shape[0] != rows:
            raise ValueError(f"{path}/data/{name}: {data[name].shape[0]} rows, expected {rows}")
    for name, width in (("action", 8), ("ft_data", 6), ("state", 7)):
        if name in data and data[name].shape[1:] != (width,):
            raise ValueError(f"{path}/data/{name}: rows of shape {data[name].shape[1:]}, expected ({width},)")
    return group


def _check_spans(img_t: np.ndarray, ft_t: np.ndarray, where: str) -> None:
    """ValueError when an episode's F/T starts or ends more than MAX_SPAN_OFFSET_FRAMES image
    periods away from its images: ends arrays that do not match put one episode's samples in
    another (meta/episode_ft_ends against meta/episode_ends)."""
    period = float(np.median(np.diff(img_t))) if len(img_t) > 1 else 1 / 30
    slack = MAX_SPAN_OFFSET_FRAMES * period
    for what, ft, img in (("starts", ft_t[0], img_t[0]), ("ends", ft_t[-1], img_t[-1])):
        if abs(ft - img) > slack:
            side = "before" if ft < img else "after"
            raise ValueError(f"{where}: its F/T {what} {abs(ft - img):.3g} s {side} its images (more than "
                             f"{MAX_SPAN_OFFSET_FRAMES} frames): do meta/episode_ft_ends and meta/episode_ends "
                             f"cut the streams at the same episodes?")


def _trajectory(data, start: int, end: int, raw: np.ndarray, dR: np.ndarray, where: str):
    """(N, 3) positions and (N, 3, 3) rotations of the TCP in the episode's start frame: from
    ``state`` aligned by :func:`start_orientation`, else the actions integrated from the identity."""
    if "state" in data:
        state = np.asarray(data["state"][start:end], dtype=np.float64)
        if not np.isfinite(state).all():
            raise ValueError(f"{where}, data/state: row {start}+{int(np.argmax(~np.isfinite(state).all(axis=1)))} "
                             f"is not finite")
        p_rel, R_rel = state[:, :3] - state[0, :3], Rotation.from_quat(state[:, 3:7]).as_matrix()
        R_rel = np.einsum("ji,njk->nik", R_rel[0], R_rel)  # relative to the first row, as pose_wrt_start
        R0 = start_orientation(p_rel, R_rel, raw[:-1, :3])
        if R0 is not None:
            return p_rel @ R0, R_rel  # R_0^T p, row-wise
        warnings.warn(f"{where}: too little motion to place data/state's positions in the start frame; "
                      f"the trajectory is the actions' integral", stacklevel=3)
    return integrate_pose_deltas(np.zeros(3), np.eye(3), raw[:-1, :3], dR[:-1])


def import_official_store(path: str | Path, out_path: str | Path, **options) -> RecordingStore:
    """Convert the release's store at ``path`` into a kit training store at ``out_path``
    (``options``: :func:`read_official_store`'s)."""
    episodes = read_official_store(path, **options)  # every check passes before anything is written
    out = RecordingStore.create(out_path, TRAINING_SCHEMA, name="training")
    for episode in episodes:
        out.append(episode)
    return out
