"""What the robot's own sensors report over one environment step: IMU vibration, slip, power.

The same measurements feed the environment's observation, its ``physics`` reward and
``terrain-gym calibrate``, so a calibrated cost and a measured cost are the same quantity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, sosfilt, sosfilt_zi

from terrain_gym.drive import IMU_BANDWIDTH_HZ
from terrain_gym.terrains import OFF_COURSE, TERRAIN_NAMES
from terrain_gym.trace import ContactTrace


class VibrationSensor:
    """Causal IMU: vertical acceleration through the IMU's 44 Hz low-pass, RMS per step.

    Causal (``sosfilt`` with carried state), unlike :func:`terrain_gym.drive.terrain_stats`'
    zero-phase offline filter, because an agent only knows the past.
    """

    def __init__(self, physics_hz: float) -> None:
        self._sos = butter(4, IMU_BANDWIDTH_HZ, fs=physics_hz, output="sos")
        self.reset()

    def reset(self) -> None:
        self._zi = sosfilt_zi(self._sos) * 0.0

    def __call__(self, trace: ContactTrace) -> float:
        if len(trace) == 0:
            return 0.0
        az, self._zi = sosfilt(self._sos, trace.base_linear_acceleration_mps2[:, 2], zi=self._zi)
        return float(np.sqrt(np.mean(az * az)))


@dataclass(frozen=True)
class StepMeasurement:
    """Physics of one step (a clip's worth of physics steps).

    speed_mps : mean forward speed of the chassis (mean of the wheels' ground speeds).
    slip_mps : mean absolute longitudinal slip of the two wheels.
    vibration_mps2 : RMS of the IMU's low-passed vertical acceleration.
    energy_j : mechanical work of the two motors, the integral of ``|torque * omega|``.
    terrain : majority true class under the wheels (-1 off the course).
    terrain_per_wheel : majority true class under each wheel.
    off_course : fraction of rows with a wheel off every patch.
    """

    speed_mps: float
    slip_mps: float
    vibration_mps2: float
    energy_j: float
    terrain: int
    terrain_per_wheel: tuple[int, int]
    off_course: float


def _majority(labels: np.ndarray) -> int:
    counts = np.bincount(labels.ravel() + 1, minlength=len(TERRAIN_NAMES) + 1)  # +1: OFF_COURSE -> 0
    return int(np.argmax(counts)) - 1


def measure_step(trace: ContactTrace, vibration: VibrationSensor, dt_s: float) -> StepMeasurement:
    """Summarise the trace rows of one step (``dt_s``: physics step length)."""
    if len(trace) == 0:
        raise ValueError("a step needs at least one physics step of trace")
    vib = vibration(trace)
    power = np.abs(trace.motor_torque_nm * trace.wheel_angular_speed_radps).sum(axis=1)
    return StepMeasurement(
        speed_mps=float(np.mean(trace.ground_speed_mps)),
        slip_mps=float(np.mean(np.abs(trace.slip_velocity_mps))),
        vibration_mps2=vib,
        energy_j=float(power.sum() * dt_s),
        terrain=_majority(trace.terrain_index),
        terrain_per_wheel=(_majority(trace.terrain_index[:, 0]), _majority(trace.terrain_index[:, 1])),
        off_course=float(np.mean(np.any(trace.terrain_index == OFF_COURSE, axis=1))),
    )
