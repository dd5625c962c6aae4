"""Saved models that evaluate-agent cannot drive (an observation size of no mode, another algorithm) are named with the fix."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from agents.policies import load_policy


class _Box(gym.Env):
    def __init__(self, size):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(self.observation_space.shape, np.float32), {}

    def step(self, action):
        return np.zeros(self.observation_space.shape, np.float32), 0.0, True, False, {}


def _saved(tmp_path, size):
    from stable_baselines3 import PPO

    path = tmp_path / f"m{size}.zip"
    PPO("MlpPolicy", _Box(size), n_steps=8, batch_size=8, seed=0).save(path)
    return str(path)


@pytest.mark.parametrize("size", [28, 458, 5 + 224 * 51])  # 2 x 14 stacked; 2 x 229 stacked; 51 clips
def test_a_cardless_model_of_no_observation_mode_is_named(tmp_path, size):
    with pytest.raises(ValueError, match=rf"no card, and its {size} observations fit no observation mode"):
        load_policy(_saved(tmp_path, size))


@pytest.mark.parametrize("size, mode, kwargs", [(5, "blind", {}), (229, "audio", {"n_audio_clips": 1}),
                                                (677, "audio", {"n_audio_clips": 3})])
def test_a_cardless_model_of_an_observation_mode_still_loads(tmp_path, size, mode, kwargs):
    policy, obs_mode = load_policy(_saved(tmp_path, size))
    assert obs_mode == mode and policy.obs_kwargs == kwargs


def test_a_model_of_another_algorithm_is_named_with_the_fix(tmp_path):
    from stable_baselines3 import TD3

    path = tmp_path / "td3.zip"
    TD3("MlpPolicy", _Box(14), buffer_size=100, seed=0).save(path)
    (tmp_path / "td3.json").write_text('{"obs_mode": "belief"}')
    with pytest.raises(ValueError, match=r"not a stable-baselines3 PPO or SAC model .*td3.*train-agent --algo ppo"):
        load_policy(str(path))
