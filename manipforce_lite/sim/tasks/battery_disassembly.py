"""Battery disassembly: push a thin pry tool down the narrow gap at the end of a flat cell until
it stands on the gap's floor, slide its hooked tip under the cell, pull the cell's end up until
its clip lets go, then lift it gently, stopping where its flex cable goes taut.

A flat cell (a phone's pouch cell, 70 x 40 mm) lies flush in its tray, held down at its near
end by a clip and tied at its far end by its flex cable. Between its near face and the tray's
wall is a gap 5 mm wide whose floor lies 1 mm below the cell's bottom, in a pocket reaching
3 mm under the cell. The tool is a steel blade (1 mm thick, 10 mm wide) clamped in the jaws,
its tip bent into a hook 2 mm long toward the cell. Standing on the floor, the hook's top is
0.4 mm below the cell's bottom, so it slides under the cell; 0.4 mm higher, it meets the cell's
face instead. Pulled up under the cell, the hook lifts the cell's near end: the clip gives
along its ramp (0.6 mm) with a force rising to its retention force, then lets go (the pop);
past it the cell turns freely on its far edge until the flex cable, tied at the far end, goes
taut (the hinge's upper limit).

The cell rides a hinge along its far top edge; the clip is its force-lift curve, applied as a
closing moment on the hinge (as in ``open_lid``), the flex is the hinge's upper limit, and a
sensor reads what that limit carries. Blade, hook, cell, floor and wall meet in real contacts.
The cell's top is flush with the tray's, so the cameras do not see how thick it is.

Hidden parameters, drawn per episode from the seed (``BatteryDisassemblyConfig``'s ranges):

=====================  ==============  ====================================================
parameter              range           how the F/T reveals it
=====================  ==============  ====================================================
cell thickness         3-18 mm         where the blade meets the floor: the push it feels
start height           2-6 mm above    (together, the floor lies 6-25 mm below the start)
                       the tray
floor's limit          2-4 N           not before it is reached: the demonstrator presses
                                       the floor with 0.6-1 N
clip retention force   2-8 N (at the   the pop: the pull the hand lifted with meets nothing;
                       near end)       it falls to nearly nothing within 20-40 ms as the
                                       cell jumps up with the hand (in the tests)
flex cable's slack     10-16 mm (near  the pull rises again, steeply, when it goes taut
                       end's lift)
flex cable's strength  3-6 N           not before it is reached: the demonstrator stops
                                       lifting once it feels the cable tighten
pose                   +-2 cm, +-20    not needed (seen)
                       deg
=====================  ==============  ====================================================

Consequences, checked after every physics step (:meth:`BatteryDisassembly.after_step`): a
press on the floor above its limit, or a pull on the flex above its strength, each low-passed
at 20 ms, fails the trial ("tray overloaded", "flex torn": a cell yanked up past its cable's
slack, the way a cell flung out of its clip tears it). A blade that reached the cell's bottom
and then left the gap before the clip let go has slipped out ("slipped out").

Why no open-loop script covers them: the blade's target must stop between 0.4 mm above the
floor and the floor's limit through the hand's stiffness (1.3-2.7 mm below it), a window of
1.7-3.1 mm against a spread of 19 mm in where the floor is (:meth:`BatteryDisassembly.stroke_window_m`:
the best fixed insertion fits 18 % of development seeds 50000-50999); then the pull must rise
past the retention (up to 5.3 mm of the hand's spring) and the lift stop within the flex
cable's slack. The wrist cameras see the tray, the cell's top and the gap's mouth, not the
floor at the gap's bottom, nor how hard the clip holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from ...geometry import make_transform, rotation_about_axis
from . import register_task
from .common import (HARD_SOLIMP, Z, GiveDetector, LowPass, PressingHand, TaskBase, TaskConfig, add_grasp_weld,
                     script_phase, set_contact, set_weld_pose, turned, yaw_quaternion)

__all__ = ["BatteryDisassemblyConfig", "BatteryDisassemblyEpisode", "BatteryDisassembly", "BatteryDisassemblyExpert",
           "BatteryDisassemblyBlindScript"]


@dataclass(frozen=True)
class BatteryDisassemblyConfig(TaskConfig):
    """Geometry (metres, kilograms), the clip's curve, limits and randomization. The tray's
    frame: origin at the cell's far top edge (the hinge), x toward the gap, z up; the tray's top
    (and the cell's) is at z = 0, ``tray_top_m`` above the table. The tool's frame is the TCP's
    (x across the blade, toward the hook's back; z down the blade)."""

    cell_size_m: tuple[float, float] = (0.070, 0.040)  # length (x, hinge to gap), width (y)
    cell_mass_kg: float = 0.045
    gap_m: float = 0.005            # from the cell's face to the tray's wall
    pocket_depth_m: float = 0.001   # the gap's floor below the cell's bottom
    pocket_under_m: float = 0.003   # how far the pocket reaches under the cell
    blade_thickness_m: float = 0.001
    blade_width_m: float = 0.010
    blade_below_tcp_m: float = 0.040  # the hook's bottom, down the tool axis from the TCP
    blade_above_tcp_m: float = 0.010  # the blade's top, clamped between the fingertips
    hook_length_m: float = 0.002
    hook_thickness_m: float = 0.0006
    blade_mass_kg: float = 0.004
    blade_from_face_m: float = 0.003  # the blade's middle from the cell's face at the start
    ramp_m: float = 0.0006          # the clip's ramp, as the near end's lift
    clear_lift_m: float = 0.004     # the near end's lift at which the cell is out of its clip
    still_m: float = 0.0003         # held still: the near end within this...
    still_s: float = 0.3            # ...for this long, the flex cable carrying at most
    still_flex_n: float = 1.0
    tray_top_m: float = 0.025
    hinge_damping_n_m_s: float = 0.002
    contact_solref: tuple[float, float] = (0.004, 1.0)
    friction: float = 0.3
    device_yaw_range_deg: float = 3.0  # the blade's heading off the gap's
    nominal_xy_m: tuple[float, float] = (-0.035, 0.02)  # the hinge's middle: the cell's middle near (0, 0.02)
    thickness_range_m: tuple[float, float] = (0.003, 0.018)
    start_height_range_m: tuple[float, float] = (0.002, 0.006)  # the hook's bottom above the tray's top
    floor_limit_range_n: tuple[float, float] = (2.0, 4.0)
    retention_range_n: tuple[float, float] = (2.0, 8.0)
    flex_slack_range_m: tuple[float, float] = (0.010, 0.016)
    flex_strength_range_n: tuple[float, float] = (3.0, 6.0)

    @property
    def pop_rad(self) -> float:
        """Hinge angle at which the clip's hook is past its ramp."""
        return self.ramp_m / self.cell_size_m[0]


@dataclass
class BatteryDisassemblyEpisode:
    """What :meth:`BatteryDisassembly.reset` drew for one episode (metres, radians, N)."""

    tray_xy_m: np.ndarray
    tray_yaw_rad: float
    device_yaw_rad: float
    thickness_m: float
    start_height_m: float
    floor_limit_n: float
    retention_n: float
    flex_slack_m: float
    flex_strength_n: float


@dataclass(frozen=True)
class BatteryDisassemblyBlindScript:
    """One open-loop script of the blind baseline's family, at 30 Hz as TCP-frame deltas with
    the jaws on the blade: lower the target ``insert_mm`` along the tool axis in 1 s, wait
    0.2 s, move it ``hook_mm`` toward the cell (the tool's -x) in 0.4 s, draw it up ``pry_mm``
    in ``pry_s``, and hold 0.5 s. :attr:`SPACE` bounds each parameter for the search
    (``baselines.search_blind_scripts``)."""

    insert_mm: float = 14.0
    hook_mm: float = 2.5
    pry_mm: float = 10.0
    pry_s: float = 2.0

    SPACE: ClassVar[dict[str, tuple[float, float]]] = {
        "insert_mm": (4.0, 28.0), "hook_mm": (0.0, 5.0), "pry_mm": (2.0, 30.0), "pry_s": (0.5, 6.0)}

    def actions(self, rate_hz: float = 30.0) -> np.ndarray:
        """(N, 10) actions [dp (m), rotation_6d, gripper width (m)], one per frame at ``rate_hz``."""
        width = BatteryDisassemblyConfig.blade_thickness_m

        def phase(duration_s: float, **move) -> np.ndarray:
            return script_phase(duration_s, rate_hz, width, **move)

        return np.concatenate([phase(1.0, dz_m=self.insert_mm / 1000), phase(0.2),
                               phase(0.4, dx_m=-self.hook_mm / 1000), phase(self.pry_s, dz_m=-self.pry_mm / 1000),
                               phase(0.5)])


@register_task
class BatteryDisassembly(TaskBase):
    """The task (see the module docstring). One object serves one episode at a time."""

    name = "battery_disassembly"
    max_duration_s = 15.0
    release_width_m = 0.02  # the blade stays clamped: the jaws never open
    event_name = "pop"  # the clip lets go of the cell
    event_signal_label = "pull on the blade [N]"
    limits = {"peak_floor_load_n": "floor_limit_n", "peak_flex_load_n": "flex_strength_n"}
    blind_family = BatteryDisassemblyBlindScript
    # The demonstrator's whole answer to the pop (BatteryDisassemblyExpert.answer_latency_s,
    # 0.45 s) in view at every decision of it, as in open_lid.
    ft_window_s = 0.5

    def __init__(self, config: BatteryDisassemblyConfig = BatteryDisassemblyConfig()):
        self.config = config

    # --- scene ---
    def build(self, spec: mujoco.MjSpec) -> None:
        tray = spec.worldbody.add_body(name="tray", mocap=True, pos=[*self.config.nominal_xy_m, self.config.tray_top_m])
        _add_tray(spec, self.config, tray)
        _add_cell(spec, self.config, tray)
        _add_blade(spec, self.config)

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData, device) -> None:
        super().bind(model, data, device)
        self._tray = model.body_mocapid[self._id(mujoco.mjtObj.mjOBJ_BODY, "tray")]
        self._cell = self._id(mujoco.mjtObj.mjOBJ_BODY, "cell")
        self._blade = self._id(mujoco.mjtObj.mjOBJ_BODY, "blade")
        hinge = self._id(mujoco.mjtObj.mjOBJ_JOINT, "cell_hinge")
        self._hinge, self._hinge_qpos, self._hinge_dof = hinge, model.jnt_qposadr[hinge], model.jnt_dofadr[hinge]
        blade_joint = self._id(mujoco.mjtObj.mjOBJ_JOINT, "blade_free")
        self._blade_qpos, self._blade_dof = model.jnt_qposadr[blade_joint], model.jnt_dofadr[blade_joint]
        self._cell_geom = self._id(mujoco.mjtObj.mjOBJ_GEOM, "cell")
        self._look_geom = self._id(mujoco.mjtObj.mjOBJ_GEOM, "cell_look")
        self._floor_geom = self._id(mujoco.mjtObj.mjOBJ_GEOM, "tray_floor")
        self._floor_site = self._id(mujoco.mjtObj.mjOBJ_SITE, "floor_top")
        self._floor_adr = self._sensor_adr("floor_touch")
        self._flex_adr = self._sensor_adr("flex_limit")
        self._grasp = self._id(mujoco.mjtObj.mjOBJ_EQUALITY, "grasp")
        self._T_tool_blade = make_transform(np.eye(3), self.tcp_in_tool)

    def reset(self, seed: int) -> None:
        """Randomize from ``seed`` (:class:`BatteryDisassemblyEpisode`, the config's ranges): the
        tray's pose, the blade's heading, the cell's thickness (and the floor under it), the
        blade's start height, the floor's limit, the clip's retention force and the flex cable's
        slack and strength; the cell starts clipped, the blade over the gap's middle."""
        c, m, d = self.config, self.model, self.data
        rng = np.random.default_rng(seed)
        length = c.cell_size_m[0]
        tray_xy, tray_yaw = c.draw_placement(rng)
        device_yaw = tray_yaw + np.deg2rad(rng.uniform(-c.device_yaw_range_deg, c.device_yaw_range_deg))
        self.params = p = BatteryDisassemblyEpisode(
            tray_xy, tray_yaw, device_yaw, rng.uniform(*c.thickness_range_m), rng.uniform(*c.start_height_range_m),
            rng.uniform(*c.floor_limit_range_n), rng.uniform(*c.retention_range_n), rng.uniform(*c.flex_slack_range_m),
            rng.uniform(*c.flex_strength_range_n))
        mujoco.mj_resetData(m, d)
        t = p.thickness_m
        floor_z = -t - c.pocket_depth_m
        thick_max = c.thickness_range_m[1]
        m.geom_pos[self._cell_geom, 2] = -t + thick_max / 2  # the collision box's bottom is the cell's
        m.geom_pos[self._look_geom, 2], m.geom_size[self._look_geom, 2] = -t / 2, t / 2
        m.geom_pos[self._floor_geom, 2] = floor_z - m.geom_size[self._floor_geom, 2]
        m.site_pos[self._floor_site, 2] = floor_z
        self._slack_rad = p.flex_slack_m / length
        m.jnt_range[self._hinge] = [0.0, self._slack_rad]
        d.mocap_pos[self._tray] = [*tray_xy, c.tray_top_m]
        d.mocap_quat[self._tray] = yaw_quaternion(tray_yaw)
        set_weld_pose(m, self._grasp, self._T_tool_blade)
        mujoco.mj_forward(m, d)
        self._place(self._tray_point([length + c.blade_from_face_m, 0.0, p.start_height_m]))
        self.popped = False
        self.pop_time_s: float | None = None
        self.reached_bottom = False
        self.damage: str | None = None
        self._floor_load = LowPass(c.damage_time_constant_s, float(m.opt.timestep))
        self._flex_load = LowPass(c.damage_time_constant_s, float(m.opt.timestep))
        self._still_lift_m, self._still_since_s = 0.0, 0.0

    def _tray_point(self, p_tray) -> np.ndarray:
        """A point given in the tray's frame, in the world."""
        return self.data.mocap_pos[self._tray] + rotation_about_axis(Z, self.params.tray_yaw_rad) @ np.asarray(p_tray)

    def _place(self, hook_bottom: np.ndarray) -> None:
        """Device at rest, the blade's middle ``hook_bottom`` (world: the hook's bottom, below
        the blade's axis), no physics."""
        c = self.config
        R = turned(self.params.device_yaw_rad)
        tcp = hook_bottom - R @ [0.0, 0.0, c.blade_below_tcp_m]
        self.device.place(make_transform(R, tcp - R @ self.tcp_in_tool), gripper_width_m=c.blade_thickness_m)
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).reshape(9))
        self.data.qpos[self._blade_qpos:self._blade_qpos + 7] = [*tcp, *q]
        self.data.qvel[self._blade_dof:self._blade_dof + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    # --- state ---
    def angle_rad(self) -> float:
        return float(self.data.qpos[self._hinge_qpos])

    def lift_m(self) -> float:
        """How far the cell's near end has risen (m)."""
        return self.angle_rad() * self.config.cell_size_m[0]

    def hook_bottom_m(self) -> np.ndarray:
        """(3,) the hook's bottom, under the blade's axis, in the world (m)."""
        R = self.data.xmat[self._blade].reshape(3, 3)
        return self.data.xpos[self._blade] + R @ [0.0, 0.0, self.config.blade_below_tcp_m]

    def floor_load_n(self) -> float:
        return float(self.data.sensordata[self._floor_adr])

    def flex_load_n(self) -> float:
        """What the flex cable carries at the near end now (N): the hinge's upper limit."""
        if self.data.qpos[self._hinge_qpos] < 0.5 * self._slack_rad:
            return 0.0  # the lower limit (the cell seated) is the tray's, not the cable's
        return abs(float(self.data.sensordata[self._flex_adr])) / self.config.cell_size_m[0]

    @property
    def peak_floor_load_n(self) -> float:
        return self._floor_load.peak

    @property
    def peak_flex_load_n(self) -> float:
        return self._flex_load.peak

    def stroke_window_m(self, stiffness_n_per_m: float = 1500.0) -> tuple[float, float]:
        """(from, to): how far a hand's target must go down from the start for the hook to slide
        under the cell, and how far it may before the hand's spring overloads the floor (m;
        privileged, from the hidden parameters: for analysis, never for a policy or the expert)."""
        c, p = self.config, self.params
        floor = p.start_height_m + p.thickness_m + c.pocket_depth_m  # below the hook's start
        clearance = c.pocket_depth_m - c.hook_thickness_m
        return floor - clearance, floor + p.floor_limit_n / stiffness_n_per_m

    def after_step(self) -> None:
        """The clip's curve on the hinge for the next step, and the loads (called after every
        physics step): the floor's and the flex's, and a blade that left the gap unpopped."""
        c, p, d = self.config, self.params, self.data
        angle = float(d.qpos[self._hinge_qpos])
        if not self.popped and angle >= c.pop_rad:
            self.popped, self.pop_time_s = True, float(d.time)
        elif self.popped and angle <= 0.1 * c.pop_rad:
            self.popped = False  # pushed back down: the clip holds it again
        closing = 0.0
        if not self.popped and angle > 0.0:
            closing = p.retention_n * c.cell_size_m[0] * min(angle / c.pop_rad, 1.0)
        d.qfrc_applied[self._hinge_dof] = -closing
        floor = self._floor_load.update(float(d.sensordata[self._floor_adr]))
        flex_now = self.flex_load_n()
        flex = self._flex_load.update(flex_now)
        # Held still: the near end where it was, and not pulled against the cable.
        lift = angle * c.cell_size_m[0]
        if abs(lift - self._still_lift_m) > c.still_m or flex_now > c.still_flex_n:
            self._still_lift_m, self._still_since_s = lift, float(d.time)
        # The hook's bottom above the tray's top: the blade's origin plus its z axis' world z
        # (xmat's last entry) times the blade's length below it (plain floats: every step).
        tip_z = float(d.xpos[self._blade, 2]) + float(d.xmat[self._blade, 8]) * c.blade_below_tcp_m - c.tray_top_m
        if tip_z < -p.thickness_m:
            self.reached_bottom = True
        if self.damage is None:
            if floor > p.floor_limit_n:
                self.damage = "tray overloaded"
            elif flex > p.flex_strength_n:
                self.damage = "flex torn"
            elif self.reached_bottom and not self.popped and tip_z > 0.0:
                self.damage = "slipped out"

    def out(self) -> bool:
        """Out of its clip (the near end lifted clear of it) and intact."""
        return bool(self.popped and self.lift_m() >= self.config.clear_lift_m and self.damage is None)

    def success(self) -> bool:
        """Strict success: out of its clip, the cable intact, and held still (its near end within
        ``still_m`` for ``still_s``, the cable carrying less than ``still_flex_n``): where the
        lift ends, not a cell passing through on its way to the cable's end or pulled against it."""
        c = self.config
        return bool(self.out() and self.data.time - self._still_since_s >= c.still_s)

    def lenient_success(self) -> bool:
        """Out of its clip and intact, moving or not."""
        return self.out()

    def decided(self) -> bool:
        """The floor or the cable overloaded, or the blade slipped out: strict success is out of reach."""
        return self.damage is not None

    def event_signal(self, wrench: np.ndarray) -> np.ndarray:
        """(N,) the pull on the blade (N) of (N, 6) compensated wrenches in the ft frame (the
        tool points down: lifting the cell loads the sensor along +z)."""
        return np.asarray(wrench)[..., 2]

    def events(self) -> dict:
        """What decided the episode: damage (or None), when the clip let go (s, or None), the
        peak low-passed loads on the floor and the flex beside their limits, the retention
        force and the near end's lift (mm)."""
        p = self.params
        return {"damage": self.damage, "event_s": self.pop_time_s, "peak_floor_load_n": self.peak_floor_load_n,
                "floor_limit_n": p.floor_limit_n, "peak_flex_load_n": self.peak_flex_load_n,
                "flex_strength_n": p.flex_strength_n, "retention_n": p.retention_n, "lift_mm": 1000 * self.lift_m()}

    def set_lift(self, lift_m: float) -> None:
        """Put the cell's near end ``lift_m`` up, the hook under it (kinematic, for rendering)."""
        c = self.config
        self.data.qpos[self._hinge_qpos] = lift_m / c.cell_size_m[0]
        mujoco.mj_forward(self.model, self.data)
        R = self.data.xmat[self._cell].reshape(3, 3)
        under = self.data.xpos[self._cell] + R @ [c.cell_size_m[0] - c.hook_length_m / 2, 0.0, -self.params.thickness_m]
        self._place(under + turned(self.params.device_yaw_rad) @ [c.blade_thickness_m / 2 + c.hook_length_m / 2, 0.0,
                                                                 c.hook_thickness_m])

    def show_event(self, after: bool) -> None:
        """The cell at the end of the clip's ramp (about to pop), or 0.5 mm past it."""
        self.set_lift(self.config.ramp_m + (0.0005 if after else 0.0))

    def payload_kg(self) -> float:
        return self.config.blade_mass_kg  # the blade: always in hand

    def object_pose(self) -> np.ndarray:
        return self._body_pose(self._cell)

    def expert(self, seed: int) -> "BatteryDisassemblyExpert":
        return BatteryDisassemblyExpert(self, seed)


class BatteryDisassemblyExpert(PressingHand):
    """A force-reactive demonstrator for :class:`BatteryDisassembly`.

    Phases, each decided from the contact wrench it feels (compensated F/T, as a hand feels it):

    insert   lowers the blade at 8-12 mm/s (in the gap at ``approach_scale`` of that: :meth:`slow_approach`)
             until it feels the floor push back (0.3 N), then
             presses it with 0.6-1 N (integral force control) until that has held 0.15 s;
    hook     slides its target 2.7 mm toward the cell in 0.4 s (the blade's side meets the
             cell's face after 2.5 mm), still pressing, and waits 0.1 s;
    pry      pulls up harder and harder (the pull it means rising at 2.5-4 N/s) until it feels
             the pop: the pull falling below 60 % of its highest over the last 50 ms. Like a
             person it reacts late (50-300 ms) and pulls on meanwhile;
    ease     holds its target where the hand is for 0.1-0.15 s (it stops pulling);
    lift     raises the target at 4-6 mm/s until it feels the pull rise 0.6 N above what it
             was when the lift began, held 30 ms (the flex cable taut), then holds where the
             hand is for 0.5 s: the demonstration ends there.
    give_up  pulled 25 N without a pop, or lifted 30 mm without feeling the cable (neither
             happens with the task's ranges).

    What it reads besides the felt wrench: its own hand's pose, and the tray's heading as a
    person sees it (the direction toward the cell). It never reads the cell's thickness, the
    clip's or the cable's state, nor the episode's hidden parameters.
    """

    give_up_n = 25.0
    slowable_approach = "the blade's hook below the tray's top, in the gap (the floor lies 4-19 mm below)"
    reaction_range_s = (0.05, 0.3)
    ease_range_s = (0.1, 0.15)
    answer_latency_s = reaction_range_s[1] + ease_range_s[1]
    hook_m = 0.0027
    pry_m_per_s = 0.008

    def __init__(self, task: BatteryDisassembly, seed: int):
        self.task = task
        rng = np.random.default_rng(seed + 10_000)
        self.approach_m_per_s = rng.uniform(0.008, 0.012)
        self.seat_n = rng.uniform(0.6, 1.0)
        self.ramp_n_per_s = rng.uniform(2.5, 4.0)
        self.reaction_s = rng.uniform(*self.reaction_range_s)
        self.ease_s = rng.uniform(*self.ease_range_s)
        self.lift_m_per_s = rng.uniform(0.004, 0.006)
        self._start("insert", ("seated", "taut"))
        self._felt_pop = GiveDetector()
        self._touched = False
        self.popped_t: float | None = None

    def _sense(self, felt_wrench: np.ndarray) -> None:
        self._pull = felt_wrench[2]  # the tool points down: pressing loads -z, pulling up +z

    def _width(self, phase: str) -> float:
        return self.task.config.blade_thickness_m

    def _insert(self, t: float, elapsed: float) -> None:
        self._touched = self._touched or -self._pull > 0.3
        if self._touched:
            self._target[2, 3] = self._pressed_z(-self._pull, self.seat_n)
        else:
            speed = self.approach_m_per_s
            if self.approach_scale != 1.0 and self.task.hook_bottom_m()[2] < self.task.config.tray_top_m:
                speed *= self.approach_scale
            self._target[2, 3] -= speed / self.control_hz
        if self._held("seated", self._touched and -self._pull > 0.7 * self.seat_n, t, 0.15):
            self._hook_from = self._target[:3, 3].copy()
            self._enter("hook", t)

    def _hook(self, t: float, elapsed: float) -> None:
        yaw = self.task.params.tray_yaw_rad
        toward_cell = -np.array([np.cos(yaw), np.sin(yaw)])
        self._target[:2, 3] = self._hook_from[:2] + min(elapsed / 0.4, 1.0) * self.hook_m * toward_cell
        self._target[2, 3] = self._pressed_z(-self._pull, self.seat_n)
        if elapsed > 0.5:
            self._enter("pry", t)

    def _pry(self, t: float, elapsed: float) -> None:
        wanted = self.ramp_n_per_s * elapsed
        # A hand pries at a limited speed: once the clip lets go, it rises no faster.
        self._target[2, 3] = min(self._pressed_z(-self._pull, -wanted), self._target[2, 3] + self.pry_m_per_s / self.control_hz)
        if self.popped_t is None and self._felt_pop(t, self._pull, 1.0):
            self.popped_t = t
        if self.popped_t is not None and t >= self.popped_t + self.reaction_s:
            self._target = self._tcp()
            self._enter("ease", t)
        elif wanted > self.give_up_n:
            self._enter("give_up", t)

    def _ease(self, t: float, elapsed: float) -> None:
        if elapsed > self.ease_s:
            self._lift_pull, self._lift_from = self._pull, self._target[2, 3]
            self._enter("lift", t)

    def _lift(self, t: float, elapsed: float) -> None:
        self._target[2, 3] += self.lift_m_per_s / self.control_hz
        if self._held("taut", self._pull > self._lift_pull + 0.6, t, 0.03):
            self._target = self._tcp()
            self._enter("hold", t)
        elif self._target[2, 3] - self._lift_from > 0.03:
            self._enter("give_up", t)

    PHASES = {"insert": _insert, "hook": _hook, "pry": _pry, "ease": _ease, "lift": _lift,
              "hold": PressingHand._hold_still, "give_up": PressingHand._give_up}


def _add_tray(spec: mujoco.MjSpec, c: BatteryDisassemblyConfig, tray) -> None:
    """The tray's walls (seen only), the wall across the gap and the floor (real contacts
    with the blade), and the floor's touch sensor. ``tray``: a mocap body at the hinge line on
    the tray's top, so each episode moves it (and its floor) without recompiling."""
    length, width = c.cell_size_m
    deep = c.thickness_range_m[1] + c.pocket_depth_m  # the deepest floor, below the tray's top
    dark, tray_rgba = [0.12, 0.12, 0.13, 1], [0.35, 0.37, 0.4, 1]
    rim = 0.006
    for name, pos, size in (
            ("tray_base", [length / 2 + c.gap_m / 2, 0, -(c.tray_top_m + deep) / 2],
             [length / 2 + c.gap_m / 2 + rim, width / 2 + rim, (c.tray_top_m - deep) / 2]),
            ("tray_back", [-rim / 2, 0, -c.tray_top_m / 2], [rim / 2, width / 2 + rim, c.tray_top_m / 2]),
            ("tray_left", [length / 2 + c.gap_m / 2, width / 2 + rim / 2, -c.tray_top_m / 2],
             [length / 2 + c.gap_m / 2, rim / 2, c.tray_top_m / 2]),
            ("tray_right", [length / 2 + c.gap_m / 2, -width / 2 - rim / 2, -c.tray_top_m / 2],
             [length / 2 + c.gap_m / 2, rim / 2, c.tray_top_m / 2])):
        geom = tray.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=pos, size=size, rgba=tray_rgba)
        geom.contype = geom.conaffinity = 0
    # The floor is placed per episode (the cell's thickness); its pocket is under the cell.
    wall = tray.add_geom(name="tray_wall", type=mujoco.mjtGeom.mjGEOM_BOX,
                         pos=[length + c.gap_m + rim / 2, 0, -(deep + 0.004) / 2],
                         size=[rim / 2, width / 2, (deep + 0.004) / 2], rgba=tray_rgba)
    floor_x, floor_half_x = length + (c.gap_m - c.pocket_under_m) / 2, (c.gap_m + c.pocket_under_m) / 2
    floor = tray.add_geom(name="tray_floor", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[floor_x, 0, -0.01],
                          size=[floor_half_x, width / 2, 0.002], rgba=dark)
    for geom in (wall, floor):
        set_contact(geom, c.contact_solref, HARD_SOLIMP, c.friction)
        geom.contype = geom.conaffinity = 0
    tray.add_site(name="floor_top", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[floor_x, 0, -0.008],
                  size=[floor_half_x - 0.0002, width / 2, 0.0008], rgba=[0, 0, 0, 0])
    spec.add_sensor(name="floor_touch", type=mujoco.mjtSensor.mjSENS_TOUCH, objtype=mujoco.mjtObj.mjOBJ_SITE,
                    objname="floor_top")


def _add_cell(spec: mujoco.MjSpec, c: BatteryDisassemblyConfig, tray) -> None:
    """The cell, on a hinge along its far top edge (positive angles lift its near end), with
    the flex cable's limit sensor."""
    length, width = c.cell_size_m
    thick_max = c.thickness_range_m[1]
    cell_rgba = [0.2, 0.22, 0.3, 1]
    cell = tray.add_body(name="cell")
    cell.mass, cell.ipos = c.cell_mass_kg, [length / 2, 0, -0.004]
    cell.inertia = c.cell_mass_kg / 12 * np.array([width**2 + 0.008**2, length**2 + 0.008**2, length**2 + width**2])
    cell.explicitinertial = True
    hinge = cell.add_joint(name="cell_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, -1, 0],
                           range=[0.0, np.degrees(c.flex_slack_range_m[1] / length)],
                           limited=mujoco.mjtLimited.mjLIMITED_TRUE, damping=c.hinge_damping_n_m_s)
    # Hard stops: the tray's bottom under a clipped cell, the flex cable at its slack.
    hinge.solref_limit, hinge.solimp_limit = [0.002, 1.0], [0.999, 0.999, 0.001, 0.5, 2.0]
    # The cell's collision box is as thick as the thickest cell (placed per episode by its
    # bottom: only its bottom and face meet the blade); what the cameras see is its top.
    body = cell.add_geom(name="cell", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[length / 2, 0, -thick_max / 2],
                         size=[length / 2, width / 2, thick_max / 2], rgba=cell_rgba)
    set_contact(body, c.contact_solref, HARD_SOLIMP, c.friction, hidden=True, massless=True)
    body.contype = body.conaffinity = 0
    look = cell.add_geom(name="cell_look", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[length / 2, 0, -0.004],
                         size=[length / 2, width / 2, 0.004], rgba=cell_rgba, mass=0.0)
    look.contype = look.conaffinity = 0
    label = cell.add_geom(name="cell_label", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[length / 2, 0, 0.0002],
                          size=[length / 3, width / 3, 0.0002], rgba=[0.85, 0.8, 0.3, 1], mass=0.0)
    label.contype = label.conaffinity = 0
    spec.add_sensor(name="flex_limit", type=mujoco.mjtSensor.mjSENS_JOINTLIMITFRC,
                    objtype=mujoco.mjtObj.mjOBJ_JOINT, objname="cell_hinge")


def _add_blade(spec: mujoco.MjSpec, c: BatteryDisassemblyConfig) -> None:
    """The blade, clamped in the jaws (a weld to the tool), its frame the TCP's, with its hook."""
    steel = [0.75, 0.76, 0.8, 1]
    blade = spec.worldbody.add_body(name="blade")
    blade.add_freejoint(name="blade_free")
    half = c.blade_thickness_m / 2
    span = c.blade_below_tcp_m + c.blade_above_tcp_m
    shank = blade.add_geom(name="blade", type=mujoco.mjtGeom.mjGEOM_BOX,
                           pos=[0, 0, (c.blade_below_tcp_m - c.blade_above_tcp_m) / 2],
                           size=[half, c.blade_width_m / 2, span / 2], rgba=steel, mass=c.blade_mass_kg)
    hook = blade.add_geom(name="hook", type=mujoco.mjtGeom.mjGEOM_BOX,
                          pos=[-half - c.hook_length_m / 2, 0, c.blade_below_tcp_m - c.hook_thickness_m / 2],
                          size=[c.hook_length_m / 2, c.blade_width_m / 2, c.hook_thickness_m / 2], rgba=steel,
                          mass=0.0)
    for geom in (shank, hook):
        set_contact(geom, c.contact_solref, HARD_SOLIMP, c.friction)
        geom.contype = geom.conaffinity = 0
        for other in ("cell", "tray_floor", "tray_wall"):
            spec.add_pair(geomname1=geom.name, geomname2=other, condim=3,
                          friction=[c.friction, c.friction, 0.005, 0.0001, 0.0001])
    add_grasp_weld(spec, "blade")
