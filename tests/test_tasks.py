import numpy as np
import pytest

from manipforce_lite.geometry import make_transform, rotation_about_axis
from manipforce_lite.sim.collect import Collector
from manipforce_lite.sim.tasks import get_task


@pytest.fixture(scope="module")
def collector():
    with Collector(get_task("gear_assembly"), None) as c:
        yield c


def test_reset_is_seeded_and_within_the_ranges(collector):
    task = collector.task
    poses = []
    for seed in (3, 3, 4):
        task.reset(seed)
        poses.append((task.shaft_xy.copy(), task.shaft_yaw))
    assert np.array_equal(poses[0][0], poses[1][0]) and poses[0][1] == poses[1][1]
    assert not np.array_equal(poses[0][0], poses[2][0])
    for seed in range(20):
        task.reset(seed)
        assert np.all(np.abs(task.shaft_xy - task.config.nominal_xy_m) <= 0.02)
        assert abs(np.degrees(task.shaft_yaw)) <= 20
        assert task.grasped and not task.success()  # an episode starts with the gear in hand


def test_expert_succeeds(collector):
    results = [collector.run(seed) for seed in range(200, 205)]
    assert all(r.success for r in results), [r.phases for r in results]


def test_the_key_blocks_a_misaligned_gear(collector):
    """Pushed straight down 30 deg off the key, the gear stops on the key's top; aligned, it seats."""
    task, device = collector.task, collector.device
    c = task.config
    for offset_deg, seated in ((30.0, False), (0.0, True)):
        task.reset(0)
        # Hold the gear over the shaft axis with its keyway `offset_deg` from the key.
        yaw = task.shaft_yaw - task.gear_yaw_in_hand + np.deg2rad(offset_deg)
        R = rotation_about_axis(np.array([0, 0, 1.0]), yaw) @ np.diag([1.0, -1.0, -1.0])
        tcp_in_ft = np.array([0.0, 0.0, 0.205])
        for z in np.linspace(c.shaft_top_z_m + 0.01, c.seated_z_m - 0.003, 1500):
            device.set_target(make_transform(R, np.array([*task.shaft_xy, z]) - R @ tcp_in_ft))
            device.step()
        device.settle(0.3)
        gear_z = task.object_pose()[2, 3]
        if seated:
            assert gear_z < c.seated_z_m + 0.001
        else:
            assert gear_z > c.key_top_z_m + c.gear_thickness_m / 2 - 0.002


def test_unknown_task():
    with pytest.raises(ValueError, match="unknown task 'juggling'"):
        get_task("juggling")


def test_the_expert_presses_by_feel(collector):
    """In contact the demonstrator moves its target by the force it feels (integral force
    control), so its commanded motion depends on the F/T."""
    task = collector.task
    task.reset(0)
    expert = task.expert(0)
    expert._target = task.device.tcp_pose().copy()
    z0, tcp_z = expert._target[2, 3], task.device.tcp_pose()[2, 3]
    assert expert._pressed_z(0.0) < z0 < expert._pressed_z(2 * expert.press_n)  # too light: down; too hard: up
    assert np.isclose(expert._pressed_z(expert.press_n), z0)
    step = z0 - expert._pressed_z(0.0)
    assert np.isclose(step, expert.press_n / (1500.0 * expert.press_time_constant_s) / expert.control_hz)
    expert._target[2, 3] = tcp_z - 1.0  # far below: the hand never presses more than twice its force
    assert np.isclose(expert._pressed_z(0.0), tcp_z - 2 * expert.press_n / 1500.0)
