"""Gear assembly: turn a gear with a keyed bore onto the key of its shaft and press it home,
without stripping the key or cracking the gear.

The shaft (6 mm radius) stands on a base on a fixture; its key (3 mm wide) is a short shoulder,
4 mm tall, at the shaft's foot. The gear's bore leaves 0.5 mm of total clearance, its keyway
0.5 mm on the key (about 4 deg of play). An episode starts with the gear's bore already on the
shaft's chamfered top (bringing the gear over the shaft, the visual part, is done): the gear
slides down until it stands on the key, is turned counterclockwise (seen from above) until its
keyway meets the key, drops 4 mm onto the base, is pressed home and let go.

Hidden parameters, drawn per episode from the seed (``GearAssemblyConfig``'s ranges):

=====================  ==============  ====================================================
parameter              range           how the F/T reveals it
=====================  ==============  ====================================================
keyway offset          10-60 deg       standing on the key, the load passes through one
                                       side of the gear: a tilting moment of about load x
                                       4 mm; when the keyway meets the key the gear drops:
                                       the axial load collapses; turned further, the key's
                                       reaction is a twisting moment about the tool axis
strip torque           0.8-1.5 Nm      not before it is reached: the demonstrator turns with
                                       a limited effort (0.25-0.45 Nm), below every episode's
                                       strip torque, and stops once the gear has dropped
crack force            12-18 N         the same: the demonstrator regulates its press (2.5-4 N
                                       felt), far below every episode's limit
start engagement       2-6 mm          when the gear lands on the key, the axial load rises
fixture height         0-8 mm          the same (and so an absolute TCP height says nothing
                                       about whether the gear is down)
shaft pose             +-2 cm, +-20 deg  not needed: the shaft centres the bore
=====================  ==============  ====================================================

Consequences, checked after every physics step (:meth:`GearAssembly.after_step`) on the loads
the key and the base carry (force and torque sensors in the fixture, low-passed at 20 ms as a
part fails under a sustained load, not a 1 ms contact spike): a twisting moment on the key
above the strip torque shears the key (it stops colliding: the gear then spins freely), an
axial load above the crack force cracks the gear. Either fails the trial.

Why no open-loop script covers them: once the keyway has met the key, every further degree
winds the compliance up (40 Nm/rad), so a fixed turn succeeds only when the episode's offset
lies within the play plus strip torque / stiffness (about 5-6 deg) below it: about one
episode in ten of a 50 deg range, before the press and the moment of letting go, which a script
must also fix in advance against a 4 mm uncertain start and a load that, pressed hard enough to
seat every episode, cracks some. The cameras see neither the key (under the gear) nor the
fixture's height; they see the drop only as a small change of the shaft's top in the bore
(measured in notebook 03).

Collision geometry: the bore is a ring of boxes (MuJoCo collides convex shapes), the keyway two
wall boxes and a floor; chamfers are convex meshes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import mujoco
import numpy as np

from ...geometry import make_transform, rotation_about_axis
from . import register_task
from .common import (DOWN, HARD_SOLIMP, Z, LowPass, PressingHand, TaskBase, TaskConfig, add_grasp_weld, heading,
                     script_phase, set_contact, set_weld_pose, turned, yaw_quaternion)

__all__ = ["GearAssemblyConfig", "EpisodeParams", "GearAssembly", "GearExpert", "GearBlindScript"]


@dataclass(frozen=True)
class GearAssemblyConfig(TaskConfig):
    """Geometry (metres, kilograms), limits and randomization of the task. Heights are above
    the fixture's top, which stands ``fixture_height_range_m`` above the table."""

    shaft_radius_m: float = 0.006
    clearance_m: float = 0.0005          # total, on the diameter and on the key
    shaft_height_m: float = 0.020        # above the base
    base_radius_m: float = 0.014        # inside the open fingertips, which pass beside it
    base_height_m: float = 0.008
    key_width_m: float = 0.003
    key_protrusion_m: float = 0.0022
    key_height_m: float = 0.004          # above the base: the gear on the key stands this high
    chamfer_m: float = 0.0015            # the shaft's top: catches the bore
    key_chamfer_m: float = 0.0003        # the key's top: small, so the key does not turn the gear
    gear_radius_m: float = 0.020
    gear_thickness_m: float = 0.010
    gear_mass_kg: float = 0.03
    fixture_height_range_m: tuple[float, float] = (0.0, 0.008)
    # Where an episode starts: the gear's bore is on the shaft, its bottom this far below the
    # shaft's top, and its keyway this far clockwise of the key (seen from above). The
    # demonstrator turns one way: which way to turn is not observable, so a two-way search
    # would teach a coin flip.
    start_engagement_range_m: tuple[float, float] = (0.002, 0.006)
    start_keyway_offset_range_deg: tuple[float, float] = (10.0, 60.0)
    strip_torque_range_nm: tuple[float, float] = (0.8, 1.5)
    crack_force_range_n: tuple[float, float] = (12.0, 18.0)
    contact_solref: tuple[float, float] = (0.004, 1.0)
    friction: float = 0.3

    @property
    def shaft_top_z_m(self) -> float:
        return self.base_height_m + self.shaft_height_m

    @property
    def key_top_z_m(self) -> float:
        return self.base_height_m + self.key_height_m

    @property
    def seated_z_m(self) -> float:
        """Gear centre height above the fixture when seated on the base."""
        return self.base_height_m + self.gear_thickness_m / 2


def _frustum_mesh(spec, name: str, r_bottom: float, r_top: float, height: float, n: int = 24):
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = lambda r, z: np.stack([r * np.cos(angles), r * np.sin(angles), np.full(n, z)], axis=1)  # noqa: E731
    mesh = spec.add_mesh(name=name)
    mesh.uservert = np.concatenate([ring(r_bottom, 0.0), ring(r_top, height)]).reshape(-1).tolist()
    return mesh


def _gear_mesh(spec, name: str, bore_m: float, radius_m: float, half_thickness_m: float, slot_half_m: float,
               keyway_depth_m: float, n_teeth: int = 20):
    """A visual gear: outline with ``n_teeth`` teeth, a bore with its keyway, extruded."""
    outer = []
    for k in range(n_teeth * 4):
        angle = 2 * np.pi * k / (n_teeth * 4)
        r = radius_m if (k % 4) in (1, 2) else radius_m - 0.0025
        outer.append((r * np.cos(angle), r * np.sin(angle)))
    inner = []
    n = len(outer)
    for k in range(n):
        angle = 2 * np.pi * k / n
        y = bore_m * np.sin(angle)
        r = keyway_depth_m if abs(y) < slot_half_m and np.cos(angle) > 0 else bore_m
        inner.append((r * np.cos(angle), r * np.sin(angle)))
    verts, faces = [], []
    for z in (-half_thickness_m, half_thickness_m):
        verts += [(x, y, z) for x, y in outer] + [(x, y, z) for x, y in inner]
    bottom_o, bottom_i, top_o, top_i = 0, n, 2 * n, 3 * n
    for k in range(n):
        j = (k + 1) % n
        faces += [(top_o + k, top_o + j, top_i + j), (top_o + k, top_i + j, top_i + k)]          # top ring
        faces += [(bottom_o + k, bottom_i + j, bottom_o + j), (bottom_o + k, bottom_i + k, bottom_i + j)]  # bottom
        faces += [(bottom_o + k, bottom_o + j, top_o + j), (bottom_o + k, top_o + j, top_o + k)]  # outside
        faces += [(bottom_i + k, top_i + j, bottom_i + j), (bottom_i + k, top_i + k, top_i + j)]  # bore
    mesh = spec.add_mesh(name=name)
    mesh.uservert = np.array(verts, dtype=np.float64).reshape(-1).tolist()
    mesh.userface = np.array(faces, dtype=np.int32).reshape(-1).tolist()
    mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
    return mesh


def _wedge_mesh(spec, name: str, width: float, depth: float, height: float):
    """A roof over a (depth along x) x (width along y) rectangle, ridge along x at +height."""
    w, d = width / 2, depth
    verts = [(0, -w, 0), (d, -w, 0), (0, w, 0), (d, w, 0), (0, 0, height), (d, 0, height)]
    mesh = spec.add_mesh(name=name)
    mesh.uservert = np.array(verts, dtype=np.float64).reshape(-1).tolist()
    return mesh


@dataclass
class EpisodeParams:
    """What :meth:`GearAssembly.reset` drew for one episode (metres, radians, N, Nm)."""

    shaft_xy_m: np.ndarray
    shaft_yaw_rad: float
    fixture_z_m: float
    keyway_offset_rad: float
    engagement_m: float
    strip_torque_nm: float
    crack_force_n: float
    device_yaw_rad: float = field(default=0.0)


@dataclass(frozen=True)
class GearBlindScript:
    """One open-loop script of the blind baseline's family: what an operator who can neither see
    nor feel would repeat in every episode. At 30 Hz, as TCP-frame deltas with the gripper on the
    gear's rim (40 mm): slide the target ``slide_mm`` along the tool axis in ``slide_s``; turn it
    ``turn_deg`` counterclockwise seen from above (the demonstrator's way: turned the other way
    the keyway meets the key only after 300 deg) at ``turn_rate_deg_s``; press ``press_mm``
    further in 0.3 s; hold ``hold_s``; open to 80 mm in 0.5 s. :attr:`SPACE` bounds each
    parameter for the search (``baselines.search_blind_scripts``)."""

    slide_mm: float = 16.0
    slide_s: float = 1.5
    turn_deg: float = 40.0
    turn_rate_deg_s: float = 20.0
    press_mm: float = 3.0
    hold_s: float = 0.5

    SPACE: ClassVar[dict[str, tuple[float, float]]] = {
        "slide_mm": (4.0, 24.0), "slide_s": (0.5, 3.0), "turn_deg": (0.0, 90.0), "turn_rate_deg_s": (5.0, 40.0),
        "press_mm": (0.0, 10.0), "hold_s": (0.0, 1.5)}

    def actions(self, rate_hz: float = 30.0) -> np.ndarray:
        """(N, 10) actions [dp (m), rotation_6d, gripper width (m)], one per frame at ``rate_hz``."""
        def phase(duration_s: float, **move) -> np.ndarray:
            return script_phase(duration_s, rate_hz, 2 * 0.020, **move)

        turn_s = self.turn_deg / self.turn_rate_deg_s
        return np.concatenate([phase(self.slide_s, dz_m=self.slide_mm / 1000), phase(turn_s, yaw_rad=np.deg2rad(self.turn_deg)),
                               phase(0.3, dz_m=self.press_mm / 1000), phase(self.hold_s), phase(0.5, width_m=0.08)])


@register_task
class GearAssembly(TaskBase):
    """The task (see the module docstring). One object serves one episode at a time."""

    name = "gear_assembly"
    max_duration_s = 20.0
    release_width_m = 0.055  # half way from the rim's 40 mm to the demonstrator's 70 mm
    event_name = "drop"  # the keyway meets the key and the gear falls onto the base
    event_signal_label = "axial load [N]"
    limits = {"peak_twist_nm": "strip_torque_nm", "peak_axial_n": "crack_force_n"}
    blind_family = GearBlindScript  # the open-loop scripts of the blind baseline
    # The F/T window of its policies: None, the paper's (the frames' span, 1/30 s). Its cue, the
    # drop, lasts about 0.15 s and leaves the gear lower; a 0.27 s window did no better.
    ft_window_s = None

    def __init__(self, config: GearAssemblyConfig = GearAssemblyConfig()):
        self.config = config

    # --- scene ---
    def build(self, spec: mujoco.MjSpec) -> None:
        c = self.config

        def collide(geom, hidden: bool = False, massless: bool = False):
            return set_contact(geom, c.contact_solref, HARD_SOLIMP, c.friction, hidden=hidden, massless=massless)

        _add_fixture(spec, c, collide)
        _add_gear(spec, c, collide)

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData, device) -> None:
        super().bind(model, data, device)
        self._gear = self._id(mujoco.mjtObj.mjOBJ_BODY, "gear")
        self._gear_qpos = model.jnt_qposadr[self._id(mujoco.mjtObj.mjOBJ_JOINT, "gear_free")]
        self._grasp = self._id(mujoco.mjtObj.mjOBJ_EQUALITY, "grasp")
        self._shaft = model.body_mocapid[self._id(mujoco.mjtObj.mjOBJ_BODY, "shaft")]
        self._key_geoms = [self._id(mujoco.mjtObj.mjOBJ_GEOM, name) for name in ("key", "key_tip")]
        self._key_contype = model.geom_contype[self._key_geoms].copy()
        self._key_conaffinity = model.geom_conaffinity[self._key_geoms].copy()
        # Axial loads (z of the seat's and the key's support force) and the key's twist (z torque).
        self._axial_adr = [self._sensor_adr("seat_force") + 2, self._sensor_adr("key_force") + 2]
        self._twist_adr = self._sensor_adr("key_torque") + 2

    def reset(self, seed: int) -> None:
        """Randomize from ``seed`` (:class:`EpisodeParams`, the ranges of the config): the shaft's
        pose and the fixture's height, the device's yaw (+-15 deg), how far the gear starts on
        the shaft, how far its keyway is from the key, and the key's and the gear's strength; the
        gear starts grasped, its bore concentric with the shaft."""
        c, m, d = self.config, self.model, self.data
        rng = np.random.default_rng(seed)
        shaft_xy, shaft_yaw = c.draw_placement(rng)
        device_yaw = shaft_yaw + np.deg2rad(rng.uniform(-15, 15))
        offset = np.deg2rad(rng.uniform(*c.start_keyway_offset_range_deg))
        engagement = rng.uniform(*c.start_engagement_range_m)
        self.params = EpisodeParams(shaft_xy, shaft_yaw, rng.uniform(*c.fixture_height_range_m), offset, engagement,
                                    rng.uniform(*c.strip_torque_range_nm), rng.uniform(*c.crack_force_range_n),
                                    device_yaw)
        # The gear's world yaw is the tool's plus the yaw in the hand (both about the tool axis).
        self.gear_yaw_in_hand = (shaft_yaw - offset) - device_yaw
        mujoco.mj_resetData(m, d)
        m.geom_contype[self._key_geoms] = self._key_contype
        m.geom_conaffinity[self._key_geoms] = self._key_conaffinity
        d.mocap_pos[self._shaft] = [*shaft_xy, self.params.fixture_z_m]
        d.mocap_quat[self._shaft] = yaw_quaternion(shaft_yaw)
        R_tool_gear = DOWN @ rotation_about_axis(Z, self.gear_yaw_in_hand)
        set_weld_pose(m, self._grasp, make_transform(R_tool_gear, self.tcp_in_tool))
        gear_z = self.params.fixture_z_m + c.shaft_top_z_m + c.gear_thickness_m / 2 - engagement
        R = turned(device_yaw)
        start = make_transform(R, np.array([*shaft_xy, gear_z]) - R @ self.tcp_in_tool)
        self._T_tool_gear = make_transform(R_tool_gear, self.tcp_in_tool)
        self._place(start)
        # Fallen past half of the key's height: the keyway has met the key (the drop).
        self._dropped_below_z = self.params.fixture_z_m + c.key_top_z_m + c.gear_thickness_m / 2 - c.key_height_m / 2
        d.eq_active[self._grasp] = 1
        self._placed = False
        self.damage: str | None = None
        dt = float(m.opt.timestep)
        self._twist = LowPass(c.damage_time_constant_s, dt)
        self._axial = LowPass(c.damage_time_constant_s, dt)
        self.drop_time_s: float | None = None
        mujoco.mj_forward(m, d)

    def _place(self, T_world_ft: np.ndarray) -> None:
        """Device at rest at ``T_world_ft`` holding the gear in this episode's grasp (no physics)."""
        # Jaws straight to the rim (not closing through the gear from zero).
        self.device.place(T_world_ft, gripper_width_m=2 * self.config.gear_radius_m)
        T_gear = T_world_ft @ self._T_tool_gear
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, np.ascontiguousarray(T_gear[:3, :3]).reshape(9))
        self.data.qpos[self._gear_qpos:self._gear_qpos + 7] = [*T_gear[:3, 3], *q]
        mujoco.mj_forward(self.model, self.data)

    def place_gear(self, height_m: float) -> None:
        """Put the device, still holding the gear at the current tool yaw, with the gear's centre
        ``height_m`` above the fixture, on the shaft's axis (kinematic, for rendering: what the
        cameras see of the gear standing on the key, ``key_top_z_m + thickness / 2``, and seated,
        ``seated_z_m``)."""
        R = self.device.ft_pose()[:3, :3]
        gear = np.array([*self.shaft_xy, self.params.fixture_z_m + height_m])
        self._place(make_transform(R, gear - R @ self.tcp_in_tool))

    def show_event(self, after: bool) -> None:
        """The gear standing on the key (before the drop) or seated (after), held as now."""
        c = self.config
        self.place_gear(c.seated_z_m if after else c.key_top_z_m + c.gear_thickness_m / 2)

    # --- views of the episode's draw ---
    @property
    def shaft_xy(self) -> np.ndarray:
        return self.params.shaft_xy_m

    @property
    def shaft_yaw(self) -> float:
        return self.params.shaft_yaw_rad

    # --- state ---
    @property
    def grasped(self) -> bool:
        return bool(self.data.eq_active[self._grasp])

    def after_step(self) -> None:
        """Watch the fixture's loads (called after every physics step): a sustained twist on the
        key above the episode's strip torque shears it, a sustained axial load above the crack
        force cracks the gear (low-pass with ``damage_time_constant_s``)."""
        d = self.data
        if self.drop_time_s is None and d.xpos[self._gear][2] < self._dropped_below_z:
            self.drop_time_s = float(d.time)
        twist = self._twist.update(abs(float(d.sensordata[self._twist_adr])))
        axial = self._axial.update(float(d.sensordata[self._axial_adr[0]] + d.sensordata[self._axial_adr[1]]))
        if self.damage is None:
            if twist > self.params.strip_torque_nm:
                self.damage = "key stripped"
                self.model.geom_contype[self._key_geoms] = 0
                self.model.geom_conaffinity[self._key_geoms] = 0
            elif axial > self.params.crack_force_n:
                self.damage = "gear cracked"

    @property
    def peak_twist_nm(self) -> float:
        """Highest low-passed twist on the key so far in the episode (Nm)."""
        return self._twist.peak

    @property
    def peak_axial_n(self) -> float:
        """Highest low-passed axial load on the fixture so far in the episode (N)."""
        return self._axial.peak

    def release(self) -> None:
        """Let go of the gear, noting whether it was placed (seated, see :meth:`success`) or dropped."""
        self._placed = self.grasped and self.seated()
        self.data.eq_active[self._grasp] = 0

    def payload_kg(self) -> float:
        return self.config.gear_mass_kg if self.grasped else 0.0

    def object_pose(self) -> np.ndarray:
        return self._body_pose(self._gear)

    def seated(self) -> bool:
        """On the base (within 1 mm; standing on the key is 4 mm up), on the shaft's axis, upright."""
        T = self.object_pose()
        seated = T[2, 3] < self.params.fixture_z_m + self.config.seated_z_m + 0.001
        centred = np.linalg.norm(T[:2, 3] - self.shaft_xy) < 0.002
        upright = T[2, 2] > np.cos(np.deg2rad(5))
        return bool(seated and centred and upright)

    def success(self) -> bool:
        """Strict success, placed: the gear was seated (:meth:`seated`) when the fingers let go,
        still is, and nothing broke. A gear let go above the key and dropped can bounce off the
        key's edge into the keyway in simulation (from within about 15 deg), which a real one
        seldom does; counting that would reward letting go early, which is what a policy that
        cannot feel the key does."""
        return bool(not self.grasped and self._placed and self.seated() and self.damage is None)

    def lenient_success(self) -> bool:
        """Seated and intact now, however it got there (held or let go, placed or dropped)."""
        return bool(self.seated() and self.damage is None)

    def decided(self) -> bool:
        """A part broke, or the gear was let go: strict success is settled either way."""
        return self.damage is not None or not self.grasped

    def event_signal(self, wrench: np.ndarray) -> np.ndarray:
        """(N,) the axial load (N, pushing positive) of (N, 6) compensated wrenches in the ft frame."""
        return -np.asarray(wrench)[..., 2]

    def events(self) -> dict:
        """What decided the episode, for trial tables: damage (or None), when the gear dropped
        over the key (s, or None), the peak low-passed twist on the key (Nm) and axial load on
        the fixture (N), beside the episode's limits."""
        return {"damage": self.damage, "event_s": self.drop_time_s, "peak_twist_nm": self.peak_twist_nm, "strip_torque_nm": self.params.strip_torque_nm,
                "peak_axial_n": self.peak_axial_n, "crack_force_n": self.params.crack_force_n}

    def expert(self, seed: int) -> "GearExpert":
        return GearExpert(self, seed)



class GearExpert(PressingHand):
    """A force-reactive demonstrator for :class:`GearAssembly`.

    Phases, each decided from the contact wrench it feels (compensated F/T, as a hand feels it):

    slide      press the gear down the round shaft (integral force control on the felt axial
               load, :meth:`PressingHand._pressed_z`, in every pressing phase: in free sliding the target runs
               ahead and the gear follows) until it lands (load over ``contact_n`` for 0.1 s):
               standing on the key (a tilting moment, :meth:`_tilted`) -> align; centred (the
               keyway met the key on the way down) -> insert;
    align      still pressing, turn counterclockwise at 10-16 deg/s with a limited effort
               (:meth:`_turn`: the turn slows as the felt twist nears ``effort_nm``, so it never
               twists harder than that) until the gear drops: the axial load collapses (under
               ``drop_n``);
    insert     pressing on, the gear slides down onto the base. Like a person, it reacts to the
               drop late (0.05-0.3 s) and turns on meanwhile (still effort-limited), then
               relaxes the twist toward where the gear is (:meth:`_unwound`). Loaded again
               (over half the press force for 0.1 s): seated -> pause. (A tilting moment no
               longer tells here: a keyway pushed against the key's side tilts the gear too);
    pause      keeps pressing for 0.2-0.5 s;
    release    opens the weld ("the fingers") and the jaws, and holds still for 0.5 s: the
               demonstration ends there, without lifting the hand (``docs/design_history.md``).
    give_up    turned 80 deg without a drop (does not happen with the task's ranges).

    What it reads besides the felt wrench: its own hand's pose (the TCP, as proprioception)
    to start its target there, to draw the target's x-y toward it while pressing (the shaft
    centres the gear) and to unwind toward it. It never reads the gear's, the key's or the
    fixture's state, nor the episode's hidden parameters. Variation between demonstrations
    comes from the seed: speed, press force, effort, turning rate, reaction time and the pause
    before letting go.
    """

    contact_n = 1.5
    drop_n = 0.6
    press_range_n = (2.5, 4.0)  # each demonstration's press force is drawn from this range
    effort_range_nm = (0.25, 0.45)  # and its turning effort from this one
    tilt_m = 0.0015  # a tilting moment over this x the load: standing on the key's side

    def __init__(self, task: GearAssembly, seed: int):
        self.task = task
        rng = np.random.default_rng(seed + 10_000)
        self.speed = rng.uniform(0.8, 1.2)
        self.press_n = rng.uniform(*self.press_range_n)
        self.effort_nm = rng.uniform(*self.effort_range_nm)
        self.turn_rate_rad_s = np.deg2rad(rng.uniform(10.0, 16.0))
        self.pause_s = rng.uniform(0.0, 0.3)
        self.reaction_s = rng.uniform(0.05, 0.3)  # a person's reaction to the drop: turns on a little
        self._start("slide", ("landed", "seated"))
        self._turned_rad = 0.0
        self._stop_turning_t = -np.inf  # no turn to finish unless the align phase ran
        self._c = task.config

    def _tilted(self, wrench: np.ndarray, load: float) -> bool:
        """Loaded through one side (standing on the key): a moment about x-y of over ``tilt_m`` x load."""
        return bool(np.linalg.norm(wrench[3:5]) > self.tilt_m * load)

    def _turn(self, twist_nm: float) -> np.ndarray:
        """The target's orientation turned counterclockwise by one control step, slowed as the
        felt twist (Nm, resisting the turn) nears the hand's effort: never beyond it."""
        rate = self.turn_rate_rad_s * self.speed * float(np.clip(1.0 - twist_nm / self.effort_nm, 0.0, 1.0))
        self._turned_rad += rate / self.control_hz
        return turned(self._yaw0 + self._turned_rad)

    def _unwound(self) -> np.ndarray:
        """The target's orientation relaxed toward the TCP's (time constant 0.1 s at 200 Hz): the
        hand stops twisting the keyway against the key once it feels the twist."""
        yaw = heading(self._target)
        return turned(yaw + 0.05 * np.angle(np.exp(1j * (heading(self._tcp()) - yaw))))

    def _begin(self) -> None:
        self._yaw0 = heading(self._target)

    def _sense(self, felt_wrench: np.ndarray) -> None:
        self._wrench = felt_wrench
        self._load = -felt_wrench[2]  # axial: pressing the gear along the tool axis
        self._twist = felt_wrench[5]  # about the tool axis, resisting a counterclockwise turn

    def _width(self, phase: str) -> float:
        return 0.07 if self.phase == "release" else 2 * self._c.gear_radius_m  # open as soon as it lets go

    def _slide(self, t: float, elapsed: float) -> None:
        self._target = self._pressed(self._load, self.press_n)
        if elapsed > 0.15 and self._held("landed", self._load > self.contact_n, t, 0.1):
            self._enter("align" if self._tilted(self._wrench, self._load) else "insert", t)

    def _align(self, t: float, elapsed: float) -> None:
        target = self._pressed(self._load, self.press_n)
        target[:3, :3] = self._turn(self._twist)
        self._target = target
        if elapsed > 0.2 and self._load < self.drop_n:
            self._stop_turning_t = t + self.reaction_s
            self._enter("insert", t)
        elif self._turned_rad > np.deg2rad(80):
            self._enter("give_up", t)

    def _press_on(self, t: float) -> None:
        """Pressing, turning on until its late reaction to the drop, then unwinding."""
        target = self._pressed(self._load, self.press_n)
        target[:3, :3] = self._turn(self._twist) if t < self._stop_turning_t else self._unwound()
        self._target = target

    def _insert(self, t: float, elapsed: float) -> None:
        self._press_on(t)
        if self._held("seated", self._load > 0.5 * self.press_n, t, 0.1):
            self._enter("pause", t)

    def _pause(self, t: float, elapsed: float) -> None:
        self._press_on(t)
        self._let_go_after(t, elapsed, 0.2 + self.pause_s)

    PHASES = {"slide": _slide, "align": _align, "insert": _insert, "pause": _pause,
              "release": PressingHand._hold_still, "give_up": PressingHand._give_up}


def _add_fixture(spec: mujoco.MjSpec, c: GearAssemblyConfig, collide) -> None:
    """The shaft's fixture: riser, base, shaft and key, with their bodies' force sensors."""
    # The fixture: a mocap body, so each episode can move it without recompiling; its top
    # stands on a riser that reaches into the table at every height.
    fixture = spec.worldbody.add_body(name="shaft", mocap=True, pos=[*c.nominal_xy_m, 0.0])
    steel, dark = [0.55, 0.57, 0.6, 1], [0.3, 0.3, 0.32, 1]
    riser = fixture.add_geom(name="fixture_riser", type=mujoco.mjtGeom.mjGEOM_CYLINDER, pos=[0, 0, -0.01],
                             size=[c.base_radius_m, 0.01], rgba=dark)
    riser.contype = riser.conaffinity = 0
    # Base and shaft on one body, the key on another: each body's force and torque sensors
    # read what the gear puts on it.
    seat = fixture.add_body(name="seat")
    seat.add_site(name="seat_site", pos=[0, 0, c.base_height_m], group=4)
    collide(seat.add_geom(name="shaft_base", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                          pos=[0, 0, c.base_height_m / 2], size=[c.base_radius_m, c.base_height_m / 2],
                          rgba=steel), massless=True)
    top = c.shaft_top_z_m - c.chamfer_m
    collide(seat.add_geom(name="shaft", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                          pos=[0, 0, (c.base_height_m + top) / 2],
                          size=[c.shaft_radius_m, (top - c.base_height_m) / 2], rgba=steel), massless=True)
    _frustum_mesh(spec, "shaft_chamfer", c.shaft_radius_m, c.shaft_radius_m - c.chamfer_m, c.chamfer_m)
    collide(seat.add_geom(name="shaft_tip", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="shaft_chamfer",
                          pos=[0, 0, top], rgba=steel), massless=True)
    key = fixture.add_body(name="key")
    key.add_site(name="key_site", pos=[0, 0, c.base_height_m], group=4)  # on the shaft's axis
    key_top = c.key_top_z_m - c.key_chamfer_m
    key_inner = c.shaft_radius_m - 0.001
    key_outer = c.shaft_radius_m + c.key_protrusion_m
    collide(key.add_geom(name="key", type=mujoco.mjtGeom.mjGEOM_BOX,
                         pos=[(key_inner + key_outer) / 2, 0, (c.base_height_m + key_top) / 2],
                         size=[(key_outer - key_inner) / 2, c.key_width_m / 2, (key_top - c.base_height_m) / 2],
                         rgba=steel), massless=True)
    _wedge_mesh(spec, "key_roof", c.key_width_m, key_outer - key_inner, c.key_chamfer_m)
    collide(key.add_geom(name="key_tip", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="key_roof",
                         pos=[key_inner, 0, key_top], rgba=steel), massless=True)
    for body, site in (("seat", "seat_site"), ("key", "key_site")):
        for kind, suffix in ((mujoco.mjtSensor.mjSENS_FORCE, "force"), (mujoco.mjtSensor.mjSENS_TORQUE, "torque")):
            spec.add_sensor(name=f"{body}_{suffix}", type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=site)


def _add_gear(spec: mujoco.MjSpec, c: GearAssemblyConfig, collide) -> None:
    """The gear: a free body whose bore is a ring of boxes, its keyway along +x, and its look."""
    brass = [0.78, 0.62, 0.25, 1]
    # Gear: a free body; bore = ring of boxes, keyway along the gear's +x.
    gear = spec.worldbody.add_body(name="gear")
    gear.add_freejoint(name="gear_free")
    gear.explicitinertial = True
    gear.mass = c.gear_mass_kg
    gear.inertia = [c.gear_mass_kg * (3 * c.gear_radius_m ** 2 + c.gear_thickness_m ** 2) / 12] * 2 + \
        [c.gear_mass_kg * c.gear_radius_m ** 2 / 2]
    bore = c.shaft_radius_m + c.clearance_m / 2
    wall = 0.006
    half_t = c.gear_thickness_m / 2
    slot = (c.key_width_m + c.clearance_m) / 2
    n_ring = 24
    for k in range(n_ring):
        angle = 2 * np.pi * k / n_ring
        if abs(np.angle(np.exp(1j * angle))) < np.deg2rad(20):
            continue  # the keyway
        r = bore + wall / 2
        collide(gear.add_geom(name=f"gear_ring_{k}", type=mujoco.mjtGeom.mjGEOM_BOX,
                              pos=[r * np.cos(angle), r * np.sin(angle), 0], size=[wall / 2, 0.00155, half_t],
                              quat=yaw_quaternion(angle), rgba=brass), hidden=True)
    keyway_floor = c.shaft_radius_m + c.key_protrusion_m + c.clearance_m
    outer = bore + wall
    for sign in (-1, 1):
        collide(gear.add_geom(name=f"gear_keyway_wall_{'lr'[sign > 0]}", type=mujoco.mjtGeom.mjGEOM_BOX,
                              pos=[(bore * 0.96 + outer) / 2, sign * (slot + 0.0015), 0],
                              size=[(outer - bore * 0.96) / 2, 0.0015, half_t], rgba=brass), hidden=True)
    collide(gear.add_geom(name="gear_keyway_floor", type=mujoco.mjtGeom.mjGEOM_BOX,
                          pos=[(keyway_floor + outer) / 2, 0, 0], size=[(outer - keyway_floor) / 2, slot, half_t],
                          rgba=brass), hidden=True)
    # What the cameras see: one mesh, a toothed ring with the keyed bore (no collision).
    _gear_mesh(spec, "gear_visual", bore, c.gear_radius_m, half_t, slot, keyway_floor)
    visual = gear.add_geom(name="gear_visual", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="gear_visual", rgba=brass)
    visual.contype = visual.conaffinity = 0
    visual.group = 1
    # Grasp: the fingertips hold the gear's rim; a weld stands in for their friction (its
    # relative pose, the gear's yaw in the hand, is set per episode in reset()).
    add_grasp_weld(spec, "gear")
