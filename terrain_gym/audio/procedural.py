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
  suspended floors;
* **gain law** ``sqrt(F v)`` on all rolling parts, which fall silent below 0.1 m/s;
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
from scipy.signal import lfilter

from terrain_gym.audio import SAMPLE_RATE
from terrain_gym.audio.acoustics import AcousticPatchParams, RobotAcoustics, sample_acoustic_params
from terrain_gym.audio.controls import CONTROL_HOP, ControlBlock, hold, upsample
from terrain_gym.audio.tables import NoiseTable
from terrain_gym.courses import PROFILE_RESOLUTION_M, Course
from terrain_gym.profiles import sample_along

TEXTURE_STEP_M = 5e-5
"""Spatial step of the micro-texture tables (0.05 mm): at the top speed of 1.2 m/s a table
sample lasts 1.8 audio samples, so the texture never aliases."""

TEXTURE_TABLE_LEN = 1 << 16
"""Texture table length (3.3 m of texture before it repeats)."""

def texture_table(params: AcousticPatchParams, seed: int, brightness: float = 1.0) -> np.ndarray:
    """A periodic micro-texture signal over distance, unit RMS, shape ``(TEXTURE_TABLE_LEN,)``.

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
    return (signal / max(rms, 1e-12)).astype(np.float32)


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

    A 0.05 m/s fade above ``rolling_threshold_mps`` keeps the onset click-free.
    """
    v = np.abs(speed_mps)
    gate = np.clip((v - robot.rolling_threshold_mps) / 0.05, 0.0, 1.0)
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
    ds = np.diff(s)
    slope = np.where(ds > 1e-7, np.diff(h) / np.maximum(ds, 1e-7), 0.0)
    on_edge = np.abs(slope) > edge_slope
    before = np.concatenate([[previous[2]], on_edge[:-1]])
    onsets = on_edge & ~before
    return onsets, slope, (float(h[-1]), float(s[-1]), bool(on_edge[-1]))


class _Biquad:
    """A two-pole filter whose state survives coefficient changes and chunk boundaries."""

    def __init__(self) -> None:
        self.zi = np.zeros(2)

    def run(self, b: np.ndarray, a: np.ndarray, x: np.ndarray) -> np.ndarray:
        y, self.zi = lfilter(b, a, x, zi=self.zi)
        return y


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
    """

    def __init__(
        self, course: Course, wheel: int, seed: int, wheel_wear: float = 0.0,
        robot: RobotAcoustics | None = None, sample_rate: int = SAMPLE_RATE,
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
        self.patch_params = [sample_acoustic_params(p.terrain, p.profile_seed) for p in course.patches]
        self._tables: dict[int, np.ndarray] = {}
        self._radius = 0.0975
        self.reset()

    def reset(self) -> None:
        n_modes = len(self.robot.modes_hz)
        self._modes = [_Biquad() for _ in range(n_modes)]
        self._floor = _Biquad()
        self._grain = _Biquad()
        self._edge_state: tuple[float, float, bool] = (0.0, 0.0, False)
        self._height_started = False
        self._last_vz = 0.0
        self._next_sample = 0

    # -- per-patch data ----------------------------------------------------------------------
    def _table(self, patch: int) -> np.ndarray:
        table = self._tables.get(patch)
        if table is None:
            if patch < 0:
                table = np.zeros(TEXTURE_TABLE_LEN, dtype=np.float32)
            else:
                table = texture_table(self.patch_params[patch], self.course.patches[patch].profile_seed,
                                      brightness=1.0 + 0.3 * self.wear)
            self._tables[patch] = table
        return table

    def _heights(self, patch: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        h = np.zeros(len(patch))
        for k in np.unique(patch):
            if k < 0:
                continue
            sel = patch == k
            p = self.course.patches[int(k)]
            h[sel] = sample_along(self.course.profile(int(k)), PROFILE_RESOLUTION_M,
                                  x[sel] - p.x_min, y[sel] - p.y_min)
        return h

    def _param_per_point(self, patch: np.ndarray, name: str) -> np.ndarray:
        table = np.array([getattr(p, name) for p in self.patch_params] + [0.0])
        return table[patch]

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
        n = block.n_samples
        n0 = block.first_sample
        v, force = block.speed_mps[:, w], block.force_n[:, w]
        dist = block.distance_m[:, w]
        patch_pts = block.patch_index[:, w]
        # Samples of block j belong to the patch of point j (the later trace row's label).
        patch = hold(patch_pts)
        gain_pts = rolling_gain(v, force, robot)
        gain = upsample(gain_pts)

        # Rolling texture read at the rolled distance.
        s = upsample(dist) + 0.37 * w  # the wheels' texture paths differ
        pos = s / TEXTURE_STEP_M
        i0 = np.floor(pos).astype(np.int64)
        frac = (pos - i0).astype(np.float32)
        i0 %= TEXTURE_TABLE_LEN
        i1 = (i0 + 1) % TEXTURE_TABLE_LEN
        texture = np.zeros(n, dtype=np.float32)
        for k in np.unique(patch):
            sel = patch == k
            table = self._table(int(k))
            level = self.patch_params[k].texture_level if k >= 0 else 0.0
            texture[sel] = level * (table[i0[sel]] * (1 - frac[sel]) + table[i1[sel]] * frac[sel])
        out = 0.05 * texture * gain

        # Profile under the contact: vertical velocity and edges.
        heights = self._heights(patch_pts[1:], block.x_m[1:, w], block.y_m[1:, w])
        if not self._height_started:
            first = self._heights(patch_pts[:1], block.x_m[:1, w], block.y_m[:1, w])[0]
            self._edge_state = (float(first), float(dist[0]), False)
            self._height_started = True
        onsets, slope, self._edge_state = edge_impacts(heights, dist[1:], self._edge_state, robot.edge_slope)
        # Impact at point j+1 (the point where the edge was met), jittered within its hop.
        impact_amp = (
            self._param_per_point(patch_pts[1:], "impact_gain") * np.sqrt(np.maximum(force[1:], 0.0) / robot.reference_force_n)
            * np.abs(v[1:]) / robot.reference_speed_mps * np.minimum(np.abs(slope), 1.5)
            * (gain_pts[1:] > 0)
        )
        # Wheel wear: a flat spot thumps once a revolution.
        circumference = 2.0 * math.pi * self._radius
        revs = np.floor(np.concatenate([[dist[0]], dist[1:]]) / circumference)
        thump = (np.diff(revs) > 0) & (gain_pts[1:] > 0)
        excitation = np.zeros(n, dtype=np.float64)
        hits = np.flatnonzero(onsets | thump)
        if hits.size:
            jitter = (self.noise.uniform01(7, n0, n)[hits * CONTROL_HOP] * (CONTROL_HOP - 1)).astype(np.int64)
            where = np.minimum(hits * CONTROL_HOP + jitter, n - 1)
            amp = impact_amp[hits] + thump[hits] * 0.4 * self.wear * np.abs(v[1:][hits]) / robot.reference_speed_mps
            np.add.at(excitation, where, amp)
        # The profile's vertical velocity (m/s) drives the resonances at low frequency.
        vz = np.concatenate([[self._last_vz], slope * np.abs(v[1:])])
        self._last_vz = float(vz[-1])
        excitation += 0.02 * upsample(vz) * (gain > 0)

        # Grains: Poisson rustle/crackle, rate = density per metre x speed.
        rate = self._param_per_point(patch_pts, "grain_density_per_m") * np.abs(v) * (gain_pts > 0)
        p_grain = upsample(rate) / SAMPLE_RATE
        grains = (self.noise.uniform01(11, n0, n) < p_grain) * np.abs(self.noise.normal(13, n0, n))
        grains = grains * gain * self._param_per_point(patch, "grain_level")

        # Resonances: per run of constant patch, with carried filter states.
        modal = np.zeros(n)
        grain_out = np.zeros(n)
        change = np.flatnonzero(np.diff(patch)) + 1
        for a, b in zip(np.concatenate([[0], change]), np.concatenate([change, [n]])):
            k = int(patch[a])
            prm = self.patch_params[k] if k >= 0 else None
            damping = prm.modal_damping_scale if prm else 1.0
            seg = excitation[a:b]
            for m, (f, q, g) in enumerate(zip(robot.modes_hz, robot.modes_q, robot.modes_gain)):
                bb, aa = resonator(f, q * damping)
                modal[a:b] += g * self._modes[m].run(bb, aa, seg)
            floor_level = prm.floor_mode_level if prm else 0.0
            floor_hz = prm.floor_mode_hz if prm else 150.0
            bb, aa = resonator(floor_hz, 12.0)
            modal[a:b] += floor_level * self._floor.run(bb, aa, seg)
            grain_hz = prm.grain_frequency_hz if prm else 2000.0
            bb, aa = resonator(grain_hz, 2.5)
            grain_out[a:b] = self._grain.run(bb, aa, grains[a:b])
        out = out + (3.0 * modal + 0.6 * grain_out).astype(np.float32)
        self._next_sample = n0 + n
        return out.astype(np.float32)


class MotorVoice:
    """A drive motor and its gearbox: harmonics follow the wheel's angular speed.

    Sound: shaft rate ``f = |omega| G / (2 pi)`` and its second harmonic, the first gear
    stage's mesh at ``f * teeth`` (the whine), brush noise pulsing at ``f * segments``, all
    growing with load (torque); plus the motor driver's hiss, present even at rest.
    """

    def __init__(self, wheel: int, seed: int, robot: RobotAcoustics | None = None,
                 max_torque_nm: float = 2.0) -> None:
        self.wheel = wheel
        self.robot = robot or RobotAcoustics()
        self.noise = NoiseTable(seed * 2 + wheel + 1000)
        self.max_torque_nm = max_torque_nm
        self.reset()

    def reset(self) -> None:
        self._phase = 0.0
        self._next_sample = 0

    def render(self, block: ControlBlock) -> np.ndarray:
        if block.first_sample != self._next_sample:
            raise ValueError(f"control blocks must be contiguous: expected sample {self._next_sample}")
        w = self.wheel
        robot = self.robot
        n, n0 = block.n_samples, block.first_sample
        shaft_hz = np.abs(block.omega_radps[:, w]) * robot.gear_ratio / (2.0 * math.pi)
        load = 0.35 + 0.65 * np.minimum(np.abs(block.torque_nm[:, w]) / self.max_torque_nm, 1.0)
        spin = np.minimum(shaft_hz / 5.0, 1.0)  # fades in over the first 5 Hz of shaft rate
        amp = upsample(robot.motor_level * load * spin)
        incr = upsample(shaft_hz) * (2.0 * math.pi / SAMPLE_RATE)
        phase = np.cumsum(np.concatenate([[self._phase], incr]))
        self._phase = float(phase[-1])
        phase = phase[:-1]
        p1 = np.mod(phase, 2.0 * math.pi).astype(np.float32)
        s1 = np.sin(p1)
        c1 = np.cos(p1)
        mesh = np.sin(np.mod(phase * robot.gear_teeth, 2.0 * math.pi).astype(np.float32))
        brush = np.cos(np.mod(phase * robot.commutator_segments, 2.0 * math.pi).astype(np.float32))
        hiss = self.noise.normal(3, n0, n)
        tone = 0.5 * s1 + 0.3 * (2.0 * s1 * c1) + 0.4 * mesh + 0.25 * hiss * (0.5 + 0.5 * brush)
        self._next_sample = n0 + n
        return (amp * tone + robot.electronics_hiss_level * hiss).astype(np.float32)
