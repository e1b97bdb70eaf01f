"""Export of a kit training store in the official ManipForce release's zarr layout.

The layout is the one :mod:`manipforce_lite.importers` reads (the release's converter's; see
that module for each array's meaning), so the release's own training code, whose dataset reads
``data/handeye_cam_1``, ``handeye_cam_2``, ``action``, ``state``, ``pose_wrt_start``,
``img_timestamps``, ``ft_data``, ``ft_timestamps`` and ``meta/episode_ends``,
``episode_img_ends``, ``episode_ft_ends``, can train on the kit's demonstrations (checked here
against the layout the import reads, not by running that code, which needs an environment of
its own); an export imported again gives back the store's episodes
(``tests/test_export_official.py``).

What is written, per episode, all episodes concatenated along axis 0 (a zarr v2 directory
store, as the release's code opens with zarr 2):

    handeye_cam_1, handeye_cam_2   the store's ``cam_wide`` and ``cam_close`` frames, uint8 RGB
    state, pose_wrt_start          the tracked TCP (``tcp_pose``) relative to the episode's first
                                   frame: position p_i - p_0 in the tracker's axes (m) and
                                   rotation R_0^-1 R_i as a quaternion x y z w, its sign kept
                                   continuous from frame to frame (the release's sampler
                                   interpolates these rows); float32
    action                         (N, 8) float32: the step from each frame to the next in the
                                   frame's own axes (position, m; rotation as a quaternion x y z
                                   w) and the gripper state at the frame, 1 open and 0 closed:
                                   the width between ``gripper_closed_m`` and ``gripper_open_m``
                                   (by default the store's narrowest and widest), linearly and
                                   clipped to [0, 1], as the import reads it back; the last
                                   frame's step is the identity. The
                                   step is the tracked TCP's (``actions="tracked"``, what the
                                   release records) or the demonstrator's commanded target's
                                   (``"commanded"``, the kit's training default; the import
                                   then places the trajectory a little off, about 1.6 mm on
                                   gear, as it finds the start's orientation from the steps)
    ft_data                        (M, 6) float32: the gravity-compensated wrench, N and Nm, at
                                   the store's F/T rate on its own clock, no per-episode mean
                                   removed
    img_timestamps, ft_timestamps  float64 YYYYMMDDHHMMSSmmm digits, the release's stamps: each
                                   episode's clock placed at ``start`` plus ``episode_gap_s``
                                   times its index, to the millisecond (as float64 such stamps
                                   hold multiples of 4 ms, as the release's do: the import
                                   spreads the samples that share one evenly again)

Every image frame is written, the last one (which has no action in the kit's store) with an
identity step, so the release's rows are the store's frames one for one. ``meta``'s attributes
are the release's (``total_img_steps``, ``total_ft_steps``, ``episodes``) and the widths the
gripper states stand for (``gripper_open_m``, ``gripper_closed_m``), which the import takes.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import zarr
from scipy.spatial.transform import Rotation

from .export import built_beside, store_to_export
from .geometry import matrix_from_rotation_6d, transform_from_pose7
from .recording import RecordingStore

__all__ = ["milliseconds_to_digits", "export_official_store", "RELEASE_EPOCH"]

# Where exported episodes' clocks start: any moment works (the release's stamps are wall-clock
# times); a fixed one makes an export of the same store the same bytes.
RELEASE_EPOCH = dt.datetime(2026, 1, 1, tzinfo=dt.timezone.utc)


def milliseconds_to_digits(ms: np.ndarray) -> np.ndarray:
    """(N,) int64 milliseconds since the POSIX epoch -> (N,) int64 YYYYMMDDHHMMSSmmm digit
    numbers (UTC), the inverse of :func:`~manipforce_lite.importers.digits_to_milliseconds`."""
    out = np.empty(len(ms), np.int64)
    for i, value in enumerate(np.asarray(ms, dtype=np.int64)):
        seconds, millis = divmod(int(value), 1000)
        moment = dt.datetime.fromtimestamp(seconds, tz=dt.timezone.utc)
        out[i] = int(moment.strftime("%Y%m%d%H%M%S")) * 1000 + millis
    return out


def export_official_store(store: RecordingStore | str | Path, out_path: str | Path, *, actions: str = "tracked",
                          gripper_open_m: float | None = None, gripper_closed_m: float | None = None,
                          episodes: Sequence[int] | None = None, start: dt.datetime = RELEASE_EPOCH,
                          episode_gap_s: float = 3600.0) -> Path:
    """Write ``store``'s episodes (a training store, processing.TRAINING_SCHEMA; ``episodes``:
    their indices, default all) in the release's layout at ``out_path`` (see the module
    docstring); returns ``out_path``, which must not exist yet. Built beside it and renamed into
    place, so a failure leaves nothing half written. ``start`` (timezone-aware): the first
    exported episode's clock zero; the k-th's is ``k * episode_gap_s`` later. Bad input (a stream
    missing, a commanded step that is not a rotation, an episode longer than ``episode_gap_s``)
    is a ValueError naming the store and the episode, and the stream and row where there is one."""
    if actions not in ("tracked", "commanded"):
        raise ValueError(f"actions must be 'tracked' or 'commanded', got {actions!r}")
    if start.tzinfo is None:
        raise ValueError(f"start must be timezone-aware (the release's stamps are UTC digits), got {start}")
    store, out = store_to_export(store, out_path)
    indices = list(range(len(store)) if episodes is None else episodes)
    if not indices or not all(0 <= e < len(store) for e in indices):
        raise ValueError(f"{store.path}: episodes {indices} not among its {len(store)}")
    if gripper_open_m is None or gripper_closed_m is None:  # the widths the store's jaws span
        widths = np.concatenate([store.stream(e, "gripper_width").data for e in indices
                                 if "gripper_width" in store.stream_names(e)]
                                or [[0.0, 1.0]])  # none has one: the episode's own check names it below
        gripper_open_m = float(widths.max()) if gripper_open_m is None else gripper_open_m
        gripper_closed_m = float(widths.min()) if gripper_closed_m is None else gripper_closed_m
    if not gripper_open_m > gripper_closed_m:
        raise ValueError(f"gripper_open_m ({gripper_open_m}) must exceed gripper_closed_m ({gripper_closed_m})")
    start_ms = int(round(start.timestamp() * 1000))
    with built_beside(out) as folder:
        release = _Release(folder)
        for k, e in enumerate(indices):  # one episode in memory at a time
            episode = _release_episode(store, e, actions, gripper_open_m, gripper_closed_m, episode_gap_s)
            offset_ms = start_ms + int(round(k * episode_gap_s * 1000))
            for clock in ("img", "ft"):
                seconds = episode.pop(f"{clock}_time_s")
                # float64, as the release stores its digit stamps
                episode[f"{clock}_timestamps"] = milliseconds_to_digits(
                    offset_ms + np.round(seconds * 1000).astype(np.int64)).astype(np.float64)
            episode["pose_wrt_start"] = episode["state"]  # the state is already relative to the first frame
            release.append(episode)
        release.finish(gripper_open_m=gripper_open_m, gripper_closed_m=gripper_closed_m)
    return out


def _release_episode(store: RecordingStore, e: int, actions: str, open_m: float, closed_m: float,
                     gap_s: float) -> dict[str, np.ndarray]:
    """One episode's rows in the release's form (times still in seconds on its own clock)."""
    where = f"{store.path}, episode {e}"
    streams = store.episode(e).streams
    commanded_needed = ("target_action",) if actions == "commanded" else ()
    for name in ("cam_wide", "cam_close", "tcp_pose", "gripper_width", "ft", *commanded_needed):
        if name not in streams:
            raise ValueError(f"{where}: stream {name!r} missing, cannot export")
    wide, pose = streams["cam_wide"], streams["tcp_pose"]
    n = len(wide.time_s)
    for name in ("cam_close", "tcp_pose", "gripper_width"):
        if len(streams[name].time_s) != n:
            raise ValueError(f"{where}, stream {name!r}: {len(streams[name].time_s)} rows, expected {n} (one per "
                             f"cam_wide frame)")
    T = transform_from_pose7(pose.data)  # finite: a store refuses NaN samples
    p, R = T[:, :3, 3], T[:, :3, :3]
    if actions == "tracked":  # from the trajectory itself, so that state and action agree exactly
        step_p = np.einsum("nji,nj->ni", R[:-1], p[1:] - p[:-1])
        step_R = np.einsum("nji,njk->nik", R[:-1], R[1:])
    else:
        commanded = streams["target_action"]
        if len(commanded.time_s) != n - 1:
            raise ValueError(f"{where}, stream 'target_action': {len(commanded.time_s)} rows, expected {n - 1} "
                             f"(one per frame but the last)")
        try:
            step_p, step_R = commanded.data[:, :3], matrix_from_rotation_6d(commanded.data[:, 3:9])
        except ValueError as error:  # names the row
            raise ValueError(f"{where}, stream 'target_action': {error}") from None
    steps = np.concatenate([step_p, Rotation.from_matrix(step_R).as_quat()], axis=1)  # x y z w
    steps = np.concatenate([steps, [[0, 0, 0, 0, 0, 0, 1.0]]])  # the last frame's: the identity
    state_of_jaws = np.clip((streams["gripper_width"].data - closed_m) / (open_m - closed_m), 0.0, 1.0)
    q_rel = _sign_continuous(Rotation.from_matrix(np.einsum("ji,njk->nik", R[0], R)).as_quat())  # R_0^-1 R_i
    ft = streams["ft"]
    t0 = min(float(wide.time_s[0]), float(ft.time_s[0]))
    if max(float(wide.time_s[-1]), float(ft.time_s[-1])) - t0 >= gap_s:
        raise ValueError(f"{where}: longer than episode_gap_s ({gap_s} s); its stamps would run into the next's")
    return {"handeye_cam_1": np.asarray(wide.data), "handeye_cam_2": np.asarray(streams["cam_close"].data),
            "action": np.concatenate([steps, state_of_jaws[:, None]], axis=1).astype(np.float32),
            "state": np.concatenate([p - p[0], q_rel], axis=1).astype(np.float32),
            "ft_data": np.asarray(ft.data, dtype=np.float32),
            "img_time_s": wide.time_s - t0, "ft_time_s": ft.time_s - t0}


def _sign_continuous(q: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions, each negated where needed to lie in the previous one's hemisphere
    (q and -q are the same rotation; interpolating across a flip is not)."""
    q = q.copy()
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q


class _Release:
    """The release's groups being written into ``folder``, an episode's rows appended at a time."""

    ROWS_PER_CHUNK = {"handeye_cam_1": 32, "handeye_cam_2": 32, "ft_data": 1000, "ft_timestamps": 1000}

    def __init__(self, folder: Path):
        self.root = zarr.open_group(str(folder), mode="w", zarr_format=2)
        self.data, self.meta = self.root.create_group("data"), self.root.create_group("meta")
        self.img_ends: list[int] = []
        self.ft_ends: list[int] = []

    def append(self, episode: dict[str, np.ndarray]) -> None:
        for key, values in episode.items():
            if key in self.data:
                self.data[key].append(values, axis=0)
            else:
                self.data.create_array(key, data=values, chunks=(self.ROWS_PER_CHUNK.get(key, 300), *values.shape[1:]))
        self.img_ends.append((self.img_ends[-1] if self.img_ends else 0) + len(episode["img_timestamps"]))
        self.ft_ends.append((self.ft_ends[-1] if self.ft_ends else 0) + len(episode["ft_timestamps"]))

    def finish(self, **attrs: float) -> None:
        img_ends, ft_ends = np.asarray(self.img_ends, np.int64), np.asarray(self.ft_ends, np.int64)
        for key, values in (("episode_ends", img_ends), ("episode_img_ends", img_ends), ("episode_ft_ends", ft_ends)):
            self.meta.create_array(key, data=values)
        self.meta.attrs.update({"total_img_steps": int(img_ends[-1]), "total_ft_steps": int(ft_ends[-1]),
                                "episodes": len(img_ends), "source": "manipforce-lite export-official", **attrs})
