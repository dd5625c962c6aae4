"""Per-physics-step contact snapshots and the trace they form (the physics-to-audio contract: the renderer reads nothing else).

A :class:`ContactTrace` is a struct of arrays, one row per physics step; wheel arrays have a
second axis of length 2 (left, right). It is what the audio renderer consumes, so it holds
everything a wheel-terrain sound depends on: normal force, rolling and ground speed, slip, the
contact point (to sample the surface profile there) and the terrain and patch under it.
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from terrain_gym.fileio import atomic_path

N_WHEELS = 2
WHEEL_NAMES = ("left", "right")

# name -> (per-step shape, dtype); the single place the trace layout is defined.
TRACE_LAYOUT: dict[str, tuple[tuple[int, ...], Any]] = {
    "time_s": ((), np.float64),
    "commanded_speed_mps": ((), np.float64),
    "base_position_m": ((3,), np.float64),
    "base_orientation_xyzw": ((4,), np.float64),
    "base_linear_velocity_mps": ((3,), np.float64),
    "base_angular_velocity_radps": ((3,), np.float64),
    "base_linear_acceleration_mps2": ((3,), np.float64),
    "normal_force_n": ((N_WHEELS,), np.float64),
    "slip_velocity_mps": ((N_WHEELS,), np.float64),
    "lateral_slip_mps": ((N_WHEELS,), np.float64),
    "wheel_angular_speed_radps": ((N_WHEELS,), np.float64),
    "rolling_speed_mps": ((N_WHEELS,), np.float64),
    "ground_speed_mps": ((N_WHEELS,), np.float64),
    "motor_torque_nm": ((N_WHEELS,), np.float64),
    "contact_position_m": ((N_WHEELS, 3), np.float64),
    "in_contact": ((N_WHEELS,), np.bool_),
    "terrain_index": ((N_WHEELS,), np.int16),
    "patch_index": ((N_WHEELS,), np.int16),
}

_FLOAT_FIELDS = tuple(name for name, (_, dtype) in TRACE_LAYOUT.items() if dtype is np.float64)


@dataclass(frozen=True)
class ContactTrace:
    """Snapshots of ``n`` consecutive physics steps.

    Attributes (``n`` rows each; wheel axis 0 = left, 1 = right)
    ----------
    time_s : simulated time at the end of the step.
    commanded_speed_mps : rate-limited speed command in force during the step.
    base_position_m, base_orientation_xyzw : chassis pose (world frame).
    base_linear_velocity_mps, base_angular_velocity_radps : chassis twist (world frame).
    base_linear_acceleration_mps2 : IMU acceleration, the finite difference of the chassis
        velocity over the step (world frame, gravity excluded).
    normal_force_n : total contact normal force on the wheel.
    slip_velocity_mps : longitudinal slip, ``rolling_speed - ground_speed`` (positive: the rim
        ahead of the ground, spinning when driving forward; a stopped wheel on a robot rolling
        back reads positive too).
    lateral_slip_mps : wheel-centre velocity along the axle (side slip; positive to the robot's
        left, its body +y).
    wheel_angular_speed_radps : joint speed; positive drives forward.
    rolling_speed_mps : rim speed ``omega * r``.
    ground_speed_mps : wheel-centre velocity along the wheel's heading.
    motor_torque_nm : torque the motor applied at the joint.
    contact_position_m : force-weighted contact point (the point below the wheel centre when
        airborne).
    in_contact : whether the wheel touched the ground during the step.
    terrain_index : class under the contact point (-1 off the course).
    patch_index : patch under the contact point (-1 off the course).
    """

    time_s: np.ndarray
    commanded_speed_mps: np.ndarray
    base_position_m: np.ndarray
    base_orientation_xyzw: np.ndarray
    base_linear_velocity_mps: np.ndarray
    base_angular_velocity_radps: np.ndarray
    base_linear_acceleration_mps2: np.ndarray
    normal_force_n: np.ndarray
    slip_velocity_mps: np.ndarray
    lateral_slip_mps: np.ndarray
    wheel_angular_speed_radps: np.ndarray
    rolling_speed_mps: np.ndarray
    ground_speed_mps: np.ndarray
    motor_torque_nm: np.ndarray
    contact_position_m: np.ndarray
    in_contact: np.ndarray
    terrain_index: np.ndarray
    patch_index: np.ndarray

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    def __getitem__(self, index: int | slice | np.ndarray | Sequence[int]) -> "ContactTrace":
        """Rows ``index`` (a slice, a boolean/integer mask, or one row's number) as a new trace."""
        if isinstance(index, tuple):  # numpy reads a tuple as one index per axis, not as rows
            index = list(index)
        elif isinstance(index, (bool, np.bool_)) or (isinstance(index, np.ndarray) and index.ndim == 0
                                                       and index.dtype == np.bool_):
            # numpy reads a lone bool as a new axis: trace[True] held (1, n, ...) arrays
            raise TypeError(f"a trace's rows are chosen by a slice, a mask of {len(self)} bools, row numbers "
                            f"or one row's number, not by the bool {index!r}")
        elif isinstance(index, (int, np.integer)) or (isinstance(index, np.ndarray) and index.ndim == 0
                                                      and index.dtype.kind in "iu"):
            index = [int(index)]  # a trace of that one row: trace[5] gave scalars, whose len() raised IndexError
        return ContactTrace(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def check_finite(self) -> None:
        """Raise ``ValueError`` naming the first field and row that holds NaN or infinity (a
        hand-made or damaged trace; physics gives finite values): the renderer would turn it
        into NaN audio."""
        for name in _FLOAT_FIELDS:
            values = getattr(self, name)
            bad = ~np.isfinite(values)
            if bad.any():
                row = int(np.argwhere(bad)[0][0])
                raise ValueError(f"trace field {name!r} is not finite at row {row} (t = {float(self.time_s[row]):.4f} s): "
                                 f"{values[row].tolist()}; a trace must hold finite numbers")

    def as_dict(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def concatenate(cls, traces: Sequence["ContactTrace"]) -> "ContactTrace":
        if not traces:
            return empty_trace()
        return cls(**{name: np.concatenate([getattr(t, name) for t in traces]) for name in TRACE_LAYOUT})

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the trace as an ``.npz`` (atomically: temporary file, then rename).

        Uncompressed: physics doubles compress by only a sixth, and deflating them took a
        twentieth of the dataset generator's time.
        """
        with atomic_path(path) as tmp, open(tmp, "wb") as handle:
            np.savez(handle, **self.as_dict())  # type: ignore[arg-type]  # numpy's stub reads a name as allow_pickle=

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "ContactTrace":
        """Read a trace written by :meth:`save`; a file of another kind raises ``ValueError``."""
        if Path(path).is_file() and not zipfile.is_zipfile(path):  # numpy would say "pickled data: allow_pickle"
            raise ValueError(f"{path}: not a contact trace (not an .npz archive; traces are written by "
                             "ContactTrace.save, `terrain-gym drive --save-trace` and the dataset generator)")
        try:
            data = np.load(path)
        except (OSError, ValueError) as err:
            raise ValueError(f"{path}: cannot read a contact trace ({err})") from None
        with data:
            missing = set(TRACE_LAYOUT) - set(data.files)
            if missing:
                raise ValueError(f"{path}: not a contact trace, missing arrays {sorted(missing)}")
            return cls(**{name: data[name] for name in TRACE_LAYOUT})


def empty_trace() -> ContactTrace:
    return ContactTrace(**{n: np.zeros((0, *s), dtype=d) for n, (s, d) in TRACE_LAYOUT.items()})


def _column_slices() -> dict[str, tuple[slice, tuple[int, ...], Any]]:
    out, offset = {}, 0
    for name, (shape, dtype) in TRACE_LAYOUT.items():
        width = int(np.prod(shape)) if shape else 1
        out[name] = (slice(offset, offset + width), shape, dtype)
        offset += width
    return out


COLUMNS = _column_slices()
ROW_WIDTH = sum(s.stop - s.start for s, _, _ in COLUMNS.values())
"""A snapshot row is a flat tuple of ``ROW_WIDTH`` numbers, fields in ``TRACE_LAYOUT`` order."""


class TraceBuffer:
    """Row storage the simulator appends one flat tuple per physics step to.

    Appending a tuple costs a fraction of a microsecond; the conversion into arrays happens
    once per :meth:`drain`, not once per step.
    """

    def __init__(self) -> None:
        self._rows: list[tuple[float, ...]] = []

    def __len__(self) -> int:
        return len(self._rows)

    def append(self, row: tuple[float, ...]) -> None:
        self._rows.append(row)

    def to_trace(self) -> ContactTrace:
        if not self._rows:
            return empty_trace()
        table = np.array(self._rows, dtype=np.float64)
        if table.shape[1] != ROW_WIDTH:
            raise AssertionError(f"snapshot rows have {table.shape[1]} values, expected {ROW_WIDTH}")
        n = table.shape[0]
        return ContactTrace(**{
            name: table[:, cols].reshape(n, *shape).astype(dtype, copy=True)
            for name, (cols, shape, dtype) in COLUMNS.items()
        })

    def drain(self) -> ContactTrace:
        """Return the rows written so far and empty the buffer."""
        trace = self.to_trace()
        self._rows = []
        return trace
