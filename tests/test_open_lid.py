import numpy as np
import pytest

from manipforce_lite.gravity import ToolParams
from manipforce_lite.sim.collect import Collector, RecorderSpec
from manipforce_lite.sim.rollout import ReplayPolicy, RolloutSpec, rollout
from manipforce_lite.sim.tasks import get_task
from manipforce_lite.sim.tasks.open_lid import OpenLidExpert


@pytest.fixture(scope="module")
def collector():
    with Collector(get_task("open_lid"), None) as c:
        yield c


def test_reset_is_seeded_and_within_the_ranges(collector):
    task = collector.task
    c = task.config
    task.reset(7)
    first = (task.params.box_xy_m.copy(), task.params.slack_m, task.params.release_force_n)
    task.reset(7)
    assert np.array_equal(first[0], task.params.box_xy_m)
    assert first[1:] == (task.params.slack_m, task.params.release_force_n)
    for seed in range(20):
        task.reset(seed)
        p = task.params
        assert 0.0005 <= p.slack_m <= 0.010
        assert 2.0 <= p.release_force_n <= 12.0
        assert 0.03 <= p.hinge_friction_n_m <= 0.12
        assert p.pop_pull_n + 1.5 <= p.tear_force_n <= p.pop_pull_n + 3.0
        # The pull that pops: the catch's force and the hinge's friction and the lid's weight, at the ring.
        assert p.pop_pull_n > p.release_force_n * c.box_size_m[0] / c.lever_m
        # The lid starts shut and latched, the ring in hand where the box was drawn.
        assert task.grasped
        assert not task.popped
        assert not task.success()
        assert task.damage is None
        assert abs(task.angle_rad()) < 1e-9
        assert task.model.jnt_range[task._slide][1] == p.slack_m
        assert np.linalg.norm(task.data.xpos[task._ring][:2] - p.box_xy_m) < 1e-6


def test_expert_pops_the_lid_without_tearing_the_handle(collector):
    for seed in range(200, 204):
        result = collector.run(seed)
        task, events = collector.task, collector.task.events()
        assert result.success and result.lenient_success and events["damage"] is None, (result.phases, events)
        assert [p for p, _ in result.phases] == ["take_up", "pull", "ease", "release"]
        # Its whole answer, from the event to the fingers opening, fits the policy's F/T window.
        answer_s = dict(result.phases)["release"] - events["event_s"]
        assert 0.05 < answer_s <= OpenLidExpert.answer_latency_s + 0.01, answer_s
        # It stops pulling soon after the pop, below the tear force; the lid stays open on its stay.
        assert events["event_s"] is not None
        assert events["peak_ring_pull_n"] < events["tear_force_n"] - 0.5
        assert task.front_lift_m() > task.config.ramp_m


def test_the_pop_is_a_short_transient_in_the_200_hz_ft():
    """Recorded at 200 Hz with the sensor's noise, the pop is a dip of the axial pull many
    times the noise, over within 20 ms: the load is back at its new level after that."""
    recorder = RecorderSpec(wrist_px=16)
    noise_n = recorder.ft.force_noise_std_n
    with Collector(get_task("open_lid"), recorder) as c:
        for seed in (300, 301):
            result = c.run(seed)
            pop = result.events["event_s"]
            ft = result.episode.streams["ft_raw"]
            t, pull = ft.time_s - pop, ft.data[:, 2]  # the tool points down: pulling up is +z
            before = np.median(pull[(t > -0.05) & (t < 0.0)])
            during = pull[(t >= 0.0) & (t <= 0.015)]
            after = pull[(t > 0.02) & (t < 0.045)]  # the expert eases 50 ms after at the earliest
            assert len(during) >= 2  # the dip is sampled at 200 Hz
            assert before - during.min() > 5 * noise_n, (before, during)
            assert np.all(np.abs(after - np.median(after)) < 5 * noise_n), after


def test_failure_modes_are_not_success(collector, run_blind):
    task, device = collector.task, collector.device
    # Let go at the start: the lid stays shut and latched.
    task.reset(5)
    device.set_gripper_width(0.02)
    task.release()
    for _ in range(1000):
        device.step()
        task.after_step()
    assert not task.popped
    assert task.front_lift_m() < task.config.ramp_m
    assert not task.success()
    assert not task.lenient_success()
    assert task.decided()
    # Pulled far past the pop: the hand's spring tears the handle against the stay.
    pulled = run_blind(collector, 5, pull_mm=25.0, pull_s=2.0, hold_s=0.3, back_mm=5.0)
    assert pulled.events["event_s"] is not None
    assert pulled.events["damage"] == "handle torn"
    assert not pulled.success
    assert not pulled.lenient_success
    # Popped but never let go: lenient, not strict.
    task.reset(5)
    lo, hi = task.stroke_window_m()
    script = task.blind_family(pull_mm=1000 * (lo + hi) / 2, pull_s=2.0, hold_s=0.3, back_mm=0.0)
    held_on = ReplayPolicy(script.actions()[:-15])  # without the last 0.5 s: the jaws never open
    result = rollout(held_on, task, 5, ToolParams(0.7, np.zeros(3)), RolloutSpec(max_duration_s=5.0), collector=collector)
    assert result.lenient_success
    assert not result.success
    assert task.grasped


def test_pushed_shut_the_lid_latches_again(collector, run_blind):
    task = collector.task
    task.reset(9)
    lo, hi = task.stroke_window_m()
    result = run_blind(collector, 9, pull_mm=1000 * (lo + hi) / 2, pull_s=2.0, hold_s=0.3, back_mm=0.0)
    assert result.success
    assert task.popped
    task.data.qpos[task._hinge_qpos] = 0.0  # the lid pushed shut
    task.after_step()
    assert not task.popped
    assert not task.success()


def test_no_single_blind_stroke_fits_every_episode(collector, run_blind):
    """The blind family fails where it must: a stroke that pops the lid in one episode leaves it
    latched in an episode that needs 3 mm more, and tears the handle in one that allows 3 mm
    less; a stroke that pops every episode tears most."""
    task = collector.task
    windows = {}
    for seed in range(50_000, 50_060):
        task.reset(seed)
        windows[seed] = task.stroke_window_m()
    needed = {s: lo for s, (lo, _) in windows.items()}
    middle = sorted(needed, key=needed.get)[len(needed) // 2]
    lo, hi = windows[middle]
    stroke = (lo + hi) / 2
    longer = next(s for s in needed if needed[s] > stroke + 0.003)
    shorter = next(s for s in needed if windows[s][1] < stroke - 0.003)
    fitted = dict(pull_mm=1000 * stroke, pull_s=3.0, hold_s=0.3, back_mm=3.0)
    assert run_blind(collector, middle, **fitted).success
    short = run_blind(collector, longer, **fitted)
    assert not short.success
    assert short.events["event_s"] is None
    assert short.events["damage"] is None
    torn = run_blind(collector, shorter, **fitted)
    assert not torn.success
    assert torn.events["damage"] == "handle torn"
    deepest = max(needed.values())
    reaching = sum(w[1] > deepest for w in windows.values())
    assert reaching < 0.2 * len(windows)  # of the episodes, few allow the stroke that pops them all
