"""Rigid-body geometry: rotations, SE(3) transforms, TCP-frame pose deltas, interpolation.

Conventions used everywhere in the kit:

- A rotation is a (..., 3, 3) matrix ``R_a_b`` whose columns are frame b's axes written in
  frame a; it maps coordinates in b to coordinates in a: ``x_a = R_a_b @ x_b``.
- A transform is a (..., 4, 4) homogeneous matrix ``T_a_b`` with the same reading.
- Quaternions are (w, x, y, z), scalar first, as MuJoCo stores them.
- Positions are in metres, angles in radians unless a name says ``_deg``.

The paper's actions are 6-DoF deltas between consecutive 30 Hz poses, expressed in the current
TCP frame (Sec. III-A):

    dp_t = R_t^T (p_{t+1} - p_t),        dR_t = R_t^T R_{t+1},

which makes them independent of where the world frame is: the same hand motion gives the same
actions whether the tracker sits left or right of the table.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

__all__ = [
    "as_rotation_matrix",
    "rotation_6d_from_matrix",
    "matrix_from_rotation_6d",
    "matrix_from_quat_wxyz",
    "quat_wxyz_from_matrix",
    "matrix_from_rpy_deg",
    "rpy_deg_from_matrix",
    "rotation_about_axis",
    "rotation_about_unit_axis",
    "make_transform",
    "invert_transform",
    "transform_points",
    "rotation_angle",
    "pose_deltas",
    "integrate_pose_deltas",
    "encode_pose_delta",
    "decode_pose_delta",
    "interpolate_poses",
    "pose7_from_transform",
    "transform_from_pose7",
    "pose9_from_transform",
    "pose_errors",
]


def _check_last_dims(name: str, array: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if array.shape[array.ndim - len(shape):] != shape or array.ndim < len(shape):
        raise ValueError(f"{name} must have shape (..., {', '.join(map(str, shape))}), got {array.shape}")
    if not np.all(np.isfinite(array)):
        bad = np.argwhere(~np.isfinite(array))[0]
        raise ValueError(f"{name} has a non-finite value at index {tuple(int(i) for i in bad)}")
    return array


def as_rotation_matrix(R: np.ndarray, name: str = "R", atol: float = 1e-6) -> np.ndarray:
    """Validate (..., 3, 3) rotation matrices (orthonormal, det +1) and return them as float64."""
    R = _check_last_dims(name, R, (3, 3))
    eye = np.eye(3)
    err = np.abs(np.swapaxes(R, -1, -2) @ R - eye).max(axis=(-2, -1))
    det = np.linalg.det(R)
    bad = (err > atol) | (det < 0)
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(np.atleast_1d(bad))[0])
        raise ValueError(f"{name} is not a rotation matrix at index {idx} (orthonormality error "
                         f"{np.atleast_1d(err)[idx]:.2e}, det {np.atleast_1d(det)[idx]:.3f})")
    return R


# --- rotation representations -------------------------------------------------------------

def rotation_6d_from_matrix(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation -> (..., 6): its first two columns, concatenated (Zhou et al., 2019).

    The 6-D representation is continuous, unlike quaternions or Euler angles, which is why
    Diffusion Policy and ManipForce regress it.
    """
    R = _check_last_dims("R", R, (3, 3))
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def matrix_from_rotation_6d(r6: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) rotation by Gram-Schmidt; any non-degenerate input is accepted.

    Column 1 is the normalised first 3-vector, column 2 the second 3-vector made orthogonal to it
    and normalised, column 3 their cross product. Raises ValueError when the two 3-vectors are
    (nearly) parallel or zero, since no rotation is then defined.
    """
    r6 = _check_last_dims("r6", r6, (6,))
    a, b = r6[..., :3], r6[..., 3:]
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    x = a / np.where(na > 0, na, 1.0)
    b_orth = b - np.sum(x * b, axis=-1, keepdims=True) * x
    nb = np.linalg.norm(b_orth, axis=-1, keepdims=True)
    degenerate = (na[..., 0] < 1e-9) | (nb[..., 0] < 1e-9 * np.maximum(1.0, na[..., 0]))
    if np.any(degenerate):
        idx = tuple(int(i) for i in np.argwhere(np.atleast_1d(degenerate))[0])
        raise ValueError(f"r6 at index {idx} has a zero or parallel pair of vectors: no rotation")
    y = b_orth / nb
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)


def matrix_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) -> (..., 3, 3). Non-unit inputs are normalised."""
    q = _check_last_dims("q", q, (4,))
    flat = q.reshape(-1, 4)
    if np.any(np.linalg.norm(flat, axis=-1) < 1e-12):
        raise ValueError("q contains a zero quaternion")
    return Rotation.from_quat(flat, scalar_first=True).as_matrix().reshape(q.shape[:-1] + (3, 3))


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 4) quaternions (w, x, y, z) with w >= 0."""
    R = as_rotation_matrix(R)
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat(scalar_first=True)
    q = np.where(q[:, :1] < 0, -q, q)
    return q.reshape(R.shape[:-2] + (4,))


def matrix_from_rpy_deg(rpy_deg: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw in degrees about the fixed x, y, z axes: R = Rz(yaw) Ry(pitch) Rx(roll).

    This is the convention of hardware/frames.yaml (and of URDF/ROS ``rpy``).
    """
    rpy = _check_last_dims("rpy_deg", rpy_deg, (3,))
    return Rotation.from_euler("xyz", rpy.reshape(-1, 3), degrees=True).as_matrix().reshape(
        rpy.shape[:-1] + (3, 3))


def rpy_deg_from_matrix(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`matrix_from_rpy_deg`."""
    R = as_rotation_matrix(R)
    with warnings.catch_warnings():
        # At gimbal lock scipy warns that the angles are not unique; the ones it returns still
        # reproduce R, which is all frames.yaml needs.
        warnings.simplefilter("ignore", UserWarning)
        rpy = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_euler("xyz", degrees=True)
    return rpy.reshape(R.shape[:-2] + (3,))


def rotation_about_axis(axis: np.ndarray, angle_rad: float | np.ndarray) -> np.ndarray:
    """Rotation by ``angle_rad`` about the (3,) ``axis`` (normalised here); (..., 3, 3) for array angles."""
    axis = _check_last_dims("axis", axis, (3,))
    n = np.linalg.norm(axis)
    if n < 1e-12:
        raise ValueError("axis must be non-zero")
    angle = np.asarray(angle_rad, dtype=np.float64)
    rotvec = (axis / n) * angle[..., None]
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(angle.shape + (3, 3))


def rotation_about_unit_axis(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """(3, 3) rotation by a scalar ``angle_rad`` about a (3,) ``axis`` already of unit length:
    Rodrigues' formula written out, unchecked, for loops that turn a target every control step
    (:func:`rotation_about_axis` validates and goes through scipy, ten times the cost)."""
    x, y, z = axis.tolist()
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    C = 1.0 - c
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle in radians of (..., 3, 3) rotations, in [0, pi]; robust near 0 and pi."""
    R = _check_last_dims("R", R, (3, 3))
    return np.linalg.norm(Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec(), axis=-1).reshape(
        R.shape[:-2])


# --- homogeneous transforms ---------------------------------------------------------------

def make_transform(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation and (..., 3) translation -> (..., 4, 4) transform."""
    R = _check_last_dims("R", R, (3, 3))
    p = _check_last_dims("p", p, (3,))
    shape = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms, using R^T rather than a general inverse."""
    T = _check_last_dims("T", T, (4, 4))
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_transform(Rt, -(Rt @ T[..., :3, 3:])[..., 0])


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (..., 3) points."""
    T = _check_last_dims("T", T, (4, 4))
    points = _check_last_dims("points", points, (3,))
    return points @ T[:3, :3].T + T[:3, 3]


# --- TCP-frame pose deltas (the paper's actions) -------------------------------------------

def pose_deltas(positions: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Deltas between consecutive poses, in the frame of the earlier pose.

    Args:
        positions: (N, 3) TCP positions in any fixed frame, metres.
        rotations: (N, 3, 3) TCP orientations in the same frame.

    Returns:
        dp: (N-1, 3) with dp_t = R_t^T (p_{t+1} - p_t), metres, in TCP frame t.
        dR: (N-1, 3, 3) with dR_t = R_t^T R_{t+1}.
    """
    positions = _check_last_dims("positions", positions, (3,))
    rotations = as_rotation_matrix(rotations, "rotations")
    if positions.ndim != 2 or rotations.shape[:-2] != positions.shape[:-1]:
        raise ValueError(f"positions (N, 3) and rotations (N, 3, 3) must match, got "
                         f"{positions.shape} and {rotations.shape}")
    if len(positions) < 2:
        raise ValueError("pose_deltas needs at least 2 poses")
    Rt_T = np.swapaxes(rotations[:-1], -1, -2)
    dp = (Rt_T @ (positions[1:] - positions[:-1])[..., None])[..., 0]
    dR = Rt_T @ rotations[1:]
    return dp, dR


def integrate_pose_deltas(p0: np.ndarray, R0: np.ndarray, dp: np.ndarray,
                          dR: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`pose_deltas`: chain (M, 3) / (M, 3, 3) deltas onto the pose (p0, R0).

    Returns (M+1, 3) positions and (M+1, 3, 3) rotations, the first being (p0, R0). Rotations are
    re-orthonormalised after each step so that long chains do not drift off SO(3).
    """
    p = _check_last_dims("p0", p0, (3,)).reshape(3)
    R = as_rotation_matrix(R0, "R0").reshape(3, 3)
    dp = _check_last_dims("dp", dp, (3,)).reshape(-1, 3)
    dR = as_rotation_matrix(dR, "dR", atol=1e-4).reshape(-1, 3, 3)
    if len(dp) != len(dR):
        raise ValueError(f"dp and dR must have the same length, got {len(dp)} and {len(dR)}")
    positions = [p]
    rotations = [R]
    for step_p, step_R in zip(dp, dR):
        p = p + R @ step_p
        R = matrix_from_rotation_6d(rotation_6d_from_matrix(R @ step_R))
        positions.append(p)
        rotations.append(R)
    return np.stack(positions), np.stack(rotations)


def encode_pose_delta(dp: np.ndarray, dR: np.ndarray) -> np.ndarray:
    """(..., 3) and (..., 3, 3) -> (..., 9): [dp, rotation_6d(dR)], the pose part of a 10-D action."""
    dp = _check_last_dims("dp", dp, (3,))
    return np.concatenate([dp, rotation_6d_from_matrix(dR)], axis=-1)


def decode_pose_delta(vector: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 9) -> dp (..., 3), dR (..., 3, 3); a predicted 6-D part is projected onto SO(3)."""
    vector = _check_last_dims("vector", vector, (9,))
    return vector[..., :3], matrix_from_rotation_6d(vector[..., 3:])


# --- interpolation ------------------------------------------------------------------------

def interpolate_poses(times: np.ndarray, positions: np.ndarray, rotations: np.ndarray,
                      query_times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses at ``query_times``: positions linearly, rotations by slerp between the neighbours.

    Args:
        times: (N,) strictly increasing sample times, seconds.
        positions: (N, 3); rotations: (N, 3, 3).
        query_times: (M,) times inside [times[0], times[-1]].

    Returns:
        (M, 3) positions and (M, 3, 3) rotations.
    """
    times = np.asarray(times, dtype=np.float64)
    query_times = np.asarray(query_times, dtype=np.float64)
    positions = _check_last_dims("positions", positions, (3,))
    rotations = as_rotation_matrix(rotations, "rotations")
    if times.ndim != 1 or len(times) < 2 or len(times) != len(positions) or len(times) != len(rotations):
        raise ValueError(f"times (N>=2,), positions (N, 3), rotations (N, 3, 3) must match, got "
                         f"{times.shape}, {positions.shape}, {rotations.shape}")
    steps = np.diff(times)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        raise ValueError(f"times must be strictly increasing; times[{i + 1}] <= times[{i}]")
    if query_times.min() < times[0] or query_times.max() > times[-1]:
        raise ValueError(f"query_times [{query_times.min()}, {query_times.max()}] outside "
                         f"[{times[0]}, {times[-1]}]: interpolate_poses does not extrapolate")
    p = np.stack([np.interp(query_times, times, positions[:, k]) for k in range(3)], axis=-1)
    R = Slerp(times, Rotation.from_matrix(rotations))(query_times).as_matrix()
    return p, R


# --- compact storage --------------------------------------------------------------------------

def pose7_from_transform(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) -> (..., 7) [x, y, z, qw, qx, qy, qz], the form poses are stored in."""
    T = _check_last_dims("T", T, (4, 4))
    return np.concatenate([T[..., :3, 3], quat_wxyz_from_matrix(T[..., :3, :3])], axis=-1)


def pose9_from_transform(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) -> (..., 9) [x, y, z, rotation_6d]: a pose as a network input (continuous in
    the rotation, unlike a quaternion's sign)."""
    T = _check_last_dims("T", T, (4, 4))
    return np.concatenate([T[..., :3, 3], rotation_6d_from_matrix(T[..., :3, :3])], axis=-1)


def transform_from_pose7(pose: np.ndarray) -> np.ndarray:
    """(..., 7) [x, y, z, qw, qx, qy, qz] -> (..., 4, 4). Rows holding NaN give NaN matrices."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape[-1:] != (7,):
        raise ValueError(f"pose must have shape (..., 7), got {pose.shape}")
    flat = pose.reshape(-1, 7)
    out = np.full((len(flat), 4, 4), np.nan)
    ok = np.isfinite(flat).all(axis=1)
    if ok.any():
        out[ok] = make_transform(matrix_from_quat_wxyz(flat[ok, 3:]), flat[ok, :3])
    return out.reshape(pose.shape[:-1] + (4, 4))


def pose_errors(T_estimate: np.ndarray, T_truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(...) translation errors in metres and rotation errors in radians between (..., 4, 4) poses."""
    T_estimate = _check_last_dims("T_estimate", T_estimate, (4, 4))
    T_truth = _check_last_dims("T_truth", T_truth, (4, 4))
    translation = np.linalg.norm(T_estimate[..., :3, 3] - T_truth[..., :3, 3], axis=-1)
    rotation = rotation_angle(np.swapaxes(T_estimate[..., :3, :3], -1, -2) @ T_truth[..., :3, :3])
    return translation, rotation
