"""Driving a course at a constant target speed, and per-terrain physics statistics."""

from __future__ import annotations

import math

from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np
from scipy.signal import butter, sosfiltfilt

from terrain_gym.arguments import is_real
from terrain_gym.courses import Course
from terrain_gym.simulator import SimConfig, TerrainSimulator, check_arriving_speed
from terrain_gym.terrains import TERRAIN_NAMES
from terrain_gym.trace import ContactTrace

IMU_BANDWIDTH_HZ = 44.0
"""Low-pass applied to the vertical acceleration before its RMS, as a MEMS IMU's digital filter
does (MPU-6050 DLPF setting 3: 44 Hz); it also removes the solver's step-to-step contact jitter."""

SETTLE_AFTER_ENTRY_S = 0.5
"""Rows within this time after the robot enters a terrain are left out of its statistics, so
the speed ramp and the boundary impact do not blur the terrain's steady-state figures."""


@dataclass(frozen=True)
class TerrainStats:
    """Steady-state figures of the robot on one terrain class (both wheels on it)."""

    terrain: str
    duration_s: float
    mean_speed_mps: float
    mean_abs_slip_mps: float
    slip_ratio: float
    vertical_acc_rms_mps2: float
    motor_effort_nm: float
    motor_power_w: float
    torque_ripple_nm: float

    def as_dict(self) -> dict[str, float | str]:
        return asdict(self)


def drive_course(
    course: Course,
    speed_mps: float,
    config: SimConfig | None = None,
    max_time_s: float | None = None,
    gui: bool = False,
    on_progress: Callable[[float], None] | None = None,
) -> ContactTrace:
    """Drive ``course`` at ``speed_mps`` from start to finish and return the contact trace.

    Stops when the robot reaches the end or after ``max_time_s`` (default: three times the
    nominal travel time plus 10 s). Without ``max_time_s`` the speed must be at least
    :data:`~terrain_gym.simulator.MIN_ARRIVING_SPEED_MPS` (0.05 m/s), as ``terrain-gym drive``'s
    ``--speed``; give ``max_time_s`` to drive slower or stand still. ``on_progress`` receives the
    fraction of the path done.
    """
    if not isinstance(course, Course):
        raise TypeError(f"drive_course takes a built Course (e.g. make_course({course!r})), got {type(course).__name__}")
    if max_time_s is not None and not (is_real(max_time_s, numpy=True) and math.isfinite(max_time_s) and max_time_s > 0):
        raise ValueError(f"max_time_s must be a positive number of seconds (or None), got {max_time_s!r}")
    if max_time_s is None:  # at 0 m/s, 1,630 s of a robot standing on all_terrains, returned as a drive
        check_arriving_speed(speed_mps, "a drive", "drive_course at", (config or SimConfig()).max_speed_mps,
                             "; give max_time_s= to drive slower or stand still for that long")
    with TerrainSimulator(course, config, gui=gui) as sim:
        sim.set_target_speed(speed_mps)
        limit = max_time_s if max_time_s is not None else 3.0 * course.path_length_m / max(speed_mps, 0.05) + 10.0
        chunk = max(1, int(round(0.25 * sim.config.physics_hz)))
        # Counted in steps, not against time_s: its sum of 1/240 s steps fell short of 1.0 s, and
        # max_time_s=1.0 drove 1.25 s (to the next whole chunk after the limit, at best).
        left = max(1, round(limit * sim.config.physics_hz))
        pieces = []
        while left > 0 and not sim.finished:
            sim.step(min(chunk, left))
            left -= min(chunk, left)
            pieces.append(sim.drain_trace())
            if on_progress is not None:
                on_progress(min(1.0, sim.progress_m() / course.path_length_m))
        return ContactTrace.concatenate(pieces)


def _runs(flags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Starts and stops (exclusive) of the runs of True in boolean ``flags``."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flags.astype(np.int8), [0]])))
    return edges[::2], edges[1::2]


def _drop_run_starts(flags: np.ndarray, skip: int) -> np.ndarray:
    """Copy of boolean ``flags`` with the first ``skip`` rows of every run of True cleared."""
    out = np.zeros_like(flags)
    for start, stop in zip(*_runs(flags)):
        out[start + skip : stop] = True
    return out


def steady_mask(trace: ContactTrace, terrain: int, settle_s: float = SETTLE_AFTER_ENTRY_S) -> np.ndarray:
    """Rows with both wheels on ``terrain``, at least ``settle_s`` after entering it and after
    the last change of the commanded speed (the controller's ramp)."""
    if len(trace) < 2:
        return np.zeros(len(trace), dtype=bool)
    skip = int(round(settle_s / float(np.median(np.diff(trace.time_s)))))
    both = np.all(trace.terrain_index == terrain, axis=1)
    cruising = np.concatenate([[False], np.diff(trace.commanded_speed_mps) == 0.0])
    return _drop_run_starts(both, skip) & _drop_run_starts(cruising, skip)


def terrain_stats(trace: ContactTrace, settle_s: float = SETTLE_AFTER_ENTRY_S) -> list[TerrainStats]:
    """Per-terrain statistics over the steady rows of ``trace``, in catalogue order.

    Mean speed is the chassis' horizontal speed; slip is ``|omega r - v|`` per wheel; the
    vertical-acceleration RMS is taken about its mean after the IMU's low-pass
    (:data:`IMU_BANDWIDTH_HZ`); motor effort is the mean drive torque per wheel (signed: what
    overcomes rolling resistance, slopes and bumps), motor power the mean of ``sum tau * omega``,
    and torque ripple the standard deviation of the torque.
    """
    out: list[TerrainStats] = []
    if len(trace) < 2:
        return out
    dt = float(np.median(np.diff(trace.time_s)))
    az_all = trace.base_linear_acceleration_mps2[:, 2]
    if len(trace) > 30:
        sos = butter(4, IMU_BANDWIDTH_HZ, fs=1.0 / dt, output="sos")
        az_all = sosfiltfilt(sos, az_all)
    for k, name in enumerate(TERRAIN_NAMES):
        m = steady_mask(trace, k, settle_s)
        if not m.any():
            continue
        speed = np.linalg.norm(trace.base_linear_velocity_mps[m, :2], axis=1)
        slip = np.abs(trace.slip_velocity_mps[m])
        rolling = np.abs(trace.rolling_speed_mps[m])
        az = az_all[m]
        torque = trace.motor_torque_nm[m]
        power = (torque * trace.wheel_angular_speed_radps[m]).sum(axis=1)
        out.append(
            TerrainStats(
                terrain=name,
                duration_s=float(m.sum() * dt),
                mean_speed_mps=float(speed.mean()),
                mean_abs_slip_mps=float(slip.mean()),
                slip_ratio=float(slip.sum() / max(rolling.sum(), 1e-9)),
                vertical_acc_rms_mps2=float(np.sqrt(np.mean((az - az.mean()) ** 2))),
                motor_effort_nm=float(torque.mean()),
                motor_power_w=float(power.mean()),
                torque_ripple_nm=float(torque.std()),
            )
        )
    return out


def left_out_terrains(course: Course, trace: ContactTrace, stats: list[TerrainStats],
                      settle_s: float = SETTLE_AFTER_ENTRY_S) -> dict[str, str]:
    """The course's terrains that :func:`terrain_stats` has no figures for, each with why: a
    patch too short (or too curved) for a steady stretch, or one the robot never had both wheels on."""
    shown = {s.terrain for s in stats}
    dt = float(np.median(np.diff(trace.time_s))) if len(trace) >= 2 else 0.0
    skip = round(settle_s / dt) if dt > 0 else 0  # the rows steady_mask drops after each entry
    out: dict[str, str] = {}
    for k in sorted({patch.terrain_index for patch in course.patches}):
        if TERRAIN_NAMES[k] in shown:
            continue
        starts, stops = _runs(np.all(trace.terrain_index == k, axis=1))
        rows = int(np.max(stops - starts)) if len(starts) else 0
        longest = rows * dt
        if rows == 0:
            why = "never under both wheels (the drive ended before it, or it is crossed at a turn)"
        elif rows <= skip:  # in rows, as steady_mask counts (3 rows of 0.1 s made 0.30000000000000027 s, over 0.3)
            why = (f"both wheels on it for at most {longest:.2f} s at a time; its figures need more than {settle_s:g} s "
                   "after entering it: a longer patch or a lower speed")
        else:  # long enough, but the controller's speed ramp lasted all the while
            why = (f"the speed was still ramping while on it ({longest:.2f} s at most); its figures need more than "
                   f"{settle_s:g} s of steady speed: a longer patch, or one later on the course")
        out[TERRAIN_NAMES[k]] = why
    return out


def format_stats_table(stats: list[TerrainStats]) -> str:
    """A fixed-width text table of :func:`terrain_stats` output."""
    header = (f"{'terrain':<18} {'time s':>7} {'speed m/s':>9} {'slip m/s':>9} {'slip %':>7} "
              f"{'acc_z RMS':>9} {'effort Nm':>9} {'power W':>8} {'ripple Nm':>9}")
    lines = [header, "-" * len(header)]
    for s in stats:
        lines.append(
            f"{s.terrain:<18} {s.duration_s:7.1f} {s.mean_speed_mps:9.3f} {s.mean_abs_slip_mps:9.4f} "
            f"{100 * s.slip_ratio:7.2f} {s.vertical_acc_rms_mps2:9.3f} {s.motor_effort_nm:9.3f} "
            f"{s.motor_power_w:8.2f} {s.torque_ripple_nm:9.3f}"
        )
    return "\n".join(lines)
