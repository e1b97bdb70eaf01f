import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from manipforce_lite import geometry as g
from conftest import rotations, vectors

trajectories = st.lists(st.tuples(rotations, vectors), min_size=2, max_size=12)


@given(rotations)
def test_rotation_6d_round_trip(R):
    assert np.allclose(g.matrix_from_rotation_6d(g.rotation_6d_from_matrix(R)), R, atol=1e-9)


@given(st.lists(st.floats(-3, 3, allow_nan=False), min_size=6, max_size=6))
def test_gram_schmidt_always_gives_a_rotation(values):
    a, b = np.array(values[:3]), np.array(values[3:])
    assume(np.linalg.norm(a) > 1e-3 and np.linalg.norm(np.cross(a, b)) > 1e-3 * np.linalg.norm(a))
    R = g.matrix_from_rotation_6d(np.array(values))
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R[:, 0], a / np.linalg.norm(a))  # the first column keeps the first vector's direction


def test_rotation_6d_is_first_two_columns():
    R = g.rotation_about_axis(np.array([0.3, -0.2, 0.9]), 1.1)
    assert np.allclose(g.rotation_6d_from_matrix(R), np.concatenate([R[:, 0], R[:, 1]]))


@given(vectors, st.floats(-4, 4, allow_nan=False))
def test_the_unchecked_rotation_about_a_unit_axis_is_rotation_about_axis(v, angle):
    assume(np.linalg.norm(v) > 1e-3)
    u = v / np.linalg.norm(v)
    assert np.allclose(g.rotation_about_unit_axis(u, angle), g.rotation_about_axis(u, angle), atol=1e-12)


def test_parallel_6d_raises():
    with pytest.raises(ValueError, match="parallel"):
        g.matrix_from_rotation_6d(np.array([1.0, 0, 0, 2.0, 0, 0]))


@given(rotations)
def test_quaternion_and_rpy_round_trips(R):
    assert np.allclose(g.matrix_from_quat_wxyz(g.quat_wxyz_from_matrix(R)), R, atol=1e-9)
    assert g.quat_wxyz_from_matrix(R)[0] >= 0
    # Within 1e-9 of gimbal lock (pitch 90 deg) the angles are ill-conditioned and the round trip
    # keeps R to a few 1e-9 only (hypothesis found one at 2e-9): far below what frames.yaml needs.
    assert np.allclose(g.matrix_from_rpy_deg(g.rpy_deg_from_matrix(R)), R, atol=1e-7)


def test_rpy_convention_is_fixed_axes_xyz():
    Rx = g.rotation_about_axis(np.array([1.0, 0, 0]), np.deg2rad(10))
    Ry = g.rotation_about_axis(np.array([0, 1.0, 0]), np.deg2rad(20))
    Rz = g.rotation_about_axis(np.array([0, 0, 1.0]), np.deg2rad(30))
    assert np.allclose(g.matrix_from_rpy_deg(np.array([10.0, 20, 30])), Rz @ Ry @ Rx)


@given(rotations, vectors)
def test_transform_inverse(R, p):
    T = g.make_transform(R, p)
    assert np.allclose(g.invert_transform(T) @ T, np.eye(4), atol=1e-9)
    assert np.allclose(g.transform_points(T, np.zeros(3)), p)


@settings(max_examples=50)
@given(trajectories)
def test_deltas_integrate_back_to_the_poses(poses):
    R = np.stack([r for r, _ in poses])
    p = np.stack([q for _, q in poses])
    dp, dR = g.pose_deltas(p, R)
    p2, R2 = g.integrate_pose_deltas(p[0], R[0], dp, dR)
    assert np.allclose(p2, p, atol=1e-9)
    assert np.allclose(R2, R, atol=1e-9)


@settings(max_examples=50)
@given(trajectories, rotations, vectors)
def test_deltas_are_invariant_to_a_world_frame_change(poses, R_w, p_w):
    R = np.stack([r for r, _ in poses])
    p = np.stack([q for _, q in poses])
    dp, dR = g.pose_deltas(p, R)
    dp2, dR2 = g.pose_deltas(p @ R_w.T + p_w, R_w @ R)
    assert np.allclose(dp2, dp, atol=1e-9)
    assert np.allclose(dR2, dR, atol=1e-9)


def test_delta_is_expressed_in_the_current_tcp_frame():
    # The TCP faces along world -y; a step of 1 cm along world -y is +1 cm along its own z.
    R0 = g.matrix_from_rpy_deg(np.array([90.0, 0, 0]))
    dp, dR = g.pose_deltas(np.array([[0, 0, 0], [0, -0.01, 0.0]]), np.stack([R0, R0]))
    assert np.allclose(dp, [[0, 0, 0.01]])
    assert np.allclose(dR, np.eye(3))


@given(rotations, vectors, rotations, vectors, rotations, vectors)
def test_delta_composition(R0, p0, R1, p1, R2, p2):
    # The delta over two steps equals the composition of the single-step deltas.
    dp, dR = g.pose_deltas(np.stack([p0, p1, p2]), np.stack([R0, R1, R2]))
    dp_02, dR_02 = g.pose_deltas(np.stack([p0, p2]), np.stack([R0, R2]))
    assert np.allclose(dR[0] @ dR[1], dR_02[0], atol=1e-9)
    assert np.allclose(dp[0] + dR[0] @ dp[1], dp_02[0], atol=1e-9)


@given(rotations, vectors)
def test_encode_decode_pose_delta(R, p):
    dp, dR = g.decode_pose_delta(g.encode_pose_delta(p, R))
    assert np.allclose(dp, p)
    assert np.allclose(dR, R, atol=1e-9)
    assert g.encode_pose_delta(p, R).shape == (9,)


def test_interpolate_poses_endpoints_and_midpoint():
    R1 = g.rotation_about_axis(np.array([0, 0, 1.0]), 1.2)
    times = np.array([0.0, 2.0])
    p, R = g.interpolate_poses(times, np.array([[0, 0, 0], [1.0, 2, 3]]), np.stack([np.eye(3), R1]),
                               np.array([0.0, 0.5, 2.0]))
    assert np.allclose(p, [[0, 0, 0], [0.25, 0.5, 0.75], [1, 2, 3]])
    assert np.allclose(R[0], np.eye(3))
    assert np.allclose(R[2], R1)
    assert np.isclose(g.rotation_angle(R[1]), 0.3)  # slerp: a quarter of the way, a quarter of the angle
    assert np.allclose(R[1], g.rotation_about_axis(np.array([0, 0, 1.0]), 0.3))


def test_interpolate_poses_rejects_bad_times():
    p, R = np.zeros((2, 3)), np.stack([np.eye(3)] * 2)
    with pytest.raises(ValueError, match="strictly increasing"):
        g.interpolate_poses(np.array([0.0, 0.0]), p, R, np.array([0.0]))
    with pytest.raises(ValueError, match="extrapolate"):
        g.interpolate_poses(np.array([0.0, 1.0]), p, R, np.array([1.5]))


def test_validation_errors_name_the_problem():
    with pytest.raises(ValueError, match="not a rotation"):
        g.pose_deltas(np.zeros((2, 3)), np.stack([np.eye(3), 2 * np.eye(3)]))
    with pytest.raises(ValueError, match="non-finite value at index"):
        g.rotation_6d_from_matrix(np.full((3, 3), np.nan))
    with pytest.raises(ValueError, match="at least 2"):
        g.pose_deltas(np.zeros((1, 3)), np.eye(3)[None])


def test_pose_errors():
    T = g.make_transform(g.rotation_about_axis(np.array([0, 0, 1.0]), 0.2), np.array([0.01, 0, 0]))
    translation, rotation = g.pose_errors(T, np.eye(4))
    assert np.isclose(translation, 0.01)
    assert np.isclose(rotation, 0.2)
    assert g.pose_errors(np.stack([T, np.eye(4)]), np.stack([np.eye(4)] * 2))[0].shape == (2,)
