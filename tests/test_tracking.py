import numpy as np
import pytest

from manipforce_lite import tracking
from manipforce_lite.geometry import make_transform, matrix_from_rpy_deg, rotation_angle, rotation_about_axis
from manipforce_lite.hardware import load_hardware
from manipforce_lite.markers import CameraCalibration, calibrate_intrinsics, load_marker_layout, marker_corners
from manipforce_lite.sim.motions import WaypointMotion
from manipforce_lite.sim.tracker import TrackingRig, tracking_waypoints

LAYOUT = load_marker_layout()
HW = load_hardware()
K = np.array([[636.3, 0, 639.5], [0, 636.3, 359.5], [0, 0, 1.0]])
CAL = CameraCalibration.ideal(K, 1280, 720)


@pytest.fixture(scope="module")
def rig():
    with TrackingRig() as r:
        yield r


def _project(T_cam_points: np.ndarray, points: np.ndarray) -> np.ndarray:
    p = points @ T_cam_points[:3, :3].T + T_cam_points[:3, 3]
    return (p[:, :2] / p[:, 2:]) @ K[:2, :2].T + K[:2, 2]


def _synthetic_detections(T_cam_cube, ids, noise_px=0.0, seed=0):
    rng = np.random.default_rng(seed)
    return {i: _project(T_cam_cube @ LAYOUT.face(i).T_cube_face, marker_corners(LAYOUT.cube_marker_m))
            + rng.normal(size=(4, 2)) * noise_px for i in ids}


def _cube_pose(yaw_deg=30.0, tilt_deg=-35.0, distance=0.6):
    R = rotation_about_axis(np.array([1.0, 0, 0]), np.deg2rad(tilt_deg)) @ rotation_about_axis(
        np.array([0, 1.0, 0]), np.deg2rad(yaw_deg))
    return make_transform(R, np.array([0.02, -0.01, distance]))


def _visible(T_cam_cube, max_angle=65.0):
    return [f.marker_id for f in LAYOUT.faces if tracking._view_angle_deg(T_cam_cube @ f.T_cube_face) < max_angle]


def test_joint_pnp_recovers_an_exact_pose_from_perfect_corners():
    T = _cube_pose()
    ids = _visible(T)
    assert len(ids) >= 2
    obs = tracking.estimate_cube_pose(_synthetic_detections(T, ids), CAL, LAYOUT)
    assert obs
    assert set(obs.face_ids) == set(ids)
    assert np.allclose(obs.T_cam_cube, T, atol=1e-6)
    assert obs.reprojection_rms_px < 1e-4


def test_joint_pnp_beats_averaging_under_noise():
    errs = {"joint": [], "average": []}
    for seed in range(20):
        T = _cube_pose(yaw_deg=10 + 3 * seed, tilt_deg=-30)
        dets = _synthetic_detections(T, _visible(T), noise_px=0.2, seed=seed)
        for method in errs:
            obs = tracking.estimate_cube_pose(dets, CAL, LAYOUT, method=method, max_rms_px=5)
            errs[method].append(np.degrees(rotation_angle(obs.T_cam_cube[:3, :3].T @ T[:3, :3])))
    assert np.median(errs["joint"]) < np.median(errs["average"])


def test_a_flipped_face_does_not_fool_the_joint_fit():
    # A face nearly head-on plus two oblique ones: the head-on face alone flips easily.
    T = _cube_pose(yaw_deg=5, tilt_deg=-50)
    obs = tracking.estimate_cube_pose(_synthetic_detections(T, _visible(T), noise_px=0.15, seed=3), CAL, LAYOUT)
    assert np.degrees(rotation_angle(obs.T_cam_cube[:3, :3].T @ T[:3, :3])) < 0.5


def test_no_pose_reasons():
    assert tracking.estimate_cube_pose({}, CAL, LAYOUT).reason == "no cube face detected"
    # One face seen almost edge-on.
    T = make_transform(rotation_about_axis(np.array([0, 1.0, 0]), np.deg2rad(100)), np.array([0, 0, 0.6]))
    face = next(f.marker_id for f in LAYOUT.faces if 75 < tracking._view_angle_deg(T @ f.T_cube_face) < 89)
    miss = tracking.estimate_cube_pose(_synthetic_detections(T, [face]), CAL, LAYOUT)
    assert not miss
    assert "head-on" in miss.reason
    # Corners that fit no square (a misdetection, or a finger over a corner).
    T = _cube_pose()
    face = min(_visible(T), key=lambda i: tracking._view_angle_deg(T @ LAYOUT.face(i).T_cube_face))
    dets = _synthetic_detections(T, [face])
    dets[face] = dets[face] + [[4.0, 4.0], [0, 0], [0, 0], [0, 0]]
    miss = tracking.estimate_cube_pose(dets, CAL, LAYOUT)
    assert not miss
    assert miss.reason.startswith("reprojection RMS")
    assert miss.face_ids == (face,)
    with pytest.raises(ValueError, match="method"):
        tracking.estimate_cube_pose({}, CAL, LAYOUT, method="median")


def test_images_are_validated_before_opencv_sees_them():
    detector = tracking.MarkerDetector(LAYOUT.dictionary)
    with pytest.raises(ValueError, match="uint8"):
        detector.detect(np.zeros((720, 1280, 3)))
    with pytest.raises(ValueError, match=r"shape \(H, W\) or \(H, W, 3\)"):
        detector.detect(np.zeros((720, 1280, 4), np.uint8))
    assert detector.detect(np.full((720, 1280), 200, np.uint8)) == {}
    assert not tracking.estimate_cube_pose(np.zeros((720, 1280, 3), np.uint8), CAL, LAYOUT)


def test_edge_refinement_removes_the_corner_bias(rig):
    """Rendered markers: edge-refined corners sit within about a tenth of a pixel of the truth,
    closer than OpenCV's sub-pixel corners alone."""
    rig.device.place(make_transform(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.05, 0.3])), 0.06)
    image = rig.render()
    camera = rig.camera()
    T_world_cube = camera.T_world_cam @ rig.T_cam_cube()
    errs = {}
    for refine in (True, False):
        dets = tracking.MarkerDetector(LAYOUT.dictionary, refine_edges=refine).detect(image)
        for face in (i for i in dets if i < 5):
            T = T_world_cube @ LAYOUT.face(face).T_cube_face
            truth = camera.project(marker_corners(LAYOUT.cube_marker_m) @ T[:3, :3].T + T[:3, 3])
            errs[refine, face] = np.abs(dets[face] - truth).max()
    faces = {face for _, face in errs}
    assert len(faces) >= 2
    assert max(errs[True, f] for f in faces) < 0.15
    assert np.mean([errs[True, f] for f in faces]) < np.mean([errs[False, f] for f in faces])


def test_tracking_rendered_frames_meets_the_targets(rig):
    motion = WaypointMotion(tuple(tracking_waypoints(seed=1, n_waypoints=4)), hold_s=0.2, move_s=0.8)
    times = np.arange(0, motion.duration_s, 1 / 15)
    frames = rig.observe(times, motion, gripper_width_m=lambda t: 0.03 + 0.01 * t)
    cal = CameraCalibration.ideal(rig.camera().K, 1280, 720)
    err_t, err_r = [], []
    for dets, T in zip(frames.detections, frames.T_cam_cube):
        obs = tracking.estimate_cube_pose(dets, cal, LAYOUT)
        if obs:
            err_t.append(1000 * np.linalg.norm(obs.T_cam_cube[:3, 3] - T[:3, 3]))
            err_r.append(np.degrees(rotation_angle(obs.T_cam_cube[:3, :3].T @ T[:3, :3])))
    assert len(err_t) >= 0.8 * len(times)
    assert np.median(err_t) < 1.0
    assert np.percentile(err_t, 95) < 3.0
    assert np.median(err_r) < 0.3
    widths = [tracking.jaw_width(d, cal, LAYOUT, HW) for d in frames.detections]
    seen = [(w, w_true) for w, w_true in zip(widths, frames.width_m) if w is not None]
    assert seen
    assert np.median([abs(w - t) for w, t in seen]) < 0.001


def test_calibration_from_rendered_charuco_views(rig):
    views, _ = rig.charuco_views(10, seed=4)
    cal = calibrate_intrinsics(views, LAYOUT.charuco.board())
    K_true = rig.camera().K
    assert abs(cal.K[0, 0] / K_true[0, 0] - 1) < 0.005
    assert abs(cal.K[1, 1] / K_true[1, 1] - 1) < 0.005
    assert cal.rms_px < 0.5
    assert len(cal.per_view_rms_px) == len(cal.views_used)
    assert CameraCalibration.from_dict(cal.to_dict()).K.tolist() == cal.K.tolist()


def test_calibration_refuses_too_few_views():
    blank = [np.full((480, 640), 128, np.uint8)] * 6
    with pytest.raises(ValueError, match=r"only 0 usable views.*0 chessboard corners"):
        calibrate_intrinsics(blank, LAYOUT.charuco.board())
    with pytest.raises(ValueError, match=r"images\[1\] is \(320, 240\)"):
        calibrate_intrinsics([blank[0], np.zeros((240, 320), np.uint8)], LAYOUT.charuco.board())
    with pytest.raises(ValueError, match=r"images\[0\] must be uint8"):
        calibrate_intrinsics([np.zeros((480, 640))], LAYOUT.charuco.board())


def _trajectory(n=60, rate=30.0):
    t = np.arange(n) / rate
    poses = [make_transform(matrix_from_rpy_deg(np.array([10 * np.sin(s), 5 * s, 20 * s])),
                            np.array([0.1 * s, 0.05 * np.sin(2 * s), 0.6])) for s in t]
    return t, poses


class _Obs:
    def __init__(self, T):
        self.T_cam_cube = T

    def __bool__(self):
        return True


def test_refine_trajectory_rejects_fills_and_keeps_truth():
    t, poses = _trajectory()
    obs = [_Obs(T) for T in poses]
    obs[10] = _Obs(poses[10] @ make_transform(np.eye(3), np.array([0.05, 0, 0])))  # a 5 cm glitch
    for k in (20, 21, 22):                       # 0.1 s gap: filled
        obs[k] = tracking.NoCubePose("occluded")
    for k in range(35, 47):                      # 0.4 s gap: left empty
        obs[k] = None
    traj = tracking.refine_trajectory(t, obs, HW, smoothing_window=1)
    assert traj.rejected[10]
    assert traj.rejected.sum() == 1
    assert traj.filled[[10, 20, 21, 22]].all()
    assert not traj.valid[35:47].any()
    assert np.isnan(traj.positions_m[40]).all()
    truth = np.array([T @ HW.transform("cube", "tcp") for T in poses])
    ok = traj.valid
    assert np.abs(traj.positions_m[ok] - truth[ok, :3, 3]).max() < 2e-3  # filled frames: slerp of a smooth path
    measured = ok & ~traj.filled
    assert np.allclose(traj.positions_m[measured], truth[measured, :3, 3], atol=1e-9)
    smooth = tracking.refine_trajectory(t, obs, HW)
    assert np.allclose(np.einsum("nij,nik->njk", smooth.rotations[ok], smooth.rotations[ok]), np.eye(3), atol=1e-6)


def test_refine_trajectory_validates_input():
    t, poses = _trajectory(5)
    with pytest.raises(ValueError, match="must match"):
        tracking.refine_trajectory(t, [_Obs(T) for T in poses[:4]], HW)
    with pytest.raises(ValueError, match=r"times_s\[2\] <= times_s\[1\]"):
        tracking.refine_trajectory(np.array([0, 1, 1, 2, 3.0]), [_Obs(T) for T in poses], HW)


def test_jaw_width_from_synthetic_markers():
    T_cam_ft = make_transform(rotation_about_axis(np.array([1.0, 0, 0]), np.deg2rad(-120)), np.array([0, 0, 0.55]))
    T_cam_cube = T_cam_ft @ HW.transform("ft", "cube")
    width = 0.043
    R_face = np.array([[-1.0, 0, 0], [0, 0, 1.0], [0, 1.0, 0]])
    dets = {}
    for side, sign in (("left", -1), ("right", 1)):
        centre = LAYOUT.jaw_center_closed_m * [sign, 1, 1] + [sign * width / 2, 0, 0]
        dets[LAYOUT.jaw_ids[side]] = _project(T_cam_ft @ make_transform(R_face, centre), marker_corners(LAYOUT.jaw_marker_m))
    assert abs(tracking.jaw_width(dets, CAL, LAYOUT, HW, T_cam_cube) - width) < 1e-4
    assert abs(tracking.jaw_width(dets, CAL, LAYOUT, HW) - width) < 1e-4
    del dets[LAYOUT.jaw_ids["left"]]
    assert tracking.jaw_width(dets, CAL, LAYOUT, HW) is None  # one marker, no cube pose: unknown
    assert abs(tracking.jaw_width(dets, CAL, LAYOUT, HW, T_cam_cube) - width) < 5e-4  # coupled jaws: one is enough
    assert tracking.jaw_width({}, CAL, LAYOUT, HW, T_cam_cube) is None


def test_gripper_events():
    t = np.arange(0, 4, 1 / 30)
    w = np.interp(t, [0, 1, 1.3, 2.5, 2.8], [0.07, 0.07, 0.02, 0.02, 0.07])
    w[50:55] = np.nan  # unseen for a moment, while holding
    events = tracking.gripper_events(t, w)
    assert [kind for _, kind in events] == ["close", "open"]
    assert abs(events[0][0] - 1.0) < 0.05
    assert abs(events[1][0] - 2.5) < 0.05
    assert tracking.gripper_events(t, np.full_like(t, 0.05)) == []
