"""Baseline speed policies and the loader that turns ``--policy`` into a policy.

Every policy is a callable ``(observation, last info) -> action`` (see
:data:`terrain_gym.envs.rollout.Policy`); the rules read the environment's ``info``, so they
work whatever the observation mode.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from terrain_gym.beliefs import check_belief
from terrain_gym.envs.costs import STEP_S, CostTable, RewardWeights
from terrain_gym.envs.rollout import Policy, constant_speed

SLOW_MPS = 0.3  # a cautious walking pace: under the vibration limit on every terrain (cost table)
FAST_MPS = 1.2  # the P3-DX's top speed
BASELINES = ("slow", "fast", "oracle_rule", "belief_rule", "blind_rule")
MAX_SPEED_MPS = 1.2


def _action(speed_mps: float) -> np.ndarray:
    return np.array([2.0 * speed_mps / MAX_SPEED_MPS - 1.0], dtype=np.float32)


def target_speeds(table: CostTable, weights: RewardWeights = RewardWeights()) -> np.ndarray:
    """Each terrain's speed for the rules: its calibrated safe speed, capped by its speed zone."""
    return np.minimum(table.safe_speed_mps, weights.speed_limit_per_class(table.classes))


def oracle_rule(table: CostTable, weights: RewardWeights = RewardWeights()) -> Policy:
    """Drive at the true terrain's target speed (the terrain under the robot in the last step)."""
    speeds = target_speeds(table, weights)
    start = float(np.min(speeds))

    def policy(obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        k = info.get("terrain_index", -1)
        return _action(float(speeds[k]) if k >= 0 else start)
    return policy


def belief_rule(table: CostTable, weights: RewardWeights = RewardWeights()) -> Policy:
    """Drive at the belief-weighted target speed ``sum_k b_k * target_k``."""
    speeds = target_speeds(table, weights)
    start = float(np.min(speeds))

    def policy(obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        belief = info.get("belief")
        if belief is None:
            return _action(start)
        return _action(float(np.dot(check_belief(belief, tuple(table.classes)), speeds)))
    return policy


def best_blind_speed(table: CostTable, weights: RewardWeights = RewardWeights()) -> float:
    """The one speed for all terrains with the lowest expected cost per metre (terrains equally
    likely, as on the environment's random courses): time, vibration over the limit, slip and
    speed over the zone limits."""
    grid = np.linspace(table.speeds_mps[0], table.speeds_mps[-1], 101)
    limits = weights.speed_limit_per_class(table.classes)
    costs = []
    for v in grid:
        vib, slip = table.expected(float(v))
        per_second = weights.time + weights.vibration * np.maximum(0.0, vib - weights.vibration_limit_mps2) \
            + weights.slip * slip + weights.zone * np.maximum(0.0, v - limits)
        stuck = np.array([np.interp(v, table.speeds_mps, r) for r in table.stuck_rate])
        costs.append(float(np.mean(per_second / v + stuck * weights.stuck / 10.0)))  # a stuck run ~ every 10 m
    return float(grid[int(np.argmin(costs))])


def blind_rule(table: CostTable, weights: RewardWeights = RewardWeights()) -> Policy:
    """The best single speed for all terrains (:func:`best_blind_speed`)."""
    return constant_speed(best_blind_speed(table, weights), MAX_SPEED_MPS)


def sb3_policy(path: str | os.PathLike[str]) -> Policy:
    """A saved stable-baselines3 model (PPO or SAC ``.zip``), acting deterministically."""
    from stable_baselines3 import PPO, SAC

    p = Path(path)
    if p.is_dir():
        raise ValueError(f"policy {str(p)!r} is a folder; give the model .zip in it (train-agent writes DIR/model.zip)")
    if not p.is_file():
        raise FileNotFoundError(f"policy {str(p)!r} does not exist; give a baseline "
                                f"({', '.join(BASELINES)}), 'ppo' (the shipped policy) or a saved model .zip")
    errors = []
    for algo in (PPO, SAC):
        try:
            model = algo.load(p, device="cpu")
            break
        except Exception as err:  # SB3 raises several types for a model of another algorithm
            errors.append(f"{algo.__name__}: {type(err).__name__}")
    else:
        raise ValueError(f"{p} is not a stable-baselines3 PPO or SAC model ({'; '.join(errors)})")

    def policy(obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        action, _ = model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=np.float32)
    policy.model = model  # type: ignore[attr-defined]
    return policy


def shipped_policy_path() -> Path:
    from importlib.resources import as_file

    from terrain_gym.resources import assets_path

    try:
        node = assets_path("policies", "ppo_belief.zip")
    except FileNotFoundError:
        raise FileNotFoundError("the shipped PPO policy (assets/policies/ppo_belief.zip) is not in this build; "
                                "train one with `terrain-gym train-agent`") from None
    with as_file(node) as path:
        return Path(path)


def load_policy(spec: str, table: CostTable | None = None,
                weights: RewardWeights = RewardWeights()) -> tuple[Policy, str]:
    """A policy and the observation mode it needs, from a baseline name, ``ppo`` or a model path;
    the rules aim at the reward ``weights`` (their speed zones)."""
    table = table or CostTable.load()
    makers: dict[str, Callable[[], Policy]] = {
        "slow": lambda: constant_speed(SLOW_MPS),
        "fast": lambda: constant_speed(FAST_MPS),
        "oracle_rule": lambda: oracle_rule(table, weights),
        "belief_rule": lambda: belief_rule(table, weights),
        "blind_rule": lambda: blind_rule(table, weights),
    }
    if spec in makers:
        return makers[spec](), "belief"
    path = shipped_policy_path() if spec == "ppo" else Path(spec)
    if spec != "ppo" and path.suffix != ".zip" and not path.exists():
        raise ValueError(f"unknown policy {spec!r}; choose one of: {', '.join(BASELINES)}, ppo, "
                         "or the path of a saved model .zip")
    policy = sb3_policy(path)
    return policy, _obs_mode_of(path, policy.model)  # type: ignore[attr-defined]


def _obs_mode_of(path: Path, model) -> str:
    """The observation mode a saved model was trained with: ``train-agent`` writes it in the
    card beside the model (``NAME.json``); without one, guess from the observation size."""
    card = path.with_suffix(".json")
    if card.is_file():
        import json

        return str(json.loads(card.read_text())["obs_mode"])
    size = int(np.prod(model.observation_space.shape))
    return {14: "belief", 5: "blind"}.get(size, "audio")


__all__ = ["BASELINES", "STEP_S", "belief_rule", "best_blind_speed", "blind_rule", "load_policy", "oracle_rule",
           "target_speeds"]
