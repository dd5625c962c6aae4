"""From a contact trace (one row per physics step) to audio-rate control points, chunk-exactly.

Audio sample ``n`` lies at time ``n / SAMPLE_RATE`` on the trace's clock (the first physics
step after reset ends at ``dt``). Control points sit every :data:`CONTROL_HOP` samples; point
``j`` (time ``j * HOP / fs``) takes the physics values linearly interpolated between the two
trace rows around it, and the row-valued labels (terrain, patch, contact) of the later one.
Samples ``[j * HOP, (j + 1) * HOP)`` are rendered from points ``j`` and ``j + 1``, so a sample
is rendered only once the trace reaches the point after it.

Because every control value depends only on the two trace rows around it, and the wheel's
travelled distance is accumulated point by point with a carried total, feeding a trace in one
piece or in consecutive chunks gives bit-identical control points.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from terrain_gym.audio import SAMPLE_RATE
from terrain_gym.robot import robot_geometry
from terrain_gym.trace import N_WHEELS, ContactTrace

if TYPE_CHECKING:
    from terrain_gym.courses import Course

CONTROL_HOP = 21
"""Samples between control points (2.1 kHz control rate, 0.48 ms). 21 divides 441, so every
clip length of whole 10 ms (200 ms = 8,820 samples) ends on a control point."""

# Columns of the row matrix in ControlStream.push: time, then per wheel (left, right) speed,
# force, omega, torque, x, y (interpolated), then patch and terrain (held). Points add distance.
_LABELS = 13


@dataclass(frozen=True)
class ControlBlock:
    """Control points ``first_point .. first_point + n_points - 1`` (inclusive).

    The block renders samples ``[first_point * HOP, (first_point + n_points - 1) * HOP)``; its last
    point is the first point of the next block. Wheel arrays have shape ``(n_points, 2)``.

    Attributes
    ----------
    speed_mps : ground speed of each wheel (signed; positive forward).
    force_n : contact normal force (0 when airborne).
    omega_radps : wheel angular speed.
    torque_nm : motor torque.
    distance_m : distance each wheel has rolled since reset (integral of ``|speed|``).
    x_m, y_m : wheel centre in the ground plane (where the profile is sampled).
    patch_index, terrain_index : patch and class under the contact (-1 off the course).
    """

    first_point: int
    speed_mps: np.ndarray
    force_n: np.ndarray
    omega_radps: np.ndarray
    torque_nm: np.ndarray
    distance_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    patch_index: np.ndarray
    terrain_index: np.ndarray

    @property
    def n_points(self) -> int:
        return int(self.speed_mps.shape[0])

    @property
    def n_samples(self) -> int:
        return (self.n_points - 1) * CONTROL_HOP

    @property
    def first_sample(self) -> int:
        return self.first_point * CONTROL_HOP


def upsample(points: np.ndarray) -> np.ndarray:
    """Linear interpolation of control-point values to samples.

    ``points`` has shape ``(m, ...)``; the result has shape ``((m - 1) * HOP, ...)``, sample
    ``i * HOP + k`` being ``points[i] + (points[i + 1] - points[i]) * k / HOP``, in the
    dtype of ``points`` (pass float32 where float32 precision suffices: it is twice as fast).
    """
    if points.ndim > 1:  # column by column: broadcasting over a short last axis is slow
        flat = points.reshape(len(points), -1)
        cols = [upsample(np.ascontiguousarray(flat[:, i])) for i in range(flat.shape[1])]
        return np.stack(cols, axis=1).reshape((-1,) + points.shape[1:])
    start = points[:-1]
    if points.dtype.kind != "f":  # integers (float64 fractions) and the rest: the broadcast, as before
        frac = np.arange(CONTROL_HOP, dtype=points.dtype) / points.dtype.type(CONTROL_HOP)
        return (start[:, None] + (points[1:, None] - start[:, None]) * frac).reshape(-1)
    # Whole-length arrays rather than broadcasting (m - 1, 1) by (HOP,) (a short last axis: about
    # 1.7 times slower); the same products and sums (they commute exactly).
    out = np.repeat(points[1:] - start, CONTROL_HOP)
    m = len(start)
    out *= _tiled_fractions(m, points.dtype) if m <= _CACHED_POINTS else _fractions(m, points.dtype)
    out += np.repeat(start, CONTROL_HOP)
    return out


_CACHED_POINTS = 1 << 13
"""Blocks of at most this many points (about 3.9 s of audio) have their fractions cached; a
longer one (a whole trace rendered at once, each of another length) builds them, so that the
cache does not hold hundreds of megabytes after the render."""


def _fractions(m: int, dtype: np.dtype) -> np.ndarray:
    """``k / HOP`` for ``k = 0 .. HOP - 1``, repeated ``m`` times."""
    frac = np.arange(CONTROL_HOP, dtype=dtype) / dtype.type(CONTROL_HOP)
    return np.tile(frac, m)


@functools.lru_cache(maxsize=8)
def _tiled_fractions(m: int, dtype: np.dtype) -> np.ndarray:
    """:func:`_fractions`, cached (a renderer's blocks mostly have one length) and read-only."""
    tiled = _fractions(m, dtype)
    tiled.flags.writeable = False
    return tiled


def lerp(points: np.ndarray, frac: np.ndarray, dtype: type | None = None) -> np.ndarray:
    """Values between consecutive ``points`` (shape ``(m,)``) at fractions ``frac``: element
    ``i * len(frac) + k`` is ``points[i] + (points[i + 1] - points[i]) * frac[k]``, computed in
    the inputs' precision and stored as ``dtype`` (default: the inputs').

    For short ``frac`` (the wheel voice's 3 and 7 steps between its decimated points): one
    fraction at a time, because numpy's broadcasting over a last axis that short is about six
    times slower; the values are bit for bit those of the broadcast expression (tested).
    :func:`upsample` (21 steps) broadcasts, which is faster there.
    """
    start = points[:-1]
    step = points[1:] - start
    out = np.empty((len(start), len(frac)), dtype=dtype or np.result_type(points, frac))
    scaled = np.empty_like(step, dtype=np.result_type(step, frac))
    for k, f in enumerate(frac):
        np.multiply(step, f, out=scaled)
        np.add(start, scaled, out=out[:, k])
    return out.reshape(-1)


def hold(points: np.ndarray) -> np.ndarray:
    """Sample-and-hold of control-point values: sample ``i * HOP + k`` takes ``points[i]``."""
    return np.repeat(points[:-1], CONTROL_HOP, axis=0)


def _wheel_centres(trace: ContactTrace) -> dict[str, np.ndarray]:
    """Ground-plane position of each wheel centre, from the chassis pose, shape ``(n, 2)``.

    The profile is sampled under the wheel centres rather than at the solver's contact
    points: those jitter by millimetres from step to step, which would read as false edges.
    """
    geometry = robot_geometry()
    x, y, z, w = (trace.base_orientation_xyzw[:, i] for i in range(4))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    c, s = np.cos(yaw), np.sin(yaw)
    ahead = geometry.axle_ahead_m
    side = np.array([0.5, -0.5]) * geometry.track_m  # left, right
    base = trace.base_position_m
    return {
        "x_m": base[:, 0, None] + c[:, None] * ahead - s[:, None] * side,
        "y_m": base[:, 1, None] + s[:, None] * ahead + c[:, None] * side,
    }


class ControlStream:
    """Turns consecutive trace chunks into consecutive :class:`ControlBlock` objects."""

    def __init__(self, physics_hz: float = 240.0, sample_rate: int = SAMPLE_RATE) -> None:
        rate = int(round(physics_hz))
        if abs(rate - physics_hz) > 1e-9 or rate <= 0:
            raise ValueError(f"physics_hz must be a positive whole number of Hz, got {physics_hz}")
        self.physics_hz = rate
        self.sample_rate = sample_rate
        self.reset()

    def reset(self) -> None:
        self._last_row: np.ndarray | None = None
        self._last_point: np.ndarray | None = None
        self._next_point = 0

    def push(self, trace: ContactTrace) -> ControlBlock | None:
        """Add trace rows; return the control points they complete (``None`` if none yet)."""
        if len(trace) == 0:
            return None
        steps = trace.time_s * self.physics_hz
        step_index = np.round(steps)
        if np.any(np.abs(steps - step_index) > 1e-3):
            raise ValueError(
                f"trace times are not multiples of 1/{self.physics_hz} s; pass the simulator's "
                "physics_hz to the renderer"
            )
        # One matrix of row values (columns: see _COLUMNS), so each step below is one numpy call.
        centres = _wheel_centres(trace)
        rows = np.concatenate([
            step_index[:, None], trace.ground_speed_mps, trace.normal_force_n,
            trace.wheel_angular_speed_radps, trace.motor_torque_nm, centres["x_m"], centres["y_m"],
            trace.patch_index, trace.terrain_index,
        ], axis=1)
        if self._last_row is not None:
            if rows[0, 0] <= self._last_row[0, 0]:
                raise ValueError("trace chunks must follow each other in time; call reset() first")
            rows = np.concatenate([self._last_row, rows])
        self._last_row = rows[-1:]
        # Times in exact integer units of 1 / (physics_hz * sample_rate) s: a point's time is
        # j * HOP * physics_hz and a row's k * sample_rate, so comparisons never round.
        times = rows[:, 0].astype(np.int64) * self.sample_rate
        point_units = CONTROL_HOP * self.physics_hz
        last = int(times[-1] // point_units)  # last point the trace has reached
        first_new = self._next_point
        if last < first_new:
            return None
        t = np.arange(first_new, last + 1, dtype=np.int64) * point_units
        # Interpolate by hand: np.interp's rounding depends on its inputs' lengths, and the
        # values must not depend on how the trace was chunked.
        later = np.minimum(np.searchsorted(times, t, side="left"), len(times) - 1)
        earlier = np.maximum(later - 1, 0)
        span = times[later] - times[earlier]
        weight = np.where(span > 0, (t - times[earlier]) / np.where(span > 0, span, 1), 1.0)
        weight = np.clip(weight, 0.0, 1.0)[:, None]
        at_later = rows.take(later, axis=0)  # take: the rows of rows[later, ...], three times faster
        lo, hi = rows.take(earlier, axis=0)[:, 1:_LABELS], at_later[:, 1:_LABELS]
        physics = lo + (hi - lo) * weight
        labels = at_later[:, _LABELS:]
        # Travelled distance: trapezoid over the points, accumulated with the carried total.
        hop_s = CONTROL_HOP / self.sample_rate
        speeds = np.abs(physics[:, 0:2])
        prev = self._last_point
        if prev is None:
            increments = np.concatenate([np.zeros((1, N_WHEELS)), 0.5 * (speeds[1:] + speeds[:-1]) * hop_s])
            distance = np.cumsum(increments, axis=0)
        else:
            before = np.concatenate([np.abs(prev[:, 0:2]), speeds])
            increments = 0.5 * (before[1:] + before[:-1]) * hop_s
            distance = np.cumsum(np.concatenate([prev[:, -2:], increments]), axis=0)[1:]
        points = np.concatenate([physics, labels, distance], axis=1)
        first = first_new
        if prev is not None:  # the previous block's last point opens this block, unchanged
            points = np.concatenate([prev, points])
            first -= 1
        self._last_point = points[-1:]
        self._next_point = last + 1
        if len(points) < 2:
            return None
        labels_int = points[:, 12:16].astype(np.int64)
        return ControlBlock(
            first_point=first,
            speed_mps=points[:, 0:2], force_n=points[:, 2:4], omega_radps=points[:, 4:6],
            torque_nm=points[:, 6:8], x_m=points[:, 8:10], y_m=points[:, 10:12],
            patch_index=labels_int[:, 0:2], terrain_index=labels_int[:, 2:4],
            distance_m=points[:, 16:18],
        )


def path_heights(course: Course, trace: ContactTrace, physics_hz: float = 240.0) -> np.ndarray:
    """Surface height (m) under each wheel centre at every control point of ``trace``, shape
    ``(n_points, 2)``: what the procedural wheels read from the course's 5 mm profiles.

    Saved beside a generated episode's trace, it lets the trace be re-rendered without
    generating the profiles again (a quarter of the re-rendering time); the values are those
    the renderer would look up itself, so the audio is bit-identical either way.
    """
    block = ControlStream(physics_hz=physics_hz).push(trace)
    if block is None:
        return np.zeros((0, N_WHEELS))
    return np.stack([course.heights_on(block.patch_index[:, w], block.x_m[:, w], block.y_m[:, w])
                     for w in range(N_WHEELS)], axis=1)
