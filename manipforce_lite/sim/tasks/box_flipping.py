"""Box flipping: press on a closed box's lid near its far edge and push, so that the box rolls
up about its far bottom edge, past its balance point, onto its far side; press hard enough that
the pads do not slip on the lid, and not so hard that they dent it.

Non-prehensile: the jaws are closed and their pads (16 x 24 mm together) press on the lid. The
box lies free on a rubber mat; nothing holds its pivot but friction. Pushing the lid toward the
far edge turns the box about that edge once the push's moment beats the weight's; the push
reaches the box only through the pads' friction, so the press must grow with the push: the
pads stick while ``push <= mu_pads * press``. At the start, the moment balance about the pivot,
``push * h = W * d_com + press * lever`` (``h`` the box's height, ``d_com`` the centre of mass's
horizontal distance from the pivot, ``lever`` the pads'), needs

    press >= W d_com / (mu_pads h - lever)        (``needed_press_n``)

Past that point the weight's moment falls with the angle, to nothing at the balance angle
(``atan(d_com / height of the centre of mass)``), and the box falls the rest of the way.

Hidden parameters, drawn per episode from the seed (``BoxFlippingConfig``'s ranges):

=====================  ==============  ====================================================
parameter              range           how the F/T reveals it
=====================  ==============  ====================================================
mass (the contents)    0.07-0.35 kg,   the push the box resists before it tips
                       log-uniform
centre of mass         +-20 mm along   the same push (the weight's lever), and where it
                       the push        falls to nothing (the balance angle, 50-70 deg)
lid's crush force      needed press    not before it is reached: the demonstrator presses
                       x 1.1-1.4       in proportion to the push it feels
                       + 0.8 N
start height           1-9 mm above    where the press starts: the lid meets the pads (an
                       the lid         open-loop press lands 8 mm deeper or shallower)
pose, pads' place      +-2 cm, +-20    not needed (the cameras see the box and the hand)
                       deg; 10-14 mm
                       from the edge
=====================  ==============  ====================================================

So the press that works lies between ``needed_press_n`` (below it the pads slide over the lid
and off its far edge, and the box falls back) and ``crush_n`` (above it, low-passed at 50 ms as
cardboard gives under a sustained press, the lid dents: "lid dented"), and that window moves
over a factor of about 14 between episodes (about 1-13 N). A pushed box could slide on the mat
(friction 0.7) instead of turning; the press, which loads the pivot, keeps it from doing so
(the pivot moves 0.5-1.5 mm before the balance point; more than 8 mm is "box slid"). Pushing
the box's near side instead of pressing on its lid cannot tip it: the box is wider than high,
so the weight's lever beats the mat's friction at any height (``d_com / h`` above the mat's
friction, 0.7), and it slides. A box turned past 115 deg was flung over ("flung over").

Why neither an open-loop script nor the wrist cameras can do it: the best of 128 scripts of the
blind family (``baselines.search_blind_scripts``: press 7.1 mm, turning 33 deg/s to 97 deg)
flipped 8 of the 16 development seeds it was picked on and 6 of 60 fresh ones (60000-60059), and
the cameras see the box and the pads, not how hard they press or how heavy the box is. The
force signature is slow: the push and the press rise together over a second or two and fall as
the box turns; within 0.25 s of the tip there is nothing above 5 Hz but the sensor's noise
(notebook 03). It is the control case of the F/T-rate study (the paper's Fig. 7: "dominated by
slower quasi-static forces, was less sensitive to high-frequency loss").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from ...geometry import make_transform, rotation_about_axis, rotation_about_unit_axis
from ...hardware import load_hardware
from ..device import FINGERTIP_END_M
from . import register_task
from .common import Z, LowPass, PressingHand, TaskBase, TaskConfig, script_phase, turned, yaw_quaternion

__all__ = ["BoxFlippingConfig", "BoxFlippingEpisode", "BoxFlipping", "BoxFlippingExpert", "BoxFlippingBlindScript"]

_G = 9.81


@dataclass(frozen=True)
class BoxFlippingConfig(TaskConfig):
    """Geometry (metres, kilograms), friction, limits and randomization. The box's frame: at its
    centre, x toward the far edge (the pivot, the direction of the push), z up."""

    box_size_m: tuple[float, float, float] = (0.100, 0.090, 0.040)  # x (along the push), y (wider than the jaws open), z
    pads_friction: float = 0.8   # the pads' rubber on the lid's cardboard
    mat_friction: float = 0.7    # the box's bottom on the rubber mat
    start_gap_range_m: tuple[float, float] = (0.001, 0.009)  # the pads above the lid at the start
    mass_range_kg: tuple[float, float] = (0.07, 0.35)  # drawn log-uniform
    com_offset_range_m: tuple[float, float] = (-0.020, 0.020)  # along x: positive toward the pivot
    crush_ratio_range: tuple[float, float] = (1.1, 1.4)   # the lid's crush force over the needed press
    crush_offset_n: float = 0.8
    pads_back_range_m: tuple[float, float] = (0.010, 0.014)  # the pads' centre behind the far edge
    pads_side_range_m: float = 0.010                          # and off the box's middle (y)
    device_yaw_range_deg: float = 5.0  # the hand's heading off the box's
    damage_time_constant_s: float = 0.05
    slide_limit_m: float = 0.008
    tip_deg: float = 0.5  # turned this far, the box has started to tip (as a person sees it)
    flipped_range_deg: tuple[float, float] = (80.0, 100.0)
    flung_deg: float = 115.0

    @property
    def nominal_pads_back_m(self) -> float:
        return float(np.mean(self.pads_back_range_m))

    @property
    def nominal_start_gap_m(self) -> float:
        return float(np.mean(self.start_gap_range_m))


@dataclass
class BoxFlippingEpisode:
    """What :meth:`BoxFlipping.reset` drew for one episode (metres, radians, kg, N)."""

    box_xy_m: np.ndarray
    box_yaw_rad: float
    device_yaw_rad: float
    pads_back_m: float
    pads_side_m: float
    start_gap_m: float
    mass_kg: float
    com_offset_m: float
    needed_press_n: float
    crush_n: float
    balance_rad: float


def _rot_y(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True)
class BoxFlippingBlindScript:
    """One open-loop script of the blind baseline's family, at 30 Hz as TCP-frame deltas with
    the jaws closed: lower the target ``press_mm`` along the tool axis in 0.5 s (the pads start
    1-9 mm above the lid, which a script cannot know), wait 0.3 s, turn it with the hand about
    the box's far bottom edge (where the box's nominal geometry puts it from the start) by
    ``roll_deg`` at ``roll_deg_s``, then draw it back 40 mm along the tool axis in 0.5 s.
    :attr:`SPACE` bounds each parameter for the search
    (``baselines.search_blind_scripts``)."""

    press_mm: float = 6.0
    roll_deg_s: float = 20.0
    roll_deg: float = 80.0

    SPACE: ClassVar[dict[str, tuple[float, float]]] = {
        "press_mm": (3.0, 16.0), "roll_deg_s": (5.0, 40.0), "roll_deg": (30.0, 100.0)}

    def actions(self, rate_hz: float = 30.0) -> np.ndarray:
        """(N, 10) actions [dp (m), rotation_6d, gripper width (m)], one per frame at ``rate_hz``."""
        c = BoxFlippingConfig()

        def phase(duration_s: float, **move) -> np.ndarray:
            return script_phase(duration_s, rate_hz, 0.0, **move)

        # In the TCP frame of a tool pointing down at heading 0: x along the push, z down. The
        # pivot lies ahead of the pads and below them by the box's height.
        press = np.concatenate([phase(0.5, dz_m=self.press_mm / 1000), phase(0.3)])
        pads_below_tcp = FINGERTIP_END_M - load_hardware().transform("ft", "tcp")[2, 3]
        pivot = np.array([c.nominal_pads_back_m, 0.0, pads_below_tcp + c.nominal_start_gap_m + c.box_size_m[2]])
        pivot -= [0.0, 0.0, self.press_mm / 1000]  # from where the press left the target
        n = max(int(round(self.roll_deg / self.roll_deg_s * rate_hz)), 1)
        # Each frame turns the target (the hand with it) about the pivot by the same step, the
        # same transform in the turning target's own frame. Tool frame = world x, -y, -z: the
        # box turning its top toward +x is a turn about the tool's y by the opposite sign.
        R = _rot_y(-np.radians(self.roll_deg) / n)
        roll = np.tile(np.concatenate([pivot - R @ pivot, R[:, 0], R[:, 1], [0.0]]), (n, 1))
        lift = phase(0.5, dz_m=-0.04)
        return np.concatenate([press, roll, lift])


@register_task
class BoxFlipping(TaskBase):
    """The task (see the module docstring). One object serves one episode at a time."""

    name = "box_flipping"
    max_duration_s = 15.0
    release_width_m = 0.08  # nothing is grasped: the jaws stay closed
    event_name = "tip"  # the box starts to turn about its far edge
    event_signal_label = "push along the lid [N]"
    limits = {"peak_lid_load_n": "crush_n"}
    blind_family = BoxFlippingBlindScript
    ft_window_s = None  # the push and press change over seconds: the paper's window holds them

    def __init__(self, config: BoxFlippingConfig = BoxFlippingConfig()):
        self.config = config

    # --- scene ---
    def build(self, spec: mujoco.MjSpec) -> None:
        c = self.config
        d, w, h = c.box_size_m
        # A pivot held by friction: elliptic friction cones (pyramidal ones creep under a
        # sustained tangential load) and a high impedance ratio (friction as stiff as the normal).
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.impratio = 10.0
        mat = spec.worldbody.add_geom(name="mat", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0.02, -0.0015],
                                      size=[0.16, 0.16, 0.0015], rgba=[0.15, 0.15, 0.17, 1])
        mat.contype = mat.conaffinity = 0  # the table's plane carries the box; the mat is its look
        box = spec.worldbody.add_body(name="box", pos=[0, 0, h / 2])
        box.add_freejoint(name="box_free")
        geom = box.add_geom(name="box", type=mujoco.mjtGeom.mjGEOM_BOX, size=[d / 2, w / 2, h / 2],
                            rgba=[0.72, 0.56, 0.36, 1])
        geom.mass = 0.0  # the body's inertial (per episode) carries the mass
        box.mass, box.ipos = 0.2, [0.001, 0, 0]  # off the frame, so mj_setConst may move it per episode
        box.inertia = [1e-4, 1e-4, 1e-4]
        box.explicitinertial = True
        # The tape across the lid (the cameras see which way the box lies) and the sensing
        # patch: a touch sensor sums the normal loads on the lid.
        tape = box.add_geom(name="box_tape", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, h / 2],
                            size=[d / 2, 0.012, 0.0005], rgba=[0.85, 0.82, 0.7, 1])
        tape.contype = tape.conaffinity = 0
        tape.mass = 0.0
        # 1 mm inside the lid's edges: the box standing on a side touches the mat along an edge.
        box.add_site(name="lid", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, h / 2],
                     size=[d / 2 - 0.001, w / 2 - 0.001, 0.003], rgba=[0, 0, 0, 0])
        spec.add_sensor(name="lid_touch", type=mujoco.mjtSensor.mjSENS_TOUCH, objtype=mujoco.mjtObj.mjOBJ_SITE,
                        objname="lid")
        # Friction per pair (the box's own geom friction would be combined with each partner's).
        spec.add_exclude(bodyname1="world", bodyname2="box")
        spec.add_pair(name="mat_box", geomname1="table", geomname2="box", condim=3,
                      friction=[c.mat_friction, c.mat_friction, 0.005, 0.0001, 0.0001])
        for side in ("left", "right"):
            spec.add_exclude(bodyname1=f"device/jaw_{side}", bodyname2="box")
            spec.add_pair(name=f"pads_{side}", geomname1=f"device/jaw_{side}_finger", geomname2="box", condim=3,
                          friction=[c.pads_friction, c.pads_friction, 0.005, 0.0001, 0.0001])

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData, device) -> None:
        super().bind(model, data, device)
        self._box = self._id(mujoco.mjtObj.mjOBJ_BODY, "box")
        joint = self._id(mujoco.mjtObj.mjOBJ_JOINT, "box_free")
        self._box_qpos, self._box_dof = model.jnt_qposadr[joint], model.jnt_dofadr[joint]
        self._lid_adr = self._sensor_adr("lid_touch")
        c = self.config
        self._half_d_h = (c.box_size_m[0] / 2, c.box_size_m[2] / 2)
        self._tip_rad, self._flung_rad = math.radians(c.tip_deg), math.radians(c.flung_deg)

    def reset(self, seed: int) -> None:
        """Randomize from ``seed`` (:class:`BoxFlippingEpisode`, the config's ranges): the box's
        pose, its mass and centre of mass, the lid's crush force, where the pads start over the
        lid and the hand's heading; the box lies flat, the pads 3 mm above its lid."""
        c, m, d = self.config, self.model, self.data
        rng = np.random.default_rng(seed)
        depth, width, height = c.box_size_m
        box_xy, box_yaw = c.draw_placement(rng)
        device_yaw = box_yaw + np.deg2rad(rng.uniform(-c.device_yaw_range_deg, c.device_yaw_range_deg))
        pads_back, pads_side = rng.uniform(*c.pads_back_range_m), rng.uniform(-c.pads_side_range_m, c.pads_side_range_m)
        mass = float(np.exp(rng.uniform(*np.log(c.mass_range_kg))))  # log-uniform: as many light boxes as heavy ones
        com = rng.uniform(*c.com_offset_range_m)
        d_com = depth / 2 - com
        needed = mass * _G * d_com / (c.pads_friction * height - pads_back)
        crush = needed * rng.uniform(*c.crush_ratio_range) + c.crush_offset_n
        gap = rng.uniform(*c.start_gap_range_m)
        self.params = BoxFlippingEpisode(box_xy, box_yaw, device_yaw, pads_back, pads_side, gap, mass, com, needed,
                                         crush, float(np.arctan2(d_com, height / 2)))
        mujoco.mj_resetData(m, d)
        m.body_mass[self._box] = mass
        m.body_ipos[self._box] = [com, 0.0, 0.0]
        m.body_inertia[self._box] = mass / 12 * np.array([width**2 + height**2, depth**2 + height**2, depth**2 + width**2])
        mujoco.mj_setConst(m, d)  # the constraint solver's mass estimates follow the new mass
        d.qpos[self._box_qpos:self._box_qpos + 3] = [*box_xy, height / 2]
        d.qpos[self._box_qpos + 3:self._box_qpos + 7] = yaw_quaternion(box_yaw)
        mujoco.mj_forward(m, d)
        self._x0 = self._box_R()[:, 0].copy()  # the push's direction, horizontal
        self._x0_xy = self._x0[:2].tolist()
        self._pivot0 = self.pivot_m()
        self._place_pads(gap, turned(device_yaw))
        self.tip_time_s: float | None = None
        self.damage: str | None = None
        self.past_balance = False
        self.max_angle_rad = 0.0
        self.pivot_slide_m = 0.0
        self._lid_load = LowPass(c.damage_time_constant_s, float(m.opt.timestep))

    # --- state ---
    def _box_R(self) -> np.ndarray:
        return self.data.xmat[self._box].reshape(3, 3)

    def _box_point(self, p_box: np.ndarray) -> np.ndarray:
        """A point given in the box's frame (its centre, not its centre of mass), in the world."""
        return self.data.xpos[self._box] + self._box_R() @ np.asarray(p_box, dtype=float)

    def pivot_m(self) -> np.ndarray:
        """(3,) the middle of the box's far bottom edge, in the world (m)."""
        depth, _, height = self.config.box_size_m
        return self._box_point([depth / 2, 0.0, -height / 2])

    def angle_rad(self) -> float:
        """How far the box has turned up about its far edge (rad; 90 deg: on its far side)."""
        z_box = self._box_R()[:, 2]
        return float(np.arctan2(z_box @ self._x0, z_box @ Z))

    def lid_load_n(self) -> float:
        """The normal load on the lid now (N): the pads' press."""
        return float(self.data.sensordata[self._lid_adr])

    @property
    def peak_lid_load_n(self) -> float:
        """Highest low-passed load on the lid so far in the episode (N)."""
        return self._lid_load.peak

    def after_step(self) -> None:
        """Watch the box after every physics step: a sustained press above the crush force
        dents the lid; a pivot that slides before the balance point; a box flung past its side.
        (Plain floats: this runs a thousand times per simulated second.)"""
        c, p = self.config, self.params
        R = self.data.xmat[self._box].tolist()  # row-major: the box's z axis is R[2], R[5], R[8]
        x0 = self._x0_xy
        angle = math.atan2(R[2] * x0[0] + R[5] * x0[1], R[8])
        if angle > self.max_angle_rad:
            self.max_angle_rad = angle
        if self.tip_time_s is None and angle > self._tip_rad:
            self.tip_time_s = float(self.data.time)
        if angle > p.balance_rad:
            self.past_balance = True
        if not self.past_balance:
            # The far bottom edge's middle: centre + (d/2) x_box - (h/2) z_box, horizontally.
            x, y = self.data.xpos[self._box, :2].tolist()
            half_d, half_h = self._half_d_h
            dx = x + half_d * R[0] - half_h * R[2] - self._pivot0[0]
            dy = y + half_d * R[3] - half_h * R[5] - self._pivot0[1]
            self.pivot_slide_m = max(self.pivot_slide_m, math.hypot(dx, dy))
        load = self._lid_load.update(float(self.data.sensordata[self._lid_adr]))
        if self.damage is None:
            if load > p.crush_n:
                self.damage = "lid dented"
            elif self.pivot_slide_m > c.slide_limit_m:
                self.damage = "box slid"
            elif angle > self._flung_rad:
                self.damage = "flung over"

    def flipped(self) -> bool:
        """On its far side (within the config's angles), the lid intact."""
        lo, hi = np.radians(self.config.flipped_range_deg)
        return bool(lo <= self.angle_rad() <= hi and self.damage in (None, "box slid"))

    def success(self) -> bool:
        """Strict success: flipped, not slid, come to rest, the pads off it."""
        speed = np.linalg.norm(self.data.qvel[self._box_dof:self._box_dof + 6])
        return bool(self.flipped() and self.damage is None and speed < 0.05 and self.lid_load_n() < 0.05)

    def lenient_success(self) -> bool:
        """On its far side with the lid intact, however it got there (slid, still pressed)."""
        return self.flipped()

    def decided(self) -> bool:
        """The lid dented, the box slid or was flung over: strict success is out of reach."""
        return self.damage is not None

    def event_signal(self, wrench: np.ndarray) -> np.ndarray:
        """(N,) the push along the lid (N) of (N, 6) compensated wrenches in the ft frame (the
        tool's x is the push's direction within the hand's 5 deg; the lid pushes back)."""
        return -np.asarray(wrench)[..., 0]

    def events(self) -> dict:
        """What decided the episode: damage (or None), when the box tipped (s, or None), the
        peak low-passed load on the lid beside its crush force and the press the pads need,
        the highest angle reached (deg) and how far the pivot slid before the balance point (mm)."""
        p = self.params
        return {"damage": self.damage, "event_s": self.tip_time_s, "peak_lid_load_n": self.peak_lid_load_n,
                "crush_n": p.crush_n, "needed_press_n": p.needed_press_n,
                "max_angle_deg": float(np.degrees(self.max_angle_rad)), "pivot_slide_mm": 1000 * self.pivot_slide_m}

    def set_angle(self, angle_rad: float) -> None:
        """Put the box turned ``angle_rad`` about its starting pivot, the pads on its lid where
        the episode put them (kinematic, for rendering)."""
        c, p = self.config, self.params
        depth, _, height = c.box_size_m
        axis = np.cross(Z, self._x0)  # turning the top toward x0
        R = rotation_about_axis(axis, angle_rad) @ rotation_about_axis(Z, p.box_yaw_rad)
        centre = self._pivot0 + R @ np.array([-depth / 2, 0.0, height / 2])
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, R.reshape(9))
        self.data.qpos[self._box_qpos:self._box_qpos + 3] = centre
        self.data.qpos[self._box_qpos + 3:self._box_qpos + 7] = q
        mujoco.mj_forward(self.model, self.data)
        self._place_pads(0.0, rotation_about_axis(axis, angle_rad) @ turned(p.device_yaw_rad))

    def _place_pads(self, gap_m: float, R_world_tool: np.ndarray) -> None:
        """The device at rest, its closed pads ``gap_m`` above the lid where the episode puts them
        (no physics)."""
        depth, _, height = self.config.box_size_m
        pads = self._box_point([depth / 2 - self.params.pads_back_m, self.params.pads_side_m, height / 2 + gap_m])
        self.device.place(make_transform(R_world_tool, pads - R_world_tool @ [0.0, 0.0, FINGERTIP_END_M]),
                          gripper_width_m=0.0)
        mujoco.mj_forward(self.model, self.data)

    def show_event(self, after: bool) -> None:
        """The box flat under the pads (about to tip), or just tipped (``tip_deg``)."""
        self.set_angle(np.radians(self.config.tip_deg) if after else 0.0)

    def payload_kg(self) -> float:
        return 0.0

    def object_pose(self) -> np.ndarray:
        return make_transform(self._box_R().copy(), self._box_point([0.0, 0.0, 0.0]))

    def expert(self, seed: int) -> "BoxFlippingExpert":
        return BoxFlippingExpert(self, seed)


class BoxFlippingExpert(PressingHand):
    """A force-reactive demonstrator for :class:`BoxFlipping`.

    It regulates two forces on the lid, in the lid's frame (the lid's normal, and the push along
    it toward the far edge), by integral force control through the device's compliance: the
    target moves along each direction while the force felt there is below what it means to
    apply, and back while it is above. The press follows the push it feels, as a hand's grip
    follows its load: ``press = max(touch, push / ratio + 0.15 N)`` with ``ratio`` 0.68-0.74,
    below the pads' friction (0.8), so the pads never slip and press little more than they need.

    touch    lowers the pads at 8-12 mm/s until they touch the lid, then presses until it
             feels 0.15-0.25 N for 0.1 s;
    push     pushes along the lid, the push it means rising at 2.5-4 N/s while the press keeps
             ahead of it, until the box starts to turn (it sees the lid tilt 0.5 deg);
    roll     turns its target, the hand with it (the pads stay flat on the lid), about the
             box's far bottom edge, speeding up over 0.3 s to 15-25 deg/s, the press still
             following the push, until it feels the push reverse for 30 ms past 30 deg (the box
             is past its balance point and falls on its own) or sees the box turned 80 deg, past
             every balance angle (a heavy box can land before the push reverses; turning on would
             press the hand into the box lying on its side, hundreds of newtons);
    let_go   eases the press to 0.2-0.4 N for 0.2-0.3 s, still turning with the box;
    lift     moves the hand 30 mm off the lid and 20 mm up in 0.5 s and waits 0.8 s: the
             demonstration ends there.
    give_up  pushed 20 N without the box turning (does not happen with the task's ranges).

    What it reads besides the felt wrench: its own hand's pose, and the box's pose and its far
    bottom edge as a person sees them (ground truth: the tilt gives the lid's frame). It never
    reads the box's mass, centre of mass or crush force. Variation between demonstrations comes
    from the seed: the forces, the ratio, the ramp, the turning speed and the easing.
    """

    give_up_n = 20.0
    let_go_deg = 80.0
    press_lead_n = 0.15
    press_time_constant_s = 0.08  # the press must keep up with the push

    def __init__(self, task: BoxFlipping, seed: int):
        self.task = task
        rng = np.random.default_rng(seed + 10_000)
        self.touch_n = rng.uniform(0.15, 0.25)
        self.approach_m_per_s = rng.uniform(0.008, 0.012)
        self.ramp_n_per_s = rng.uniform(2.5, 4.0)
        self.ratio = rng.uniform(0.68, 0.74)
        self.roll_rad_s = np.radians(rng.uniform(15.0, 25.0))
        self.ease_n = rng.uniform(0.2, 0.4)
        self.let_go_s = rng.uniform(0.2, 0.3)
        self._start("touch", ("touching", "reversed"))
        self._push_n = 0.0

    def _lid_forces(self, felt_wrench: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
        """(press, push, lid normal, push direction): the hand's force on the lid (N) in the
        lid's frame, from the felt wrench (ft frame; the lid pushes back on the sensor)."""
        R_box = self.task._box_R()
        normal, along = R_box[:, 2], R_box[:, 0]
        applied = -(self.task.device.ft_pose()[:3, :3] @ felt_wrench[:3])
        return float(-applied @ normal), float(applied @ along), normal, along

    def _regulated(self, press_error_n: float, push_error_n: float, normal: np.ndarray, along: np.ndarray) -> None:
        gain = 1.0 / (self.stiffness_n_per_m * self.press_time_constant_s * self.control_hz)
        self._target[:3, 3] += gain * (-press_error_n * normal + push_error_n * along)
        # Never more than twice the press into the lid ahead of the hand (a hand would not).
        lead = self._target[:3, 3] - self._tcp()[:3, 3]
        depth = -lead @ normal
        limit = 2 * max(self.touch_n, self._push_n / self.ratio) / self.stiffness_n_per_m
        if depth > limit:
            self._target[:3, 3] += (depth - limit) * normal

    def _sense(self, felt_wrench: np.ndarray) -> None:
        self._press, self._push, self._normal, self._along = self._lid_forces(felt_wrench)
        # A little ahead of the push it feels, so the press keeps ahead as the push grows.
        self._wanted_press = max(self.touch_n, max(self._push, 0.0) / self.ratio + self.press_lead_n)

    def _width(self, phase: str) -> float:
        return 0.0

    def _touch(self, t: float, elapsed: float) -> None:
        if self._press < 0.05:  # nothing felt yet: lower the hand at its approach speed
            self._target[:3, 3] -= self.approach_m_per_s / self.control_hz * self._normal
        else:
            self._regulated(self.touch_n - self._press, 0.0, self._normal, self._along)
        if self._held("touching", self._press > 0.8 * self.touch_n, t, 0.1):
            self._enter("push", t)

    def _push_along(self, t: float, elapsed: float) -> None:
        task = self.task
        # The push grows only while the press keeps ahead of it (a hand presses first).
        if self._push <= (self.ratio + 0.05) * self._press:
            self._push_n += self.ramp_n_per_s / self.control_hz
        self._regulated(self._wanted_press - self._press, self._push_n - self._push, self._normal, self._along)
        if task.angle_rad() > np.radians(task.config.tip_deg):
            self._enter("roll", t)
            self._roll_t = t
        elif self._push_n > self.give_up_n:
            self._enter("give_up", t)

    def _turn_with_box(self, t: float, easing: bool) -> None:
        """The press regulated (eased while letting go), the hand turned with the box about its far
        bottom edge (the pads stay flat on the lid, their lever the same), speeding up over 0.3 s
        from the start of the roll (no jerk on the box)."""
        task = self.task
        self._regulated((self.ease_n if easing else self._wanted_press) - self._press, 0.0, self._normal, self._along)
        axis = task._box_R()[:, 1]  # the pivot edge: z x x, turning the top toward the far edge
        pivot = task.pivot_m()
        rate = self.roll_rad_s * (1.0 if easing else min((t - self._roll_t) / 0.3, 1.0))
        turn = rotation_about_unit_axis(axis, rate / self.control_hz)
        self._target[:3, 3] = pivot + turn @ (self._target[:3, 3] - pivot)
        self._target[:3, :3] = turn @ self._target[:3, :3]

    def _roll(self, t: float, elapsed: float) -> None:
        self._turn_with_box(t, easing=False)
        angle = self.task.angle_rad()
        if angle > np.radians(self.let_go_deg) or self._held("reversed", angle > np.radians(30.0) and self._push < 0.0,
                                                            t, 0.03):
            self._enter("let_go", t)

    def _let_go(self, t: float, elapsed: float) -> None:
        self._turn_with_box(t, easing=True)
        if elapsed > self.let_go_s:
            self._lift_from, self._lift_dir = self._target[:3, 3].copy(), 0.03 * self._normal + 0.02 * Z
            self._enter("lift", t)

    def _lift(self, t: float, elapsed: float) -> None:
        self._target[:3, 3] = self._lift_from + min(elapsed / 0.5, 1.0) * self._lift_dir
        if elapsed > 1.3:
            self.done = True

    PHASES = {"touch": _touch, "push": _push_along, "roll": _roll, "let_go": _let_go, "lift": _lift,
              "give_up": PressingHand._give_up}
