"""Scripted motions of the device's compliance target: rest at waypoint poses, move smoothly between them.

Used for gravity calibration (static poses) and the paper's Fig. 4 tilt test. A move follows a
minimum-jerk time law, s(u) = 10u^3 - 15u^4 + 6u^5, with positions interpolated linearly and
orientations by slerp, so velocity and acceleration are zero at both ends, as a steady hand's are.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ..geometry import as_rotation_matrix, make_transform, quat_wxyz_from_matrix, rotation_about_axis

__all__ = ["WaypointMotion", "tilt_test_poses", "calibration_poses"]


def _min_jerk(u: float) -> float:
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


@dataclass(frozen=True)
class WaypointMotion:
    """Rest ``hold_s`` at each (4, 4) pose in ``poses``, moving ``move_s`` between consecutive ones.

    Call it with a time in seconds to get T_world_ft; :attr:`rest_intervals` gives the
    (start_s, end_s) of every rest, the ground truth of when the device is static.
    """

    poses: tuple[np.ndarray, ...]
    hold_s: float
    move_s: float

    def __post_init__(self) -> None:
        if len(self.poses) < 1:
            raise ValueError("WaypointMotion needs at least one pose")
        if self.hold_s <= 0 or self.move_s <= 0:
            raise ValueError(f"hold_s and move_s must be positive, got {self.hold_s}, {self.move_s}")
        for i, T in enumerate(self.poses):
            as_rotation_matrix(np.asarray(T)[:3, :3], f"poses[{i}]")
        # Called once per physics step: keep quaternions ready rather than converting each time.
        object.__setattr__(self, "_quats", [quat_wxyz_from_matrix(np.asarray(T)[:3, :3]) for T in self.poses])

    @property
    def duration_s(self) -> float:
        return len(self.poses) * self.hold_s + (len(self.poses) - 1) * self.move_s

    @property
    def rest_intervals(self) -> list[tuple[float, float]]:
        period = self.hold_s + self.move_s
        return [(i * period, i * period + self.hold_s) for i in range(len(self.poses))]

    def __call__(self, t: float) -> np.ndarray:
        period = self.hold_s + self.move_s
        i = int(np.clip(t // period, 0, len(self.poses) - 1))
        into = t - i * period
        if i == len(self.poses) - 1 or into <= self.hold_s:
            return np.asarray(self.poses[i])
        s = _min_jerk((into - self.hold_s) / self.move_s)
        a, b = np.asarray(self.poses[i]), np.asarray(self.poses[i + 1])
        q0, q1 = self._quats[i], self._quats[i + 1]
        dot = float(q0 @ q1)
        if dot < 0:  # take the short way round
            q1, dot = -q1, -dot
        theta = np.arccos(min(dot, 1.0))
        if theta < 1e-9:
            q = q0
        else:
            q = (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, q / np.linalg.norm(q))
        T = np.eye(4)
        T[:3, :3] = R.reshape(3, 3)
        T[:3, 3] = (1 - s) * a[:3, 3] + s * b[:3, 3]
        return T


def tilt_test_poses(T_world_ft: np.ndarray, angle_deg: float = 90.0) -> list[np.ndarray]:
    """The paper's Fig. 4 sequence: start, +-angle about the sensor's x axis, +-angle about its
    y axis, returning to the start between tilts. Rotations are about the sensor's own axes."""
    T = np.asarray(T_world_ft, dtype=np.float64)
    poses = [T]
    for axis in (np.array([1.0, 0, 0]), np.array([0, 1.0, 0])):
        for sign in (1.0, -1.0):
            tilted = T.copy()
            tilted[:3, :3] = T[:3, :3] @ rotation_about_axis(axis, np.deg2rad(sign * angle_deg))
            poses += [tilted, T]
    return poses


def calibration_poses(T_world_ft: np.ndarray, n: int, seed: int) -> list[np.ndarray]:
    """``n`` static poses for tool identification: the start pose, +90 deg about x and about y
    (which already excite every axis), then random orientations up to 120 deg from the start."""
    if n < 3:
        raise ValueError(f"need at least 3 calibration poses, got {n}")
    T = np.asarray(T_world_ft, dtype=np.float64)
    rng = np.random.default_rng(seed)
    rotations = [np.eye(3), rotation_about_axis(np.array([1.0, 0, 0]), np.pi / 2),
                 rotation_about_axis(np.array([0, 1.0, 0]), np.pi / 2)]
    while len(rotations) < n:
        axis = rng.normal(size=3)
        rotations.append(rotation_about_axis(axis, rng.uniform(np.deg2rad(30), np.deg2rad(120))))
    return [make_transform(T[:3, :3] @ R, T[:3, 3]) for R in rotations[:n]]
