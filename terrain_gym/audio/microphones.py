"""Microphones: where they sit, what they pick up, and their transfer chains.

Two documented microphones (the paper recorded with a shotgun microphone near the wheel, and a
second data set with a phone):

``shotgun``
    Directional microphone on a bracket 0.15 m from the left wheel's contact, aimed at it.
    Picks the left wheel up on axis, the right wheel (0.40 m) 6 dB off axis, ambient sound
    10 dB down (a supercardioid's random-energy efficiency is about -10 dB). Chain: 40 Hz
    high-pass (rumble filter), 18 kHz low-pass, 16-bit quantisation noise.
``phone``
    Omnidirectional phone microphone on the top plate, 0.35 m from both contacts and near the
    motors; picks ambient sound up fully. Chain: 100 Hz - 7 kHz band-pass (phone capsule and
    voice-band processing), automatic gain control towards -20 dBFS (50 ms attack, 0.5 s
    release), and mild soft clipping (tanh). The band-pass is 2nd order at 100 Hz and 4th order at
    7 kHz (the codec's anti-aliasing is steep).

Distances give a 1/r level and a d/c delay per wheel (c = 343 m/s), relative to 0.15 m.

``random`` (datasets and the environment) draws a new placement and chain for every episode,
from ranges that hold both documented microphones (:func:`random_microphone`): domain
randomisation for classifiers that must work with microphones they were not trained on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import butter

from terrain_gym.arguments import check_bool, check_number, check_seed
from terrain_gym.audio import SAMPLE_RATE
from terrain_gym.audio.filters import sosfilt_carried
from terrain_gym.audio.tables import NoiseTable

SPEED_OF_SOUND_MPS = 343.0
REFERENCE_DISTANCE_M = 0.15
LOWPASS_LIMIT = 0.99  # of Nyquist: the highest low-pass corner the chain designs


@dataclass(frozen=True)
class MicrophoneSpec:
    """A microphone's placement and transfer chain (see the module docstring)."""

    name: str
    wheel_distance_m: tuple[float, float]
    wheel_axis_gain_db: tuple[float, float]
    motor_distance_m: float
    ambient_gain_db: float
    highpass_hz: float
    lowpass_hz: float
    lowpass_order: int = 2
    agc: bool = False
    agc_target_dbfs: float = -20.0
    agc_attack_s: float = 0.05
    agc_release_s: float = 0.5
    agc_max_gain_db: float = 30.0
    clip_drive: float = 0.0
    self_noise_dbfs: float = -96.0

    def __post_init__(self) -> None:
        def check(name: str, value: object, low: float, high: float, open_low: bool = False) -> None:
            check_number(value, f"MicrophoneSpec {self.name!r}: {name}", low, high, open_low=open_low)
        for name in ("wheel_distance_m", "wheel_axis_gain_db"):
            value = getattr(self, name)
            if isinstance(value, np.ndarray) and value.shape == (2,):  # what a parameter sweep makes
                value = tuple(value.tolist())
                object.__setattr__(self, name, value)
            elif isinstance(value, list) and len(value) == 2:  # JSON's form: as a tuple, the spec compares equal
                value = tuple(value)
                object.__setattr__(self, name, value)
            if not (isinstance(value, (tuple, list)) and len(value) == 2):
                raise ValueError(f"MicrophoneSpec {self.name!r}: {name} must be two numbers (left, right wheel), "
                                 f"got {value!r}")
        if isinstance(self.lowpass_order, np.integer):
            object.__setattr__(self, "lowpass_order", int(self.lowpass_order))
        check_bool(self.agc, f"MicrophoneSpec {self.name!r}: agc", numpy=True)  # bool("no") is True
        for w in range(2):  # a 0 m distance divides by zero; beyond 10 m the robot is not what it hears
            check(f"wheel_distance_m[{w}]", self.wheel_distance_m[w], 0.0, 10.0, open_low=True)
            check(f"wheel_axis_gain_db[{w}]", self.wheel_axis_gain_db[w], -60.0, 20.0)
        check("motor_distance_m", self.motor_distance_m, 0.0, 10.0, open_low=True)
        check("ambient_gain_db", self.ambient_gain_db, -60.0, 20.0)
        nyquist = SAMPLE_RATE / 2
        check("highpass_hz", self.highpass_hz, 0.0, nyquist, open_low=True)
        if self.highpass_hz >= nyquist:  # the filter design needs a corner below Nyquist
            raise ValueError(f"MicrophoneSpec {self.name!r}: highpass_hz must be below {nyquist:g} Hz (Nyquist), "
                             f"got {self.highpass_hz!r}")
        check("lowpass_hz", self.lowpass_hz, self.highpass_hz, 1e6, open_low=True)  # above the high-pass
        if self.lowpass_corner_hz <= self.highpass_hz:  # the chain would pass next to nothing
            raise ValueError(f"MicrophoneSpec {self.name!r}: a lowpass_hz at or above {self.lowpass_corner_hz:g} Hz "
                             f"(0.99 x Nyquist) is designed at {self.lowpass_corner_hz:g} Hz, which must lie above "
                             f"highpass_hz, got {self.highpass_hz!r}; lower the high-pass")
        if isinstance(self.lowpass_order, bool) or not isinstance(self.lowpass_order, int) or not 1 <= self.lowpass_order <= 8:
            raise ValueError(f"MicrophoneSpec {self.name!r}: lowpass_order must be a whole number in [1, 8], "
                             f"got {self.lowpass_order!r}")
        check("agc_attack_s", self.agc_attack_s, 0.0, 60.0, open_low=True)
        check("agc_release_s", self.agc_release_s, 0.0, 60.0, open_low=True)
        check("agc_target_dbfs", self.agc_target_dbfs, -120.0, 0.0)
        check("agc_max_gain_db", self.agc_max_gain_db, 0.0, 80.0)
        check("clip_drive", self.clip_drive, 0.0, 100.0)
        check("self_noise_dbfs", self.self_noise_dbfs, -200.0, 0.0)

    @property
    def lowpass_corner_hz(self) -> float:
        """The low-pass corner the chain is designed with: ``lowpass_hz``, at most 0.99 x Nyquist
        (a digital filter's corner must lie below Nyquist)."""
        return min(float(self.lowpass_hz), LOWPASS_LIMIT * SAMPLE_RATE / 2)

    def wheel_gain(self, wheel: int) -> float:
        return (REFERENCE_DISTANCE_M / self.wheel_distance_m[wheel]) * 10 ** (self.wheel_axis_gain_db[wheel] / 20)

    def wheel_delay_samples(self, wheel: int) -> int:
        return int(round(self.wheel_distance_m[wheel] / SPEED_OF_SOUND_MPS * SAMPLE_RATE))

    def motor_delay_samples(self) -> int:
        return int(round(self.motor_distance_m / SPEED_OF_SOUND_MPS * SAMPLE_RATE))

    def summary(self) -> str:
        """One line: placement and chain (for printouts and figure titles)."""
        extras = (["AGC"] if self.agc else []) + ([f"clipping (drive {self.clip_drive:.1f})"] if self.clip_drive > 0 else [])
        return (f"{self.name} microphone: wheels {self.wheel_distance_m[0]:.2f} / {self.wheel_distance_m[1]:.2f} m, "
                f"motors {self.motor_distance_m:.2f} m, {self.highpass_hz:.0f} Hz - {self.lowpass_hz / 1000:.1f} kHz"
                + "".join(f", {e}" for e in extras))

    @property
    def motor_gain(self) -> float:
        return REFERENCE_DISTANCE_M / self.motor_distance_m

    @property
    def ambient_gain(self) -> float:
        return 10 ** (self.ambient_gain_db / 20)


MICROPHONES: dict[str, MicrophoneSpec] = {
    "shotgun": MicrophoneSpec(
        name="shotgun", wheel_distance_m=(0.15, 0.40), wheel_axis_gain_db=(0.0, -6.0),
        motor_distance_m=0.30, ambient_gain_db=-10.0, highpass_hz=40.0, lowpass_hz=18_000.0,
    ),
    "phone": MicrophoneSpec(
        name="phone", wheel_distance_m=(0.35, 0.35), wheel_axis_gain_db=(0.0, 0.0),
        motor_distance_m=0.15, ambient_gain_db=0.0, highpass_hz=100.0, lowpass_hz=7_000.0, lowpass_order=4,
        agc=True, clip_drive=1.5, self_noise_dbfs=-80.0,
    ),
}


RANDOM_MICROPHONE = "random"
"""The name that asks for :func:`random_microphone` per episode (datasets and the environment)."""
MICROPHONE_CHOICES = (*MICROPHONES, RANDOM_MICROPHONE)
"""Every name :func:`seeded_microphone` takes."""


def random_microphone(rng: np.random.Generator) -> MicrophoneSpec:
    """A microphone drawn from ranges that contain the shotgun and the phone (domain randomisation).

    Each range spans the two documented microphones, with a margin on both sides.
    """
    def log_uniform(lo: float, hi: float) -> float:
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    return MicrophoneSpec(
        name=RANDOM_MICROPHONE,
        # nearer than the shotgun's bracket (0.15 m) to beyond its far wheel (0.40 m)
        wheel_distance_m=(float(rng.uniform(0.10, 0.50)), float(rng.uniform(0.10, 0.50))),
        wheel_axis_gain_db=(float(rng.uniform(-8.0, 0.0)), float(rng.uniform(-8.0, 0.0))),  # on axis to a shotgun's side
        motor_distance_m=float(rng.uniform(0.10, 0.50)),
        ambient_gain_db=float(rng.uniform(-12.0, 0.0)),  # omni (0 dB) to supercardioid (-10 dB)
        highpass_hz=log_uniform(20.0, 200.0),  # rumble filter to a phone capsule's roll-off
        lowpass_hz=log_uniform(5_000.0, 18_000.0),  # voice-band codec to a studio microphone
        lowpass_order=int(rng.choice([2, 4])),
        agc=bool(rng.random() < 0.5),  # phones and cheap recorders level their input
        clip_drive=float(rng.uniform(0.5, 2.0)) if rng.random() < 0.5 else 0.0,
        self_noise_dbfs=float(rng.uniform(-96.0, -70.0)),
    )


def seeded_microphone(name: str, seed: int) -> MicrophoneSpec:
    """The microphone ``name``; for ``random``, the one :func:`random_microphone` draws from ``seed``
    (a dataset episode's or an environment episode's audio seed)."""
    if name == RANDOM_MICROPHONE:
        return random_microphone(np.random.default_rng([seed, 0x41C]))
    spec = MICROPHONES.get(name)
    if spec is None:
        raise ValueError(f"unknown microphone {name!r}; choose one of: {', '.join(MICROPHONE_CHOICES)}")
    return spec


def microphone_spec(name: str) -> MicrophoneSpec:
    """Look up a microphone by name; unknown names raise ``ValueError`` listing the choices."""
    try:
        return MICROPHONES[name]
    except KeyError:
        raise ValueError(f"unknown microphone {name!r}; choose one of: {', '.join(MICROPHONES)}") from None


class MicrophoneChain:
    """The stateful transfer chain of a microphone (filters, AGC, clipping, self-noise).

    ``process`` may be called on consecutive chunks; state carries over, so chunked and
    one-piece processing agree (bit for bit for the linear parts; the AGC updates its gain
    every 441 samples at absolute positions).
    """

    AGC_BLOCK = 441  # 10 ms

    def __init__(self, spec: MicrophoneSpec, seed: int = 0) -> None:
        self.spec = spec
        nyquist = SAMPLE_RATE / 2
        self._sos = np.concatenate([
            butter(2, spec.highpass_hz / nyquist, btype="highpass", output="sos"),
            butter(spec.lowpass_order, min(spec.lowpass_hz / nyquist, LOWPASS_LIMIT), btype="lowpass", output="sos"),
        ])
        self._noise = NoiseTable(check_seed(seed, "the microphone chain's seed") + 7919)
        self.reset()

    def reset(self) -> None:
        self._zi = np.zeros((self._sos.shape[0], 2))
        self._gain_db = 0.0
        self._position = 0
        self._pending = np.zeros(0)

    def process(self, x: np.ndarray) -> np.ndarray:
        """Run ``x`` (shape ``(n,)``) through the chain; returns float32 of the same shape.

        Refuses, before the chain's state changes, input that is not a 1-D floating-point
        array (16-bit samples would pass unscaled) or holds NaN or infinity (which the filters
        would carry into every later chunk)."""
        x = np.asarray(x)
        if x.ndim != 1 or x.dtype.kind != "f":
            raise ValueError(f"the microphone chain takes a 1-D float array of samples, got shape {x.shape} "
                             f"of {x.dtype}; convert 16-bit samples with x / 32768")
        if not np.isfinite(x).all():
            raise ValueError("the microphone chain was given NaN or infinite samples")
        if len(x) == 0:
            return np.zeros(0, dtype=np.float32)
        y, self._zi = sosfilt_carried(self._sos, x, self._zi)
        spec = self.spec
        if spec.agc:
            y = self._agc(y)
        if spec.clip_drive > 0:  # in place (and below): the same values, fewer arrays
            y *= spec.clip_drive
            np.tanh(y, out=y)
            y /= spec.clip_drive
        y += 10 ** (spec.self_noise_dbfs / 20) * self._noise.normal(0, self._position, len(y))
        self._position += len(y)
        return y.astype(np.float32)

    def _agc(self, y: np.ndarray) -> np.ndarray:
        """Automatic gain: each absolute 441-sample block is scaled by the current gain, which
        then moves towards the target for that block's level (attack or release rate)."""
        spec = self.spec
        block = self.AGC_BLOCK
        attack = 1.0 - math.exp(-block / (spec.agc_attack_s * SAMPLE_RATE))
        release = 1.0 - math.exp(-block / (spec.agc_release_s * SAMPLE_RATE))
        out = np.empty_like(y)

        def update(level_db: float) -> None:
            wanted = min(spec.agc_target_dbfs - level_db, spec.agc_max_gain_db)
            rate = attack if wanted < self._gain_db else release
            self._gain_db += rate * (wanted - self._gain_db)

        # 1. finish the block begun in an earlier call
        head = min(len(y), (block - self._position % block) % block)
        if head:
            out[:head] = y[:head] * 10 ** (self._gain_db / 20)
            self._pending = np.concatenate([self._pending, y[:head]])
            if len(self._pending) == block:
                update(10 * math.log10(float(np.mean(self._pending**2)) + 1e-12))
                self._pending = np.zeros(0)
        # 2. whole blocks, levels at once; the gain recursion is a short scalar loop
        m = (len(y) - head) // block
        if m:
            blocks = y[head : head + m * block].reshape(m, block)
            levels = 10 * np.log10(np.mean(blocks**2, axis=1) + 1e-12)
            gains = np.empty(m)
            gain, target, most = self._gain_db, spec.agc_target_dbfs, spec.agc_max_gain_db
            for j, level_db in enumerate(levels.tolist()):  # update() inlined: the same arithmetic
                gains[j] = gain
                wanted = min(target - level_db, most)
                gain += (attack if wanted < gain else release) * (wanted - gain)
            self._gain_db = gain
            np.multiply(blocks, 10 ** (gains / 20)[:, None], out=out[head : head + m * block].reshape(m, block))
        # 3. the start of a block that a later call finishes
        tail = head + m * block
        if tail < len(y):
            out[tail:] = y[tail:] * 10 ** (self._gain_db / 20)
            self._pending = y[tail:].copy()
        return out
