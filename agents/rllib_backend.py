"""Ray RLlib training with the same environment creator (the ``ray`` extra: ``ray[rllib]``).

``register()`` makes ``TerrainGym/SpeedAdapt-v1`` known to Tune and RLlib through
``tune.register_env``; RLlib's env runners then build it from the same entry point as
``gymnasium.make``. ``train_rllib`` runs PPO on a local Ray instance (or the cluster that
``ray.init`` connects to) and reports each iteration's mean episode return.
"""

from __future__ import annotations

from typing import Any

RLLIB_ENV = "TerrainGym/SpeedAdapt-v1"


def env_creator(env_config: dict[str, Any]):
    """Build the environment from RLlib's ``env_config`` (the environment's keyword arguments)."""
    import gymnasium as gym

    import terrain_gym  # noqa: F401  (registers the environments)

    return gym.make(RLLIB_ENV, **dict(env_config))


def register() -> None:
    from ray import tune

    tune.register_env(RLLIB_ENV, env_creator)


def train_rllib(iterations: int = 5, env_config: dict[str, Any] | None = None, seed: int = 0,
                train_batch_size: int = 400, num_env_runners: int = 0) -> list[float]:
    """Train RLlib PPO for ``iterations``; return each iteration's mean episode return."""
    try:
        import ray
        from ray.rllib.algorithms.ppo import PPOConfig
    except ImportError as err:
        raise ImportError(f"RLlib is not installed ({err}); pip install 'terrain-gym[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        register()
        config = (
            PPOConfig()
            .environment(RLLIB_ENV, env_config=env_config or {})
            .env_runners(num_env_runners=num_env_runners, rollout_fragment_length="auto")
            .training(train_batch_size=train_batch_size, minibatch_size=100, num_epochs=10, lr=3e-4)
            .debugging(seed=seed)
        )
        algo = config.build_algo() if hasattr(config, "build_algo") else config.build()
        returns = []
        for _ in range(iterations):
            result = algo.train()
            runners = result.get("env_runners", result)
            returns.append(float(runners.get("episode_return_mean", float("nan"))))
        algo.stop()
        return returns
    finally:
        if started_here:
            ray.shutdown()
