"""LAN plug insertion: push an RJ45-like plug into its jack until its latch clicks, then stop
pushing before the jack's contacts are crushed against the stop, and let go.

The jack is a cavity (0.4 mm of total clearance on the plug's 11.6 x 8.0 mm section) on a
fixture. Inside it, the plug's latch tab rides a ramp over its last 1.5 mm and snaps into its
recess 0.3 mm before the plug's tip meets the jack's floor (the hard stop). An episode starts
with the plug's tip already in the jack's mouth (finding the jack, the visual part, is done):
the plug slides in, meets the ramp, is pushed until the latch clicks, and is let go latched.

The latch is modelled by its force-displacement curve, as snap-fits are designed, not by
colliding a sprung tab: over the ramp the tab pushes the plug back with a force rising linearly
from 0 to the snap force, at the recess it lets go (the click) and from then on holds the plug
in (a one-sided spring of 20 N/mm while the plug is held, a weld once it is let go latched).
The jack's floor is real contact, on a body whose force sensor reads what the plug puts on it.

Hidden parameters, drawn per episode from the seed (``LanPlugConfig``'s ranges):

=====================  ==============  ====================================================
parameter              range           how the F/T reveals it
=====================  ==============  ====================================================
start engagement       2-12 mm         the axial load rises when the plug meets the ramp
snap force             2.5-10 N        the click: when the tab lets go, the load the hand
                                       was pushing with meets nothing for 0.3 mm; the tool
                                       springs forward and hits the stop: a dip of the
                                       axial load, 4-7 N for 10-15 ms, a spike, then the
                                       load of the stop (measured in the tests)
stop damage force      snap + 1.5-3 N  not before it is reached: the demonstrator stops
                                       pushing once it has felt the click (50-300 ms later,
                                       pushing on meanwhile at 2.5-4 N/s)
fixture height         0-8 mm          not needed (an absolute TCP height says nothing
                                       about how deep the plug is)
jack pose              +-2 cm, +-20 deg  not needed: the jack guides the plug
=====================  ==============  ====================================================

Consequences, checked after every physics step (:meth:`LanPlugInsertion.after_step`): an axial
load on the stop above the damage force, low-passed at 20 ms as a part fails under a sustained
load and not a 1 ms contact spike, crushes the jack's contacts ("jack damaged") and fails the
trial. A plug let go before the click is not latched: it sits on the ramp and fails too. (The
kit's jack is weaker than a real RJ45 jack, which takes tens of newtons, so that the press must
be regulated, as it must for fragile connectors: board-to-board, flex, SFP.)

Why no open-loop script covers them: to click, the hand's target must run (click depth -
engagement) + snap force / stiffness past the start, 4.4-19.4 mm over the hidden ranges, and
it must stop within (0.3 mm + margin / stiffness), 1.3-2.3 mm, past that, or the spring of the
hand presses the stop above its damage force. A fixed stroke fits only the episodes whose
needed stroke lies within that window of it. The cameras see the plug slide in, but not the
tab's 0.3 mm snap inside the jack, nor how hard the hand is pressing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import mujoco
import numpy as np

from ...geometry import make_transform, rotation_about_axis
from . import register_task
from .common import (DOWN, HARD_SOLIMP, Z, LowPass, TaskBase, TaskConfig, UntilItGives, add_grasp_weld, set_contact,
                     set_weld_pose, stroke_script, turned, yaw_quaternion)

__all__ = ["LanPlugConfig", "LanPlugEpisode", "LanPlugInsertion", "LanPlugExpert", "LanPlugBlindScript"]


@dataclass(frozen=True)
class LanPlugConfig(TaskConfig):
    """Geometry (metres, kilograms), the latch's curve, limits and randomization of the task.
    Heights are above the fixture's top, which stands ``fixture_height_range_m`` above the table.
    The plug's section: ``plug_thickness_m`` between the jaws (tool x), ``plug_width_m`` along
    tool y."""

    plug_width_m: float = 0.0116
    plug_thickness_m: float = 0.0080
    plug_length_m: float = 0.038          # tip to the back of its boot
    plug_mass_kg: float = 0.010
    tcp_above_tip_m: float = 0.030        # the jaws hold the boot: fingertips end 20 mm above the tip
    clearance_m: float = 0.0004           # total, on each side of the section
    jack_depth_m: float = 0.015           # face to floor (the stop)
    floor_m: float = 0.003
    wall_m: float = 0.002
    ramp_length_m: float = 0.0015
    stop_gap_m: float = 0.0003            # from the click to the stop
    retention_n_per_m: float = 20_000.0   # the latched tab holding the plug in while it is held
    loose_damping_n_s_per_m: float = 20.0  # a plug let go unlatched: friction of the tab and the walls
    fixture_height_range_m: tuple[float, float] = (0.0, 0.008)
    start_engagement_range_m: tuple[float, float] = (0.002, 0.012)
    snap_force_range_n: tuple[float, float] = (2.5, 10.0)
    damage_margin_range_n: tuple[float, float] = (1.5, 3.0)  # the stop's damage force above the snap force
    contact_solref: tuple[float, float] = (0.004, 1.0)
    friction: float = 0.3

    @property
    def housing_height_m(self) -> float:
        return self.floor_m + self.jack_depth_m

    @property
    def ramp_start_m(self) -> float:
        """Tip depth below the jack's face where the latch tab meets its ramp."""
        return self.click_depth_m - self.ramp_length_m

    @property
    def click_depth_m(self) -> float:
        """Tip depth below the face where the tab snaps into its recess."""
        return self.jack_depth_m - self.stop_gap_m


@dataclass
class LanPlugEpisode:
    """What :meth:`LanPlugInsertion.reset` drew for one episode (metres, radians, N)."""

    jack_xy_m: np.ndarray
    jack_yaw_rad: float
    fixture_z_m: float
    engagement_m: float
    snap_force_n: float
    damage_force_n: float
    device_yaw_rad: float = field(default=0.0)


@dataclass(frozen=True)
class LanPlugBlindScript:
    """One open-loop script of the blind baseline's family: at 30 Hz, as TCP-frame deltas with
    the jaws on the plug's boot (8 mm): move the target ``push_mm`` along the tool axis (into the
    jack) in ``push_s``, hold ``hold_s``, draw it back ``back_mm`` in 0.3 s (to ease the press
    before letting go), open to 20 mm in 0.5 s. :attr:`SPACE` bounds each parameter for the
    search (``baselines.search_blind_scripts``)."""

    push_mm: float = 12.0
    push_s: float = 2.0
    hold_s: float = 0.3
    back_mm: float = 2.0

    SPACE: ClassVar[dict[str, tuple[float, float]]] = {
        "push_mm": (2.0, 30.0), "push_s": (0.5, 6.0), "hold_s": (0.0, 1.5), "back_mm": (0.0, 10.0)}

    def actions(self, rate_hz: float = 30.0) -> np.ndarray:
        """(N, 10) actions [dp (m), rotation_6d, gripper width (m)], one per frame at ``rate_hz``."""
        return stroke_script(self.push_mm / 1000, self.push_s, self.hold_s, self.back_mm / 1000, rate_hz,
                             LanPlugConfig.plug_thickness_m, 0.02)


@register_task
class LanPlugInsertion(TaskBase):
    """The task (see the module docstring). One object serves one episode at a time."""

    name = "lan_plug_insertion"
    max_duration_s = 20.0
    release_width_m = 0.014  # half way from the boot's 8 mm to the demonstrator's 20 mm
    event_name = "click"  # the latch snaps into its recess
    event_signal_label = "axial load [N]"
    limits = {"peak_stop_n": "damage_force_n"}
    blind_family = LanPlugBlindScript
    # The F/T window (s) its policies are trained with: the demonstrator's whole answer to the
    # click, LanPlugExpert.answer_latency_s (0.45 s), in view at every decision of it.
    ft_window_s = 0.5

    def __init__(self, config: LanPlugConfig = LanPlugConfig()):
        self.config = config

    # --- scene ---
    def build(self, spec: mujoco.MjSpec) -> None:
        c = self.config
        solref, solimp = c.contact_solref, HARD_SOLIMP
        grey, dark, clear, blue = [0.75, 0.76, 0.78, 1], [0.3, 0.3, 0.32, 1], [0.85, 0.86, 0.8, 1], [0.2, 0.4, 0.75, 1]
        # The jack: a mocap body at the fixture's top, so each episode can move it without
        # recompiling; it stands on a riser that reaches into the table at every height.
        jack = spec.worldbody.add_body(name="jack", mocap=True, pos=[*c.nominal_xy_m, 0.0])
        half_x = (c.plug_thickness_m + c.clearance_m) / 2
        half_y = (c.plug_width_m + c.clearance_m) / 2
        outer_x, outer_y = half_x + c.wall_m, half_y + c.wall_m
        riser = jack.add_geom(name="fixture_riser", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, -0.01],
                              size=[outer_x, outer_y, 0.01], rgba=dark)
        riser.contype = riser.conaffinity = 0
        wall_z = c.floor_m + c.jack_depth_m / 2
        walls = {"x_neg": ([-(half_x + c.wall_m / 2), 0], [c.wall_m / 2, outer_y]),
                 "x_pos": ([half_x + c.wall_m / 2, 0], [c.wall_m / 2, outer_y]),
                 "y_neg": ([0, -(half_y + c.wall_m / 2)], [half_x, c.wall_m / 2]),
                 "y_pos": ([0, half_y + c.wall_m / 2], [half_x, c.wall_m / 2])}
        for name, (xy, half) in walls.items():
            set_contact(jack.add_geom(name=f"jack_wall_{name}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[*xy, wall_z],
                                      size=[*half, c.jack_depth_m / 2], rgba=grey), solref, solimp, c.friction)
        # The floor on its own body: its force sensor reads the load on the stop.
        stop = jack.add_body(name="jack_stop")
        stop.add_site(name="stop_site", pos=[0, 0, c.floor_m], group=4)
        set_contact(stop.add_geom(name="jack_floor", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, c.floor_m / 2],
                                  size=[outer_x, outer_y, c.floor_m / 2], rgba=grey),
                    solref, solimp, c.friction, massless=True)
        spec.add_sensor(name="stop_force", type=mujoco.mjtSensor.mjSENS_FORCE, objtype=mujoco.mjtObj.mjOBJ_SITE,
                        objname="stop_site")

        # The plug: a free body whose origin is its tip's centre, +z toward the boot.
        plug = spec.worldbody.add_body(name="plug")
        plug.add_freejoint(name="plug_free")
        plug.explicitinertial = True
        plug.mass = c.plug_mass_kg
        plug.ipos = [0, 0, c.plug_length_m / 2]
        sx, sy, sz = c.plug_thickness_m, c.plug_width_m, c.plug_length_m
        plug.inertia = [c.plug_mass_kg * (sy ** 2 + sz ** 2) / 12, c.plug_mass_kg * (sx ** 2 + sz ** 2) / 12,
                        c.plug_mass_kg * (sx ** 2 + sy ** 2) / 12]
        body_m = c.jack_depth_m + 0.004  # the clear body; the boot behind it
        set_contact(plug.add_geom(name="plug_body", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, body_m / 2],
                                  size=[sx / 2, sy / 2, body_m / 2], rgba=clear), solref, solimp, c.friction, massless=True)
        set_contact(plug.add_geom(name="plug_boot", type=mujoco.mjtGeom.mjGEOM_BOX,
                                  pos=[0, 0, (body_m + c.plug_length_m) / 2],
                                  size=[sx / 2, sy / 2, (c.plug_length_m - body_m) / 2], rgba=blue),
                    solref, solimp, c.friction, massless=True)
        add_grasp_weld(spec, "plug")
        # The latched tab once the plug is let go (its pose set at release).
        spec.add_equality(name="latch", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                          name1="jack", name2="plug", active=False)

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData, device) -> None:
        super().bind(model, data, device)
        self._plug = self._id(mujoco.mjtObj.mjOBJ_BODY, "plug")
        self._jack_body = self._id(mujoco.mjtObj.mjOBJ_BODY, "jack")
        joint = self._id(mujoco.mjtObj.mjOBJ_JOINT, "plug_free")
        self._plug_qpos = model.jnt_qposadr[joint]
        self._plug_dofs = np.arange(model.jnt_dofadr[joint], model.jnt_dofadr[joint] + 3)  # translation
        self._grasp = self._id(mujoco.mjtObj.mjOBJ_EQUALITY, "grasp")
        self._latch = self._id(mujoco.mjtObj.mjOBJ_EQUALITY, "latch")
        self._jack = model.body_mocapid[self._jack_body]
        self._stop_adr = self._sensor_adr("stop_force") + 2

    def reset(self, seed: int) -> None:
        """Randomize from ``seed`` (:class:`LanPlugEpisode`, the ranges of the config): the jack's
        pose and the fixture's height, the device's yaw (+-15 deg about the plug: the grasp), how
        far the plug starts in the jack, the latch's snap force and the stop's damage force; the
        plug starts grasped, its tip in the jack's mouth."""
        c, m, d = self.config, self.model, self.data
        rng = np.random.default_rng(seed)
        jack_xy, jack_yaw = c.draw_placement(rng)
        device_yaw = jack_yaw + np.deg2rad(rng.uniform(-15, 15))
        snap = rng.uniform(*c.snap_force_range_n)
        self.params = LanPlugEpisode(jack_xy, jack_yaw, rng.uniform(*c.fixture_height_range_m),
                                     rng.uniform(*c.start_engagement_range_m), snap,
                                     snap + rng.uniform(*c.damage_margin_range_n), device_yaw)
        mujoco.mj_resetData(m, d)
        d.mocap_pos[self._jack] = [*jack_xy, self.params.fixture_z_m]
        d.mocap_quat[self._jack] = yaw_quaternion(jack_yaw)
        # The plug's yaw in the hand aligns it with the jack: its world yaw is the tool's plus it.
        self.plug_yaw_in_hand = jack_yaw - device_yaw
        tip_in_tool = self.tcp_in_tool + np.array([0.0, 0.0, c.tcp_above_tip_m])  # the tool axis points to the tip
        self._T_tool_plug = make_transform(DOWN @ rotation_about_axis(Z, self.plug_yaw_in_hand), tip_in_tool)
        set_weld_pose(m, self._grasp, self._T_tool_plug)
        tip = np.array([*jack_xy, self.face_z_m - self.params.engagement_m])
        R = turned(device_yaw)
        self._place(make_transform(R, tip - R @ tip_in_tool))
        d.eq_active[self._grasp] = 1
        d.eq_active[self._latch] = 0
        d.xfrc_applied[self._plug] = 0.0
        m.dof_damping[self._plug_dofs] = 0.0
        self.latched = False
        self.click_time_s: float | None = None
        self._placed = False
        self.damage: str | None = None
        self._stop = LowPass(c.damage_time_constant_s, float(m.opt.timestep))
        mujoco.mj_forward(m, d)

    def _place(self, T_world_ft: np.ndarray) -> None:
        """Device at rest at ``T_world_ft`` holding the plug in this episode's grasp (no physics)."""
        self.device.place(T_world_ft, gripper_width_m=self.config.plug_thickness_m)
        T_plug = T_world_ft @ self._T_tool_plug
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, np.ascontiguousarray(T_plug[:3, :3]).reshape(9))
        self.data.qpos[self._plug_qpos:self._plug_qpos + 7] = [*T_plug[:3, 3], *q]
        mujoco.mj_forward(self.model, self.data)

    def place_plug(self, depth_m: float) -> None:
        """Put the device, holding the plug at the current tool yaw, with the plug's tip
        ``depth_m`` below the jack's face on its axis (kinematic, for rendering)."""
        R = self.device.ft_pose()[:3, :3]
        tip = np.array([*self.params.jack_xy_m, self.face_z_m - depth_m])
        self._place(make_transform(R, tip - R @ self._T_tool_plug[:3, 3]))

    def show_event(self, after: bool) -> None:
        """The plug at the click (its tab about to snap) or 0.3 mm further, on the stop."""
        self.place_plug(self.config.jack_depth_m if after else self.config.click_depth_m)

    # --- state ---
    @property
    def face_z_m(self) -> float:
        """World height of the jack's face this episode."""
        return self.params.fixture_z_m + self.config.housing_height_m

    @property
    def grasped(self) -> bool:
        return bool(self.data.eq_active[self._grasp])

    def depth_m(self) -> float:
        """How far the plug's tip is below the jack's face (m)."""
        return float(self.face_z_m - self.data.xpos[self._plug][2])

    @property
    def peak_stop_n(self) -> float:
        """Highest low-passed load on the stop so far in the episode (N)."""
        return self._stop.peak

    def stroke_window_m(self, stiffness_n_per_m: float = 1500.0) -> tuple[float, float]:
        """(from, to): how far a hand's compliance target must move along the tool axis from the
        episode's start to click the latch, and how far it may before the hand's spring presses
        the stop above the damage force (m; privileged, from the hidden parameters: for
        analysis, never for a policy or the expert). Its width is the stop gap plus the damage
        margin over the stiffness; a fixed stroke fits the episodes whose window holds it."""
        c, p = self.config, self.params
        return (c.click_depth_m - p.engagement_m + p.snap_force_n / stiffness_n_per_m,
                c.jack_depth_m - p.engagement_m + p.damage_force_n / stiffness_n_per_m)

    def after_step(self) -> None:
        """The latch's curve on the plug for the next step, and the stop's load (called after
        every physics step): a sustained load above the damage force damages the jack."""
        c, d = self.config, self.data
        depth = self.depth_m()
        push_out = 0.0
        if not self.latched:
            if depth >= c.click_depth_m:
                self.latched, self.click_time_s = True, float(d.time)
            elif depth > c.ramp_start_m:
                push_out = self.params.snap_force_n * (depth - c.ramp_start_m) / c.ramp_length_m
        elif self.grasped and depth < c.click_depth_m:
            push_out = -c.retention_n_per_m * (c.click_depth_m - depth)
        d.xfrc_applied[self._plug, :3] = push_out * Z
        if self._stop.update(float(d.sensordata[self._stop_adr])) > self.params.damage_force_n and self.damage is None:
            self.damage = "jack damaged"

    def release(self) -> None:
        """Let go of the plug; latched, the tab holds it where it is (the latch weld); unlatched,
        the tab pushes it back along its ramp. (Damped then, as the tab's and the walls' friction
        damp a real plug: the latch's curve is applied explicitly, a step late, and on a free
        10 g plug an undamped 9 N/mm ramp would ring up and throw it past the click.)"""
        self._placed = self.grasped and self.latched
        self.data.eq_active[self._grasp] = 0
        if not self.latched:
            self.model.dof_damping[self._plug_dofs] = self.config.loose_damping_n_s_per_m
        else:
            T_jack = self._body_pose(self._jack_body)
            set_weld_pose(self.model, self._latch, np.linalg.inv(T_jack) @ self.object_pose())
            self.data.eq_active[self._latch] = 1
            self.data.xfrc_applied[self._plug] = 0.0

    def payload_kg(self) -> float:
        return self.config.plug_mass_kg if self.grasped else 0.0

    def object_pose(self) -> np.ndarray:
        return self._body_pose(self._plug)

    def seated(self) -> bool:
        """Latched and in: the tip past the click depth (less 0.2 mm) and intact."""
        return bool(self.latched and self.depth_m() > self.config.click_depth_m - 0.0002 and self.damage is None)

    def success(self) -> bool:
        """Strict success: let go latched (:meth:`seated` when the fingers opened), still seated."""
        return bool(not self.grasped and self._placed and self.seated())

    def lenient_success(self) -> bool:
        """Seated now, held or let go."""
        return self.seated()

    def decided(self) -> bool:
        """The jack was damaged, or the plug let go: strict success is settled either way."""
        return self.damage is not None or not self.grasped

    def event_signal(self, wrench: np.ndarray) -> np.ndarray:
        """(N,) the axial load (N, pushing positive) of (N, 6) compensated wrenches in the ft frame."""
        return -np.asarray(wrench)[..., 2]

    def events(self) -> dict:
        """What decided the episode: damage (or None), when the latch clicked (s, or None), the
        peak low-passed load on the stop (N) beside the episode's damage and snap forces."""
        return {"damage": self.damage, "event_s": self.click_time_s, "peak_stop_n": self.peak_stop_n,
                "damage_force_n": self.params.damage_force_n, "snap_force_n": self.params.snap_force_n}

    def expert(self, seed: int) -> "LanPlugExpert":
        return LanPlugExpert(self, seed)


class LanPlugExpert(UntilItGives):
    """A force-reactive demonstrator for :class:`LanPlugInsertion`: it presses the plug in until it
    feels the click (:class:`~.common.UntilItGives`; its phases here: ``slide`` a light press of
    1-2 N until the plug meets the ramp, ``push`` until the click, ``ease`` toward 0.8-1.5 N,
    ``release``). The jack guides the plug, so its target's x-y is drawn toward the TCP.
    """

    direction = 1.0
    take_up_range_n = (1.0, 2.0)
    ease_range_n = (0.8, 1.5)
    phases = ("slide", "push")
    watch = "met"

    def grip_width_m(self) -> float:
        return self.task.config.plug_thickness_m
