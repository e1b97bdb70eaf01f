import numpy as np
import pytest

from manipforce_lite.sim.collect import Collector, RecorderSpec
from manipforce_lite.sim.tasks import get_task
from manipforce_lite.sim.tasks.battery_insertion import BatteryExpert


@pytest.fixture(scope="module")
def collector():
    with Collector(get_task("battery_insertion"), None) as c:
        yield c


def test_reset_is_seeded_and_within_the_ranges(collector):
    task = collector.task
    c = task.config
    task.reset(7)
    first = (task.params.holder_xy_m.copy(), task.params.compression_m, task.params.rib_force_n)
    task.reset(7)
    assert np.array_equal(first[0], task.params.holder_xy_m)
    assert first[1:] == (task.params.compression_m, task.params.rib_force_n)
    for seed in range(20):
        task.reset(seed)
        p = task.params
        assert 0.0015 <= p.compression_m <= 0.0045
        assert 800 <= p.spring_rate_n_per_m <= 2000
        assert 2 <= p.rib_force_n <= 6
        assert p.swing_load_n + 1.5 <= p.crush_force_n <= p.swing_load_n + 3
        assert p.rib_force_n + 2.5 <= p.floor_limit_n
        # The swing needs the compression plus the rim's overhang, at the spring's rate and preload.
        overhang = np.hypot(c.length_m, c.radius_m) - c.length_m
        assert abs(p.swing_load_n - p.preload_n - p.spring_rate_n_per_m * (p.compression_m + overhang)) < 1e-9
        # The cell starts in hand, tilted, on the uncompressed spring (its preload on the stop).
        assert task.grasped
        assert not task.clicked
        assert not task.success()
        assert task.damage is None
        assert abs(np.degrees(task.tilt_rad()) - np.degrees(p.start_tilt_rad)) < 1e-9
        assert task.compression_m() == 0
        assert 18 <= np.degrees(p.start_tilt_rad) <= 24
        assert abs(task.spring_load_n() - p.preload_n) < 1e-9


def test_expert_seats_the_cell_without_breaking_anything(collector):
    for seed in range(200, 204):
        result = collector.run(seed)
        task, events = collector.task, collector.task.events()
        assert result.success and result.lenient_success and events["damage"] is None, (result.phases, events)
        assert [p for p, _ in result.phases] == ["press", "swing", "snap", "ease", "release"]
        # Its whole answer, from the event to the fingers opening, fits the policy's F/T window.
        answer_s = dict(result.phases)["release"] - events["event_s"]
        assert 0.05 < answer_s <= BatteryExpert.answer_latency_s + 0.01, answer_s
        assert events["peak_spring_n"] < events["crush_force_n"]
        assert events["peak_floor_n"] < events["floor_limit_n"]
        # Seated: on the floor, the spring pressing the cell against the terminal's face.
        assert task.tilt_rad() < task.config.rib_click_rad
        assert task.compression_m() == pytest.approx(task.params.compression_m, abs=2e-4)


def test_the_click_is_a_short_transient_in_the_200_hz_ft():
    """Recorded at 200 Hz with the sensor's noise, the click is a drop of the moment that resists
    the swing many times the noise, over within 20 ms (4 samples above half its depth)."""
    recorder = RecorderSpec(wrist_px=16)
    noise = recorder.ft.torque_noise_std_nm
    with Collector(get_task("battery_insertion"), recorder) as c:
        for seed in (300, 301):
            result = c.run(seed)
            ft = result.episode.streams["ft_raw"]
            t = ft.time_s - result.events["event_s"]
            moment = c.task.event_signal(ft.data)  # what resists the swing; raw: the tool's weight in it
            before = np.median(moment[(t > -0.05) & (t < 0.0)])
            jump = before - moment[(t >= 0.0) & (t < 0.06)]  # the ribs give
            assert jump.max() > 20 * noise, jump
            assert np.sum(jump > 0.5 * jump.max()) <= 4, jump


def test_failure_modes_are_not_success(collector, run_blind):
    task, device = collector.task, collector.device
    # Let go at the start: the spring throws the cell out.
    task.reset(5)
    device.set_gripper_width(0.025)
    task.release()
    for _ in range(1000):
        device.step()
        task.after_step()
    assert task.ejected
    assert not task.success()
    assert not task.lenient_success()
    assert task.decided()
    assert task.events()["damage"] == "ejected"
    assert np.degrees(task.tilt_rad()) > 30
    # Pressed far into the spring: the coil is crushed.
    crushed = run_blind(collector, 5, press_mm=15.0, press_s=1.0, swing_deg=20.0, swing_s=1.0, hold_s=0.3, back_mm=0.0)
    assert crushed.events["damage"] == "spring crushed"
    assert not crushed.success
    # Not pressed but swung hard, 10 deg past the floor: the rim wedges the cell into the spring
    # and the ribs give, but the swing's overshoot cracks the floor.
    task.reset(5)
    forced = run_blind(collector, 5, press_mm=0.0, press_s=1.0, swing_deg=np.degrees(task.params.start_tilt_rad) + 10,
                    swing_s=1.5, hold_s=0.3, back_mm=0.0)
    assert forced.events["damage"] == "holder cracked"
    assert not forced.success
    # Swung short: the ribs never give and the cell, let go, is thrown out.
    short = run_blind(collector, 5, press_mm=5.0, press_s=1.0, swing_deg=10.0, swing_s=1.5, hold_s=0.3, back_mm=0.0)
    assert short.events["event_s"] is None
    assert short.events["damage"] == "ejected"
    assert not short.success


def test_pulled_back_out_the_ribs_let_go(collector):
    task = collector.task
    result = collector.run(11)
    assert result.success
    assert task.clicked
    task.data.qpos[task._tilt_q] = np.deg2rad(task.config.rib_tilt_deg + 0.5)
    task.after_step()
    assert not task.clicked
    assert not task.seated()


def test_a_blind_swing_must_match_the_start_and_the_ribs(collector, run_blind):
    """The swing's overshoot past the floor is what presses the ribs: too little and they do not
    give, too much and the floor cracks. A script fitted to one episode fails on others."""
    task = collector.task
    task.reset(50_003)
    lo, hi = task.stroke_window_m()
    fitted = None
    for extra_deg in np.arange(0.0, 2.0, 0.1):
        swing = np.degrees(task.params.start_tilt_rad) + extra_deg
        script = dict(press_mm=1000 * (lo + hi) / 2, press_s=2.0, swing_deg=swing, swing_s=2.0, press_on_mm=0.0,
                      hold_s=0.5, back_mm=2.0)
        if run_blind(collector, 50_003, **script).success:
            fitted = script
            break
    assert fitted is not None
    outcomes = [run_blind(collector, seed, **fitted) for seed in range(50_010, 50_020)]
    assert sum(r.success for r in outcomes) <= 4
    assert any(r.events["damage"] not in (None, "ejected") or r.events["event_s"] is None for r in outcomes)


def test_the_cameras_see_the_swing_but_not_the_click():
    """The wrist cameras turn with the cell about its negative end; the work mat's grid shows
    the swing from the rim (16 deg) to the ribs (1 deg) in a fifth of each 64 px view (without
    the mat, at most 600 and 500 pixels), and the click (0.03 deg) in almost none."""
    from manipforce_lite.sim.collect import event_pixels

    with Collector(get_task("battery_insertion"), RecorderSpec(wrist_px=64)) as c:
        for seed in (50_000, 50_001):
            c.task.reset(seed)
            compressed = c.task.config.swing_compression_m(c.task.params.compression_m)
            grey = []
            for tilt_deg in (16.0, 1.0):
                c.task.set_cell(np.deg2rad(tilt_deg), compressed)
                grey.append({k: c.render_wrist(k).astype(float).mean(axis=2) for k in ("cam_wide", "cam_close")})
            changed = {k: int((np.abs(grey[0][k] - grey[1][k]) > 30).sum()) for k in grey[0]}
            assert changed["cam_wide"] > 800 and changed["cam_close"] > 600, changed
    assert max(max(v) for v in event_pixels("battery_insertion", 64, [50_000, 50_001]).values()) <= 4
