import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from manipforce_lite.hardware import FTSensorRange
from manipforce_lite.model import FMTConfig
from manipforce_lite.sim.collect import Collector, RecorderSpec
from manipforce_lite.sim.env import ENV_IDS, ManipForceEnv, RolloutSpec
from manipforce_lite.sim.rollout import ReplayPolicy, rollout
from manipforce_lite.sim.tasks import TASKS, get_task

SMALL = FMTConfig(image_px=32, lite_grid=2)


@pytest.mark.parametrize("task", sorted(TASKS))
def test_every_task_passes_gymnasiums_env_checker(task):
    env = gym.make(ENV_IDS[task], observation=SMALL, rollout_spec=RolloutSpec(max_duration_s=1.0), render_mode="rgb_array")
    try:
        check_env(env.unwrapped, skip_render_check=False)
        obs, info = env.reset(seed=50_000)
        assert obs["observation.images.cam_wide"].shape == (3, 32, 32)  # channel-first, one frame
        assert obs["observation.environment_state"].shape == (SMALL.n_ft * 6,)
        assert obs["observation.environment_state"].dtype == np.float32
        assert info["seed"] == 50_000
        assert not info["success"]
        assert env.render().shape == (32, 32, 3)
        assert env.spec.max_episode_steps == round(TASKS[task].max_duration_s * 30) + 1
    finally:
        env.close()


def test_an_episode_steps_frame_by_frame_to_its_time_limit():
    env = ManipForceEnv("gear_assembly", observation=FMTConfig(image_px=32, lite_grid=2, use_proprio=True),
                        rollout_spec=RolloutSpec(max_duration_s=0.5))
    try:
        obs, info = env.reset(seed=50_001)
        hold = np.array([0, 0, 0, 1.0, 0, 0, 0, 1.0, 0, get_task("gear_assembly").release_width_m / 2], np.float32)
        steps, truncated = 0, False
        while not truncated:
            obs, reward, terminated, truncated, info = env.step(hold)
            assert not terminated
            assert reward == 0.0
            assert obs["observation.state"].shape == (9,)
            steps += 1
        assert steps == 16
        assert info["t"] == pytest.approx(0.5)  # frames at 0, 1/30, ..., 15/30 s, then the limit
        with pytest.raises(RuntimeError, match="call reset"):
            env.step(hold)
        result = env.result()
        assert result.duration_s == pytest.approx(0.5)
        assert len(result.log["t"]) == steps
        assert len(result.log["plan_t"]) == steps + 1  # the observations shown: the reset's and each step's
    finally:
        env.close()


def test_an_observation_is_a_frame_of_the_exported_dataset(tmp_path):
    """A demonstration recorded, processed and exported, and the environment reset on its seed:
    the same keys, shapes and dtypes."""
    from manipforce_lite.export import export_lerobot, read_observation
    from manipforce_lite.hardware import load_hardware
    from manipforce_lite.processing import process_store
    from manipforce_lite.recording import RecordingStore
    from manipforce_lite.sim.collect import record_calibration

    with Collector(get_task("gear_assembly"), RecorderSpec(wrist_px=32)) as collector:
        demo = collector.run(seed=7)
    raw = RecordingStore.create(tmp_path / "raw.zarr")
    raw.append(record_calibration(seed=0, n_poses=6, hold_s=0.8, move_s=1.0))
    raw.append(demo.episode)
    train = process_store(RecordingStore.open(tmp_path / "raw.zarr"), tmp_path / "train.zarr", load_hardware())
    exported = read_observation(export_lerobot(train, tmp_path / "lerobot"), 0)
    env = gym.make(ENV_IDS["gear_assembly"], observation=SMALL)
    try:
        observed, _ = env.reset(seed=7)
        assert env.observation_space.contains(observed)
    finally:
        env.close()
    assert sorted(observed) == sorted(exported)
    for key, value in exported.items():
        assert (key, observed[key].shape, observed[key].dtype) == (key, value.shape, value.dtype)
    for padded in (exported["observation.ft_padded"], observed["observation.ft_padded"]):  # the oldest slots only
        assert padded[-1] == 0.0
        assert np.all(np.diff(padded) <= 0)


def test_rollout_is_the_environment_stepped_with_the_policys_actions():
    """The same actions through env.step reach the same end as rollout (open loop: the
    observations the environment builds each frame draw nothing from the episode's noise)."""
    task, tool = get_task("lan_plug_insertion"), None
    actions = np.tile([0, 0, 0.0008, 1.0, 0, 0, 0, 1.0, 0, 0.0], (30, 1))  # press along the tool axis
    spec = RolloutSpec(max_duration_s=1.0)
    env = ManipForceEnv(task, observation=SMALL, rollout_spec=spec)
    try:
        env.reset(seed=50_002)
        for action in list(actions) + [actions[-1]] * 10:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        stepped = env.result()
        tool = env.tool
    finally:
        env.close()
    replay = ReplayPolicy(np.concatenate([actions, np.tile(actions[-1], (10, 1))]), spec.n_action_steps)
    ran = rollout(replay, get_task("lan_plug_insertion"), 50_002, tool, spec)
    assert ran.duration_s == stepped.duration_s
    assert ran.peak_force_n == stepped.peak_force_n
    assert np.array_equal(ran.log["tcp"], stepped.log["tcp"])
    assert ran.events == stepped.events


def _with_sensor_range(collector, rated_force_n: float) -> None:
    collector.hardware = dataclasses.replace(collector.hardware,
                                             ft_sensor=FTSensorRange("test", rated_force_n, rated_torque_nm=10.0))


def test_a_load_beyond_the_sensors_range_fails_the_trial_at_once():
    """The same press on the gear's peg within range and against a sensor rated 0.3 N below the
    press's peak (the tool's weight alone loads it with about 7 N): the second ends the frame
    after it is overloaded, as a failure, whatever the task says."""
    task = get_task("gear_assembly")
    press = np.tile([0, 0, 0.0008, 1.0, 0, 0, 0, 1.0, 0, 0.0], (44, 1))
    spec = RolloutSpec(max_duration_s=1.5)
    collector = Collector(task, RecorderSpec(wrist_px=SMALL.image_px))
    try:
        within = rollout(ReplayPolicy(press, spec.n_action_steps), task, 50_002, None, spec, collector=collector)
        assert within.events["sensor_overloaded_s"] is None
        assert not within.events["damage"]
        rated_n = within.events["peak_sensor_force_n"] - 0.3
        _with_sensor_range(collector, rated_n)
        env = ManipForceEnv(task, observation=SMALL, rollout_spec=spec, collector=collector)
        env.reset(seed=50_002)
        for action in press:
            _, reward, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        result = env.result()
    finally:
        collector.close()
    assert terminated
    assert reward == 0.0
    assert not info["success"]
    assert not info["lenient_success"]
    assert not result.success
    assert result.time_to_success_s is None
    assert not result.lenient_success
    assert result.events["damage"] == "sensor overloaded"
    assert result.events["sensor_overloaded_s"] < result.duration_s < within.duration_s
    assert rated_n < result.events["peak_sensor_force_n"] <= within.events["peak_sensor_force_n"]


def test_an_overloaded_demonstration_fails_too():
    with Collector(get_task("gear_assembly"), None) as collector:
        fine = collector.run(seed=7)
        _with_sensor_range(collector, fine.events["peak_sensor_force_n"] - 1.0)
        overloaded = collector.run(seed=7)
    assert fine.success
    assert fine.events["sensor_overloaded_s"] is None
    assert not overloaded.success
    assert not overloaded.lenient_success
    assert overloaded.time_to_success_s is None
    assert overloaded.events["damage"] == "sensor overloaded"
    assert overloaded.episode.meta["success"] is False
