"""Generic gymnasium family: renders as observations, vector pass-through, errors."""

import gymnasium as gym
import numpy as np
import pytest

from sensei.envs import gym_generic
from sensei.envs.base import check_contract, make_env
from sensei.errors import EnvError

NO_PIXELS_ID = "SenseiTestNoPixels-v0"


class _TextOnlyEnv(gym.Env):
    metadata = {"render_modes": ["ansi"]}
    observation_space = gym.spaces.Discrete(2)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, render_mode=None):
        self.render_mode = render_mode


if NO_PIXELS_ID not in gym.registry:
    gym.register(NO_PIXELS_ID, entry_point=_TextOnlyEnv)


def test_listed_ids_keep_the_contract():
    pytest.importorskip("pygame")  # classic-control rendering
    for name in gym_generic.NAMES:
        env = make_env(f"gym:{name}", seed=0)
        obs, info = env.reset(seed=0)
        check_contract(env, obs, info)
        assert env.interaction_names == () and info["oracle"] == {} and info["oracle_score"] == 0.0
        frame = info["frames"]["main"]
        assert max(frame.shape[:2]) <= gym_generic.MAX_FRAME_SIDE and frame.std() > 0
        assert obs["image"].std() > 0
        for _ in range(5):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            check_contract(env, obs, info)
        env.close()


def test_vector_is_the_flat_observation():
    pytest.importorskip("pygame")
    env = make_env("gym:CartPole-v1")
    obs, _ = env.reset(seed=3)
    raw = gym.make("CartPole-v1")
    raw_obs, _ = raw.reset(seed=3)
    np.testing.assert_array_equal(obs["vector"], raw_obs.astype(np.float32))
    assert env.observation_space["vector"].shape == (4,)
    assert "vector" not in make_env("gym:FrozenLake-v1").observation_space.spaces


def test_frame_keeps_aspect_ratio_under_the_cap():
    pytest.importorskip("pygame")
    env = make_env("gym:CartPole-v1")
    _, info = env.reset(seed=0)
    raw_h, raw_w = env.render().shape[:2]
    h, w = info["frames"]["main"].shape[:2]
    assert max(h, w) == gym_generic.MAX_FRAME_SIDE
    assert abs(h / w - raw_h / raw_w) < 0.01


def test_max_steps_truncates():
    env = make_env("gym:FrozenLake-v1", max_steps=3, is_slippery=False)
    env.reset(seed=0)
    flags = [env.step(0)[3] for _ in range(3)]  # action 0 (left) at the start corner never ends it
    assert flags == [False, False, True]


def test_unregistered_id_suggests_a_close_one():
    with pytest.raises(EnvError, match="CartPole-v1"):
        make_env("gym:CartPol-v1")


def test_env_without_rgb_array_is_refused():
    with pytest.raises(EnvError, match="rgb_array"):
        make_env(f"gym:{NO_PIXELS_ID}")
