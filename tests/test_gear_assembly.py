import numpy as np
import pytest

from manipforce_lite.geometry import make_transform, rotation_about_axis
from manipforce_lite.sim.collect import Collector
from manipforce_lite.sim.tasks import get_task
from manipforce_lite.sim.tasks.gear_assembly import GearAssembly, GearAssemblyConfig


@pytest.fixture(scope="module")
def collector():
    with Collector(get_task("gear_assembly"), None) as c:
        yield c


def test_reset_is_seeded_and_within_the_ranges(collector):
    task = collector.task
    c = task.config
    draws = []
    for seed in (3, 3, 4):
        task.reset(seed)
        draws.append((task.shaft_xy.copy(), task.params.keyway_offset_rad, task.params.strip_torque_nm))
    assert np.array_equal(draws[0][0], draws[1][0])
    assert draws[0][1:] == draws[1][1:]
    assert not np.array_equal(draws[0][0], draws[2][0])
    assert draws[0][1] != draws[2][1]
    offsets = []
    for seed in range(30):
        task.reset(seed)
        p = task.params
        assert np.all(np.abs(task.shaft_xy - c.nominal_xy_m) <= 0.02)
        assert abs(np.degrees(task.shaft_yaw)) <= 20
        assert 0.0 <= p.fixture_z_m <= 0.008
        assert 0.8 <= p.strip_torque_nm <= 1.5
        assert 12.0 <= p.crack_force_n <= 18.0
        assert task.grasped
        assert not task.success()
        assert task.damage is None  # the gear starts in hand, intact
        # ... its bore on the shaft (bottom 2-6 mm below the top), the keyway 10-60 deg clockwise of the key.
        T = task.object_pose()
        assert np.linalg.norm(T[:2, 3] - task.shaft_xy) < c.clearance_m
        below_top = p.fixture_z_m + c.shaft_top_z_m + c.gear_thickness_m / 2 - T[2, 3]
        assert 0.002 - 1e-6 <= below_top <= 0.006 + 1e-6
        keyway_deg = np.degrees(np.angle(np.exp(1j * (np.arctan2(T[1, 0], T[0, 0]) - task.shaft_yaw))))
        assert -60 - 1e-6 <= keyway_deg <= -10 + 1e-6
        assert np.isclose(-keyway_deg, np.degrees(p.keyway_offset_rad))
        offsets.append(-keyway_deg)
    assert max(offsets) - min(offsets) > 35  # no single turn fits every episode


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
        landed.append(task.seated())
        assert not task.success()
        assert task.lenient_success() == task.seated()
    assert not all(landed)  # most stand on the key


def test_expert_succeeds_without_damage(collector):
    for seed in range(200, 204):
        result = collector.run(seed)
        events = collector.task.events()
        assert result.success and events["damage"] is None, (result.phases, events)
        expert_effort = collector.task.expert(seed).effort_nm
        # It turns with a limited effort and presses by feel, far below the part's limits.
        assert events["peak_twist_nm"] < expert_effort + 0.1 < events["strip_torque_nm"]
        assert events["peak_axial_n"] < 6.0 < events["crack_force_n"]
        assert [p for p, _ in result.phases][:3] == ["slide", "align", "insert"]


def _pose_over_shaft(task, offset_deg: float, z_m: float) -> np.ndarray:
    """T_world_ft putting the gear over the shaft at height ``z_m`` above the fixture, its
    keyway ``offset_deg`` counterclockwise of where it meets the key."""
    yaw = task.shaft_yaw - task.gear_yaw_in_hand + np.deg2rad(offset_deg)
    R = rotation_about_axis(np.array([0, 0, 1.0]), yaw) @ np.diag([1.0, -1.0, -1.0])
    return make_transform(R, np.array([*task.shaft_xy, task.params.fixture_z_m + z_m]) - R @ task.tcp_in_tool)


def _press_straight_down(collector, offset_deg: float, depth_m: float, seed: int = 0) -> np.ndarray:
    """Lift the gear over the shaft with its keyway ``offset_deg`` from the key, push the target
    straight down to ``depth_m`` below the seat, settle; the sensor's wrench (N, Nm, sensor frame)."""
    task, device = collector.task, collector.device
    c = task.config
    task.reset(seed)
    for z in np.linspace(c.shaft_top_z_m + 0.01, c.seated_z_m - depth_m, 1500):
        device.set_target(_pose_over_shaft(task, offset_deg, z))
        device.step()
        task.after_step()
    for _ in range(300):
        device.step()
        task.after_step()
    return device.wrench()


def test_the_key_blocks_a_misaligned_gear(collector):
    """Pushed straight down 30 deg off the key, the gear stops on the key's top; aligned, it seats."""
    c = collector.task.config
    _press_straight_down(collector, 30.0, 0.003)
    assert collector.task.object_pose()[2, 3] > collector.task.params.fixture_z_m + c.key_top_z_m + c.gear_thickness_m / 2 - 0.001
    _press_straight_down(collector, 0.0, 0.003)
    assert collector.task.seated()
    assert collector.task.damage is None


def test_standing_on_the_key_shows_as_a_tilting_moment(collector):
    """What the cameras cannot tell apart, the F/T can: pressing with the same target offset, a
    gear standing on the key loads one side (a tilting moment of about load x 4 mm), a seated one is centred."""
    c = collector.task.config
    depth = 0.002  # target below the place where the gear stops
    free = _press_straight_down(collector, 0.0, -0.03)  # held above the shaft: the tool's weight only
    on_key = _press_straight_down(collector, 30.0, depth - c.key_height_m) - free
    seated = _press_straight_down(collector, 0.0, depth) - free
    load_on_key, load_seated = -on_key[2], -seated[2]
    assert load_on_key > 1.0
    assert load_seated > 1.0
    moment = lambda w: np.linalg.norm(w[3:5])  # noqa: E731
    assert moment(on_key) > 0.002 * load_on_key  # measured: about 4 mm x load
    assert moment(seated) < 0.5 * moment(on_key)


def test_pressing_too_hard_cracks_the_gear(collector):
    """A seated gear pressed with a target 14 mm below the seat (about 21 N) cracks: a failure,
    strict and lenient, though the gear is where it should be."""
    _press_straight_down(collector, 0.0, 0.014)
    task = collector.task
    assert task.damage == "gear cracked"
    assert task.seated()
    assert not task.lenient_success()
    assert task.peak_axial_n > task.params.crack_force_n


def test_turning_past_the_key_strips_it(collector):
    """Seated over the key and turned on 10 deg more, the key's twist passes its strip torque: the
    key shears, stops colliding, and the gear turns freely on the shaft."""
    task, device = collector.task, collector.device
    _press_straight_down(collector, 0.0, 0.001)
    assert task.seated()
    assert task.damage is None
    for k in range(1, 501):
        device.set_target(_pose_over_shaft(task, 10.0 * k / 500, task.config.seated_z_m - 0.001))
        device.step()
        task.after_step()
    assert task.damage == "key stripped"
    assert task.peak_twist_nm > task.params.strip_torque_nm
    assert not task.lenient_success()
    assert task.model.geom_contype[task._key_geoms].max() == 0
    task.reset(0)  # the next episode's key is whole again
    assert task.damage is None
    assert task.model.geom_contype[task._key_geoms].min() > 0


def test_a_keyway_that_starts_aligned_needs_no_turn():
    with Collector(GearAssembly(GearAssemblyConfig(start_keyway_offset_range_deg=(0.0, 0.0))), None) as c:
        result = c.run(3)
    assert result.success
    assert [p for p, _ in result.phases] == ["slide", "insert", "pause", "release"]


def test_the_expert_presses_by_feel(collector):
    """In contact the demonstrator moves its target by the force it feels (integral force
    control), so its commanded motion depends on the F/T."""
    task = collector.task
    task.reset(0)
    expert = task.expert(0)
    expert._target = task.device.tcp_pose().copy()
    z0, tcp_z = expert._target[2, 3], task.device.tcp_pose()[2, 3]
    press = expert.press_n
    assert expert._pressed_z(0.0, press) < z0 < expert._pressed_z(2 * press, press)  # too light: down; too hard: up
    assert np.isclose(expert._pressed_z(press, press), z0)
    step = z0 - expert._pressed_z(0.0, press)
    assert np.isclose(step, press / (1500.0 * expert.press_time_constant_s) / expert.control_hz)
    expert._target[2, 3] = tcp_z - 1.0  # far below: the hand never presses more than twice its force
    assert np.isclose(expert._pressed_z(0.0, press), tcp_z - 2 * press / 1500.0)

def test_the_expert_turns_with_a_limited_effort(collector):
    """Its turn slows as the felt twist nears its effort and stops there: the commanded rotation
    depends on the F/T, and it never twists harder than a person's grip would."""
    task = collector.task
    task.reset(0)
    expert = task.expert(0)
    expert._target = task.device.tcp_pose().copy()
    expert._yaw0 = 0.0
    for twist, expected in ((0.0, 1.0), (0.5 * expert.effort_nm, 0.5), (expert.effort_nm, 0.0), (2.0, 0.0)):
        before = expert._turned_rad
        expert._turn(twist)
        step = expert.turn_rate_rad_s * expert.speed / expert.control_hz
        assert np.isclose(expert._turned_rad - before, expected * step)


def test_no_single_blind_turn_fits_every_episode(collector, run_blind):
    """The blind family fails where it must: a script that seats the gear in one episode (turned
    just past that episode's keyway offset) strips the key in an episode whose offset is 20 deg
    smaller and leaves the gear on the key in one whose offset is 20 deg larger; a script
    turned past every offset strips the key in every episode it reaches."""
    task = collector.task
    offsets = {}
    for seed in range(50_000, 50_040):
        task.reset(seed)
        offsets[seed] = np.degrees(task.params.keyway_offset_rad)
    middle = min(offsets, key=lambda s: abs(offsets[s] - 35))
    smaller = min(offsets, key=lambda s: abs(offsets[s] - (offsets[middle] - 20)))
    larger = min(offsets, key=lambda s: abs(offsets[s] - (offsets[middle] + 20)))
    fitted = dict(slide_mm=14.0, slide_s=1.5, turn_deg=offsets[middle] + 2.0, turn_rate_deg_s=15.0, press_mm=1.0,
                  hold_s=0.5)
    assert run_blind(collector, middle, **fitted).success
    too_far = run_blind(collector, smaller, **fitted)
    assert not too_far.success
    assert too_far.events["damage"] == "key stripped"
    too_short = run_blind(collector, larger, **fitted)
    assert not too_short.success
    assert not too_short.lenient_success
    assert too_short.events["damage"] is None
    for seed in (smaller, middle):
        past_all = run_blind(collector, seed, **dict(fitted, turn_deg=70.0))
        assert not past_all.success
        assert past_all.events["damage"] == "key stripped"
