"""What the task modules share: a base class (the scene binding, ids by name, body poses), the
tool's downward pose, contact settings for small parts, the grasp weld, a low-pass damage load,
open-loop script phases and a pressing hand for experts.

Conventions: a tool pointing down has R = R_z(yaw) diag(1, -1, -1) in the world (its z axis,
the tool axis, points into the part); TCP-frame delta actions are 10-D [dp (m), rotation_6d,
gripper width (m)] as the policies' (``sim/rollout.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from ...geometry import make_transform, rotation_about_axis
from ...hardware import FT_NATIVE_RATE_HZ

__all__ = ["TaskConfig", "TaskBase", "Z", "DOWN", "heading", "turned", "yaw_quaternion", "set_contact", "add_grasp_weld", "set_weld_pose", "LowPass", "script_phase",
           "stroke_script", "GiveDetector", "PressingHand", "UntilItGives"]

Z = np.array([0.0, 0.0, 1.0])
DOWN = np.diag([1.0, -1.0, -1.0])  # tool axis pointing down, the cube toward the tracker (-y)


@dataclass(frozen=True)
class TaskConfig:
    """What every task's config holds (each adds its own parts, ranges and limits after these).

    Attributes:
        nominal_xy_m: where the task's fixture stands on the table (world x, y; m).
        xy_range_m: each episode moves it up to this far along x and y (uniform, m).
        yaw_range_deg: and turns it up to this far about the vertical (uniform, deg).
        damage_time_constant_s: the low-pass on a load before it is compared with a break limit
            (a part breaks under a sustained load, not a one-step spike; s).
    """

    nominal_xy_m: tuple[float, float] = (0.0, 0.02)
    xy_range_m: float = 0.02
    yaw_range_deg: float = 20.0
    damage_time_constant_s: float = 0.02

    def draw_placement(self, rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """An episode's fixture position (2,) (m) and heading (rad), drawn from ``rng`` in that order."""
        xy = np.asarray(self.nominal_xy_m) + rng.uniform(-self.xy_range_m, self.xy_range_m, 2)
        return xy, float(np.deg2rad(rng.uniform(-self.yaw_range_deg, self.yaw_range_deg)))


class TaskBase:
    """What every task (:class:`~manipforce_lite.sim.tasks.Task`) does the same way: it binds to the
    compiled scene (``model``, ``data``, ``device``, and ``tcp_in_tool``, the TCP's position in the
    ft frame, m), finds its parts by name and reads their poses. A task's ``bind`` calls this one
    first, then finds its ids."""

    tcp_in_tool: np.ndarray

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData, device) -> None:
        self.model, self.data, self.device = model, data, device
        self.tcp_in_tool = (np.linalg.inv(device.ft_pose()) @ device.tcp_pose())[:3, 3]

    def _id(self, kind: mujoco.mjtObj, name: str) -> int:
        """The id of the scene's object ``name`` of ``kind`` (-1 if there is none)."""
        return mujoco.mj_name2id(self.model, kind, name)

    def _sensor_adr(self, name: str) -> int:
        """Where the sensor ``name``'s values start in ``data.sensordata``."""
        return int(self.model.sensor_adr[self._id(mujoco.mjtObj.mjOBJ_SENSOR, name)])

    def _body_pose(self, body: int) -> np.ndarray:
        """(4, 4) world pose of the body with id ``body``, now."""
        return make_transform(self.data.xmat[body].reshape(3, 3), self.data.xpos[body].copy())


def yaw_quaternion(yaw_rad: float) -> list[float]:
    """The (w, x, y, z) quaternion of a turn by ``yaw_rad`` about the world's z (a fixture's heading)."""
    return [np.cos(yaw_rad / 2), 0, 0, np.sin(yaw_rad / 2)]


def heading(T: np.ndarray) -> float:
    """Heading of a tool pointing down (R = R_z(yaw) diag(1, -1, -1)), rad."""
    return float(np.arctan2(T[1, 0], T[0, 0]))


# The impedance of every task's hard contacts: stiff from the first 0.5 mm of penetration.
HARD_SOLIMP = (0.95, 0.99, 0.0005, 0.5, 2.0)


def set_contact(geom, solref, solimp, friction: float, *, hidden: bool = False, massless: bool = False):
    """Contact settings of a task's collision geom. ``hidden``: collision only (group 3; a
    visual mesh shows the shape); ``massless``: the geom adds no mass, so force sensors on its
    body read the contact loads alone."""
    geom.solref, geom.solimp = list(solref), list(solimp)
    geom.friction = [friction, 0.005, 0.0001]
    if hidden:
        geom.group = 3
    if massless:
        geom.mass = 0.0
    return geom


def add_grasp_weld(spec: mujoco.MjSpec, body: str, name: str = "grasp") -> None:
    """The fingertips' hold on ``body``: a weld from the device's tool (its relative pose is set
    per episode). A weld's stiffness scales with the welded body's inertia, and small parts have
    tiny ones: at MuJoCo's default impedance a 30 g gear slipped 60 deg in the hand under 0.5 Nm.
    Near-hard (d = 0.999), a part turns about 0.25 deg per Nm, as a firm grip does before it slips."""
    spec.add_equality(name=name, type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                      name1="device/tool", name2=body, solref=[0.002, 1.0], solimp=[0.999, 0.999, 0.001, 0.5, 2.0])


def set_weld_pose(model: mujoco.MjModel, weld: int, T_body1_body2: np.ndarray) -> None:
    """Set a weld's relative pose: body2's pose in body1's frame (anchor at body2's origin,
    torque scale 1)."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(T_body1_body2[:3, :3]).reshape(9))
    model.eq_data[weld, :12] = [0, 0, 0, *T_body1_body2[:3, 3], *q, 1.0, 1.0]


class LowPass:
    """A first-order low-pass of a load, as parts fail under a sustained load, not a 1 ms
    contact spike: ``update`` once per physics step; ``peak`` is the highest filtered value."""

    def __init__(self, time_constant_s: float, dt_s: float):
        self.gain = dt_s / time_constant_s
        self.value = self.peak = 0.0

    def update(self, load: float) -> float:
        self.value += self.gain * (load - self.value)
        self.peak = max(self.peak, self.value)
        return self.value


def script_phase(duration_s: float, rate_hz: float, hold_width_m: float, *, dz_m: float = 0.0, dx_m: float = 0.0,
                 yaw_rad: float = 0.0, width_m: float | None = None) -> np.ndarray:
    """(N, 10) open-loop actions spreading a move over ``duration_s`` at ``rate_hz``: ``dz_m``
    along the tool axis (into the part), ``dx_m`` along the tool's x (across the jaws),
    ``yaw_rad`` counterclockwise seen from above (about the tool's -z, which points down), the
    gripper at ``width_m`` (default: holding, ``hold_width_m``). A move always gets at least one
    frame; a still phase of zero duration none."""
    n = max(int(round(duration_s * rate_hz)), 1 if (dz_m or dx_m or yaw_rad) else 0)
    a = np.tile([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, hold_width_m], (n, 1))
    if n:
        a[:, 0], a[:, 2] = dx_m / n, dz_m / n
        R = rotation_about_axis(Z, -yaw_rad / n)
        a[:, 3:9] = np.concatenate([R[:, 0], R[:, 1]])
        if width_m is not None:
            a[:, 9] = width_m
    return a


def stroke_script(stroke_m: float, stroke_s: float, hold_s: float, back_m: float, rate_hz: float, hold_width_m: float,
                  open_width_m: float) -> np.ndarray:
    """(N, 10) open-loop actions of a stroke along the tool axis: ``stroke_m`` (positive: into
    the part, negative: away from it) in ``stroke_s``, a hold of ``hold_s``, ``back_m`` back
    against the stroke in 0.3 s (to ease the load before letting go), the jaws opened to
    ``open_width_m`` in 0.5 s."""
    back = -np.sign(stroke_m) * back_m

    def phase(duration_s: float, **move) -> np.ndarray:
        return script_phase(duration_s, rate_hz, hold_width_m, **move)

    return np.concatenate([phase(stroke_s, dz_m=stroke_m), phase(hold_s), phase(0.3, dz_m=back),
                           phase(0.5, width_m=open_width_m)])


class GiveDetector:
    """A hand feeling something give (a latch's click, a catch's pop): the load it feels falls
    below ``ratio`` of its highest over the last ``window_s``, that highest above a minimum."""

    def __init__(self, window_s: float = 0.05, ratio: float = 0.6):
        self.window_s, self.ratio = window_s, ratio
        self._recent: list[tuple[float, float]] = []  # (t, load) over the last window_s

    def __call__(self, t: float, load: float, min_highest: float) -> bool:
        self._recent = [(s, f) for s, f in self._recent if t - s <= self.window_s] + [(t, load)]
        highest = max(f for _, f in self._recent)
        return highest > min_highest and load < self.ratio * highest


class PressingHand:
    """What a demonstrator's hand does in every task: holds a compliance target, presses along
    the tool axis by feel and waits to be sure of what it feels. Subclasses set ``task`` (with
    a :class:`TaskBase`), call :meth:`_start`, and give their phase table: ``PHASES``, each
    phase's handler, called as ``handler(self, t, elapsed_s)`` at every control step of that
    phase (``elapsed_s`` since it began) after :meth:`_sense` has read the felt wrench; a
    handler moves ``_target`` and may :meth:`_enter` the next phase. :meth:`_width` gives the
    jaws' opening; ``done`` ends the demonstration.

    Integral force control (:meth:`_pressed_z`): the hand moves its target down while it feels
    less than the force it means to press with and up while it feels more (time constant
    ``press_time_constant_s`` through the device's stiffness). So the commanded motion in
    contact is a function of the felt force, as a person's is, and a demonstration shows how to
    correct a press that is too hard or too light, which only the F/T can tell.
    """

    press_time_constant_s = 0.15
    control_hz = FT_NATIVE_RATE_HZ  # how often the recorder asks the expert (its F/T rate)
    PHASES: ClassVar[dict[str, Callable[..., None]]] = {}
    # Where the first contact may begin, a demonstrator with a free approach there moves at this
    # fraction of its own speed (:meth:`slow_approach`); 1: its own.
    approach_scale = 1.0
    slowable_approach: ClassVar[str | None] = None  # where :meth:`slow_approach` slows it; None: nowhere

    def slow_approach(self, scale: float) -> None:
        """Approach the first contact at ``scale`` (0 < scale <= 1) of this demonstrator's own
        speed where the contact may begin (``slowable_approach``): a demonstration paced for a
        learner that acts in chunks of frames, which runs on for a chunk past the contact it sees.
        ValueError for a demonstrator with no such approach, or a scale out of range."""
        if self.slowable_approach is None:
            raise ValueError(f"{type(self).__name__} has no free approach to slow (approach_scale {scale})")
        if not 0.0 < scale <= 1.0:
            raise ValueError(f"approach_scale must be in (0, 1], got {scale}")
        self.approach_scale = float(scale)

    def __call__(self, t: float, felt_wrench: np.ndarray) -> tuple[np.ndarray, float]:
        """One control step at ``t`` (s) on the felt (6,) wrench (F/T frame, compensated): the
        target (the F/T frame's pose, 4x4) and the jaws' opening (m)."""
        if self._target is None:
            self._target = self._tcp()
            self._begin()
        self._sense(felt_wrench)
        phase = self.phase
        self.PHASES[phase](self, t, t - self._phase_t)
        self._after_step()
        return self._to_ft(self._target), self._width(phase)

    def _begin(self) -> None:
        """At the first step, once the target is the hand's pose."""

    def _sense(self, felt_wrench: np.ndarray) -> None:
        """Read what this step's handler needs from the felt wrench."""

    def _after_step(self) -> None:
        """After the handler (what the next step compares with)."""

    def _width(self, phase: str) -> float:
        """The jaws' opening (m) this step, ``phase`` the one it began in."""
        raise NotImplementedError

    def _let_go_after(self, t: float, elapsed: float, duration_s: float) -> None:
        """Once the phase has lasted ``duration_s``: open the fingers (the task's grasp) and enter "release"."""
        if elapsed > duration_s:
            self.task.release()
            self._enter("release", t)

    def _hold_still(self, t: float, elapsed: float) -> None:
        """Holds its target for 0.5 s, then the demonstration ends (after letting go)."""
        if elapsed > 0.5:
            self.done = True

    def _give_up(self, t: float, elapsed: float) -> None:
        """Ends the demonstration where it failed (no task's ranges make a demonstrator get here)."""
        self.done = True

    @property
    def stiffness_n_per_m(self) -> float:
        """The device's translational stiffness (its compliance controller's), which turns the
        hand's felt force into how far its target must lead."""
        return self.task.device.stiffness_n_per_m

    def _start(self, phase: str, watches: tuple[str, ...]) -> None:
        self.T_tcp_ft = np.linalg.inv(make_transform(np.eye(3), self.task.tcp_in_tool))
        self.phase = phase
        self.done = False
        self._phase_t = 0.0
        self._since = dict.fromkeys(watches)
        self._target = None

    def _tcp(self) -> np.ndarray:
        return self.task.device.tcp_pose()

    def _to_ft(self, T_tcp: np.ndarray) -> np.ndarray:
        return T_tcp @ self.T_tcp_ft

    def _enter(self, phase: str, t: float) -> None:
        self.phase, self._phase_t = phase, t
        self._since = dict.fromkeys(self._since)

    def _held(self, name: str, condition: bool, t: float, duration_s: float) -> bool:
        """``condition`` has held without a break for ``duration_s`` (a person waits to be sure)."""
        if not condition:
            self._since[name] = None
            return False
        if self._since[name] is None:
            self._since[name] = t
        return t - self._since[name] >= duration_s

    def _pressed_z(self, load_n: float, press_n: float) -> float:
        """The target's height pressing about ``press_n`` against a felt axial ``load_n`` (see the
        class docstring). Never more than twice the press below the tool (a hand would not)."""
        gain_m_per_n_s = 1.0 / (self.stiffness_n_per_m * self.press_time_constant_s)
        z = self._target[2, 3] - gain_m_per_n_s * (press_n - load_n) / self.control_hz
        return float(max(z, self._tcp()[2, 3] - 2 * max(press_n, 1.0) / self.stiffness_n_per_m))

    def _pressed(self, load_n: float, press_n: float) -> np.ndarray:
        """The target pressed (:meth:`_pressed_z`), its x-y drawn toward the TCP (the fixture
        centres the part)."""
        target = self._target.copy()
        target[2, 3] = self._pressed_z(load_n, press_n)
        target[:2, 3] += 0.2 * (self._tcp()[:2, 3] - target[:2, 3])
        return target


class UntilItGives(PressingHand):
    """A demonstrator that loads a part along the tool axis, harder and harder, until it feels it
    give (a latch's click, a catch's pop), then eases off and lets go; ``direction`` +1 presses
    the part (along the tool axis), -1 pulls it (against). Its phases, each decided from the felt
    axial load (compensated F/T, as a hand feels it), are named per task (``phases``):

    ========  ==============================================================================
    take-up   loads gently (``take_up_range_n``, integral force control: while the part rides
              its slack the target runs ahead and the part follows) until the load has held
              over 80 % of that for 0.1 s (it meets the ramp, the ring is tight)
    load      loads harder and harder (``ramp_range_n_per_s``) until it feels the give: the
              load falling below 60 % of its highest over the last 50 ms (GiveDetector); like
              a person it reacts late (``reaction_range_s``) and loads on meanwhile
    ease      relaxes toward ``ease_range_n`` for ``ease_range_s``, a person's one motion of
              stopping and letting go
    release   opens the weld ("the fingers") and the jaws and holds still for 0.5 s: the
              demonstration ends there
    give_up   loaded ``give_up_n`` without a give (does not happen with the tasks' ranges)
    ========  ==============================================================================

    So the whole answer to the give takes at most ``answer_latency_s`` (0.45 s): a policy whose
    F/T window is that long has the give in view at every decision of it (why the answer is
    that short: ``docs/design_history.md``). What it reads besides
    the felt wrench: its own hand's pose (the TCP, as proprioception), to start its target there
    and draw its x-y toward it while loading. It never reads the part's state nor the episode's
    hidden parameters; demonstrations vary by the seed: the forces, the ramp, the reaction time
    and how long it eases. Subclasses set the ranges, ``direction``, ``phases`` (the take-up and
    load phases' names) and ``watch`` (the take-up's condition's name), and :meth:`grip_width_m`.
    """

    give_up_n = 25.0
    ramp_range_n_per_s = (2.5, 4.0)
    reaction_range_s = (0.05, 0.3)  # a person's; shorter, it is a reflex no person has
    ease_range_s = (0.1, 0.15)
    answer_latency_s = reaction_range_s[1] + ease_range_s[1]
    direction: float
    take_up_range_n: tuple[float, float]
    ease_range_n: tuple[float, float]
    phases: tuple[str, str]
    watch: str

    def __init__(self, task, seed: int):
        self.task = task
        rng = np.random.default_rng(seed + 10_000)
        self.take_up_n = rng.uniform(*self.take_up_range_n)
        self.ramp_n_per_s = rng.uniform(*self.ramp_range_n_per_s)
        self.reaction_s = rng.uniform(*self.reaction_range_s)
        self.ease_n = rng.uniform(*self.ease_range_n)
        self.ease_s = rng.uniform(*self.ease_range_s)
        self._start(self.phases[0], (self.watch,))
        self._felt_give = GiveDetector()
        self.gave_t: float | None = None  # when it felt the give (s)

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        take_up, loading = cls.phases
        cls.PHASES = {take_up: UntilItGives._take_up, loading: UntilItGives._load_phase, "ease": UntilItGives._ease,
                      "release": PressingHand._hold_still, "give_up": PressingHand._give_up}

    def grip_width_m(self) -> float:
        """The jaws' opening while it holds the part (m)."""
        raise NotImplementedError

    def _width(self, phase: str) -> float:
        return 0.02 if phase == "release" else self.grip_width_m()

    def _sense(self, felt_wrench: np.ndarray) -> None:
        self._axial = -felt_wrench[2]  # the tool points down: pressing along it loads the sensor along -z
        self._load = self.direction * self._axial

    def _take_up(self, t: float, elapsed: float) -> None:
        self._target = self._pressed(self._axial, self.direction * self.take_up_n)
        if elapsed > 0.15 and self._held(self.watch, self._load > 0.8 * self.take_up_n, t, 0.1):
            self._enter(self.phases[1], t)

    def _load_phase(self, t: float, elapsed: float) -> None:
        wanted = self.take_up_n + self.ramp_n_per_s * elapsed
        self._target = self._pressed(self._axial, self.direction * wanted)
        if self.gave_t is None and self._felt_give(t, self._load, 1.0):
            self.gave_t = t
        if self.gave_t is not None and t >= self.gave_t + self.reaction_s:
            self._enter("ease", t)
        elif wanted > self.give_up_n:
            self._enter("give_up", t)

    def _ease(self, t: float, elapsed: float) -> None:
        self._target = self._pressed(self._axial, self.direction * self.ease_n)
        self._let_go_after(t, elapsed, self.ease_s)


def turned(yaw_rad: float) -> np.ndarray:
    """A downward tool's orientation at heading ``yaw_rad``."""
    return rotation_about_axis(Z, yaw_rad) @ DOWN
