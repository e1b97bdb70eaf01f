"""Open lid: pull a box's lid by its small ring handle until its catch lets go, then stop
pulling before the handle tears against the lid's stay, and let go with the lid open.

The lid is a plate on a hinge along the back of the box; a ring handle stands on its front
edge and the gripper holds it. The catch at the front holds the lid shut: pulled, it gives
along its hook's ramp (0.6 mm of the lid's front edge) with a force rising to the catch's
release force, then lets go (the pop). Past the hook the lid is free on its hinge, whose
friction keeps whatever angle it is left at; its first stop is the stay, 0.2 mm further. (The
kit stops at that first stage, as a car bonnet rests on its safety catch: the catch is what
the task tests; lifting the lid wide, a visual move, is left out, as the plug task leaves out
finding the jack.) An episode starts with the lid shut and the ring in hand, lying on the lid:
the ring rides up its slack before it pulls on the lid at all.

The catch is modelled by its force-displacement curve, as snap-fits are designed: a closing
moment on the hinge rising linearly over the ramp to the release force times the lid's length,
zero once the hook is past (the lid pushed shut again re-latches). The ring is a body on a
slide joint along the lid's normal (its slack, the joint's range) and pivots on its pin; a
sensor reads the pull its end stop carries into the lid. The stay is the hinge's upper limit.

Hidden parameters, drawn per episode from the seed (``OpenLidConfig``'s ranges):

=====================  ==============  ====================================================
parameter              range           how the F/T reveals it
=====================  ==============  ====================================================
ring slack             0.5-10 mm       nothing pulls until the ring meets its stop (a ring
                                       folded flat rides up first): the pull rises from zero
catch release force    2-12 N          the pop: the load the hand pulled with meets nothing
                                       for 0.2 mm; the hand springs back and the lid hits
                                       its stay: a dip of the pull, 2-6 N for 5-15 ms, a
                                       spike, then the load of the stay (in the tests)
hinge friction         0.03-0.12 N m   a steady part of the pull, 0.4-1.7 N at the ring
handle tear force      pull at the     not before it is reached: the demonstrator stops
                       pop + 1.5-3 N   pulling once it has felt the pop (50-300 ms later,
                                       pulling on meanwhile at 2.5-4 N/s)
fixture height, pose   0-8 mm, +-2 cm, not needed
                       +-20 deg
=====================  ==============  ====================================================

Consequences, checked after every physics step (:meth:`OpenLid.after_step`): a pull on the ring
above its tear force, low-passed at 20 ms as a part fails under a sustained load and not a 1 ms
spike, tears the handle off ("handle torn") and fails the trial. A lid let go before the pop is
still latched and fails too.

Why no open-loop script covers them: to pop the catch the hand's target must rise slack +
ramp + (release force + friction) / stiffness, 3.6-20 mm over the hidden ranges, and it must
stop within (0.2 mm + margin / stiffness), 1.2-2.2 mm, past that: the best fixed stroke fits 18 %
of the episodes (development seeds 50000-50399). The wrist cameras see the
lid shut before and after the pop (its front 0.6-0.8 mm up), and not how hard the hand pulls.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from ...geometry import make_transform, rotation_about_axis
from . import register_task
from .common import (DOWN, Z, LowPass, TaskBase, TaskConfig, UntilItGives, add_grasp_weld, set_weld_pose,
                     stroke_script, turned, yaw_quaternion)

__all__ = ["OpenLidConfig", "OpenLidEpisode", "OpenLid", "OpenLidExpert", "OpenLidBlindScript"]

_G = 9.81


@dataclass(frozen=True)
class OpenLidConfig(TaskConfig):
    """Geometry (metres, kilograms), the catch's curve, limits and randomization of the task.
    The box's frame: x from the hinge toward the front (the ring), z up; its top stands
    ``fixture_height_range_m`` above the table. The ring's section: ``ring_thickness_m``
    between the jaws (tool x), ``ring_width_m`` along tool y."""

    box_size_m: tuple[float, float, float] = (0.075, 0.090, 0.030)  # x (hinge to front), y, height
    lid_thickness_m: float = 0.003
    lid_mass_kg: float = 0.040
    ring_from_front_m: float = 0.006      # the ring's centre behind the lid's front edge
    ring_thickness_m: float = 0.006
    ring_width_m: float = 0.018
    ring_height_m: float = 0.010
    ring_mass_kg: float = 0.002
    grip_depth_m: float = 0.004           # the fingertips hold the ring's top 4 mm
    ramp_m: float = 0.0006                # the hook's ramp, at the lid's front edge
    stay_gap_m: float = 0.0002            # from the pop to the stay, at the front edge
    hinge_damping_n_m_s: float = 0.002
    fixture_height_range_m: tuple[float, float] = (0.0, 0.008)
    slack_range_m: tuple[float, float] = (0.0005, 0.010)
    release_force_range_n: tuple[float, float] = (2.0, 12.0)
    hinge_friction_range_n_m: tuple[float, float] = (0.03, 0.12)
    tear_margin_range_n: tuple[float, float] = (1.5, 3.0)  # the ring's tear force above the pull at the pop

    @property
    def lever_m(self) -> float:
        """From the hinge to the ring's axis: the lever of the ring's pull on the hinge."""
        return self.box_size_m[0] - self.ring_from_front_m

    @property
    def pop_rad(self) -> float:
        """Hinge angle at which the hook is past its ramp."""
        return self.ramp_m / self.box_size_m[0]

    @property
    def stay_rad(self) -> float:
        return (self.ramp_m + self.stay_gap_m) / self.box_size_m[0]


@dataclass
class OpenLidEpisode:
    """What :meth:`OpenLid.reset` drew for one episode (metres, radians, N, N m)."""

    box_xy_m: np.ndarray
    box_yaw_rad: float
    fixture_z_m: float
    slack_m: float
    release_force_n: float
    hinge_friction_n_m: float
    pop_pull_n: float  # the ring's pull that pops the catch: release force, hinge friction, lid weight
    tear_force_n: float
    device_yaw_rad: float


@dataclass(frozen=True)
class OpenLidBlindScript:
    """One open-loop script of the blind baseline's family: at 30 Hz, as TCP-frame deltas with
    the jaws on the ring (6 mm): draw the target ``pull_mm`` up (against the tool axis) in
    ``pull_s``, hold ``hold_s``, move it back down ``back_mm`` in 0.3 s (to ease the pull
    before letting go), open to 20 mm in 0.5 s. :attr:`SPACE` bounds each parameter for the
    search (``baselines.search_blind_scripts``)."""

    pull_mm: float = 8.0
    pull_s: float = 2.0
    hold_s: float = 0.3
    back_mm: float = 2.0

    SPACE: ClassVar[dict[str, tuple[float, float]]] = {
        "pull_mm": (1.0, 25.0), "pull_s": (0.5, 6.0), "hold_s": (0.0, 1.5), "back_mm": (0.0, 10.0)}

    def actions(self, rate_hz: float = 30.0) -> np.ndarray:
        """(N, 10) actions [dp (m), rotation_6d, gripper width (m)], one per frame at ``rate_hz``."""
        return stroke_script(-self.pull_mm / 1000, self.pull_s, self.hold_s, self.back_mm / 1000, rate_hz,
                             OpenLidConfig.ring_thickness_m, 0.02)


@register_task
class OpenLid(TaskBase):
    """The task (see the module docstring). One object serves one episode at a time."""

    name = "open_lid"
    max_duration_s = 20.0
    release_width_m = 0.013  # half way from the ring's 6 mm to the demonstrator's 20 mm
    event_name = "pop"  # the catch lets go of the lid
    event_signal_label = "pull on the ring [N]"
    limits = {"peak_ring_pull_n": "tear_force_n"}
    blind_family = OpenLidBlindScript
    # The F/T window (s) its policies are trained with: the demonstrator's whole answer to the
    # pop, OpenLidExpert.answer_latency_s (0.45 s), in view at every decision of it.
    ft_window_s = 0.5

    def __init__(self, config: OpenLidConfig = OpenLidConfig()):
        self.config = config

    # --- scene ---
    def build(self, spec: mujoco.MjSpec) -> None:
        c = self.config
        depth, width, height = c.box_size_m
        wood, dark, lid_rgba, ring_rgba = [0.72, 0.6, 0.45, 1], [0.3, 0.3, 0.32, 1], [0.8, 0.7, 0.55, 1], [0.2, 0.4, 0.75, 1]
        # The box: a mocap body at the hinge line on the box's top, so each episode can move it
        # without recompiling; it reaches into the table at every fixture height.
        box = spec.worldbody.add_body(name="box", mocap=True, pos=[*c.nominal_xy_m, 0.0])
        body = box.add_geom(name="box_body", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[depth / 2, 0, -(height + 0.008) / 2],
                            size=[depth / 2, width / 2, (height + 0.008) / 2], rgba=wood)
        catch = box.add_geom(name="box_catch", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[depth + 0.002, 0, -0.004],
                             size=[0.002, 0.008, 0.004], rgba=dark)
        for geom in (body, catch):
            geom.contype = geom.conaffinity = 0
        # The lid: a plate on the hinge (positive angles open it); the catch and the stay act on
        # the hinge, so the lid needs no collisions (nor the ring, which the jaws hold).
        lid = box.add_body(name="lid")
        hinge = lid.add_joint(name="hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, -1, 0],
                              range=[0.0, np.degrees(c.stay_rad)],  # the spec's angles are degrees
                              limited=mujoco.mjtLimited.mjLIMITED_TRUE, damping=c.hinge_damping_n_m_s)
        plate = lid.add_geom(name="lid_plate", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[depth / 2, 0, c.lid_thickness_m / 2],
                             size=[depth / 2, width / 2, c.lid_thickness_m / 2], rgba=lid_rgba, mass=c.lid_mass_kg)
        plate.contype = plate.conaffinity = 0
        # The ring: on a slide joint along the lid's normal whose range is its slack; the end
        # stop's force is the ring's pull on the lid.
        ring = lid.add_body(name="ring", pos=[c.lever_m, 0, c.lid_thickness_m])
        slide = ring.add_joint(name="ring_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1], range=[0.0, 0.001],
                               limited=mujoco.mjtLimited.mjLIMITED_TRUE)
        # The ring pivots on its pin, so the lid turns on its hinge without turning the hand (a
        # ring held rigidly, the hand's rotational stiffness took 8 N of the pull at the stay).
        ring.add_joint(name="ring_pivot", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, -1, 0], damping=1e-4)
        # Hard end stops: a limit's stiffness scales with what it moves, and a 2 g ring on MuJoCo's
        # default impedance gave way 15 mm under 1 N (near-hard, as the grasp weld).
        for joint in (hinge, slide):
            joint.solref_limit, joint.solimp_limit = [0.002, 1.0], [0.999, 0.999, 0.001, 0.5, 2.0]
        # Dry friction that holds: at the default impedance the lid crept shut under its weight.
        hinge.solref_friction, hinge.solimp_friction = [0.002, 1.0], [0.999, 0.999, 0.001, 0.5, 2.0]
        ring_geom = ring.add_geom(name="ring", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, c.ring_height_m / 2],
                                  size=[c.ring_thickness_m / 2, c.ring_width_m / 2, c.ring_height_m / 2],
                                  rgba=ring_rgba, mass=c.ring_mass_kg)
        ring_geom.contype = ring_geom.conaffinity = 0
        spec.add_sensor(name="ring_limit", type=mujoco.mjtSensor.mjSENS_JOINTLIMITFRC,
                        objtype=mujoco.mjtObj.mjOBJ_JOINT, objname="ring_slide")
        add_grasp_weld(spec, "ring")

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData, device) -> None:
        super().bind(model, data, device)
        self._box_body = self._id(mujoco.mjtObj.mjOBJ_BODY, "box")
        self._box = model.body_mocapid[self._box_body]
        self._lid = self._id(mujoco.mjtObj.mjOBJ_BODY, "lid")
        self._ring = self._id(mujoco.mjtObj.mjOBJ_BODY, "ring")
        hinge, slide = self._id(mujoco.mjtObj.mjOBJ_JOINT, "hinge"), self._id(mujoco.mjtObj.mjOBJ_JOINT, "ring_slide")
        self._hinge, self._slide = hinge, slide
        self._hinge_qpos, self._hinge_dof = model.jnt_qposadr[hinge], model.jnt_dofadr[hinge]
        self._slide_qpos = model.jnt_qposadr[slide]
        self._ring_limit_adr = self._sensor_adr("ring_limit")
        self._grasp = self._id(mujoco.mjtObj.mjOBJ_EQUALITY, "grasp")

    def reset(self, seed: int) -> None:
        """Randomize from ``seed`` (:class:`OpenLidEpisode`, the config's ranges): the box's pose
        and the fixture's height, the device's yaw (+-15 deg about the ring: the grasp), the
        ring's slack, the catch's release force, the hinge's friction and the ring's tear force;
        the lid starts shut and latched, the ring in hand lying on it."""
        c, m, d = self.config, self.model, self.data
        rng = np.random.default_rng(seed)
        box_xy, box_yaw = c.draw_placement(rng)
        device_yaw = box_yaw + np.deg2rad(rng.uniform(-15, 15))
        fixture_z = rng.uniform(*c.fixture_height_range_m)
        slack, release = rng.uniform(*c.slack_range_m), rng.uniform(*c.release_force_range_n)
        friction = rng.uniform(*c.hinge_friction_range_n_m)
        depth = c.box_size_m[0]
        pop_pull = (release * depth + friction + c.lid_mass_kg * _G * depth / 2) / c.lever_m  # moments at the ring
        self.params = OpenLidEpisode(box_xy, box_yaw, fixture_z, slack, release, friction, pop_pull,
                                      pop_pull + rng.uniform(*c.tear_margin_range_n), device_yaw)
        mujoco.mj_resetData(m, d)
        m.jnt_range[self._slide] = [0.0, slack]
        m.dof_frictionloss[self._hinge_dof] = friction
        # The box's frame origin is the hinge line's middle, at the box's top.
        yaw_R = rotation_about_axis(Z, box_yaw)
        hinge_xy = box_xy - (yaw_R @ [c.lever_m, 0, 0])[:2]  # box_xy is where the ring stands
        d.mocap_pos[self._box] = [*hinge_xy, fixture_z + c.box_size_m[2]]
        d.mocap_quat[self._box] = yaw_quaternion(box_yaw)
        self.ring_yaw_in_hand = box_yaw - device_yaw
        ring_in_tool = self.tcp_in_tool + np.array([0.0, 0.0, c.ring_height_m - c.grip_depth_m])
        # The ring body's frame is at its base, its z up the lid's normal: in the downward tool's
        # frame it points against the tool axis.
        self._T_tool_ring = make_transform(DOWN @ rotation_about_axis(Z, self.ring_yaw_in_hand), ring_in_tool)
        set_weld_pose(m, self._grasp, self._T_tool_ring)
        d.eq_active[self._grasp] = 1
        mujoco.mj_forward(m, d)
        self._place(d.xpos[self._ring].copy())
        self.popped = False
        self.pop_time_s: float | None = None
        self._popped_at_release = False
        self.damage: str | None = None
        self._ring_pull = LowPass(c.damage_time_constant_s, float(m.opt.timestep))

    def _place(self, ring_base: np.ndarray) -> None:
        """Device at rest holding the ring whose base is at ``ring_base`` (world), at this
        episode's grasp (no physics)."""
        R = turned(self.params.device_yaw_rad)
        self.device.place(make_transform(R, ring_base - R @ self._T_tool_ring[:3, 3]),
                          gripper_width_m=self.config.ring_thickness_m)
        mujoco.mj_forward(self.model, self.data)

    def set_lid(self, angle_rad: float, slack_taken_m: float = 0.0) -> None:
        """Put the lid at ``angle_rad`` and the ring ``slack_taken_m`` up its slack, the device
        holding the ring (kinematic, for rendering)."""
        self.data.qpos[self._hinge_qpos] = angle_rad
        self.data.qpos[self._slide_qpos] = slack_taken_m
        mujoco.mj_forward(self.model, self.data)
        self._place(self.data.xpos[self._ring].copy())

    def show_event(self, after: bool) -> None:
        """The lid at the end of the hook's ramp (about to pop), or on its stay."""
        self.set_lid(self.config.stay_rad if after else self.config.pop_rad, self.params.slack_m)

    # --- state ---
    @property
    def grasped(self) -> bool:
        return bool(self.data.eq_active[self._grasp])

    def angle_rad(self) -> float:
        return float(self.data.qpos[self._hinge_qpos])

    def front_lift_m(self) -> float:
        """How far the lid's front edge has risen from shut (m)."""
        return self.angle_rad() * self.config.box_size_m[0]

    def ring_pull_n(self) -> float:
        """The pull the ring's end stop carries into the lid now (N, positive pulling)."""
        return float(max(self.data.sensordata[self._ring_limit_adr], 0.0))

    @property
    def peak_ring_pull_n(self) -> float:
        """Highest low-passed pull on the ring so far in the episode (N)."""
        return self._ring_pull.peak

    def stroke_window_m(self, stiffness_n_per_m: float = 1500.0) -> tuple[float, float]:
        """(from, to): how far a hand's compliance target must rise from the episode's start to
        pop the catch, and how far it may before the hand's spring pulls the ring above its tear
        force (m; privileged, from the hidden parameters: for analysis, never for a policy or the
        expert)."""
        c, p = self.config, self.params
        lever = c.lever_m / c.box_size_m[0]
        return (p.slack_m + c.ramp_m * lever + p.pop_pull_n / stiffness_n_per_m,
                p.slack_m + (c.ramp_m + c.stay_gap_m) * lever + p.tear_force_n / stiffness_n_per_m)

    def after_step(self) -> None:
        """The catch's curve on the hinge for the next step, and the ring's load (called after
        every physics step): a sustained pull above the tear force tears the handle off."""
        c, d = self.config, self.data
        angle = self.angle_rad()
        if not self.popped and angle >= c.pop_rad:
            self.popped, self.pop_time_s = True, float(d.time)
        elif self.popped and angle <= 0.1 * c.pop_rad:
            self.popped = False  # pushed shut: the hook is back behind its catch
        closing = 0.0
        if not self.popped and angle > 0.0:
            closing = self.params.release_force_n * c.box_size_m[0] * min(angle / c.pop_rad, 1.0)
        d.qfrc_applied[self._hinge_dof] = -closing
        if self._ring_pull.update(self.ring_pull_n()) > self.params.tear_force_n and self.damage is None:
            self.damage = "handle torn"

    def release(self) -> None:
        """Let go of the ring: the lid keeps its angle (the hinge's friction), popped or not."""
        self._popped_at_release = self.grasped and self.popped
        self.data.eq_active[self._grasp] = 0

    def payload_kg(self) -> float:
        return self.config.ring_mass_kg if self.grasped else 0.0

    def object_pose(self) -> np.ndarray:
        return self._body_pose(self._lid)

    def open(self) -> bool:
        """The catch let go (the lid past its hook) and the handle intact."""
        return bool(self.popped and self.damage is None)

    def success(self) -> bool:
        """Strict success: let go with the catch open (:meth:`open` when the fingers opened), and
        still open."""
        return bool(not self.grasped and self._popped_at_release and self.open())

    def lenient_success(self) -> bool:
        """Open now, held or let go."""
        return self.open()

    def decided(self) -> bool:
        """The handle tore, or the ring was let go: strict success is settled either way."""
        return self.damage is not None or not self.grasped

    def event_signal(self, wrench: np.ndarray) -> np.ndarray:
        """(N,) the pull on the ring (N) of (N, 6) compensated wrenches in the ft frame."""
        return np.asarray(wrench)[..., 2]

    def events(self) -> dict:
        """What decided the episode: damage (or None), when the catch popped (s, or None), the
        peak low-passed pull on the ring (N) beside its tear force and the pull that pops."""
        return {"damage": self.damage, "event_s": self.pop_time_s, "peak_ring_pull_n": self.peak_ring_pull_n,
                "tear_force_n": self.params.tear_force_n, "pop_pull_n": self.params.pop_pull_n}

    def expert(self, seed: int) -> "OpenLidExpert":
        return OpenLidExpert(self, seed)


class OpenLidExpert(UntilItGives):
    """A force-reactive demonstrator for :class:`OpenLid`: it pulls the ring until it feels the
    catch pop (:class:`~.common.UntilItGives`; its phases here: ``take_up`` a gentle pull of
    0.5-1 N until the ring is tight, ``pull`` until the pop, ``ease`` toward 0.2-0.5 N,
    ``release``). Pulling the ring up loads the sensor along +z.
    """

    direction = -1.0
    take_up_range_n = (0.5, 1.0)
    ease_range_n = (0.2, 0.5)
    phases = ("take_up", "pull")
    watch = "tight"

    def grip_width_m(self) -> float:
        return self.task.config.ring_thickness_m
