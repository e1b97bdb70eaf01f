import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from manipforce_lite.model import FMTConfig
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
        assert obs["cam_wide"].shape == (2, 32, 32, 3) and obs["ft"].shape == (SMALL.n_ft, 6)
        assert obs["ft"].dtype == np.float32 and info["seed"] == 50_000 and not info["success"]
        assert env.render().shape == (32, 32, 3)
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
            assert not terminated and reward == 0.0 and obs["pose"].shape == (2, 9)
            steps += 1
        assert steps == 16 and info["t"] == pytest.approx(0.5)  # frames at 0, 1/30, ..., 15/30 s, then the limit
        with pytest.raises(RuntimeError, match="call reset"):
            env.step(hold)
        result = env.result()
        assert result.duration_s == pytest.approx(0.5) and len(result.log["t"]) == steps
        assert len(result.log["plan_t"]) == steps + 1  # the observations shown: the reset's and each step's
    finally:
        env.close()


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
    assert ran.duration_s == stepped.duration_s and ran.peak_force_n == stepped.peak_force_n
    assert np.array_equal(ran.log["tcp"], stepped.log["tcp"]) and ran.events == stepped.events
