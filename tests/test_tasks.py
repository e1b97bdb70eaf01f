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
        # ... its bore on the shaft (bottom 2-6 mm below the top), the keyway 5-35 deg clockwise of the key.
        T = task.object_pose()
        c = task.config
        assert np.linalg.norm(T[:2, 3] - task.shaft_xy) < c.clearance_m
        assert 0.002 - 1e-6 <= c.shaft_top_z_m + c.gear_thickness_m / 2 - T[2, 3] <= 0.006 + 1e-6
        keyway_deg = np.degrees(np.angle(np.exp(1j * (np.arctan2(T[1, 0], T[0, 0]) - task.shaft_yaw))))
        assert -35 - 1e-6 <= keyway_deg <= -5 + 1e-6


def test_a_dropped_gear_is_not_placed(collector):
    """Let go at the start, the gear falls down the shaft: from near the key it may bounce into
    the keyway, but only a gear seated when the fingers open counts."""
    task, device = collector.task, collector.device
    landed = []
    for seed in range(6):
        task.reset(seed)
        device.set_gripper_width(0.07)
        task.release()
        device.settle(1.0)
        landed.append(task._seated())
        assert not task.success()
    assert not all(landed)  # from about 20 deg off, it stands on the key


def test_expert_succeeds(collector):
    results = [collector.run(seed) for seed in range(200, 205)]
    assert all(r.success for r in results), [r.phases for r in results]


def _press_straight_down(collector, offset_deg: float, depth_m: float) -> np.ndarray:
    """Lift the gear over the shaft with its keyway ``offset_deg`` from the key, push the target
    straight down to ``depth_m`` below the seat, settle; the sensor's wrench (N, Nm, sensor frame)."""
    task, device = collector.task, collector.device
    c = task.config
    task.reset(0)
    yaw = task.shaft_yaw - task.gear_yaw_in_hand + np.deg2rad(offset_deg)
    R = rotation_about_axis(np.array([0, 0, 1.0]), yaw) @ np.diag([1.0, -1.0, -1.0])
    tcp_in_ft = np.array([0.0, 0.0, 0.205])
    for z in np.linspace(c.shaft_top_z_m + 0.01, c.seated_z_m - depth_m, 1500):
        device.set_target(make_transform(R, np.array([*task.shaft_xy, z]) - R @ tcp_in_ft))
        device.step()
    device.settle(0.3)
    return device.wrench()


def test_the_key_blocks_a_misaligned_gear(collector):
    """Pushed straight down 30 deg off the key, the gear stops on the key's top; aligned, it seats."""
    c = collector.task.config
    _press_straight_down(collector, 30.0, 0.003)
    assert collector.task.object_pose()[2, 3] > c.key_top_z_m + c.gear_thickness_m / 2 - 0.001
    _press_straight_down(collector, 0.0, 0.003)
    assert collector.task.object_pose()[2, 3] < c.seated_z_m + 0.001


def test_standing_on_the_key_shows_as_a_tilting_moment(collector):
    """What the cameras cannot tell apart, the F/T can: pressing with the same target offset, a
    gear standing on the key loads one side (a tilting moment of about load x 4 mm), a seated one is centred."""
    c = collector.task.config
    depth = 0.002  # target below the place where the gear stops
    free = _press_straight_down(collector, 0.0, -0.03)  # held above the shaft: the tool's weight only
    on_key = _press_straight_down(collector, 30.0, depth - c.key_height_m) - free
    seated = _press_straight_down(collector, 0.0, depth) - free
    load_on_key, load_seated = -on_key[2], -seated[2]
    assert load_on_key > 1.0 and load_seated > 1.0
    moment = lambda w: np.linalg.norm(w[3:5])  # noqa: E731
    assert moment(on_key) > 0.002 * load_on_key  # measured: about 4 mm x load
    assert moment(seated) < 0.5 * moment(on_key)


def test_a_keyway_that_starts_aligned_needs_no_turn():
    from manipforce_lite.sim.tasks.gear_assembly import GearAssembly, GearAssemblyConfig

    with Collector(GearAssembly(GearAssemblyConfig(start_keyway_offset_range_deg=(0.0, 0.0))), None) as c:
        result = c.run(3)
    assert result.success and [p for p, _ in result.phases] == ["slide", "insert", "pause", "release", "retreat"]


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
