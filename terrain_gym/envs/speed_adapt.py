"""``TerrainGym/SpeedAdapt-v1``: choose the robot's speed from what it hears."""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import warnings
import weakref
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec

from terrain_gym.arguments import check_bool, check_seed
from terrain_gym.audio.microphones import MICROPHONE_CHOICES, MicrophoneSpec, seeded_microphone
from terrain_gym.audio.noise import (NOISE_CATEGORIES, NoiseAwareSampler, NoiseBank, check_demand_covers, check_snr_db,
                                     mix_at_snr)
from terrain_gym.audio.renderer import AcousticRenderer
from terrain_gym.beliefs import belief_correct, check_belief, class_differences
from terrain_gym.controller import PursuitConfig
from terrain_gym.courses import (COURSE_WIDTH_M, NAMED_COURSES, Course, Segment, check_course_width, course_definition,
                                 make_course)
from terrain_gym.envs.costs import PHYSICS_ONLY_WEIGHTS, STEP_S, CostTable, RewardWeights, StuckDetector
from terrain_gym.envs.measure import StepMeasurement, VibrationSensor, measure_step
from terrain_gym.envs.spectra import BANDS, log_spectrogram, n_frames
from terrain_gym.simulator import SimConfig, TerrainSimulator, check_display, check_drivable
from terrain_gym.terrains import TERRAIN_NAMES

ENV_SIM_CONFIG = SimConfig(slip_sinkage=True, max_acceleration_mps2=3.0)
"""The environment's physics: soft soils bog (slip sinkage), and the speed ramp allows 3 m/s^2,
a hard start the motors can deliver (about 4.5 m/s^2 at their torque limit) but linoleum's
grip (mu about 0.3, about 2.5 m/s^2 on the drive wheels) cannot: it slips."""

ENV_MAX_SPEED_MPS = ENV_SIM_CONFIG.max_speed_mps
"""The environment's top speed by default (the P3-DX's 1.2 m/s): action +1 asks for it."""


def speed_to_action(speed_mps: float, max_speed_mps: float = ENV_MAX_SPEED_MPS) -> np.ndarray:
    """The action, shape ``(1,)`` float32, that asks for ``speed_mps`` in an environment whose top
    speed is ``max_speed_mps`` (``env.unwrapped.max_speed_mps``): the inverse of
    :meth:`SpeedAdaptEnv.action_to_speed`."""
    return np.array([2.0 * speed_mps / max_speed_mps - 1.0], dtype=np.float32)

_SNR_OPTION = '(record\'s --snr, "snr_db" in --env-kwargs)'
_WIDTH_OPTION = '(record\'s --course-width, "course_width_m" in --env-kwargs)'
"""Where the commands take ``snr_db``, for its messages (train-agent has no --snr of its own)."""

OBS_MODES = ("belief", "oracle", "blind", "audio")
REWARD_MODES = ("physics", "belief", "oracle")
SCALARS = ("speed_mps", "command_mps", "vibration_mps2", "slip_mps", "progress")
NOISE_MODES = ("none", "aware", *NOISE_CATEGORIES)
SAMPLE_RATE = 44_100
CLIP_SAMPLES = round(STEP_S * SAMPLE_RATE)  # one step's clip: 8,820 samples
# Finite bounds well beyond what the robot reaches (observations are clipped into them).
OBS_BOUNDS = {"belief": (0.0, 1.0), "audio": (-1.0, 0.0), "progress": (0.0, 1.0), "speed_mps": (-2.0, 2.0),
              "vibration_mps2": (0.0, 50.0), "slip_mps": (0.0, 10.0)}
OFF_COURSE_LIMIT_S = 1.0  # a robot with a wheel off the course for 1 s has left it
RESET_ADVICE = "; call reset() before the next step"
"""How the error of a step that failed halfway (in the belief source) ends: advice to whoever calls
``step()``; what drives the environment itself (evaluate-agent, train-agent's environments) leaves it out."""
RESET_AGAIN_ADVICE = ": fix it, then call reset() again"
"""How the error of a reset whose belief source's ``reset()`` failed ends (after "the episode cannot
start"): advice to whoever calls ``reset()``, left out as :data:`RESET_ADVICE` is."""

BeliefSpec = str | Path | Callable[[np.ndarray], npt.ArrayLike] | None


class SpeedAdaptEnv(gym.Env):
    """Speed adaptation for a Pioneer P3-DX from acoustic terrain beliefs.

    ## Description

    The robot follows a course of terrain patches (asphalt, grass, cobble, ... the nine classes
    of Valada and Burgard 2017) with a pure-pursuit controller. Every step the agent picks a
    target speed; PyBullet runs the physics for one audio clip (200 ms); the wheel-terrain
    contacts are rendered as the sound a microphone on the robot records (with optional ambient
    noise); a belief source (by default the shipped DCNN-ST classifier) turns the clip into a
    probability vector over the nine classes. Rough terrains shake the robot more the faster it
    goes, soft ones (grass, offroad) bog it down when the wheels spin, and linoleum slips under
    hard acceleration, so the best speed depends on the terrain, which the agent only hears.

    ## Action space

    ``Box(-1, 1, (1,), float32)``: the target speed, mapped linearly onto ``[0, max_speed_mps]``
    (``speed = (a + 1) / 2 * max_speed_mps``; 1.2 m/s unless ``sim_config`` says otherwise;
    :func:`speed_to_action` is the inverse). Actions outside the box are clipped; a non-finite action
    raises ``ValueError``. The controller ramps to the target at up to 3 m/s^2.

    ## Observation space

    A flat ``Box`` (float32), so SB3's ``MlpPolicy`` works. ``env.unwrapped.observation_layout``
    gives the slice of every part:

    - ``belief`` (9, in [0, 1]; modes ``belief`` and ``oracle``): the belief source's
      probabilities (``belief``) or the true terrain one-hot (``oracle``); absent in ``blind``
      and ``audio``. Both are uniform at ``reset()``, before the first clip, and ``oracle``'s is uniform while
      the robot is off the course;
    - ``audio`` (mode ``audio`` only, ``n_audio_clips x 7 x 32`` in [-1, 0]): log band energies
      of the last clips, newest last (dB below each clip's peak / 80);
    - ``speed_mps`` (in [-2, 2], or +-2 x ``max_speed_mps`` / 1.2 for a ``sim_config`` faster than
      1.2 m/s): measured forward speed, m/s; ``command_mps`` ([0, ``max_speed_mps``]): last
      target speed, m/s; ``vibration_mps2`` ([0, 50]): RMS vertical acceleration from the IMU
      (44 Hz low-pass) over the step, m/s^2; ``slip_mps`` ([0, 10]): mean absolute wheel slip,
      m/s; ``progress`` ([0, 1]): fraction of the path done. Values are clipped into the bounds.

    ## Rewards

    ``reward = progress + time + vibration + slip + energy + stuck + zone`` (each term in
    ``info["reward_terms"]``; weights in :class:`~terrain_gym.envs.costs.RewardWeights`):
    ``+1`` per metre along the path, ``-0.3`` per second, ``-1`` per (m/s^2 of vibration over
    2 m/s^2) per second, ``-5`` per (m/s of slip) per second, ``-0.01`` per joule of motor work,
    ``-20`` once if the robot gets stuck, and ``-2`` per (m/s over the speed zone's limit) per
    second: the indoor floors (wood, linoleum, carpet) are 0.5 m/s zones, a site rule that the
    IMU cannot sense (wood and linoleum shake the robot as paving does), so keeping it while
    driving paving at full speed needs hearing. ``reward_mode`` chooses where vibration, slip
    and the zone come from: ``physics`` (measured this step; the zone of the true terrain),
    ``belief`` (each terrain's calibrated cost at the commanded speed, weighted by the belief)
    or ``oracle`` (the true terrain's calibrated cost); the calibration is ``terrain-gym
    calibrate``'s cost table. ``info`` reports ``speed_limit_mps`` and ``over_speed_limit``.

    ## Starting state

    The robot rests at the start of the course, settled on its wheels, at 0 m/s. With
    ``course="random"`` every reset lays out a new seeded random course; with a named course
    and ``course_seed=None`` every reset draws new patches (new locations) on the same layout.

    ## Episode end

    Terminated when the robot reaches the end of the path, gets stuck (over 3 s, asked for at
    least 0.1 m/s but slower than half the commanded speed) or leaves the course for 1 s; truncated by the
    ``max_episode_steps`` of the registration (1500 steps, 300 s). A terminated episode
    refuses ``step()`` until ``reset()``.

    ## Arguments

    ``gymnasium.make("TerrainGym/SpeedAdapt-v1", course="random", course_seed=None,
    course_width_m=1.6, obs_mode="belief", reward_mode="physics", belief_source="clean", noise="none",
    snr_db=None, microphone="shotgun", return_audio=False, render_mode=None, n_audio_clips=3,
    weights=None, cost_table=None, sim_config=None, demand=None, bank=None)``

    - ``course``: ``random``, a named course (``all_terrains``, ``campus``, ...), a JSON file,
      or a list of :class:`~terrain_gym.courses.Segment`.
    - ``course_width_m``: the patches' width across the path, 0.8 to 20 m (the generator's
      datasets, and so the shipped classifiers, are 1.6 m wide; off the course a wheel hears and
      feels no terrain, and on narrow courses the controller has little room).
    - ``obs_mode``: ``belief`` | ``oracle`` | ``blind`` | ``audio``.
    - ``reward_mode``: ``physics`` | ``belief`` | ``oracle``.
    - ``belief_source``: ``clean`` / ``noise-aware`` / ``mic-robust`` (the shipped DCNN-ST), a
      checkpoint path, ``oracle`` (the true terrain; no audio is rendered unless needed), or any callable that
      maps a clip (float32, 8820 samples at 44.1 kHz) to nine probabilities (a
      :class:`terrain_gym.beliefs.BeliefSource`; its ``reset()`` is called every episode, it
      gets a copy of each clip, and the observation's belief is uniform until its first answer).
      The environment keeps the object it is given: give each environment of a vector env its
      own instance of a stateful source (one shared object would see every environment's clips).
    - ``noise``: ``none``, ``aware`` (the paper's noise-aware distribution, a new category and
      SNR for every 200 ms clip) or one of the seven categories (then ``snr_db`` is required; the
      SNR is set at the microphone's capsule, so the shotgun, which rejects about 10 dB of the
      diffuse noise, records a higher one); ``demand``: a DEMAND folder whose
      recordings replace the synthetic stand-ins of the categories it holds (read once, when
      the environment is made; white stays synthetic; a ``noise`` category it holds no recording
      of is refused, ``aware`` takes those it holds); ``microphone``: ``shotgun`` | ``phone`` |
      ``random`` (a new placement and chain every episode, drawn from its audio seed; the
      episode's microphone is ``episode_microphone``), or a
      :class:`~terrain_gym.audio.microphones.MicrophoneSpec` of your own (or a dict of all its
      fields); ``bank``: the wheels
      played from a sample bank instead of the procedural model (a bank folder, ``"default"``
      for the shipped one, or a :class:`~terrain_gym.audio.samplebank.SampleBank`; read once,
      when the environment is made; it must hold every terrain the course drives, all nine for
      random courses), as ``generate --bank`` renders a dataset, so that a classifier trained on
      a bank's audio hears the same wheels in closed loop.
    - ``weights``: a :class:`~terrain_gym.envs.costs.RewardWeights`, or a dict of its fields
      that replace the id's defaults (``-v0``: no speed zones); ``cost_table``: the calibrated
      costs of ``reward_mode`` ``belief`` and ``oracle`` (a ``CostTable`` or its path).
    - ``sim_config``: the physics, a :class:`~terrain_gym.simulator.SimConfig` taken as it is
      (build it with ``dataclasses.replace(ENV_SIM_CONFIG, ...)`` to keep the environment's
      slip-sinkage and 3 m/s^2 ramp), or a dict of its fields that replace ``ENV_SIM_CONFIG``'s
      (``pursuit`` a dict of ``PursuitConfig`` fields, or a ``PursuitConfig``).
    - ``return_audio``: put the clip in ``info["audio"]``.
    - ``render_mode``: ``rgb_array`` (PyBullet's software camera, no display) or ``human``
      (PyBullet's GUI).

    ## Version history

    - v0: first release (terrain-gym 0.1.0).
    - v0, terrain-gym 0.2.0: acoustic model 0.2 and the retrained shipped classifiers change the
      audio and the beliefs (so belief-based returns); physics, rewards and spaces are unchanged.
    - v1, terrain-gym 0.3.0: the speed-zone reward term (``zone``). Physics, audio and spaces are
      those of v0, which stays registered with the physics-only reward (``weights=
      PHYSICS_ONLY_WEIGHTS``); returns of v0 and v1 are not comparable.
    - v1, terrain-gym 0.4.0: the shipped classifiers, retrained on 4.9 h of audio, change the
      beliefs (so belief-based returns); physics, audio, rewards and spaces are unchanged.
    - v1, terrain-gym 0.5.0: a third belief source, ``mic-robust``, and ``microphone="random"``;
      the default beliefs, physics, audio, rewards and spaces are unchanged.
    - v1, terrain-gym 0.6.0: the ``noise-aware`` belief source is retrained (longer, 78.9 % instead
      of 75.5 % at 0 dB), which changes its beliefs; everything else is unchanged.
    - v1, terrain-gym 0.7.0: acoustic model 0.3 (the rolling sound is at full level from 0.10 m/s,
      not 0.15 m/s) and the shipped classifiers retrained on it change the audio below 0.15 m/s
      and the beliefs (so belief-based returns); physics, rewards and spaces are unchanged.
    - v1, terrain-gym 0.8.0: the ``noise-aware`` belief source is retrained with one noise
      condition per training window (85.4 % instead of 78.6 % at 0 dB), which changes its
      beliefs; everything else is unchanged.
    - v1, terrain-gym 0.9.0: the ``noise-aware`` belief source is fine-tuned for 50 epochs
      instead of 20 (87.4 % instead of 85.4 % at 0 dB), which changes its beliefs; everything
      else is unchanged.
    - v1, terrain-gym 0.10.0: the nature stand-in is mostly wind below 150 Hz (the paper's least
      damaging category), which changes the audio of ``noise="nature"`` and of the nature draws
      of ``noise="aware"``; the new ``demand`` argument mixes real DEMAND recordings instead.
      Physics, the other noises, the classifiers, rewards and spaces are unchanged.
    - v1, terrain-gym 0.11.0: the ``noise-aware`` belief source is the same recipe fine-tuned
      with 0.10.0's noise stand-ins (90.3 % instead of 89.4 % at 0 dB on 0.10.0's grid), which
      changes its beliefs; everything else is unchanged.
    - v1, terrain-gym 0.12.0: acoustic model 0.4 (paving's rolling texture and linoleum's
      texture wavenumber drawn clear of asphalt's) and the three shipped classifiers retrained
      on it change the audio of paving and linoleum and all beliefs (so belief-based returns);
      physics, rewards and spaces are unchanged.
    - v1, terrain-gym 0.13.0: the ``noise-aware`` belief source is the same recipe fine-tuned for
      80 epochs instead of 50 (92.3 % instead of 91.4 % at 0 dB), which changes its beliefs;
      everything else is unchanged.
    - v1, terrain-gym 0.14.0 to 0.19.0: physics, audio, the shipped classifiers, rewards and
      spaces are unchanged. ``info["belief_correct"]`` counts a tie (the uniform belief) as
      wrong (arg-max credited it to the first class); a terminated episode refuses ``step()``
      until ``reset()``; a course file is read once, when the environment is made; a
      ``MicrophoneSpec`` of your own is taken.
    - v1, terrain-gym 0.20.0: ``sim_config`` takes a dict of ``SimConfig`` fields that replace
      those of the environment's physics (``ENV_SIM_CONFIG``); ``-v0`` builds ``weights=None``
      and a dict of fields on the physics-only weights (a dict gave back v1's speed zones); a
      belief source's class (not an instance), a string ``snr_db`` and a bool
      ``n_audio_clips`` are refused when the environment is made.
    - v1, terrain-gym 0.21.0: ``bank``, sample-bank wheels; the default (procedural) audio,
      beliefs, physics, rewards and spaces are unchanged.
    - v1, terrain-gym 0.22.0 to 0.28.0: physics, the procedural audio, the shipped classifiers
      and rewards are unchanged. Beliefs that numpy would misread (None, a number, complex,
      masked) are refused by what they are, and a stateful belief source given to a second open
      environment is warned about (0.22.0-0.23.0); the sample bank's octave copies are
      anti-aliased (0.24.0: ``bank`` audio above 1x changes); ``course_width_m`` (0.25.0); with
      a ``sim_config`` faster than 1.2 m/s the ``speed_mps`` bounds grow with its top speed
      (0.27.0: they clipped its speeds at 2 m/s; the default spaces are unchanged); a ``demand``
      folder without the ``noise`` category is refused (0.28.0: its stand-in was mixed silently).
    - v1, terrain-gym 0.29.0: ``microphone`` takes a dict of all ``MicrophoneSpec`` fields and
      ``sim_config``'s ``pursuit`` a dict of ``PursuitConfig`` fields (the forms a run card
      stores); nothing else changes.
    - v1, terrain-gym 0.30.0: a copy or pickle keeps the course as it was read (a course file is
      not read again), an iterator ``course`` is read into a tuple (``env.spec`` holds it), and an
      empty iterator is refused; physics, audio, beliefs, rewards and spaces are unchanged.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": int(round(1.0 / STEP_S))}
    observation_space: spaces.Box
    action_space: spaces.Box

    def __init__(
        self,
        course: str | Path | Iterable[Any] = "random",
        course_seed: int | None = None,
        course_width_m: float = COURSE_WIDTH_M,
        obs_mode: str = "belief",
        reward_mode: str = "physics",
        belief_source: BeliefSpec = "clean",
        noise: str = "none",
        snr_db: float | None = None,
        microphone: str | MicrophoneSpec | dict[str, Any] = "shotgun",
        return_audio: bool = False,
        render_mode: str | None = None,
        n_audio_clips: int = 3,
        weights: RewardWeights | dict[str, Any] | None = None,
        cost_table: CostTable | str | Path | None = None,
        sim_config: SimConfig | dict[str, Any] | None = None,
        demand: str | Path | None = None,
        bank: Any = None,
    ) -> None:
        if isinstance(course, Iterator):  # read once, here: copies, pickles and env.spec hold its segments
            course = tuple(course)
            if not course:
                raise ValueError("course is an empty iterator: an iterator's segments can be read once, by one "
                                 "environment (gym.make_vec makes each of its environments from the same "
                                 "arguments); give a list of segments")
        self._init_args = dict(
            course=course, course_seed=course_seed, course_width_m=course_width_m, obs_mode=obs_mode, reward_mode=reward_mode,
            belief_source=belief_source, noise=noise, snr_db=snr_db, microphone=microphone,
            return_audio=return_audio, render_mode=render_mode, n_audio_clips=n_audio_clips,
            weights=weights, cost_table=cost_table, sim_config=sim_config, demand=demand, bank=bank,
        )
        _check_choice("obs_mode", obs_mode, OBS_MODES)
        _check_choice("reward_mode", reward_mode, REWARD_MODES)
        _check_choice("noise", noise, NOISE_MODES)
        microphone = _microphone(microphone)  # a user's own microphone is a spec (or a dict of its fields)
        if render_mode is not None:
            _check_choice("render_mode", render_mode, tuple(self.metadata["render_modes"]))
        if render_mode == "human":
            check_display()  # now, not as a hang in the first reset()
        if noise not in ("none", "aware") and snr_db is None:
            raise ValueError(f"noise={noise!r} needs a finite snr_db in dB {_SNR_OPTION}, e.g. snr_db=10")
        if demand is not None and noise == "none":
            raise ValueError("demand= gives the ambient noise: set noise to a category or 'aware', or drop demand")
        if snr_db is not None and noise in ("none", "aware"):  # it would be ignored silently
            raise ValueError(f"snr_db= {_SNR_OPTION} sets the SNR of one noise category; noise={noise!r} takes "
                             "none ('aware' draws its own SNR for every clip): drop snr_db or name a category")
        if course_seed is not None:
            check_seed(course_seed, "course_seed")
        check_bool(return_audio, "return_audio", numpy=True)
        if cost_table is not None and not isinstance(cost_table, (CostTable, str, Path)):
            raise ValueError(f"cost_table must be a CostTable or the path of one, got {type(cost_table).__name__}")
        if (isinstance(course, str) and course != "random" and course not in NAMED_COURSES
                and not course.endswith(".json") and not Path(course).is_file()):
            raise ValueError(f"unknown course {course!r}; choose 'random', one of: {', '.join(NAMED_COURSES)}, "
                             "or the path of a JSON course file")
        self.course_spec = course
        self.course_width_m = check_course_width(course_width_m, f"course_width_m {_WIDTH_OPTION}")
        # Resolved once: a course file is read here (a later edit, or a change of working folder,
        # does not change the environment); an iterator was read into a tuple above.
        self._course_definition: tuple[str, tuple[Segment, ...]] | None = (
            None if isinstance(course, str) and course == "random" else course_definition(course))
        if self._course_definition is not None:  # its layout (overlaps, length) now, not at the first reset
            name, segments = self._course_definition
            try:
                check_drivable(Course(segments, np.random.default_rng(0), name=name, width_m=self.course_width_m))
            except ValueError as err:
                is_file = isinstance(course, Path) or (isinstance(course, str) and course not in NAMED_COURSES)
                where = f"course file {str(course)!r}" if is_file else "course"
                raise ValueError(f"{where}: {err}") from None
        self.course_seed = course_seed
        self.bank = _environment_bank(bank, self._course_definition)
        self.obs_mode = obs_mode
        self.reward_mode = reward_mode
        self.noise = noise
        self.snr_db = None if snr_db is None else check_snr_db(snr_db, f"snr_db {_SNR_OPTION}")
        self.microphone = microphone
        self.episode_microphone: MicrophoneSpec | None = None  # the drawn one with "random"; set by reset()
        self.return_audio = bool(return_audio)
        self.render_mode = render_mode
        if isinstance(n_audio_clips, (bool, np.bool_)) or not (isinstance(n_audio_clips, (int, np.integer))
                                                               and 1 <= n_audio_clips <= 50):
            raise ValueError(f"n_audio_clips must be a whole number of clips in [1, 50], got {n_audio_clips!r}")
        self.n_audio_clips = int(n_audio_clips)
        self.weights = _reward_weights(weights)
        self._speed_limits = self.weights.speed_limit_per_class()
        self.sim_config = _sim_config(sim_config)
        self._cost_table = cost_table
        if reward_mode != "physics":
            self.cost_table  # load now: a bad table fails at construction, not at the first step
        elif cost_table is not None:  # it was accepted and never read, a missing file too
            warnings.warn(f"cost_table={cost_table!r} is not used: reward_mode='physics' charges the measured "
                          "costs; the table gives the expected ones of reward_mode 'belief' and 'oracle'",
                          stacklevel=2)
        _single_torch_thread_if_forked()
        self.belief_source = make_belief_source(belief_source)
        _note_shared_source(self)
        self._oracle_beliefs = isinstance(belief_source, str) and belief_source == "oracle"
        self.needs_audio = (not self._oracle_beliefs) or obs_mode == "audio" or self.return_audio
        self.max_speed_mps = self.sim_config.max_speed_mps
        self._steps_per_clip = int(round(STEP_S * self.sim_config.physics_hz))
        self._clip_samples = CLIP_SAMPLES
        self.observation_layout = observation_layout(self.obs_mode, self.n_audio_clips)
        size = max(s.stop for s in self.observation_layout.values())
        low = np.zeros(size, dtype=np.float32)
        high = np.zeros(size, dtype=np.float32)
        for name, sl in self.observation_layout.items():
            low[sl], high[sl] = OBS_BOUNDS.get(name, (0.0, self.max_speed_mps))
        if self.max_speed_mps > ENV_MAX_SPEED_MPS:  # a faster sim_config: its speeds would be clipped at 2 m/s
            bound = OBS_BOUNDS["speed_mps"][1] * self.max_speed_mps / ENV_MAX_SPEED_MPS
            sl = self.observation_layout["speed_mps"]
            low[sl], high[sl] = -bound, bound
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self._sim: TerrainSimulator | None = None
        self._failed_step: str | None = None  # what broke a step or reset halfway; a good reset() clears it
        self._ended = ""  # why the episode terminated ("finished", "stuck", "off course"); reset() clears it
        self._course: Course | None = None
        self._course_key: tuple[Any, ...] | None = None  # what the course was made from (reset() remakes it when that changes)
        # One bank per environment, from a fixed seed: episodes differ by the segments drawn. A
        # DEMAND folder is read now, so that a bad one fails here; stand-ins are synthesised lazily.
        self._noise_bank: NoiseBank | None = (None if noise == "none"
                                              else NoiseBank.create(np.random.default_rng(0x5EED), 10.0, demand,
                                                                    cache=True))  # DEMAND read once per process
        if demand is not None and noise in NOISE_CATEGORIES and self._noise_bank is not None:
            # One category the folder lacks is refused, as audio and generate do, not mixed as the stand-in
            # silently; "aware" takes the categories it holds, as generate --noise aware does.
            check_demand_covers(demand, noise, option="demand=", bank=self._noise_bank)

    def action_to_speed(self, action: np.ndarray) -> float:
        """Target speed (m/s) of an action, one number in [-1, 1] (of any shape holding one);
        raises ``ValueError`` for non-finite input."""
        try:
            raw = np.asarray(action)
        except (RuntimeError, TypeError) as err:  # torch: "Can't call numpy() on Tensor that requires grad", a CUDA tensor
            raise ValueError(f"the action cannot be read as numbers ({err}); pass action.detach().cpu().numpy() "
                             "for a torch tensor") from None
        if raw.dtype.kind not in "iuf":  # None, strings, objects (NaN as float), bools (True: full speed)
            raise ValueError(f"the action must be numbers (an array of shape (1,), the target speed in "
                             f"[-1, 1]), got {type(action).__name__} {action!r}")
        a = raw.astype(np.float64).reshape(-1)
        if a.shape != (1,):
            raise ValueError(f"the action must hold one number (the target speed in [-1, 1]), got shape {a.shape}")
        if not np.isfinite(a[0]):
            raise ValueError(f"the action must be finite, got {a[0]}; the policy produced NaN or inf")
        return float((np.clip(a[0], -1.0, 1.0) + 1.0) * 0.5 * self.max_speed_mps)

    # -- episode ----------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        if options:  # a silently ignored option would leave the user believing it took effect
            raise ValueError(f"SpeedAdaptEnv.reset takes no options, got {sorted(options)}; set the course, "
                             "its seed, the noise and the microphone when making the environment, e.g. "
                             "gym.make('TerrainGym/SpeedAdapt-v1', course_seed=5)")
        super().reset(seed=seed)
        self._failed_step = None
        self._ended = ""
        rng = self.np_random
        course_seed = self.course_seed if self.course_seed is not None else int(rng.integers(2**31))
        audio_seed = int(rng.integers(2**31))
        self._episode_rng = np.random.default_rng(int(rng.integers(2**31)))
        if self._course is None or self._course_key != (course_seed,) or self._sim is None:
            self._close_sim()
            if self._course_definition is None:
                self._course = make_course("random", seed=course_seed, width_m=self.course_width_m)
            else:
                name, segments = self._course_definition
                self._course = make_course(segments, seed=course_seed, name=name,
                                           width_m=self.course_width_m)
            self._course_key = (course_seed,)
            self._sim = TerrainSimulator(self._course, self.sim_config, gui=self.render_mode == "human",
                                         camera=self.render_mode == "rgb_array")
        else:
            self._sim.reset()
        self.episode_microphone = (self.microphone if isinstance(self.microphone, MicrophoneSpec)
                                   else seeded_microphone(self.microphone, audio_seed))
        self._renderer = (AcousticRenderer(self._course, self.episode_microphone, seed=audio_seed,
                                           physics_hz=self.sim_config.physics_hz, bank=self.bank)
                          if self.needs_audio else None)
        if self.belief_source is not None and hasattr(self.belief_source, "reset"):
            try:
                self.belief_source.reset()
            except Exception as err:  # the episode would start on the source's stale state
                self._failed_step = f"the last reset() failed halfway (the belief source's reset(): {type(err).__name__})"
                raise RuntimeError(f"belief_source {_source_name(self.belief_source)}: its reset() raised {type(err).__name__}: "
                                   f"{err}; the episode cannot start{RESET_AGAIN_ADVICE}") from err
        self._vibration = VibrationSensor(self.sim_config.physics_hz)
        self._command = 0.0
        self._progress_m = self._sim.progress_m()
        self._stuck = StuckDetector()
        self._off_s = 0.0
        self._belief = np.full(len(TERRAIN_NAMES), 1.0 / len(TERRAIN_NAMES))
        self._spectra = np.zeros((self.n_audio_clips, n_frames(self._clip_samples), BANDS), dtype=np.float32) - 1.0
        self._last = StepMeasurement(0.0, 0.0, 0.0, 0.0, -1, (-1, -1), 0.0)
        self._elapsed_steps = 0
        info = {"course": self._course.name, "course_seed": course_seed, "path_length_m": self._course.path_length_m,
                "progress_m": self._progress_m}  # where the robot starts along the path (step infos go on from it)
        return self._observation(), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._sim is None:
            raise RuntimeError("call reset() before step()")
        if self._failed_step:
            raise RuntimeError(f"{self._failed_step}, so this episode cannot go on; "
                               "call reset() before step()")
        if self._ended:  # stepping on would repeat the stuck penalty or drive past the course's end
            raise RuntimeError(f"the episode has ended ({self._ended}: terminated=True); call reset() before step()")
        speed = self.action_to_speed(action)
        sim = self._sim
        sim.set_target_speed(speed)
        sim.step(self._steps_per_clip)
        trace = sim.drain_trace()
        m = measure_step(trace, self._vibration, self.sim_config.dt_s)
        clip, noise_info = self._render_clip(trace) if self.needs_audio else (None, {})
        truth = m.terrain
        if self._oracle_beliefs:
            if truth >= 0:
                self._belief = np.eye(len(TERRAIN_NAMES))[truth]
        else:
            try:  # past the physics: a failure here leaves the episode half-stepped
                # A copy: a source that normalises its input in place must not change info["audio"].
                belief = self.belief_source(None if clip is None else clip.copy())
            except Exception as err:
                self._failed_step = f"the last step failed halfway (the belief source: {type(err).__name__})"
                raise RuntimeError(f"belief_source {_source_name(self.belief_source)} raised {type(err).__name__}: {err}"
                                   f"{RESET_ADVICE}") from err
            try:
                self._belief = check_belief(belief)
            except ValueError as err:
                self._failed_step = "the last step failed halfway (the belief source: a bad belief)"
                raise ValueError(f"belief_source {_source_name(self.belief_source)} returned a bad belief: {err}"
                                 f"{RESET_ADVICE}") from None
        if clip is not None and self.obs_mode == "audio":
            self._spectra = np.concatenate([self._spectra[1:], log_spectrogram(clip)[None]])
        self._command = speed
        self._last = m
        self._elapsed_steps += 1

        progress_m = sim.progress_m()
        gained = progress_m - self._progress_m
        self._progress_m = progress_m
        self._off_s = self._off_s + STEP_S if m.off_course > 0.5 else 0.0
        stuck = self._stuck.update(m.speed_mps, speed)
        off_course = self._off_s >= OFF_COURSE_LIMIT_S - 1e-9
        finished = sim.finished
        limit = float(self._speed_limits[truth]) if truth >= 0 else math.inf  # the zone under the robot
        terms = self._reward_terms(m, gained, speed, truth, stuck, limit)
        reward = float(sum(terms.values()))
        terminated = bool(finished or stuck or off_course)
        if terminated:
            self._ended = "finished" if finished else "stuck" if stuck else "off course"
        pos = sim.base_pose()[0]
        info: dict[str, Any] = {
            "reward_terms": terms,
            "terrain": TERRAIN_NAMES[truth] if truth >= 0 else "off_course",
            "terrain_index": truth,
            "terrain_per_wheel": tuple(TERRAIN_NAMES[t] if t >= 0 else "off_course" for t in m.terrain_per_wheel),
            "belief": self._belief.copy(),
            "belief_correct": bool(belief_correct(self._belief, truth)),
            "speed_mps": m.speed_mps,
            "command_mps": speed,
            "vibration_mps2": m.vibration_mps2,
            "vibration_over_limit": m.vibration_mps2 > self.weights.vibration_limit_mps2,
            "slip_mps": m.slip_mps,
            "speed_limit_mps": limit,
            "over_speed_limit": m.speed_mps > limit,
            "energy_j": m.energy_j,
            "rut_depth_m": max(sim.rut_depth_m),
            "contact": {"normal_force_n": trace.normal_force_n.mean(axis=0).tolist(),
                        "in_contact": trace.in_contact.mean(axis=0).tolist()},
            "position_m": (float(pos[0]), float(pos[1])),
            "progress_m": progress_m,
            "time_s": round(sim.time_s, 6),  # the sum of 1/240 s physics steps drifted (30.199999999998607)
            "finished": bool(finished),
            "stuck": bool(stuck),
            "off_course": bool(off_course),
            **noise_info,
        }
        if self.return_audio:
            info["audio"] = clip
        return self._observation(), reward, terminated, False, info

    def _render_clip(self, trace) -> tuple[np.ndarray, dict[str, Any]]:
        renderer = self._renderer
        assert renderer is not None  # only an environment that needs audio renders clips; reset() built it
        capsule = renderer.render_capsule(trace)
        n = self._clip_samples
        if capsule.size != n:  # the renderer emits whole control hops; pad or cut to one clip
            capsule = np.pad(capsule, (n - capsule.size, 0))[-n:] if capsule.size < n else capsule[-n:]
        ambient, info = None, {"noise": "none", "snr_db": math.inf}
        if self.noise != "none":
            rng = self._episode_rng
            if self.noise == "aware":
                draw = NoiseAwareSampler().sample(rng)
                category, snr = draw.category, draw.snr_db
            else:
                assert self.snr_db is not None  # __init__ refuses a category without snr_db
                category, snr = self.noise, self.snr_db
            assert self._noise_bank is not None  # __init__ makes one for any noise
            segment = self._noise_bank.segment(category, n, rng)
            if float(np.sqrt(np.mean(capsule.astype(np.float64) ** 2))) >= 1e-6:  # SNR of a silent robot is undefined
                _, ambient = mix_at_snr(capsule, segment, snr)
            info = {"noise": category, "snr_db": float(snr)}
        return renderer.microphone(capsule, ambient).astype(np.float32), info

    def _reward_terms(self, m: StepMeasurement, gained_m: float, speed: float, truth: int,
                      stuck: bool, limit_mps: float) -> dict[str, float]:
        w = self.weights
        if self.reward_mode == "physics":
            vibration, slip = m.vibration_mps2, m.slip_mps
        else:
            vib_k, slip_k = self.cost_table.expected(speed)
            if self.reward_mode == "belief":
                weights = self._belief
            else:
                weights = np.eye(len(TERRAIN_NAMES))[truth] if truth >= 0 else self._belief
            # Each terrain's cost is its own excess over the limit; the belief weights the costs.
            excess = float(weights @ np.maximum(0.0, vib_k - w.vibration_limit_mps2))
            over = float(weights @ np.maximum(0.0, speed - self._speed_limits))
            return self._terms(gained_m, excess, float(weights @ slip_k), m.energy_j, stuck, over)
        over = max(0.0, m.speed_mps - limit_mps)  # 0 where there is no zone (limit inf)
        return self._terms(gained_m, max(0.0, vibration - w.vibration_limit_mps2), slip, m.energy_j, stuck, over)

    def _terms(self, gained_m: float, vib_excess: float, slip: float, energy_j: float,
               stuck: bool, over_limit_mps: float) -> dict[str, float]:
        w = self.weights
        return {
            "progress": w.progress * gained_m,
            "time": -w.time * STEP_S,
            "vibration": -w.vibration * vib_excess * STEP_S,
            "slip": -w.slip * slip * STEP_S,
            "energy": -w.energy * energy_j,
            "stuck": -w.stuck if stuck else 0.0,
            "zone": -w.zone * over_limit_mps * STEP_S,
        }

    def _observation(self) -> np.ndarray:
        obs = np.zeros(self.observation_space.shape, dtype=np.float32)
        lay = self.observation_layout
        if "belief" in lay:
            if self.obs_mode == "oracle":
                t = self._last.terrain
                obs[lay["belief"]] = np.eye(len(TERRAIN_NAMES))[t] if t >= 0 else 1.0 / len(TERRAIN_NAMES)
            else:
                obs[lay["belief"]] = self._belief
        if "audio" in lay:
            obs[lay["audio"]] = self._spectra.ravel()
        m = self._last
        assert self._course is not None  # reset() made it
        length = self._course.path_length_m
        values = {"speed_mps": m.speed_mps, "command_mps": self._command, "vibration_mps2": m.vibration_mps2,
                  "slip_mps": m.slip_mps, "progress": min(1.0, max(0.0, self._progress_m / length))}
        for name in SCALARS:
            obs[lay[name]] = values[name]
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    # -- rendering and life cycle -----------------------------------------------------------------
    def render(self) -> np.ndarray | None:  # type: ignore[override]  # gymnasium's RenderFrame is an unbound TypeVar
        if self.render_mode != "rgb_array" or self._sim is None:
            return None
        return self._sim.camera_image()

    def _close_sim(self) -> None:
        if self._sim is not None:
            self._sim.close()
            self._sim = None

    def close(self) -> None:
        self._close_sim()
        users = _SOURCE_USERS.get(id(self.belief_source))
        if users is not None:
            users.discard(self)
            if not users:  # no open environment holds the source: its id may be another object's later
                del _SOURCE_USERS[id(self.belief_source)]
        super().close()

    def __getstate__(self) -> dict[str, Any]:
        # A PyBullet world does not pickle: a pickled environment is a new one with the same
        # arguments (and needs a reset), which is what vector environments and SB3 expect.
        return {"init_args": self._init_args, "spec": self.spec, "course_definition": self._course_definition}

    def __setstate__(self, state: dict[str, Any]) -> None:
        args, definition = dict(state["init_args"]), state.get("course_definition")  # older pickles have none
        if definition is not None:  # the course as it was read: a course file, edited or gone since, is not read again
            args["course"] = definition[1]
        type(self).__init__(self, **args)
        if definition is not None:
            self._course_definition = definition  # with its name (a file's stem, not "custom")
            self._init_args["course"] = self.course_spec = state["init_args"]["course"]
        self.spec = state.get("spec")  # gym.make's registration (older pickles have none)

    _spec: EnvSpec | None = None

    @property
    def spec(self) -> EnvSpec | None:
        """The registration ``gym.make`` made the environment from (``None`` for ``SpeedAdaptEnv(...)``)."""
        return self._spec

    @spec.setter
    def spec(self, spec: EnvSpec | None) -> None:
        if spec is not None and isinstance(spec.kwargs.get("course"), Iterator) and "_init_args" in self.__dict__:
            # gym.make's kwargs hold the iterator this environment spent: every wrapper's env.spec
            # deep-copies the spec (a generator does not copy: None and a warning) and gym.make(env.spec)
            # would lay no segments. The segments it gave stand in for it.
            spec = dataclasses.replace(spec, kwargs={**spec.kwargs, "course": self._init_args["course"]})
        self._spec = spec

    @property
    def cost_table(self) -> CostTable:
        """The calibration the ``belief`` and ``oracle`` reward modes read (loaded on first use)."""
        if not isinstance(self._cost_table, CostTable):
            self._cost_table = CostTable.load(self._cost_table)
        return self._cost_table

    @property
    def course(self) -> Course | None:
        """The current episode's course (``None`` before the first reset)."""
        return self._course


def observation_layout(obs_mode: str, n_audio_clips: int = 3) -> dict[str, slice]:
    """Where each part of a ``obs_mode`` observation lies in the flat vector (the environment's
    ``observation_layout``); its size is the largest ``stop``."""
    layout, at = {}, 0
    if obs_mode in ("belief", "oracle"):
        layout["belief"] = slice(0, len(TERRAIN_NAMES))
        at = len(TERRAIN_NAMES)
    if obs_mode == "audio":
        n = n_audio_clips * n_frames(CLIP_SAMPLES) * BANDS
        layout["audio"] = slice(0, n)
        at = n
    for name in SCALARS:
        layout[name] = slice(at, at + 1)
        at += 1
    return layout


def speed_adapt_v0(**kwargs: Any) -> SpeedAdaptEnv:
    """``TerrainGym/SpeedAdapt-v0``: the environment with the physics-only reward (no speed zones)."""
    # None and a dict of fields build on the physics-only weights (a dict gave v1's zones back).
    kwargs["weights"] = _reward_weights(kwargs.get("weights"), base=PHYSICS_ONLY_WEIGHTS)
    return SpeedAdaptEnv(**kwargs)


def _check_choice(name: str, value: object, allowed: Sequence[str]) -> None:
    if value not in allowed:
        raise ValueError(f"unknown {name} {value!r}; choose one of: {', '.join(allowed)}")


_IMPORTED_IN_PID = os.getpid()  # a forked process inherits it: then it differs from os.getpid()


def _single_torch_thread_if_forked() -> None:
    """In a forked process (AsyncVectorEnv's default on Linux), run torch on one thread: an
    OpenMP pool the parent started did not survive the fork, and a torch belief source's first
    parallel operation would wait on it for ever. Torch is touched only if already imported."""
    torch = sys.modules.get("torch")
    if torch is not None and os.getpid() != _IMPORTED_IN_PID:
        torch.set_num_threads(1)


_SOURCE_USERS: dict[int, weakref.WeakSet] = {}
"""The open environments of each stateful belief source object (by id; they keep it alive)."""


def _note_shared_source(env: SpeedAdaptEnv) -> None:
    """Warn when a stateful belief source (one with ``reset``) is given to a second open
    environment: each one's reset() would clear the other's state and each would hear the
    other's clips (``make_vec(..., belief_source=obj)`` or one object in every env function)."""
    source = env.belief_source
    if source is None or not callable(getattr(source, "reset", None)):
        return  # the oracle, or a plain function: nothing to share
    users = _SOURCE_USERS.setdefault(id(source), weakref.WeakSet())
    if len(users):
        warnings.warn(f"one belief source object ({type(source).__name__}) now serves {len(users) + 1} open "
                      "environments: each reset() clears the others' state and each hears the others' clips; give "
                      "each environment its own (e.g. belief_source=MyBeliefs() inside each env function)",
                      stacklevel=3)
    users.add(env)


def make_belief_source(spec: BeliefSpec):
    """The belief source ``spec`` names (None for ``oracle``), checked as the environment checks
    it: a shipped name or checkpoint path is loaded; a callable's ``classes`` and ``reset``."""
    if isinstance(spec, str) and spec == "oracle":  # (an array's == would be elementwise)
        return None
    if spec is None or not (callable(spec) or isinstance(spec, (str, os.PathLike))):
        shown = "a numpy array (a belief, not a source of beliefs)" if isinstance(spec, np.ndarray) else repr(spec)
        raise ValueError(f"belief_source is {shown}; use 'clean', 'noise-aware', 'mic-robust', 'oracle', "
                         "a checkpoint path or a callable")
    if isinstance(spec, type):  # the class: its reset() would fail at the first episode, missing self
        raise ValueError(f"belief_source is the class {spec.__name__}; pass an instance of it, "
                         f"belief_source={spec.__name__}()")
    if callable(spec) and not isinstance(spec, (str, Path)):
        if hasattr(spec, "reset") and not callable(spec.reset):
            raise ValueError(f"the belief source's reset is {spec.reset!r}, not a method; the environment calls "
                             "reset() at every episode start: make it a method, or remove the attribute")
        classes = getattr(spec, "classes", TERRAIN_NAMES)
        if isinstance(classes, str):  # tuple("cobble") would be read as six one-letter classes
            raise ValueError(f"the belief source's classes is the string {classes!r}; give the tuple of class "
                             f"names, terrain_gym.terrains.TERRAIN_NAMES {TERRAIN_NAMES}")
        try:
            named = tuple(classes)
        except TypeError:  # None, a number: "'NoneType' object is not iterable" named neither
            raise ValueError(f"the belief source's classes is {classes!r}, not a sequence of class names; give "
                             f"terrain_gym.terrains.TERRAIN_NAMES {TERRAIN_NAMES}, or leave the attribute out") from None
        if named != TERRAIN_NAMES:
            raise ValueError(f"the belief source is for classes {named}, but the environment uses {TERRAIN_NAMES}"
                             f"{_classes_hint(named)}")
        return _check_clip_length(spec, spec)
    from classifiers.belief_source import load_belief_source  # lazy: terrain_gym does not need classifiers

    return _check_clip_length(load_belief_source(spec), spec)


def _classes_hint(named: tuple[object, ...]) -> str:
    """What to do about a belief source whose ``classes`` are not the environment's: '' or a hint."""
    if not all(isinstance(name, str) for name in named):  # a list's, an array's: unhashable, no names to match
        return "; give the class names as strings, one for each of the environment's nine terrains, in its order"
    missing, unknown = class_differences(named, TERRAIN_NAMES)  # type: ignore[arg-type]  # strings, checked above
    if not missing and not unknown and len(named) == len(TERRAIN_NAMES):
        return ("; the same names in another order: return the probabilities in the environment's order, "
                "p[[yours.index(name) for name in TERRAIN_NAMES]], and set classes = "
                "terrain_gym.terrains.TERRAIN_NAMES")
    parts = ([f"missing {', '.join(map(repr, missing))}"] if missing else []) + \
            ([f"unknown {', '.join(map(repr, unknown))}"] if unknown else [])
    return (f" ({'; '.join(parts)}); a belief source gives one probability for each of the environment's nine "
            "terrains, in its order: map your model's classes onto them") if parts else ""


def _source_name(source: object) -> str:
    """``repr(source)`` for an error message, on one line: a torch module's repr is its whole architecture."""
    shown = repr(source)
    if "\n" in shown or len(shown) > 120:
        return f"<{type(source).__module__}.{type(source).__qualname__} object>"
    return shown


def _check_clip_length(source: Any, spec: object) -> Any:
    """``source``, unless it declares a ``clip_samples`` other than the environment's 200 ms clip
    (a classifier of 300 ms clips failed at the first step)."""
    theirs, ours = getattr(source, "clip_samples", None), CLIP_SAMPLES
    if isinstance(theirs, (int, np.integer)) and theirs != ours:
        raise ValueError(f"belief_source {spec!r} classifies {1000 * theirs / SAMPLE_RATE:g} ms clips ({theirs} "
                         f"samples), but the environment gives it one {1000 * STEP_S:g} ms clip ({ours} samples at "
                         f"{SAMPLE_RATE} Hz) per step; use a classifier trained on --clip-ms {1000 * STEP_S:g} data")
    return source


def _reward_weights(weights: object, base: RewardWeights | None = None) -> RewardWeights:
    """``RewardWeights`` from None (``base``: the id's defaults, ``RewardWeights()`` unless
    given), an instance, or a dict of its fields (what ``--env-kwargs`` JSON gives) that
    replace those of ``base``."""
    base = base or RewardWeights()
    if weights is None:
        return base
    if isinstance(weights, RewardWeights):
        return weights
    if isinstance(weights, dict):
        fields = _fields_of(RewardWeights, weights, "weights")  # RewardWeights reads JSON's lists and objects
        return dataclasses.replace(base, **fields)
    raise ValueError(f"weights must be a RewardWeights or a dict of its fields, got {type(weights).__name__}")


def _sim_config(config: object) -> SimConfig:
    """The physics: the environment's own (``ENV_SIM_CONFIG``) for None, a dict of ``SimConfig``
    fields that replace its values, or a whole ``SimConfig`` taken as it is."""
    if config is None:
        return ENV_SIM_CONFIG
    if isinstance(config, SimConfig):
        return config
    if isinstance(config, dict):
        fields = _fields_of(SimConfig, config, "sim_config")
        if isinstance(fields.get("pursuit"), dict):  # JSON's form of the nested PursuitConfig: its fields replaced
            fields["pursuit"] = dataclasses.replace(ENV_SIM_CONFIG.pursuit, **_fields_of(
                PursuitConfig, fields["pursuit"], "sim_config pursuit"))
        return dataclasses.replace(ENV_SIM_CONFIG, **fields)
    raise ValueError(f"sim_config must be a terrain_gym.simulator.SimConfig or a dict of its fields, "
                     f"got {type(config).__name__}")


def _microphone(microphone: object) -> str | MicrophoneSpec:
    """The microphone: a name (``shotgun``, ``phone``, ``random``), a ``MicrophoneSpec`` taken as it
    is, or a dict of all its fields (what ``--env-kwargs`` JSON and a run card give) made into one."""
    if isinstance(microphone, MicrophoneSpec):
        return microphone
    if isinstance(microphone, dict):
        fields = _fields_of(MicrophoneSpec, microphone, "microphone")
        missing = [f.name for f in dataclasses.fields(MicrophoneSpec)
                   if f.name not in fields and f.default is dataclasses.MISSING]
        if missing:
            raise ValueError(f"microphone: a MicrophoneSpec needs the field{'s' * (len(missing) > 1)} "
                             f"{', '.join(map(repr, missing))} too; give all of its fields, or a name: "
                             f"{', '.join(MICROPHONE_CHOICES)}")
        return MicrophoneSpec(**fields)
    _check_choice("microphone", microphone, MICROPHONE_CHOICES)
    return microphone  # type: ignore[return-value]  # one of the names, checked


def _fields_of(cls: type, given: dict[str, Any], name: str) -> dict[str, Any]:
    """``given`` as fields of the dataclass ``cls``; an unknown name is refused with the list."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(given) - names)
    if unknown:
        raise ValueError(f"{name}: {cls.__name__} has no field {', '.join(map(repr, unknown))}; "
                         f"it has: {', '.join(sorted(names))}")
    return dict(given)


def _environment_bank(bank: Any, course: tuple[str, tuple[Segment, ...]] | None) -> Any:
    """The environment's ``bank=`` loaded (None: the procedural wheels), checked to hold every
    terrain of ``course`` (all nine for random courses, ``course`` None) now, not at a reset."""
    from terrain_gym.audio.bankgen import bank_option, load_bank
    from terrain_gym.audio.samplebank import SampleBank

    bank = bank_option(bank, "bank")  # "none": the procedural wheels; "" refused
    if bank is None:
        return None
    if isinstance(bank, (str, Path)):
        bank = load_bank(str(bank))  # ValueError naming the folder or file; "default": the shipped bank
    elif not isinstance(bank, SampleBank):
        raise ValueError(f"bank must be a sample-bank folder, 'default' (the shipped bank), 'none' or a SampleBank, "
                         f"got {type(bank).__name__}")
    if course is None:
        bank.check_covers(TERRAIN_NAMES, "random courses drive")
    else:
        bank.check_covers((seg.terrain for seg in course[1]), "the course drives")
    return bank
