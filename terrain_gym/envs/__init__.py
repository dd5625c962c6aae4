"""Gymnasium environments, registered when ``terrain_gym`` is imported.

``gymnasium.make("TerrainGym/SpeedAdapt-v1")`` after ``import terrain_gym`` (or
``gymnasium.make("terrain_gym:TerrainGym/SpeedAdapt-v1")`` without it). Registration only
names the entry point; PyBullet and the audio model load when an environment is made.

``-v1`` (terrain-gym 0.3.0) adds the indoor speed zones to the reward
(:class:`~terrain_gym.envs.costs.RewardWeights`); ``-v0`` keeps the physics-only reward.
"""

from __future__ import annotations

from typing import Any

import gymnasium

ENV_IDS = ("TerrainGym/SpeedAdapt-v1", "TerrainGym/SpeedAdaptCampus-v1")
SPEED_ADAPT_ENV_ID, CAMPUS_ENV_ID = ENV_IDS  # random courses (training, evaluation); the demo's campus
LEGACY_ENV_IDS = ("TerrainGym/SpeedAdapt-v0", "TerrainGym/SpeedAdaptCampus-v0")
MAX_EPISODE_STEPS = 1500  # 300 s of 200 ms steps: a 40 m course at 0.15 m/s

_ENTRY_POINTS = ("terrain_gym.envs.speed_adapt:SpeedAdaptEnv", "terrain_gym.envs.speed_adapt:speed_adapt_v0")
# Random courses, a new one every episode: what policies train and are tested on; and the
# campus course with fixed patches: the demo's course.
_COURSES: tuple[dict[str, Any], ...] = ({}, {"course": "campus", "course_seed": 0})


def register_envs() -> None:
    """Register the environments (idempotent)."""
    registered = gymnasium.envs.registry
    for ids, entry_point in zip((ENV_IDS, LEGACY_ENV_IDS), _ENTRY_POINTS):
        for env_id, course in zip(ids, _COURSES):
            if env_id not in registered:
                gymnasium.register(env_id, entry_point=entry_point, max_episode_steps=MAX_EPISODE_STEPS,
                                   kwargs=dict(course))


register_envs()
