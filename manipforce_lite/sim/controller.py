"""Cartesian compliance (impedance) control of the device, as on a Franka: a spring-damper
between a target pose and the TCP, plus feed-forward of the device's weight.

    F   = K_t (p* - p) - D_t v           (N; K_t in N/m, D_t in N s/m)
    tau = K_r log(R* R^T) - D_r omega    (Nm about the TCP; K_r in Nm/rad, D_r in Nm s/rad)

In the simulator the spring is built into the model: the handle is joined to the world by three
slide joints along the world axes and a ball joint centred on the TCP, with joint stiffness and
damping K_t, D_t, K_r, D_r. The target is the joints' spring reference (``model.qpos_spring``),
moved each step. So the spring pulls the TCP toward p*, the damping acts on the TCP's absolute
velocity, as on a Franka, and MuJoCo integrates that damping implicitly (``implicitfast``),
which keeps stiff, well-damped gains stable at dt = 1 ms where an explicitly computed wrench at
the TCP, with its lever arm, rings and diverges. The F/T sensor, between handle and tool, feels
exactly the contact and the tool's own load. The same controller plays the demonstrator's hand
and, later, the robot executing a policy, as in the paper: a target 5 mm below a surface
presses with 5 mm x K_t. (The target lives in the model, so one model serves one simulation.)
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

__all__ = ["ImpedanceSpec", "add_compliant_mount", "mount_reference", "apply_gravity_feedforward"]


@dataclass(frozen=True)
class ImpedanceSpec:
    """Gains of the compliance controller (the same along every axis).

    Attributes:
        stiffness_n_per_m: translational stiffness K_t.
        stiffness_nm_per_rad: rotational stiffness K_r about the TCP.
        damping_ratio: damping as a fraction of critical for the device's mass and its inertia
            about the TCP: D_t = 2 zeta sqrt(K_t M), D_r = 2 zeta sqrt(K_r I_tcp).
    """

    stiffness_n_per_m: float = 1500.0
    stiffness_nm_per_rad: float = 40.0
    damping_ratio: float = 1.0

    def __post_init__(self) -> None:
        if self.stiffness_n_per_m <= 0 or self.stiffness_nm_per_rad <= 0 or self.damping_ratio < 0:
            raise ValueError(f"stiffness must be positive and damping non-negative, got {self}")

    def damping(self, mass_kg: float, inertia_kg_m2: float) -> tuple[float, float]:
        """(D_t in N s/m, D_r in Nm s/rad) for a body of this mass and inertia about the TCP."""
        return (2 * self.damping_ratio * np.sqrt(self.stiffness_n_per_m * mass_kg),
                2 * self.damping_ratio * np.sqrt(self.stiffness_nm_per_rad * inertia_kg_m2))


def add_compliant_mount(body, prefix: str, spec: ImpedanceSpec, tcp_in_body_m: np.ndarray, mass_kg: float,
                        inertia_kg_m2: float) -> None:
    """Join ``body`` (a child of the world, at its origin, unrotated) to the world by slide
    joints along x, y, z and a ball joint at the TCP, with the spring and damper of ``spec``."""
    damping_t, damping_r = spec.damping(mass_kg, inertia_kg_m2)
    for axis, name in ((1, 0, 0), "x"), ((0, 1, 0), "y"), ((0, 0, 1), "z"):
        body.add_joint(name=f"{prefix}mount_{name}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=list(axis),
                       stiffness=spec.stiffness_n_per_m, damping=damping_t)
    body.add_joint(name=f"{prefix}mount_rot", type=mujoco.mjtJoint.mjJNT_BALL, pos=list(tcp_in_body_m),
                   stiffness=spec.stiffness_nm_per_rad, damping=damping_r)


def mount_reference(T_world_body: np.ndarray, tcp_in_body_m: np.ndarray) -> np.ndarray:
    """(7,) joint positions [slide x, y, z, ball quaternion w, x, y, z] that put the body at
    ``T_world_body``: the ball turns about the TCP c, so p = s + c - R c gives s = p - c + R c."""
    R, p = T_world_body[:3, :3], T_world_body[:3, 3]
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R).reshape(9))
    return np.concatenate([p - tcp_in_body_m + R @ tcp_in_body_m, quat])


def apply_gravity_feedforward(model: mujoco.MjModel, data: mujoco.MjData, body: int, dofs: np.ndarray) -> None:
    """Write into ``data.qfrc_applied`` (entries ``dofs``) the force that carries the weight of
    ``body`` and everything attached to it, applied at their common centre of mass."""
    data.qfrc_applied[dofs] = 0.0
    force = -float(model.body_subtreemass[body]) * model.opt.gravity
    mujoco.mj_applyFT(model, data, force, np.zeros(3), data.subtree_com[body], body, data.qfrc_applied)
