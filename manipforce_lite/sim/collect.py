"""Recording simulated demonstrations the way the handheld rig records real ones.

Physics runs at 1 kHz; the expert (the demonstrator) acts at 200 Hz; every sensor samples on
its own clock, with a random phase, and each camera with a small jitter and an occasional
dropped frame:

    cam_wide, cam_close   30 Hz RGB at the policy's resolution (e.g. 64 x 64)
    ft_raw                200 Hz, tool gravity + offsets + noise (FTSensorSpec)
    imu                   200 Hz (IMUSpec)
    tracker, jaw_width    30 Hz, cube pose and jaw opening from the external tracker: from
                          rendered 1280 x 720 frames (``tracker="rendered"``) or, for speed,
                          from the ground truth plus noise of the measured size (``"truth"``)
    target_pose           100 Hz, the compliance target the device was commanded to
    expert_target_pose    100 Hz, with :class:`TargetNoise` only: the demonstrator's own
                          target, before the noise moved the executed one (DART)
    truth_*               100 Hz, ground truth for evaluation only

A sample at a physics step is the state at the start of that step, stamped with its time.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry import make_transform, rotation_about_axis
from ..gravity import ToolParams, gravity_wrench
from ..hardware import FT_NATIVE_RATE_HZ, load_hardware
from ..markers import CameraCalibration, load_marker_layout
from ..recording import RAW_SCHEMA, Episode, RecordingStore, Stream
from ..tracking import MarkerDetector, estimate_cube_pose, jaw_width
from .cameras import opencv_camera
from .controller import ImpedanceSpec
from .device import Device, add_device, build_device_scene
from .motions import WaypointMotion, calibration_poses
from .scene import TrackerSpec, add_tracker_camera, new_scene
from .sensors import FTSensorSpec, IMUSpec, OverloadMonitor, record
from .tasks import Task

__all__ = ["RecorderSpec", "TargetNoise", "EpisodeResult", "Collector", "check_stable", "event_pixels",
           "record_calibration", "collect_demonstrations"]


@dataclass(frozen=True)
class RecorderSpec:
    """How the rig records.

    Attributes:
        wrist_px: wrist images are wrist_px x wrist_px (the profiles and the lite model use 64, the paper 256).
        camera_rate_hz, camera_jitter_s, camera_drop_prob: wrist camera clocks.
        tracker: "truth" (ground truth + noise) or "rendered" (rendered frames, real detection).
        tracker_noise_m, tracker_noise_deg, jaw_noise_m: noise of the "truth" tracker (the size
            notebook 02 measures for the rendered one).
        truth_rate_hz: rate of target_pose and truth_* streams.
        ft, imu: sensor models.
        control_rate_hz: how often the expert acts.
    """

    wrist_px: int = 64
    camera_rate_hz: float = 30.0
    camera_jitter_s: float = 0.002
    camera_drop_prob: float = 0.01
    tracker: str = "truth"
    tracker_rate_hz: float = 30.0
    tracker_noise_m: float = 0.0004
    tracker_noise_deg: float = 0.08
    jaw_noise_m: float = 0.0004
    truth_rate_hz: float = 100.0
    ft: FTSensorSpec = FTSensorSpec()
    imu: IMUSpec = IMUSpec()
    control_rate_hz: float = FT_NATIVE_RATE_HZ

    def __post_init__(self) -> None:
        if self.tracker not in ("truth", "rendered"):
            raise ValueError(f"tracker must be 'truth' or 'rendered', got {self.tracker!r}")


@dataclass(frozen=True)
class TargetNoise:
    """Noise injected into the demonstrator's executed target, so demonstrations show recovery
    (DART, Laskey et al. 2017: the recorded action is the demonstrator's correction, the
    executed one is perturbed).

    The episode is cut into segments of ``segment_s``; each is perturbed with probability
    ``fraction``. A perturbed segment moves the executed target away from the demonstrator's by
    a random offset in the TCP frame, translation and rotation about the TCP, that rises and
    falls as sin^2 over the segment (smooth, so the compliance controller follows it). Each
    offset's per-axis standard deviation is ``amplitude_m / sqrt(3)`` (m) and
    ``amplitude_deg / sqrt(3)`` (deg): ``amplitude`` is its RMS size at the segment's middle.
    The demonstrator acts on what it feels and sees of the perturbed state; the processed
    ``target_action`` then runs from the executed target to the demonstrator's next one
    (:func:`~manipforce_lite.processing.process_episode`), a correction. Zero: no noise.
    """

    amplitude_m: float = 0.0
    amplitude_deg: float = 0.0
    fraction: float = 0.0
    segment_s: float = 0.5

    def __post_init__(self) -> None:
        if self.amplitude_m < 0 or self.amplitude_deg < 0 or not 0 <= self.fraction <= 1 or self.segment_s <= 0:
            raise ValueError(f"need amplitudes >= 0, 0 <= fraction <= 1 and segment_s > 0: {self}")

    @property
    def active(self) -> bool:
        return self.fraction > 0 and (self.amplitude_m > 0 or self.amplitude_deg > 0)

    def schedule(self, duration_s: float, rng: np.random.Generator) -> "_NoiseSchedule":
        """One episode's draws of the perturbed segments and their offsets."""
        return _NoiseSchedule(self, duration_s, rng)


class _NoiseSchedule:
    """``transform(t)``: the (4, 4) TCP-frame offset of the executed target at time ``t`` (s)."""

    def __init__(self, noise: TargetNoise, duration_s: float, rng: np.random.Generator):
        n = int(np.ceil(duration_s / noise.segment_s)) + 1
        self.segment_s = noise.segment_s
        self.perturbed = rng.random(n) < noise.fraction
        self.shift_m = rng.normal(size=(n, 3)) * noise.amplitude_m / np.sqrt(3)
        self.turn_rad = rng.normal(size=(n, 3)) * np.deg2rad(noise.amplitude_deg) / np.sqrt(3)

    def transform(self, t: float) -> np.ndarray:
        k = int(t // self.segment_s)
        if not self.perturbed[k]:
            return np.eye(4)
        bump = np.sin(np.pi * (t - k * self.segment_s) / self.segment_s) ** 2
        return make_transform(Rotation.from_rotvec(self.turn_rad[k] * bump).as_matrix(), self.shift_m[k] * bump)


@dataclass
class EpisodeResult:
    """One recorded episode, with how it went: strict success, the phases the expert went
    through, and for the expert baseline's tables lenient success, the first time strict
    success held (s, or None), the contact force the expert felt (N, mean and peak of the true
    contact at its control rate) and the task's events (damage, peak loads)."""

    episode: Episode
    success: bool
    duration_s: float
    phases: list[tuple[str, float]] = field(default_factory=list)
    lenient_success: bool = False
    time_to_success_s: float | None = None
    mean_force_n: float = 0.0
    peak_force_n: float = 0.0
    events: dict = field(default_factory=dict)


def _clock(duration_s: float, rate_hz: float, rng: np.random.Generator, jitter_s: float = 0.0,
           drop_prob: float = 0.0, dt: float = 0.001) -> np.ndarray:
    """Physics steps at which a stream samples: random phase, jitter, dropped samples."""
    period = 1.0 / rate_hz
    t = rng.uniform(0, period) + np.arange(int(duration_s * rate_hz) + 1) * period
    t = t + rng.normal(size=len(t)) * jitter_s
    keep = rng.random(len(t)) >= drop_prob
    steps = np.unique(np.round(t[keep & (t >= 0) & (t < duration_s)] / dt).astype(np.int64))
    return steps


def check_stable(data: mujoco.MjData, what: str) -> None:
    """Raise if MuJoCo met NaN or huge accelerations since the episode's reset: it then resets
    the state by itself mid-episode (and writes MUJOCO_LOG.TXT), which would silently corrupt
    the episode. Called once per episode, after it ran (not in the step loop)."""
    for kind in ("BADQPOS", "BADQVEL", "BADQACC", "BADCTRL"):
        warning = data.warning[getattr(mujoco.mjtWarning, f"mjWARN_{kind}")]
        if warning.number:
            raise RuntimeError(f"{what}: the simulation went unstable ({kind[3:].lower()} NaN or huge, "
                               f"{warning.number} time(s), index {warning.lastinfo}); MuJoCo reset the state")


class Collector:
    """One compiled scene (task + device + tracker) and its renderers, reused across episodes.

    Args:
        task: the task (built into the scene once, randomized per episode).
        recorder: how to record; None runs episodes without recording (success statistics).
        tracker: the external tracker camera.
        impedance: the device's compliance controller (its stiffness is also the one the task's
            demonstrator presses by: ``Device.stiffness_n_per_m``).

    Use as a context manager (or call :meth:`close`) so the GL contexts are released.
    """

    def __init__(self, task: Task, recorder: RecorderSpec | None = RecorderSpec(), *,
                 tracker: TrackerSpec = TrackerSpec(), impedance: ImpedanceSpec = ImpedanceSpec()):
        self.task, self.recorder, self.tracker = task, recorder, tracker
        rendered = recorder is not None and recorder.tracker == "rendered"
        # A smaller buffer reads back faster; 640 x 400 still allows overview pictures.
        offscreen = (tracker.width_px, tracker.height_px) if rendered else (640, 400)
        spec = new_scene(name=f"manipforce_{task.name}", offscreen_px=offscreen)
        # Multisampling halves the cost of small wrist images; marker detection needs it.
        spec.visual.quality.offsamples = 4 if rendered else 0
        add_tracker_camera(spec, tracker)
        task.build(spec)
        add_device(spec, make_transform(np.eye(3), np.array([0.0, 0.0, 0.3])), impedance=impedance)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.device = Device(self.model, self.data)
        task.bind(self.model, self.data, self.device)
        self.hardware = load_hardware()
        # DART's offset turns and shifts the target about the TCP: the fixed transforms, once.
        self._T_ft_tcp = self.hardware.transform("ft", "tcp")
        self._T_tcp_ft = np.linalg.inv(self._T_ft_tcp)
        mujoco.mj_forward(self.model, self.data)
        self.camera = opencv_camera(self.model, self.data, "tracker", tracker.width_px, tracker.height_px)
        self._wrist = self._tracker_renderer = None
        if recorder is not None:
            self._wrist = mujoco.Renderer(self.model, recorder.wrist_px, recorder.wrist_px)
            if rendered:
                self._tracker_renderer = mujoco.Renderer(self.model, tracker.height_px, tracker.width_px)
                self.layout = load_marker_layout()
                self._detector = MarkerDetector(self.layout.dictionary)
                self._calibration = CameraCalibration.ideal(self.camera.K, tracker.width_px, tracker.height_px)

    def render_wrist(self, camera: str) -> np.ndarray:
        """(S, S, 3) uint8 frame of wrist camera ``"cam_wide"`` or ``"cam_close"`` at the recorder's size."""
        self._wrist.update_scene(self.data, camera=f"device/{camera[4:]}")
        self._wrist.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False  # they look at the table
        return self._wrist.render().copy()

    def close(self) -> None:
        for renderer in (self._wrist, self._tracker_renderer):
            if renderer is not None:
                renderer.close()

    def __enter__(self) -> "Collector":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def run(self, seed: int, noise: TargetNoise | None = None, approach_scale: float = 1.0) -> EpisodeResult:
        """Run the task's expert from ``seed`` (and record it) until it is done or for ``task.max_duration_s``.
        ``noise``: perturb the executed target (DART), drawn from ``seed`` apart from everything else,
        so the same seed without noise records the same episode as before. ``approach_scale``: the
        expert approaches the first contact at this fraction of its own speed (``PressingHand.slow_approach``)."""
        task, device, recorder = self.task, self.device, self.recorder
        task.reset(seed)
        expert = task.expert(seed)
        if approach_scale != 1.0:
            expert.slow_approach(approach_scale)
        dt = float(self.model.opt.timestep)
        horizon = task.max_duration_s
        rng = np.random.default_rng(seed + 20_000)
        tool = device.tool_inertia()
        tool_params = ToolParams(tool.mass_kg, tool.com_m)
        tcp_in_ft = (np.linalg.inv(device.ft_pose()) @ device.tcp_pose())[:3, 3]
        control_every = int(round(1.0 / (recorder.control_rate_hz if recorder else FT_NATIVE_RATE_HZ) / dt))
        record = recorder is not None
        if record:
            cam_steps, ticks = self._clocks(horizon, rng)
            buffers: dict[str, tuple[list, list]] = {name: ([], []) for name in RAW_SCHEMA}
            T_cube_in_ft = self.hardware.transform("ft", "cube")
            T_cam_world = np.linalg.inv(self.camera.T_world_cam)
        perturb = noise.schedule(horizon, np.random.default_rng(seed + 50_000)) if noise and noise.active else None
        self._expert_target = None
        phases, forces = [], []
        sensor = OverloadMonitor(self.hardware.ft_sensor)
        success_t = None
        step = 0
        while step * dt < horizon and not expert.done:
            t = step * dt
            if step % control_every == 0:
                felt = self._felt_wrench(t, sensor, tool_params, tcp_in_ft)
                forces.append(float(np.linalg.norm(felt[:3])))
                if success_t is None and task.success():
                    success_t = t
                self._command(expert, t, felt, perturb)
                if not phases or phases[-1][0] != getattr(expert, "phase", ""):
                    phases.append((getattr(expert, "phase", ""), round(t, 3)))
            device.step()
            task.after_step()
            if record:
                self._sample(step, t, ticks, cam_steps, buffers, rng, T_cam_world, T_cube_in_ft)
            step += 1
        duration = step * dt
        check_stable(self.data, f"{task.name} seed {seed}")
        # An overloaded sensor fails the episode whatever the task says (OverloadMonitor).
        success, events = task.success() and not sensor.overloaded, sensor.events(task.events())
        meta = {"kind": "demonstration", "task": task.name, "seed": int(seed), "success": success,
                "duration_s": duration, "phases": phases, "events": events}
        if perturb is not None:
            meta["target_noise"] = dataclasses.asdict(noise)
        if approach_scale != 1.0:
            meta["approach_scale"] = float(approach_scale)
        outcome = {**self._outcome(sensor, success_t, duration, forces), "events": events}
        if not record:
            return EpisodeResult(Episode({}, meta), success, duration, phases, **outcome)
        meta["recorder"] = {"wrist_px": recorder.wrist_px, "tracker": recorder.tracker,
                            "T_world_tracker": self.camera.T_world_cam.tolist()}
        return EpisodeResult(Episode(self._streams(buffers, rng), meta), success, duration, phases, **outcome)

    def _command(self, expert, t: float, felt: np.ndarray, perturb) -> None:
        """Send the demonstrator's target and width to the device, the target offset by DART's
        perturbation (``perturb``, about the TCP) where there is one."""
        target, width = expert(t, felt)
        if perturb is not None:
            self._expert_target = target
            target = target @ self._T_ft_tcp @ perturb.transform(t) @ self._T_tcp_ft
        self.device.set_target(target)
        self.device.set_gripper_width(width)

    def _outcome(self, sensor: OverloadMonitor, success_t: float | None, duration_s: float,
                 forces_n: list[float]) -> dict:
        """The episode's lenient success, time to success (s) and mean and peak felt force (N)."""
        done = self.task.success()
        return {"lenient_success": self.task.lenient_success() and not sensor.overloaded,
                "time_to_success_s": None if sensor.overloaded else
                success_t if success_t is not None or not done else duration_s,
                "mean_force_n": float(np.mean(forces_n)) if forces_n else 0.0,
                "peak_force_n": float(np.max(forces_n)) if forces_n else 0.0}

    def _clocks(self, horizon: float, rng: np.random.Generator) -> tuple[list[set], dict[str, set]]:
        """The physics steps at which each camera (a set each) and each other stream sample."""
        recorder = self.recorder
        cam_steps = [set(_clock(horizon, recorder.camera_rate_hz, rng, recorder.camera_jitter_s,
                                recorder.camera_drop_prob).tolist()) for _ in range(2)]
        ticks = {"ft": _clock(horizon, recorder.ft.rate_hz, rng), "imu": _clock(horizon, recorder.imu.rate_hz, rng),
                 "tracker": _clock(horizon, recorder.tracker_rate_hz, rng, 0.001),
                 "truth": _clock(horizon, recorder.truth_rate_hz, rng)}
        return cam_steps, {name: set(steps.tolist()) for name, steps in ticks.items()}

    def _felt_wrench(self, t: float, sensor: OverloadMonitor, tool: ToolParams, tcp_in_ft: np.ndarray) -> np.ndarray:
        """The wrench (6,) in the F/T frame that the demonstrator feels: the sensor's reading
        less the tool's and any carried payload's weight (the sensor's overload watch updated)."""
        g = self.device.gravity_in_ft()
        carried = self.device.wrench()
        sensor.update(t, carried)
        felt = carried - gravity_wrench(g[None], tool)[0]
        payload = self.task.payload_kg()
        if payload:
            felt -= gravity_wrench(g[None], ToolParams(payload, tcp_in_ft))[0]
        return felt

    def _streams(self, buffers: dict[str, tuple[list, list]], rng: np.random.Generator) -> dict[str, Stream]:
        """The recorded streams, the F/T and IMU samples with their sensors' noise."""
        streams = {}
        for name, (times, values) in buffers.items():
            if not times:
                continue
            values = np.array(values)
            if name == "ft_raw":
                values = self.recorder.ft.measure(values, rng)[0]
            elif name == "imu":
                values = np.concatenate(self.recorder.imu.measure(values[:, :3], values[:, 3:], rng), axis=1)
            streams[name] = Stream(np.array(times), values.astype(np.uint8 if name.startswith("cam") else np.float64))
        return streams

    def _sample(self, step, t, ticks, cam_steps, buffers, rng, T_cam_world, T_cube_in_ft) -> None:
        """Read every stream whose clock ticks at this physics step."""
        device, recorder = self.device, self.recorder
        if step in ticks["ft"]:
            _push(buffers["ft_raw"], t, device.wrench())
        if step in ticks["imu"]:
            _push(buffers["imu"], t, np.concatenate([device.specific_force(), device.angular_velocity()]))
        for name, steps in zip(("cam_wide", "cam_close"), cam_steps):
            if step in steps:
                _push(buffers[name], t, self.render_wrist(name))
        if step in ticks["tracker"]:
            if self._tracker_renderer is not None:
                self._tracker_renderer.update_scene(self.data, camera="tracker")
                detections = self._detector.detect(self._tracker_renderer.render())
                obs = estimate_cube_pose(detections, self._calibration, self.layout)
                pose = np.concatenate([_pose7(obs.T_cam_cube), [obs.reprojection_rms_px]]) if obs else np.full(8, np.nan)
                width = jaw_width(detections, self._calibration, self.layout, self.hardware,
                                  obs.T_cam_cube if obs else None)
            else:
                T_cam_cube = T_cam_world @ device.ft_pose() @ T_cube_in_ft
                T_noisy = T_cam_cube @ make_transform(
                    rotation_about_axis(rng.normal(size=3), np.deg2rad(recorder.tracker_noise_deg) * abs(rng.normal())),
                    rng.normal(size=3) * recorder.tracker_noise_m / np.sqrt(3))
                pose = np.concatenate([_pose7(T_noisy), [0.1]])
                width = device.gripper_width() + rng.normal() * recorder.jaw_noise_m
            _push(buffers["tracker"], t, pose)
            _push(buffers["jaw_width"], t, np.nan if width is None else width)
        if step in ticks["truth"]:
            _push(buffers["target_pose"], t, _pose7(device.target_pose()))
            if self._expert_target is not None:
                _push(buffers["expert_target_pose"], t, _pose7(self._expert_target))
            _push(buffers["truth_tcp_pose"], t, _pose7(device.tcp_pose()))
            _push(buffers["truth_object_pose"], t, _pose7(self.task.object_pose()))
            _push(buffers["truth_gripper_width"], t, device.gripper_width())


def event_pixels(task_name: str, wrist_px: int, seeds, threshold: int = 30) -> dict[str, list[int]]:
    """What the wrist cameras see of a task's decisive event: per camera and seed, how many
    pixels of a ``wrist_px`` image change by more than ``threshold`` grey levels (0-255) between
    the parts just before and just after the event (``Task.show_event``, rendered kinematically)."""
    from .tasks import get_task

    counts: dict[str, list[int]] = {"cam_wide": [], "cam_close": []}
    with Collector(get_task(task_name), RecorderSpec(wrist_px=wrist_px)) as collector:
        for seed in seeds:
            collector.task.reset(seed)
            grey = []
            for after in (False, True):
                collector.task.show_event(after)
                grey.append({k: collector.render_wrist(k).astype(float).mean(axis=2) for k in counts})
            for k in counts:
                counts[k].append(int((np.abs(grey[0][k] - grey[1][k]) > threshold).sum()))
    return counts


def _pose7(T: np.ndarray) -> np.ndarray:
    """geometry.pose7_from_transform without its validation: this runs at 100 Hz per stream."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T[:3, :3]).reshape(9))
    return np.concatenate([T[:3, 3], quat])


def _push(buffer, t: float, value) -> None:
    buffer[0].append(t)
    buffer[1].append(value)


def record_calibration(seed: int, *, n_poses: int = 8, hold_s: float = 1.0, move_s: float = 1.5,
                       recorder: RecorderSpec = RecorderSpec()) -> Episode:
    """A gravity-calibration episode (F/T + IMU only): the same device, rested in ``n_poses``
    orientations, as a person does before a session (notebook 01's procedure)."""
    model = build_device_scene().compile()
    device = Device(model, mujoco.MjData(model))
    device.settle(0.5)
    motion = WaypointMotion(tuple(calibration_poses(device.target_pose(), n_poses, seed)), hold_s, move_s)
    log = record(device, motion, motion.duration_s, ft=recorder.ft, imu=recorder.imu, seed=seed + 30_000)
    streams = {"ft_raw": Stream(log.ft_times_s, log.wrench_raw),
               "imu": Stream(log.imu_times_s, np.concatenate([log.accel_mps2, log.gyro_rad_s], axis=1))}
    return Episode(streams, {"kind": "calibration", "seed": int(seed), "n_poses": n_poses,
                             "duration_s": motion.duration_s})


def collect_demonstrations(task: str | Task, n_episodes: int, out_path, *, first_seed: int = 0,
                           recorder: RecorderSpec = RecorderSpec(), noise: TargetNoise | None = None,
                           approach_scale: float = 1.0, calibration: bool = True,
                           progress: bool = True) -> RecordingStore:
    """Record ``n_episodes`` demonstrations (seeds first_seed, first_seed + 1, ...) into the raw
    store at ``out_path`` (created, or appended to), after one calibration episode if the store
    has none. Each episode is committed as soon as it is recorded, so an interrupted run keeps
    what it finished, and a rerun skips the seeds already in the store. ``task``: a name, or a
    task object (e.g. ``GearAssembly(GearAssemblyConfig(clearance_m=0.0002))``); ``noise``: DART's
    perturbation of the executed target (:class:`TargetNoise`); ``approach_scale``: the
    demonstrator's pace where the first contact may begin (:meth:`Collector.run`)."""
    from tqdm.auto import tqdm

    from .tasks import get_task

    store = RecordingStore.create(out_path, exist_ok=True)
    kinds = [store.meta(i).get("kind") for i in range(len(store))]
    # What is already there is skipped here, and again under the store's lock when appending
    # (another process may be recording into the same store).
    if calibration and "calibration" not in kinds:
        store.append(record_calibration(first_seed, recorder=recorder), unless_present=("kind",))
    done = {store.meta(i).get("seed") for i in range(len(store)) if store.meta(i).get("kind") == "demonstration"}
    seeds = [s for s in range(first_seed, first_seed + n_episodes) if s not in done]
    task = get_task(task) if isinstance(task, str) else task
    with Collector(task, recorder) as collector:
        for seed in tqdm(seeds, desc=f"{task.name} demonstrations", disable=not progress, unit="demo", mininterval=1.0):
            store.append(collector.run(seed, noise, approach_scale).episode, unless_present=("kind", "seed"))
    return store
