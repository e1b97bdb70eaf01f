import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from manipforce_lite import gravity
from manipforce_lite.geometry import rotation_about_axis
from conftest import rotations

TOOL = gravity.ToolParams(mass_kg=0.7, com_m=np.array([0.01, 0.01, 0.03]),
                          force_bias_n=np.array([0.8, -0.6, 1.1]), torque_bias_nm=np.array([0.16, -0.12, 0.04]))
G_DOWN = np.array([0.0, 0.0, -9.81])


def static_readings(R_world_sensor: np.ndarray, tool=TOOL, noise=(0.0, 0.0), seed=0):
    """Raw static readings of ``tool`` in the given orientations: m g + b, c x g + b."""
    g_sensor = np.einsum("nji,j->ni", R_world_sensor, G_DOWN)
    wrench = gravity.gravity_wrench(g_sensor, tool) + np.concatenate([tool.force_bias_n, tool.torque_bias_nm])
    rng = np.random.default_rng(seed)
    wrench += rng.normal(size=wrench.shape) * np.repeat(noise, 3)
    return g_sensor, wrench


def random_orientations(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.stack([rotation_about_axis(rng.normal(size=3), rng.uniform(0, np.pi)) for _ in range(n)])


def test_identify_recovers_the_tool_exactly_without_noise():
    g_sensor, wrench = static_readings(random_orientations(6))
    tool = gravity.identify_tool(g_sensor, wrench)
    assert np.isclose(tool.mass_kg, 0.7)
    assert np.allclose(tool.com_m, TOOL.com_m)
    assert np.allclose(tool.force_bias_n, TOOL.force_bias_n)
    assert np.allclose(tool.torque_bias_nm, TOOL.torque_bias_nm)
    assert tool.force_residual_rms_n < 1e-10
    assert tool.n_poses == 6


def test_identify_with_realistic_noise_meets_the_targets():
    # Averages of 1 s rests at 200 Hz: the noise of one pose's mean is std / sqrt(200).
    g_sensor, wrench = static_readings(random_orientations(8, seed=3), noise=(0.08 / 14, 0.003 / 14), seed=1)
    tool = gravity.identify_tool(g_sensor, wrench)
    assert abs(tool.mass_kg - 0.7) / 0.7 < 0.02
    assert np.linalg.norm(tool.com_m - TOOL.com_m) < 0.002
    assert 0 < tool.force_residual_rms_n < 0.02


@settings(max_examples=30, deadline=None)
@given(rotations)
def test_compensated_static_wrench_is_zero_in_any_pose(R):
    g_sensor, wrench = static_readings(R[None])
    assert np.allclose(gravity.compensate(wrench, g_sensor, TOOL), 0.0, atol=1e-12)


def test_compensation_keeps_contact_forces():
    g_sensor, wrench = static_readings(random_orientations(3))
    contact = np.array([[0.0, 0.0, -5.0, 0.1, 0.0, 0.0]] * 3)
    assert np.allclose(gravity.compensate(wrench + contact, g_sensor, TOOL), contact)


def test_paper_formula_torque_is_r_cross_mg():
    F = gravity.gravity_wrench(np.array([[0.0, 9.81, 0.0]]), TOOL)[0]
    assert np.allclose(F[:3], [0, 0.7 * 9.81, 0])
    assert np.allclose(F[3:], np.cross(TOOL.com_m, [0, 0.7 * 9.81, 0]))


def test_identify_rejects_bad_inputs():
    g_sensor, wrench = static_readings(random_orientations(5))
    with pytest.raises(ValueError, match=r"shape \(N, 6\)"):
        gravity.identify_tool(g_sensor, wrench[:, :3])
    bad = wrench.copy()
    bad[2, 4] = np.nan
    with pytest.raises(ValueError, match="wrench has a NaN or infinite value at row 2"):
        gravity.identify_tool(g_sensor, bad)
    with pytest.raises(ValueError, match="same number of poses"):
        gravity.identify_tool(g_sensor, wrench[:4])
    with pytest.raises(ValueError, match="at least 3 static poses"):
        gravity.identify_tool(g_sensor[:2], wrench[:2])
    with pytest.raises(ValueError, match="row 0 has norm 1.000"):
        gravity.identify_tool(g_sensor / 9.81, wrench)
    with pytest.raises(ValueError, match="sign convention"):
        gravity.identify_tool(g_sensor, -wrench)
    with pytest.raises(ValueError, match="row 0 has norm 11.772; expected 9.81 m/s.2 within 10 %"):
        gravity.identify_tool(g_sensor * 1.2, wrench)


@pytest.mark.parametrize("scale, columns, message", [
    ((1000.0, 1000.0), slice(None), "mass is 700 kg, outside"),  # mN and mN m
    ((1.0, 1000.0), slice(None), "from the sensor (at most 0.5 m)"),  # torque in N mm
    ((1.0, 1.0), [3, 4, 5, 0, 1, 2], ""),  # torque and force swapped
])
def test_identify_refuses_a_tool_no_hand_holds(scale, columns, message):
    g_sensor, wrench = static_readings(random_orientations(6))
    bad = (wrench * np.repeat(scale, 3))[:, columns]
    with pytest.raises(ValueError, match=f"identified .*{message.replace('(', '[(]').replace(')', '[)]')}"):
        gravity.identify_tool(g_sensor, bad)


def test_compensate_refuses_gravity_off_its_norm():
    g_sensor, wrench = static_readings(random_orientations(3))
    with pytest.raises(ValueError, match="row 0 has norm 1.000"):
        gravity.compensate(wrench, g_sensor / 9.81, TOOL)  # gravity in units of g


def test_identify_rejects_poses_with_two_gravity_directions():
    # Upright and one tilt, repeated: gravity takes only two directions, the COM along their
    # difference is unobservable.
    R = np.stack([np.eye(3), rotation_about_axis(np.array([1.0, 0, 0]), np.pi / 2)] * 3)
    g_sensor, wrench = static_readings(R)
    with pytest.raises(ValueError, match="do not excite all axes"):
        gravity.identify_tool(g_sensor, wrench)
    # +-90 deg about one axis plus upright spans a plane: identifiable.
    R = np.stack([np.eye(3)] + [rotation_about_axis(np.array([1.0, 0, 0]), a) for a in (np.pi / 2, -np.pi / 2)])
    g_sensor, wrench = static_readings(R)
    assert np.allclose(gravity.identify_tool(g_sensor, wrench).com_m, TOOL.com_m)


def test_tool_params_save_load_round_trip(tmp_path):
    path = tmp_path / "sub" / "tool.json"
    g_sensor, wrench = static_readings(random_orientations(5))
    tool = gravity.identify_tool(g_sensor, wrench)
    tool.save(path)
    loaded = gravity.ToolParams.load(path)
    assert loaded.mass_kg == tool.mass_kg
    assert np.array_equal(loaded.com_m, tool.com_m)
    assert np.array_equal(loaded.torque_bias_nm, tool.torque_bias_nm)
    assert loaded.n_poses == 5
    assert [p.name for p in path.parent.iterdir()] == ["tool.json"]  # no temporary file left


def test_accelerometer_gravity_and_frame_change():
    accel = np.array([[0.0, 0.0, 9.81]])  # at rest, z up
    assert np.allclose(gravity.gravity_from_accelerometer(accel), [[0, 0, -9.81]])
    R = rotation_about_axis(np.array([0, 0, 1.0]), np.pi / 2)
    assert np.allclose(gravity.to_sensor_frame(np.array([[1.0, 0, 0]]), R), [[0, 1.0, 0]])


def _rotating_imu(duration_s=6.0, rate_hz=200.0, rate_rad_s=1.0, shake=0.0, seed=0):
    """An IMU spinning about its x axis at a constant rate, with optional lateral shaking."""
    t = np.arange(0, duration_s, 1 / rate_hz)
    angle = rate_rad_s * t
    # World gravity (0, 0, -9.81) seen from a frame rotated by `angle` about x.
    g_imu = np.stack([np.zeros_like(t), -9.81 * np.sin(angle), -9.81 * np.cos(angle)], axis=1)
    rng = np.random.default_rng(seed)
    linear = shake * np.sin(2 * np.pi * 3 * t)[:, None] * np.array([1.0, 0.0, 0.0])
    accel = -g_imu + linear + rng.normal(size=g_imu.shape) * 0.02
    gyro = np.tile([rate_rad_s, 0.0, 0.0], (len(t), 1)) + rng.normal(size=g_imu.shape) * 0.002
    return t, accel, gyro, g_imu


def angle_deg(a, b):
    cos = np.sum(a * b, axis=1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def test_filter_tracks_rotation_and_rejects_linear_acceleration():
    t, accel, gyro, g_true = _rotating_imu(shake=1.0)
    fused = gravity.estimate_gravity(t, accel, gyro)
    assert np.allclose(np.linalg.norm(fused, axis=1), 9.81)
    accel_only = gravity.gravity_from_accelerometer(accel)
    assert np.percentile(angle_deg(fused, g_true), 95) < 1.0
    assert np.percentile(angle_deg(fused, g_true), 95) < 0.3 * np.percentile(angle_deg(accel_only, g_true), 95)


def test_filter_rejects_bad_clocks():
    t, accel, gyro, _ = _rotating_imu(duration_s=0.1)
    t[3] = t[2]
    with pytest.raises(ValueError, match=r"times_s\[3\] <= times_s\[2\]"):
        gravity.estimate_gravity(t, accel, gyro)


def test_static_intervals_and_means():
    rate = 200.0
    t = np.arange(0, 4, 1 / rate)
    moving = (t > 1.0) & (t < 2.0)
    gyro = np.where(moving[:, None], [0.5, 0.0, 0.0], 0.0) + np.random.default_rng(0).normal(size=(len(t), 3)) * 0.002
    accel = np.tile([0.0, 0.0, 9.81], (len(t), 1))
    rests = gravity.find_static_intervals(t, accel, gyro, min_duration_s=0.5)
    assert len(rests) == 2
    assert rests[0][0] == 0.0
    assert abs(rests[0][1] - 1.0) < 0.05
    assert abs(rests[1][0] - 2.0) < 0.05
    assert rests[1][1] == t[-1]
    values = np.where(t[:, None] < 1.5, 1.0, 3.0)
    assert np.allclose(gravity.mean_in_intervals(t, values, rests)[:, 0], [1.0, 3.0])
    with pytest.raises(ValueError, match="interval 0 .* holds no sample"):
        gravity.mean_in_intervals(t, values, [(10.0, 11.0)])


def test_compensate_with_imu_across_clocks():
    # A static tool: IMU at 100 Hz, F/T at 200 Hz with another phase; the contact wrench is zero.
    R = rotation_about_axis(np.array([1.0, 0, 0]), 0.7)
    g_sensor = R.T @ G_DOWN
    imu_t = np.arange(0, 1, 0.01) + 0.003
    ft_t = np.arange(0.004, 0.99, 0.005)
    accel = np.tile(-g_sensor, (len(imu_t), 1))
    gyro = np.zeros_like(accel)
    wrench = np.tile(static_readings(R[None])[1][0], (len(ft_t), 1))
    contact = gravity.compensate_with_imu(ft_t, wrench, imu_t, accel, gyro, np.eye(3), TOOL)
    assert contact.shape == (len(ft_t), 6)
    assert np.allclose(contact, 0.0, atol=1e-9)

    with pytest.raises(ValueError, match=r"F/T sample 0 at -99.996 s lies outside the IMU's clock \(0.003-0.993 s\)"):
        gravity.compensate_with_imu(ft_t - 100.0, wrench, imu_t, accel, gyro, np.eye(3), TOOL)


def test_a_recording_compensated_with_wrong_units_columns_or_gravity_sign_is_named(recwarn):
    # 2 s at 200 Hz of a tool turning freely, pressed with 20 N (three times its weight) 60 % of the time.
    n = 400
    R = np.stack([rotation_about_axis(np.array([1.0, 0.3, 0.0]), a) for a in np.linspace(0, 1.2, n)])
    g_sensor, wrench = static_readings(R)
    wrench[: int(0.6 * n), 2] += 20.0
    t = np.arange(n) * 0.005
    contact = gravity.compensate(wrench, g_sensor, TOOL)  # the right one: silent (a warning fails the test)
    assert np.allclose(contact[: int(0.6 * n), 2], 20.0)
    assert np.allclose(contact[int(0.6 * n):], 0.0, atol=1e-9)
    swapped = np.concatenate([wrench[:, 3:], wrench[:, :3]], axis=1)
    accel = -g_sensor  # what the accelerometer reads at rest (specific force, +g up)
    for wrong in (dict(wrench=wrench * 1000.0), dict(wrench=swapped)):
        with pytest.warns(gravity.CompensationWarning, match="never falls below .* over half the tool's weight"):
            gravity.compensate(wrong["wrench"], g_sensor, TOOL)
    with pytest.warns(gravity.CompensationWarning, match=r"gravity the accelerometer's reading negated"):
        gravity.compensate_with_imu(t, wrench, t, -accel, np.zeros_like(accel), np.eye(3), TOOL)  # sign flipped
    # A short window, or a policy's of any length (recording=False), is not judged: it may all be contact.
    gravity.compensate(wrench[:50] * 1000.0, g_sensor[:50], TOOL)
    gravity.compensate(wrench[:240], g_sensor[:240], TOOL, recording=False)


@settings(max_examples=20)
@given(st.lists(st.integers(1, 40), min_size=1, max_size=6), st.integers(0, 1000))
def test_the_filter_extended_in_pieces_is_the_filter_over_the_whole(pieces, seed):
    rng = np.random.default_rng(seed)
    n = sum(pieces)
    t = np.cumsum(rng.uniform(0.002, 0.01, n))
    accel = np.array([0.0, 0.0, 9.81]) + rng.normal(size=(n, 3)) * 0.5
    accel[: rng.integers(0, 5)] *= 3.0  # a shake at the start: the start reading waits for a plausible one
    gyro = rng.normal(size=(n, 3)) * 0.3
    whole = gravity.estimate_gravity(t, accel, gyro)
    stream, start = gravity.GravityFilter(), 0
    for size in pieces:
        out = stream.extend(t[start:start + size], accel[start:start + size], gyro[start:start + size])
        start += size
        np.testing.assert_array_equal(out, gravity.estimate_gravity(t[:start], accel[:start], gyro[:start]))
    assert len(stream) == n
    assert np.array_equal(out, whole)
    with pytest.raises(ValueError, match="strictly increasing"):
        stream.extend(t[:1], accel[:1], gyro[:1])  # earlier than what it has
