"""Scene pieces shared by the kit's simulations: a lit workspace with a table top, the external
tracker camera (Azure-Kinect-like), a ChArUco board for calibrating it, and simple occluders.

Render settings keep CPU rendering fast: no shadows, a skybox instead of a large environment,
an offscreen buffer just large enough for the tracker (1280 x 720).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ..geometry import quat_wxyz_from_matrix
from ..markers import CharucoSpec

__all__ = ["TrackerSpec", "new_scene", "look_at", "add_tracker_camera", "add_charuco_board", "add_occluder"]


@dataclass(frozen=True)
class TrackerSpec:
    """The external camera that tracks the marker cube (Azure Kinect colour camera, 16:9 mode).

    Attributes:
        width_px, height_px: image size; fovy_deg: vertical field of view (90 x 59 deg at 16:9).
        position_m: where it stands, world frame (the table top is z = 0); look_at_m: what it
            points at. The default is a tripod 0.6 m in front of the work area, 0.45 m above
            the table, looking down at about 30 deg.
    """

    width_px: int = 1280
    height_px: int = 720
    fovy_deg: float = 59.0
    position_m: tuple[float, float, float] = (0.0, -0.62, 0.45)
    look_at_m: tuple[float, float, float] = (0.0, 0.0, 0.12)


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Rotation (3, 3) of a MuJoCo camera at ``eye`` looking at ``target`` (its -z toward it, y up)."""
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    back = eye - target
    back = back / np.linalg.norm(back)
    right = np.cross(up, back)
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to 'up'")
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(back, right), back], axis=1)


def new_scene(*, timestep_s: float = 0.001, table: bool = True, name: str = "manipforce_scene",
              offscreen_px: tuple[int, int] = (1280, 800)) -> mujoco.MjSpec:
    """An empty workspace: lights, sky and (optionally) a table top at z = 0.

    ``offscreen_px`` (width, height) bounds what can be rendered; keep it no larger than needed:
    reading pixels back costs time in proportion to the whole (multisampled) buffer.
    """
    spec = mujoco.MjSpec()
    spec.modelname = name
    spec.option.timestep = timestep_s
    # The device's compliance controller is a set of damped joint springs: integrate the damping
    # implicitly (see sim/controller.py).
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.quality.shadowsize = 0
    spec.visual.global_.offwidth, spec.visual.global_.offheight = offscreen_px
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, width=256, height=256,
                     rgb1=[0.85, 0.88, 0.92], rgb2=[0.55, 0.6, 0.68])
    spec.worldbody.add_light(name="key", pos=[0.6, -0.6, 1.6], dir=[-0.4, 0.4, -1.0], diffuse=[0.7] * 3)
    spec.worldbody.add_light(name="fill", pos=[-0.6, 0.6, 1.4], dir=[0.4, -0.4, -1.0], diffuse=[0.4] * 3)
    if table:
        top = spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1.0, 1.0, 0.05],
                                      rgba=[0.52, 0.48, 0.43, 1])
        top.mass = 0.0
    return spec


def add_tracker_camera(spec: mujoco.MjSpec, tracker: TrackerSpec = TrackerSpec(), name: str = "tracker") -> None:
    """Add the fixed external tracker camera."""
    R = look_at(np.array(tracker.position_m), np.array(tracker.look_at_m))
    spec.worldbody.add_camera(name=name, pos=list(tracker.position_m), quat=list(quat_wxyz_from_matrix(R)),
                              fovy=tracker.fovy_deg)


def add_charuco_board(spec: mujoco.MjSpec, board: CharucoSpec, *, name: str = "charuco",
                      square_px: int = 256) -> None:
    """A rigid ChArUco board on a mocap body ``name``: move it by setting its mocap pose.

    The board's frame is OpenCV's board frame: origin at the top-left chessboard corner, x along
    the rows, y down the columns, z into the board (the printed side faces -z). Each square is
    ``square_px`` texels, a power of two, so every mipmap level of the texture keeps the square
    edges on texel boundaries (other sizes shift them when the GPU minifies the texture).
    """
    image = board.image(square_px / board.square_m)
    h, w = image.shape
    texture = spec.add_texture(name=f"{name}_tex", type=mujoco.mjtTexture.mjTEXTURE_2D, width=w, height=h, nchannel=3)
    texture.data = np.ascontiguousarray(np.repeat(image[:, :, None], 3, axis=2)).tobytes()
    material = spec.add_material(name=f"{name}_mat")
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"{name}_tex"
    body = spec.worldbody.add_body(name=name, mocap=True)
    size_x, size_y = board.size_m
    half_thickness = 0.002
    # MuJoCo draws a 2D texture on a box's +z face with columns along +x and row 0 at +y. Turned
    # 180 deg about x, that face looks along the board's -z, its columns run along board +x and
    # its rows along board +y: the picture lands exactly where OpenCV's board frame puts it.
    plate = body.add_geom(name=f"{name}_plate", type=mujoco.mjtGeom.mjGEOM_BOX,
                          pos=[size_x / 2, size_y / 2, half_thickness], size=[size_x / 2, size_y / 2, half_thickness],
                          quat=[0.0, 1.0, 0.0, 0.0], material=f"{name}_mat", rgba=[1, 1, 1, 1])
    plate.contype = plate.conaffinity = 0
    plate.mass = 0.0


def add_occluder(spec: mujoco.MjSpec, name: str, half_size_m=(0.04, 0.04, 0.12), rgba=(0.55, 0.35, 0.25, 1.0)) -> None:
    """A box on a mocap body (a passing hand, a bottle) that can hide markers from the tracker."""
    body = spec.worldbody.add_body(name=name, mocap=True, pos=[0.0, 0.0, -1.0])
    geom = body.add_geom(name=f"{name}_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half_size_m), rgba=list(rgba))
    geom.contype = geom.conaffinity = 0
    geom.mass = 0.0
