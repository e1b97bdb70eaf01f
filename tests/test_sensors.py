import numpy as np
import pytest

from manipforce_lite.sim.motions import WaypointMotion, calibration_poses, tilt_test_poses
from manipforce_lite.hardware import FTSensorRange
from manipforce_lite.sim.sensors import FTSensorSpec, IMUSpec, OverloadMonitor, record, sample_times
from manipforce_lite.geometry import rotation_angle


@pytest.mark.parametrize("rate_hz, expected_step", [(200.0, 5), (1000.0, 1), (100.0, 10)])
def test_rates_that_divide_the_physics_rate_sample_evenly(rate_hz, expected_step):
    steps = sample_times(1.0, rate_hz, 0.001)
    assert len(steps) == int(rate_hz)
    assert np.all(np.diff(steps) == expected_step)


def test_other_rates_keep_their_average_rate():
    for rate in (30.0, 60.0, 120.0):
        steps = sample_times(2.0, rate, 0.001)
        assert len(steps) == int(2 * rate)
        assert np.isclose(np.mean(np.diff(steps)) * 0.001, 1 / rate, rtol=0.01)
        assert np.abs(steps * 0.001 - np.arange(len(steps)) / rate).max() <= 0.0005 + 1e-12


def test_record_is_reproducible_and_noise_has_the_specified_size(device):
    hold = lambda t: device.target_pose()  # noqa: E731
    ft = FTSensorSpec(force_noise_std_n=0.1, torque_noise_std_nm=0.004)
    a = record(device, hold, 1.0, ft=ft, seed=7)
    b_log = record(device, hold, 1.0, ft=ft, seed=7)
    assert len(a.ft_times_s) == 200
    assert len(a.imu_times_s) == 200
    assert np.allclose(np.diff(a.ft_times_s), 0.005)
    noise = a.wrench_raw - a.truth["wrench"] - np.concatenate([ft.force_bias_n, ft.torque_bias_nm])
    assert np.allclose(noise.std(axis=0), [0.1] * 3 + [0.004] * 3, rtol=0.2)
    # Same seed, same noise (the physics differ only by where the device had come to rest).
    assert np.allclose(a.wrench_raw - a.truth["wrench"], b_log.wrench_raw - b_log.truth["wrench"])
    c = record(device, hold, 1.0, ft=ft, seed=8)
    assert not np.allclose(a.wrench_raw - a.truth["wrench"], c.wrench_raw - c.truth["wrench"])


def test_bias_drift_is_a_random_walk(device):
    hold = lambda t: device.target_pose()  # noqa: E731
    ft = FTSensorSpec(force_noise_std_n=0.0, torque_noise_std_nm=0.0, force_drift_n_per_sqrt_s=0.5)
    log = record(device, hold, 4.0, ft=ft, seed=0)
    offset = log.truth["force_bias_n"] - np.asarray(ft.force_bias_n)
    assert np.allclose(offset[0], 0.0, atol=0.1)
    assert 0.1 < np.abs(offset[-1]).max() < 3.0  # about 0.5 * sqrt(4) = 1 N after 4 s
    assert np.allclose(log.wrench_raw - log.truth["wrench"], np.concatenate(
        [log.truth["force_bias_n"], log.truth["torque_bias_nm"]], axis=1))


def test_imu_bias_and_rate(device):
    imu = IMUSpec(rate_hz=100.0, gyro_noise_std_rad_s=0.0, accel_noise_std_mps2=0.0)
    log = record(device, lambda t: device.target_pose(), 1.0, imu=imu)
    assert len(log.imu_times_s) == 100
    assert np.allclose(log.gyro_rad_s, imu.gyro_bias_rad_s, atol=1e-3)
    assert np.allclose(np.linalg.norm(log.accel_mps2, axis=1), 9.81, atol=0.01)


def test_invalid_sensor_specs():
    with pytest.raises(ValueError, match="rate_hz"):
        FTSensorSpec(rate_hz=0)
    with pytest.raises(ValueError, match="3 values"):
        IMUSpec(gyro_bias_rad_s=(0.0, 1.0))


def test_waypoint_motion_rests_and_moves_smoothly():
    T0 = np.eye(4)
    poses = tilt_test_poses(T0, 90.0)
    assert len(poses) == 9
    motion = WaypointMotion(tuple(poses), hold_s=1.0, move_s=2.0)
    assert motion.duration_s == 9 * 1.0 + 8 * 2.0
    for (start, end), T in zip(motion.rest_intervals, poses):
        assert np.allclose(motion(start), T)
        assert np.allclose(motion(end), T)
    mid = motion(1.0 + 1.0)  # halfway through the first move: 45 deg about x
    assert np.isclose(np.degrees(rotation_angle(mid[:3, :3])), 45.0)
    # Minimum jerk: a small step near the end of a move turns the device very little.
    near_end = rotation_angle(motion(2.99)[:3, :3].T @ motion(3.0)[:3, :3])
    assert near_end < 1e-4


def test_calibration_poses_start_with_the_three_exciting_ones():
    poses = calibration_poses(np.eye(4), 6, seed=1)
    assert len(poses) == 6
    assert np.allclose(poses[0], np.eye(4))
    assert np.isclose(np.degrees(rotation_angle(poses[1][:3, :3])), 90.0)
    with pytest.raises(ValueError, match="at least 3"):
        calibration_poses(np.eye(4), 2, seed=0)


def test_the_overload_monitor_keeps_peaks_per_axis_and_the_first_overload():
    limits = FTSensorRange("test", rated_force_n=200.0, rated_torque_nm=10.0)
    assert limits.load_fraction(np.array([[150.0, -199.0, 0, 0, 0, 5.0], [0, 0, 0, 0, -11.0, 0]])) == \
        pytest.approx([199.0 / 200.0, 1.1])
    monitor = OverloadMonitor(limits)
    assert not monitor.update(0.0, np.array([0, 0, -150.0, 0, 9.0, 0]))
    # Per axis, not the norm: 3 x 150 N is within range although the norm is 260 N.
    assert not monitor.update(0.1, np.array([150.0, 150.0, -150.0, 0, 0, 0]))
    assert monitor.update(0.2, np.array([0, 0, 0, 0, 0, -10.5]))
    assert monitor.update(0.3, np.zeros(6))
    assert monitor.overloaded_s == 0.2
    events = monitor.events({"damage": None, "peak_gear_force_n": 3.0})
    assert events == {"damage": "sensor overloaded", "peak_gear_force_n": 3.0, "peak_sensor_force_n": 150.0,
                      "peak_sensor_torque_nm": 10.5, "sensor_overloaded_s": 0.2}
    # A part the task broke first keeps its own damage.
    assert monitor.events({"damage": "gear cracked"})["damage"] == "gear cracked"
    with pytest.raises(ValueError, match="must be positive"):
        FTSensorRange("test", 0.0, 10.0)
