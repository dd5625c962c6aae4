"""Baseline speed policies and the loader that turns ``--policy`` into a policy.

Every policy is a callable ``(observation, last info) -> action`` (see
:data:`terrain_gym.envs.rollout.Policy`); the rules read the environment's ``info``, so they
work whatever the observation mode.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from terrain_gym.beliefs import check_belief
from terrain_gym.envs.costs import STEP_S, CostTable, RewardWeights
from terrain_gym.envs.rollout import Policy, constant_speed
from terrain_gym.envs.speed_adapt import (
    ENV_MAX_SPEED_MPS,
    OBS_MODES,
    SCALARS,
    observation_layout,
    speed_to_action,
)
from terrain_gym.terrains import TERRAIN_NAMES

SLOW_MPS = 0.3  # a cautious walking pace: under the vibration limit on every terrain (cost table)
MAX_SPEED_MPS = FAST_MPS = ENV_MAX_SPEED_MPS  # the P3-DX's top speed, the environments' by default
BASELINES = ("slow", "fast", "oracle_rule", "belief_rule", "blind_rule")
# The environment arguments that shape the observation (besides obs_mode): evaluation and the
# demo build their environments with the policy's (from its card), none of its training noise.
OBS_KWARGS = ("n_audio_clips",)


def target_speeds(table: CostTable, weights: RewardWeights = RewardWeights()) -> np.ndarray:
    """Each terrain's speed for the rules: its calibrated safe speed, capped by its speed zone."""
    return np.minimum(table.safe_speed_mps, weights.speed_limit_per_class(table.classes))


def oracle_rule(table: CostTable, weights: RewardWeights = RewardWeights()) -> Policy:
    """Drive at the true terrain's target speed (the terrain under the robot in the last step)."""
    speeds = target_speeds(table, weights)
    start = float(np.min(speeds))

    def policy(obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        k = info.get("terrain_index", -1)
        return speed_to_action(float(speeds[k]) if k >= 0 else start)
    return policy


def belief_rule(table: CostTable, weights: RewardWeights = RewardWeights()) -> Policy:
    """Drive at the belief-weighted target speed ``sum_k b_k * target_k``."""
    speeds = target_speeds(table, weights)
    start = float(np.min(speeds))

    def policy(obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        belief = info.get("belief")
        if belief is None:
            return speed_to_action(start)
        return speed_to_action(float(np.dot(check_belief(belief, tuple(table.classes)), speeds)))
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


def saved_model_algo(path: Path) -> str | None:
    """The algorithm of a saved SB3 model by its hyperparameters (PPO clips, SAC has a target
    network's ``tau``); raises ``ValueError`` if the zip is truncated or corrupt."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()  # every member's CRC
            if bad is not None:
                raise ValueError(f"member {bad} fails its checksum")
            data = json.loads(z.read("data"))
    except (zipfile.BadZipFile, KeyError, OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(str(err) or type(err).__name__) from None
    return "ppo" if "clip_range" in data else "sac" if "tau" in data else None


def _saved_policy_module(path: Path) -> str | None:
    """The module of a saved SB3 model's policy class (``stable_baselines3.td3.policies``), if it says."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            module = json.loads(z.read("data")).get("policy_class", {}).get("__module__")
    except (OSError, KeyError, ValueError, AttributeError, zipfile.BadZipFile):  # only for a message
        return None
    return module if isinstance(module, str) else None


def sb3_policy(path: str | os.PathLike[str]) -> Policy:
    """A saved stable-baselines3 model (PPO or SAC ``.zip``), acting deterministically."""
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.base_class import BaseAlgorithm

    p = Path(path)
    if p.is_dir():
        raise ValueError(f"policy {str(p)!r} is a folder; give the model .zip in it (train-agent writes DIR/model.zip)")
    if not p.is_file():
        raise FileNotFoundError(f"policy {str(p)!r} does not exist; give a baseline "
                                f"({', '.join(BASELINES)}), 'ppo' (the shipped policy) or a saved model .zip")
    if p.suffix.lower() == ".json" and p.with_suffix(".zip").is_file():  # was called a corrupt zip
        raise ValueError(f"{p} is the policy's card; give the model beside it, {str(p.with_suffix('.zip'))!r}")
    try:
        known = saved_model_algo(p)
    except ValueError as err:  # SB3's own error would say "not a PPO or SAC model"
        raise ValueError(f"{p} is truncated or corrupt ({err}); copy it again, or use another model") from None
    errors = []
    algos: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC}
    for algo in [algos[known]] if known else algos.values():
        try:
            model = algo.load(p, device="cpu")
            break
        except Exception as err:  # SB3 raises several types for a model of another algorithm
            errors.append(f"{algo.__name__}: {type(err).__name__}")
    else:
        made_by = _saved_policy_module(p)
        raise ValueError(f"{p} is not a stable-baselines3 PPO or SAC model ({'; '.join(errors)}"
                         + (f"; its policy is {made_by}'s" if made_by else "") + "): evaluate-agent and the demo "
                         "drive PPO and SAC models; train one with `terrain-gym train-agent --algo ppo` (or sac), "
                         "or drive yours with terrain_gym.envs.rollout.run_episode and a callable policy")

    def policy(obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        action, _ = model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=np.float32)
    policy.model = model  # type: ignore[attr-defined]
    return policy


def shipped_policy_path() -> Path:
    from terrain_gym.resources import shipped_file

    return shipped_file("policies", "ppo_belief.zip", missing=(
        "the shipped PPO policy (assets/policies/ppo_belief.zip) is not in this build; train one with "
        "`terrain-gym train-agent`"))


def load_policy(spec: str, table: CostTable | None = None,
                weights: RewardWeights = RewardWeights()) -> tuple[Policy, str]:
    """A policy and the observation mode it needs, from a baseline name, ``ppo`` or a model path;
    the rules aim at the reward ``weights`` (their speed zones). A saved model's policy has
    ``obs_kwargs``, the environment arguments its observation needs (e.g. ``n_audio_clips``)."""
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
    obs_mode, policy.obs_kwargs = _obs_settings(path, policy.model)  # type: ignore[attr-defined]
    return policy, obs_mode


def _card_of(path: Path) -> tuple[Path, dict[str, Any]] | None:
    """Where a saved model's card lies, and what it holds: ``NAME.json`` beside it
    (``train-agent``'s ``DIR/model.json``), else, for ``DIR/checkpoints/*.zip`` and
    ``DIR/best/*.zip``, the run card ``DIR/run.json`` that ``train-agent`` writes when training
    starts."""
    candidates = [path.with_suffix(".json")]
    if path.parent.name in ("checkpoints", "best"):
        candidates.append(path.parent.parent / "run.json")
    for card in candidates:
        if card.is_file():
            try:
                data = json.loads(card.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError) as err:
                raise ValueError(f"the card {card} of {path} is not valid JSON ({err}); restore it, or write "
                                 f"'{{\"obs_mode\": \"MODE\"}}' (one of: {', '.join(OBS_MODES)}) into it") from None
            if not isinstance(data, dict) or data.get("obs_mode") not in OBS_MODES:
                raise ValueError(f"the card {card} of {path} names no observation mode; write "
                                 f"'{{\"obs_mode\": \"MODE\"}}' (one of: {', '.join(OBS_MODES)}) into it")
            return card, data
    return None


def _obs_settings(path: Path, model) -> tuple[str, dict[str, Any]]:
    """The observation mode a saved model was trained with and the environment arguments that
    shaped its observation (``n_audio_clips``), from its card; without a card, from the
    observation size where that is unambiguous."""
    found = _card_of(path)
    size, scalars = int(np.prod(model.observation_space.shape)), len(SCALARS)
    if found is not None:
        card_path, card = found
        obs_mode = str(card["obs_mode"])
        # Older cards have no obs_kwargs: their config holds the run's --env-kwargs.
        kwargs = card.get("obs_kwargs", card.get("config", {}).get("env_kwargs", {}))
        obs_kwargs = {k: kwargs[k] for k in OBS_KWARGS if k in kwargs}
    elif size == len(TERRAIN_NAMES) + scalars:  # belief and oracle observe the same 14 numbers
        raise ValueError(f"{path} has no card (NAME.json beside it, or DIR/run.json for DIR/checkpoints and "
                         "DIR/best), and its 14 observations fit --obs-mode belief and oracle alike; write "
                         f"'{{\"obs_mode\": \"oracle\"}}' (or \"belief\") into {path.with_suffix('.json')}")
    else:
        per_clip = observation_layout("audio", 1)["audio"].stop  # one clip's log band energies
        clips, rest = divmod(size - scalars, per_clip)
        if size != scalars and (rest or not 1 <= clips <= 50):  # 50: the environment's most n_audio_clips
            raise ValueError(
                f"{path} has no card, and its {size} observations fit no observation mode ({scalars}: blind; "
                f"{len(TERRAIN_NAMES) + scalars}: belief or oracle; {scalars} + {per_clip} per clip: audio): it was "
                "trained on other observations (a wrapper's, such as a frame stack, or another environment's), which "
                "evaluate-agent cannot give it; drive it through its wrapper with terrain_gym.envs.rollout.run_episode, "
                f"or, if it is a model of this environment, write its card into {path.with_suffix('.json')}")
        obs_mode, obs_kwargs = ("blind" if size == scalars else "audio"), {}
    if obs_mode == "audio":  # where no card says, the size tells the clips
        obs_kwargs.setdefault("n_audio_clips", (size - scalars) // observation_layout("audio", 1)["audio"].stop)
    expected = max(s.stop for s in observation_layout(obs_mode, **obs_kwargs).values())
    if found is not None and expected != size:  # else SB3 fails later, once the environment is built
        said = ", ".join(f"{k} {v!r}" for k, v in {"obs_mode": obs_mode, **obs_kwargs}.items())
        raise ValueError(f"the card {card_path} of {path} says {said}: {expected} observations, but the model "
                         f"takes {size}: the card is another model's. Restore this model's own card, or correct the "
                         "card's obs_mode (and obs_kwargs)")
    return obs_mode, obs_kwargs


__all__ = ["BASELINES", "STEP_S", "belief_rule", "best_blind_speed", "blind_rule", "load_policy", "oracle_rule",
           "target_speeds"]
