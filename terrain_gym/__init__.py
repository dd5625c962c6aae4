"""terrain-gym: acoustic (proprioceptive) terrain sensing on a simulated Pioneer P3-DX.

Layers, bottom up: :mod:`terrain_gym.terrains` (the nine classes and their parameters),
:mod:`terrain_gym.profiles` (surface geometry), :mod:`terrain_gym.courses` (patch layouts),
:mod:`terrain_gym.simulator` (the one object that owns a PyBullet client) and
:mod:`terrain_gym.trace` (per-step contact snapshots). This package never imports
``classifiers`` or ``agents`` at module level.
"""

from __future__ import annotations

import terrain_gym.envs  # noqa: F401  (registers the Gymnasium environments)
from terrain_gym.resources import assets_path
from terrain_gym.terrains import TERRAIN_NAMES, terrain_index

__version__ = "0.30.0"

__all__ = ["TERRAIN_NAMES", "assets_path", "terrain_index", "__version__"]
