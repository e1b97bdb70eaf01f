import numpy as np
import pytest

from manipforce_lite.gravity import ToolParams
from manipforce_lite.sim.collect import Collector, RecorderSpec
from manipforce_lite.sim.rollout import ReplayPolicy, RolloutSpec, rollout
from manipforce_lite.sim.tasks import get_task
from manipforce_lite.sim.tasks.lan_plug_insertion import LanPlugExpert


@pytest.fixture(scope="module")
def collector():
    with Collector(get_task("lan_plug_insertion"), None) as c:
        yield c


def test_reset_is_seeded_and_within_the_ranges(collector):
    task = collector.task
    c = task.config
    task.reset(7)
    first = (task.params.jack_xy_m.copy(), task.params.engagement_m, task.params.snap_force_n)
    task.reset(7)
    assert np.array_equal(first[0], task.params.jack_xy_m)
    assert first[1:] == (task.params.engagement_m, task.params.snap_force_n)
    for seed in range(20):
        task.reset(seed)
        p = task.params
        assert np.all(np.abs(p.jack_xy_m - c.nominal_xy_m) <= c.xy_range_m)
        assert abs(np.degrees(p.jack_yaw_rad)) <= c.yaw_range_deg
        assert 2.5 <= p.snap_force_n <= 10.0
        assert p.snap_force_n + 1.5 <= p.damage_force_n <= p.snap_force_n + 3.0
        # The plug starts in hand, its tip in the jack's mouth at the drawn depth, not latched.
        assert task.grasped
        assert not task.latched
        assert not task.success()
        assert task.damage is None
        assert abs(task.depth_m() - p.engagement_m) < 1e-4
        T = task.object_pose()
        assert np.linalg.norm(T[:2, 3] - p.jack_xy_m) < 1e-4
        assert T[2, 2] > 0.9999


def test_expert_succeeds_without_damage(collector):
    for seed in range(200, 204):
        result = collector.run(seed)
        events = collector.task.events()
        assert result.success and result.lenient_success and events["damage"] is None, (result.phases, events)
        assert [p for p, _ in result.phases] == ["slide", "push", "ease", "release"]
        # Its whole answer, from the event to the fingers opening, fits the policy's F/T window.
        answer_s = dict(result.phases)["release"] - events["event_s"]
        assert 0.05 < answer_s <= LanPlugExpert.answer_latency_s + 0.01, answer_s
        # It stops pushing soon after the click: the stop never carries much over the snap force.
        assert events["event_s"] is not None
        assert events["peak_stop_n"] < events["snap_force_n"] + 1.2 < events["damage_force_n"]


def test_the_click_is_a_short_transient_in_the_200_hz_ft():
    """Recorded at 200 Hz with the sensor's noise, the click is a dip of the axial load many
    times the noise, over within 20 ms: the load is back at its new level after that."""
    recorder = RecorderSpec(wrist_px=16)
    noise_n = recorder.ft.force_noise_std_n
    with Collector(get_task("lan_plug_insertion"), recorder) as c:
        for seed in (300, 301):
            result = c.run(seed)
            click = result.events["event_s"]
            ft = result.episode.streams["ft_raw"]
            t, load = ft.time_s - click, -ft.data[:, 2]  # the tool points down: pushing is -z
            before = np.median(load[(t > -0.05) & (t < 0.0)])
            during = load[(t >= 0.0) & (t <= 0.015)]
            after = load[(t > 0.02) & (t < 0.045)]  # the expert eases 50 ms after at the earliest
            assert len(during) >= 2  # the dip is sampled at 200 Hz
            assert before - during.min() > 5 * noise_n, (before, during)
            assert np.all(np.abs(after - np.median(after)) < 5 * noise_n), after


def test_failure_modes_are_not_success(collector, run_blind):
    task, device = collector.task, collector.device
    # Let go at the start: the plug is not latched, the tab leaves it on its ramp.
    task.reset(5)
    device.set_gripper_width(0.02)
    task.release()
    for _ in range(1000):
        device.step()
        task.after_step()
    assert not task.latched
    assert task.depth_m() < task.config.click_depth_m
    assert not task.success()
    assert not task.lenient_success()
    assert task.decided()
    # Pushed far past the click: the hand's spring crushes the jack's contacts.
    pushed = run_blind(collector, 5, push_mm=25.0, push_s=2.0, hold_s=0.3, back_mm=5.0)
    assert pushed.events["event_s"] is not None
    assert pushed.events["damage"] == "jack damaged"
    assert not pushed.success
    assert not pushed.lenient_success
    # Latched but never let go: lenient, not strict.
    task.reset(5)
    lo, hi = task.stroke_window_m()
    script = task.blind_family(push_mm=1000 * (lo + hi) / 2, push_s=2.0, hold_s=0.3, back_mm=0.0)
    held_on = ReplayPolicy(script.actions()[:-15])  # without the last 0.5 s: the jaws never open
    result = rollout(held_on, task, 5, ToolParams(0.7, np.zeros(3)), RolloutSpec(max_duration_s=5.0), collector=collector)
    assert result.lenient_success
    assert not result.success
    assert task.grasped

def test_no_single_blind_stroke_fits_every_episode(collector, run_blind):
    """The blind family fails where it must: a stroke that latches the plug in one episode
    leaves it unlatched in an episode that needs 3 mm more, and crushes the jack in one that
    allows 3 mm less; a stroke that clicks every episode damages most."""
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
    fitted = dict(push_mm=1000 * stroke, push_s=3.0, hold_s=0.3, back_mm=3.0)
    assert run_blind(collector, middle, **fitted).success
    short = run_blind(collector, longer, **fitted)
    assert not short.success
    assert short.events["event_s"] is None
    assert short.events["damage"] is None
    crushed = run_blind(collector, shorter, **fitted)
    assert not crushed.success
    assert crushed.events["damage"] == "jack damaged"
    deepest = max(needed.values())
    reaching = sum(w[1] > deepest for w in windows.values())
    assert reaching < 0.1 * len(windows)  # of the episodes, few allow the stroke that clicks them all


def test_the_cameras_see_little_of_the_click():
    from manipforce_lite.sim.collect import event_pixels

    counts = event_pixels("lan_plug_insertion", 64, [50_000, 50_001])
    assert set(counts) == {"cam_wide", "cam_close"}
    assert all(len(v) == 2 for v in counts.values())
    assert max(max(v) for v in counts.values()) < 10  # of 4096 pixels
    assert max(event_pixels("lan_plug_insertion", 64, [50_000], threshold=0)["cam_close"]) > 0  # it does move
