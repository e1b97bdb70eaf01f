import numpy as np
import pytest

from manipforce_lite.sim.collect import Collector, RecorderSpec
from manipforce_lite.sim.tasks import get_task
from manipforce_lite.sim.tasks.box_flipping import BoxFlippingExpert


@pytest.fixture(scope="module")
def collector():
    with Collector(get_task("box_flipping"), None) as c:
        yield c


def test_reset_is_seeded_and_within_the_ranges(collector):
    task = collector.task
    c = task.config
    task.reset(7)
    first = (task.params.box_xy_m.copy(), task.params.mass_kg, task.params.crush_n)
    task.reset(7)
    assert np.array_equal(first[0], task.params.box_xy_m)
    assert first[1:] == (task.params.mass_kg, task.params.crush_n)
    for seed in range(20):
        task.reset(seed)
        p = task.params
        assert 0.07 <= p.mass_kg <= 0.35
        assert abs(p.com_offset_m) <= 0.02
        assert p.needed_press_n * 1.1 + 0.8 <= p.crush_n <= p.needed_press_n * 1.4 + 0.8
        # The moment balance at the start: heavier boxes, and centres of mass further from the pivot, need more.
        d_com = c.box_size_m[0] / 2 - p.com_offset_m
        assert p.needed_press_n == pytest.approx(p.mass_kg * 9.81 * d_com / (c.pads_friction * c.box_size_m[2]
                                                                            - p.pads_back_m))
        assert np.degrees(p.balance_rad) == pytest.approx(np.degrees(np.arctan2(d_com, c.box_size_m[2] / 2)))
        # The box lies flat where it was drawn, its mass as drawn; the pads hover 3 mm above the lid.
        assert abs(task.angle_rad()) < 1e-9
        assert task.model.body_mass[task._box] == p.mass_kg
        assert np.linalg.norm(task.object_pose()[:2, 3] - p.box_xy_m) < 1e-9
        assert task.lid_load_n() == 0.0
        assert not task.success()
        assert task.damage is None
        pads_end = collector.device.tcp_pose()[2, 3] - 0.010
        assert pads_end == pytest.approx(c.box_size_m[2] + p.start_gap_m, abs=2e-4)
        assert 0.001 <= p.start_gap_m <= 0.009


def test_expert_flips_the_box_without_denting_it_and_the_pivot_holds(collector):
    for seed in (200, 201, 202):
        result = collector.run(seed)
        task, events = collector.task, collector.task.events()
        assert result.success and result.lenient_success and events["damage"] is None, (result.phases, events)
        assert [p for p, _ in result.phases] == ["touch", "push", "roll", "let_go", "lift"]
        # On its far side, at rest, the pads off it.
        assert abs(np.degrees(task.angle_rad()) - 90.0) < 2.0
        assert task.lid_load_n() == 0.0
        # Its press stays under the crush force; above what the pads need (they never slipped off).
        assert task.params.needed_press_n < events["peak_lid_load_n"] < events["crush_n"]
        # Friction held the pivot: it moved a few mm at most before the balance point.
        assert events["pivot_slide_mm"] < 3.0
        # It let go after it felt the push reverse: past the balance point.
        assert task.past_balance
        assert events["max_angle_deg"] < 100.0


class _RecordingExpert(BoxFlippingExpert):
    """The demonstrator, writing down the press and the push it feels at every call."""

    def __init__(self, task, seed):
        super().__init__(task, seed)
        self.felt = []

    def __call__(self, t, felt_wrench):
        out = super().__call__(t, felt_wrench)
        press, push, _, _ = self._lid_forces(felt_wrench)
        self.felt.append((self.phase, press, push))
        return out


def test_the_press_follows_the_felt_push(collector, monkeypatch):
    """The demonstrator presses in proportion to the push it feels (a hand's grip follows its
    load): the push stays below the pads' friction times the press while it pushes and rolls."""
    task = collector.task
    experts = []
    monkeypatch.setattr(task, "expert", lambda seed: experts.append(_RecordingExpert(task, seed)) or experts[-1])
    assert collector.run(203).success
    expert = experts[0]
    pushing = np.array([(press, push) for phase, press, push in expert.felt if phase in ("push", "roll") and push > 1.0])
    ratio = pushing[:, 1] / pushing[:, 0]
    assert len(pushing) > 100
    assert ratio.max() < task.config.pads_friction
    assert abs(np.median(ratio) - expert.ratio) < 0.05


def test_failure_modes_are_not_success(collector, run_blind):
    task = collector.task
    task.reset(204)
    need, crush = task.params.needed_press_n, task.params.crush_n
    stiffness = collector.device.stiffness_n_per_m
    gap_mm = 1000 * task.params.start_gap_m
    # Pressing far too lightly: the pads slide over the lid; the box falls back flat.
    light = run_blind(collector, 204, press_mm=gap_mm + 0.3 * 1000 * need / stiffness, roll_deg_s=15.0, roll_deg=90.0)
    assert light.events["damage"] is None
    assert not light.lenient_success
    assert abs(np.degrees(task.angle_rad())) < 5
    # Pressing far too hard: the lid dents.
    hard = run_blind(collector, 204, press_mm=gap_mm + 1.5 * 1000 * crush / stiffness, roll_deg_s=15.0, roll_deg=90.0)
    assert hard.events["damage"] == "lid dented"
    assert not hard.success
    assert not hard.lenient_success
    # A box turned past its side is flung over.
    task.reset(204)
    task.set_angle(np.radians(130.0))
    task.after_step()
    assert task.damage == "flung over"
    assert task.decided()
    assert not task.lenient_success()


def test_pushing_the_near_side_slides_the_box(collector):
    """The way round the lid: pushing the box's near side at its top edge slides it over the mat
    instead of tipping it, even with the centre of mass at its nearest to the pivot: the box is
    wider than high, so the weight's lever beats the mat's friction (d_com / h > mu_mat)."""
    task, device = collector.task, collector.device
    c = task.config
    depth, _, height = c.box_size_m
    assert (depth / 2 - c.com_offset_range_m[1]) / height > c.mat_friction
    task.reset(205)
    task.model.body_ipos[task._box] = [c.com_offset_range_m[1], 0.0, 0.0]
    start = task.object_pose()[:3, 3].copy()
    # The pads' end 3 mm below the lid's height, 18 mm behind the near side, pushing along the box.
    T = device.tcp_pose()
    T[:3, 3] = task._box_point([-depth / 2 - 0.018, 0.0, height / 2 - 0.003]) + [0, 0, 0.010]
    device.place(T @ np.linalg.inv(device.tcp_pose()) @ device.ft_pose(), gripper_width_m=0.0)
    target = device.ft_pose()
    for _ in range(3000):  # 3 s at 20 mm/s
        target[:3, 3] += task._x0 * 0.020 * collector.model.opt.timestep
        device.set_target(target)
        device.step()
        task.after_step()
    moved = np.linalg.norm((task.object_pose()[:3, 3] - start)[:2])
    assert moved > 0.02
    assert task.max_angle_rad < np.radians(5.0)
    assert task.damage == "box slid"


def test_no_single_blind_press_fits_every_episode(collector, run_blind):
    """The window of presses that flip the box without denting it, [needed, crush], moves over
    a factor of about 15 between episodes: a press that flips the middle episode slips on one
    that needs 1 N more and dents one whose lid takes 0.5 N less (each starting no nearer the
    lid); few lids take the press the heaviest box needs."""
    task = collector.task
    windows = {}
    for seed in range(60_000, 60_100):
        task.reset(seed)
        windows[seed] = (task.params.needed_press_n, task.params.crush_n, task.params.start_gap_m)
    by_need = sorted(windows, key=lambda s: windows[s][0])
    # The median box among those starting 4-6 mm above the lid (the same press lands deeper
    # where the pads start lower).
    middle = next(s for s in by_need[len(by_need) // 2:] if 0.004 <= windows[s][2] <= 0.006)
    gap = windows[middle][2]
    fitted = flipped = None
    for press_mm in np.arange(4.0, 12.0, 0.5):  # the lightest press that flips the middle episode
        fitted = dict(press_mm=float(press_mm), roll_deg_s=15.0, roll_deg=90.0)
        flipped = run_blind(collector, middle, **fitted)
        if flipped.success:
            break
    assert flipped.success
    press_n = flipped.events["peak_lid_load_n"]
    heavier = next(s for s, (need, _, start) in windows.items() if need > press_n + 1.0 and start >= gap)
    slipped = run_blind(collector, heavier, **fitted)
    assert not slipped.lenient_success
    assert slipped.events["damage"] is None
    lighter = next(s for s, (_, crush, start) in windows.items() if crush < press_n - 0.5 and start <= gap)
    dented = run_blind(collector, lighter, **fitted)
    assert dented.events["damage"] == "lid dented"
    assert not dented.success
    highest_need = max(need for need, _, _ in windows.values())
    assert sum(crush > highest_need for _, crush, _ in windows.values()) < 0.1 * len(windows)


def test_the_force_signature_is_slow():
    """Recorded at 200 Hz, most of the push's power lies below 5 Hz (the control case of the
    F/T-rate study), and the recording passes MuJoCo's stability check."""
    with Collector(get_task("box_flipping"), RecorderSpec(wrist_px=16)) as c:
        result = c.run(206)
    assert result.success
    ft = result.episode.streams["ft_raw"]
    push = -ft.data[:, 0]
    spectrum = np.abs(np.fft.rfft(push - push.mean())) ** 2
    freqs = np.fft.rfftfreq(len(push), np.median(np.diff(ft.time_s)))
    assert spectrum[freqs < 5.0].sum() > 0.9 * spectrum.sum()
