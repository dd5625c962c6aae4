"""The trace-to-sound pipeline shared by the environment and the dataset generator.

``trace -> control points -> per-wheel voices (procedural or sample bank) + motors -> the
microphone capsule (distance gains and delays) -> [ambient noise] -> microphone chain``.

:class:`AcousticRenderer` is stateful and chunk-exact: rendering a trace in one piece or in
consecutive chunks gives the same samples. The output lags the trace by less than one control
hop (0.48 ms): samples are emitted up to the last control point the trace has reached.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from terrain_gym.arguments import check_seed
from terrain_gym.audio import SAMPLE_RATE, SOURCES, WHEEL_SOURCES
from terrain_gym.audio.acoustics import RobotAcoustics
from terrain_gym.audio.controls import ControlBlock, ControlStream, hold, upsample
from terrain_gym.audio.microphones import MicrophoneChain, MicrophoneSpec, seeded_microphone
from terrain_gym.audio.procedural import CourseAcoustics, MotorVoice, WheelVoice
from terrain_gym.courses import Course
from terrain_gym.terrains import terrain_index
from terrain_gym.trace import N_WHEELS, ContactTrace


class _Voice(Protocol):
    def render(self, block: ControlBlock) -> np.ndarray: ...

    def reset(self) -> None: ...


class _BankVoice:
    """Adapts a sample-bank granular player to control blocks."""

    def __init__(self, bank: object, wheel: int, seed: int) -> None:
        from terrain_gym.audio.samplebank import GranularPlayer

        self.wheel = wheel
        self.player = GranularPlayer(bank, seed=seed * 2 + wheel)  # type: ignore[arg-type]

    def reset(self) -> None:
        self.player.reset()

    def render(self, block: ControlBlock) -> np.ndarray:
        w = self.wheel
        return self.player.render(
            block.first_sample,
            upsample(np.abs(block.speed_mps[:, w])),
            upsample(np.maximum(block.force_n[:, w], 0.0)),
            hold(block.terrain_index[:, w]),
        )


class _Delay:
    """An integer-sample delay line that carries its tail across calls."""

    def __init__(self, samples: int) -> None:
        self.samples = samples
        self.tail = np.zeros(samples, dtype=np.float32)

    def run(self, x: np.ndarray) -> np.ndarray:
        if self.samples == 0:
            return x
        joined = np.concatenate([self.tail, x])
        self.tail = joined[len(joined) - self.samples :]
        return joined[: len(x)]

    def add_to(self, out: np.ndarray, gain: float, x: np.ndarray) -> None:
        """``out += gain * self.run(x)`` (the same float32 values), without joining the tail and
        ``x`` into a new array first; ``x`` (the caller's, used once) is scaled in place."""
        s = self.samples
        # A chunk shorter than the delay: all of it comes out later. A gain that promotes x (a
        # numpy float64 from a spec of numpy numbers, with float32 x): gain * x is float64 and
        # is rounded once, where it is added; scaling x in place would round it twice.
        if len(x) <= s or np.result_type(x, gain) != x.dtype:
            out += gain * self.run(x)
            return
        tail, self.tail = self.tail, x[len(x) - s :].copy()
        x *= gain
        out[s:] += x[: len(x) - s]
        out[:s] += gain * tail


def _check_bank(bank: object, course: Course) -> None:
    """Refuse a bank the renderer would play wrongly or fail on part-way: one loaded at another
    rate (its grains would play at that rate over 44.1 kHz, off pitch) or one lacking a terrain
    of the course (a wheel reaching it would stop the render)."""
    from terrain_gym.audio.samplebank import SampleBank

    if not isinstance(bank, SampleBank):
        raise ValueError(f"bank must be a SampleBank, e.g. load_bank(folder) or SampleBank.load(folder), got "
                         f"{type(bank).__name__}")
    rate = bank.sample_rate
    if rate != SAMPLE_RATE:
        raise ValueError(f"the sample bank holds {rate} Hz audio and the renderer plays {SAMPLE_RATE} Hz, so its "
                         f"recordings would sound off pitch; load it at the default rate, SampleBank.load(folder) "
                         f"or load_bank(folder), which resamples every file to {SAMPLE_RATE} Hz")
    bank.check_covers((p.terrain for p in course.patches), "the course drives",
                      "Add a folder of WAV files for each to the bank, or drive a course without them")


class AcousticRenderer:
    """Render a robot's contact trace as the sound a microphone records.

    Parameters
    ----------
    course : the course the trace comes from (profiles and per-patch acoustics).
    microphone : ``"shotgun"``, ``"phone"`` or ``"random"`` (drawn from ``seed``, as the dataset
        generator and the environment draw it; see :mod:`terrain_gym.audio.microphones`), or a spec.
    seed : seed of every random part of the sound (voices, wheel wear, self-noise).
    bank : a :class:`~terrain_gym.audio.samplebank.SampleBank` to render from recordings
        instead of the procedural model (the motors stay procedural).
    wheel_wear : tyre wear in [0, 1]; by default drawn from the seed in [0, 0.6].
    robot : the robot's acoustics (resonances, motors, gain law).
    physics_hz : the simulator's physics rate (trace times are multiples of its step).
    path_heights : the trace's saved profile heights under the wheels
        (:func:`~terrain_gym.audio.controls.path_heights`): re-rendering with them needs no
        profiles and gives the same samples.
    keep_path_heights : keep the heights the procedural wheels read, for :meth:`kept_path_heights`.
    sources : ``"all"``, or ``"wheels"``, ``"motors"``, ``"left-wheel"`` or ``"right-wheel"``
        alone (the other sources are silent and not rendered). The stems of a partition (wheels
        and motors; left wheel, right wheel and motors) sum to the full capsule, and through a
        linear chain (the shotgun's, without ambient noise) to the full recording up to the
        16-bit rounding and the chain's self-noise (-96 dBFS): the "motors" stem is the robot's ego-noise recorded alone.
    """

    def __init__(
        self,
        course: Course,
        microphone: str | MicrophoneSpec = "shotgun",
        seed: int = 0,
        bank: object | None = None,
        wheel_wear: float | None = None,
        robot: RobotAcoustics | None = None,
        physics_hz: float = 240.0,
        path_heights: np.ndarray | None = None,
        keep_path_heights: bool = False,
        sources: str = "all",
    ) -> None:
        if sources not in SOURCES:
            raise ValueError(f"unknown sources {sources!r}; choose one of: {', '.join(SOURCES)}")
        self.sources = sources
        self.course = course
        if bank is not None:
            _check_bank(bank, course)
        self.seed = check_seed(seed, "the renderer's seed")
        # "random" draws from the seed, as the dataset generator and the environment draw it.
        self.spec = microphone if isinstance(microphone, MicrophoneSpec) else seeded_microphone(microphone, self.seed)
        self.robot = robot or RobotAcoustics()
        if wheel_wear is None:
            wheel_wear = float(np.random.default_rng([self.seed, 0xEA7]).uniform(0.0, 0.6))
        self.wheel_wear = wheel_wear
        acoustics = CourseAcoustics(course, wheel_wear, self.robot, path_heights)  # shared by both wheels
        self.voices: list[_Voice] = [
            WheelVoice(course, w, self.seed, wheel_wear, self.robot, acoustics=acoustics,
                       keep_heights=keep_path_heights)
            if bank is None else _BankVoice(bank, w, self.seed)
            for w in range(N_WHEELS)
        ]
        self.motors = MotorVoice(self.seed, self.robot)
        self.chain = MicrophoneChain(self.spec, seed=self.seed)
        self._controls = ControlStream(physics_hz=physics_hz)
        self._delays = [_Delay(self.spec.wheel_delay_samples(w)) for w in range(N_WHEELS)]
        self._motor_delay = _Delay(self.spec.motor_delay_samples())
        self._patch_terrains = np.array([terrain_index(p.terrain) for p in course.patches], dtype=np.int64)

    @property
    def sample_rate(self) -> int:
        return SAMPLE_RATE

    def reset(self) -> None:
        """Start again at sample 0 (for a new episode)."""
        self._controls.reset()
        for part in (*self.voices, self.motors):
            part.reset()
        self.chain.reset()
        self._delays = [_Delay(d.samples) for d in self._delays]
        self._motor_delay = _Delay(self._motor_delay.samples)

    def render_capsule(self, trace: ContactTrace) -> np.ndarray:
        """The robot's sound at the microphone capsule for the new trace rows (float32, ``(n,)``).

        Wheels are scaled by 1/r and delayed by r/c for their distance; motors likewise.
        """
        trace.check_finite()  # before any state changes: NaN would reach every later sample
        self._check_course(trace)
        block = self._controls.push(trace)
        if block is None:
            return np.zeros(0, dtype=np.float32)
        out = np.zeros(block.n_samples, dtype=np.float32)
        for w in WHEEL_SOURCES[self.sources]:
            self._delays[w].add_to(out, self.spec.wheel_gain(w), self.voices[w].render(block))
        if self.sources in ("all", "motors"):
            self._motor_delay.add_to(out, self.spec.motor_gain, self.motors.render(block))
        return out

    def _check_course(self, trace: ContactTrace) -> None:
        """Refuse a trace driven on another course: its patches must be this course's, with the
        terrains the trace records (else an IndexError, or another course's sound, silently)."""
        patch = np.asarray(trace.patch_index, dtype=np.int64)
        on = patch >= 0
        if np.any(patch[on] >= len(self._patch_terrains)) or np.any(
                self._patch_terrains[patch[on]] != np.asarray(trace.terrain_index)[on]):
            raise ValueError(f"the trace was not driven on course {self.course.name!r} ({len(self._patch_terrains)} "
                             "patches): its patches or their terrains differ; render it with the course it "
                             "was recorded on")

    def kept_path_heights(self) -> np.ndarray | None:
        """With ``keep_path_heights``, the profile heights the wheels read since the last reset,
        ``(n_points, 2)``: :func:`~terrain_gym.audio.controls.path_heights` of the trace rendered
        so far, at no extra cost. None for sample-bank wheels (they read no profile) and for a
        stem without both wheels (a silent wheel reads none)."""
        wheels = [v for v in self.voices if isinstance(v, WheelVoice) and v.keep_heights]
        if len(WHEEL_SOURCES[self.sources]) < 2 or len(wheels) < len(self.voices):
            return None
        return np.stack([v.kept_heights for v in wheels], axis=1)

    def microphone(self, capsule: np.ndarray, ambient: np.ndarray | None = None) -> np.ndarray:
        """Record ``capsule`` (plus ``ambient`` noise at the capsule, scaled by the mic's
        ambient pickup) through the microphone chain."""
        x = capsule if ambient is None else capsule + self.spec.ambient_gain * ambient
        return self.chain.process(x)

    def render(self, trace: ContactTrace) -> np.ndarray:
        """Capsule sound through the microphone chain, without ambient noise."""
        return self.microphone(self.render_capsule(trace))
