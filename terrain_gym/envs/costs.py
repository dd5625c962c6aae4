"""Reward weights, each terrain's cost of a speed, and ``terrain-gym calibrate`` that measures it.

The ``belief`` and ``oracle`` reward modes cannot read the physics of the step: they look up
what a speed costs on a terrain in a :class:`CostTable`, measured in the simulator by
:func:`calibrate` with the very sensors the ``physics`` mode reads (:mod:`.measure`).
"""

from __future__ import annotations

import json
import math
import numbers
import os
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np

from terrain_gym.arguments import check_number
from terrain_gym.courses import MAX_SEGMENT_M, MIN_SEGMENT_M, Segment, make_course
from terrain_gym.envs.measure import VibrationSensor, measure_step
from terrain_gym.fileio import write_json
from terrain_gym.resources import assets_path
from terrain_gym.simulator import SimConfig, TerrainSimulator
from terrain_gym.terrains import TERRAIN_NAMES

STEP_S = 0.2
"""Length of one environment step (one 200 ms clip, the paper's DCNN-ST clip)."""

STUCK_WINDOW_S = 3.0
STUCK_FRACTION = 0.5
MOVING_MPS = 0.1


class StuckDetector:
    """Bogged down: over the last 3 s the robot was asked to move (mean command >= 0.1 m/s) but
    made less than half the commanded speed. A window, not a threshold on one step, because a
    bogging robot lurches (it climbs out of its rut and digs in again) rather than stopping."""

    def __init__(self) -> None:
        self._n = int(round(STUCK_WINDOW_S / STEP_S))
        self.reset()

    def reset(self) -> None:
        self._speeds: deque[float] = deque(maxlen=self._n)
        self._commands: deque[float] = deque(maxlen=self._n)

    def update(self, speed_mps: float, command_mps: float) -> bool:
        self._speeds.append(speed_mps)
        self._commands.append(command_mps)
        if len(self._speeds) < self._n:
            return False
        command = sum(self._commands) / self._n
        return command >= MOVING_MPS and sum(self._speeds) / self._n < STUCK_FRACTION * command


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (per step: ``reward = sum of the info["reward_terms"]``).

    progress : per metre gained along the path.
    time : per second elapsed. With ``progress`` it makes a course's return ``L - time * T``:
        0.3 per s makes 0.3 m/s (a cautious walk) the break-even speed, so dawdling costs.
    vibration_limit_mps2 : IMU RMS the robot tolerates. 2 m/s^2 is about the ISO 2631-1
        "uncomfortable" band (1.25-2.5 m/s^2) and what our robot reaches on asphalt near 0.8 m/s.
    vibration : per (m/s^2 over the limit) per second. Above 1 per m/s^2 the cost of speed grows
        faster than the progress it buys on every terrain, so the best speed is the safe speed.
    slip : per (m/s of mean longitudinal slip) per second: spinning wheels wear tyres and dig.
    energy : per joule of motor work (0.01: a few percent of the progress term at 1 m/s).
    stuck : one-off penalty when the robot bogs down (about 20 m of progress).
    speed_limits_mps : the site's speed zones, ``(terrain, m/s)`` pairs: a rule, not physics.
        Indoor floors (wood, linoleum, carpet) are where people walk, so robots keep to a slow
        walk there (the kind of zone buildings set for robots; 0.5 m/s is our choice). The IMU cannot
        tell wood and linoleum from outdoor paving (the same vibration at every speed, see the
        cost table), so only a robot that hears the terrain can keep the limit indoors and
        still drive paving at its safe 1.0 m/s. ``()``: no zones (the physics-only task of ``-v0``).
    zone : per (m/s of measured speed over the zone's limit) per second. Exceeding a limit
        ``v`` by ``dv`` saves ``time * dv / v^2`` per metre and costs ``zone * dv / v``: above
        0.6 (at 0.5 m/s) it never pays; 2 makes it clearly not pay.
    """

    progress: float = 1.0
    time: float = 0.3
    vibration_limit_mps2: float = 2.0
    vibration: float = 1.0
    slip: float = 5.0
    energy: float = 0.01
    stuck: float = 20.0
    speed_limits_mps: tuple[tuple[str, float], ...] = (("wood", 0.5), ("linoleum", 0.5), ("carpet", 0.5))
    zone: float = 2.0

    def __post_init__(self) -> None:
        for name in ("progress", "time", "vibration_limit_mps2", "vibration", "slip", "energy", "stuck", "zone"):
            # a NaN weight makes every reward NaN, a string fails mid-episode
            check_number(getattr(self, name), f"RewardWeights.{name}")
        limits = self.speed_limits_mps
        if isinstance(limits, Mapping):  # {"wood": 0.5}, JSON's natural form
            limits = tuple(limits.items())
        forms = ("(terrain, m/s) pairs or a {terrain: m/s} mapping, e.g. [[\"wood\", 0.5]] or {\"wood\": 0.5} "
                 f"(terrains: {', '.join(TERRAIN_NAMES)})")
        if isinstance(limits, (str, bytes)) or not isinstance(limits, Iterable):
            raise ValueError(f"speed_limits_mps takes {forms}; got {limits!r}")
        pairs: list[tuple[str, float]] = []
        for item in limits:
            if isinstance(item, (str, bytes)) or not isinstance(item, Sequence) or len(item) != 2 or item[0] not in TERRAIN_NAMES:
                raise ValueError(f"speed_limits_mps takes {forms}; got {item!r} in it")
            value = item[1]
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (math.isfinite(value) and value > 0):
                raise ValueError(f"the speed limit on {item[0]} must be a positive number of m/s, got {value!r}")
            if any(item[0] == name for name, _ in pairs):  # dict() would keep the last one silently
                raise ValueError(f"speed_limits_mps gives {item[0]} twice; give each terrain one limit")
            pairs.append((item[0], float(value)))
        # In the classes' order: the same zones compare (and hash) equal however they were listed.
        pairs.sort(key=lambda pair: TERRAIN_NAMES.index(pair[0]))
        object.__setattr__(self, "speed_limits_mps", tuple(pairs))

    def speed_limit_per_class(self, classes: Sequence[str] = TERRAIN_NAMES) -> np.ndarray:
        """Each class's zone speed limit, m/s (``inf`` where there is none)."""
        limits = dict(self.speed_limits_mps)
        return np.array([float(limits.get(name, math.inf)) for name in classes])


PHYSICS_ONLY_WEIGHTS = RewardWeights(speed_limits_mps=())
"""The reward of ``TerrainGym/SpeedAdapt-v0``: physics costs only, no speed zones."""


@dataclass(frozen=True)
class CostTable:
    """Per-terrain physics measured at a grid of constant speeds (``terrain-gym calibrate``).

    ``vibration_mps2[k, j]`` (mean of the per-step RMS), ``vibration_std_mps2[k, j]`` (its
    step-to-step spread), ``slip_mps[k, j]``, ``stuck_rate[k, j]``: terrain ``k`` at
    ``speeds_mps[j]``; ``safe_speed_mps[k]``: the highest grid speed whose vibration stays under
    the limit by one spread (mean + std <= limit: a speed whose mean sits at the limit exceeds
    it on half the steps) and that never got stuck.
    """

    speeds_mps: np.ndarray
    vibration_mps2: np.ndarray
    slip_mps: np.ndarray
    stuck_rate: np.ndarray
    safe_speed_mps: np.ndarray
    vibration_std_mps2: np.ndarray
    classes: tuple[str, ...] = TERRAIN_NAMES
    vibration_limit_mps2: float = RewardWeights.vibration_limit_mps2
    meta: tuple[tuple[str, object], ...] = ()

    def __post_init__(self) -> None:
        n, m = len(self.classes), len(self.speeds_mps)
        for name in ("vibration_mps2", "vibration_std_mps2", "slip_mps", "stuck_rate"):
            if np.shape(getattr(self, name)) != (n, m):
                raise ValueError(f"cost table {name} must have shape ({n}, {m}), got {np.shape(getattr(self, name))}")
        if np.shape(self.safe_speed_mps) != (n,):
            raise ValueError(f"cost table safe_speed_mps must have shape ({n},), got {np.shape(self.safe_speed_mps)}")
        if not np.all(np.isfinite(self.speeds_mps)) or np.any(np.diff(self.speeds_mps) <= 0) or m < 1:
            raise ValueError("cost table speeds must be finite and increase")
        for name in ("vibration_mps2", "vibration_std_mps2", "slip_mps", "stuck_rate", "safe_speed_mps"):
            values = np.asarray(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(values)) or np.any(values < 0):  # would make every reward NaN or odd
                raise ValueError(f"cost table {name} must hold finite values >= 0")
        if np.any(np.asarray(self.stuck_rate) > 1):
            raise ValueError("cost table stuck_rate is a share of runs, in [0, 1]")
        if not (math.isfinite(self.vibration_limit_mps2) and self.vibration_limit_mps2 > 0):
            raise ValueError(f"cost table vibration_limit_mps2 must be positive, got {self.vibration_limit_mps2}")

    def _interp(self, table: np.ndarray, speed_mps: float) -> np.ndarray:
        return np.array([np.interp(speed_mps, self.speeds_mps, row) for row in table])

    def expected(self, speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
        """Vibration RMS and slip of every terrain at ``speed_mps`` (linear interpolation; held
        at the first and last calibrated speed outside them)."""
        if not (isinstance(speed_mps, (int, float, np.floating, np.integer)) and math.isfinite(speed_mps)):
            raise ValueError(f"speed_mps must be a finite speed in m/s, got {speed_mps!r}")
        return self._interp(self.vibration_mps2, speed_mps), self._interp(self.slip_mps, speed_mps)

    # -- files -----------------------------------------------------------------------------
    def to_json(self) -> dict:
        return {
            "format": "terrain-gym cost table v1",
            "classes": list(self.classes),
            "speeds_mps": [float(v) for v in self.speeds_mps],
            "vibration_limit_mps2": self.vibration_limit_mps2,
            "terrains": {
                name: {
                    "vibration_mps2": [round(float(v), 5) for v in self.vibration_mps2[k]],
                    "vibration_std_mps2": [round(float(v), 5) for v in self.vibration_std_mps2[k]],
                    "slip_mps": [round(float(v), 5) for v in self.slip_mps[k]],
                    "stuck_rate": [round(float(v), 5) for v in self.stuck_rate[k]],
                    "safe_speed_mps": float(self.safe_speed_mps[k]),
                }
                for k, name in enumerate(self.classes)
            },
            "meta": dict(self.meta),
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        write_json(path, self.to_json())

    @classmethod
    def load(cls, path: str | os.PathLike[str] | None = None) -> "CostTable":
        """Load a table written by :meth:`save`; ``None``: the shipped calibration."""
        if path is None:
            text = assets_path("calibration", "cost_table.json").read_text()
            where = "the shipped cost table"
        else:
            try:
                text = Path(path).read_text()
            except FileNotFoundError:
                raise FileNotFoundError(f"cost table {path} does not exist; write one with "
                                        "`terrain-gym calibrate --out PATH`") from None
            except (IsADirectoryError, UnicodeDecodeError) as exc:
                raise ValueError(f"cost table {path} is not a JSON file ({type(exc).__name__}); give the file "
                                 "`terrain-gym calibrate --out PATH` wrote") from None
            where = str(path)
        try:
            data = json.loads(text)
            if not isinstance(data, dict) or not isinstance(data.get("meta", {}), dict):
                raise ValueError("not a JSON object with a 'meta' object")
            if data.get("format") != "terrain-gym cost table v1":
                raise ValueError("not a terrain-gym cost table")
            classes = tuple(data["classes"])
            rows = [data["terrains"][name] for name in classes]
            table = cls(
                speeds_mps=np.asarray(data["speeds_mps"], dtype=float),
                vibration_mps2=np.array([r["vibration_mps2"] for r in rows], dtype=float),
                slip_mps=np.array([r["slip_mps"] for r in rows], dtype=float),
                stuck_rate=np.array([r["stuck_rate"] for r in rows], dtype=float),
                safe_speed_mps=np.array([r["safe_speed_mps"] for r in rows], dtype=float),
                vibration_std_mps2=np.array([r["vibration_std_mps2"] for r in rows], dtype=float),
                classes=classes,
                vibration_limit_mps2=float(data["vibration_limit_mps2"]),
                meta=tuple(sorted(data.get("meta", {}).items())),
            )
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{where} is not a valid cost table ({exc}); "
                             "write one with `terrain-gym calibrate --out PATH`") from None
        if classes != TERRAIN_NAMES:
            raise ValueError(f"{where} is calibrated for classes {classes}, not {TERRAIN_NAMES}")
        return table


CALIBRATE_ENTRY_S = 0.6
"""calibrate measures a patch's steps from this long after both wheels are on it (past the entry
bump and the speed ramp) until the drive finishes."""


def _drive_once(terrain: str, speed: float, seed: int, config: SimConfig,
                length_m: float) -> tuple[list[float], list[float], bool]:
    """Constant-speed run over ``length_m`` of ``terrain``: per-step vibration and slip on it."""
    course = make_course([Segment("asphalt", 1.0), Segment(terrain, length_m)], seed=seed)
    k = TERRAIN_NAMES.index(terrain)
    sensor = VibrationSensor(config.physics_hz)
    steps = int(round(STEP_S * config.physics_hz))
    vib: list[float] = []
    slip: list[float] = []
    stuck = StuckDetector()
    with TerrainSimulator(course, config, camera=False) as sim:
        sim.set_target_speed(speed)
        limit_s = 1.0 / speed + length_m / speed * 3.0 + 5.0
        entered_s = None
        while sim.time_s < limit_s and not sim.finished:
            sim.step(steps)
            m = measure_step(sim.drain_trace(), sensor, config.dt_s)
            if stuck.update(m.speed_mps, speed):
                return vib, slip, True
            if m.terrain == k and all(w == k for w in m.terrain_per_wheel):
                entered_s = sim.time_s if entered_s is None else entered_s
                if sim.time_s - entered_s >= CALIBRATE_ENTRY_S:  # after the entry bump and the speed ramp
                    vib.append(m.vibration_mps2)
                    slip.append(m.slip_mps)
    return vib, slip, False


def calibrate(
    speeds_mps: Sequence[float] = tuple(np.round(np.arange(0.2, 1.21, 0.1), 2)),
    seeds: Sequence[int] = (0, 1, 2),
    length_m: float = 5.0,
    config: SimConfig | None = None,
    weights: RewardWeights = RewardWeights(),
    on_progress: Callable[[int, int], None] | None = None,
) -> CostTable:
    """Measure every terrain at every speed on ``len(seeds)`` patches (``length_m`` each)."""
    from terrain_gym.envs.speed_adapt import ENV_SIM_CONFIG  # the environment's physics

    config = config or ENV_SIM_CONFIG
    speeds = np.asarray(sorted(float(v) for v in speeds_mps))
    if speeds.size < 2 or speeds[0] <= 0 or speeds[-1] > config.max_speed_mps:
        raise ValueError(f"calibrate needs at least two speeds in (0, {config.max_speed_mps}] m/s, got {speeds_mps}")
    if np.unique(speeds).size < speeds.size:  # the table needs increasing speeds: refused at the end before, all run
        twice = sorted({float(v) for v in speeds if np.count_nonzero(speeds == v) > 1})
        raise ValueError(f"calibrate's speeds (--speeds) must differ, got {', '.join(f'{v:g}' for v in twice)} m/s "
                         "more than once; give each speed once")
    check_number(length_m, "calibrate's patch length length_m (--length)", MIN_SEGMENT_M, MAX_SEGMENT_M)
    if not seeds:
        raise ValueError("calibrate needs at least one seed")
    shape = (len(TERRAIN_NAMES), len(speeds))
    vib, vib_std, slip, stuck = np.zeros(shape), np.zeros(shape), np.zeros(shape), np.zeros(shape)
    total, done = shape[0] * shape[1] * len(seeds), 0
    for k, terrain in enumerate(TERRAIN_NAMES):
        for j, v in enumerate(speeds):
            v_all, s_all, n_stuck = [], [], 0
            for seed in seeds:
                a, b, was_stuck = _drive_once(terrain, float(v), int(seed), config, length_m)
                if not a and not was_stuck:  # too short a patch: its cell took the slower speed's figures, silently
                    raise ValueError(
                        f"calibrate's patch length length_m (--length) {length_m:g} m is too short at {v:g} m/s: "
                        f"no step of {terrain} (seed {seed}) was measured, as the steps count from "
                        f"{CALIBRATE_ENTRY_S:g} s after both wheels are on the patch until the drive's finish; "
                        "give a longer --length (5 m by default) or slower --speeds")
                v_all += a
                s_all += b
                n_stuck += was_stuck
                done += 1
                if on_progress is not None:
                    on_progress(done, total)
            vib[k, j] = float(np.mean(v_all)) if v_all else math.nan
            vib_std[k, j] = float(np.std(v_all)) if v_all else math.nan
            slip[k, j] = float(np.mean(s_all)) if s_all else math.nan
            stuck[k, j] = n_stuck / len(seeds)
    for table in (vib, vib_std, slip):  # a terrain that bogged at every try: carry the last measurement on
        for row in table:
            for j in range(len(row)):
                if math.isnan(row[j]):
                    row[j] = row[j - 1] if j > 0 and not math.isnan(row[j - 1]) else 0.0
    ok = (vib + vib_std <= weights.vibration_limit_mps2) & (stuck == 0)
    safe = np.array([speeds[np.flatnonzero(r)[-1]] if r.any() else speeds[0] for r in ok])
    meta = (("config", {k: v for k, v in asdict(config).items() if k != "pursuit"}),
            ("length_m", length_m), ("seeds", [int(s) for s in seeds]))
    return CostTable(speeds, vib, slip, stuck, safe, vib_std, vibration_limit_mps2=weights.vibration_limit_mps2,
                     meta=meta)
