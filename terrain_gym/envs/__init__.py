"""Gymnasium environments, registered when ``terrain_gym`` is imported.

``gymnasium.make("TerrainGym/SpeedAdapt-v0")`` after ``import terrain_gym`` (or
``gymnasium.make("terrain_gym:TerrainGym/SpeedAdapt-v0")`` without it). Registration only
names the entry point; PyBullet and the audio model load when an environment is made.
"""

from __future__ import annotations

import gymnasium

ENV_IDS = ("TerrainGym/SpeedAdapt-v0", "TerrainGym/SpeedAdaptCampus-v0")
MAX_EPISODE_STEPS = 1500  # 300 s of 200 ms steps: a 40 m course at 0.15 m/s

_ENTRY_POINT = "terrain_gym.envs.speed_adapt:SpeedAdaptEnv"


def register_envs() -> None:
    """Register the environments (idempotent)."""
    registered = gymnasium.envs.registry
    if ENV_IDS[0] not in registered:
        # Random courses, a new one every episode: what policies train and are tested on.
        gymnasium.register(ENV_IDS[0], entry_point=_ENTRY_POINT, max_episode_steps=MAX_EPISODE_STEPS)
    if ENV_IDS[1] not in registered:
        # The campus course with fixed patches: the demo's course.
        gymnasium.register(ENV_IDS[1], entry_point=_ENTRY_POINT, max_episode_steps=MAX_EPISODE_STEPS,
                           kwargs={"course": "campus", "course_seed": 0})


register_envs()
