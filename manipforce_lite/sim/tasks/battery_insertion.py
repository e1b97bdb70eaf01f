"""Battery insertion: press a cylindrical cell against its holder's spring contact, swing it down
into the cradle, press it past the retaining ribs (the click), then stop pressing before the
cradle's floor cracks, and let go with the cell seated.

The holder is a cradle on a fixture: a coil spring at its negative end, the positive terminal
(a cup) at the other. An episode starts with the cell in hand, tilted 18-24 deg, its negative
end on the spring (putting it there, the visual part, is done). The cell is longer than the
space between the spring and the terminal's face by the compression the spring must take
(hidden): until it is pressed that far, the positive end cannot swing down past the terminal's
rim (real contact; forced down on the rim, the cell is wedged back into the spring, as real
holders' ramped terminals do). Swung down, the cell meets two retaining ribs at the cradle's
floor, which give with a force rising to their snap force (hidden) and let it through onto the
floor (the click, 0.03 deg above it); then they hold it down. Let go, the spring presses the
cell against the terminal.

The cell rides two joints of the holder, as in the cradle it can only slide along its axis and
tilt about its negative end: a slide joint (the spring's compression, the joint's stiffness and
preload; its upper limit, the coil gone solid) and a hinge (the tilt; its lower limit is the
cradle's floor). The ribs are their force-tilt curve, applied as a moment on the hinge, as
snap-fits are designed.

Hidden parameters, drawn per episode from the seed (``BatteryConfig``'s ranges):

=====================  ==============  ====================================================
parameter              range           how the F/T reveals it
=====================  ==============  ====================================================
compression needed     1.5-4.5 mm      the swing stops on the rim (a moment against it)
                                       until the spring is pressed far enough
spring rate, preload   0.8-2 N/mm,     the axial load rises with the press: the swing needs
                       0.5-1.5 N       2.1-11.5 N of it
coil crush force       that + 1.5-3 N  the axial load (the demonstrator stops raising its
                                       press once the cell swings)
rib snap force         2-6 N (at the   the click: the ribs let go, the moment the hand
                       positive end)   pressed down with drops for 5-15 ms until the floor
                                       takes it (0.07-0.3 N m, measured in the tests)
floor crack force      ribs + 2.5-4 N  not before it is reached: the demonstrator stops
                                       pressing down once it has felt the click
start tilt, pose       18-24 deg,      not needed (seen)
                       +-2 cm, +-20 deg
=====================  ==============  ====================================================

Consequences, checked after every physics step (:meth:`BatteryInsertion.after_step`): an axial
load on the spring above its crush force, or a load on the floor above its crack force, each
low-passed at 20 ms, breaks the part ("spring crushed", "holder cracked") and fails the trial.
A cell let go before the click is thrown out by the spring ("ejected"), and fails too.

Why no open-loop script covers them: the press must reach the hidden compression (a fixed press
stroke fits about half the episodes, :meth:`BatteryInsertion.stroke_window_m`), and the swing
must press the ribs past their hidden snap moment but the floor below its crack moment: through
the hand's stiffness about the cell's end (41 N m/rad) the target's overshoot past the floor
has a window 0.17-0.28 deg wide, against a spread of 0.28 deg in where it opens (the ribs) and
of 6 deg in the start tilt. The wrist cameras turn with the cell about its negative end and see
the holder only behind it, so they see the swing as the work mat's grid under the fixture turns
and slides in view (without the mat, the frames at the rim and on the ribs look alike); they do
not see how hard the spring or the ribs push back, nor the click's 0.03 deg.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from ...geometry import make_transform, rotation_about_axis
from . import register_task
from .common import (HARD_SOLIMP, Z, GiveDetector, LowPass, PressingHand, TaskBase, TaskConfig, add_grasp_weld,
                     set_contact, set_weld_pose, yaw_quaternion)

__all__ = ["BatteryConfig", "BatteryEpisode", "BatteryInsertion", "BatteryExpert", "BatteryBlindScript"]


@dataclass(frozen=True)
class BatteryConfig(TaskConfig):
    """Geometry (metres, kilograms), the ribs' curve, limits and randomization of the task.
    The holder's frame: x along the cradle from the spring's seat toward the terminal, z up, its
    origin on the cell's axis at the negative end when seated; the holder's floor is ``radius``
    below it and stands on a fixture ``fixture_height_range_m`` above the table."""

    radius_m: float = 0.00725               # an AA-size cell
    length_m: float = 0.0505
    mass_kg: float = 0.023
    grip_from_negative_m: float = 0.030     # the jaws hold the cell across its axis, this far from its - end
    terminal_rim_m: float = 0.0135          # the terminal cup's rim above the floor
    spring_travel_m: float = 0.008          # to solid
    rib_tilt_deg: float = 1.5               # the ribs meet the cell below this tilt...
    rib_travel_deg: float = 1.47            # ...and let it through this much lower, onto the floor
    retention_n_m_per_rad: float = 20.0     # the ribs holding the cell down once it is through
    eject_n_m: float = 0.05                 # the spring throwing out a cell let go unclicked
    fixture_height_range_m: tuple[float, float] = (0.0, 0.008)
    start_tilt_range_deg: tuple[float, float] = (18.0, 24.0)
    compression_range_m: tuple[float, float] = (0.0015, 0.0045)
    spring_rate_range_n_per_m: tuple[float, float] = (800.0, 2000.0)
    preload_range_n: tuple[float, float] = (0.5, 1.5)
    rib_force_range_n: tuple[float, float] = (2.0, 6.0)   # at the cell's positive end
    crush_margin_range_n: tuple[float, float] = (1.5, 3.0)  # the coil's crush load above the swing's load
    floor_margin_range_n: tuple[float, float] = (2.5, 4.0)  # the holder's floor cracks this far above the rib force
    contact_solref: tuple[float, float] = (0.004, 1.0)
    friction: float = 0.3
    terminal_friction: float = 0.1  # nickel-plated cap on the terminal's spring steel

    @property
    def rib_click_rad(self) -> float:
        """Tilt at which the ribs let the cell through."""
        return np.deg2rad(self.rib_tilt_deg - self.rib_travel_deg)

    def swing_compression_m(self, compression_m: float) -> float:
        """What the spring must take for the cell's positive rim to swing past the terminal's
        face: the compression needed seated, plus the corner's overhang (its rim sweeps a
        circle of radius sqrt(length^2 + radius^2) about the negative end)."""
        return compression_m + float(np.hypot(self.length_m, self.radius_m) - self.length_m)


@dataclass
class BatteryEpisode:
    """What :meth:`BatteryInsertion.reset` drew for one episode (metres, radians, N, N/m)."""

    holder_xy_m: np.ndarray
    holder_yaw_rad: float
    fixture_z_m: float
    start_tilt_rad: float
    compression_m: float
    spring_rate_n_per_m: float
    preload_n: float
    rib_force_n: float
    swing_load_n: float  # the spring's load at the compression the swing needs
    crush_force_n: float
    floor_limit_n: float  # at the cell's positive end


def _about_negative_end(angle_rad: float, grip_from_negative_m: float) -> np.ndarray:
    """A TCP-frame motion that turns the held cell by ``angle_rad`` about its negative end and
    the tool's x (positive: the positive end goes down, toward the tool's +z). The cell's axis is
    the tool's +y, its negative end ``grip_from_negative_m`` behind the TCP."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    T = np.eye(4)
    T[1:3, 1:3] = [[c, -s], [s, c]]
    # About the end (0, -g, 0): the translation is end - R end.
    T[1, 3], T[2, 3] = -grip_from_negative_m * (1 - c), grip_from_negative_m * s
    return T


@dataclass(frozen=True)
class BatteryBlindScript:
    """One open-loop script of the blind baseline's family: at 30 Hz, as TCP-frame deltas with
    the jaws across the cell (14.5 mm): move the target ``press_mm`` toward the spring along the
    cell's axis in ``press_s``; swing it down ``swing_deg`` about the cell's negative end in
    ``swing_s``, pressing on ``press_on_mm`` meanwhile; hold ``hold_s``; ease back ``back_mm`` in
    0.3 s; open to 25 mm in 0.5 s. :attr:`SPACE` bounds each parameter for the search
    (``baselines.search_blind_scripts``)."""

    press_mm: float = 6.0
    press_s: float = 1.5
    swing_deg: float = 30.0
    swing_s: float = 1.5
    press_on_mm: float = 0.0
    hold_s: float = 0.3
    back_mm: float = 2.0

    SPACE: ClassVar[dict[str, tuple[float, float]]] = {
        "press_mm": (0.0, 15.0), "press_s": (0.3, 4.0), "swing_deg": (15.0, 45.0), "swing_s": (0.3, 3.0),
        "press_on_mm": (-3.0, 5.0), "hold_s": (0.0, 1.5), "back_mm": (0.0, 8.0)}

    def actions(self, rate_hz: float = 30.0) -> np.ndarray:
        """(N, 10) actions [dp (m), rotation_6d, gripper width (m)], one per frame at ``rate_hz``."""
        c = BatteryConfig()
        hold = 2 * c.radius_m
        frames = []

        def move(duration_s: float, width_m: float = hold, along_m: float = 0.0, swing_rad: float = 0.0,
                 at_least_one: bool = True) -> None:
            n = int(round(duration_s * rate_hz))
            n = max(n, 1) if at_least_one else n
            step = _about_negative_end(swing_rad / max(n, 1), c.grip_from_negative_m)
            step[1, 3] += along_m / max(n, 1)
            for _ in range(n):
                frames.append([*step[:3, 3], *step[:3, 0], *step[:3, 1], width_m])

        move(self.press_s, along_m=-self.press_mm / 1000)
        move(self.swing_s, along_m=-self.press_on_mm / 1000, swing_rad=np.deg2rad(self.swing_deg))
        move(self.hold_s, at_least_one=False)
        move(0.3, along_m=self.back_mm / 1000)
        move(0.5, width_m=0.025)
        return np.array(frames, dtype=np.float64)


@register_task
class BatteryInsertion(TaskBase):
    """The task (see the module docstring). One object serves one episode at a time."""

    name = "battery_insertion"
    max_duration_s = 20.0
    release_width_m = 0.020  # half way from the cell's 14.5 mm to the demonstrator's 25 mm
    event_name = "click"  # the ribs let the cell through
    event_signal_label = "moment about the negative end [N m]"
    limits = {"peak_spring_n": "crush_force_n", "peak_floor_n": "floor_limit_n"}
    blind_family = BatteryBlindScript
    # The F/T window (s) its policies are trained with: the demonstrator's whole answer to the
    # click, BatteryExpert.answer_latency_s (0.45 s), in view at every decision of it.
    ft_window_s = 0.5

    def __init__(self, config: BatteryConfig = BatteryConfig()):
        self.config = config

    # --- scene ---
    def build(self, spec: mujoco.MjSpec) -> None:
        # The cell, its cap, the coil and the plate are cylinders filling much of the close
        # camera's view: 16 facets instead of MuJoCo's 28 render 20 % faster on a CPU and look the
        # same at 96 px (recording 4.8x -> 5.9x real time, benchmarks/bench_collect.py).
        spec.visual.quality.numslices = 16
        holder = _add_holder(spec, self.config)
        cup = _add_terminal(spec, self.config)
        _add_cell(spec, self.config, holder, cup)

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData, device) -> None:
        super().bind(model, data, device)
        self._holder = model.body_mocapid[self._id(mujoco.mjtObj.mjOBJ_BODY, "holder")]
        self._terminal = model.body_mocapid[self._id(mujoco.mjtObj.mjOBJ_BODY, "terminal")]
        self._cell = self._id(mujoco.mjtObj.mjOBJ_BODY, "cell")
        self._slide, self._tilt = self._id(mujoco.mjtObj.mjOBJ_JOINT, "spring"), self._id(mujoco.mjtObj.mjOBJ_JOINT, "tilt")
        self._slide_q, self._tilt_q = model.jnt_qposadr[self._slide], model.jnt_qposadr[self._tilt]
        self._slide_dof, self._tilt_dof = model.jnt_dofadr[self._slide], model.jnt_dofadr[self._tilt]
        self._spring_limit = self._sensor_adr("spring_limit")
        self._floor_limit = self._sensor_adr("floor_limit")
        self._grasp = self._id(mujoco.mjtObj.mjOBJ_EQUALITY, "grasp")
        self._rib_top_rad, self._rib_through_rad = float(np.deg2rad(self.config.rib_tilt_deg)), self.config.rib_click_rad
        # The grasp: the TCP on the cell's axis, grip_from_negative_m from its negative end; the
        # jaws (tool x) across it, the tool's y along it toward the positive end, z into it.
        R_cell_tool = np.column_stack([[0, 1.0, 0], [1.0, 0, 0], [0, 0, -1.0]])
        T_cell_tcp = make_transform(R_cell_tool, [self.config.grip_from_negative_m, 0, 0])
        self._T_cell_ft = T_cell_tcp @ np.linalg.inv(make_transform(np.eye(3), self.tcp_in_tool))
        set_weld_pose(model, self._grasp, np.linalg.inv(self._T_cell_ft))

    def reset(self, seed: int) -> None:
        """Randomize from ``seed`` (:class:`BatteryEpisode`, the config's ranges): the holder's
        pose and the fixture's height, the start tilt, the compression needed, the spring's
        rate and preload, the ribs' snap force and the limits; the cell starts in hand, tilted,
        its negative end on the uncompressed spring."""
        c, m, d = self.config, self.model, self.data
        rng = np.random.default_rng(seed)
        xy, yaw = c.draw_placement(rng)
        fixture_z = rng.uniform(*c.fixture_height_range_m)
        tilt = np.deg2rad(rng.uniform(*c.start_tilt_range_deg))
        compression, rate = rng.uniform(*c.compression_range_m), rng.uniform(*c.spring_rate_range_n_per_m)
        preload, ribs = rng.uniform(*c.preload_range_n), rng.uniform(*c.rib_force_range_n)
        swing_load = preload + rate * c.swing_compression_m(compression)
        self.params = BatteryEpisode(xy, yaw, fixture_z, tilt, compression, rate, preload, ribs, swing_load,
                                     swing_load + rng.uniform(*c.crush_margin_range_n),
                                     ribs + rng.uniform(*c.floor_margin_range_n))
        mujoco.mj_resetData(m, d)
        m.jnt_stiffness[self._slide] = rate
        m.qpos_spring[self._slide_q] = -preload / rate  # the spring pushes with its preload at rest
        R = rotation_about_axis(Z, yaw)
        axis_z = fixture_z + 0.012 + c.radius_m  # the cradle's floor 12 mm above the fixture
        d.mocap_pos[self._holder] = [*xy, axis_z]
        d.mocap_pos[self._terminal] = [*(xy + (R @ [c.length_m - compression, 0, 0])[:2]), axis_z]
        for mocap in (self._holder, self._terminal):
            d.mocap_quat[mocap] = yaw_quaternion(yaw)
        d.eq_active[self._grasp] = 1
        d.qfrc_applied[self._tilt_dof] = 0.0
        self.set_cell(tilt, 0.0)
        self.clicked = False
        self.click_time_s: float | None = None
        self.ejected = False
        self._clicked_at_release = False
        self.damage: str | None = None
        self._spring = LowPass(c.damage_time_constant_s, float(m.opt.timestep))
        self._floor = LowPass(c.damage_time_constant_s, float(m.opt.timestep))
        mujoco.mj_forward(m, d)

    def set_cell(self, tilt_rad: float, compression_m: float) -> None:
        """Put the cell at ``tilt_rad`` on the spring compressed ``compression_m``, the device
        holding it (kinematic: for the episode's start and for rendering)."""
        d = self.data
        d.qpos[self._tilt_q], d.qpos[self._slide_q] = tilt_rad, compression_m
        mujoco.mj_forward(self.model, d)
        T_world_cell = self._body_pose(self._cell)
        self.device.place(T_world_cell @ self._T_cell_ft, gripper_width_m=2 * self.config.radius_m)
        mujoco.mj_forward(self.model, d)

    def show_event(self, after: bool) -> None:
        """The cell as the ribs let it through, or on the cradle's floor."""
        swing = self.config.swing_compression_m(self.params.compression_m)
        self.set_cell(0.0 if after else self.config.rib_click_rad, swing)

    # --- state ---
    @property
    def grasped(self) -> bool:
        return bool(self.data.eq_active[self._grasp])

    def tilt_rad(self) -> float:
        return float(self.data.qpos[self._tilt_q])

    def compression_m(self) -> float:
        return float(self.data.qpos[self._slide_q])

    def spring_load_n(self) -> float:
        """The axial load on the spring's coil now: its spring force and, gone solid, its stop (N)."""
        p = self.params
        return float(p.preload_n + p.spring_rate_n_per_m * self.compression_m()
                     + max(-self.data.sensordata[self._spring_limit], 0.0))

    def floor_load_n(self) -> float:
        """What the cell puts on the cradle's floor now, as a force at its positive end (N)."""
        if self.tilt_rad() > self.config.rib_click_rad:
            return 0.0  # the limit is the tilt's upper one
        return float(max(self.data.sensordata[self._floor_limit], 0.0) / self.config.length_m)

    @property
    def peak_spring_n(self) -> float:
        return self._spring.peak

    @property
    def peak_floor_n(self) -> float:
        return self._floor.peak

    def stroke_window_m(self, stiffness_n_per_m: float = 1500.0) -> tuple[float, float]:
        """(from, to): how far a hand's compliance target must move along the cell's axis from
        the episode's start for the cell to swing past the terminal's rim, and how far it may
        before the spring's load passes its crush force (m; privileged, from the hidden
        parameters: for analysis, never for a policy or the expert)."""
        c, p = self.config, self.params
        crush_compression = min((p.crush_force_n - p.preload_n) / p.spring_rate_n_per_m, c.spring_travel_m)
        return (c.swing_compression_m(p.compression_m) + p.swing_load_n / stiffness_n_per_m,
                crush_compression + p.crush_force_n / stiffness_n_per_m)

    def after_step(self) -> None:
        """The ribs' curve on the tilt for the next step, and the loads on the coil and the
        floor (called after every physics step): sustained above their limits they break."""
        c, d, p = self.config, self.data, self.params
        tilt, top, through = float(d.qpos[self._tilt_q]), self._rib_top_rad, self._rib_through_rad
        if not self.clicked and tilt <= through:
            self.clicked, self.click_time_s = True, float(d.time)
        elif self.clicked and tilt > top:
            self.clicked = False  # pulled back out past the ribs
        moment = 0.0
        if self.ejected:
            moment = c.eject_n_m
        elif not self.clicked and through < tilt < top:
            moment = p.rib_force_n * c.length_m * (top - tilt) / (top - through)
        elif self.clicked and tilt > through:
            moment = -c.retention_n_m_per_rad * (tilt - through)
        d.qfrc_applied[self._tilt_dof] = moment
        if self._spring.update(self.spring_load_n()) > p.crush_force_n and self.damage is None:
            self.damage = "spring crushed"
        if self._floor.update(self.floor_load_n()) > p.floor_limit_n and self.damage is None:
            self.damage = "holder cracked"

    def release(self) -> None:
        """Let go of the cell: through the ribs, it stays; not, the spring throws it out."""
        self._clicked_at_release = self.grasped and self.clicked
        self.data.eq_active[self._grasp] = 0
        self.ejected = not self.clicked

    def payload_kg(self) -> float:
        return self.config.mass_kg if self.grasped else 0.0

    def object_pose(self) -> np.ndarray:
        return self._body_pose(self._cell)

    def seated(self) -> bool:
        """Through the ribs, on the floor (within the ribs' travel) and nothing broken."""
        return bool(self.clicked and not self.ejected and self.tilt_rad() <= self.config.rib_click_rad
                    and self.damage is None)

    def success(self) -> bool:
        """Strict success: let go seated (through the ribs when the fingers opened), still seated."""
        return bool(not self.grasped and self._clicked_at_release and self.seated())

    def lenient_success(self) -> bool:
        """Seated now, held or let go."""
        return self.seated()

    def decided(self) -> bool:
        """Something broke, or the cell was let go: strict success is settled either way."""
        return self.damage is not None or not self.grasped

    def event_signal(self, wrench: np.ndarray) -> np.ndarray:
        """(N,) what resists the swing (N m) of (N, 6) compensated wrenches in the ft frame: the
        moment about the cell's negative end (the pivot), about the tool's x."""
        w = np.asarray(wrench)
        py, pz = -self.config.grip_from_negative_m + self.tcp_in_tool[1], self.tcp_in_tool[2]  # the pivot
        return -(w[..., 3] - (py * w[..., 2] - pz * w[..., 1]))  # the x of M - p x F, written out (called per step)

    def events(self) -> dict:
        """What decided the episode: damage ("spring crushed", "holder cracked", "ejected" or
        None), when the ribs clicked (s, or None), the peak low-passed loads on the coil and the
        floor beside their limits, and what the swing and the ribs needed."""
        p = self.params
        damage = self.damage or ("ejected" if self.ejected else None)
        return {"damage": damage, "event_s": self.click_time_s, "peak_spring_n": self.peak_spring_n,
                "crush_force_n": p.crush_force_n, "peak_floor_n": self.peak_floor_n,
                "floor_limit_n": p.floor_limit_n, "swing_load_n": p.swing_load_n, "rib_force_n": p.rib_force_n}

    def expert(self, seed: int) -> "BatteryExpert":
        return BatteryExpert(self, seed)


class BatteryExpert(PressingHand):
    """A force-reactive demonstrator for :class:`BatteryInsertion`.

    It presses along the cell's axis (the tool's y) by integral force control of the felt axial
    load, and swings the cell down about its negative end (about the tool's x) as people turn a
    part: at a steady rate, with a limited effort (its target leads its hand by at most the
    effort over the hand's stiffness about that end), the felt moment about the end telling
    what resists. Phases:

    press    swings at 8-12 deg/s with an effort of 0.25-0.35 N m (0.03-0.05 N m below a tilt of
             5 deg, nearing the ribs it can see, less than any ribs take: the hand's damping
             takes most of the effort while it moves, none when it is stopped) and presses into
             the spring
             harder and harder (the force it means rising at 1.5-2.5 N/s) while the swing is
             stopped (the terminal's rim holds the cell's positive end until the spring is
             pressed far enough), holding the press while the cell swings. Once its hand's tilt
             (proprioception) is below 8 deg, past the rim it can see, it keeps the press;
    swing    swings on until the tilt stops falling (the ribs);
    snap     presses down harder and harder (its effort rising at 0.05-0.1 N m/s);
             in either phase, below a tilt of 2 deg (the ribs it can see), it watches for the
             click: the moment, come up to its effort on the ribs, falling below 60 % of its
             highest value over the last 50 ms. Like a person it reacts late (50-300 ms) and presses on meanwhile;
    ease     relaxes the press toward 0.3-0.6 N and stops swinging for 0.1-0.15 s, a person's
             one motion of stopping and letting go;
    release  opens the weld ("the fingers") and the jaws and holds still for 0.5 s;
    give_up  pressed 15 N, or with 0.6 N m, without getting through (does not happen with the
             task's ranges).

    It never reads the cell's or the holder's state, nor the episode's hidden parameters.

    So the whole answer to the click, from the click to the fingers opening, takes at most
    ``answer_latency_s`` (0.45 s): a policy whose F/T window is that long has the click in view
    at every decision of the answer (why: ``docs/design_history.md``).
    """

    give_up_n = 15.0
    reaction_range_s = (0.05, 0.3)
    ease_range_s = (0.1, 0.15)
    answer_latency_s = reaction_range_s[1] + ease_range_s[1]
    give_up_n_m = 0.6
    rim_clear_rad = np.deg2rad(8.0)
    slow_below_rad = np.deg2rad(5.0)

    def __init__(self, task: BatteryInsertion, seed: int):
        self.task = task
        rng = np.random.default_rng(seed + 10_000)
        self.press_ramp_n_per_s = rng.uniform(1.5, 2.5)
        self.swing_rad_per_s = np.deg2rad(rng.uniform(8.0, 12.0))
        self.fast_effort_n_m = rng.uniform(0.25, 0.35)
        self.effort_n_m = rng.uniform(0.03, 0.05)  # half what the weakest ribs take: it stops on them
        self.snap_ramp_n_m_per_s = rng.uniform(0.05, 0.1)
        self.reaction_s = rng.uniform(*self.reaction_range_s)
        self.ease_n = rng.uniform(0.3, 0.6)
        self.ease_s = rng.uniform(*self.ease_range_s)
        self._start("press", ("stopped",))
        self._press_t = 0.0  # how long the press has been raised
        self._felt_give = GiveDetector()
        self.clicked_t: float | None = None
        self._press_n = 0.5
        self._last_tilt: float | None = None  # at the previous call
        grip = task.config.grip_from_negative_m
        # About the negative end the hand's stiffness is its rotational one plus its
        # translational one times the lever squared.
        self._swing_stiffness = task.device.stiffness_nm_per_rad + self.stiffness_n_per_m * grip ** 2

    def _tilt(self) -> float:
        """The hand's tilt: how far the tool's y (the cell's axis) rises above the horizontal."""
        return float(np.arcsin(np.clip(self._tcp()[2, 1], -1.0, 1.0)))

    def _lead_rad(self) -> float:
        """How far the target is swung ahead of the hand, about the tool's x (rad)."""
        R = self._tcp()[:3, :3].T @ self._target[:3, :3]
        return float(np.arctan2(R[2, 1], R[1, 1]))

    def _step(self, axial_n: float, press_n: float, effort_n_m: float) -> None:
        """The press (integral force control along the tool's -y) and the swing (at its rate,
        the target leading by at most ``effort_n_m`` over the stiffness), from the target."""
        along_m = -(press_n - axial_n) / (self.stiffness_n_per_m * self.press_time_constant_s * self.control_hz)
        swing = float(np.clip(effort_n_m / self._swing_stiffness - self._lead_rad(), -self.swing_rad_per_s / self.control_hz,
                              self.swing_rad_per_s / self.control_hz))
        step = _about_negative_end(swing, self.task.config.grip_from_negative_m)
        step[1, 3] += along_m
        target = self._target @ step
        # Never more than twice the press ahead of the hand, as the other tasks' hands.
        tcp = self._tcp()
        lead = (target[:3, 3] - tcp[:3, 3]) @ tcp[:3, 1]
        limit = 2 * max(press_n, 1.0) / self.stiffness_n_per_m
        if lead < -limit:
            target[:3, 3] -= tcp[:3, 1] * (lead + limit)
        self._target = target

    def _felt_click(self, t: float, moment: float, effort_n_m: float) -> bool:
        """The ribs gave: the moment had come up to the effort (the cell stopped on them) and
        fell below 60 % of its highest over the last 50 ms."""
        return self._felt_give(t, moment, 0.8 * effort_n_m)

    def _sense(self, felt_wrench: np.ndarray) -> None:
        self._axial = felt_wrench[1]  # the spring pushes the cell toward its positive end: the tool's +y
        # What resists the swing: the felt moment about the cell's negative end (the pivot, whose
        # own force has no moment there).
        self._moment = float(self.task.event_signal(felt_wrench))
        self._tilt_rad = self._tilt()
        self._falling = self._last_tilt is not None \
            and (self._last_tilt - self._tilt_rad) * self.control_hz > np.deg2rad(1.0)

    def _after_step(self) -> None:
        self._last_tilt = self._tilt_rad

    def _width(self, phase: str) -> float:
        return 0.025 if phase == "release" else 2 * self.task.config.radius_m

    def _press(self, t: float, elapsed: float) -> None:
        if not self._falling:
            self._press_t += 1.0 / self.control_hz
        self._press_n = 0.5 + self.press_ramp_n_per_s * self._press_t
        self._step(self._axial, self._press_n, self.fast_effort_n_m)
        if self._tilt_rad < self.rim_clear_rad:
            self._enter("swing", t)
        elif self._press_n > self.give_up_n:
            self._enter("give_up", t)

    def _swing(self, t: float, elapsed: float) -> None:
        effort = self.fast_effort_n_m if self._tilt_rad > self.slow_below_rad else self.effort_n_m
        self._step(self._axial, self._press_n, effort)
        if self._held("stopped", not self._falling, t, 0.1):
            self._enter("snap", t)
        elif effort > self.give_up_n_m:
            self._enter("give_up", t)

    def _snap(self, t: float, elapsed: float) -> None:
        effort = self.effort_n_m + self.snap_ramp_n_m_per_s * elapsed
        self._step(self._axial, self._press_n, effort)
        if self.clicked_t is None and self._felt_click(t, self._moment, effort):
            self.clicked_t = t
        if self.clicked_t is not None and t >= self.clicked_t + self.reaction_s:
            self._enter("ease", t)
        elif effort > self.give_up_n_m:
            self._enter("give_up", t)

    def _ease(self, t: float, elapsed: float) -> None:
        self._step(self._axial, self.ease_n, 0.0)
        self._let_go_after(t, elapsed, self.ease_s)

    PHASES = {"press": _press, "swing": _swing, "snap": _snap, "ease": _ease,
              "release": PressingHand._hold_still, "give_up": PressingHand._give_up}


def _add_holder(spec: mujoco.MjSpec, c: BatteryConfig) -> mujoco.MjsBody:
    """The holder (a mocap body on the seated cell's axis at its negative end, so each episode can
    move it without recompiling), its cradle, spring and fixture, and the work mat; all seen only."""
    r, length = c.radius_m, c.length_m
    dark, metal, fixture_rgba = [0.25, 0.25, 0.27, 1], [0.8, 0.8, 0.75, 1], [0.75, 0.5, 0.25, 1]
    holder = spec.worldbody.add_body(name="holder", mocap=True, pos=[*c.nominal_xy_m, 0.0])
    cradle = holder.add_geom(name="cradle", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[length / 2, 0, -r - 0.006],
                             size=[length / 2 + 0.006, r + 0.002, 0.006], rgba=dark)
    spring = holder.add_geom(name="spring", type=mujoco.mjtGeom.mjGEOM_CYLINDER, pos=[-0.004, 0, 0],
                             quat=[np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0], size=[0.8 * r, 0.004], rgba=metal)
    # The fixture the cradle stands on (reaching into the table at every height), on a work
    # mat with a 2 cm grid. The wrist cameras turn with the cell about its negative end, so
    # the cradle, hidden behind the cell, barely moves in view; the mat fills their view
    # around the jaws, and its grid turning and sliding shows the hand's tilt as a person
    # sees it (the rim passed at 8 deg, the ribs reached near 0 deg).
    fixture = holder.add_geom(name="fixture", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[length / 2, 0, -r - 0.022],
                              size=[length / 2 + 0.025, 0.035, 0.010], rgba=fixture_rgba)
    spec.add_texture(name="work_mat", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     width=64, height=64, rgb1=[0.28, 0.36, 0.44], rgb2=[0.5, 0.58, 0.64])
    mat = spec.add_material(name="work_mat", texrepeat=[25.0, 25.0], texuniform=True)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "work_mat"
    work_mat = spec.worldbody.add_geom(name="work_mat", type=mujoco.mjtGeom.mjGEOM_PLANE, material="work_mat",
                                       pos=[*c.nominal_xy_m, 0.0005], size=[0.15, 0.15, 0.01])
    for geom in (cradle, spring, fixture, work_mat):
        geom.contype = geom.conaffinity = 0
    return holder


def _add_terminal(spec: mujoco.MjSpec, c: BatteryConfig) -> mujoco.MjsGeom:
    """The positive terminal's cup: real contact, on its own mocap body (its face moves with the
    episode's compression)."""
    r, grey = c.radius_m, [0.7, 0.7, 0.72, 1]
    terminal = spec.worldbody.add_body(name="terminal", mocap=True, pos=[*c.nominal_xy_m, 0.0])
    cup = set_contact(terminal.add_geom(name="terminal_cup", type=mujoco.mjtGeom.mjGEOM_BOX,
                                        pos=[0.0015, 0, -r + c.terminal_rim_m / 2],
                                        size=[0.0015, 0.8 * r, c.terminal_rim_m / 2], rgba=grey),
                      c.contact_solref, HARD_SOLIMP, c.terminal_friction)
    return cup


def _add_cell(spec: mujoco.MjSpec, c: BatteryConfig, holder, cup) -> None:
    """The spring's plate on a slide joint (positive: compressed, toward -x), the cell on a hinge
    about its negative end on the plate (positive: the positive end up), their limit sensors and
    the grasp."""
    r, length = c.radius_m, c.length_m
    metal, cell_rgba = [0.8, 0.8, 0.75, 1], [0.15, 0.5, 0.3, 1]
    plate = holder.add_body(name="spring_plate")
    slide = plate.add_joint(name="spring", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[-1, 0, 0],
                            range=[0.0, c.spring_travel_m], limited=mujoco.mjtLimited.mjLIMITED_TRUE)
    plate.add_geom(name="plate", type=mujoco.mjtGeom.mjGEOM_CYLINDER, quat=[np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0],
                   size=[0.8 * r, 0.0005], rgba=metal, mass=0.001, contype=0, conaffinity=0)
    cell = plate.add_body(name="cell")
    tilt = cell.add_joint(name="tilt", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, -1, 0], range=[0.0, 45.0],
                          limited=mujoco.mjtLimited.mjLIMITED_TRUE, damping=1e-4)  # the spec's angles are degrees
    for joint in (slide, tilt):  # hard stops, as in the open-lid task
        joint.solref_limit, joint.solimp_limit = [0.002, 1.0], [0.999, 0.999, 0.001, 0.5, 2.0]
    body = set_contact(cell.add_geom(name="cell", type=mujoco.mjtGeom.mjGEOM_CYLINDER, pos=[length / 2, 0, 0],
                                     quat=[np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0], size=[r, length / 2],
                                     rgba=cell_rgba, mass=c.mass_kg), c.contact_solref,
                       HARD_SOLIMP, c.friction)
    # The cell touches the terminal only: the jaws hold it by the grasp weld, and their pads'
    # contacts on it would be forces inside the grasp.
    for geom in (cup, body):
        geom.contype = geom.conaffinity = 2
    cell.add_geom(name="cell_cap", type=mujoco.mjtGeom.mjGEOM_CYLINDER, pos=[length + 0.0008, 0, 0],
                  quat=[np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0], size=[0.35 * r, 0.0008], rgba=metal,
                  mass=0.0, contype=0, conaffinity=0)
    for name, joint in (("spring_limit", "spring"), ("floor_limit", "tilt")):
        spec.add_sensor(name=name, type=mujoco.mjtSensor.mjSENS_JOINTLIMITFRC, objtype=mujoco.mjtObj.mjOBJ_JOINT,
                        objname=joint)
    add_grasp_weld(spec, "cell")
