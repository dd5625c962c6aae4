"""Speed-adaptation agents (stable-baselines3) built on terrain_gym and classifiers."""
