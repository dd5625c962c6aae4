"""``terrain-gym train-agent``: PPO or SAC speed policies with stable-baselines3."""

from __future__ import annotations

import contextlib
import copy
import functools
import inspect
import json
import math
import os
import re
import sys
import time
import warnings
import zipfile
from dataclasses import asdict, dataclass, field, is_dataclass, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.policies import saved_model_algo
from terrain_gym import __version__
from terrain_gym.arguments import check_seed, check_whole
from terrain_gym.envs import SPEED_ADAPT_ENV_ID
from terrain_gym.fileio import (
    LOCK_NAME,
    atomic_path,
    check_writable_folder,
    interrupts_deferred,
    no_empty_folders_left,
    output_lock,
    strict_json,
    write_json,
)

ALGOS = ("ppo", "sac")


@dataclass(frozen=True)
class AgentConfig:
    """Settings of ``terrain-gym train-agent``.

    env_kwargs : arguments of ``TerrainGym/SpeedAdapt-v1`` (course, belief source, noise, ...).
    n_steps : PPO rollout length per environment; 256 steps are 51 s of driving, about one
        random course, so each update sees whole episodes.
    gamma : discount. 0.95 (a 20-step, 4 s horizon): a speed's costs (vibration, slip, a rut
        that bogs the robot within about 3 s) all arrive within seconds.
    eval_every, eval_episodes : evaluation callback period (total steps) and episodes, on
        held-out seeds of the same environment.
    checkpoint_every : total steps between checkpoints (``DIR/checkpoints``, for ``--resume``).
    keep_checkpoints : how many of the newest checkpoints stay (0: every one). Three: a resume
        falls back on an older one when the newest is damaged, and a long run does not fill the
        disk (SAC's are 3 MB each: 10 M steps would leave 2,000 of them, 6 GB).
    buffer_size : SAC's replay buffer, in transitions (SB3's default); saved with each checkpoint.
    timesteps : steps to train, rounded up: PPO ends on a whole rollout of ``n_steps x n_envs``
        steps, SAC steps all ``n_envs`` environments at once; the card records the steps done.
    """

    algo: str = "ppo"
    obs_mode: str = "belief"
    timesteps: int = 50_000
    n_envs: int = 2
    seed: int = 0
    out: str | os.PathLike[str] = "runs/agent"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    n_steps: int = 256
    gamma: float = 0.95
    eval_every: int = 5_000
    eval_episodes: int = 3
    checkpoint_every: int = 5_000
    keep_checkpoints: int = 3
    vec_env: str = "subproc"  # subproc (one process per env) or dummy (in-process)
    buffer_size: int = 1_000_000

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"unknown --algo {self.algo!r}; choose one of: {', '.join(ALGOS)}")
        if self.timesteps < 1 or self.n_envs < 1:
            raise ValueError("--timesteps and --envs must be positive")
        for flag, value in (("--eval-every", self.eval_every), ("--checkpoint-every", self.checkpoint_every),
                            ("--eval-episodes", self.eval_episodes), ("--envs", self.n_envs), ("n_steps", self.n_steps),
                            ("buffer_size", self.buffer_size)):
            check_whole(value, flag)  # 0 would evaluate or save at every step
        if self.algo == "ppo" and self.n_steps * self.n_envs < 2:  # PPO's advantage normalisation needs two
            raise ValueError(f"PPO needs n_steps x --envs >= 2 steps a rollout, got {self.n_steps} x {self.n_envs}")
        check_seed(self.seed, "--seed")
        if isinstance(self.keep_checkpoints, bool) or not isinstance(self.keep_checkpoints, int) or self.keep_checkpoints < 0:
            raise ValueError(f"--keep-checkpoints must be a whole number >= 0 (0 keeps every one), got {self.keep_checkpoints!r}")
        if self.vec_env not in ("subproc", "dummy"):
            raise ValueError(f"unknown vec_env {self.vec_env!r}; choose subproc or dummy")
        if not (isinstance(self.gamma, (int, float)) and 0.0 < self.gamma <= 1.0):
            raise ValueError(f"--gamma must be a discount in (0, 1], got {self.gamma}")
        check_env_kwargs(self.env_kwargs)


def check_env_kwargs(env_kwargs: object) -> None:
    """Refuse environment arguments that ``SpeedAdaptEnv`` does not take, here rather than in
    the worker processes (where the error would come back as a broken pipe)."""
    import inspect

    from terrain_gym.envs.speed_adapt import SpeedAdaptEnv

    if not isinstance(env_kwargs, dict):
        raise ValueError(f"--env-kwargs must be a JSON object of environment arguments, e.g. "
                         f'\'{{"noise": "street", "snr_db": 0}}\', got {env_kwargs!r}')
    allowed = set(inspect.signature(SpeedAdaptEnv.__init__).parameters) - {"self", "obs_mode"}
    allowed |= {"max_episode_steps", "disable_env_checker"}  # gym.make's own
    unknown = sorted(set(env_kwargs) - allowed)
    if unknown:
        raise ValueError(f"--env-kwargs: SpeedAdapt-v1 takes no argument {', '.join(map(repr, unknown))}"
                         f"{' (obs_mode is --obs-mode)' if 'obs_mode' in unknown else ''}; it takes: {', '.join(sorted(allowed))}")
    steps = env_kwargs.get("max_episode_steps")
    if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int) or steps < 1):
        raise ValueError(f"--env-kwargs: max_episode_steps must be a whole number >= 1 (gym.make's time limit), "
                         f"got {steps!r}")  # gymnasium's own check is a bare AssertionError


def make_env_fn(obs_mode: str, env_kwargs: dict[str, Any], rank: int, seed: int):
    """A picklable environment constructor (for SubprocVecEnv and Ray)."""
    def thunk():
        import gymnasium as gym
        import torch
        from stable_baselines3.common.monitor import Monitor

        from threadpoolctl import threadpool_limits

        torch.set_num_threads(1)  # one core per environment process: the classifier must not oversubscribe
        threadpool_limits(1)  # numpy's BLAS too (the streaming classifier's products)

        import terrain_gym  # noqa: F401  (registers the environments)

        kwargs = dict(env_kwargs)
        if isinstance(kwargs.get("belief_source"), str):  # "module:attribute" (the card's form) is imported here
            kwargs["belief_source"] = imported_belief_source(kwargs["belief_source"])
        env = _TrainingErrors(gym.make(SPEED_ADAPT_ENV_ID, obs_mode=obs_mode, **kwargs), env_kwargs.get("belief_source"))
        env.reset(seed=seed + rank)  # (through the wrapper: a belief source's failing reset() is said as training says it)
        return Monitor(env)
    return thunk


RERUN_ADVICE = "rerun the same command (with --resume to continue from the newest checkpoint, if it wrote one)"
"""How a training run stopped by an error goes on (its environments' or their workers')."""


class _TrainingErrors(gym.Wrapper):
    """The environment, its belief source's failures said as training says them: SB3 drives the
    environment, so its "call reset() before the next step" (and a failed reset's "call reset() again")
    is advice nobody reading the error can take; instead the ``--env-kwargs`` belief source given,
    what it must return, and how to go on."""

    def __init__(self, env: gym.Env, given: object) -> None:
        super().__init__(env)
        self._given = given  # as --env-kwargs (or AgentConfig) gave it: "module:attribute" names the user's own

    def step(self, action: Any) -> Any:
        try:
            return self.env.step(action)
        except (ValueError, RuntimeError) as err:
            from terrain_gym.envs.speed_adapt import CLIP_SAMPLES, RESET_ADVICE, SAMPLE_RATE
            from terrain_gym.terrains import TERRAIN_NAMES

            if not str(err).endswith(RESET_ADVICE):  # not the belief source's: as the environment said it
                raise
            needs = (f"; a belief source must return, for each {1000 * CLIP_SAMPLES / SAMPLE_RATE:g} ms clip, "
                     f"{len(TERRAIN_NAMES)} probabilities summing to 1, in the order of "
                     "terrain_gym.terrains.TERRAIN_NAMES") if isinstance(err, ValueError) else ""
            raise self._stopped(err, RESET_ADVICE, needs) from err.__cause__  # the source's own error, not the env's

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        try:
            return self.env.reset(seed=seed, options=options)
        except RuntimeError as err:  # SB3 resets between episodes: "call reset() again" is no advice here either
            from terrain_gym.envs.speed_adapt import RESET_AGAIN_ADVICE

            if not str(err).endswith(RESET_AGAIN_ADVICE):  # not the belief source's reset(): as the environment said it
                raise
            raise self._stopped(err, RESET_AGAIN_ADVICE) from err.__cause__

    def _stopped(self, err: ValueError | RuntimeError, advice: str, needs: str = "") -> ValueError | RuntimeError:
        """``err`` of the same type, naming the ``--env-kwargs`` source, without the environment's ``advice``."""
        named = f"--env-kwargs belief_source {self._given!r}: " if isinstance(self._given, str) else ""
        return type(err)(f"{named}{str(err).removesuffix(advice)}{needs}; training stopped: fix the belief source, "
                         f"then {RERUN_ADVICE}")


def imported_belief_source(spec: str) -> Any:
    """The belief source that ``--env-kwargs``' ``belief_source`` names: a shipped name, ``oracle``
    or an existing checkpoint as it stands; else ``module:attribute`` (the form the card stores a
    function or class by, :func:`_describe`), imported from the Python path: a function (or any
    callable) is the source, a class is made into one, a new instance for each environment (so no
    two environments share a stateful one); ``module:Class instance``, the card's form of an
    instance, is made the same way."""
    from agents.commands import _FACTORY_SPEC, _import_factory
    from agents.evaluate import names_a_model

    name, instance = (spec[:-len(" instance")], True) if spec.endswith(" instance") else (spec, False)
    if names_a_model(spec) or not _FACTORY_SPEC.fullmatch(name):
        return spec  # the environment loads it, or says what it takes
    option = f"--env-kwargs belief_source {spec!r}"
    obj = _import_factory(option, name)
    if instance and not isinstance(obj, type):
        raise ValueError(f"{option}: {name!r} is not a class, so there is no instance of it to make; "
                         f"give {name!r} itself if it is the belief source")
    if not isinstance(obj, type):
        return obj
    try:
        return obj()
    except TypeError as err:  # a constructor that needs arguments
        raise ValueError(f"{option}: {name}() failed ({err}): a class named here is made without arguments; "
                         "give one whose constructor needs none, or a module-level instance of it") from None


def _vec_env(cfg: AgentConfig, n: int, seed: int):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    fns = [make_env_fn(cfg.obs_mode, cfg.env_kwargs, i, seed) for i in range(n)]
    if cfg.vec_env == "subproc" and n > 1:
        try:
            # forkserver where the platform has it (no PyBullet or torch state inherited), else spawn (Windows)
            import multiprocessing

            method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
            return SubprocVecEnv(fns, start_method=method)
        except (ConnectionError, EOFError) as err:  # the workers died while starting
            raise RuntimeError(
                f"the {n} environment worker processes failed to start ({type(err).__name__}; their own errors "
                "are printed above). The usual cause: called from a script, train_agent must sit under `if "
                "__name__ == \"__main__\":`, since each worker imports the script again; vec_env=\"dummy\" runs "
                "the environments in this process") from err
    return DummyVecEnv(fns)


def _progress_callback(total: int, done: int, enabled: bool):
    """A tqdm bar over environment steps (SB3's own bar needs ``rich``), to where training stops:
    ``total`` rounded up to whole PPO rollouts, or to a step of every SAC environment."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm import tqdm

    class Progress(BaseCallback):
        def _on_training_start(self) -> None:
            per = getattr(self.model, "n_steps", 1) * self.model.n_envs
            end = done + math.ceil(max(0, total - done) / per) * per
            self.bar = tqdm(total=end, initial=done, desc="training", unit="step", disable=not enabled)

        def _on_step(self) -> bool:
            self.bar.update(self.model.num_timesteps - self.bar.n)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()
    return Progress()


EVAL_ENV_SEED_OFFSET = 10_000  # the in-training evaluation environment drives the courses of --seed + this
RESUME_SEED_FLOOR = 2**20  # above the held-out courses (EVAL_SEED 100,000 up) and a run's own evaluation courses


def resume_seed(seed: int, steps_done: int, n_envs: int) -> int:
    """The environments' seed for a run resumed after ``steps_done`` steps.

    A hash of the run's seed and the steps done, in ``[2**20, 2**31 - n_envs)``: new courses for
    every resume, none of them the run's first ones (``seed + rank``), its evaluation
    environment's (``seed + 10,000``; both redrawn if hit, for a ``--seed`` that high) or
    ``evaluate-agent``'s held-out ones (100,000 up, below 2**20).
    """
    for attempt in range(100):  # another draw in the rare case of a --seed itself at 2**20 or above
        state = int(np.random.SeedSequence([seed, steps_done, attempt]).generate_state(1, np.uint64)[0])
        drawn = RESUME_SEED_FLOOR + state % (2**31 - n_envs - RESUME_SEED_FLOOR)
        # The resumed environments drive drawn .. drawn + n_envs - 1: none may be a seed of the run's own.
        evaluation = seed + EVAL_ENV_SEED_OFFSET
        if not (seed - n_envs < drawn < seed + n_envs or evaluation - n_envs < drawn <= evaluation):
            return drawn
    raise AssertionError("unreachable: 100 draws among 2**31 seeds all hit a run's own")


def same_courses_evaluation(eval_env, seed: int, **kwargs: Any):
    """An ``EvalCallback`` whose every evaluation drives the same courses: the evaluation
    environment is reseeded with ``seed`` before each, so ``DIR/best`` is the model that did best
    on one set of courses, not the one that met the easiest (SB3's own drives the environment's
    next courses each time: its returns moved with the courses as well as the weights)."""
    from stable_baselines3.common.callbacks import EvalCallback

    class SameCoursesEvalCallback(EvalCallback):
        def _on_step(self) -> bool:
            if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:  # EvalCallback evaluates now
                self.eval_env.seed(seed)  # taken by the reset that begins the evaluation
            return super()._on_step()

    return SameCoursesEvalCallback(eval_env, **kwargs)


def _buffer_path(checkpoint: Path) -> Path:
    """The replay buffer saved with ``model_N_steps.zip``: ``model_replay_buffer_N_steps.pkl``
    (SB3's ``CheckpointCallback`` name)."""
    return checkpoint.with_name(checkpoint.name.replace("model_", "model_replay_buffer_", 1)).with_suffix(".pkl")


def _save_checkpoint(model, folder: Path, keep: int) -> Path:
    """Write ``folder/model_N_steps.zip`` (SB3's ``CheckpointCallback`` name) to a temporary file
    and rename it: a run killed while saving leaves no truncated newest checkpoint for ``--resume``.
    An off-policy algorithm's (SAC's) replay buffer is saved beside it the same way, only the
    newest kept (SAC's default buffer pickles to 100+ MB); of the checkpoints, the newest ``keep``
    stay (0: all)."""
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    path = folder / f"model_{model.num_timesteps}_steps.zip"
    buffer = _buffer_path(path) if isinstance(model, OffPolicyAlgorithm) else None
    if buffer:  # the buffer first: a kill before the zip leaves the previous pair whole
        with atomic_path(buffer, suffix=".pkl") as tmp:
            model.save_replay_buffer(tmp)
    with atomic_path(path, suffix=".zip") as tmp:
        model.save(tmp)
    if buffer:
        for old in folder.glob("model_replay_buffer_*_steps.pkl"):
            if old != buffer:
                old.unlink(missing_ok=True)
    if keep:
        steps = {p: _checkpoint_steps(p) for p in folder.glob("model_*_steps.zip")}
        numbered = sorted((p for p, n in steps.items() if n.isdigit()), key=lambda p: int(steps[p]))
        for old in numbered[:-keep]:
            if old != path:
                old.unlink(missing_ok=True)
    return path


def _atomic_checkpoints(save_freq: int, folder: Path, keep: int):
    """SB3's ``CheckpointCallback``, each checkpoint written by :func:`_save_checkpoint`."""
    from stable_baselines3.common.callbacks import CheckpointCallback

    class AtomicCheckpoint(CheckpointCallback):
        def _on_step(self) -> bool:
            if self.n_calls % self.save_freq == 0:
                _save_checkpoint(self.model, folder, keep)
            return True
    return AtomicCheckpoint(save_freq=save_freq, save_path=str(folder), name_prefix="model")


def _atomic_best(path: Path):
    """Saves the model to ``path`` atomically each time ``EvalCallback`` finds a new best (its own
    ``best_model_save_path`` writes in place: a kill while saving left a truncated best model)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class AtomicBest(BaseCallback):
        def _on_step(self) -> bool:
            with atomic_path(path, suffix=".zip") as tmp:
                self.model.save(tmp)
            return True
    return AtomicBest()


# What a resumed run must share with the interrupted one: what the policy observes and is
# rewarded for (oracle and belief have the same spaces, so SB3 cannot tell them apart), and the
# settings SB3 takes from the checkpoint, which would be ignored silently.
RESUME_FIXED = ("obs_mode", "obs_kwargs", "env_kwargs")
RESUME_FIXED_CONFIG = ("gamma", "n_steps", "buffer_size")


def _check_resumed_card(path: Path, card: dict[str, Any], old_form: dict[str, Any] | None = None) -> None:
    """Refuse ``--resume`` with settings other than those of the run card at ``path`` (runs of
    versions before the card resume unchecked). ``old_form``: this command's ``env_kwargs`` as
    cards before 0.29.0 stored them (:func:`_old_env_kwargs`); an argument equal in either form
    is the same."""
    if not path.is_file():
        return
    try:
        old = json.loads(path.read_text())
        differ = [(k, old[k], card[k]) for k in RESUME_FIXED if not _same_setting(old[k], card[k])
                  and not (k == "env_kwargs" and old_form is not None and _same_arguments(old[k], card[k], old_form))]
        differ += [(k, old["config"][k], card["config"][k]) for k in RESUME_FIXED_CONFIG
                   if old["config"][k] != card["config"][k]]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ValueError(f"--resume: the run card {path} is damaged ({type(err).__name__}: {err}); restore it, "
                         "or delete it to resume unchecked") from None
    if differ:
        said = "; ".join(f"{k}: the run has {a!r}, this command {b!r}" for k, a, b in differ)
        raise ValueError(f"--resume: these settings differ from the interrupted run's ({path}): {said}. Resume "
                         "with the run's settings, or train into a new --out")


def _same_setting(old: Any, new: Any) -> bool:
    """Whether a run card's setting equals this command's: as JSON values (``2`` and ``2.0`` are
    one), where cards before 0.20.0 held each environment argument as its ``str``."""
    if isinstance(old, dict) and isinstance(new, dict):
        return old.keys() == new.keys() and all(_same_setting(old[k], new[k]) for k in old)
    if isinstance(old, str) and not isinstance(new, str):
        return old == str(new)
    return old == new


def _same_arguments(old: Any, new: dict[str, Any], old_form: dict[str, Any]) -> bool:
    """Whether a run card's ``env_kwargs`` are this command's, each argument as its new form or
    its old one (a card before 0.29.0 held a ``RewardWeights``, ``SimConfig`` or
    ``MicrophoneSpec`` as its ``str``, not a dict of its fields)."""
    return (isinstance(old, dict) and old.keys() == new.keys()
            and all(_same_setting(old[k], new[k]) or _same_setting(old[k], old_form.get(k)) for k in old))


def _old_env_kwargs(env_kwargs: dict[str, Any], eval_env) -> dict[str, Any]:
    """``env_kwargs`` as cards before 0.29.0 stored them (a dataclass as its ``str``), with
    ``weights``, ``sim_config`` and ``microphone`` as the environment took them and a ``course``'s
    segments given as dicts as Segments: a run given such an object resumes given it again or
    given a dict of its fields."""
    taken: dict[str, Any] = {k: eval_env.get_attr(k)[0] for k in ("weights", "sim_config", "microphone")
                             if k in env_kwargs}
    if isinstance(env_kwargs.get("course"), (list, tuple)):  # segments as dicts of their fields: their Segments' str
        from terrain_gym.courses import Segment

        try:
            taken["course"] = [Segment(**s) if isinstance(s, dict) else s for s in env_kwargs["course"]]
        except (TypeError, ValueError):  # not a Segment's fields: the card's value is compared as given
            pass
    return _as_json({**env_kwargs, **taken}, fields=False)


def _checkpoint_steps(path: Path) -> str:
    """The N of ``model_N_steps.zip`` (a string: a stray name's is not a number)."""
    return path.stem.split("_")[1]


def _latest_checkpoint(folder: Path, algo: str) -> Path | None:
    """The newest readable ``model_N_steps.zip`` in ``folder`` (a damaged one is named and
    skipped); raises ``ValueError`` if it holds another algorithm's checkpoints."""
    steps = {p: _checkpoint_steps(p) for p in folder.glob("model_*_steps.zip")}
    for path in sorted((p for p, n in steps.items() if n.isdigit()), key=lambda p: int(steps[p]), reverse=True):
        try:
            theirs = saved_model_algo(path)
        except ValueError as err:
            print(f"--resume: skipping {path}: truncated or corrupt ({err})")
            continue
        if theirs is not None and theirs != algo:
            raise ValueError(f"--resume: {path} is a {theirs.upper()} checkpoint; resume it with --algo {theirs}, "
                             f"or train --algo {algo} into another --out folder")
        return path
    return None


def _finished_model(out: Path, checkpoint: Path | None, algo: str) -> Path | None:
    """What ``--resume`` continues from: ``out/model.zip`` when a finished run left it at least
    as far as the newest checkpoint (SB3 checkpoints mid-rollout, before that rollout's update,
    so a checkpoint of as many steps holds older weights), else ``checkpoint``."""
    final, card = out / "model.zip", out / "model.json"
    if not (final.is_file() and card.is_file()):
        return checkpoint
    try:
        steps = json.loads(card.read_text())["timesteps"]
        theirs = saved_model_algo(final)
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as err:  # JSONDecodeError is a ValueError
        print(f"--resume: not resuming from {final}: it or its card {card} is unreadable ({err})")
        return checkpoint
    if theirs != algo or not isinstance(steps, int):
        return checkpoint
    if checkpoint is None or steps >= int(_checkpoint_steps(checkpoint)):
        return final
    return checkpoint


def _continue_evaluations(evaluation, path: Path, steps_done: int) -> None:
    """Give a resumed run's ``EvalCallback`` the interrupted run's evaluations up to the steps it
    resumes from, and their best mean return: a fresh one rewrote ``evaluations.npz`` from empty
    and replaced ``DIR/best`` at its first evaluation, however it scored."""
    if not path.is_file():
        return
    try:
        with np.load(path) as old:
            keep = old["timesteps"] <= steps_done  # none from after the checkpoint resumed from
            evaluation.evaluations_timesteps = old["timesteps"][keep].tolist()
            evaluation.evaluations_results = old["results"][keep].tolist()
            evaluation.evaluations_length = old["ep_lengths"][keep].tolist()
            if "successes" in old.files:
                evaluation.evaluations_successes = old["successes"][keep].tolist()
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as err:
        print(f"--resume: {path} is unreadable ({type(err).__name__}); the evaluations start afresh")
        return
    if evaluation.evaluations_results:
        evaluation.best_mean_reward = max(float(np.mean(r)) for r in evaluation.evaluations_results)


def _load_replay_buffer(model, checkpoint: Path) -> None:
    """Give a resumed off-policy model the replay buffer saved with ``checkpoint``, or say that it
    resumes without one (an empty buffer: SAC would train on its first few new steps)."""
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    if not isinstance(model, OffPolicyAlgorithm):
        return
    path = _buffer_path(checkpoint)  # the loaded checkpoint's, by step count (a damaged newest one was skipped)
    why = f"{path.name} is missing"
    if path.is_file():
        empty = model.replay_buffer
        try:
            model.load_replay_buffer(path)
        except Exception as err:  # unpickling raises many types for a damaged file
            why = f"{path.name} is unreadable ({type(err).__name__})"
        else:
            buf = model.replay_buffer
            assert buf is not None  # SB3's load_replay_buffer asserts that it loaded a ReplayBuffer
            if buf.n_envs == model.n_envs:
                print(f"resuming with its replay buffer {path} ({buf.size() * buf.n_envs} transitions)")
                return
            why = f"{path.name} holds {buf.n_envs} environments' steps, this run has --envs {model.n_envs}"
        model.replay_buffer = empty
    print(f"--resume: {why}; the run resumes without its replay buffer (it refills from empty)")


def _card(cfg: AgentConfig, eval_env) -> dict[str, Any]:
    """What a saved model needs to be run again: algorithm, observation mode and the environment
    arguments that shape the observation (``obs_kwargs``, as the environment took them)."""
    from agents.policies import OBS_KWARGS

    return {
        "algo": cfg.algo, "env_id": SPEED_ADAPT_ENV_ID, "terrain_gym_version": __version__,
        "obs_mode": cfg.obs_mode, "obs_kwargs": {k: eval_env.get_attr(k)[0] for k in OBS_KWARGS}, "seed": cfg.seed,
        "n_envs": cfg.n_envs, "env_kwargs": _as_json(cfg.env_kwargs),  # pasteable into --env-kwargs
        "config": _as_json(asdict(cfg)),
    }


def _as_json(value: Any, fields: bool = True) -> Any:
    """``value`` as JSON holds it; what JSON cannot hold as :func:`_describe` names it (with
    ``fields`` False a dataclass as its ``str``, as cards before 0.29.0 stored it)."""
    describe = functools.partial(_describe, fields=fields)
    return json.loads(json.dumps(strict_json(value), default=describe))  # NaN as null: as write_json writes it


def _describe(obj: Any, fields: bool = True) -> Any:
    """A stable form for an environment argument JSON cannot hold: the environment's own
    dataclasses (a ``RewardWeights``, ``SimConfig``, ``MicrophoneSpec``, a course's ``Segment``:
    :func:`_fields_kinds`) as the dict of their fields (nested ones as dicts, tuples as lists), which
    ``--env-kwargs`` takes back; a function
    or class as ``module:qualname`` (the form ``--env-kwargs`` takes for a belief source; a lambda
    with its file and line), an object whose ``str`` holds its memory address as its class's name
    and ``instance`` (so a resume compares such objects by class only), anything else as its
    ``str``. A resumed run compares these, so they must not change between processes (``str`` of a
    function did: ``<function f at 0x7f...>``)."""
    if fields and isinstance(obj, _fields_kinds()) and is_dataclass(obj) and not isinstance(obj, type):
        return strict_json(asdict(obj))
    if isinstance(obj, type) or inspect.isroutine(obj):
        name = f"{getattr(obj, '__module__', '?')}:{getattr(obj, '__qualname__', getattr(obj, '__name__', '?'))}"
        code = getattr(obj, "__code__", None)
        if "<lambda>" in name and code is not None:  # lambdas share a name: their line tells them apart
            name += f"@{Path(code.co_filename).name}:{code.co_firstlineno}"
        return name
    text = str(obj)
    if re.search(r" at 0x[0-9a-fA-F]+", text):
        kind = type(obj)
        return f"{kind.__module__}:{kind.__qualname__} instance"
    return text


def _fields_kinds() -> tuple[type, ...]:
    """The dataclasses the environment takes back as dicts of their fields (another, a belief
    source of the user's, keeps its ``str``, which names its class: as a bare dict of fields two
    classes compared equal on resume, and the environment refused the dict)."""
    from terrain_gym.audio.microphones import MicrophoneSpec
    from terrain_gym.controller import PursuitConfig
    from terrain_gym.courses import Segment
    from terrain_gym.envs.costs import RewardWeights
    from terrain_gym.simulator import SimConfig

    return (RewardWeights, SimConfig, PursuitConfig, MicrophoneSpec, Segment)


def train_agent(cfg: AgentConfig, resume: bool = False, progress: bool = True) -> Path:
    """Train and write ``DIR/model.zip`` with its card ``DIR/model.json``; returns the model path.

    With ``resume`` the newest ``DIR/checkpoints/model_N_steps.zip`` is loaded (SAC's with its
    replay buffer), or a finished run's ``DIR/model.zip`` when it is at least as far on and training continues to ``timesteps`` in total (a run stopped at any point
    loses at most one period). The run card ``DIR/run.json`` is written when training starts,
    so that checkpoints and ``DIR/best`` have one (``agents.policies.load_policy`` reads it).
    ``DIR/.terrain-gym.lock`` is held while it runs: a second run into ``DIR`` is refused.
    """
    if _imported_by_a_worker():  # before any file: such a worker, outliving the parent, made DIR again
        raise RuntimeError("train_agent was called by a worker process importing the calling script: it must sit "
                           "under `if __name__ == \"__main__\":`, since each environment worker imports the script again")
    out = Path(cfg.out)
    with output_lock(out / LOCK_NAME, f"--out {out}"):  # it removes DIR again if it made it and it stays empty
        return _train_agent(cfg, resume, progress)


def _imported_by_a_worker() -> bool:
    """Whether this call comes from the top level of a script that a spawn or forkserver worker is
    importing (as ``__mp_main__``): the script's own run, repeated in each worker."""
    frame = inspect.currentframe()
    while frame is not None:
        if frame.f_code.co_name == "<module>" and frame.f_globals.get("__name__") == "__mp_main__":
            return True
        frame = frame.f_back
    return False


def _train_agent(cfg: AgentConfig, resume: bool, progress: bool) -> Path:
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.callbacks import CallbackList

    out = Path(cfg.out)
    ckpt_dir = out / "checkpoints"
    held = [str(p.relative_to(out)) for p in [out / "model.zip", *sorted(ckpt_dir.glob("model_*_steps.zip"))[:1]]
            if p.exists()]
    if not resume and held:  # a new run there would mix with the old one's checkpoints and card
        raise ValueError(f"--out {out} holds a run already ({', '.join(held)}, ...): add --resume to continue it, "
                         "or give another --out (or delete that folder) to start a new run")
    newest_checkpoint = _latest_checkpoint(ckpt_dir, cfg.algo) if resume else None
    latest = _finished_model(out, newest_checkpoint, cfg.algo) if resume else None
    if resume and latest is None:
        raise FileNotFoundError(f"--resume: no readable checkpoint in {ckpt_dir}; start without --resume")
    torch.set_num_threads(1)  # the environments use the other cores
    # The evaluation environment first, in this process and before anything is written: a bad
    # --obs-mode or environment argument raises its own error here (not a broken pipe from the
    # worker processes) and leaves no empty --out folder behind.
    eval_seed = cfg.seed + EVAL_ENV_SEED_OFFSET  # its courses, the same at every evaluation (same_courses_evaluation)
    # A copy of each argument (its own belief source object), not asdict()'s, which made every dataclass
    # among them a dict of its fields (a SimConfig's or MicrophoneSpec's was refused, a belief source's is).
    eval_cfg = replace(cfg, vec_env="dummy", env_kwargs=copy.deepcopy(cfg.env_kwargs))
    eval_env = _vec_env(eval_cfg, 1, eval_seed)
    try:
        with no_empty_folders_left(out, ckpt_dir):  # workers that failed to start leave none behind
            card = _card(cfg, eval_env)
            if latest is not None:
                _check_resumed_card(out / "run.json", card, _old_env_kwargs(cfg.env_kwargs, eval_env))
            check_writable_folder(out, "--out")
            ckpt_dir.mkdir(exist_ok=True)
            envs = _vec_env(cfg, cfg.n_envs, cfg.seed)
    except BaseException:
        eval_env.close()
        raise
    algos: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC}
    algo = algos[cfg.algo]
    if latest is not None:
        try:
            model = algo.load(latest, env=envs, device="cpu", tensorboard_log=str(out / "tb"))
        except ValueError as err:  # SB3: "Observation spaces do not match: ..."
            envs.close()
            eval_env.close()
            raise ValueError(f"--resume: {latest} does not fit these environments ({err}); resume with the run's "
                             "--obs-mode and --env-kwargs (DIR/run.json records them)") from None
        print(f"resuming from {latest} ({model.num_timesteps} steps done)")
        _load_replay_buffer(model, newest_checkpoint or latest)  # model.zip has none: the newest checkpoint's
        # New environment seeds from the steps done (learn() resets the environments with them): seeded as
        # at the start, a resumed run drove the run's first courses again (seed + rank for rank < K).
        envs.seed(resume_seed(cfg.seed, int(model.num_timesteps), cfg.n_envs))
    else:
        kwargs: dict[str, Any] = dict(seed=cfg.seed, device="cpu", verbose=0, tensorboard_log=str(out / "tb"))
        if cfg.algo == "ppo":
            # Batch 64 and 10 epochs (SB3's defaults) over 2 x 256 steps.
            kwargs.update(n_steps=cfg.n_steps, batch_size=64, gamma=cfg.gamma, ent_coef=0.0,
                          # Exploration std 0.6 (action units): every speed gets tried, but a 200 ms
                          # step rarely jumps from a crawl to top speed (hard starts slip and dig).
                          policy_kwargs=dict(log_std_init=-0.5))
        if cfg.algo == "sac":
            kwargs.update(gamma=cfg.gamma, buffer_size=cfg.buffer_size)
        model = algo("MlpPolicy", envs, **kwargs)
    period = max(1, cfg.checkpoint_every // cfg.n_envs)
    evaluation = same_courses_evaluation(eval_env, eval_seed, n_eval_episodes=cfg.eval_episodes,
                                         eval_freq=max(1, cfg.eval_every // cfg.n_envs),
                                         callback_on_new_best=_atomic_best(out / "best" / "best_model.zip"),
                                         log_path=str(out / "eval"), deterministic=True,
                                         verbose=int(progress))  # --quiet: DIR/eval/evaluations.npz only
    if resume:
        _continue_evaluations(evaluation, out / "eval" / "evaluations.npz", model.num_timesteps)
    callbacks = CallbackList([
        _progress_callback(cfg.timesteps, model.num_timesteps, enabled=progress),
        _atomic_checkpoints(period, ckpt_dir, cfg.keep_checkpoints),
        evaluation,
    ])
    remaining = cfg.timesteps - model.num_timesteps
    if remaining <= 0 and latest == out / "model.zip":  # a finished run: rewriting it would lose its card's time
        for vec in (envs, eval_env):
            vec.close()
        print(f"nothing to train: {out} holds a finished run of {model.num_timesteps} steps (--timesteps "
              f"{cfg.timesteps}); give a larger --timesteps with --resume to train it on")
        return latest
    start = time.perf_counter()
    try:
        write_json(out / "run.json", card)  # now, not at the end: checkpoints and DIR/best need it
        if remaining > 0:
            # The evaluation env is a DummyVecEnv on purpose (in-process, see above); the same
            # environments inside, so SB3's warning about the wrapper types does not apply.
            # EvalCallback prints; through tqdm.write those lines go above the bar, not onto it.
            from tqdm.contrib import DummyTqdmFile

            printed = contextlib.redirect_stdout(DummyTqdmFile(sys.stdout)) if progress else contextlib.nullcontext()
            with warnings.catch_warnings(), printed:
                warnings.filterwarnings("ignore", message="Training and eval env are not of the same type")
                model.learn(total_timesteps=remaining, callback=callbacks,
                            reset_num_timesteps=latest is None, tb_log_name=cfg.algo)
    except (EOFError, ConnectionResetError, BrokenPipeError) as err:
        if not (cfg.vec_env == "subproc" and cfg.n_envs > 1):
            raise
        # A worker that raised (a user's belief source, say) dies printing its error; SB3 then read a bare EOFError.
        raise RuntimeError(f"an environment worker process stopped during training ({type(err).__name__}; its own "
                           f"error, if it printed one, is above); fix that, then {RERUN_ADVICE}") from None
    except KeyboardInterrupt:
        # The weights of the last update, as a periodic checkpoint holds them: an interrupted run
        # loses only the steps collected since that update.
        saved = _save_checkpoint(model, ckpt_dir, cfg.keep_checkpoints)
        print(("\n" if progress else "")  # off the progress bar's line
              + f"interrupted at {model.num_timesteps} steps; saved {saved}. Continue with the same command and "
              "--resume", file=sys.stderr)
        raise
    finally:
        for vec in (envs, eval_env):
            try:
                vec.close()
            except (EOFError, BrokenPipeError, ConnectionResetError):  # its workers died of the same Ctrl-C
                pass
        with contextlib.suppress(OSError):  # EvalCallback makes eval/ at the start; no evaluation ran: none
            (out / "eval").rmdir()  # only if empty
    path = out / "model.zip"
    with interrupts_deferred():  # Ctrl-C between the two: a model.zip beside an older run's card
        with atomic_path(path, suffix=".zip") as tmp:
            model.save(tmp)
        write_json(out / "model.json", {**card, "timesteps": int(model.num_timesteps),  # the steps done (rounded up)
                                        "train_seconds_this_run": round(time.perf_counter() - start, 1)})
    return path
