"""The kit's tasks as Gymnasium environments: a policy drives the same device, under the same
compliance controller, with the same sensors as the demonstrations.

One ``step`` is one frame of the wrist cameras (1/30 s): the 10-D TCP-frame delta action is
accumulated onto the controller's **target** (as the official evaluation does), not onto the
measured pose, within safety limits on the target's offset and rotation (a robot's force and
torque limits); the physics then runs to the next frame, the F/T sensor and the IMU sampling at
their own rates. Through Gymnasium (``reset``, ``step``) an observation is one frame of the
exported LeRobot dataset (:meth:`ManipForceEnv.dataset_observation`: the same keys, shapes and
dtypes, images channel-first), so a policy trained on the export runs here as it is. The kit's
own policies see a window instead (:meth:`ManipForceEnv.observation`, which
:func:`~manipforce_lite.sim.rollout.rollout` asks for), as training windows are built: the last
``n_obs_frames`` frames of both wrist cameras (H, W, 3 uint8), the F/T window ending now,
gravity-compensated exactly as the demonstrations were (the IMU's gravity filter and the
identified tool), with its padding flags ``ft_is_pad`` (the slots before the stream's first
sample), and, for a policy that reads it, the tracked TCP pose with the tracker's noise.

Registered ids (after ``import manipforce_lite.sim.env``): ``manipforce/GearAssembly-v0``,
``manipforce/LanPlugInsertion-v0``, ``manipforce/OpenLid-v0``, ``manipforce/BatteryInsertion-v0``,
``manipforce/BoxFlipping-v0``, ``manipforce/BatteryDisassembly-v0``
(``gymnasium.make(id, observation=FMTConfig(...))`` sets the image size and the F/T window). The
reward is 1 on the step the task succeeds (strictly) and 0 otherwise; an episode terminates on
success or once it is decided without it (a part broke, or the object was let go unplaced) and
has settled, and is truncated at ``RolloutSpec.max_duration_s`` (the ``rollout_spec`` argument;
a registered id's default is the task's demonstration horizon, ``Task.max_duration_s``, and its
``max_episode_steps`` the frames in it). A load on the
wrist F/T sensor beyond its rated range (``hardware/frames.yaml``) ends the episode at once as a
failure, "sensor overloaded", whatever the task's state. ``info`` carries the time, strict and
lenient success and the task's events (damage, peak loads beside their limits, the sensor's
peaks, when the decisive event happened). :func:`manipforce_lite.sim.rollout.rollout` runs the kit's policies on this class.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from scipy.spatial.transform import Rotation

from ..config import DEVELOPMENT_SEEDS
from ..geometry import decode_pose_delta, encode_pose_delta, make_transform, pose9_from_transform
from ..gravity import GravityFilter, ToolParams, compensate_with_gravity
from ..model import FMTConfig
from ..model.policy import CAMERAS
from ..windowing import EpisodeArrays, event_observed, select_ft
from .collect import Collector, RecorderSpec, check_stable
from .sensors import FTSensorSpec, IMUSpec, OverloadMonitor
from .tasks import TASKS, Task, get_task

__all__ = ["GripperVote", "official_executor", "RolloutSpec", "RolloutResult", "FT_SOURCES", "ManipForceEnv", "ENV_IDS",
           "dataset_observation_spaces", "planned_chunk", "next_target"]

FT_SOURCES = ("measured", "zeroed", "shuffled", "other_trial")


@dataclass(frozen=True)
class GripperVote:
    """The official executor's gripper control: the jaws switch between closed and open only
    when most of the last predicted widths agree, so a few stray predictions never drop a part.

    Each executed action's width is first normalized to the demonstrated range (0: the narrowest
    width the demonstrations command, holding; 1: the widest, letting go), as the official data
    normalizes its gripper to [0, 1]. Closed jaws open once ``open_votes`` of the last ``window``
    values are at least ``open_at``; open jaws close once ``close_votes`` of them are below
    ``close_below``. The jaws are then commanded to the demonstrated holding or opening width.
    The official defaults: a window of 5 (10 for its open lid and battery tasks), 3 votes below
    0.2 (0.1 in its base.yaml) to close, 4 at or above 0.9 to open.
    """

    window: int = 5
    close_below: float = 0.2
    close_votes: int = 3
    open_at: float = 0.9
    open_votes: int = 4

    def __post_init__(self) -> None:
        if not (1 <= self.close_votes <= self.window and 1 <= self.open_votes <= self.window):
            raise ValueError(f"the votes must lie in 1..window ({self.window}), got close {self.close_votes}, "
                             f"open {self.open_votes}")
        if not 0 < self.close_below < self.open_at <= 1:
            raise ValueError(f"need 0 < close_below < open_at <= 1, got {self.close_below}, {self.open_at}")


class _GripperLatch:
    """A :class:`GripperVote` running over one episode: ``command(width_m)`` takes a predicted width
    and returns the width to command (m). ``widths_m``: (holding, opening) of the demonstrations;
    ``width_m``: the jaws' width at the start, which sets the first state."""

    def __init__(self, vote: GripperVote, widths_m: tuple[float, float], width_m: float):
        self.vote, (self.closed_m, self.open_m) = vote, widths_m
        self.is_open = width_m > (self.closed_m + self.open_m) / 2
        self._recent: list[float] = []

    def command(self, width_m: float) -> float:
        v = self.vote
        self._recent = (self._recent + [(width_m - self.closed_m) / (self.open_m - self.closed_m)])[-v.window:]
        if self.is_open and sum(u < v.close_below for u in self._recent) >= v.close_votes:
            self.is_open = False
        elif not self.is_open and sum(u >= v.open_at for u in self._recent) >= v.open_votes:
            self.is_open = True
        return self.open_m if self.is_open else self.closed_m


@dataclass(frozen=True)
class RolloutSpec:
    """How a policy is executed.

    Attributes:
        n_action_steps: the policy is asked again every this many frames (``rollout``): without
            ensembling, the first ``n_action_steps`` actions of each chunk are executed, one per
            frame (at most the policy's horizon).
        ensemble_decay: None, or temporal ensembling as ACT does it: every chunk's actions are
            kept, and a frame executes the average of all those predicted for it, the k-th oldest
            weighted ``exp(-ensemble_decay * k)`` (0: a plain mean; ACT uses 0.01); best with
            ``n_action_steps`` 1, a new chunk every frame.
        position_scale_xy, position_scale_z, rotation_scale_xy, rotation_scale_z: each predicted
            delta is scaled before it is accumulated, per TCP axis: its translation's x and y, and
            z; its rotation vector's x and y, and z (the official executor's per-task
            ``position_xy_scale`` ... ``rotation_z_scale``, e.g. 2 for its gear; 1: as predicted;
            :func:`official_executor` gives them per task).
        gripper_vote: None (the jaws follow each predicted width), or the official executor's vote
            (:class:`GripperVote`) over the last predicted widths, normalized to the policy's
            demonstrated widths (the environment's ``gripper_widths_m``).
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
            the environment's ``ft_donor``).
        settle_after_decided_s: a trial whose outcome is decided without success (the task's
            ``decided()``: a part broke, or the object was let go unplaced) ends this long after,
            once what was let go has settled (the lenient count is read then).
        tracker_noise_m, tracker_noise_deg: noise of the tracked TCP pose shown to a policy that
            observes it (``rgb_proprio``), the truth-based tracker's of the demonstrations.
    """

    n_action_steps: int = 8
    ensemble_decay: float | None = None
    position_scale_xy: float = 1.0
    position_scale_z: float = 1.0
    rotation_scale_xy: float = 1.0
    rotation_scale_z: float = 1.0
    gripper_vote: GripperVote | None = None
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
        scales = (self.position_scale_xy, self.position_scale_z, self.rotation_scale_xy, self.rotation_scale_z)
        if min(scales) < 0:
            raise ValueError(f"the delta scales must be >= 0, got {scales}")
        if self.ensemble_decay is not None and self.ensemble_decay < 0:
            raise ValueError(f"ensemble_decay must be >= 0 or None, got {self.ensemble_decay}")


# The official executor per task (eval_config/*.yaml of gist-ailab/ManipForce): delta scales
# (position xy, position z, rotation xy, rotation z) and the gripper vote's window. Every config votes
# 3 below 0.2 to close and 4 at or above 0.9 to open.
_OFFICIAL_EXECUTOR = {
    "gear_assembly": ((2.0, 2.0, 2.0, 2.0), 5),          # gear_insertion.yaml
    "lan_plug_insertion": ((3.0, 3.0, 0.5, 0.5), 5),     # lan_insertion.yaml
    "open_lid": ((2.0, 3.0, 2.0, 0.5), 10),              # icra/open_lid.yaml
    "battery_insertion": ((1.0, 1.0, 1.0, 1.0), 5),      # battery_assemb.yaml: poses relative to the start, unscaled
    # jetson_flipping.yaml scales its robot's x by 0.6 and y by 0, axes the kit's TCP frame does not share;
    # its commented-out xy setting, 0.6, stands in for both.
    "box_flipping": ((0.6, 0.6, 0.6, 0.1), 5),
    "battery_disassembly": ((3.5, 3.5, 3.5, 0.1), 10),   # battery_tool.yaml
}


def official_executor(task: str) -> dict:
    """The :class:`RolloutSpec` fields the official executor sets for ``task``: its per-task delta
    scales and its gripper vote (``RolloutSpec(**official_executor("open_lid"))``)."""
    if task not in _OFFICIAL_EXECUTOR:
        raise ValueError(f"no official executor settings for {task!r}; tasks: {sorted(_OFFICIAL_EXECUTOR)}")
    (xy, z, rxy, rz), window = _OFFICIAL_EXECUTOR[task]
    return {"position_scale_xy": xy, "position_scale_z": z, "rotation_scale_xy": rxy, "rotation_scale_z": rz,
            "gripper_vote": GripperVote(window=window)}


@dataclass
class RolloutResult:
    """One execution: strict success (the task's :meth:`success`), time to it (s, or None),
    lenient success (the end state only), contact force statistics (N, from the compensated
    F/T), when the gripper let go of the object (s, or None), the task's ``events`` (damage,
    peak loads against their limits, ``event_s``), whether the decisive event fell inside an F/T
    window the policy was shown (``event_observed``; None without an event or for a policy that
    observes no F/T) and the log: per frame ``t``, ``target_tcp`` and ``tcp`` positions (m,
    world), ``width`` (m); per observation shown ``plan_t`` (s); per F/T sample ``ft_t`` and the
    compensated ``contact_wrench`` (N, Nm, sensor frame). ``policy_calls`` and ``inference_s``:
    how often the policy was asked and the wall-clock seconds its calls took
    (:func:`~manipforce_lite.sim.rollout.rollout` counts them)."""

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
    policy_calls: int = 0
    inference_s: float = 0.0


# One action step's bounds for the action space: a frame's TCP-frame step (m), rotation_6d, the
# opening (m). Demonstrations move at most a few millimetres a frame.
_STEP_M, _MAX_WIDTH_M = 0.02, 0.08
_TRACKER_RANGE_M = 5.0  # the observed state's position bound (tracker frame)


class _WrenchRecord:
    """An episode's F/T and IMU samples as the sensors reported them, and the contact wrench they
    give, compensated as the demonstrations were (the IMU's gravity filter, ``R_ft_imu``, the
    identified ``tool``)."""

    def __init__(self, R_ft_imu: np.ndarray, tool: ToolParams):
        self._R_ft_imu, self._tool = R_ft_imu, tool
        self._t: list[float] = []
        self._ft: list[np.ndarray] = []
        self._imu: list[np.ndarray] = []
        self._gravity_filter = GravityFilter()

    def add(self, t: float, ft: np.ndarray, imu: np.ndarray) -> None:
        """One sample at ``t`` (s) of both: the raw (6,) wrench, the (6,) specific force and rate."""
        self._t.append(t)
        self._ft.append(ft)
        self._imu.append(imu)

    def contact(self) -> tuple[np.ndarray, np.ndarray]:
        """(N,) times (s) and (N, 6) contact wrench (F/T frame, N and Nm) so far, as
        ``compensate_with_gravity`` gives it. The gravity filter runs only over the samples since
        the last call (a whole record's run at every frame made observations cost six times the physics)."""
        t = np.array(self._t)
        if not self._t:
            return t, np.zeros((0, 6))
        imu = np.array(self._imu)
        seen = len(self._gravity_filter)
        g_imu = self._gravity_filter.extend(t[seen:], imu[seen:, :3], imu[seen:, 3:])
        return t, compensate_with_gravity(t, np.array(self._ft), t, g_imu, self._R_ft_imu, self._tool, recording=False)


class ManipForceEnv(gym.Env):
    """One task of the kit as a Gymnasium environment (see the module docstring).

    Args:
        task: a task name (:data:`~manipforce_lite.sim.tasks.TASKS`) or object.
        observation: the observation's layout, an :class:`~manipforce_lite.model.FMTConfig`
            (image size, frames, F/T rate and window, ``use_ft``, ``use_proprio``); default: the
            lite preset at 96 px.
        tool: the identified tool the F/T is compensated with (from a training store's
            calibration); default: the device's true tool.
        rollout_spec: the executor's settings (limits, sensors, time limit, ``ft_source``).
        observes: False renders no images and returns empty observations (open-loop scripts).
        collector: a compiled scene to reuse (its recorder sets the image size); the
            environment then leaves it open on :meth:`close`.
        ft_donor: another trial's compensated F/T, for ``rollout_spec.ft_source == "other_trial"``.
        gripper_widths_m: (holding, opening) widths the demonstrations command (m), which
            ``rollout_spec.gripper_vote`` normalizes by and commands; needed with a vote. Equal
            widths (demonstrations that never move the jaws) leave the predicted width as it is.
        on_frame: called as ``on_frame(t, frames, collector)`` after each action is applied.
        render_mode: ``"rgb_array"``: :meth:`render` returns the wide wrist camera's last frame.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, task: str | Task = "gear_assembly", *, observation: FMTConfig | None = None,
                 tool: ToolParams | None = None, rollout_spec: RolloutSpec = RolloutSpec(), observes: bool = True,
                 collector: Collector | None = None, ft_donor: EpisodeArrays | None = None,
                 gripper_widths_m: tuple[float, float] | None = None, on_frame: Callable | None = None,
                 render_mode: str | None = None):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        spec = rollout_spec
        self.config = observation if observation is not None else FMTConfig()
        _check_executor_inputs(spec, ft_donor, gripper_widths_m, self.config.action_frame)
        self.gripper_widths_m = gripper_widths_m
        self.rollout_spec, self.observes, self.ft_donor, self.on_frame = spec, observes, ft_donor, on_frame
        self.render_mode = render_mode
        self._own_collector = collector is None
        collector = _scene(task, collector, self.config.image_px if observes else None)
        self.collector, self.task, self.device = collector, collector.task, collector.device
        truth = self.device.tool_inertia()
        self.tool = tool if tool is not None else ToolParams(truth.mass_kg, truth.com_m)
        hw = collector.hardware
        self._T_ft_tcp = hw.transform("ft", "tcp")
        self._T_tcp_ft = np.linalg.inv(self._T_ft_tcp)
        self._T_tracker_world = np.linalg.inv(collector.camera.T_world_cam)
        self._dt = dt = float(collector.model.opt.timestep)
        self._frame_every = int(round(1.0 / (self.config.image_rate_hz * dt)))
        self._ft_every = int(round(1.0 / (spec.ft.rate_hz * dt)))
        self._release_width_m = self.task.release_width_m if spec.release_width_m is None else spec.release_width_m
        gripper_s = spec.gripper_time_constant_s
        self._gripper_gain = 1.0 - np.exp(-1.0 / (self.config.image_rate_hz * gripper_s)) if gripper_s > 0 else 1.0
        self.action_space = spaces.Box(np.array([-_STEP_M] * 3 + [-1.0] * 6 + [0.0], np.float32),
                                       np.array([_STEP_M] * 3 + [1.0] * 6 + [_MAX_WIDTH_M], np.float32))
        self.observation_space = spaces.Dict(
            dataset_observation_spaces(self.config, hw.ft_sensor, spec.max_duration_s) if observes else {})
        self._seed: int | None = None

    # --- Gymnasium API ---
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Start an episode from ``seed`` (randomization, hidden parameters and sensor noise derive
        from it; default: a development seed from the environment's generator): (observation, info)."""
        super().reset(seed=seed)
        if seed is None:
            block = DEVELOPMENT_SEEDS
            seed = int(self.np_random.integers(block.start, block.start + block.size))
        self.begin(seed)
        return self._dataset_observation_or_empty(), self._info()

    def begin(self, seed: int) -> None:
        """:meth:`reset` without an observation (``rollout`` builds one when its policy plans: each counts
        for ``event_observed``)."""
        task, device = self.task, self.device
        task.reset(seed)
        self._seed = seed
        self._rng = np.random.default_rng(seed + 40_000)
        # The tracker's noise on the dataset observation's state: a stream of its own, so that stepping the
        # environment through Gymnasium draws nothing from the episode's (rollout gives the same trial).
        self._state_rng = np.random.default_rng(seed + 41_000)
        self._frames = {camera: [] for camera in CAMERAS}
        self._poses: list[np.ndarray] = []
        self._frame_t: list[float] = []
        self._wrench = _WrenchRecord(self.collector.hardware.rotation("ft", "imu"), self.tool)
        self._target_tcp = device.target_pose() @ self._T_ft_tcp
        self._log = {"t": [], "target_tcp": [], "tcp": [], "width": []}
        self._observed_t: list[float] = []
        self._success_t = self._released_t = self._decided_t = None
        self._width = device.gripper_width()
        vote, widths = self.rollout_spec.gripper_vote, self.gripper_widths_m
        # Demonstrations that never open the jaws past the release width (a tool clamped for good, or
        # nothing grasped: the widths spread by the jaw marker's tracking noise alone) leave nothing to vote on.
        self._latch = _GripperLatch(vote, widths, self._width) \
            if vote is not None and widths[1] > self._release_width_m and widths[1] - widths[0] > 1e-4 else None
        self._sensor = OverloadMonitor(self.collector.hardware.ft_sensor)
        self._step, self._done = 0, False
        self._sample()

    def step(self, action) -> tuple[dict, float, bool, bool, dict]:
        """Apply one action at this frame and run the physics to the next one."""
        if self._seed is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError("the episode has ended: call reset()")
        action = planned_chunk(np.asarray(action, dtype=np.float64)[None], self.device.tcp_pose(), self.config.action_frame)
        terminated = self.act(action[0])
        truncated = False
        if not terminated:
            truncated = not self.advance()
        self._done = terminated or truncated
        reward = 1.0 if self._success_t is not None and terminated else 0.0
        return self._dataset_observation_or_empty(), reward, terminated, truncated, self._info()

    def render(self):
        """The wide wrist camera's last frame (H, W, 3 uint8), in ``rgb_array`` mode."""
        if self.render_mode != "rgb_array":
            return None
        if self._frames["cam_wide"]:
            return self._frames["cam_wide"][-1]
        return self.collector.render_wrist("cam_wide") if self.collector.recorder is not None else None

    def close(self) -> None:
        if self._own_collector:
            self.collector.close()

    # --- the executor, one frame at a time ---
    def act(self, action: np.ndarray) -> bool:
        """Apply a (10,) action at this frame (:func:`next_target`, after :func:`planned_chunk`; the
        jaws, releasing a grasped part above the release width); True when the episode ends here
        (success, the sensor overloaded, or decided and settled)."""
        spec, device, task = self.rollout_spec, self.device, self.task
        t = self._step * self._dt
        self._target_tcp = target = next_target(self._target_tcp, device.tcp_pose(), action, spec,
                                                self.config.action_frame)
        width = float(np.clip(action[9], 0.0, _MAX_WIDTH_M))
        if self._latch is not None:
            width = self._latch.command(width)
        # The gripper follows its command with a first-order lag (a real gripper's bandwidth).
        self._width += self._gripper_gain * (width - self._width)
        device.set_target(target @ self._T_tcp_ft)
        device.set_gripper_width(self._width)
        if self._width > self._release_width_m and getattr(task, "grasped", False):
            task.release()
            self._released_t = t
        self._log["t"].append(t)
        self._log["target_tcp"].append(target[:3, 3].copy())
        self._log["tcp"].append(device.tcp_pose()[:3, 3].copy())
        self._log["width"].append(self._width)
        if self.on_frame is not None:
            self.on_frame(t, self._frames, self.collector)
        if self._sensor.overloaded:
            return True
        if self._success_t is None and task.success():
            self._success_t = t
            return True
        if self._decided_t is None and task.decided():
            self._decided_t = t
        return self._decided_t is not None and t - self._decided_t >= spec.settle_after_decided_s

    def advance(self) -> bool:
        """Run the physics to the next frame (sensors on their clocks); False at the time limit."""
        while True:
            self.device.step()
            self.task.after_step()
            self._step += 1
            if self._step * self._dt >= self.rollout_spec.max_duration_s:
                return False
            if self._sample():
                return True

    def _sample(self) -> bool:
        """The sensors whose clocks tick at this physics step; True at a frame."""
        device, spec, rng = self.device, self.rollout_spec, self._rng
        t = self._step * self._dt
        if self._step % self._ft_every == 0:
            carried = device.wrench()
            self._sensor.update(t, carried)
            ft = spec.ft.measure(carried[None], rng)[0][0]
            a, g = spec.imu.measure(device.specific_force()[None], device.angular_velocity()[None], rng)
            self._wrench.add(t, ft, np.concatenate([a[0], g[0]]))
        if self._step % self._frame_every:
            return False
        self._frame_t.append(t)
        if self.observes:
            for name in self._frames:
                self._frames[name].append(self.collector.render_wrist(name))
            if getattr(self.config, "use_proprio", False):
                self._poses.append(_tracked_pose(self._T_tracker_world @ device.tcp_pose(), spec, rng))
        return True

    # --- what the policy is shown ---
    def observation(self) -> dict:
        """The observation window ending at the latest frame (numpy; see the module docstring):
        the first frame repeated before the episode's start; the F/T by ``rollout_spec.ft_source``."""
        c = self.config
        idx = [max(len(self._frame_t) - 1 - k, 0) for k in reversed(range(c.n_obs_frames))]
        obs = {name: np.stack([images[i] for i in idx]) for name, images in self._frames.items()}
        if getattr(c, "use_proprio", False):
            obs["pose"] = np.stack([self._poses[i] for i in idx]).astype(np.float32)
        if c.use_ft:
            window, padded = self._ft_window()
            obs["ft"], obs["ft_is_pad"] = window[0].astype(np.float32), padded[0]
        self._observed_t.append(self._frame_t[-1])
        return obs

    def dataset_observation(self) -> dict:
        """The latest frame as a frame of the exported dataset (:func:`~manipforce_lite.export.
        export_lerobot`): the same keys, shapes and dtypes. ``observation.images.<camera>``
        (3, H, W) uint8, channel-first; ``observation.state`` (9,) float32, the TCP as the tracker
        reports it (tracker frame, position and rotation_6d, with its noise);
        ``observation.environment_state`` (T_ft * 6,) float32, the F/T window ending now
        (``rollout_spec.ft_source``) flattened sample-major, and ``observation.ft_padded`` (T_ft,)
        float32, 1.0 where a slot is padding; ``observation.time_s`` (1,) float64."""
        window, padded = self._ft_window()
        self._observed_t.append(self._frame_t[-1])
        pose = _tracked_pose(self._T_tracker_world @ self.device.tcp_pose(), self.rollout_spec, self._state_rng)
        return {**{f"observation.images.{camera}": np.ascontiguousarray(self._frames[camera][-1].transpose(2, 0, 1))
                   for camera in CAMERAS},
                "observation.state": pose.astype(np.float32),
                "observation.environment_state": window[0].reshape(-1).astype(np.float32),
                "observation.ft_padded": padded[0].astype(np.float32),
                "observation.time_s": np.array([self._frame_t[-1]], dtype=np.float64)}

    def _dataset_observation_or_empty(self) -> dict:
        return self.dataset_observation() if self.observes else {}

    def _ft_window(self) -> tuple[np.ndarray, np.ndarray]:
        """(1, T_ft, 6) F/T window shown to the policy now and its (1, T_ft) padding flags (:func:`ft_window`)."""
        return ft_window(self._frame_t[-1], self._wrench, self.config, self.rollout_spec, self.ft_donor, self._rng)

    def _info(self) -> dict:
        return {"seed": self._seed, "t": self._step * self._dt, "success": self._success_t is not None,
                "lenient_success": bool(self.task.lenient_success()) and not self._sensor.overloaded,
                "events": self._sensor.events(self.task.events())}

    def result(self) -> RolloutResult:
        """The episode so far (raises if the simulation went unstable); ``plan_t``: when observations were shown."""
        task = self.task
        check_stable(self.collector.data, f"{task.name} seed {self._seed}, rollout")
        ft_t, contact = self._wrench.contact()
        forces = np.linalg.norm(contact[:, :3], axis=1)
        log = {k: np.array(v) for k, v in self._log.items()}
        log.update(ft_t=ft_t, plan_t=np.array(self._observed_t), contact_wrench=contact)
        overloaded = self._sensor.overloaded
        success = (self._success_t is not None or task.success()) and not overloaded
        events = self._sensor.events(task.events())
        seen = event_observed(events.get("event_s"), self._observed_t, self.config.window_spec().window_s) \
            if self.observes and getattr(self.config, "use_ft", False) else None
        return RolloutResult(success, self._success_t, float(np.mean(forces)) if len(forces) else 0.0,
                             float(np.max(forces)) if len(forces) else 0.0, self._step * self._dt, self._released_t,
                             task.lenient_success() and not overloaded, events, log, seen)


def _scene(task: str | Task, collector: Collector | None, wrist_px: int | None) -> Collector:
    """``collector`` (checked to render ``wrist_px`` images, None: it need not render), or a new
    scene of ``task`` that renders them."""
    if collector is None:
        task = get_task(task) if isinstance(task, str) else task
        return Collector(task, RecorderSpec(wrist_px=wrist_px) if wrist_px is not None else None)
    if wrist_px is not None and (collector.recorder is None or collector.recorder.wrist_px != wrist_px):
        raise ValueError(f"wrist images are {getattr(collector.recorder, 'wrist_px', None)} px, the "
                         f"observation's are {wrist_px} px")
    return collector


def ft_window(now_s: float, wrench: _WrenchRecord, config: FMTConfig, spec: RolloutSpec,
              donor: EpisodeArrays | None, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(1, T_ft, 6) F/T window ending at ``now_s`` and its (1, T_ft) padding flags
    (windowing.select_ft's), by ``spec.ft_source``: the episode's compensated ``wrench``, zeros
    in its shape, a window from another moment of it (drawn from ``rng``), or ``donor``'s."""
    if spec.ft_source == "other_trial":
        anchor = min(now_s, donor.ft_time_s[-1])
        return select_ft(donor, np.array([max(anchor, donor.ft_time_s[0])]), config.window_spec())
    t, contact = wrench.contact()
    arrays = EpisodeArrays(np.array([now_s]), {}, t, contact, np.zeros((0, 10)), "rollout")
    anchor = now_s
    if spec.ft_source == "shuffled":
        # A whole window from another moment of this trial: the F/T is real and self-consistent,
        # only its timing relative to the images is broken. The earliest anchor with a full window:
        earliest = min(t[0] + (config.n_ft - 1) / config.ft_rate_hz, now_s)
        latest = now_s - spec.shuffle_min_lag_s if now_s - spec.shuffle_min_lag_s > earliest else now_s
        anchor = float(rng.uniform(earliest, latest))
    window, padded = select_ft(arrays, np.array([anchor]), config.window_spec())
    return (np.zeros_like(window) if spec.ft_source == "zeroed" else window), padded


def _check_executor_inputs(spec: RolloutSpec, ft_donor, gripper_widths_m, action_frame: str = "delta") -> None:
    """ValueError unless the executor has what its spec needs: a donor's F/T for ``other_trial``,
    the demonstrations' (holding, opening) widths for a gripper vote; and delta scales only for
    delta actions (an anchored target is no step to scale)."""
    scales = (spec.position_scale_xy, spec.position_scale_z, spec.rotation_scale_xy, spec.rotation_scale_z)
    if action_frame != "delta" and scales != (1, 1, 1, 1):
        raise ValueError(f"the delta scales {scales} scale steps: {action_frame} actions have none")
    if spec.ft_source == "other_trial" and ft_donor is None:
        raise ValueError("ft_source 'other_trial' needs an ft_donor (another trial's F/T)")
    if spec.gripper_vote is not None:
        if gripper_widths_m is None:
            raise ValueError("a gripper vote needs gripper_widths_m, the demonstrations' (holding, opening) widths")
        if not 0 <= gripper_widths_m[0] <= gripper_widths_m[1]:
            raise ValueError(f"gripper_widths_m must be (holding, opening) with 0 <= holding <= opening, "
                             f"got {gripper_widths_m}")


def dataset_observation_spaces(config: FMTConfig, sensor, max_duration_s: float) -> dict[str, spaces.Box]:
    """The spaces of :meth:`ManipForceEnv.dataset_observation` (the exported dataset's features,
    one frame) for observations laid out by ``config``, the F/T ``sensor`` (its rated range) and
    episodes of at most ``max_duration_s``."""
    c = config
    image = spaces.Box(0, 255, (3, c.image_px, c.image_px), np.uint8)
    # Bounds a trial cannot leave: the tracker sees metres around it; past its rated range the sensor ends
    # the trial (twice it: the compensated wrench differs from the raw by the tool's weight).
    pose = np.array([_TRACKER_RANGE_M] * 3 + [1.0] * 6, np.float32)
    wrench = np.tile(2.0 * np.array([sensor.rated_force_n] * 3 + [sensor.rated_torque_nm] * 3, np.float32), c.n_ft)
    last_frame_s = max_duration_s + 1.0 / c.image_rate_hz
    return {**{f"observation.images.{camera}": image for camera in CAMERAS},
            "observation.state": spaces.Box(-pose, pose, (9,), np.float32),
            "observation.environment_state": spaces.Box(-wrench, wrench, (c.n_ft * c.ft_channels,), np.float32),
            "observation.ft_padded": spaces.Box(0.0, 1.0, (c.n_ft,), np.float32),
            "observation.time_s": spaces.Box(0.0, last_frame_s, (1,), np.float64)}


def planned_chunk(chunk: np.ndarray, tcp: np.ndarray, action_frame: str) -> np.ndarray:
    """A (H, 10) chunk as a policy predicted it, in the form :func:`next_target` executes: delta
    actions as they are; anchored ones as the world frame's targets [p (3) m, rotation_6d (6),
    width m], anchored on the measured (4, 4) ``tcp`` (what a robot's kinematics give), so that
    rows of several chunks average as poses (``ActionSchedule``)."""
    chunk = np.asarray(chunk, dtype=np.float64)
    if action_frame == "delta":
        return chunk
    p, R = decode_pose_delta(chunk[:, :9])
    world = tcp @ make_transform(R, p)
    return np.concatenate([encode_pose_delta(world[:, :3, 3], world[:, :3, :3]), chunk[:, 9:]], axis=1)


def next_target(target_tcp: np.ndarray, tcp: np.ndarray, action: np.ndarray, spec: RolloutSpec,
                action_frame: str = "delta") -> np.ndarray:
    """The controller's next TCP target (4, 4, world frame): the (10,) action's TCP-frame delta,
    scaled per axis by the spec's delta scales, accumulated onto ``target_tcp`` (or, for an
    anchored policy, the world target :func:`planned_chunk` made of it), then held within
    ``spec.max_target_offset_m`` and ``max_target_rotation_rad`` of the measured ``tcp``."""
    dp, dR = decode_pose_delta(action[:9])
    if action_frame == "anchored":
        return _within_limits(make_transform(dR, dp), tcp, spec)
    if (spec.position_scale_xy, spec.position_scale_z, spec.rotation_scale_xy, spec.rotation_scale_z) != (1, 1, 1, 1):
        dp = dp * np.array([spec.position_scale_xy, spec.position_scale_xy, spec.position_scale_z])
        rotvec = Rotation.from_matrix(dR).as_rotvec() * np.array(
            [spec.rotation_scale_xy, spec.rotation_scale_xy, spec.rotation_scale_z])
        dR = Rotation.from_rotvec(rotvec).as_matrix()
    return _within_limits(target_tcp @ make_transform(dR, dp), tcp, spec)


def _within_limits(target: np.ndarray, tcp: np.ndarray, spec: RolloutSpec) -> np.ndarray:
    """A (4, 4) TCP target moved toward the measured ``tcp`` until it is within the spec's offset and rotation limits."""
    target = target.copy()
    offset = target[:3, 3] - tcp[:3, 3]
    distance = np.linalg.norm(offset)
    if distance > spec.max_target_offset_m:
        target[:3, 3] -= offset * (1 - spec.max_target_offset_m / distance)
    target[:3, :3] = _limit_rotation(tcp[:3, :3], target[:3, :3], spec.max_target_rotation_rad)
    return target


def _limit_rotation(R_tcp: np.ndarray, R_target: np.ndarray, max_angle_rad: float) -> np.ndarray:
    """R_target moved toward R_tcp until their relative angle is at most ``max_angle_rad``."""
    rotvec = Rotation.from_matrix(R_tcp.T @ R_target).as_rotvec()
    angle = np.linalg.norm(rotvec)
    if angle <= max_angle_rad:
        return R_target
    return R_tcp @ Rotation.from_rotvec(rotvec * (max_angle_rad / angle)).as_matrix()


def _tracked_pose(T_tracker_tcp: np.ndarray, spec: RolloutSpec, rng: np.random.Generator) -> np.ndarray:
    """(9,) position + rotation_6d of the TCP as the external tracker would report it (tracker
    frame, with the demonstrations' tracker noise)."""
    noise = make_transform(Rotation.from_rotvec(rng.normal(size=3) * np.deg2rad(spec.tracker_noise_deg)
                                                / np.sqrt(3)).as_matrix(),
                           rng.normal(size=3) * spec.tracker_noise_m / np.sqrt(3))
    return pose9_from_transform(T_tracker_tcp @ noise)


ENV_IDS = {name: f"manipforce/{''.join(part.title() for part in name.split('_'))}-v0" for name in TASKS}
for _name, _id in ENV_IDS.items():
    if _id not in gym.registry:
        _limit_s = TASKS[_name].max_duration_s
        # The frames at 0, 1/30, ... up to the limit, each a step: the environment truncates itself on the last.
        gym.register(id=_id, entry_point="manipforce_lite.sim.env:ManipForceEnv",
                     max_episode_steps=int(round(_limit_s * 30.0)) + 1,
                     kwargs={"task": _name, "rollout_spec": RolloutSpec(max_duration_s=_limit_s)})
