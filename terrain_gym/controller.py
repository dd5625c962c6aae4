"""Path following and differential-drive kinematics: pure functions of arrays.

The controller turns a target speed into two wheel angular-velocity commands: pure pursuit
(Coulter, CMU-RI-TR-92-01, 1992) steers along the course's centre line, a rate limit shapes the
speed, and the differential-drive inverse kinematics split the motion between the wheels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PursuitConfig:
    """Pure-pursuit settings.

    Attributes
    ----------
    lookahead_m : distance ahead on the path of the point steered at; 0.6 m (about 1.3 robot
        lengths) follows 1.6 m wide patches and rounds 90 degree corners without leaving them.
    max_yaw_rate_radps : cap on the commanded turn rate; the P3-DX turns at up to 300 deg/s,
        we keep well below to avoid skidding on low-friction floors.
    """

    lookahead_m: float = 0.6
    max_yaw_rate_radps: float = 2.0


def lookahead_point(path_xy: np.ndarray, cumulative_m: np.ndarray, s_m: float) -> np.ndarray:
    """Point at arc length ``s_m`` on the polyline (clamped to its ends). Shape ``(2,)``."""
    s = float(np.clip(s_m, 0.0, cumulative_m[-1]))
    k = int(np.clip(np.searchsorted(cumulative_m, s, side="right") - 1, 0, len(path_xy) - 2))
    seg = cumulative_m[k + 1] - cumulative_m[k]
    t = 0.0 if seg <= 0 else (s - cumulative_m[k]) / seg
    return path_xy[k] + t * (path_xy[k + 1] - path_xy[k])


def pursuit_curvature(position_xy: np.ndarray, yaw_rad: float, target_xy: np.ndarray) -> float:
    """Curvature (1/m) of the arc from the robot pose through ``target_xy`` (pure pursuit)."""
    dx, dy = target_xy[0] - position_xy[0], target_xy[1] - position_xy[1]
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    local_x, local_y = c * dx + s * dy, -s * dx + c * dy
    dist_sq = local_x * local_x + local_y * local_y
    if dist_sq < 1e-12:
        return 0.0
    return 2.0 * local_y / dist_sq


def rate_limit(current: float, target: float, max_rate: float, dt: float) -> float:
    """Move ``current`` towards ``target`` by at most ``max_rate * dt``."""
    step = max_rate * dt
    return current + float(np.clip(target - current, -step, step))


def wheel_speeds(
    linear_mps: float, yaw_rate_radps: float, track_m: float, wheel_radius_m: float
) -> tuple[float, float]:
    """Differential-drive inverse kinematics: (left, right) wheel angular speeds in rad/s."""
    half = 0.5 * track_m
    return (
        (linear_mps - yaw_rate_radps * half) / wheel_radius_m,
        (linear_mps + yaw_rate_radps * half) / wheel_radius_m,
    )
