"""Data files shipped with terrain-gym (robot URDF, sample banks, checkpoints).

Load them with :func:`terrain_gym.assets_path` (``importlib.resources``), never by a path
relative to the working directory.
"""
