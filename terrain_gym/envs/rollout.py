"""Run one episode of a speed policy and keep what the figures and metrics need."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from terrain_gym.beliefs import belief_correct
from terrain_gym.terrains import TERRAIN_NAMES

Policy = Callable[[np.ndarray, dict[str, Any]], np.ndarray]
"""A speed policy: ``(observation, last info) -> action``; the info is ``{}`` at the first step."""


@dataclass
class EpisodeLog:
    """Per-step record of one episode (arrays of one row per step)."""

    course: Any
    position_m: np.ndarray
    speed_mps: np.ndarray
    command_mps: np.ndarray
    terrain_index: np.ndarray
    belief: np.ndarray
    reward: np.ndarray
    reward_terms: dict[str, np.ndarray]
    vibration_mps2: np.ndarray
    vibration_over_limit: np.ndarray
    over_speed_limit: np.ndarray
    slip_mps: np.ndarray
    time_s: np.ndarray
    finished: bool
    stuck: bool
    off_course: bool
    truncated: bool
    audio: list[np.ndarray] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list)
    speed_limit_mps: np.ndarray | None = None  # the speed zone under the robot, inf outside zones

    @property
    def n_steps(self) -> int:
        return int(self.reward.size)

    @property
    def belief_correct(self) -> np.ndarray:
        return belief_correct(self.belief, self.terrain_index)

    def metrics(self) -> dict[str, float]:
        """The episode's figures (the columns of ``terrain-gym evaluate-agent``)."""
        on = self.terrain_index >= 0
        return {
            "return": float(self.reward.sum()),
            # Rounded to the microsecond: the simulator's clock sums 1/240 s steps (76.6000000000125).
            "completion_time_s": round(float(self.time_s[-1]), 6) if self.finished else float("nan"),
            "completed": float(self.finished),
            "mean_speed_mps": float(self.speed_mps.mean()),
            "vibration_over_limit": float(self.vibration_over_limit.mean()),
            "over_speed_limit": float(self.over_speed_limit.mean()),
            "mean_slip_mps": float(self.slip_mps.mean()),
            "stuck": float(self.stuck),
            "belief_accuracy": float(self.belief_correct[on].mean()) if on.any() else float("nan"),
        }


def _has_time_limit(env) -> bool:
    """Whether a ``gymnasium.wrappers.TimeLimit`` wraps ``env`` (``gym.make``'s, for a registered limit)."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, gym.wrappers.TimeLimit):
            return True
        env = env.env
    return False


def run_episode(env, policy: Policy, seed: int | None = None, keep_audio: bool = False,
                frame_every: int = 0, on_step: Callable[[int], None] | None = None,
                max_steps: int | None = None) -> EpisodeLog:
    """Run ``policy`` in ``env`` (a Gymnasium env, wrapped or not) until the episode ends.

    ``keep_audio`` keeps ``info["audio"]`` (the env needs ``return_audio=True``);
    ``frame_every`` > 0 keeps ``env.render()`` every that many steps (``render_mode="rgb_array"``).
    ``max_steps`` stops the episode after that many steps (the log then says ``truncated``);
    left out, an environment without a ``TimeLimit`` wrapper (a bare ``SpeedAdaptEnv``, or
    ``gym.make(...).unwrapped``) stops after the registered ``MAX_EPISODE_STEPS``, where a
    policy crawling under the stuck detector's speed never ended.
    """
    if max_steps is None and not _has_time_limit(env):
        from terrain_gym.envs import MAX_EPISODE_STEPS

        max_steps = MAX_EPISODE_STEPS
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1):
        raise ValueError(f"max_steps must be a whole number of steps >= 1 (or None), got {max_steps!r}")
    if keep_audio and not getattr(env.unwrapped, "return_audio", False):  # else no audio, silently
        raise ValueError("keep_audio needs an environment made with return_audio=True")
    if frame_every and getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError("frame_every needs an environment made with render_mode='rgb_array'")
    obs, info = env.reset(seed=seed)
    course = env.unwrapped.course
    rows: list[dict[str, Any]] = []
    audio, frames = [], []
    info = {}
    terminated = truncated = False
    step = 0
    while not (terminated or truncated) and (max_steps is None or step < max_steps):
        action = policy(obs, info)
        obs, reward, terminated, truncated, info = env.step(action)
        info = dict(info, reward=reward)
        # The row without the clip (35 KB a step: 52 MB over a 1,500-step episode); the policy
        # still gets it in info, and keep_audio keeps it in the log.
        rows.append({k: v for k, v in info.items() if k != "audio"})
        if keep_audio and info.get("audio") is not None:
            audio.append(info["audio"])
        if frame_every and step % frame_every == 0:
            frame = env.render()
            if frame is not None:
                frames.append(frame)
        step += 1
        if on_step is not None:
            on_step(step)
    truncated = truncated or not terminated  # the loop ended on max_steps: cut short, as a TimeLimit says
    last = rows[-1]
    col = lambda key, dtype=float: np.array([r[key] for r in rows], dtype=dtype)  # noqa: E731
    return EpisodeLog(
        course=course,
        position_m=np.array([r["position_m"] for r in rows]),
        speed_mps=col("speed_mps"),
        command_mps=col("command_mps"),
        terrain_index=col("terrain_index", int),
        belief=np.array([r["belief"] for r in rows]).reshape(len(rows), len(TERRAIN_NAMES)),
        reward=col("reward"),
        reward_terms={k: np.array([r["reward_terms"][k] for r in rows]) for k in last["reward_terms"]},
        vibration_mps2=col("vibration_mps2"),
        vibration_over_limit=col("vibration_over_limit", bool),
        over_speed_limit=col("over_speed_limit", bool),
        slip_mps=col("slip_mps"),
        time_s=col("time_s"),
        finished=bool(last["finished"]),
        stuck=bool(last["stuck"]),
        off_course=bool(last["off_course"]),
        truncated=bool(truncated),
        audio=audio,
        frames=frames,
        speed_limit_mps=col("speed_limit_mps"),
    )


def constant_speed(speed_mps: float, max_speed_mps: float | None = None) -> Policy:
    """The policy that always asks for ``speed_mps`` (of an environment whose top speed is
    ``max_speed_mps``: ``env.unwrapped.max_speed_mps``; by default the environments' 1.2 m/s)."""
    # Imported here: the environment module brings PyBullet, about 1 s that importing this one need not cost.
    from terrain_gym.envs.speed_adapt import ENV_MAX_SPEED_MPS, speed_to_action

    if max_speed_mps is None:
        max_speed_mps = ENV_MAX_SPEED_MPS
    if not max_speed_mps > 0:  # the action scale divides by it
        raise ValueError(f"max_speed_mps must be positive, got {max_speed_mps}")
    if not 0.0 <= speed_mps <= max_speed_mps:
        raise ValueError(f"speed {speed_mps} m/s is outside [0, {max_speed_mps}] m/s")
    action = speed_to_action(speed_mps, max_speed_mps)
    return lambda obs, info: action
