"""Procedural wheel-terrain sound, rendered from control points (see :mod:`.controls`).

One :class:`WheelVoice` per wheel turns its contact history into sound with these parts, all
driven by the physics:

* **rolling texture**: a spatial micro-texture signal (the terrain's sub-millimetre roughness,
  below the 5 mm profile's resolution) read at the wheel's rolled distance, so its spectrum
  moves with speed as spatial frequencies map to time (``f = v * k``);
* **impacts** where the wheel path crosses an edge of the surface profile (slab joints, cobble
  gaps, plank seams, stones), their strength following the impact velocity and the normal
  force, their rate following speed over spacing;
* **grains**: a Poisson rustle or crackle (grass blades, gravel) whose rate is a density per
  metre times the speed;
* **modal response**: impacts and the profile's vertical velocity excite the robot's shared
  resonances (wheel, tyre cavity, chassis), damped by the terrain, and a floor mode on
  suspended floors, which the rolling load also drives (boards boom between their seams);
* **gain law** ``sqrt(F v)`` on all rolling parts, which fade out between 0.10 and 0.05 m/s;
* **motor and gearbox**: shaft harmonics, gear mesh and brush noise following the wheel's
  angular speed and load, and an always-on electronics hiss.

Everything is a deterministic function of the control points, the course and the seed:
random numbers are read from a seeded table at absolute sample indices, filter states, phases
and distances are carried between calls, and coefficient changes happen only at patch changes.
Rendering in one call or in consecutive chunks therefore gives the same samples, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import zpk2sos

from terrain_gym.audio import SAMPLE_RATE
from terrain_gym.audio.acoustics import AcousticPatchParams, RobotAcoustics, sample_acoustic_params
from terrain_gym.audio.controls import CONTROL_HOP, ControlBlock, lerp, upsample
from terrain_gym.audio.filters import sosfilt_carried
from terrain_gym.audio.tables import NoiseTable
from terrain_gym.courses import Course

TEXTURE_STEP_M = 5e-5
"""Spatial step of the micro-texture tables (0.05 mm): at the top speed of 1.2 m/s a table
sample lasts 1.8 audio samples, so the texture never aliases."""

TEXTURE_TABLE_LEN = 1 << 16
"""Texture table length (3.3 m of texture before it repeats)."""

MODAL_DECIMATION = 3
"""The resonator bank runs at 44.1 kHz / 3 = 14.7 kHz: its modes and contact band lie below
the 7.35 kHz Nyquist frequency there."""

_LOW_FRAC = (np.arange(CONTROL_HOP // MODAL_DECIMATION) / (CONTROL_HOP // MODAL_DECIMATION)).astype(np.float32)
_MODAL_FRAC = np.arange(1, MODAL_DECIMATION + 1) / MODAL_DECIMATION  # the bank's output, back to full rate

GRAIN_EXCITATION = 0.2
"""Grain impulses relative to impacts in the shared excitation (a blade or pebble is a small
fraction of an edge impact)."""

ROLLING_FADE_MPS = 0.05
"""Width of the rolling sound's fade-in above ``RobotAcoustics.rolling_threshold_mps``: long
enough that the onset is click-free, short enough that the sound is at full level from
0.10 m/s (with the 0.05 m/s threshold), the slowest speed the paper drove."""

FLOOR_ROLL_DRIVE = 0.03
"""Broadband drive of the resonator bank per unit floor-mode level and rolling gain: a wheel
rolling over a suspended floor deflects the boards continuously, so wood booms under rolling,
not only at its seams (a 1 mm seam is below the edge slope and never sounds as an impact)."""

def texture_table(params: AcousticPatchParams, seed: int, brightness: float = 1.0) -> np.ndarray:
    """A periodic micro-texture signal over distance, unit RMS, shape ``(TEXTURE_TABLE_LEN + 1,)``
    (the last sample repeats the first, so linear interpolation never wraps).

    Its spatial spectrum is a log-Gaussian band around ``texture_wavenumber_per_m * brightness``
    (cycles per metre) with ``texture_bandwidth_octaves`` of width (two standard deviations).
    """
    rng = np.random.default_rng([seed, 0x7E47])
    spectrum = np.fft.rfft(rng.standard_normal(TEXTURE_TABLE_LEN))
    k = np.fft.rfftfreq(TEXTURE_TABLE_LEN, d=TEXTURE_STEP_M)
    centre = params.texture_wavenumber_per_m * brightness
    sigma = max(params.texture_bandwidth_octaves / 2.0, 0.1)
    with np.errstate(divide="ignore"):
        octaves = np.where(k > 0, np.log2(np.maximum(k, 1e-9) / centre), -np.inf)
    signal = np.fft.irfft(spectrum * np.exp(-0.5 * (octaves / sigma) ** 2), n=TEXTURE_TABLE_LEN)
    rms = float(np.sqrt(np.mean(signal**2)))
    signal = (signal / max(rms, 1e-12)).astype(np.float32)
    return np.concatenate([signal, signal[:1]])  # one extra sample: read [i] and [i + 1] unwrapped


def resonator(freq_hz: float, q: float, sample_rate: int = SAMPLE_RATE) -> tuple[np.ndarray, np.ndarray]:
    """Two-pole band-pass (RBJ cookbook, constant 0 dB peak) as ``(b, a)``."""
    w0 = 2.0 * math.pi * min(freq_hz, 0.45 * sample_rate) / sample_rate
    alpha = math.sin(w0) / (2.0 * max(q, 0.3))
    a0 = 1.0 + alpha
    b = np.array([alpha, 0.0, -alpha]) / a0
    a = np.array([1.0, -2.0 * math.cos(w0) / a0, (1.0 - alpha) / a0])
    return b, a


def rolling_gain(speed_mps: np.ndarray, force_n: np.ndarray, robot: RobotAcoustics) -> np.ndarray:
    """Gain of the rolling parts: ``sqrt(F/F0 * v/v0)``, zero below the threshold speed.

    A :data:`ROLLING_FADE_MPS` (0.05 m/s) fade above ``rolling_threshold_mps`` keeps the onset
    click-free; it ends at 0.10 m/s, where clips start to count as rolling.
    """
    v = np.abs(speed_mps)
    gate = np.clip((v - robot.rolling_threshold_mps) / ROLLING_FADE_MPS, 0.0, 1.0)
    load = np.maximum(force_n, 0.0) / robot.reference_force_n
    return np.sqrt(load * v / robot.reference_speed_mps) * gate


def edge_impacts(
    height_m: np.ndarray, distance_m: np.ndarray, previous: tuple[float, float, bool], edge_slope: float
) -> tuple[np.ndarray, np.ndarray, tuple[float, float, bool]]:
    """Find where the wheel path meets an edge of the profile.

    Parameters
    ----------
    height_m, distance_m : surface height under the contact and rolled distance at the new
        control points, shape ``(m,)``.
    previous : ``(height, distance, was_on_edge)`` at the point before the first one.
    edge_slope : ``|dh/ds|`` above which the path is on an edge.

    Returns
    -------
    onsets : bool ``(m,)``, True where the path enters an edge (one impact per edge).
    slope : ``dh/ds`` at each point (signed).
    state : ``previous`` for the next call.
    """
    h = np.concatenate([[previous[0]], height_m])
    s = np.concatenate([[previous[1]], distance_m])
    ds = s[1:] - s[:-1]  # np.diff without its per-call overhead (short arrays), and below
    slope = np.where(ds > 1e-7, (h[1:] - h[:-1]) / np.maximum(ds, 1e-7), 0.0)
    on_edge = np.abs(slope) > edge_slope
    before = np.concatenate([[previous[2]], on_edge[:-1]])
    onsets = on_edge & ~before
    return onsets, slope, (float(h[-1]), float(s[-1]), bool(on_edge[-1]))


def parallel_sos(sections: list[tuple[np.ndarray, np.ndarray, float]]) -> np.ndarray:
    """One cascade (second-order sections) equal to a parallel bank of weighted two-pole filters.

    A bank of ``k`` resonators summed costs ``k`` filter passes; its single rational equivalent
    in second-order sections costs one ``sosfilt`` pass (about ``k`` times faster). The
    response matches the parallel sum to about 1e-3 relative (checked in the tests).
    """
    num, den = np.zeros(1), np.ones(1)
    poles = []
    for b, a, gain in sections:  # np.convolve: np.polymul without its slow poly1d wrapping, the same arrays here
        num = np.polyadd(np.convolve(num, a), np.convolve(gain * b, den))
        den = np.convolve(den, a)
        poles.append(np.roots(a))
    zeros = np.roots(num)
    return zpk2sos(zeros, np.concatenate(poles), num[0])


class _Filter:
    """A filter whose state survives chunk boundaries; coefficients may change between runs."""

    def __init__(self, sections: int) -> None:
        self.zi = np.zeros((sections, 2))

    def run(self, sos: np.ndarray, x: np.ndarray) -> np.ndarray:
        y, self.zi = sosfilt_carried(sos, x, self.zi)
        return y

    def clear(self) -> None:
        self.zi[:] = 0.0


class CourseAcoustics:
    """Per-patch acoustic data of a course, shared by both wheel voices and built lazily:
    drawn parameters, micro-texture tables, resonator banks and profile look-ups.

    Parameters
    ----------
    course : the course.
    wheel_wear : tyre wear in [0, 1] (brightens the texture).
    robot : the robot's acoustics (resonances).
    path_heights : the trace's saved :func:`~terrain_gym.audio.controls.path_heights`, shape
        ``(n_points, 2)``; the wheels then read the profile heights from it instead of the
        course's profiles (which are then never generated).
    """

    def __init__(self, course: Course, wheel_wear: float = 0.0, robot: RobotAcoustics | None = None,
                 path_heights: np.ndarray | None = None) -> None:
        self.course = course
        if path_heights is not None:
            path_heights = np.asarray(path_heights, dtype=np.float64)
            if path_heights.ndim != 2 or path_heights.shape[1] != 2:
                raise ValueError(f"path_heights must have shape (n_points, 2), got {path_heights.shape}")
        self.path_heights = path_heights
        self.wear = wheel_wear
        self.robot = robot or RobotAcoustics()
        self.patch_params = [sample_acoustic_params(p.terrain, p.profile_seed) for p in course.patches]
        # Per-patch lookup tables; the extra last entry (index -1) is "off the course".
        self.impact_gain = np.array([p.impact_gain for p in self.patch_params] + [0.0])
        self.grain_density = np.array([p.grain_density_per_m for p in self.patch_params] + [0.0])
        self.grain_level = np.array([p.grain_level for p in self.patch_params] + [0.0], dtype=np.float32)
        self.texture_level = np.array([p.texture_level for p in self.patch_params] + [0.0], dtype=np.float32)
        self.floor_level = np.array([p.floor_mode_level for p in self.patch_params] + [0.0], dtype=np.float32)
        self._tables: dict[int, np.ndarray] = {}
        self._modal_sos: dict[int, np.ndarray] = {}

    def table(self, patch: int) -> np.ndarray:
        table = self._tables.get(patch)
        if table is None:
            if patch < 0:
                table = np.zeros(TEXTURE_TABLE_LEN + 1, dtype=np.float32)
            else:
                table = texture_table(self.patch_params[patch], self.course.patches[patch].profile_seed,
                                      brightness=1.0 + 0.3 * self.wear)
            self._tables[patch] = table
        return table

    def heights(self, wheel: int, first_point: int, patch: np.ndarray, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Profile height under ``wheel`` at control points ``first_point ...`` (on ``patch``,
        at ``x_m, y_m``): from the saved path heights when given, else from the course."""
        stored = self.path_heights
        if stored is None:
            return self.course.heights_on(patch, x_m, y_m)
        stop = first_point + len(patch)
        if stop > len(stored):
            raise ValueError(
                f"the saved path heights cover {len(stored)} control points but the trace reaches "
                f"point {stop - 1}: they belong to another trace; render without them"
            )
        return stored[first_point:stop, wheel]

    def modal_filter(self, patch: int) -> np.ndarray:
        sos = self._modal_sos.get(patch)
        if sos is None:
            robot = self.robot
            prm = self.patch_params[patch] if patch >= 0 else None
            damping = prm.modal_damping_scale if prm else 1.0
            rate = SAMPLE_RATE // MODAL_DECIMATION
            sections = [(*resonator(f, q * damping, rate), WheelVoice.MODAL_GAIN * g)
                        for f, q, g in zip(robot.modes_hz, robot.modes_q, robot.modes_gain)]
            # The floor mode (always present as a section, silent off suspended floors).
            floor_level = prm.floor_mode_level if prm else 0.0
            floor_hz = prm.floor_mode_hz if prm else 150.0
            sections.append((*resonator(floor_hz, 12.0, rate), WheelVoice.MODAL_GAIN * max(floor_level, 1e-4)))
            # The contact band: blades and pebbles (and impacts) ring in a broad band.
            grain_level = prm.grain_level if prm else 0.0
            grain_hz = prm.grain_frequency_hz if prm else 2000.0
            sections.append((*resonator(grain_hz, 2.5, rate), WheelVoice.GRAIN_GAIN * max(grain_level, 1e-4)))
            sos = parallel_sos(sections)
            self._modal_sos[patch] = sos
        return sos

class WheelVoice:
    """The sound of one wheel on a course (stateful; see the module docstring).

    Parameters
    ----------
    course : the course the trace was recorded on (for profiles and patch parameters).
    wheel : 0 (left) or 1 (right).
    seed : seed of the voice's random numbers.
    wheel_wear : 0 (new tyre) to 1 (worn): a worn, hardened tread sounds brighter and its
        flat spot thumps once per revolution.
    robot : the robot's shared acoustics.
    acoustics : per-patch tables shared with the other wheel (built here if not given).
    keep_heights : keep the profile heights read under the wheel since the last reset
        (:attr:`kept_heights`; the dataset generator saves them beside the trace).
    """

    TEXTURE_GAIN = 0.05
    MODAL_GAIN = 3.0
    GRAIN_GAIN = 0.6
    PROFILE_DRIVE = 0.02  # share of the profile's vertical velocity in the modal excitation

    def __init__(
        self, course: Course, wheel: int, seed: int, wheel_wear: float = 0.0,
        robot: RobotAcoustics | None = None, sample_rate: int = SAMPLE_RATE,
        acoustics: "CourseAcoustics | None" = None, keep_heights: bool = False,
    ) -> None:
        if sample_rate != SAMPLE_RATE:
            raise ValueError(f"the procedural model renders at {SAMPLE_RATE} Hz, got {sample_rate}")
        if not 0.0 <= wheel_wear <= 1.0:
            raise ValueError(f"wheel_wear must be in [0, 1], got {wheel_wear}")
        self.course = course
        self.wheel = wheel
        self.seed = seed
        self.wear = wheel_wear
        self.robot = robot or RobotAcoustics()
        self.noise = NoiseTable(seed * 2 + wheel)
        self.acoustics = acoustics if acoustics is not None else CourseAcoustics(course, wheel_wear, self.robot)
        self._radius = 0.0975
        self.keep_heights = keep_heights
        self.reset()

    def reset(self) -> None:
        self._modal = _Filter(len(self.robot.modes_hz) + 2)
        self._edge_state: tuple[float, float, bool] = (0.0, 0.0, False)
        self._height_started = False
        self._kept: list[np.ndarray] = []
        self._last_vz = 0.0
        self._last_modal = 0.0
        self._next_sample = 0
        self.impact_count = 0
        """Edge impacts sounded since reset (a diagnostic: rate = count / duration)."""

    @property
    def kept_heights(self) -> np.ndarray:
        """Profile heights under the wheel at the control points rendered since the last reset
        (with ``keep_heights``): this wheel's column of
        :func:`~terrain_gym.audio.controls.path_heights`."""
        return np.concatenate(self._kept) if self._kept else np.zeros(0)

    # -- rendering ----------------------------------------------------------------------------
    def render(self, block: ControlBlock) -> np.ndarray:
        """Render the samples of ``block`` for this wheel; shape ``(block.n_samples,)`` float32."""
        if block.first_sample != self._next_sample:
            raise ValueError(
                f"control blocks must be contiguous: expected sample {self._next_sample}, "
                f"got {block.first_sample}; call reset() to start again"
            )
        w = self.wheel
        robot = self.robot
        hop = CONTROL_HOP
        n, n0 = block.n_samples, block.first_sample
        v, force = block.speed_mps[:, w], block.force_n[:, w]
        speed = np.abs(v)
        dist = block.distance_m[:, w]
        patch_pts = block.patch_index[:, w]
        gain_pts = rolling_gain(v, force, robot)
        rolling = gain_pts > 0
        gain = upsample(gain_pts.astype(np.float32))
        # Runs of constant patch, in control blocks (block j belongs to point j's patch).
        starts = np.flatnonzero(patch_pts[1:-1] != patch_pts[:-2]) + 1
        run_start = np.concatenate([[0], starts])
        run_stop = np.concatenate([starts, [len(patch_pts) - 1]])

        # Rolling texture read at the rolled distance (float64 positions, float32 values).
        pos = upsample(dist)
        pos += 0.37 * w  # the wheels' texture paths differ
        pos /= TEXTURE_STEP_M
        i0 = pos.astype(np.int64)
        pos -= i0  # in place (as are the steps below): the same values, fewer arrays to allocate and fill
        frac = pos.astype(np.float32)
        i0 &= TEXTURE_TABLE_LEN - 1  # the length is a power of two: the same as % (also below 0), faster
        out = np.empty(n, dtype=np.float32)
        for a, b in zip(run_start, run_stop):
            k = int(patch_pts[a])
            sl = slice(a * hop, b * hop)
            table = self.acoustics.table(k)
            idx = i0[sl]
            t0 = table.take(idx)  # take: the same gather as table[idx], faster
            t1 = table[1:].take(idx)  # table[idx + 1] without building idx + 1
            t1 -= t0
            t1 *= frac[sl]
            t1 += t0
            np.multiply(self.acoustics.texture_level[k], t1, out=out[sl])
        out *= self.TEXTURE_GAIN
        out *= gain

        # Profile under the contact: vertical velocity and edges.
        p0 = block.first_point
        if not self._height_started:
            first = self.acoustics.heights(w, p0, patch_pts[:1], block.x_m[:1, w], block.y_m[:1, w])[0]
            self._edge_state = (float(first), float(dist[0]), False)
            self._height_started = True
            if self.keep_heights:
                self._kept.append(np.array([first]))
        heights = self.acoustics.heights(w, p0 + 1, patch_pts[1:], block.x_m[1:, w], block.y_m[1:, w])
        if self.keep_heights:
            self._kept.append(heights)
        onsets, slope, self._edge_state = edge_impacts(heights, dist[1:], self._edge_state, robot.edge_slope)
        impact_amp = (
            self.acoustics.impact_gain[patch_pts[1:]] * np.sqrt(np.maximum(force[1:], 0.0) / robot.reference_force_n)
            * speed[1:] / robot.reference_speed_mps * np.minimum(np.abs(slope), 1.5) * rolling[1:]
        )
        # Wheel wear: a flat spot thumps once a revolution.
        revs = np.floor(dist / (2.0 * math.pi * self._radius))
        thump = (revs[1:] - revs[:-1] > 0) & rolling[1:]
        # The excitation is built at a third of the rate, where the resonator bank runs (its
        # modes and contact band lie below 7 kHz); the bank's output is interpolated back.
        d = MODAL_DECIMATION
        step = hop // d
        n_low = n // d
        decimated = np.zeros(n_low)
        self.impact_count += int(np.count_nonzero(onsets & (impact_amp > 0)))
        hits = np.flatnonzero(onsets | thump)
        if hits.size:
            # Impact met at point j + 1 sounds within control block j, at a seeded offset.
            jitter = (self.noise.uniform01_at(7, n0 + hits * hop) * (step - 1)).astype(np.int64)
            amp = impact_amp[hits] + thump[hits] * 0.4 * self.wear * speed[1:][hits] / robot.reference_speed_mps
            np.add.at(decimated, hits * step + jitter, amp)
        vz = np.concatenate([[self._last_vz], slope * speed[1:]])
        self._last_vz = float(vz[-1])
        drive = (d * self.PROFILE_DRIVE * vz * rolling).astype(np.float32)
        decimated += lerp(drive, _LOW_FRAC)

        # Grains: Poisson rustle or crackle, rate = density per metre x speed; they excite the
        # same bank as the impacts (its contact band makes them rustle).
        if np.any(self.acoustics.grain_density[patch_pts[:-1]] > 0):
            p_grain = (self.acoustics.grain_density[patch_pts] * speed * rolling * (d / SAMPLE_RATE)).astype(np.float32)
            chance = lerp(p_grain, _LOW_FRAC)
            hit = self.noise.uniform01(11, n0 // d, n_low) < chance
            size = np.abs(self.noise.normal(13, n0 // d, n_low)) * gain[::d]
            decimated += GRAIN_EXCITATION * hit * size
        # Suspended floors: the rolling load drives the boards (and through them the chassis).
        floor = self.acoustics.floor_level[patch_pts[:-1]]
        if np.any(floor > 0):
            rumble = np.repeat(floor, step) * gain[::d] * self.noise.normal(17, n0 // d, n_low)
            decimated += FLOOR_ROLL_DRIVE * rumble
        modal_low = np.empty(n_low)
        for a, b in zip(run_start, run_stop):
            k = int(patch_pts[a])
            sl = slice(a * step, b * step)
            modal_low[sl] = self._modal.run(self.acoustics.modal_filter(k), decimated[sl])
        joined = np.concatenate([[self._last_modal], modal_low])
        self._last_modal = float(joined[-1])
        out += lerp(joined, _MODAL_FRAC, dtype=np.float32)
        self._next_sample = n0 + n
        return out


MOTOR_TABLE_LEN = 4096


def motor_wavetables(robot: RobotAcoustics) -> tuple[np.ndarray, np.ndarray]:
    """One shaft revolution of the motor's tonal sound and of its brush-noise envelope.

    Tone: shaft rate and second harmonic plus the gear mesh (``gear_teeth`` times the shaft
    rate); envelope: brush noise pulsing ``commutator_segments`` times a revolution.
    """
    phase = np.arange(MOTOR_TABLE_LEN) * (2.0 * math.pi / MOTOR_TABLE_LEN)
    tone = 0.5 * np.sin(phase) + 0.3 * np.sin(2.0 * phase) + 0.4 * np.sin(robot.gear_teeth * phase)
    envelope = 0.25 * (0.5 + 0.5 * np.cos(robot.commutator_segments * phase))
    return tone.astype(np.float32), envelope.astype(np.float32)


class MotorVoice:
    """The two drive motors and gearboxes: harmonics follow each wheel's angular speed.

    Sound per motor: shaft rate ``f = |omega| G / (2 pi)`` and its second harmonic, the first
    gear stage's mesh at ``f * teeth`` (the whine), brush noise pulsing at ``f * segments``,
    all growing with load (torque); plus the motor driver's hiss, present even at rest. The
    tones are read from one-revolution wavetables at the accumulated shaft phase. Both motors
    are rendered in one pass; :meth:`render` returns their sum.
    """

    def __init__(self, seed: int, robot: RobotAcoustics | None = None, max_torque_nm: float = 2.0) -> None:
        self.robot = robot or RobotAcoustics()
        self.noise = NoiseTable(seed * 2 + 1000)
        self.max_torque_nm = max_torque_nm
        self._tone, self._brush = motor_wavetables(self.robot)
        self.reset()

    def reset(self) -> None:
        self._turns = np.zeros((1, 2))
        self._next_sample = 0

    def render(self, block: ControlBlock) -> np.ndarray:
        """Render the samples of ``block``; shape ``(block.n_samples,)`` float32."""
        if block.first_sample != self._next_sample:
            raise ValueError(f"control blocks must be contiguous: expected sample {self._next_sample}")
        robot = self.robot
        n, n0 = block.n_samples, block.first_sample
        shaft_hz = np.abs(block.omega_radps) * robot.gear_ratio / (2.0 * math.pi)  # (m, 2)
        load = 0.35 + 0.65 * np.minimum(np.abs(block.torque_nm) / self.max_torque_nm, 1.0)
        spin = np.minimum(shaft_hz / 5.0, 1.0)  # fades in over the first 5 Hz of shaft rate
        levels = (robot.motor_level * load * spin).astype(np.float32)  # (m, 2)
        # Shaft revolutions at the control points (trapezoid, carried total: exact across
        # chunks), interpolated linearly in between (the rate is constant within a 0.48 ms hop).
        hop_s = CONTROL_HOP / SAMPLE_RATE
        increments = 0.5 * (shaft_hz[1:] + shaft_hz[:-1]) * hop_s
        turns = np.cumsum(np.concatenate([self._turns, increments]), axis=0)
        self._turns = turns[-1:]
        hiss = self.noise.normal(3, n0, n)
        motors = []
        for side, brush_noise in enumerate((hiss, self.noise.normal(4, n0, n))):  # left, right
            # One motor at a time: no (n, 2) stack to build and then read back with a stride.
            amp = upsample(np.ascontiguousarray(levels[:, side]))
            # Scaled before upsampling: a power of two scales exactly, so these are the same
            # values as upsampling the turns and scaling the samples, at a pass less.
            index = upsample(turns[:, side] * MOTOR_TABLE_LEN).astype(np.int64)
            index &= MOTOR_TABLE_LEN - 1  # = % (a power of two)
            sound = self._brush.take(index)  # take: the same gather as [index], faster
            sound *= brush_noise  # in place (and below): the same values, fewer arrays
            sound += self._tone.take(index)
            sound *= amp
            motors.append(sound)
        self._next_sample = n0 + n
        out = motors[0]
        out += motors[1]
        hiss = robot.electronics_hiss_level * hiss
        if hiss.dtype != out.dtype:  # a numpy float64 level promotes: the float64 sum, as before
            return out + hiss
        out += hiss
        return out
