"""Raw recordings to training episodes.

For each demonstration:

1. **F/T**: the IMU's gravity (gyro + accelerometer filter, its own clock) is taken into the
   sensor frame, interpolated to the F/T timestamps and removed with the tool identified from a
   calibration episode (notebook 01): contact wrench, N and Nm, ft frame, 200 Hz.
2. **TCP**: the tracked cube poses are cleaned (``tracking.refine_trajectory``) and taken to the
   TCP through the CAD transform (notebook 02), then interpolated to the wide camera's frame
   times, the episode's image clock. Frames the tracker cannot cover are trimmed from the ends.
3. **Actions** at the image rate, as in the paper: a_t = [R_t^T (p_t+1 - p_t),
   rotation_6d(R_t^T R_t+1), w_t+1], TCP-frame pose deltas between consecutive frames and the
   next gripper opening (m). ``target_action`` is the same from the demonstrator's commanded
   target, the alternative definition the kit compares later: tracked-TCP deltas vanish while
   the hand presses on a surface, commanded ones keep the press. Where noise moved the executed
   target away from the demonstrator's (DART, ``sim.collect.TargetNoise``), ``target_action``
   runs from the executed target at t to the demonstrator's at t+1: the correction it made.
   ``target_tcp_pose`` is the demonstrator's commanded TCP itself (with DART, its own target, not
   the executed one): actions anchored on the tracked pose are built from it in windowing.
4. **Images**: the close camera runs on its own clock; each wide frame gets the close camera's
   latest frame at or before it, never one from the future.

Poses of the training episode are in the tracker camera's frame (the world a real rig has).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from .geometry import (encode_pose_delta, interpolate_poses, invert_transform, make_transform, pose_deltas,
                       pose7_from_transform, transform_from_pose7)
from .gravity import (ToolParams, compensate_with_imu, find_static_intervals, gravity_from_accelerometer,
                      identify_tool, mean_in_intervals, to_sensor_frame)
from .hardware import DeviceHardware
from .recording import Episode, RecordingStore, Stream, StreamSpec
from .tracking import CubeObservation, NoCubePose, refine_trajectory

__all__ = ["TRAINING_SCHEMA", "ProcessingSpec", "identify_tool_from_episode", "process_episode", "process_store"]

TRAINING_SCHEMA: dict[str, StreamSpec] = {
    "cam_wide": StreamSpec("uint8", None, doc="wide wrist camera, the image clock"),
    "cam_close": StreamSpec("uint8", None, doc="close wrist camera, latest frame at or before each wide frame"),
    "tcp_pose": StreamSpec("float64", (7,), doc="tracked TCP pose at the image times, tracker frame"),
    "gripper_width": StreamSpec("float64", (), doc="gripper opening at the image times, m"),
    "action": StreamSpec("float64", (10,), doc="[dp (3) m, rotation_6d(dR) (6), next width m], TCP frame"),
    "target_action": StreamSpec("float64", (10,), doc="the same from the commanded target"),
    "target_tcp_pose": StreamSpec("float64", (7,), doc="the demonstrator's commanded TCP at the image times"),
    "ft": StreamSpec("float64", (6,), doc="gravity-compensated contact wrench [N, Nm], ft frame"),
    "truth_tcp_pose": StreamSpec("float64", (7,), doc="ground truth TCP at the image times, tracker frame"),
}


@dataclass(frozen=True)
class ProcessingSpec:
    """Parameters of processing (see the module docstring).

    Attributes:
        max_gap_s, smoothing_window: passed to ``tracking.refine_trajectory``.
        gravity_time_constant_s: the IMU filter's accelerometer time constant.
    """

    max_gap_s: float = 0.2
    smoothing_window: int = 3
    gravity_time_constant_s: float = 0.5


def identify_tool_from_episode(calibration: Episode, hardware: DeviceHardware, *, settle_s: float = 0.05,
                               min_rest_s: float = 0.5) -> ToolParams:
    """The tool from a calibration episode: find the rests with the IMU, average F/T and gravity
    over each (skipping the first ``settle_s``), identify by least squares (notebook 01)."""
    imu, ft = calibration["imu"], calibration["ft_raw"]
    rests = find_static_intervals(imu.time_s, imu.data[:, :3], imu.data[:, 3:], min_duration_s=min_rest_s)
    rests = [(start + settle_s, end) for start, end in rests]
    gravity = to_sensor_frame(gravity_from_accelerometer(mean_in_intervals(imu.time_s, imu.data[:, :3], rests)),
                              hardware.rotation("ft", "imu"))
    return identify_tool(gravity, mean_in_intervals(ft.time_s, ft.data, rests))


def _actions(positions: np.ndarray, rotations: np.ndarray, widths: np.ndarray) -> np.ndarray:
    dp, dR = pose_deltas(positions, rotations)
    return np.concatenate([encode_pose_delta(dp, dR), widths[1:, None]], axis=1)


def _corrections(positions: np.ndarray, rotations: np.ndarray, to_positions: np.ndarray, to_rotations: np.ndarray,
                 widths: np.ndarray) -> np.ndarray:
    """Actions from each frame's pose to the next frame's ``to`` pose (in the earlier pose's frame):
    a_t = [R_t^T (q_t+1 - p_t), rotation_6d(R_t^T Q_t+1), w_t+1]; equal to :func:`_actions` when
    the two trajectories are the same."""
    dp = np.einsum("nji,nj->ni", rotations[:-1], to_positions[1:] - positions[:-1])
    dR = np.einsum("nji,njk->nik", rotations[:-1], to_rotations[1:])
    return np.concatenate([encode_pose_delta(dp, dR), widths[1:, None]], axis=1)


def process_episode(raw: Episode, tool: ToolParams, hardware: DeviceHardware,
                    spec: ProcessingSpec = ProcessingSpec()) -> Episode:
    """One raw demonstration -> one training episode (streams of TRAINING_SCHEMA).

    Raises ValueError naming the episode's problem when it cannot be processed (too few tracked
    frames, a stream missing).
    """
    for name in ("cam_wide", "cam_close", "ft_raw", "imu", "tracker", "jaw_width", "target_pose"):
        if name not in raw.streams:
            raise ValueError(f"episode {raw.meta.get('seed', '?')}: stream {name!r} missing, cannot process")
    T_tracker_world = invert_transform(np.asarray(raw.meta["recorder"]["T_world_tracker"]))
    T_ft_tcp = hardware.transform("ft", "tcp")

    # 1. F/T
    ft, imu = raw["ft_raw"], raw["imu"]
    contact = compensate_with_imu(ft.time_s, ft.data, imu.time_s, imu.data[:, :3], imu.data[:, 3:],
                                  hardware.rotation("ft", "imu"), tool, time_constant_s=spec.gravity_time_constant_s)

    # 2. TCP from the tracker, on the tracker clock
    tracker = raw["tracker"]
    observations = [CubeObservation(transform_from_pose7(row[:7]), float(row[7]), ()) if np.isfinite(row).all()
                    else NoCubePose("not tracked") for row in tracker.data]
    trajectory = refine_trajectory(tracker.time_s, observations, hardware, max_gap_s=spec.max_gap_s,
                                   smoothing_window=spec.smoothing_window)
    # Image frames covered by the trajectory: between two valid samples at most max_gap_s apart.
    valid_t = trajectory.times_s[trajectory.valid]
    if len(valid_t) < 2:
        raise ValueError(f"episode {raw.meta.get('seed', '?')}: fewer than 2 tracked frames")
    wide, close = raw["cam_wide"], raw["cam_close"]
    keep, latest_close = _covered_frames(wide.time_s, close.time_s, valid_t, spec.max_gap_s, raw.meta.get('seed', '?'))
    t_img = wide.time_s[keep]
    positions, rotations = interpolate_poses(valid_t, trajectory.positions_m[trajectory.valid],
                                             trajectory.rotations[trajectory.valid], t_img)
    widths = _jaw_widths(raw, t_img)

    # 3. actions, tracked and commanded
    t_pos, t_rot = _poses_at(raw["target_pose"], T_tracker_world, T_ft_tcp, t_img)  # the commanded TCP
    e_pos, e_rot = t_pos, t_rot
    if "expert_target_pose" in raw.streams:  # DART: from the executed target to the demonstrator's next one
        e_pos, e_rot = _poses_at(raw["expert_target_pose"], T_tracker_world, T_ft_tcp, t_img)
        commanded = _corrections(t_pos, t_rot, e_pos, e_rot, widths)
    else:
        commanded = _actions(t_pos, t_rot, widths)
    streams = {
        "cam_wide": Stream(t_img, wide.data[keep]),
        "cam_close": Stream(t_img, close.data[latest_close[keep]]),
        "tcp_pose": Stream(t_img, pose7_from_transform(make_transform(rotations, positions))),
        "gripper_width": Stream(t_img, widths),
        "action": Stream(t_img[:-1], _actions(positions, rotations, widths)),
        "target_action": Stream(t_img[:-1], commanded),
        "target_tcp_pose": Stream(t_img, pose7_from_transform(make_transform(e_rot, e_pos))),
        "ft": Stream(ft.time_s, contact),
    }
    if "truth_tcp_pose" in raw.streams:
        streams["truth_tcp_pose"] = Stream(t_img, _pose7_at(raw["truth_tcp_pose"], T_tracker_world, np.eye(4), t_img))
    meta = {k: raw.meta[k] for k in ("task", "seed", "success", "duration_s", "phases", "events") if k in raw.meta}
    meta.update({"frames": int(keep.sum()), "frames_dropped": int(len(keep) - keep.sum()),
                 "tracker_filled": int(trajectory.filled.sum()), "tracker_rejected": int(trajectory.rejected.sum()),
                 "tool": tool.to_dict()})
    return Episode(streams, meta)


def _jaw_widths(raw: Episode, t_img: np.ndarray) -> np.ndarray:
    """The jaws' opening (m) at the image times ``t_img``, interpolated between the tracker's
    sightings of the jaw marker; ValueError if it never saw one."""
    jaw = raw["jaw_width"]
    seen = np.isfinite(jaw.data)
    if not seen.any():
        raise ValueError(f"episode {raw.meta.get('seed', '?')}: stream 'jaw_width' has no finite sample in "
                         f"{len(jaw.data)}: the tracker never saw a jaw marker, so the gripper state is unknown")
    return np.interp(t_img, jaw.time_s[seen], jaw.data[seen])


def _covered_frames(wide_t: np.ndarray, close_t: np.ndarray, valid_t: np.ndarray, max_gap_s: float,
                    seed) -> tuple[np.ndarray, np.ndarray]:
    """Which wide-camera frames the tracked trajectory covers (between two valid samples at most
    ``max_gap_s`` apart, or on one; with a close-camera frame at or before them), the longest
    run of them kept as a mask; and, per wide frame, the index of the latest close frame.
    ValueError for fewer than 2 frames; a warning when a gap cut the episode."""
    after = np.searchsorted(valid_t, wide_t)
    inside = (after > 0) & (after < len(valid_t))
    inside[inside] &= (valid_t[after[inside]] - valid_t[after[inside] - 1]) <= max_gap_s + 1e-9
    inside |= np.isin(wide_t, valid_t)
    latest_close = np.searchsorted(close_t, wide_t, side="right") - 1
    inside &= latest_close >= 0
    keep = _longest_run(inside)
    if keep.sum() < 2:
        raise ValueError(f"episode {seed}: fewer than 2 image frames covered by the tracker")
    if keep.sum() < inside.sum():
        warnings.warn(f"episode {seed}: tracking gap mid-episode; kept the longest covered "
                      f"run, {keep.sum()} of {len(keep)} frames", stacklevel=3)
    return keep, latest_close


def _poses_at(stream: Stream, T_left: np.ndarray, T_right: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A stream of (N, 7) world poses as T_left @ T @ T_right, interpolated at times ``t``
    (clipped to the stream's span): (M, 3) positions and (M, 3, 3) rotations."""
    T = T_left @ transform_from_pose7(stream.data) @ T_right
    return interpolate_poses(stream.time_s, T[:, :3, 3], T[:, :3, :3], np.clip(t, stream.time_s[0], stream.time_s[-1]))


def _pose7_at(stream: Stream, T_left: np.ndarray, T_right: np.ndarray, t: np.ndarray) -> np.ndarray:
    """:func:`_poses_at` as (M, 7) stored poses."""
    p, R = _poses_at(stream, T_left, T_right, t)
    return pose7_from_transform(make_transform(R, p))


def _longest_run(mask: np.ndarray) -> np.ndarray:
    """The longest run of True in ``mask``, as a mask."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    out = np.zeros_like(mask)
    if len(starts):
        k = int(np.argmax(stops - starts))
        out[starts[k]:stops[k]] = True
    return out


def process_store(raw: RecordingStore, out_path, hardware: DeviceHardware, *, tool: ToolParams | None = None,
                  spec: ProcessingSpec = ProcessingSpec(), successful_only: bool = True) -> RecordingStore:
    """Process every demonstration of ``raw`` into a training store at ``out_path`` (created, or
    appended to). The tool comes from the store's first calibration episode unless given."""
    if tool is None:
        calibrations = [i for i in range(len(raw)) if raw.meta(i).get("kind") == "calibration"]
        if not calibrations:
            raise ValueError(f"{raw.path}: no calibration episode to identify the tool from; pass tool=")
        tool = identify_tool_from_episode(raw.episode(calibrations[0]), hardware)
    out = RecordingStore.create(out_path, TRAINING_SCHEMA, name="training", exist_ok=True)
    for i in range(len(raw)):
        meta = raw.meta(i)
        if meta.get("kind") != "demonstration" or (successful_only and not meta.get("success")):
            continue
        out.append(process_episode(raw.episode(i), tool, hardware, spec))
    return out
