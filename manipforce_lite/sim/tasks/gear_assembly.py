"""Gear assembly: slide a gear with a keyed bore down a shaft and over its key, onto the base.

The shaft (6 mm radius, 20 mm tall) stands on a base; its key (3 mm wide) is a short shoulder,
4 mm tall, at the shaft's foot. The gear's bore leaves 0.5 mm of total clearance and its keyway
0.5 mm on the key. An episode starts with the gear's bore already on the shaft's chamfered top
(the visual part, bringing the gear over the shaft, is done) and its keyway 5-35 deg clockwise of
the key: the gear slides down the round shaft until it stands on the key, is turned until the
keyway meets the key, drops 4 mm onto the base, and is let go. The shaft's position (+-2 cm)
and yaw (+-20 deg) are random.

What decides success is invisible to the wrist cameras: the key is hidden under the gear, and
standing on the key differs from seated by 4 mm of height. It is plain in the F/T: standing on
the key the load passes through one side of the gear (a tilting moment of about load x 4 mm,
9 mNm at 2.3 N, against the sensor's 3 mNm noise);
the drop is a sudden unloading; seated, the load is centred. So an RGB-only policy must guess
when to stop turning and when to let go.

Collision geometry: the bore is a ring of boxes (MuJoCo collides convex shapes), the keyway two
wall boxes and a floor; chamfers are convex meshes.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ...geometry import make_transform, rotation_about_axis

__all__ = ["GearAssemblyConfig", "GearAssembly", "GearExpert"]

_Z = np.array([0.0, 0.0, 1.0])
_DOWN = np.diag([1.0, -1.0, -1.0])  # tool axis pointing down, cube toward the tracker (-y)


@dataclass(frozen=True)
class GearAssemblyConfig:
    """Geometry (metres, kilograms) and randomization of the task."""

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
    shaft_xy_range_m: float = 0.02
    shaft_yaw_range_deg: float = 20.0
    nominal_xy_m: tuple[float, float] = (0.0, 0.02)
    # Where an episode starts: the gear's bore is on the shaft, its bottom this far below the
    # shaft's top, and its keyway this far clockwise of the key (seen from above). The
    # demonstrator sets the gear down short of the key on purpose and turns it one way: which
    # way to turn is not observable, so a two-way search would teach a coin flip.
    start_engagement_range_m: tuple[float, float] = (0.002, 0.006)
    start_keyway_offset_range_deg: tuple[float, float] = (5.0, 35.0)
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
        """Gear centre height when seated on the base."""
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


class GearAssembly:
    """The task (see the module docstring). One object serves one episode at a time."""

    name = "gear_assembly"
    max_duration_s = 20.0

    def __init__(self, config: GearAssemblyConfig = GearAssemblyConfig()):
        self.config = config

    # --- scene ---
    def build(self, spec: mujoco.MjSpec) -> None:
        c = self.config
        solref = list(c.contact_solref)
        solimp = [0.95, 0.99, 0.0005, 0.5, 2.0]

        def collide(geom, hidden: bool = False):
            geom.solref, geom.solimp = solref, solimp
            geom.friction = [c.friction, 0.005, 0.0001]
            if hidden:
                geom.group = 3  # collision only: the visual gear mesh shows the shape
            return geom

        # Shaft on its base, key along the shaft's +x.
        # A mocap body, so each episode can move it without recompiling the scene.
        shaft = spec.worldbody.add_body(name="shaft", mocap=True, pos=[*c.nominal_xy_m, 0.0])
        steel, brass = [0.55, 0.57, 0.6, 1], [0.78, 0.62, 0.25, 1]
        collide(shaft.add_geom(name="shaft_base", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                               pos=[0, 0, c.base_height_m / 2], size=[c.base_radius_m, c.base_height_m / 2], rgba=steel))
        top = c.shaft_top_z_m - c.chamfer_m
        collide(shaft.add_geom(name="shaft", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                               pos=[0, 0, (c.base_height_m + top) / 2],
                               size=[c.shaft_radius_m, (top - c.base_height_m) / 2], rgba=steel))
        _frustum_mesh(spec, "shaft_chamfer", c.shaft_radius_m, c.shaft_radius_m - c.chamfer_m, c.chamfer_m)
        collide(shaft.add_geom(name="shaft_tip", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="shaft_chamfer",
                               pos=[0, 0, top], rgba=steel))
        key_top = c.key_top_z_m - c.key_chamfer_m
        key_inner = c.shaft_radius_m - 0.001
        key_outer = c.shaft_radius_m + c.key_protrusion_m
        collide(shaft.add_geom(name="key", type=mujoco.mjtGeom.mjGEOM_BOX,
                               pos=[(key_inner + key_outer) / 2, 0, (c.base_height_m + key_top) / 2],
                               size=[(key_outer - key_inner) / 2, c.key_width_m / 2, (key_top - c.base_height_m) / 2],
                               rgba=steel))
        _wedge_mesh(spec, "key_roof", c.key_width_m, key_outer - key_inner, c.key_chamfer_m)
        collide(shaft.add_geom(name="key_tip", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="key_roof",
                               pos=[key_inner, 0, key_top], rgba=steel))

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
                                  quat=[np.cos(angle / 2), 0, 0, np.sin(angle / 2)], rgba=brass), hidden=True)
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
        # Grasp: the fingertips hold the gear's rim; a soft weld stands in for friction. Its
        # relative pose (the gear's yaw in the hand) is set per episode in reset().
        spec.add_equality(name="grasp", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                          name1="device/tool", name2="gear", solref=[0.01, 1.0])

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData, device) -> None:
        self.model, self.data, self.device = model, data, device
        ids = lambda kind, name: mujoco.mj_name2id(model, kind, name)  # noqa: E731
        self._gear = ids(mujoco.mjtObj.mjOBJ_BODY, "gear")
        self._gear_qpos = model.jnt_qposadr[ids(mujoco.mjtObj.mjOBJ_JOINT, "gear_free")]
        self._grasp = ids(mujoco.mjtObj.mjOBJ_EQUALITY, "grasp")
        self._shaft = model.body_mocapid[ids(mujoco.mjtObj.mjOBJ_BODY, "shaft")]
        self._tcp_in_tool = (np.linalg.inv(device.ft_pose()) @ device.tcp_pose())[:3, 3]

    def reset(self, seed: int) -> None:
        """Randomize from ``seed``: the shaft's pose, the device's yaw (+-15 deg), how far the gear
        starts on the shaft and how far its keyway is from the key (``start_*`` ranges); the gear
        starts grasped, its bore concentric with the shaft."""
        c, m, d = self.config, self.model, self.data
        rng = np.random.default_rng(seed)
        self.shaft_xy = np.asarray(c.nominal_xy_m) + rng.uniform(-c.shaft_xy_range_m, c.shaft_xy_range_m, 2)
        self.shaft_yaw = np.deg2rad(rng.uniform(-c.shaft_yaw_range_deg, c.shaft_yaw_range_deg))
        device_yaw = self.shaft_yaw + np.deg2rad(rng.uniform(-15, 15))
        gear_yaw = self.shaft_yaw - np.deg2rad(rng.uniform(*c.start_keyway_offset_range_deg))
        # The gear's world yaw is the tool's plus the yaw in the hand (both about the tool axis).
        self.gear_yaw_in_hand = gear_yaw - device_yaw
        mujoco.mj_resetData(m, d)
        d.mocap_pos[self._shaft] = [*self.shaft_xy, 0.0]
        d.mocap_quat[self._shaft] = [np.cos(self.shaft_yaw / 2), 0, 0, np.sin(self.shaft_yaw / 2)]
        R_tool_gear = _DOWN @ rotation_about_axis(_Z, self.gear_yaw_in_hand)
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, R_tool_gear.reshape(9))
        # relpose = the gear's pose in the tool frame (anchor at the gear's origin).
        m.eq_data[self._grasp, :12] = [0, 0, 0, *self._tcp_in_tool, *q, 1.0, 1.0]
        gear_z = c.shaft_top_z_m + c.gear_thickness_m / 2 - rng.uniform(*c.start_engagement_range_m)
        R = rotation_about_axis(_Z, device_yaw) @ _DOWN
        start = make_transform(R, np.array([*self.shaft_xy, gear_z]) - R @ self._tcp_in_tool)
        # Jaws straight to the rim (not closing through the gear from zero).
        self.device.place(start, gripper_width_m=2 * c.gear_radius_m)
        T_gear = start @ make_transform(R_tool_gear, self._tcp_in_tool)
        d.qpos[self._gear_qpos:self._gear_qpos + 3] = T_gear[:3, 3]
        mujoco.mju_mat2Quat(q, T_gear[:3, :3].reshape(9))
        d.qpos[self._gear_qpos + 3:self._gear_qpos + 7] = q
        d.eq_active[self._grasp] = 1
        self._placed = False
        mujoco.mj_forward(m, d)

    # --- state ---
    @property
    def grasped(self) -> bool:
        return bool(self.data.eq_active[self._grasp])

    def release(self) -> None:
        """Let go of the gear, noting whether it was placed (seated, see :meth:`success`) or dropped."""
        self._placed = self.grasped and self._seated()
        self.data.eq_active[self._grasp] = 0

    def payload_kg(self) -> float:
        return self.config.gear_mass_kg if self.grasped else 0.0

    def object_pose(self) -> np.ndarray:
        return make_transform(self.data.xmat[self._gear].reshape(3, 3), self.data.xpos[self._gear].copy())

    def shaft_pose(self) -> np.ndarray:
        return make_transform(rotation_about_axis(_Z, self.shaft_yaw), np.array([*self.shaft_xy, 0.0]))

    def _seated(self) -> bool:
        """On the base (within 1 mm; standing on the key is 4 mm up), on the shaft's axis, upright."""
        T = self.object_pose()
        seated = T[2, 3] < self.config.seated_z_m + 0.001
        centred = np.linalg.norm(T[:2, 3] - self.shaft_xy) < 0.002
        upright = T[2, 2] > np.cos(np.deg2rad(5))
        return bool(seated and centred and upright)

    def success(self) -> bool:
        """Placed, not dropped: the gear was seated (:meth:`_seated`) when the fingers let go, and
        still is. A gear let go above the key and dropped can bounce off the key's edge into the
        keyway in simulation (from within about 15 deg), which a real one seldom does; counting
        that would reward letting go early, which is what a policy that cannot feel the key does."""
        return bool(not self.grasped and self._placed and self._seated())

    def expert(self, seed: int) -> "GearExpert":
        return GearExpert(self, seed)


class GearExpert:
    """A force-reactive demonstrator for :class:`GearAssembly`.

    Phases (the decisions use the contact force it feels, as a person's hand would):

    slide      press the gear down the round shaft (integral force control on the felt axial
               load, :meth:`_pressed_z`, in every pressing phase: in free sliding the target runs
               ahead and the gear follows) until the key stops it (load over ``contact_n``);
    align      still pressing, turn the gear counterclockwise at 15-25 deg/s until it unloads
               (load under ``drop_n``) or drops 1.5 mm: the keyway met the key;
    insert     pressing on, the gear slides down onto the base; seated (at the base, pressed
               with at least half the press force), it keeps pressing for a moment (pause).
               Like a person, it reacts to the drop late (0.05-0.3 s) and turns on meanwhile,
               twisting the keyway against the key; feeling the twist, it relaxes its turn
               toward where the gear is (:meth:`_unwound`). So the demonstrations show what a
               policy that overshoots must do, and that it is the F/T (a torque about the
               tool axis) that tells;
    release    open the weld ("the fingers") and the jaws; retreat 6 cm up.
    give_up    turned 60 deg without finding the key (does not happen with the task's ranges).

    In every pressing phase the target's x-y is drawn toward the measured TCP, so the shaft
    centres the gear. Variation between demonstrations comes from the seed: speed, press force,
    turning rate and the pause before letting go.
    """

    contact_n = 1.5
    drop_n = 0.6
    press_time_constant_s = 0.15
    control_hz = 200.0  # how often the recorder asks the expert (its F/T rate)

    def __init__(self, task: GearAssembly, seed: int):
        self.task = task
        rng = np.random.default_rng(seed + 10_000)
        self.speed = rng.uniform(0.7, 1.3)
        self.press_n = rng.uniform(2.5, 4.0)
        self.turn_rate_rad_s = np.deg2rad(rng.uniform(15.0, 25.0))
        self.pause_s = rng.uniform(0.0, 0.3)
        self.reaction_s = rng.uniform(0.05, 0.3)  # a person's reaction to the drop: turns on a little
        self.T_tcp_ft = np.linalg.inv(make_transform(np.eye(3), task._tcp_in_tool))
        self.phase = "slide"
        self.done = False
        self._phase_t = 0.0
        self._target = None
        self._stop_turning_t = -np.inf  # no turn to finish unless the align phase ran
        self._c = task.config

    # --- helpers ---
    def _tcp(self) -> np.ndarray:
        return self.task.device.tcp_pose()

    def _to_ft(self, T_tcp: np.ndarray) -> np.ndarray:
        return T_tcp @ self.T_tcp_ft

    def _enter(self, phase: str, t: float) -> None:
        self.phase, self._phase_t = phase, t

    def _pressed_z(self, load: float) -> float:
        """The target's height pressing about ``press_n``: the hand moves its target down while it
        feels less than that and up while it feels more (integral force control, time constant
        ``press_time_constant_s`` through the device's 1500 N/m). So the commanded motion in
        contact is a function of the felt force, as a person's is, and a demonstration shows how
        to correct a press that is too hard or too light, which only the F/T can tell."""
        gain_m_per_n_s = 1.0 / (1500.0 * self.press_time_constant_s)
        z = self._target[2, 3] - gain_m_per_n_s * (self.press_n - load) / self.control_hz
        # Never let the target run more than twice the nominal press below the tool (a hand would not).
        return float(max(z, self._tcp()[2, 3] - 2 * self.press_n / 1500.0))

    def _pressed(self, load: float) -> np.ndarray:
        """The target pressed (:meth:`_pressed_z`), its x-y drawn toward the TCP (the shaft centres the gear)."""
        target = self._target.copy()
        target[2, 3] = self._pressed_z(load)
        target[:2, 3] += 0.2 * (self._tcp()[:2, 3] - target[:2, 3])
        return target

    def _turned(self, t: float) -> np.ndarray:
        """The target's orientation turned counterclockwise since the align phase began."""
        return rotation_about_axis(_Z, self._yaw0 + self.turn_rate_rad_s * self.speed * (t - self._align_t)) @ _DOWN

    def _unwound(self) -> np.ndarray:
        """The target's orientation relaxed toward the TCP's (time constant 0.1 s at 200 Hz): the
        hand stops twisting the keyway against the key once it feels the twist."""
        yaw = _yaw(self._target)
        return rotation_about_axis(_Z, yaw + 0.05 * np.angle(np.exp(1j * (_yaw(self._tcp()) - yaw)))) @ _DOWN

    def __call__(self, t: float, felt_wrench: np.ndarray) -> tuple[np.ndarray, float]:
        c = self._c
        load = -felt_wrench[2]  # axial: pressing the gear along the tool axis
        if self._target is None:
            self._target = self._tcp()
        elapsed = t - self._phase_t
        width = 2 * c.gear_radius_m
        on_key_z = c.key_top_z_m + c.gear_thickness_m / 2
        if self.phase == "slide":
            self._target = self._pressed(load)
            if load > self.contact_n and elapsed > 0.15:
                self._blocked_z, self._yaw0, self._align_t = self._tcp()[2, 3], _yaw(self._target), t
                self._enter("align", t)
            elif self._tcp()[2, 3] < on_key_z - 0.002:
                self._enter("insert", t)  # the keyway happened to be aligned already
        elif self.phase == "align":
            target = self._pressed(load)
            target[:3, :3] = self._turned(t)
            self._target = target
            if self._tcp()[2, 3] < self._blocked_z - 0.0015 or (load < self.drop_n and elapsed > 0.2):
                self._stop_turning_t = t + self.reaction_s
                self._enter("insert", t)
            elif self.turn_rate_rad_s * self.speed * elapsed > np.deg2rad(60):
                self._enter("give_up", t)
        elif self.phase in ("insert", "pause"):
            target = self._pressed(load)
            target[:3, :3] = self._turned(t) if t < self._stop_turning_t else self._unwound()
            self._target = target
            if self.phase == "insert" and self._tcp()[2, 3] < c.seated_z_m + 0.0005 and load > 0.5 * self.press_n:
                self._enter("pause", t)
            elif self.phase == "pause" and elapsed > 0.2 + self.pause_s:
                self.task.release()
                self._enter("release", t)
        elif self.phase == "release":
            if elapsed > 0.3:
                self._retreat_from = self._target.copy()
                self._enter("retreat", t)
        elif self.phase == "retreat":
            u = min(elapsed / (0.8 / self.speed), 1.0)
            s = u * u * u * (10 + u * (-15 + 6 * u))
            self._target = self._retreat_from.copy()
            self._target[2, 3] += 0.06 * s
            if u >= 1.0:
                self.done = True
        elif self.phase == "give_up":
            self.done = True
        if self.phase in ("release", "retreat"):
            width = 0.07
        return self._to_ft(self._target), width


def _yaw(T: np.ndarray) -> float:
    """Heading of a tool pointing down (R = R_z(yaw) diag(1, -1, -1)), rad."""
    return float(np.arctan2(T[1, 0], T[0, 0]))
