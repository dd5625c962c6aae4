"""Ray RLlib through the same environment creator: a tiny PPO run on a local Ray instance."""

from __future__ import annotations

import pytest

pytest.importorskip("ray.rllib", reason="the ray extra (ray[rllib]) is not installed")


def test_tiny_rllib_ppo_run_completes_and_improves(ray_instance_to_itself):
    from agents.rllib_backend import train_rllib

    easy = {"course": [["asphalt", 3.0], ["linoleum", 3.0]], "belief_source": "oracle", "obs_mode": "oracle"}
    # Four iterations of 200 steps: -4.4 to -3.0 in 34 s here (session 23); six of 400 took 107 s.
    returns = train_rllib(iterations=4, env_config=easy, seed=0, train_batch_size=200)
    assert len(returns) == 4
    assert returns[-1] > returns[0]  # faster is better on hard floors: PPO speeds up
