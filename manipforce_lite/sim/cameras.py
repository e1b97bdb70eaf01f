"""MuJoCo cameras as OpenCV pinhole cameras, and back.

MuJoCo describes a camera by its vertical field of view and a pose whose -z axis looks forward
and whose y axis is image-up; OpenCV by an intrinsic matrix K and an optical frame whose z
looks forward and whose y is image-down. MuJoCo's image plane spans the whole image with pixel
centres at half-integers from its edge, OpenCV puts pixel centres on integers, hence the
principal point (W/2 - 1/2, H/2 - 1/2). Pixels are square (fx = fy).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ..geometry import make_transform

__all__ = ["PinholeCamera", "opencv_camera", "fovy_deg_from_intrinsics", "R_OPTICAL_TO_MUJOCO"]

# Columns: the OpenCV optical frame's axes written in the MuJoCo camera frame.
R_OPTICAL_TO_MUJOCO = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class PinholeCamera:
    """An ideal (distortion-free) camera in OpenCV conventions.

    Attributes:
        K: (3, 3) intrinsics in pixels.
        T_world_cam: (4, 4) pose of the optical frame (z forward, y down) in the world, metres.
        width_px, height_px: image size.
    """

    K: np.ndarray
    T_world_cam: np.ndarray
    width_px: int
    height_px: int

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 2) pixel coordinates (OpenCV convention)."""
        R, t = self.T_world_cam[:3, :3], self.T_world_cam[:3, 3]
        local = (np.asarray(points_world, dtype=np.float64) - t) @ R
        uv = local[:, :2] / local[:, 2:3]
        return uv @ self.K[:2, :2].T + self.K[:2, 2]


def opencv_camera(model: mujoco.MjModel, data: mujoco.MjData, camera: str, width_px: int,
                  height_px: int) -> PinholeCamera:
    """The OpenCV pinhole model of MuJoCo camera ``camera`` rendered at width_px x height_px.

    Uses the camera's pose in ``data`` (call mj_forward first) and its ``fovy``.
    """
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam < 0:
        raise KeyError(f"model has no camera named {camera!r}")
    if width_px <= 0 or height_px <= 0:
        raise ValueError(f"image size must be positive, got {width_px} x {height_px}")
    f = 0.5 * height_px / np.tan(np.deg2rad(model.cam_fovy[cam]) / 2)
    K = np.array([[f, 0.0, width_px / 2 - 0.5], [0.0, f, height_px / 2 - 0.5], [0.0, 0.0, 1.0]])
    R_world_cam = data.cam_xmat[cam].reshape(3, 3) @ R_OPTICAL_TO_MUJOCO
    return PinholeCamera(K, make_transform(R_world_cam, data.cam_xpos[cam].copy()), width_px, height_px)


def fovy_deg_from_intrinsics(fy_px: float, height_px: int) -> float:
    """MuJoCo's ``fovy`` (degrees) for a camera of focal length ``fy_px`` and image height."""
    return float(np.degrees(2 * np.arctan(0.5 * height_px / fy_px)))
