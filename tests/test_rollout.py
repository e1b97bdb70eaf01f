import dataclasses

import numpy as np
import pandas as pd
import pytest
import torch

from manipforce_lite.evaluate import evaluate_policy, summarize, wilson_interval
from manipforce_lite.geometry import encode_pose_delta, rotation_about_axis, rotation_angle
from manipforce_lite.gravity import ToolParams
from manipforce_lite.model import FMTConfig, FMTPolicy
from manipforce_lite.sim.collect import Collector, RecorderSpec
from manipforce_lite.sim.env import GripperVote, next_target
from manipforce_lite.sim.rollout import ActionSchedule, RolloutSpec, rollout
from manipforce_lite.sim.tasks import get_task
from manipforce_lite.windowing import Normalizer, event_observed

TOOL = ToolParams(0.7, np.array([0.01, 0.01, 0.03]), np.array([0.8, -0.6, 1.1]), np.array([0.16, -0.12, 0.04]))
HOLD = np.array([0, 0, 0, 1.0, 0, 0, 0, 1.0, 0, 0.04])  # no motion, gripper on the gear


class ConstantPolicy:
    """Returns the same chunk every time; records what it was shown."""

    def __init__(self, action, image_px=32):
        self.config = FMTConfig(image_px=image_px)
        self.action = np.asarray(action, dtype=np.float32)
        self.observations = []

    def predict_action(self, obs):
        self.observations.append({k: v.clone() for k, v in obs.items()})
        return torch.from_numpy(np.tile(self.action, (1, self.config.horizon, 1)))


@pytest.fixture(scope="module")
def collector():
    with Collector(get_task("gear_assembly"), RecorderSpec(wrist_px=32)) as c:
        yield c


def test_actions_accumulate_on_the_target_not_the_measured_pose(collector):
    down = HOLD.copy()
    down[2] = 0.001  # 1 mm per frame along the tool axis (pointing down)
    policy = ConstantPolicy(down)
    result = rollout(policy, collector.task, 3, TOOL, RolloutSpec(max_duration_s=0.5), collector=collector)
    z = result.log["target_tcp"][:, 2]
    assert np.allclose(np.diff(z), -0.001, atol=1e-9)  # exactly 1 mm per frame, down
    assert len(z) == 16  # a frame every 33 physics steps
    # The device follows with the controller's lag.
    assert result.log["tcp"][-1, 2] > z[-1] - 0.01
    # Observations look like training windows.
    obs = policy.observations[0]
    assert obs["cam_wide"].shape == (1, 2, 3, 32, 32)
    assert obs["ft"].shape == (1, 8, 6)
    assert len(policy.observations) == 2  # re-planned every 8 frames
    # The first window reaches back before the stream's first sample: its oldest slots are padding.
    first, later = policy.observations[0]["ft_is_pad"][0], policy.observations[1]["ft_is_pad"][0]
    assert first.dtype == torch.bool
    assert first.tolist() == [True] * 7 + [False]
    assert not later.any()


def test_holding_still_keeps_the_gear_and_feels_its_weight(collector):
    result = rollout(ConstantPolicy(HOLD), collector.task, 4, TOOL, RolloutSpec(max_duration_s=0.5), collector=collector)
    assert np.abs(result.log["tcp"][-1] - result.log["tcp"][0]).max() < 0.002
    assert not result.success
    assert collector.task.grasped
    assert 0.1 < result.mean_force_n < 1.2  # the gear's 0.3 N (tool-only compensation) plus noise


def test_opening_the_gripper_releases(collector):
    release = HOLD.copy()
    release[9] = 0.07
    result = rollout(ConstantPolicy(release), collector.task, 5, TOOL, RolloutSpec(max_duration_s=0.3),
                     collector=collector)
    assert not collector.task.grasped
    # The jaws lag their command (0.1 s), so they open past the release width a few frames in.
    assert 0.0 < result.released_s < 0.2
    held = rollout(ConstantPolicy(HOLD), collector.task, 5, TOOL, RolloutSpec(max_duration_s=0.2), collector=collector)
    assert held.released_s is None


def test_zeroed_ft_diagnostic(collector):
    policy = ConstantPolicy(HOLD)
    rollout(policy, collector.task, 6, TOOL, RolloutSpec(max_duration_s=0.1, ft_source="zeroed"), collector=collector)
    assert torch.count_nonzero(policy.observations[0]["ft"]) == 0


def test_a_random_fmt_policy_runs_and_evaluation_summarizes():
    torch.manual_seed(0)
    norm = Normalizer(np.zeros(10), np.full(10, 0.001), np.zeros(6), np.ones(6))
    policy = FMTPolicy(FMTConfig(image_px=32, lite_grid=2, d_model=32, n_heads=2, decoder_layers=1,
                                 decoder_heads=2, num_inference_steps=4), norm).eval()
    trials = evaluate_policy(policy, "gear_assembly", [50_000, 50_001], TOOL, RolloutSpec(max_duration_s=0.4),
                             timing=True)
    assert (trials["policy_calls"] == 2).all()  # 12 frames, a chunk every 8
    assert (trials["wall_s"] > trials["inference_s"]).all()
    assert (trials["inference_s"] > 0).all()
    assert list(trials.columns[:10]) == ["seed", "success", "lenient_success", "damage", "time_to_success_s",
                                         "mean_force_n", "peak_force_n", "duration_s", "released_s", "event_s"]
    assert len(trials) == 2
    assert not trials["success"].any()
    summary = summarize(trials)
    assert summary["trials"] == 2
    assert summary["success_rate"] == 0.0
    assert summary["time_to_success_s"] is None
    assert (summary["ci95_low"], summary["ci95_high"]) == pytest.approx(wilson_interval(0, 2))


def test_an_event_is_observed_only_inside_a_window_the_policy_was_shown():
    plans = [0.0, 0.2667, 0.5333]
    assert event_observed(None, plans, 0.0333) is None
    assert event_observed(0.25, plans, 0.0333) is True       # 17 ms before the second call
    assert event_observed(0.10, plans, 0.0333) is False      # between two short windows
    assert event_observed(0.10, plans, 0.2667) is True       # a window covering the chunk
    assert event_observed(0.60, plans, 0.2667) is False      # after the last call


def test_the_policy_is_called_every_n_action_steps_frames(collector):
    policy = ConstantPolicy(HOLD)
    r = rollout(policy, collector.task, 50_000, TOOL, RolloutSpec(max_duration_s=1.0, n_action_steps=4),
                collector=collector)
    frame_s = np.diff(r.log["t"])
    np.testing.assert_allclose(np.diff(r.log["plan_t"]), 4 * frame_s[0], atol=1e-9)
    assert frame_s[0] == pytest.approx(1 / 30, abs=0.001)  # the physics step rounds the camera period
    assert len(policy.observations) == len(r.log["plan_t"]) == r.policy_calls == 8
    assert 0 < r.inference_s < 1.0
    assert r.event_observed is None  # holding still, the gear never drops


def test_the_schedule_executes_the_latest_chunk_or_the_ensemble_of_all():
    chunk = lambda value: np.full((4, 10), float(value)) + np.arange(4)[:, None]  # noqa: E731  row j: value + j
    latest, ensemble = ActionSchedule(), ActionSchedule(ensemble_decay=0.5)
    for schedule in (latest, ensemble):
        schedule.add(0, chunk(0))
        schedule.add(2, chunk(10))
    assert latest.action(1)[0] == 1.0
    assert latest.action(2)[0] == 10.0  # the latest chunk replaces the older
    assert ensemble.action(1)[0] == 1.0  # only the first chunk reached frame 1
    weights = np.exp(-0.5 * np.arange(2))  # frame 3: the first chunk's row 3 (older) and the second's row 1
    assert ensemble.action(3)[0] == pytest.approx(weights @ [3.0, 11.0] / weights.sum())
    plain = ActionSchedule(ensemble_decay=0.0)
    plain.add(0, chunk(0))
    plain.add(1, chunk(4))
    assert plain.action(1)[0] == pytest.approx((1.0 + 4.0) / 2)  # decay 0: the plain mean
    with pytest.raises(KeyError, match="no chunk predicted an action for frame 9"):
        latest.action(9)
    with pytest.raises(ValueError, match="ensemble_decay must be >= 0"):
        RolloutSpec(ensemble_decay=-1.0)


def test_an_ensembled_rollout_asks_every_frame_and_moves_as_the_chunks_average(collector):
    """A constant chunk: ensembling changes nothing but how often the policy is asked."""
    step = HOLD.copy()
    step[2] = 0.0005  # half a millimetre down the tool axis each frame
    plain = rollout(ConstantPolicy(step), collector.task, 50_000, TOOL, RolloutSpec(max_duration_s=0.5),
                    collector=collector)
    policy = ConstantPolicy(step)
    ensembled = rollout(policy, collector.task, 50_000, TOOL,
                        RolloutSpec(max_duration_s=0.5, n_action_steps=1, ensemble_decay=0.01), collector=collector)
    assert len(policy.observations) == len(ensembled.log["t"])  # a new chunk every frame
    np.testing.assert_allclose(ensembled.log["target_tcp"], plain.log["target_tcp"], atol=1e-9)
    with pytest.raises(ValueError, match="more than the policy's horizon"):
        rollout(ConstantPolicy(step), collector.task, 50_000, TOOL, RolloutSpec(n_action_steps=9), collector=collector)


def test_the_target_never_runs_far_ahead_of_the_tcp(collector):
    down = HOLD.copy()
    down[2] = 0.02  # 20 mm per frame: far faster than the device can follow into the shaft and table
    result = rollout(ConstantPolicy(down), collector.task, 7, TOOL, RolloutSpec(max_duration_s=1.5), collector=collector)
    offsets = np.linalg.norm(result.log["target_tcp"] - result.log["tcp"], axis=1)
    assert offsets.max() <= 0.0101
    assert result.peak_force_n < 40.0  # about K x 10 mm, plus the impact


def test_replaying_a_demonstration_open_loop_repeats_it():
    """The executor is the demonstrations' inverse: a recorded demo's actions, replayed from the
    same seed, seat the gear; and a ReplayPolicy holds still after the last action."""
    from manipforce_lite.hardware import load_hardware
    from manipforce_lite.processing import process_episode
    from manipforce_lite.sim.rollout import ReplayPolicy

    with Collector(get_task("gear_assembly"), RecorderSpec(wrist_px=32)) as collector:
        demo = collector.run(11)
        assert demo.success
        episode = process_episode(demo.episode, TOOL, load_hardware())
        actions = episode["target_action"].data
        replay = ReplayPolicy(actions, config=FMTConfig(image_px=32, use_ft=False))
        result = rollout(replay, collector.task, 11, TOOL, RolloutSpec(max_duration_s=12.0),
                         collector=collector)
    assert result.success
    assert result.time_to_success_s < len(actions) / 30 + 0.5
    assert result.released_s <= result.time_to_success_s  # placed, then counted
    replay = ReplayPolicy(actions[:3], n_action_steps=2)
    first, second = replay.predict_action({})[0].numpy(), replay.predict_action({})[0].numpy()
    assert np.array_equal(first[:3], actions[:3])
    assert np.array_equal(second[0], actions[2])
    assert np.allclose(second[1:, :9], HOLD[:9])
    assert np.all(second[1:, 9] == actions[2, 9])
    with pytest.raises(ValueError):
        ReplayPolicy(np.zeros((0, 10)))


def test_the_target_never_turns_far_from_the_tcp(collector):
    """Rotation deltas accumulate like translations; a torque-like limit keeps a biased policy
    from winding the target round (which slammed the tool into the table before the limit)."""
    spin = HOLD.copy()
    spin[3:9] = np.concatenate([[np.cos(0.2), np.sin(0.2), 0], [-np.sin(0.2), np.cos(0.2), 0]])  # 0.2 rad/frame in yaw
    spec = RolloutSpec(max_duration_s=1.0)
    result = rollout(ConstantPolicy(spin), collector.task, 8, TOOL, spec, collector=collector)
    assert result.peak_force_n < 40.0
    from manipforce_lite.sim.env import _limit_rotation

    R = _limit_rotation(np.eye(3), rotation_about_axis(np.array([0.0, 0, 1]), 0.5), 0.1)
    assert np.isclose(rotation_angle(R), 0.1)
    assert np.allclose(R, rotation_about_axis(np.array([0.0, 0, 1]), 0.1))
    assert np.array_equal(_limit_rotation(np.eye(3), R, 0.2), R)


def test_ft_sources_of_the_force_diagnostics(collector):
    """'shuffled' shows a whole window from an earlier moment of the same trial (real, internally
    consistent F/T with its timing broken); 'other_trial' the window at the same time of another
    trial; 'zeroed' zeros. Each is asked for by name."""
    from manipforce_lite.windowing import EpisodeArrays

    down = HOLD.copy()
    down[2] = 0.0005
    spec = RolloutSpec(max_duration_s=2.2, shuffle_min_lag_s=1.0)
    measured = ConstantPolicy(down)
    rollout(measured, collector.task, 9, TOOL, spec, collector=collector)
    shuffled = ConstantPolicy(down)
    result = rollout(shuffled, collector.task, 9, TOOL, RolloutSpec(max_duration_s=2.2, ft_source="shuffled"),
                     collector=collector)
    late = [k for k in range(len(measured.observations)) if k * 8 / 30 > 1.0 + 0.05]
    assert late
    log_t, log_w = result.log["ft_t"], result.log["contact_wrench"]
    for k in late:
        window = shuffled.observations[k]["ft"][0].numpy().astype(np.float64)
        assert not np.allclose(window, measured.observations[k]["ft"][0].numpy(), atol=1e-4)
        # Eight consecutive samples of this very trial, ending at least 1 s before the plan.
        starts = [i for i in range(len(log_w) - 7) if np.allclose(log_w[i:i + 8], window, atol=1e-4)]
        assert starts
        assert log_t[starts[0] + 7] <= k * 8 / 30 - 1.0 + 1e-6
    donor_t = np.arange(0.0, 3.0, 0.005)
    donor = EpisodeArrays(np.array([0.0, 1.0]), {}, donor_t, np.tile(np.arange(6.0), (len(donor_t), 1)) * donor_t[:, None],
                          np.zeros((1, 10)), "donor")
    other = ConstantPolicy(down)
    result = rollout(other, collector.task, 9, TOOL, RolloutSpec(max_duration_s=0.6, ft_source="other_trial"),
                     collector=collector, ft_donor=donor)
    second = other.observations[1]["ft"][0].numpy()  # planned at frame 8: the donor's window ending then
    assert np.allclose(second[-1], np.arange(6.0) * donor_t[donor_t <= result.log["t"][8] + 1e-9][-1], atol=1e-5)
    with pytest.raises(ValueError, match="needs an ft_donor"):
        rollout(other, collector.task, 9, TOOL, RolloutSpec(ft_source="other_trial"), collector=collector)
    with pytest.raises(ValueError, match="ft_source must be one of"):
        RolloutSpec(ft_source="shuffle")


def test_a_proprio_policy_sees_the_tracked_tcp(collector):
    """rgb_proprio's observation: the TCP pose of each observed frame in the tracker's frame, with
    the tracker's noise, as position (m) + rotation_6d."""
    from manipforce_lite.geometry import pose9_from_transform

    policy = ConstantPolicy(HOLD)
    policy.config = FMTConfig(image_px=32, use_ft=False, use_proprio=True)
    rollout(policy, collector.task, 10, TOOL, RolloutSpec(max_duration_s=0.1), collector=collector)
    pose = policy.observations[0]["pose"]
    assert pose.shape == (1, 2, 9)
    assert "ft" not in policy.observations[0]
    truth = pose9_from_transform(np.linalg.inv(collector.camera.T_world_cam) @ collector.device.tcp_pose())
    assert np.abs(pose[0, -1, :3].numpy() - truth[:3]).max() < 0.003  # within the tracker's noise
    assert np.abs(pose[0, -1, 3:].numpy() - truth[3:]).max() < 0.01


def test_a_trial_ends_once_it_has_failed_for_good(collector):
    """Let go unplaced, the gear cannot be placed any more: the trial stops a settling second
    after (the lenient count is read then), not at the time limit."""
    release = HOLD.copy()
    release[9] = 0.08
    result = rollout(ConstantPolicy(release), collector.task, 5, TOOL, RolloutSpec(max_duration_s=10.0),
                     collector=collector)
    assert not result.success
    assert collector.task.decided()
    assert result.released_s + 1.0 - 0.04 <= result.duration_s < result.released_s + 1.1


def test_delta_scales_stretch_each_tcp_axis_of_the_predicted_step(collector):
    """Free motion, well inside the target's limits: a scaled step moves the target by the
    scaled amount along each TCP axis, and turns it by the scaled angle."""
    step = HOLD.copy()
    step[:3] = [0.0002, 0.0001, -0.0003]
    scales = dict(position_scale_xy=2.0, position_scale_z=0.5, rotation_scale_xy=1.0, rotation_scale_z=3.0)

    def target_moves(action, **kw):
        r = rollout(ConstantPolicy(action), collector.task, 50_000, TOOL, RolloutSpec(max_duration_s=0.2, **kw),
                    collector=collector)
        return r.log["target_tcp"][-1] - r.log["target_tcp"][0]

    plain, scaled = target_moves(step), target_moves(step, **scales)
    # The TCP's axes in the world: the scaled move is the plain one stretched along them.
    R = collector.device.tcp_pose()[:3, :3]
    np.testing.assert_allclose(R.T @ scaled, (R.T @ plain) * [2.0, 2.0, 0.5], atol=2e-6)
    with pytest.raises(ValueError, match="delta scales must be >= 0"):
        RolloutSpec(rotation_scale_z=-1.0)
    # A turn about the TCP's z (its axis) is scaled by rotation_scale_z, a tilt by rotation_scale_xy.
    for axis, scaled_rad in (([0.0, 0, 1], 0.03), ([1.0, 0, 0], 0.01)):
        action = np.append(encode_pose_delta(np.zeros(3), rotation_about_axis(np.array(axis), 0.01)), 0.04)
        target = next_target(np.eye(4), np.eye(4), action, RolloutSpec(**scales))
        assert rotation_angle(target[:3, :3]) == pytest.approx(scaled_rad)
        assert np.allclose(target[:3, 3], 0.0)


def test_the_gripper_vote_switches_only_when_most_recent_predictions_agree():
    from manipforce_lite.sim.env import GripperVote, _GripperLatch

    latch = _GripperLatch(GripperVote(), (0.04, 0.07), width_m=0.04)  # closed on the part
    open_ = 0.04 + 0.95 * 0.03  # 0.95 of the demonstrated range
    assert [latch.command(w) for w in (open_, open_, open_, 0.04, 0.04)] == [0.04] * 5  # 3 of 5 do not open
    assert [latch.command(open_) for _ in range(4)] == [0.04, 0.04, 0.04, 0.07]  # the 4th of the last 5 does
    assert latch.command(0.04) == latch.command(0.04) == 0.07  # 2 below 0.2 do not close it again
    assert latch.command(0.04) == 0.04  # the 3rd does
    assert _GripperLatch(GripperVote(), (0.04, 0.07), width_m=0.07).is_open
    with pytest.raises(ValueError, match="votes must lie in 1..window"):
        GripperVote(window=3, open_votes=4)
    with pytest.raises(ValueError, match="close_below < open_at"):
        GripperVote(close_below=0.9, open_at=0.5)


def test_a_voted_gripper_ignores_a_brief_opening_and_follows_a_sustained_one(collector):
    """Three frames commanding the demonstrated opening release the gear through the jaws' lag
    alone; under the official vote (4 of the last 5) they do not, and a sustained opening does
    four frames in. The vote reads the widths a replayed script demonstrates."""
    from manipforce_lite.sim.env import ManipForceEnv, official_executor
    from manipforce_lite.sim.rollout import ReplayPolicy, demonstrated_widths

    blip = np.tile(HOLD, (30, 1))
    blip[5:8, 9] = 0.07
    policy = ReplayPolicy(blip, config=FMTConfig(image_px=32, use_ft=False))
    assert demonstrated_widths(policy) == (0.04, 0.07)
    plain = rollout(policy, collector.task, 9, TOOL, RolloutSpec(max_duration_s=0.8), collector=collector)
    policy.reset()
    voted_spec = RolloutSpec(max_duration_s=0.8, **official_executor("gear_assembly"))
    voted = rollout(policy, collector.task, 9, TOOL, voted_spec, collector=collector)
    assert plain.released_s is not None
    assert voted.released_s is None
    assert voted.log["width"].max() < 0.045
    sustained = np.tile(HOLD, (30, 1))
    sustained[5:, 9] = 0.07
    policy = ReplayPolicy(sustained, config=FMTConfig(image_px=32, use_ft=False))
    voted = rollout(policy, collector.task, 9, TOOL, voted_spec, collector=collector)
    opened = np.flatnonzero(voted.log["width"] > 0.041)[0]
    assert opened == 8
    assert voted.released_s is not None  # the 4th opening prediction (frame 8) switches
    with pytest.raises(ValueError, match="needs gripper_widths_m"):
        ManipForceEnv(collector=collector, observes=False, rollout_spec=voted_spec)
    assert official_executor("open_lid")["gripper_vote"].window == 10
    assert official_executor("gear_assembly")["position_scale_z"] == 2.0
    with pytest.raises(ValueError, match="no official executor settings"):
        official_executor("peg_in_hole")


def test_jaws_that_never_open_past_the_release_width_leave_nothing_to_vote_on(collector):
    """A clamped tool or nothing grasped: the demonstrated widths are the jaw marker's noise about
    a closed grip, never above the task's release width; the vote then changes nothing."""
    from manipforce_lite.sim.rollout import ReplayPolicy, demonstrated_widths

    jittered = np.tile(HOLD, (30, 1))
    jittered[::2, 9] = 0.045  # 40-45 mm, under gear's 55 mm release width
    policy = ReplayPolicy(jittered, config=FMTConfig(image_px=32, use_ft=False))
    spec = RolloutSpec(max_duration_s=1.0)
    plain = rollout(policy, collector.task, 9, TOOL, spec, collector=collector)
    voted = rollout(ReplayPolicy(jittered, config=FMTConfig(image_px=32, use_ft=False)), collector.task, 9, TOOL,
                    dataclasses.replace(spec, gripper_vote=GripperVote()), collector=collector)
    assert np.array_equal(plain.log["width"], voted.log["width"])
    # An always-closed grip's tracked widths dip below 0: the policy's range starts at 0.
    norm = Normalizer(np.r_[np.zeros(9), 0.0008], np.r_[np.ones(9), 0.0023], np.zeros(6), np.ones(6))
    narrow, wide = demonstrated_widths(FMTPolicy(FMTConfig(image_px=32, lite_grid=2, d_model=32, n_heads=2,
                                                           decoder_layers=1, decoder_heads=2), norm))
    assert narrow == 0.0
    assert wide == pytest.approx(0.0031)


def test_a_replay_runs_only_at_the_executors_pace(collector):
    from manipforce_lite.sim.rollout import ReplayPolicy

    replay = ReplayPolicy(np.tile(HOLD, (20, 1)), n_action_steps=8, config=FMTConfig(image_px=32, use_ft=False))
    with pytest.raises(ValueError, match="advances 8 actions a call, the executor 1 frames"):
        rollout(replay, collector.task, 9, TOOL, RolloutSpec(max_duration_s=0.2, n_action_steps=1), collector=collector)


def _small_fmt():
    torch.manual_seed(0)
    norm = Normalizer(np.r_[np.zeros(9), 0.04], np.r_[np.full(9, 0.001), 0.01], np.zeros(6), np.ones(6))
    return FMTPolicy(FMTConfig(image_px=32, lite_grid=2, d_model=32, n_heads=2, decoder_layers=1,
                               decoder_heads=2, num_inference_steps=4), norm).eval()


def test_batched_trials_draw_each_trials_noise_and_follow_its_run_alone():
    """Trials in lockstep, the policy asked once for all: each starts from the noise its seed
    draws alone, so its first chunk (and the motion it makes) matches the trial run by itself to
    float rounding; evaluate_policy runs them in groups and keeps the seed order."""
    from manipforce_lite.sim.rollout import ReplayPolicy, rollout_batch

    policy, seeds, spec = _small_fmt(), [50_010, 50_011, 50_012], RolloutSpec(max_duration_s=0.2)
    scenes = [Collector(get_task("gear_assembly"), RecorderSpec(wrist_px=32)) for _ in range(2)]
    try:
        batched = rollout_batch(policy, scenes, seeds[:2], TOOL, spec)
        for seed, b in zip(seeds, batched):
            torch.manual_seed(seed)
            a = rollout(policy, scenes[0].task, seed, TOOL, spec, collector=scenes[0])
            np.testing.assert_allclose(b.log["target_tcp"], a.log["target_tcp"], atol=1e-7)
            assert b.policy_calls == a.policy_calls == 1
            assert b.inference_s > 0
        assert not np.allclose(batched[0].log["target_tcp"], batched[1].log["target_tcp"])  # noise of its own
        with pytest.raises(ValueError, match="one trial at a time"):
            rollout_batch(ReplayPolicy(np.tile(HOLD, (5, 1))), scenes[:1], seeds[:1], TOOL, spec)
        with pytest.raises(ValueError, match="one collector per seed"):
            rollout_batch(policy, scenes, seeds, TOOL, spec)
        trials = evaluate_policy(policy, "gear_assembly", seeds, TOOL, spec, timing=True, collectors=scenes)
    finally:
        for scene in scenes:
            scene.close()
    assert list(trials["seed"]) == seeds
    assert (trials["policy_calls"] == 1).all()
    assert (trials["wall_s"] > 0).all()
    with pytest.raises(ValueError, match="noise is"):
        policy.predict_action({"cam_wide": torch.zeros(1, 2, 3, 32, 32), "cam_close": torch.zeros(1, 2, 3, 32, 32),
                               "ft": torch.zeros(1, 8, 6)}, noise=torch.zeros(2, 8, 10))


def test_padded_calls_make_a_trial_the_same_whatever_trials_share_them():
    """With inference_batch, every call runs on that many rows: a trial's motion is bit-identical
    alone, beside one other trial or beside two, and so are evaluate_policy's rows for any n_envs."""
    from manipforce_lite.sim.rollout import rollout_batch

    policy, seeds, spec = _small_fmt(), [50_020, 50_021, 50_022], RolloutSpec(max_duration_s=0.6)
    scenes = [Collector(get_task("gear_assembly"), RecorderSpec(wrist_px=32)) for _ in range(3)]
    try:
        together = rollout_batch(policy, scenes, seeds, TOOL, spec, inference_batch=4)
        for k, seed in enumerate(seeds):
            alone = rollout_batch(policy, scenes[:1], [seed], TOOL, spec, inference_batch=4)[0]
            assert np.array_equal(alone.log["target_tcp"], together[k].log["target_tcp"])
            assert alone.mean_force_n == together[k].mean_force_n
            assert alone.policy_calls == together[k].policy_calls == 3
        unpadded = rollout_batch(policy, scenes[:1], seeds[:1], TOOL, spec)[0]  # a batch of one rounds otherwise
        assert not np.array_equal(unpadded.log["target_tcp"], together[0].log["target_tcp"])
        rows = [evaluate_policy(policy, "gear_assembly", seeds, TOOL, spec, n_envs=n, inference_batch=4,
                                collectors=scenes[:n]) for n in (1, 2)]
        with pytest.raises(ValueError, match="less than the 3 trials"):
            rollout_batch(policy, scenes, seeds, TOOL, spec, inference_batch=2)
    finally:
        for scene in scenes:
            scene.close()
    pd.testing.assert_frame_equal(rows[0], rows[1])
    assert list(rows[0]["mean_force_n"]) == [r.mean_force_n for r in together]


def test_an_anchored_policys_targets_are_set_from_the_tcp_it_planned_at(collector):
    """An anchored chunk states each frame's target in the TCP frame measured when it was planned:
    a chunk that holds a target 1 mm down the tool axis keeps it 1 mm ahead of where the tool was
    at each planning, without adding up over the chunks as a step of 1 mm a frame would."""
    from manipforce_lite.sim.env import planned_chunk

    ahead = HOLD.copy()
    ahead[2] = 0.001
    policy = ConstantPolicy(ahead)
    policy.config = FMTConfig(image_px=32, action_frame="anchored")
    result = rollout(policy, collector.task, 3, TOOL, RolloutSpec(max_duration_s=1.0), collector=collector)
    z = result.log["target_tcp"][:, 2]
    tcp_z = result.log["tcp"][:, 2]
    planned_at = np.arange(0, len(z), 8)
    assert np.allclose(z[planned_at] - tcp_z[planned_at], -0.001, atol=1e-4)  # 1 mm ahead of the tool then
    assert tcp_z[0] - z[-1] < 0.001 * (len(planned_at) + 1)  # a mm a chunk, not a mm a frame (30 in 1 s)
    # Within a chunk the target holds: it changes only where a new chunk was planned (every 8 frames).
    moved = np.flatnonzero(np.abs(np.diff(z)) > 1e-12) + 1
    assert set(moved) <= set(range(8, len(z), 8))
    # The rows as the executor takes them: world targets, the measured TCP composed with each action.
    tcp = collector.device.tcp_pose()
    rows = planned_chunk(np.tile(ahead, (3, 1)), tcp, "anchored")
    target = next_target(np.eye(4), tcp, rows[0], RolloutSpec(), "anchored")
    assert np.allclose(target[:3, 3], tcp[:3, 3] + tcp[:3, 2] * 0.001)
    assert np.array_equal(planned_chunk(np.tile(ahead, (3, 1)), tcp, "delta"), np.tile(ahead, (3, 1)))
    with pytest.raises(ValueError, match="anchored actions have none"):
        rollout(policy, collector.task, 3, TOOL, RolloutSpec(max_duration_s=0.2, position_scale_z=2.0),
                collector=collector)
