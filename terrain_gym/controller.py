"""Path following and differential-drive kinematics: pure functions of arrays.

The controller turns a target speed into two wheel angular-velocity commands: pure pursuit
(Coulter, CMU-RI-TR-92-01, 1992) steers along the course's centre line, a rate limit shapes the
speed, and the differential-drive inverse kinematics split the motion between the wheels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from terrain_gym.arguments import check_number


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

    def __post_init__(self) -> None:
        for name, value in (("lookahead_m", self.lookahead_m), ("max_yaw_rate_radps", self.max_yaw_rate_radps)):
            # 0 or less steered at the robot's own position or turned it away from the path
            check_number(value, f"PursuitConfig.{name}", open_low=True, numpy=True)


class Polyline:
    """A path as plain-float waypoints, for per-step queries cheaper than small numpy calls.

    Parameters
    ----------
    points : waypoints, shape ``(k, 2)``, metres; ``k >= 2``.
    """

    def __init__(self, points: np.ndarray) -> None:
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
            raise ValueError(f"a path needs at least two (x, y) waypoints, got shape {pts.shape}")
        self.points = [tuple(map(float, p)) for p in pts]
        self.cumulative = [0.0]
        for (x0, y0), (x1, y1) in zip(self.points[:-1], self.points[1:]):
            self.cumulative.append(self.cumulative[-1] + math.hypot(x1 - x0, y1 - y0))

    @property
    def length_m(self) -> float:
        return self.cumulative[-1]

    def project(self, x: float, y: float) -> float:
        """Arc length (m) of the path point nearest to ``(x, y)``."""
        best_d, best_s = math.inf, 0.0
        for k in range(len(self.points) - 1):
            (x0, y0), (x1, y1) = self.points[k], self.points[k + 1]
            dx, dy = x1 - x0, y1 - y0
            seg_sq = dx * dx + dy * dy
            t = 0.0 if seg_sq <= 0.0 else min(1.0, max(0.0, ((x - x0) * dx + (y - y0) * dy) / seg_sq))
            px, py = x0 + t * dx - x, y0 + t * dy - y
            d = px * px + py * py
            if d < best_d:
                best_d, best_s = d, self.cumulative[k] + t * math.sqrt(seg_sq)
        return best_s

    def point_at(self, s_m: float) -> tuple[float, float]:
        """Point at arc length ``s_m`` (clamped to the path's ends)."""
        s = min(max(s_m, 0.0), self.length_m)
        k = 0
        while k < len(self.points) - 2 and self.cumulative[k + 1] < s:
            k += 1
        seg = self.cumulative[k + 1] - self.cumulative[k]
        t = 0.0 if seg <= 0.0 else (s - self.cumulative[k]) / seg
        (x0, y0), (x1, y1) = self.points[k], self.points[k + 1]
        return (x0 + t * (x1 - x0), y0 + t * (y1 - y0))


def pursuit_curvature(
    position_xy: tuple[float, float], yaw_rad: float, target_xy: tuple[float, float]
) -> float:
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
    return current + min(step, max(-step, target - current))


def wheel_speeds(
    linear_mps: float, yaw_rate_radps: float, track_m: float, wheel_radius_m: float
) -> tuple[float, float]:
    """Differential-drive inverse kinematics: (left, right) wheel angular speeds in rad/s."""
    half = 0.5 * track_m
    return (
        (linear_mps - yaw_rate_radps * half) / wheel_radius_m,
        (linear_mps + yaw_rate_radps * half) / wheel_radius_m,
    )
