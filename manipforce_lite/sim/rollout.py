"""Robot execution in simulation: a policy drives the same device, under the same compliance
controller, with the same sensors as the demonstrations.

Every 1/30 s (the wrist cameras' rate) the runner builds an observation like a training window:
the last T_img wrist frames and the F/T window ending now, gravity-compensated exactly as the
demonstrations were (IMU filter, the identified tool). The policy returns a chunk of H actions;
the first ``n_action_steps`` are executed, one per frame, by accumulating each TCP-frame delta
onto the controller's **target** (as the official evaluation does), not onto the measured pose:
in contact the target runs ahead of the device, and that offset is what presses (up to safety
limits on the offset and on the rotation, like a robot's force and torque limits). Then the
policy is asked again (receding horizon).

Latency: the simulation pauses while the policy computes, so a chunk starts at the frame it was
computed from (zero latency in simulated time). A real robot acts one inference later.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from ..geometry import decode_pose_delta, make_transform, pose9_from_transform
from ..gravity import ToolParams, compensate_with_imu
from ..model import FMTConfig
from ..windowing import EpisodeArrays, event_observed, select_ft
from .collect import Collector, RecorderSpec, check_stable
from .sensors import FTSensorSpec, IMUSpec
from .tasks import Task

__all__ = ["RolloutSpec", "RolloutResult", "ReplayPolicy", "FT_SOURCES", "rollout"]


@dataclass(frozen=True)
class RolloutSpec:
    """How the policy is executed.

    Attributes:
        n_action_steps: actions of each chunk executed before re-planning.
        max_duration_s: episode time limit.
        release_width_m: a commanded opening above this releases a grasped object; None: the
            task's ``release_width_m`` (half way from the part's holding width to the opening
            the demonstrator lets go with, e.g. the gear's 40 mm to 70 mm).
        gripper_time_constant_s: the jaws follow the commanded width with this first-order lag,
            as a real gripper does; a single noisy sample of the policy's width does not open
            them, a sustained command does within a few frames (0: no lag).
        max_target_offset_m: safety limit, as a robot's force limit: the accumulated target is
            kept within this distance of the measured TCP (10 mm x 1500 N/m = 15 N at most);
            a drifting policy presses hard, never through the table.
        max_target_rotation_rad: the same for the orientation, as a torque limit (0.1 rad x
            40 Nm/rad = 4 Nm): rotation deltas accumulate too, and a policy's small bias would
            otherwise wind the target round and slam the tool into the table.
        ft, imu: sensor models (the demonstrations').
        ft_source: what the policy is shown as its F/T window, the diagnostics of force use
            (:data:`FT_SOURCES`): ``"measured"`` (the window ending now), ``"zeroed"`` (zeros),
            ``"shuffled"`` (a whole window taken from another, earlier moment of the same trial,
            at least ``shuffle_min_lag_s`` before now when the trial is that old) or
            ``"other_trial"`` (the window at the same time since the start of another trial,
            ``rollout``'s ``ft_donor``).
        settle_after_decided_s: a trial whose outcome is decided without success (the task's
            ``decided()``: a part broke, or the object was let go unplaced) ends this long after,
            once what was let go has settled (the lenient count is read then).
        tracker_noise_m, tracker_noise_deg: noise of the tracked TCP pose shown to a policy that
            observes it (``rgb_proprio``), the truth-based tracker's of the demonstrations.
    """

    n_action_steps: int = 8
    max_duration_s: float = 15.0
    release_width_m: float | None = None
    gripper_time_constant_s: float = 0.1
    max_target_offset_m: float = 0.01
    max_target_rotation_rad: float = 0.1
    ft: FTSensorSpec = FTSensorSpec()
    imu: IMUSpec = IMUSpec()
    ft_source: str = "measured"
    shuffle_min_lag_s: float = 1.0
    settle_after_decided_s: float = 1.0
    tracker_noise_m: float = 0.0004
    tracker_noise_deg: float = 0.08

    def __post_init__(self) -> None:
        if self.ft_source not in FT_SOURCES:
            raise ValueError(f"ft_source must be one of {FT_SOURCES}, got {self.ft_source!r}")
        if self.n_action_steps < 1 or self.max_duration_s <= 0:
            raise ValueError(f"need n_action_steps >= 1 and max_duration_s > 0: {self}")


FT_SOURCES = ("measured", "zeroed", "shuffled", "other_trial")


@dataclass
class RolloutResult:
    """One execution: strict success (the task's :meth:`success`), time to it (s, or None),
    lenient success (the end state only), contact force statistics (N, from the compensated
    F/T), when the gripper let go of the object (s, or None), the task's ``events`` (damage,
    peak loads against their limits, ``event_s``), whether the decisive event fell inside an F/T
    window the policy was shown (``event_observed``; None without an event or for a policy that
    observes nothing) and the log: per frame ``t``, ``target_tcp`` and ``tcp`` positions (m,
    world), ``width`` (m); per policy call ``plan_t`` (s); per F/T sample ``ft_t`` and the
    compensated ``contact_wrench`` (N, Nm, sensor frame)."""

    success: bool
    time_to_success_s: float | None
    mean_force_n: float
    peak_force_n: float
    duration_s: float
    released_s: float | None = None
    lenient_success: bool = False
    events: dict = field(default_factory=dict)
    log: dict = field(default_factory=dict)
    event_observed: bool | None = None


class ReplayPolicy:
    """Replays actions (N, 10) open loop, ignoring what it observes: a check of the executor,
    of what an action stream makes the device do (tracked vs commanded), and the runner of the
    blind baseline's scripts. It observes nothing (``observes = False``), so the rollout renders
    no images for it.

    Each call returns the next chunk and advances by ``n_action_steps`` (the rollout's); after
    the last action it holds still with the last gripper width.
    """

    observes = False

    def __init__(self, actions: np.ndarray, n_action_steps: int = 8, config: FMTConfig = FMTConfig(use_ft=False)):
        self.actions = np.asarray(actions, dtype=np.float64)
        if self.actions.ndim != 2 or self.actions.shape[1] != config.action_dim or not len(self.actions):
            raise ValueError(f"actions must be (N >= 1, {config.action_dim}), got {self.actions.shape}")
        self.config, self.n_action_steps, self._next = config, n_action_steps, 0

    @property
    def duration_s(self) -> float:
        """How long the actions last at the image rate."""
        return len(self.actions) / self.config.image_rate_hz

    def reset(self) -> None:
        """Start again from the first action (a new trial)."""
        self._next = 0

    def predict_action(self, obs: dict) -> torch.Tensor:
        hold = np.array([0, 0, 0, 1.0, 0, 0, 0, 1.0, 0, self.actions[-1, 9]])
        chunk = np.array([self.actions[i] if i < len(self.actions) else hold
                          for i in range(self._next, self._next + self.config.horizon)])
        self._next += self.n_action_steps
        return torch.from_numpy(chunk[None])


def rollout(policy, task: Task, seed: int, tool: ToolParams, spec: RolloutSpec = RolloutSpec(), *,
            wrist_px: int | None = None, collector: Collector | None = None,
            on_frame: Callable | None = None, ft_donor: EpisodeArrays | None = None) -> RolloutResult:
    """Run ``policy`` (an FMTPolicy, or anything with ``config`` and ``predict_action``) on the
    task from ``seed``. ``collector`` reuses a scene (its recorder sets the wrist image size);
    ``ft_donor``: another trial's compensated F/T, for ``spec.ft_source == "other_trial"``."""
    config = policy.config
    if spec.ft_source == "other_trial" and ft_donor is None:
        raise ValueError("ft_source 'other_trial' needs an ft_donor (another trial's F/T)")
    observes = getattr(policy, "observes", True)
    own = collector is None
    if own:
        collector = Collector(task, RecorderSpec(wrist_px=wrist_px or config.image_px) if observes else None)
    try:
        return _run(policy, collector, seed, tool, spec, on_frame, ft_donor)
    finally:
        if own:
            collector.close()


def _run(policy, collector: Collector, seed: int, tool: ToolParams, spec: RolloutSpec, on_frame,
         ft_donor: EpisodeArrays | None) -> RolloutResult:
    task, device, model = collector.task, collector.device, collector.model
    config = policy.config
    observes = getattr(policy, "observes", True)
    hw = collector.hardware
    R_ft_imu = hw.rotation("ft", "imu")
    T_ft_tcp = hw.transform("ft", "tcp")
    T_tcp_ft = np.linalg.inv(T_ft_tcp)
    T_tracker_world = np.linalg.inv(collector.camera.T_world_cam)
    task.reset(seed)
    rng = np.random.default_rng(seed + 40_000)
    dt = float(model.opt.timestep)
    frame_every = int(round(1.0 / (config.image_rate_hz * dt)))
    ft_every = int(round(1.0 / (spec.ft.rate_hz * dt)))
    if observes:
        if collector.recorder is None:
            raise ValueError("a policy that observes needs a collector with a recorder (its wrist cameras)")
        if collector.recorder.wrist_px != config.image_px:
            raise ValueError(f"wrist images are {collector.recorder.wrist_px} px, the policy expects "
                             f"{config.image_px} px")
    frames = {"cam_wide": [], "cam_close": []}
    poses: list[np.ndarray] = []
    frame_t, ft_t, ft_raw, imu_t, imu_raw = [], [], [], [], []
    target_tcp = device.target_pose() @ T_ft_tcp
    queue: list[np.ndarray] = []
    log = {"t": [], "target_tcp": [], "tcp": [], "width": []}
    plan_t: list[float] = []
    success_t = released_t = decided_t = None
    forces = []
    width = device.gripper_width()
    release_width_m = task.release_width_m if spec.release_width_m is None else spec.release_width_m
    gripper_gain = 1.0 - np.exp(-1.0 / (config.image_rate_hz * spec.gripper_time_constant_s)) \
        if spec.gripper_time_constant_s > 0 else 1.0
    step = 0
    while step * dt < spec.max_duration_s:
        t = step * dt
        if step % ft_every == 0:
            ft_t.append(t)
            ft_raw.append(spec.ft.measure(device.wrench()[None], rng)[0][0])
            imu_t.append(t)
            a, g = spec.imu.measure(device.specific_force()[None], device.angular_velocity()[None], rng)
            imu_raw.append(np.concatenate([a[0], g[0]]))
        if step % frame_every == 0:
            frame_t.append(t)
            if observes:
                for name in frames:
                    frames[name].append(collector.render_wrist(name))
                if getattr(config, "use_proprio", False):
                    poses.append(_tracked_pose(T_tracker_world @ device.tcp_pose(), spec, rng))
            if not queue:
                if observes:
                    history = _History(frames, poses, frame_t, ft_t, ft_raw, imu_t, imu_raw)
                    queue = list(_plan(policy, history, tool, R_ft_imu, spec, rng, ft_donor))
                    plan_t.append(t)
                else:
                    queue = list(policy.predict_action({})[0].cpu().numpy().astype(np.float64)[:spec.n_action_steps])
            action = queue.pop(0)
            dp, dR = decode_pose_delta(action[:9])
            target_tcp = target_tcp @ make_transform(dR, dp)
            offset = target_tcp[:3, 3] - device.tcp_pose()[:3, 3]
            distance = np.linalg.norm(offset)
            if distance > spec.max_target_offset_m:
                target_tcp[:3, 3] -= offset * (1 - spec.max_target_offset_m / distance)
            target_tcp[:3, :3] = _limit_rotation(device.tcp_pose()[:3, :3], target_tcp[:3, :3],
                                                 spec.max_target_rotation_rad)
            # The gripper follows its command with a first-order lag (a real gripper's bandwidth).
            width += gripper_gain * (float(np.clip(action[9], 0.0, 0.08)) - width)
            device.set_target(target_tcp @ T_tcp_ft)
            device.set_gripper_width(width)
            if width > release_width_m and getattr(task, "grasped", False):
                task.release()
                released_t = t
            log["t"].append(t)
            log["target_tcp"].append(target_tcp[:3, 3].copy())
            log["tcp"].append(device.tcp_pose()[:3, 3].copy())
            log["width"].append(width)
            if on_frame is not None:
                on_frame(t, frames, collector)
            if success_t is None and task.success():
                success_t = t
                break
            if decided_t is None and task.decided():
                decided_t = t
            if decided_t is not None and t - decided_t >= spec.settle_after_decided_s:
                break  # failed for good (a part broke, or the object was let go unplaced)
        device.step()
        task.after_step()
        step += 1
    check_stable(collector.data, f"{task.name} seed {seed}, rollout")
    if ft_raw:
        contact = _compensated(np.array(ft_t), np.array(ft_raw), np.array(imu_t), np.array(imu_raw), tool, R_ft_imu)
        forces = np.linalg.norm(contact[:, :3], axis=1)
    log = {k: np.array(v) for k, v in log.items()}
    log["ft_t"] = np.array(ft_t)
    log["plan_t"] = np.array(plan_t)
    log["contact_wrench"] = contact if ft_raw else np.zeros((0, 6))
    success = success_t is not None or task.success()
    events = task.events()
    seen = event_observed(events.get("event_s"), plan_t, config.window_spec().window_s) \
        if observes and getattr(config, "use_ft", False) else None
    return RolloutResult(success, success_t, float(np.mean(forces)) if len(forces) else 0.0,
                         float(np.max(forces)) if len(forces) else 0.0, step * dt, released_t,
                         task.lenient_success(), events, log, seen)


def _limit_rotation(R_tcp: np.ndarray, R_target: np.ndarray, max_angle_rad: float) -> np.ndarray:
    """R_target moved toward R_tcp until their relative angle is at most ``max_angle_rad``."""
    rotvec = Rotation.from_matrix(R_tcp.T @ R_target).as_rotvec()
    angle = np.linalg.norm(rotvec)
    if angle <= max_angle_rad:
        return R_target
    return R_tcp @ Rotation.from_rotvec(rotvec * (max_angle_rad / angle)).as_matrix()


def _compensated(ft_t, ft_raw, imu_t, imu_raw, tool, R_ft_imu) -> np.ndarray:
    return compensate_with_imu(ft_t, ft_raw, imu_t, imu_raw[:, :3], imu_raw[:, 3:], R_ft_imu, tool)


@dataclass
class _History:
    """What the rollout has recorded so far: frames and tracked poses on the image clock, raw
    F/T and IMU samples on theirs."""

    frames: dict
    poses: list
    frame_t: list
    ft_t: list
    ft_raw: list
    imu_t: list
    imu_raw: list


def _tracked_pose(T_tracker_tcp: np.ndarray, spec: RolloutSpec, rng: np.random.Generator) -> np.ndarray:
    """(9,) position + rotation_6d of the TCP as the external tracker would report it (tracker
    frame, with the demonstrations' tracker noise)."""
    noise = make_transform(Rotation.from_rotvec(rng.normal(size=3) * np.deg2rad(spec.tracker_noise_deg)
                                                / np.sqrt(3)).as_matrix(),
                           rng.normal(size=3) * spec.tracker_noise_m / np.sqrt(3))
    return pose9_from_transform(T_tracker_tcp @ noise)


def _plan(policy, history: _History, tool, R_ft_imu, spec: RolloutSpec, rng, ft_donor) -> np.ndarray:
    """One policy call: the observation window ending at the latest frame -> executed actions."""
    config = policy.config
    n = config.n_obs_frames
    frame_t = history.frame_t
    idx = [max(len(frame_t) - 1 - k, 0) for k in reversed(range(n))]  # first frame repeated at the start
    obs = {name: torch.from_numpy(np.stack([images[i] for i in idx]).transpose(0, 3, 1, 2)).float()[None] / 255.0
           for name, images in history.frames.items()}
    if getattr(config, "use_proprio", False):
        obs["pose"] = torch.from_numpy(np.stack([history.poses[i] for i in idx]).astype(np.float32))[None]
    if config.use_ft:
        obs["ft"] = torch.from_numpy(_ft_window(config, history, tool, R_ft_imu, spec, rng, ft_donor).astype(np.float32))
    device_ = next(policy.parameters()).device if hasattr(policy, "parameters") else "cpu"
    obs = {k: v.to(device_) for k, v in obs.items()}
    chunk = policy.predict_action(obs)[0].cpu().numpy().astype(np.float64)
    return chunk[:spec.n_action_steps]


def _ft_window(config, history: _History, tool, R_ft_imu, spec: RolloutSpec, rng, ft_donor) -> np.ndarray:
    """(1, T_ft, 6) F/T window shown to the policy now, by ``spec.ft_source``."""
    now = history.frame_t[-1]
    if spec.ft_source == "other_trial":
        anchor = min(now, ft_donor.ft_time_s[-1])
        return select_ft(ft_donor, np.array([max(anchor, ft_donor.ft_time_s[0])]), config.window_spec())[0]
    t, raw = np.array(history.ft_t), np.array(history.ft_raw)
    contact = _compensated(t, raw, np.array(history.imu_t), np.array(history.imu_raw), tool, R_ft_imu)
    arrays = EpisodeArrays(np.array([now]), {}, t, contact, np.zeros((0, 10)), "rollout")
    anchor = now
    if spec.ft_source == "shuffled":
        # A whole window from another moment of this trial: the F/T is real and self-consistent,
        # only its timing relative to the images is broken. The earliest anchor with a full window:
        earliest = min(t[0] + (config.n_ft - 1) / config.ft_rate_hz, now)
        latest = now - spec.shuffle_min_lag_s if now - spec.shuffle_min_lag_s > earliest else now
        anchor = float(rng.uniform(earliest, latest))
    window, _ = select_ft(arrays, np.array([anchor]), config.window_spec())
    return np.zeros_like(window) if spec.ft_source == "zeroed" else window
