"""Marker-based wrist tracking: cube pose by one joint PnP, TCP pose, trajectory refinement,
gripper width from the jaw markers.

The paper tracks the handheld device with a 5-face ArUco cube seen by an external camera,
which stays accurate near surfaces where SLAM degrades. For one image, every visible face's
four corners x_i (known in the cube frame from hardware/markers.yaml) and their detections u_i
enter ONE pose estimate,

    T_cam_cube = argmin_T  sum_i || pi(K, T x_i) - u_i ||^2,

rather than an average of per-marker poses: corners from faces at different angles constrain
the rotation far better than any single planar marker, whose pose is ambiguous when seen
nearly head-on. Frames: poses are T_cam_<frame>, in the tracker camera's OpenCV optical frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from scipy.spatial.transform import Rotation

from .geometry import as_rotation_matrix, interpolate_poses, invert_transform, make_transform, rotation_angle
from .hardware import DeviceHardware
from .markers import CameraCalibration, MarkerLayout, as_gray_image, marker_corners

__all__ = ["refine_corners_by_edges", "MarkerDetector", "CubeObservation", "NoCubePose", "estimate_cube_pose", "tcp_pose",
           "jaw_width", "gripper_events", "TcpTrajectory", "refine_trajectory"]


def _bilinear(gray: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Intensities of float image ``gray`` at (..., 2) sub-pixel points (x, y), edge-clamped."""
    h, w = gray.shape
    x = np.clip(xy[..., 0], 0, w - 1.001)
    y = np.clip(xy[..., 1], 0, h - 1.001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    return ((1 - fx) * (1 - fy) * gray[y0, x0] + fx * (1 - fy) * gray[y0, x0 + 1]
            + (1 - fx) * fy * gray[y0 + 1, x0] + fx * fy * gray[y0 + 1, x0 + 1])


def _fit_edges(g: np.ndarray, c: np.ndarray, cells: int, n_samples: int):
    """(centre, direction) of each of the 4 sides, from dark-to-bright 50 % crossings."""
    lines = []
    for k in range(4):
        a, b = c[k], c[(k + 1) % 4]
        d = (b - a) / np.linalg.norm(b - a)
        n = np.array([d[1], -d[0]])  # outward for OpenCV's clockwise (image y down) corner order
        # A cell's width across this side: the marker's extent across it over the cell count
        # (a face seen obliquely has thin cells in one direction only).
        cell = -n @ (0.5 * (c[(k + 2) % 4] + c[(k + 3) % 4]) - a) / cells
        offsets = np.arange(-max(0.75, 0.45 * cell), max(1.0, 0.6 * cell) + 1e-9, 0.25)
        s = np.linspace(0.12, 0.88, n_samples)
        base = a + s[:, None] * (b - a)
        profile = _bilinear(g, base[:, None, :] + offsets[None, :, None] * n)
        # Extremes rather than the ends: the white margin is narrow, and the blurred edge of
        # whatever lies beyond it would drag an end-mean down and the crossing inward.
        inside = offsets < 0
        dark, bright = profile[:, inside].min(axis=1), profile[:, ~inside].max(axis=1)
        points = []
        for i in range(n_samples):
            if bright[i] - dark[i] < 20:  # no usable contrast (occluded, blurred away)
                continue
            level = 0.5 * (dark[i] + bright[i])
            # The last dark-to-bright crossing: the profile may enter the border's inner edge.
            above = profile[i] >= level
            rising = np.flatnonzero(~above[:-1] & above[1:])
            if len(rising) != 1:
                continue
            j = rising[0] + 1
            t = offsets[j - 1] + (level - profile[i, j - 1]) / (profile[i, j] - profile[i, j - 1]) * (
                offsets[j] - offsets[j - 1])
            points.append(base[i] + t * n)
        if len(points) < max(3, n_samples // 2):
            return None
        pts = np.array(points)
        centre = pts.mean(axis=0)
        lines.append((centre, np.linalg.svd(pts - centre)[2][0]))
    return lines


def refine_corners_by_edges(gray: np.ndarray, corners: np.ndarray, cells: int, *, n_samples: int = 16,
                            iterations: int = 2) -> np.ndarray:
    """Corners (4, 2) of one marker moved to the intersections of its four fitted border edges.

    OpenCV's corner refiners look at the corner itself, an L-shaped junction whose blurred image
    pulls the estimate outward by a few tenths of a pixel; at 50 px per marker that is a 1 %
    scale error, millimetres of depth at arm's length. Edges are unbiased: along each side the
    dark-to-bright 50 % crossing is found on ``n_samples`` profiles across it, a line is fitted
    to the crossings and neighbouring lines are intersected; a second pass re-samples along the
    refined sides. Profiles reach 45 % of a cell into the black border (``cells`` = cells across
    the marker, border included) and 60 % of a cell into the white margin. Returns the input
    unchanged when an edge has too little contrast (occlusion) or the result moved a corner by
    more than a cell.
    """
    g = gray.astype(np.float64)
    c0 = np.asarray(corners, dtype=np.float64)
    c = c0
    for _ in range(iterations):
        lines = _fit_edges(g, c, cells, n_samples)
        if lines is None:
            return c0
        refined = np.empty_like(c)
        for k in range(4):
            # Corner k is where the side ending at it (k-1 -> k) meets the side starting at it.
            (p1, d1), (p2, d2) = lines[k - 1], lines[k]
            A = np.array([d1, -d2]).T
            if abs(np.linalg.det(A)) < 1e-6:
                return c0
            refined[k] = p1 + np.linalg.solve(A, p2 - p1)[0] * d1
        c = refined
    if np.abs(c - c0).max() > np.mean(np.linalg.norm(c0 - np.roll(c0, -1, axis=0), axis=1)) / cells:
        return c0
    return c


class MarkerDetector:
    """ArUco detection with sub-pixel corners refined on the markers' edges (see
    :func:`refine_corners_by_edges`), which the tracking accuracy needs.

    :meth:`detect` returns {marker_id: (4, 2) corners}, OpenCV corner order, pixel coordinates.
    """

    def __init__(self, dictionary: cv2.aruco.Dictionary, *, refine_edges: bool = True):
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(dictionary, params)
        self._cells = dictionary.markerSize + 2
        self.refine_edges = refine_edges

    def detect(self, image: np.ndarray) -> dict[int, np.ndarray]:
        gray = as_gray_image(image)
        corners, ids, _ = self._detector.detectMarkers(gray)
        if ids is None or len(ids) == 0:
            return {}
        found = {}
        for i, c in zip(ids.reshape(-1), corners):
            c = np.asarray(c, dtype=np.float64).reshape(4, 2)
            found[int(i)] = refine_corners_by_edges(gray, c, self._cells) if self.refine_edges else c
        return found


@dataclass(frozen=True)
class CubeObservation:
    """A cube pose from one image.

    Attributes:
        T_cam_cube: (4, 4) cube frame in the camera's optical frame, metres.
        reprojection_rms_px: RMS distance between detected and reprojected corners.
        face_ids: the marker faces used.
    """

    T_cam_cube: np.ndarray
    reprojection_rms_px: float
    face_ids: tuple[int, ...]

    def __bool__(self) -> bool:
        return True


@dataclass(frozen=True)
class NoCubePose:
    """Why an image gave no cube pose; falsy, so ``if obs:`` separates poses from misses."""

    reason: str
    face_ids: tuple[int, ...] = ()

    def __bool__(self) -> bool:
        return False


def _cube_points(layout: MarkerLayout, face_ids) -> np.ndarray:
    corners = marker_corners(layout.cube_marker_m)
    return np.concatenate([corners @ layout.face(i).T_cube_face[:3, :3].T + layout.face(i).T_cube_face[:3, 3]
                           for i in face_ids])


def _pose_from_rt(rvec, tvec) -> np.ndarray:
    return make_transform(cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0], np.asarray(tvec).reshape(3))


def _marker_pose_solutions(corners_px: np.ndarray, marker_m: float, calibration: CameraCalibration) -> list[np.ndarray]:
    """Both IPPE poses T_cam_marker of one square marker, the better fitting first.

    A planar square seen at a moderate angle has two poses that reproject almost equally well
    (the marker "flips"); which one is right only the other faces can tell.
    """
    ok, rvecs, tvecs, errors = cv2.solvePnPGeneric(marker_corners(marker_m), corners_px, calibration.K,
                                                   calibration.dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok:
        raise cv2.error("IPPE failed")
    order = np.argsort(np.asarray(errors).reshape(-1))
    return [_pose_from_rt(rvecs[k], tvecs[k]) for k in order]


def _single_marker_pose(corners_px: np.ndarray, marker_m: float, calibration: CameraCalibration) -> np.ndarray:
    """T_cam_marker of one square marker: the better of its two IPPE solutions."""
    return _marker_pose_solutions(corners_px, marker_m, calibration)[0]


def _average_poses(poses: list[np.ndarray]) -> np.ndarray:
    """Mean translation and chordal-mean rotation (SVD projection of the mean matrix)."""
    U, _, Vt = np.linalg.svd(np.mean([T[:3, :3] for T in poses], axis=0))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return make_transform(R, np.mean([T[:3, 3] for T in poses], axis=0))


def _view_angle_deg(T_cam_face: np.ndarray) -> float:
    """Angle between a face's outward normal and the direction back to the camera."""
    ray = T_cam_face[:3, 3] / np.linalg.norm(T_cam_face[:3, 3])
    return float(np.degrees(np.arccos(np.clip(-ray @ T_cam_face[:3, 2], -1, 1))))


def _face_rms(T: np.ndarray, face_ids, detections, layout: MarkerLayout, calibration: CameraCalibration) -> dict:
    points = _cube_points(layout, face_ids)
    projected, _ = cv2.projectPoints(points, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], calibration.K, calibration.dist)
    err = np.linalg.norm(projected.reshape(-1, 4, 2) - np.stack([detections[i] for i in face_ids]), axis=2)
    return {i: float(np.sqrt(np.mean(e ** 2))) for i, e in zip(face_ids, err)}


def _refine(T0: np.ndarray, face_ids, detections, layout: MarkerLayout, calibration: CameraCalibration) -> np.ndarray:
    object_points = _cube_points(layout, face_ids)
    image_points = np.concatenate([detections[i] for i in face_ids])
    rvec, tvec = cv2.Rodrigues(T0[:3, :3])[0], T0[:3, 3].reshape(3, 1).copy()
    rvec, tvec = cv2.solvePnPRefineLM(object_points, image_points, calibration.K, calibration.dist, rvec, tvec)
    return _pose_from_rt(rvec, tvec)


def _average_fit(solutions: dict, seen: tuple, layout: MarkerLayout, max_face_angle_deg: float):
    """The naive pose: each face's first planar solution as a cube pose, averaged over the faces
    seen near enough to head-on (judged from the most head-on one); None if none is."""
    candidates = {i: sol[0] @ invert_transform(layout.face(i).T_cube_face) for i, sol in solutions.items()}
    head_on = min(seen, key=lambda i: _view_angle_deg(solutions[i][0]))
    faces = [i for i in seen if _view_angle_deg(candidates[head_on] @ layout.face(i).T_cube_face) <= max_face_angle_deg]
    return (_average_poses([candidates[i] for i in faces]), faces) if faces else None


def _joint_fit(solutions: dict, seen: tuple, detections: dict, layout: MarkerLayout, calibration: CameraCalibration,
               max_face_angle_deg: float, face_outlier_px: float):
    """Every face's two planar solutions seed a joint fit over the usable faces; the fit that
    explains the most faces, then with the smallest error, wins (what makes several faces robust
    where one alone flips). (T_cam_cube, faces), or None without a usable face."""
    best = None
    for i, sol in solutions.items():
        for T_cam_face in sol:
            T0 = T_cam_face @ invert_transform(layout.face(i).T_cube_face)
            usable = [j for j in seen if _view_angle_deg(T0 @ layout.face(j).T_cube_face) <= max_face_angle_deg]
            if not usable:
                continue
            T, usable = _drop_outlier_faces(_refine(T0, usable, detections, layout, calibration), usable, detections,
                                            layout, calibration, face_outlier_px)
            rms = _face_rms(T, usable, detections, layout, calibration)
            key = (-len(usable), float(np.sqrt(np.mean(np.square(list(rms.values()))))))
            if best is None or key < best[0]:
                best = (key, T, usable)
    return None if best is None else (best[1], best[2])


def _drop_outlier_faces(T: np.ndarray, usable: list, detections: dict, layout: MarkerLayout,
                        calibration: CameraCalibration, face_outlier_px: float) -> tuple[np.ndarray, list]:
    """Drop, one at a time, a face reprojecting worse than ``face_outlier_px`` and three times the
    others (a corner hidden by the hand, a misdetection), refitting after each."""
    usable = list(usable)
    while len(usable) > 1:
        rms = _face_rms(T, usable, detections, layout, calibration)
        worst = max(usable, key=rms.get)
        others = np.median([rms[j] for j in usable if j != worst])
        if rms[worst] <= max(face_outlier_px, 3 * others):
            break
        usable.remove(worst)
        T = _refine(T, usable, detections, layout, calibration)
    return T, usable


def estimate_cube_pose(image: np.ndarray | dict[int, np.ndarray], calibration: CameraCalibration,
                       layout: MarkerLayout, *, detector: MarkerDetector | None = None, method: str = "joint",
                       max_rms_px: float = 1.0, max_face_angle_deg: float = 65.0,
                       face_outlier_px: float = 0.8) -> CubeObservation | NoCubePose:
    """The cube's pose in one image (or in detections already made from it).

    Args:
        image: (H, W) or (H, W, 3) uint8, or the output of :meth:`MarkerDetector.detect`.
        calibration: the tracker's intrinsics.
        layout: the marker layout (cube faces and sizes).
        detector: reuse one across frames; default: a new one.
        method: ``"joint"``: one Levenberg-Marquardt PnP over every usable face's corners;
            ``"average"``: per-marker poses averaged (the naive way, for comparison).
        max_rms_px: a pose whose corners reproject worse than this is refused.
        max_face_angle_deg: faces seen farther than this from head-on are left out: their
            corners are foreshortened and poorly located. If it leaves no face, the image is
            refused (a lone grazing face's pose is ambiguous).
        face_outlier_px: after the fit, a face reprojecting worse than this and three times
            the others (a corner hidden by the hand, a misdetection) is dropped and the fit redone.

    Returns:
        :class:`CubeObservation`, or a falsy :class:`NoCubePose` naming the reason. (A bare
        ``None`` would lose the reason; ``if obs:`` works for both.)
    """
    if method not in ("joint", "average"):
        raise ValueError(f"method must be 'joint' or 'average', got {method!r}")
    detections = image if isinstance(image, dict) else (detector or MarkerDetector(layout.dictionary)).detect(image)
    seen = tuple(sorted(i for i in detections if i in {f.marker_id for f in layout.faces}))
    if not seen:
        return NoCubePose("no cube face detected")
    try:
        solutions = {i: _marker_pose_solutions(detections[i], layout.cube_marker_m, calibration) for i in seen}
    except cv2.error:
        return NoCubePose("PnP failed on a detected face", seen)
    if method == "average":
        fit = _average_fit(solutions, seen, layout, max_face_angle_deg)
    else:
        fit = _joint_fit(solutions, seen, detections, layout, calibration, max_face_angle_deg, face_outlier_px)
    if fit is None:
        return NoCubePose(f"faces {seen} all seen more than {max_face_angle_deg:.0f} deg from head-on", seen)
    T, faces = fit
    rms = _face_rms(T, faces, detections, layout, calibration)
    total = float(np.sqrt(np.mean(np.square(list(rms.values())))))
    if total > max_rms_px:
        return NoCubePose(f"reprojection RMS {total:.2f} px > {max_rms_px} px", tuple(faces))
    return CubeObservation(T, total, tuple(faces))


def tcp_pose(T_cam_cube: np.ndarray, hardware: DeviceHardware, cube_frame: str = "cube") -> np.ndarray:
    """T_cam_tcp = T_cam_cube @ T_cube_tcp, the CAD transform from hardware/frames.yaml."""
    return np.asarray(T_cam_cube) @ hardware.transform(cube_frame, "tcp")


def jaw_width(detections: dict[int, np.ndarray], calibration: CameraCalibration, layout: MarkerLayout,
              hardware: DeviceHardware, T_cam_cube: np.ndarray | None = None) -> float | None:
    """Gripper opening (metres) from the jaw markers, or None when they do not tell it.

    Each jaw marker rides with its fingertip pad, so the opening is the markers' separation
    along the ft frame's x axis minus the separation at zero opening (2 x ``center_closed_m[0]``).
    With the cube pose known, the separation is measured along that axis, and one marker is
    enough: the jaws are coupled (rack and pinion), each pad sits ``center_closed_m[0]`` plus
    half the opening off the ft frame's y-z plane. Without the cube pose both markers are needed
    and the distance between their centres is used (exact while the jaws stay parallel).
    """
    left, right = layout.jaw_ids["left"], layout.jaw_ids["right"]
    seen = [i for i in (left, right) if i in detections]
    closed = 2 * layout.jaw_center_closed_m[0]
    centres = {i: _single_marker_pose(detections[i], layout.jaw_marker_m, calibration)[:3, 3] for i in seen}
    if T_cam_cube is None:
        if len(seen) < 2:
            return None
        return float(np.linalg.norm(centres[right] - centres[left]) - closed)
    if not seen:
        return None
    T_ft_cam = np.linalg.inv(np.asarray(T_cam_cube) @ hardware.transform(layout.cube_frame, "ft"))
    # Opening from each seen pad's offset along the ft x axis (right pad at +x, left at -x).
    x_ft = {i: (T_ft_cam[:3, :3] @ centres[i] + T_ft_cam[:3, 3])[0] for i in seen}
    half = [x_ft[right]] if right in x_ft else []
    half += [-x_ft[left]] if left in x_ft else []
    return float(2 * np.mean(half) - closed)


def gripper_events(times_s: np.ndarray, widths_m: np.ndarray, *, speed_m_s: float = 0.03,
                   min_change_m: float = 0.01, median_window: int = 5) -> list[tuple[float, str]]:
    """Open/close events from a width track (NaN where unseen), as the paper reads them from the
    jaw markers' velocity: after a running median over ``median_window`` seen frames (one bad
    detection is not an event), a run of frames closing (opening) faster than ``speed_m_s``
    whose total change exceeds ``min_change_m`` is one "close" ("open") event, stamped at its start."""
    t = np.asarray(times_s, dtype=np.float64)
    w = np.asarray(widths_m, dtype=np.float64)
    if t.shape != w.shape:
        raise ValueError(f"times_s {t.shape} and widths_m {w.shape} must match")
    seen = np.isfinite(w)
    t, w = t[seen], w[seen]
    if len(t) < 2:
        return []
    half = median_window // 2
    w = np.array([np.median(w[max(0, k - half):k + half + 1]) for k in range(len(w))])
    speed = np.diff(w) / np.diff(t)
    direction = np.where(speed > speed_m_s, 1, np.where(speed < -speed_m_s, -1, 0))
    events = []
    k = 0
    while k < len(direction):
        if direction[k] == 0:
            k += 1
            continue
        end = k
        while end + 1 < len(direction) and direction[end + 1] == direction[k]:
            end += 1
        if abs(w[end + 1] - w[k]) >= min_change_m:
            events.append((float(t[k]), "open" if direction[k] > 0 else "close"))
        k = end + 1
    return events


@dataclass(frozen=True)
class TcpTrajectory:
    """A refined TCP track on the tracker's clock.

    Attributes:
        times_s: (N,). positions_m: (N, 3); rotations: (N, 3, 3): T_cam_tcp (NaN where invalid).
        valid: (N,) a pose exists (measured or filled). filled: (N,) it was interpolated.
        rejected: (N,) a measurement existed but was thrown out as an outlier.
    """

    times_s: np.ndarray
    positions_m: np.ndarray
    rotations: np.ndarray
    valid: np.ndarray
    filled: np.ndarray
    rejected: np.ndarray


def _outliers(t: np.ndarray, P: np.ndarray, R: np.ndarray, measured: np.ndarray, window: int, max_jump_m: float,
              max_jump_deg: float) -> np.ndarray:
    """(N,) True where a measured pose lies farther than the limits from a straight-line
    (constant velocity) fit of its measured neighbours, ``window`` frames each side: positions
    directly, rotations as rotation vectors about the neighbours' mean rotation."""
    n = len(t)
    rejected = np.zeros(n, bool)
    for k in np.flatnonzero(measured):
        nb = [j for j in range(max(0, k - window), min(n, k + window + 1)) if j != k and measured[j]]
        if len(nb) < 3:
            continue
        dt = t[nb] - t[k]
        A = np.stack([np.ones_like(dt), dt], axis=1)
        p_fit = np.linalg.lstsq(A, P[nb], rcond=None)[0][0]
        R_ref = _average_poses([make_transform(R[j], P[j]) for j in nb])[:3, :3]
        r_nb = Rotation.from_matrix(np.einsum("ji,njk->nik", R_ref, R[nb])).as_rotvec()
        r_fit = np.linalg.lstsq(A, r_nb, rcond=None)[0][0]
        R_fit = R_ref @ Rotation.from_rotvec(r_fit).as_matrix()
        angle = np.degrees(rotation_angle(R_fit.T @ R[k]))
        rejected[k] = np.linalg.norm(P[k] - p_fit) > max_jump_m or angle > max_jump_deg
    return rejected


def _fill_gaps(t: np.ndarray, P: np.ndarray, R: np.ndarray, good: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Fill (in place) the frames between two good ones at most ``max_gap_s`` apart by linear
    position and slerp rotation interpolation; (N,) True where filled."""
    filled = np.zeros(len(t), bool)
    idx = np.flatnonzero(good)
    for a, b in zip(idx[:-1], idx[1:]):
        if b - a > 1 and t[b] - t[a] <= max_gap_s:
            inner = np.arange(a + 1, b)
            P[inner], R[inner] = interpolate_poses(t[[a, b]], P[[a, b]], R[[a, b]], t[inner])
            filled[inner] = True
    return filled


def _smooth(P: np.ndarray, R: np.ndarray, valid: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Centred moving average of positions and chordal mean of rotations over ``window`` frames,
    only over valid frames."""
    P_s, R_s = P.copy(), R.copy()
    half = window // 2
    n = len(P)
    for k in np.flatnonzero(valid):
        nb = [j for j in range(max(0, k - half), min(n, k + half + 1)) if valid[j]]
        T = _average_poses([make_transform(R[j], P[j]) for j in nb])
        P_s[k], R_s[k] = T[:3, 3], T[:3, :3]
    return P_s, R_s


def refine_trajectory(times_s: np.ndarray, observations, hardware: DeviceHardware, *,
                      max_jump_m: float = 0.01, max_jump_deg: float = 5.0, outlier_window: int = 5,
                      max_gap_s: float = 0.2, smoothing_window: int = 3) -> TcpTrajectory:
    """Turn per-frame cube observations into a TCP trajectory.

    Steps, each with its parameter:

    1. **Outliers** (``max_jump_m`` = 10 mm, ``max_jump_deg`` = 5 deg, ``outlier_window`` = 5
       frames each side): a pose farther than that from a constant-velocity fit of its measured
       neighbours is rejected. Hands accelerate little over 1/3 s, so a real pose stays within
       a millimetre or two of the fit while a flipped or misdetected cube lands centimetres off.
    2. **Gaps** (``max_gap_s`` = 0.2 s): missing or rejected frames between two valid ones no
       farther apart are filled by linear position and slerp rotation interpolation; longer
       gaps stay invalid (NaN): inventing 0.2 s of motion would invent actions.
    3. **Smoothing** (``smoothing_window`` = 3 frames, centred; 1 turns it off): moving average
       of positions and chordal mean of rotations, only over valid frames. At 30 Hz three
       frames cost no visible lag and halve the jitter.

    Args:
        times_s: (N,) strictly increasing frame times.
        observations: N items, each a CubeObservation or a falsy miss (NoCubePose or None).
        hardware: for the cube-to-TCP transform.
    """
    t = np.asarray(times_s, dtype=np.float64)
    if t.ndim != 1 or len(t) != len(observations):
        raise ValueError(f"times_s (N,) and observations must match, got {t.shape} and {len(observations)}")
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0))
        raise ValueError(f"times_s must be strictly increasing; times_s[{i + 1}] <= times_s[{i}]")
    for name, value in (("outlier_window", outlier_window), ("smoothing_window", smoothing_window)):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    n = len(t)
    P = np.full((n, 3), np.nan)
    R = np.full((n, 3, 3), np.nan)
    measured = np.zeros(n, bool)
    for k, obs in enumerate(observations):
        if obs:
            T = tcp_pose(obs.T_cam_cube, hardware)
            P[k], R[k], measured[k] = T[:3, 3], T[:3, :3], True

    rejected = _outliers(t, P, R, measured, outlier_window, max_jump_m, max_jump_deg)
    good = measured & ~rejected
    P[~good], R[~good] = np.nan, np.nan
    filled = _fill_gaps(t, P, R, good, max_gap_s)
    valid = good | filled
    if smoothing_window > 1:
        P, R = _smooth(P, R, valid, smoothing_window)
    if valid.any():
        as_rotation_matrix(R[valid], "refined rotations", atol=1e-6)
    return TcpTrajectory(t, P, R, valid, filled, rejected)
