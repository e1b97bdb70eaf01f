import numpy as np
import pytest

from manipforce_lite.sim.collect import Collector, RecorderSpec
from manipforce_lite.sim.tasks import get_task
from manipforce_lite.sim.tasks.battery_disassembly import BatteryDisassemblyExpert


@pytest.fixture(scope="module")
def collector():
    with Collector(get_task("battery_disassembly"), None) as c:
        yield c


def test_reset_is_seeded_and_within_the_ranges(collector):
    task = collector.task
    c = task.config
    task.reset(7)
    first = (task.params.tray_xy_m.copy(), task.params.thickness_m, task.params.retention_n)
    task.reset(7)
    assert np.array_equal(first[0], task.params.tray_xy_m)
    assert (first[1:] == (task.params.thickness_m,
                          task.params.retention_n))
    for seed in range(20):
        task.reset(seed)
        p = task.params
        assert 0.003 <= p.thickness_m <= 0.018
        assert 0.002 <= p.start_height_m <= 0.006
        assert 2.0 <= p.retention_n <= 8.0
        assert 0.010 <= p.flex_slack_m <= 0.016
        # The cell starts clipped and flush; the hook hovers over the gap, the floor the cell's
        # thickness and the pocket's depth below the tray's top.
        assert abs(task.lift_m()) < 1e-9
        assert not task.popped
        assert task.damage is None
        assert not task.success()
        hook = task.hook_bottom_m()
        assert hook[2] - c.tray_top_m == pytest.approx(p.start_height_m, abs=2e-4)
        lo, hi = task.stroke_window_m()
        assert lo == pytest.approx(p.start_height_m + p.thickness_m + c.pocket_depth_m - 0.0004)
        assert hi - lo == pytest.approx(0.0004 + p.floor_limit_n / 1500.0)
        assert task.model.jnt_range[task._hinge, 1] * c.cell_size_m[0] == pytest.approx(p.flex_slack_m)


def test_expert_lifts_the_cell_out_of_its_clip_without_overloading_anything(collector):
    for seed in (200, 201, 202):
        result = collector.run(seed)
        task, events = collector.task, collector.task.events()
        assert result.success and result.lenient_success and events["damage"] is None, (result.phases, events)
        assert [p for p, _ in result.phases] == ["insert", "hook", "pry", "ease", "lift", "hold"]
        # It pressed the floor lightly, and stopped lifting where the cable went taut, far below its strength.
        assert events["peak_floor_load_n"] < 1.5 < events["floor_limit_n"]
        assert events["peak_flex_load_n"] < 1.5 < events["flex_strength_n"]
        assert task.reached_bottom
        assert task.lift_m() == pytest.approx(task.params.flex_slack_m, abs=5e-4)
        # Its answer to the pop, from the pop to the lift, fits the policy's F/T window.
        answer_s = dict(result.phases)["lift"] - events["event_s"]
        assert 0.1 < answer_s <= BatteryDisassemblyExpert.answer_latency_s + 0.01 <= task.ft_window_s


def test_the_floor_and_the_pop_show_in_the_200_hz_ft():
    """Recorded at 200 Hz with the sensor's noise: the floor is a push (the blade's axial load
    rising from nothing), the pop a fall of the pull many times the noise within 20 ms."""
    recorder = RecorderSpec(wrist_px=16)
    noise_n = recorder.ft.force_noise_std_n
    with Collector(get_task("battery_disassembly"), recorder) as c:
        result = c.run(300)
        phases, pop = dict(result.phases), result.events["event_s"]
        ft = result.episode.streams["ft_raw"]
        pull = ft.data[:, 2] - np.median(ft.data[ft.time_s < 0.3, 2])  # free in the air at the start
        t = ft.time_s
        pressed = pull[(t > phases["hook"] - 0.1) & (t < phases["hook"])]
        assert np.median(pressed) < -0.5
        assert np.all(np.abs(pull[t < 0.3]) < 5 * noise_n)
        before = np.median(pull[(t > pop - 0.05) & (t < pop)])
        during = pull[(t >= pop) & (t <= pop + 0.02)]
        assert len(during) >= 3
        assert before > c.task.params.retention_n * 0.8
        assert before - during.min() > 10 * noise_n, (before, during)


def test_failure_modes_are_not_success(collector, run_blind):
    task = collector.task
    task.reset(5)
    lo, hi = task.stroke_window_m()
    fitted = dict(insert_mm=1000 * (lo + hi) / 2, hook_mm=2.7, pry_s=3.0)
    # Within the window it works: popped, lifted clear, held still.
    assert run_blind(collector, 5, pry_mm=1000 * (hi - lo) / 2 + 8.0, **fitted).success
    # Pushed 4 mm past the window, the hand's spring overloads the floor.
    deep = run_blind(collector, 5, **{**fitted, "insert_mm": 1000 * hi + 4.0}, pry_mm=10.0)
    assert deep.events["damage"] == "tray overloaded"
    assert not deep.success
    assert not deep.lenient_success
    # The hook never slid under the cell: pulled up, the blade leaves the gap without it.
    missed = run_blind(collector, 5, **{**fitted, "hook_mm": 0.0}, pry_mm=30.0)
    assert missed.events["damage"] == "slipped out"
    assert missed.events["event_s"] is None
    assert not missed.success
    # Lifted on past the cable's slack: torn.
    yanked = run_blind(collector, 5, pry_mm=1000 * task.params.flex_slack_m + 8.0, **fitted)
    assert yanked.events["event_s"] is not None
    assert yanked.events["damage"] == "flex torn"
    assert not yanked.success
    assert not yanked.lenient_success


def test_no_single_blind_insertion_fits_every_episode(collector, run_blind):
    """The blind family fails where it must: an insertion that works in one episode leaves the
    hook above the cell's bottom in one whose floor is 3 mm deeper (it slips out) and overloads
    the floor in one whose floor is 3 mm shallower; a fixed insertion fits few episodes."""
    task = collector.task
    windows = {}
    for seed in range(50_000, 50_300):
        task.reset(seed)
        windows[seed] = task.stroke_window_m()
    middle = sorted(windows, key=lambda s: windows[s][0])[len(windows) // 2]
    lo, hi = windows[middle]
    insert = (lo + hi) / 2
    deeper = next(s for s in windows if windows[s][0] > insert + 0.003)
    shallower = next(s for s in windows if windows[s][1] < insert - 0.003)
    fitted = dict(insert_mm=1000 * insert, hook_mm=2.7, pry_mm=9.0, pry_s=3.0)
    assert run_blind(collector, middle, **fitted).success
    high = run_blind(collector, deeper, **fitted)
    assert not high.success
    assert high.events["event_s"] is None
    assert high.events["damage"] in (None, "slipped out")
    pressed = run_blind(collector, shallower, **fitted)
    assert not pressed.success
    assert pressed.events["damage"] == "tray overloaded"
    fits = max(sum(w[0] <= x <= w[1] for w in windows.values()) for x, _ in windows.values())
    assert fits < 0.25 * len(windows)  # 18 % over 1000 seeds


def test_a_slowed_approach_slows_only_the_descent_in_the_gap(collector):
    """``approach_scale`` paces the demonstrator where the floor may be, and only there: above the
    tray's top and after the touch it moves as its own seed says."""
    task = collector.task
    own, slowed = collector.run(203), collector.run(203, approach_scale=0.4)
    assert own.success and slowed.success
    assert slowed.episode.meta["approach_scale"] == 0.4 and "approach_scale" not in own.episode.meta
    # The floor lies 4-19 mm below the tray's top, so the descent in the gap takes 2.5 times as long.
    task.reset(203)
    expert = BatteryDisassemblyExpert(task, 203)
    gap_m = task.params.thickness_m + task.config.pocket_depth_m
    touched = lambda result: dict(result.phases)["hook"]  # noqa: E731
    extra_s = gap_m / (0.4 * expert.approach_m_per_s) - gap_m / expert.approach_m_per_s
    assert touched(slowed) - touched(own) == pytest.approx(extra_s, rel=0.1)
    # What follows the touch is the same demonstration, shifted in time.
    phases = lambda result: [(p, t - touched(result)) for p, t in result.phases if p != "insert"]  # noqa: E731
    assert [p for p, _ in phases(slowed)] == [p for p, _ in phases(own)]
    assert np.allclose([t for _, t in phases(slowed)], [t for _, t in phases(own)], atol=0.05)
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        collector.run(203, approach_scale=1.5)


def test_only_a_demonstrator_with_a_free_approach_can_slow_it():
    with Collector(get_task("gear_assembly"), None) as gear:
        with pytest.raises(ValueError, match="GearExpert has no free approach"):
            gear.run(0, approach_scale=0.5)
