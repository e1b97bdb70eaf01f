"""The external tracking rig in simulation: the device on a table, an Azure-Kinect-like camera on
a tripod, a ChArUco board to calibrate it and an occluder to get in its way.

It produces what a real tracking session produces, images, together with what a real session
cannot have: the truth (the camera's exact intrinsics and pose, the cube's and TCP's poses, the
jaw opening), so calibration and tracking can be scored.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from ..geometry import make_transform, matrix_from_rpy_deg
from ..hardware import DeviceHardware, load_hardware
from ..markers import MarkerLayout, load_marker_layout
from ..tracking import MarkerDetector
from .cameras import PinholeCamera, opencv_camera
from .device import FINGERTIP_END_M, Device, add_device
from .scene import TrackerSpec, add_charuco_board, add_occluder, add_tracker_camera, new_scene

__all__ = ["TrackedFrames", "TrackingRig", "tracking_waypoints"]

_AWAY = make_transform(np.eye(3), np.array([5.0, 5.0, -2.0]))  # parks a mocap body out of sight


@dataclass
class TrackedFrames:
    """What the tracker saw along a path, with the truth to score it.

    Attributes:
        times_s: (N,) frame times. detections: N dicts {marker_id: (4, 2) corners}.
        T_cam_cube: (N, 4, 4) true cube poses in the tracker's optical frame.
        width_m: (N,) true gripper openings. occluded: (N,) the occluder was in the way.
        images: a few frames kept for display, {frame index: (H, W, 3) uint8}.
    """

    times_s: np.ndarray
    detections: list[dict]
    T_cam_cube: np.ndarray
    width_m: np.ndarray
    occluded: np.ndarray
    images: dict[int, np.ndarray] = field(default_factory=dict)


class TrackingRig:
    """Device + tracker + board + occluder, with a renderer for the tracker's view.

    Use as a context manager (or call :meth:`close`) so the GL context is released.

    Args:
        tracker: the tracker camera's placement and image size.
        hardware, layout: device description (default: the kit's hardware/ files).
    """

    def __init__(self, tracker: TrackerSpec = TrackerSpec(), hardware: DeviceHardware | None = None,
                 layout: MarkerLayout | None = None):
        self.tracker = tracker
        self.hardware = hardware or load_hardware()
        self.layout = layout or load_marker_layout()
        spec = new_scene(name="manipforce_tracking")
        add_tracker_camera(spec, tracker)
        add_charuco_board(spec, self.layout.charuco)
        add_occluder(spec, "occluder")
        # Pointing down with the cube toward the tracker: the device's "home" pose.
        add_device(spec, make_transform(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 0.3])),
                   hardware=self.hardware, markers=self.layout)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.device = Device(self.model, self.data)
        self._board = self._mocap("charuco")
        self._occluder = self._mocap("occluder")
        self._renderer = mujoco.Renderer(self.model, tracker.height_px, tracker.width_px)
        self.place_board(None)
        self.place_occluder(None)

    def _mocap(self, body: str) -> int:
        return int(self.model.body_mocapid[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, body)])

    def _set_mocap(self, index: int, T: np.ndarray) -> None:
        self.data.mocap_pos[index] = T[:3, 3]
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T[:3, :3]).reshape(9))
        self.data.mocap_quat[index] = quat

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> "TrackingRig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- truth ---
    def camera(self) -> PinholeCamera:
        """The tracker's exact pinhole model (what calibration should recover)."""
        mujoco.mj_forward(self.model, self.data)
        return opencv_camera(self.model, self.data, "tracker", self.tracker.width_px, self.tracker.height_px)

    def T_cam_cube(self) -> np.ndarray:
        """True pose of the cube in the tracker's optical frame."""
        T_world_cube = self.device.ft_pose() @ self.hardware.transform("ft", self.layout.cube_frame)
        return np.linalg.inv(self.camera().T_world_cam) @ T_world_cube

    # --- posing things ---
    def place_board(self, T_world_board: np.ndarray | None) -> None:
        """Put the ChArUco board at a pose (OpenCV board frame), or out of sight with None."""
        self._set_mocap(self._board, _AWAY if T_world_board is None else np.asarray(T_world_board))
        mujoco.mj_forward(self.model, self.data)

    def place_occluder(self, T_world: np.ndarray | None) -> None:
        self._set_mocap(self._occluder, _AWAY if T_world is None else np.asarray(T_world))
        mujoco.mj_forward(self.model, self.data)

    def render(self) -> np.ndarray:
        """(H, W, 3) uint8 image of the tracker camera."""
        self._renderer.update_scene(self.data, camera="tracker")
        return self._renderer.render().copy()

    def observe(self, times_s: np.ndarray, device_pose: Callable[[float], np.ndarray], *,
                gripper_width_m: Callable[[float], float] | None = None,
                occlusion_s: tuple[float, float] | None = None, detector: MarkerDetector | None = None,
                keep_images: tuple[int, ...] = ()) -> TrackedFrames:
        """Render and detect every frame of a path (kinematically placed, no dynamics).

        Args:
            times_s: (N,) frame times, e.g. ``np.arange(0, T, 1 / 30)``.
            device_pose: t -> T_world_ft. gripper_width_m: t -> opening in metres.
            occlusion_s: (start, end): a box sweeps across the line of sight between the tracker
                and the cube, as a passing hand would.
            keep_images: frame indices whose images are kept for display.
        """
        detector = detector or MarkerDetector(self.layout.dictionary)
        times_s = np.asarray(times_s, dtype=np.float64)
        detections, poses, widths, occluded, images = [], [], [], [], {}
        for k, t in enumerate(times_s):
            self.device.place(device_pose(t), None if gripper_width_m is None else gripper_width_m(t))
            hidden = occlusion_s is not None and occlusion_s[0] <= t <= occlusion_s[1]
            if hidden:
                phase = (t - occlusion_s[0]) / max(occlusion_s[1] - occlusion_s[0], 1e-9)
                cam_pos = self.camera().T_world_cam[:3, 3]
                cube = (self.device.ft_pose() @ self.hardware.transform("ft", self.layout.cube_frame))[:3, 3]
                across = np.cross(cube - cam_pos, [0.0, 0.0, 1.0])
                across /= np.linalg.norm(across)
                centre = 0.6 * cube + 0.4 * cam_pos + across * 0.12 * (2 * phase - 1)
                self.place_occluder(make_transform(np.eye(3), centre))
            else:
                self.place_occluder(None)
            image = self.render()
            if k in keep_images:
                images[k] = image
            detections.append(detector.detect(image))
            poses.append(self.T_cam_cube())
            widths.append(self.device.gripper_width())
            occluded.append(hidden)
        self.place_occluder(None)
        return TrackedFrames(times_s, detections, np.array(poses), np.array(widths), np.array(occluded), images)

    def charuco_views(self, n_views: int, seed: int, *, distance_m=(0.4, 0.75), max_tilt_deg: float = 45.0,
                      max_roll_deg: float = 30.0) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Images of the board held at ``n_views`` random poses in front of the tracker, with the
        device parked out of view; returns (images, T_world_board poses). Tilted views are what
        make the focal length observable; spreading the board over the image fixes the
        principal point and distortion."""
        rng = np.random.default_rng(seed)
        cam = self.camera()
        saved = self.device.ft_pose()
        self.device.place(_AWAY)
        size_x, size_y = self.layout.charuco.size_m
        images, poses = [], []
        for _ in range(n_views):
            depth = rng.uniform(*distance_m)
            R_cam_board = matrix_from_rpy_deg(np.array([rng.uniform(-max_tilt_deg, max_tilt_deg),
                                                        rng.uniform(-max_tilt_deg, max_tilt_deg),
                                                        rng.uniform(-max_roll_deg, max_roll_deg)]))
            centre_cam = np.array([rng.uniform(-0.25, 0.25) * depth, rng.uniform(-0.15, 0.15) * depth, depth])
            R = cam.T_world_cam[:3, :3] @ R_cam_board
            centre = cam.T_world_cam[:3, :3] @ centre_cam + cam.T_world_cam[:3, 3]
            T = make_transform(R, centre - R @ np.array([size_x / 2, size_y / 2, 0.0]))
            self.place_board(T)
            images.append(self.render())
            poses.append(T)
        self.place_board(None)
        self.device.place(saved)
        return images, poses


def tracking_waypoints(seed: int, n_waypoints: int = 8) -> list[np.ndarray]:
    """Poses T_world_ft of a demonstration-like path in front of the tracker (0.4-0.8 m away):
    high near the camera, down to the table with the fingertips 3-8 mm above it (the close-
    contact poses where SLAM fails), sliding, turning (+-50 deg yaw), tilting (+-25 deg), and
    back, so every face of the cube is seen head-on and edge-on at some point."""
    rng = np.random.default_rng(seed)
    poses = []
    for k in range(n_waypoints):
        close_contact = k % 3 == 1
        x = rng.uniform(-0.12, 0.12)
        y = rng.uniform(-0.05, 0.05) if close_contact else rng.uniform(-0.12, 0.3)
        z = FINGERTIP_END_M + rng.uniform(0.003, 0.008) if close_contact else rng.uniform(0.26, 0.38)
        tilt = 0.0 if close_contact else 25.0
        rpy = np.array([rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt), rng.uniform(-50, 50)])
        poses.append(make_transform(matrix_from_rpy_deg(rpy) @ np.diag([1.0, -1.0, -1.0]), np.array([x, y, z])))
    return poses
