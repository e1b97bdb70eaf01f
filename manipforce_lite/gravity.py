"""Tool gravity compensation of wrist F/T readings, and identification of the tool it needs.

Model (paper, Sec. III-A). Everything distal of the sensor (mass m, centre of mass r_com in the
sensor frame) loads the sensor with its weight. With g_ft the gravity vector (pointing down,
about 9.81 m/s^2) in the sensor frame, obtained from the IMU as g_ft = R^ft_imu g_imu, a tool
at rest reads

    F_measure = m g_ft + b_F,            tau_measure = r_com x (m g_ft) + b_tau,

b being the sensor's offsets. Compensation subtracts the gravitational wrench and the offsets:

    F_comp = F_measure - F_g - b_F,      tau_comp = tau_measure - tau_g - b_tau,
    F_g = m g_ft,                        tau_g = r_com x F_g.

The official release hard-codes m and r_com; :func:`identify_tool` recovers m, r_com, b_F and
b_tau by linear least squares from a few static poses, because both equations are linear in
(m, b_F) and in (c = m r_com, b_tau): tau = c x g = -[g]_x c.

Arrays: gravity (N, 3) in m/s^2 in the sensor frame; wrenches (N, 6) = [F (N), tau (Nm)].
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .files import write_json_atomic

__all__ = ["STANDARD_GRAVITY_MPS2", "CompensationWarning", "ToolParams", "identify_tool", "gravity_wrench", "compensate",
           "gravity_from_accelerometer", "to_sensor_frame", "estimate_gravity", "GravityFilter",
           "compensate_with_imu", "compensate_with_gravity", "find_static_intervals", "mean_in_intervals"]

# MuJoCo's default |g|; use your site's value on a real rig.
STANDARD_GRAVITY_MPS2 = 9.81
# Plausibility of an identified hand-held tool (the rig's: 0.7 kg, its centre of mass 5 cm out).
MASS_RANGE_KG = (0.01, 20.0)
MAX_COM_DISTANCE_M = 0.5
# How far F/T stamps may lie outside the IMU's clock (its gravity is held constant out there).
MAX_IMU_EXTRAPOLATION_S = 0.1
# A recording this long (samples, 1 s at 200 Hz) has moments of free motion, where the compensated
# force reads about zero: its quietest tenth reading over half the tool's weight means the
# compensation itself is wrong (compensate's check).
MIN_CHECKED_SAMPLES = 200


class CompensationWarning(UserWarning):
    """A compensated recording that reads as if its units, column order or a sign were wrong."""


def _rows(name: str, array, width: int) -> np.ndarray:
    """Validate an (N, width) finite float array; errors name the argument and the row."""
    array = np.asarray(array, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != width:
        raise ValueError(f"{name} must have shape (N, {width}), got {array.shape}")
    finite = np.isfinite(array).all(axis=1)
    if not finite.all():
        row = int(np.argmin(finite))
        raise ValueError(f"{name} has a NaN or infinite value at row {row}: {array[row]}")
    return array


def _check_gravity_norms(G: np.ndarray, tolerance: float, what: str) -> np.ndarray:
    """|g| of each row, ValueError naming the first row off STANDARD_GRAVITY_MPS2 by more than
    ``tolerance`` (a fraction): gravity in g or mm/s^2, or a shaking tool's specific force."""
    norms = np.linalg.norm(G, axis=1)
    off = np.abs(norms / STANDARD_GRAVITY_MPS2 - 1) > tolerance
    if off.any():
        row = int(np.argmax(off))
        raise ValueError(f"gravity_sensor row {row} has norm {norms[row]:.3f}; expected "
                         f"{STANDARD_GRAVITY_MPS2} m/s^2 within {100 * tolerance:.0f} % (pass gravity in m/s^2, {what})")
    return norms


def _skew(v: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 3, 3) with skew(v) @ c == cross(v, c)."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


@dataclass(frozen=True)
class ToolParams:
    """Identified tool, in the sensor frame.

    Attributes:
        mass_kg: mass distal of the sensor.
        com_m: (3,) centre of mass, metres.
        force_bias_n, torque_bias_nm: (3,) sensor offsets.
        force_residual_rms_n, torque_residual_rms_nm: RMS of the fit's residuals over the
            poses it was identified from (nan when built by hand).
        n_poses: how many static poses the fit used (0 when built by hand).
    """

    mass_kg: float
    com_m: np.ndarray
    force_bias_n: np.ndarray = field(default_factory=lambda: np.zeros(3))
    torque_bias_nm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    force_residual_rms_n: float = float("nan")
    torque_residual_rms_nm: float = float("nan")
    n_poses: int = 0

    def to_dict(self) -> dict:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict) -> "ToolParams":
        arrays = {"com_m", "force_bias_n", "torque_bias_nm"}
        return cls(**{k: (np.asarray(v, dtype=np.float64) if k in arrays else v) for k, v in values.items()})

    def save(self, path: str | Path) -> None:
        """Write JSON atomically (a crash never leaves a half-written file)."""
        write_json_atomic(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> "ToolParams":
        return cls.from_dict(json.loads(Path(path).read_text()))


def identify_tool(gravity_sensor: np.ndarray, wrench: np.ndarray, *, min_spread: float = 0.1) -> ToolParams:
    """Mass, centre of mass and sensor offsets by linear least squares over static poses.

    Args:
        gravity_sensor: (N, 3) gravity vector in the sensor frame at each pose, m/s^2
            (for instance ``to_sensor_frame(gravity_from_accelerometer(mean accel), R_ft_imu)``).
        wrench: (N, 6) raw readings at the same poses (averaged over each rest).
        min_spread: the smaller of the two largest spreads of the gravity directions (RMS,
            in units of |g|, about radians for small spreads) must reach this; otherwise some
            axis of the sensor is not excited and the centre of mass is not observable.

    Returns:
        :class:`ToolParams` with the fit's residuals.

    Raises:
        ValueError: on wrong shapes, NaN, mismatched N, fewer than 3 poses, gravity not in m/s^2,
            poses that do not excite the sensor, or a non-positive mass (reversed sign convention).
    """
    G, W = _static_poses(gravity_sensor, wrench, min_spread)
    n = len(G)

    # Force: F_i = m g_i + b_F  ->  [g_i  I] [m, b_F]
    A_force = np.concatenate([G[:, :, None], np.broadcast_to(np.eye(3), (n, 3, 3))], axis=2).reshape(3 * n, 4)
    x_force, *_ = np.linalg.lstsq(A_force, W[:, :3].reshape(-1), rcond=None)
    # Torque: tau_i = c x g_i + b_tau = -[g_i]_x c + b_tau  ->  [-[g_i]_x  I] [c, b_tau]
    A_torque = np.concatenate([-_skew(G), np.broadcast_to(np.eye(3), (n, 3, 3))], axis=2).reshape(3 * n, 6)
    x_torque, *_ = np.linalg.lstsq(A_torque, W[:, 3:].reshape(-1), rcond=None)

    mass = float(x_force[0])
    res_force = A_force @ x_force - W[:, :3].reshape(-1)
    res_torque = A_torque @ x_torque - W[:, 3:].reshape(-1)
    com = x_torque[:3] / mass
    force_rms = float(np.sqrt(np.mean(res_force ** 2)))
    _check_fit(mass, com, force_rms)
    return ToolParams(mass_kg=mass, com_m=com, force_bias_n=x_force[1:],
                      torque_bias_nm=x_torque[3:],
                      force_residual_rms_n=force_rms,
                      torque_residual_rms_nm=float(np.sqrt(np.mean(res_torque ** 2))), n_poses=n)


def _static_poses(gravity_sensor: np.ndarray, wrench: np.ndarray, min_spread: float) -> tuple[np.ndarray, np.ndarray]:
    """The (N, 3) gravity and (N, 6) wrench rows of :func:`identify_tool`, checked: as many of
    each, at least 3, gravity in m/s^2, directions spread over two axes at least."""
    G = _rows("gravity_sensor", gravity_sensor, 3)
    W = _rows("wrench", wrench, 6)
    n = len(G)
    if len(W) != n:
        raise ValueError(f"gravity_sensor and wrench must have the same number of poses, got {n} and {len(W)}")
    if n < 3:
        raise ValueError(f"need at least 3 static poses to identify the tool, got {n}")
    norms = _check_gravity_norms(G, 0.1, "measured at rest")
    spreads = np.linalg.svd((G - G.mean(axis=0)) / norms.mean(), compute_uv=False) / np.sqrt(n)
    if spreads[1] < min_spread:
        raise ValueError(f"the {n} poses do not excite all axes: gravity directions spread "
                         f"{spreads[0]:.3f} and {spreads[1]:.3f} (need both >= {min_spread}), so "
                         f"they nearly lie on one line; add poses tilted about another axis")
    return G, W


def _check_fit(mass: float, com: np.ndarray, force_rms: float) -> None:
    """ValueError unless the fit is a hand-held tool's: a positive mass in range, a centre of mass
    near the sensor, a force fit within a fifth of the weight (a unit, sign or column mistake
    gives masses and lever arms far off)."""
    if mass <= 0:
        raise ValueError(f"identified mass is {mass:.4f} kg <= 0: a tool at rest should read +m g_ft; "
                         f"is the wrench sign convention reversed?")
    if not MASS_RANGE_KG[0] <= mass <= MASS_RANGE_KG[1]:
        raise ValueError(f"identified mass is {mass:.4g} kg, outside {MASS_RANGE_KG} kg for a hand-held tool: is "
                         f"the wrench in N and Nm (not mN, N mm or lbf)?")
    if np.linalg.norm(com) > MAX_COM_DISTANCE_M:
        raise ValueError(f"identified centre of mass {np.round(com, 4).tolist()} m is {np.linalg.norm(com):.3g} m "
                         f"from the sensor (at most {MAX_COM_DISTANCE_M} m): are the columns force (N) then "
                         f"torque (Nm), and the torque in Nm (not N mm)?")
    if force_rms > 0.2 * mass * STANDARD_GRAVITY_MPS2:
        raise ValueError(f"the force fit leaves {force_rms:.3g} N RMS, over a fifth of the tool's weight "
                         f"({mass * STANDARD_GRAVITY_MPS2:.3g} N): were the poses static, and the rows of "
                         f"gravity_sensor and wrench taken at the same poses?")


def gravity_wrench(gravity_sensor: np.ndarray, tool: ToolParams) -> np.ndarray:
    """(N, 3) gravity in the sensor frame -> (N, 6) [F_g = m g_ft, tau_g = r_com x F_g]."""
    G = _rows("gravity_sensor", gravity_sensor, 3)
    force = tool.mass_kg * G
    # r x F written out: np.cross's axis handling costs more than the product itself, and the
    # recorder and the rollouts call this at every F/T sample.
    (cx, cy, cz), fx, fy, fz = tool.com_m, force[:, 0], force[:, 1], force[:, 2]
    return np.stack([fx, fy, fz, cy * fz - cz * fy, cz * fx - cx * fz, cx * fy - cy * fx], axis=1)


def compensate(wrench: np.ndarray, gravity_sensor: np.ndarray, tool: ToolParams, *,
               recording: bool = True) -> np.ndarray:
    """Contact wrench: raw (N, 6) minus the tool's gravitational wrench and the sensor offsets.

    A tool at rest in any pose then reads about zero; what remains is interaction (plus the
    tool's inertial forces while it accelerates, which gravity compensation does not model).
    ``recording``: the samples are a recording of a task (of 1 s or more, so with moments of
    free motion), and are judged: a CompensationWarning when even their quietest tenth reads
    over half the tool's weight. False for a policy's window, which may be contact throughout.
    """
    W = _rows("wrench", wrench, 6)
    G = _rows("gravity_sensor", gravity_sensor, 3)
    if len(W) != len(G):
        raise ValueError(f"wrench and gravity_sensor must have the same length, got {len(W)} and {len(G)}")
    _check_gravity_norms(G, 0.2, "an estimate of gravity, not the raw specific force of a moving tool")
    bias = np.concatenate([tool.force_bias_n, tool.torque_bias_nm])
    contact = W - gravity_wrench(G, tool) - bias
    weight_n = tool.mass_kg * STANDARD_GRAVITY_MPS2
    if recording and len(contact) >= MIN_CHECKED_SAMPLES and weight_n > 1.0:
        quiet_n = float(np.quantile(np.linalg.norm(contact[:, :3], axis=1), 0.1))
        if quiet_n > 0.5 * weight_n:
            import warnings

            warnings.warn(f"the compensated force of these {len(contact)} samples never falls below {quiet_n:.3g} N "
                          f"(its quietest tenth), over half the tool's weight ({weight_n:.3g} N), though the tool "
                          f"must have moved freely some of the time: is the wrench in N and Nm (not mN), force "
                          f"then torque, and gravity the accelerometer's reading negated (+9.81 m/s^2 up at rest "
                          f"is -g)?", CompensationWarning, stacklevel=2)
    return contact


def gravity_from_accelerometer(specific_force: np.ndarray) -> np.ndarray:
    """Gravity vector (N, 3) from accelerometer readings (N, 3) of a device at rest: g = -a.

    An accelerometer measures specific force a - g (it reads +9.81 m/s^2 "up" at rest), so this
    is exact only at rest; during motion use :func:`estimate_gravity`.
    """
    return -_rows("specific_force", specific_force, 3)


def to_sensor_frame(vectors_imu: np.ndarray, R_ft_imu: np.ndarray) -> np.ndarray:
    """g_ft = R^ft_imu g_imu for (N, 3) vectors; R_ft_imu (3, 3) from hardware (frames.yaml)."""
    V = _rows("vectors_imu", vectors_imu, 3)
    R = np.asarray(R_ft_imu, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"R_ft_imu must be (3, 3), got {R.shape}")
    return V @ R.T


def estimate_gravity(times_s: np.ndarray, specific_force: np.ndarray, angular_velocity: np.ndarray, *,
                     time_constant_s: float = 0.5, accel_gate_mps2: float = 1.5,
                     gravity_mps2: float = STANDARD_GRAVITY_MPS2) -> np.ndarray:
    """Gravity (N, 3) in the IMU frame during motion: a complementary filter of gyro and accelerometer.

    The gyro propagates the gravity direction (a world-fixed vector seen from a rotating frame
    changes as dg/dt = -omega x g); the accelerometer, which reads -g plus the linear
    acceleration, pulls the estimate back with time constant ``time_constant_s``, except when
    its norm is off |g| by more than ``accel_gate_mps2`` (a shake), when the gyro runs alone.

    Args:
        times_s: (N,) strictly increasing IMU timestamps.
        specific_force: (N, 3) accelerometer, m/s^2; angular_velocity: (N, 3) gyro, rad/s.

    Returns:
        (N, 3) estimates with norm ``gravity_mps2``; the first is taken from the accelerometer.
    """
    return GravityFilter(time_constant_s=time_constant_s, accel_gate_mps2=accel_gate_mps2,
                         gravity_mps2=gravity_mps2).extend(times_s, specific_force, angular_velocity)


class GravityFilter:
    """:func:`estimate_gravity` one stretch of samples at a time, for a caller that receives the
    IMU as it streams (the simulated robot's executor, every frame): :meth:`extend` appends the
    new samples and returns the estimates of all so far, which are exactly those
    :func:`estimate_gravity` gives the whole record, at the cost of the new samples only."""

    def __init__(self, *, time_constant_s: float = 0.5, accel_gate_mps2: float = 1.5,
                 gravity_mps2: float = STANDARD_GRAVITY_MPS2):
        if time_constant_s <= 0:
            raise ValueError(f"time_constant_s must be positive, got {time_constant_s}")
        self.time_constant_s, self.accel_gate_mps2, self.gravity_mps2 = time_constant_s, accel_gate_mps2, gravity_mps2
        self._t, self._A, self._W = np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
        self._out = np.zeros((0, 3))
        self._g = np.zeros(3)  # the unit estimate at the last sample: the filter's state
        self._anchored = False  # the start reading is fixed once a plausible one has been seen

    def __len__(self) -> int:
        """How many samples the filter has taken."""
        return len(self._t)

    def extend(self, times_s: np.ndarray, specific_force: np.ndarray, angular_velocity: np.ndarray) -> np.ndarray:
        """Append (M,) times and (M, 3) accelerometer and gyro samples (after the previous ones);
        (N, 3) estimates of every sample so far."""
        t = np.asarray(times_s, dtype=np.float64)
        A = _rows("specific_force", specific_force, 3)
        W = _rows("angular_velocity", angular_velocity, 3)
        if t.shape != (len(A),) or len(W) != len(A):
            raise ValueError(f"times_s {t.shape}, specific_force {A.shape}, angular_velocity {W.shape} must match")
        t, A, W = np.concatenate([self._t, t]), np.concatenate([self._A, A]), np.concatenate([self._W, W])
        steps = np.diff(t)
        if np.any(steps <= 0):
            i = int(np.argmax(steps <= 0))
            raise ValueError(f"times_s must be strictly increasing; times_s[{i + 1}] <= times_s[{i}]")
        if not self._anchored:  # the start reading may still change: from the beginning
            self._out = np.zeros((0, 3))
        done = len(self._out)
        self._t, self._A, self._W = t, A, W
        if len(t) == done:
            return self._out
        out = np.concatenate([self._out, np.empty((len(t) - done, 3))])
        if done == 0:
            # Start from the first reading that looks like gravity (not a shake, not free fall).
            plausible = np.abs(np.linalg.norm(A, axis=1) - self.gravity_mps2) < self.accel_gate_mps2
            self._anchored = bool(plausible.any())
            first = A[int(np.argmax(plausible))] if plausible.any() else A[0]
            g = -first / np.linalg.norm(first)
            out[0] = g * self.gravity_mps2
            done = 1
        else:
            g = self._g
        for k in range(done, len(t)):
            dt = steps[k - 1]
            # Rotate g by -omega dt (Rodrigues), omega averaged over the interval.
            w = -0.5 * (W[k - 1] + W[k]) * dt
            angle = np.linalg.norm(w)
            if angle > 1e-12:
                axis = w / angle
                g = (g * np.cos(angle) + np.cross(axis, g) * np.sin(angle)
                     + axis * (axis @ g) * (1 - np.cos(angle)))
            measured = -A[k]
            if abs(np.linalg.norm(measured) - self.gravity_mps2) < self.accel_gate_mps2:
                gain = dt / (self.time_constant_s + dt)
                g = g + gain * (measured / self.gravity_mps2 - g)
            g = g / np.linalg.norm(g)
            out[k] = g * self.gravity_mps2
        self._out, self._g = out, g
        return out


def compensate_with_imu(ft_times_s: np.ndarray, wrench: np.ndarray, imu_times_s: np.ndarray,
                        specific_force: np.ndarray, angular_velocity: np.ndarray, R_ft_imu: np.ndarray,
                        tool: ToolParams, *, time_constant_s: float = 0.5, recording: bool = True) -> np.ndarray:
    """Contact wrench (N, 6) from raw F/T and an IMU on its own clock, the way the kit does it for
    demonstrations and robot execution alike (the paper applies one procedure to both):
    :func:`estimate_gravity` on the IMU clock, linear interpolation to the F/T timestamps
    (renormalized to |g|), :func:`to_sensor_frame`, :func:`compensate` (``recording``: its)."""
    g_imu = estimate_gravity(imu_times_s, specific_force, angular_velocity, time_constant_s=time_constant_s)
    return compensate_with_gravity(ft_times_s, wrench, imu_times_s, g_imu, R_ft_imu, tool, recording=recording)


def compensate_with_gravity(ft_times_s: np.ndarray, wrench: np.ndarray, imu_times_s: np.ndarray, g_imu: np.ndarray,
                            R_ft_imu: np.ndarray, tool: ToolParams, *, recording: bool = True) -> np.ndarray:
    """:func:`compensate_with_imu` from the IMU's gravity already estimated ((N, 3) on the IMU
    clock, :func:`estimate_gravity` or a :class:`GravityFilter`)."""
    t = np.asarray(ft_times_s, dtype=np.float64)
    imu_t = np.asarray(imu_times_s, dtype=np.float64)
    if len(t) and len(imu_t):
        outside = (t < imu_t[0] - MAX_IMU_EXTRAPOLATION_S) | (t > imu_t[-1] + MAX_IMU_EXTRAPOLATION_S)
        if outside.any():
            i = int(np.argmax(outside))
            raise ValueError(f"F/T sample {i} at {t[i]:.3f} s lies outside the IMU's clock ({imu_t[0]:.3f}-"
                             f"{imu_t[-1]:.3f} s) by more than {MAX_IMU_EXTRAPOLATION_S} s: the two streams must "
                             f"cover the same time, on the same clock")
    elif len(t):
        raise ValueError("no IMU samples to compensate the F/T with")
    g = np.stack([np.interp(t, imu_times_s, g_imu[:, k]) for k in range(3)], axis=1)
    g = g / np.linalg.norm(g, axis=1, keepdims=True) * STANDARD_GRAVITY_MPS2
    return compensate(wrench, to_sensor_frame(g, R_ft_imu), tool, recording=recording)


def find_static_intervals(times_s: np.ndarray, specific_force: np.ndarray, angular_velocity: np.ndarray,
                          *, max_rate_rad_s: float = 0.02, max_accel_dev_mps2: float = 0.1,
                          min_duration_s: float = 0.3, window_s: float = 0.05,
                          gravity_mps2: float = STANDARD_GRAVITY_MPS2) -> list[tuple[float, float]]:
    """(start_s, end_s) of every interval the IMU says the device rests for at least ``min_duration_s``.

    At rest the gyro reads about zero and the accelerometer about |g|; both are smoothed with a
    ``window_s`` moving average first so sensor noise does not split a rest.
    """
    t = np.asarray(times_s, dtype=np.float64)
    A = _rows("specific_force", specific_force, 3)
    W = _rows("angular_velocity", angular_velocity, 3)
    if t.shape != (len(A),) or len(W) != len(A):
        raise ValueError(f"times_s {t.shape}, specific_force {A.shape}, angular_velocity {W.shape} must match")
    if len(t) < 2:
        return []
    width = max(1, int(round(window_s / np.median(np.diff(t)))))
    rate = np.linalg.norm(_moving_average(W, width), axis=1)
    accel_dev = np.abs(np.linalg.norm(_moving_average(A, width), axis=1) - gravity_mps2)
    static = (rate < max_rate_rad_s) & (accel_dev < max_accel_dev_mps2)
    edges = np.diff(np.concatenate([[0], static.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, stops) if t[b] - t[a] >= min_duration_s]


def _moving_average(values: np.ndarray, width: int) -> np.ndarray:
    """Centred moving average of (N, D) values over ``width`` samples, edges padded by repetition."""
    before, after = (width - 1) // 2, width // 2
    padded = np.pad(values, ((before, after), (0, 0)), mode="edge")
    cumulative = np.cumsum(np.vstack([np.zeros((1, values.shape[1])), padded]), axis=0)
    return (cumulative[width:] - cumulative[:-width]) / width


def mean_in_intervals(times_s: np.ndarray, values: np.ndarray,
                      intervals: list[tuple[float, float]]) -> np.ndarray:
    """(K, D) mean of the (N, D) ``values`` stamped inside each of the K (start_s, end_s) intervals.

    Works across clocks: the intervals may come from the IMU and the values from the F/T sensor.
    """
    t = np.asarray(times_s, dtype=np.float64)
    V = np.asarray(values, dtype=np.float64)
    if V.ndim != 2 or len(V) != len(t):
        raise ValueError(f"values must be (N, D) with N = len(times_s) = {len(t)}, got {V.shape}")
    out = []
    for i, (start, end) in enumerate(intervals):
        inside = (t >= start) & (t <= end)
        if not inside.any():
            raise ValueError(f"interval {i} ({start:.3f}-{end:.3f} s) holds no sample")
        out.append(V[inside].mean(axis=0))
    return np.array(out).reshape(len(intervals), V.shape[1])
