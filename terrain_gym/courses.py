"""Courses: sequences of terrain patches laid along a path, named or seeded-random.

A course is given as a list of :class:`Segment` (terrain, length, turn at its start). It is
built into axis-aligned rectangular :class:`Patch` objects, each one "location" with its own
drawn parameters and surface profile, and a centre-line path (polyline) that the controller
follows. A 90 degree turn gives the previous patch an extra square of side ``width_m`` (the
corner), and the next patch starts at that square's edge, so patches never overlap or leave gaps.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import numpy.typing as npt

from terrain_gym.arguments import check_seed
from terrain_gym.controller import Polyline
from terrain_gym.profiles import generate_profile
from terrain_gym.terrains import (
    OFF_COURSE,
    TERRAIN_NAMES,
    PatchParams,
    sample_patch_params,
    terrain_index,
)

GRID_M = 0.02
"""Physics heightfield spacing; segment lengths and the width snap to it so patches tile exactly."""

COURSE_WIDTH_M = 1.6
"""Patch width across the path, the default everywhere (the generator's datasets are all 1.6 m wide)."""

COURSE_WIDTH_RANGE_M = (0.8, 20.0)
"""Widths a course may have: the robot is 0.381 m wide, and 20 m keeps a patch's heightfield small."""


def check_course_width(width_m: Any, name: str = "width_m") -> float:
    """``width_m`` as a float, or ``ValueError`` naming ``name`` and the range."""
    lo, hi = COURSE_WIDTH_RANGE_M
    if isinstance(width_m, bool) or not isinstance(width_m, (int, float, np.integer, np.floating)) or not (
            math.isfinite(width_m) and lo <= width_m <= hi):
        raise ValueError(f"{name} must be a number of metres in [{lo:g}, {hi:g}] (the robot is 0.381 m wide; the "
                         f"default is {COURSE_WIDTH_M} m), got {width_m!r}")
    return float(width_m)


PROFILE_RESOLUTION_M = 0.005
"""Surface-profile spacing (5 mm): fine enough for plank seams and slab joints in the audio."""

MIN_SEGMENT_M = 0.6
"""Shortest segment: longer than the robot (0.455 m), so a patch can hold both axles' contacts."""

MAX_SEGMENT_M = 100.0

ALLOWED_TURNS_DEG = (-90.0, 0.0, 90.0)


@dataclass(frozen=True)
class Segment:
    """One stretch of a course.

    Attributes
    ----------
    terrain : class name (see :data:`terrain_gym.terrains.TERRAIN_NAMES`).
    length_m : length along the path, metres (snapped to :data:`GRID_M`).
    turn_deg : turn of the path where the segment starts: -90 (right), 0 or +90 (left).
    """

    terrain: str
    length_m: float
    turn_deg: float = 0.0


@dataclass(frozen=True)
class Patch:
    """One rectangular terrain patch (one "location") of a built course."""

    index: int
    terrain: str
    location_id: str
    x_min: float
    x_max: float
    y_min: float
    y_max: float
    heading_rad: float
    params: PatchParams
    profile_seed: int

    @property
    def terrain_index(self) -> int:
        return terrain_index(self.terrain)

    @property
    def center_xy(self) -> tuple[float, float]:
        return (0.5 * (self.x_min + self.x_max), 0.5 * (self.y_min + self.y_max))

    @property
    def size_xy(self) -> tuple[float, float]:
        return (self.x_max - self.x_min, self.y_max - self.y_min)


NAMED_COURSES: Mapping[str, tuple[Segment, ...]] = {
    # Every class once, in the paper's order, 3 m each.
    "all_terrains": tuple(Segment(name, 3.0) for name in TERRAIN_NAMES),
    # A campus walk: road and yard outside, a lawn and a gravel path round the corner, then
    # into a building (wood, linoleum, carpet) and out again onto paving.
    "campus": (
        Segment("asphalt", 4.0),
        Segment("paving", 3.0),
        Segment("cobble", 3.0),
        Segment("mowed_grass", 3.0, turn_deg=90.0),
        Segment("offroad", 3.0),
        Segment("grass_medium_high", 2.5),
        Segment("paving", 2.0, turn_deg=-90.0),
        Segment("wood", 3.0),
        Segment("linoleum", 3.0),
        Segment("carpet", 3.0),
        Segment("linoleum", 2.0),
        Segment("asphalt", 3.0, turn_deg=-90.0),
    ),
}


def _parse_segment(item: Any, position: int) -> Segment:
    where = f"course segment {position}"
    if isinstance(item, Segment):
        raw: Mapping[str, Any] = {"terrain": item.terrain, "length_m": item.length_m, "turn_deg": item.turn_deg}
    elif isinstance(item, Mapping):
        raw = item
    elif isinstance(item, (tuple, list)) and len(item) in (2, 3):
        raw = dict(zip(("terrain", "length_m", "turn_deg"), item))
    else:
        raise ValueError(
            f"{where}: expected a mapping {{'terrain', 'length_m', 'turn_deg'}} or a "
            f"(terrain, length_m[, turn_deg]) tuple, got {item!r}"
        )
    unknown = set(raw) - {"terrain", "length_m", "turn_deg"}
    if unknown or "terrain" not in raw or "length_m" not in raw:
        raise ValueError(
            f"{where}: needs keys 'terrain' and 'length_m' (optional 'turn_deg'); "
            f"got keys {sorted(raw)}"
        )
    terrain = raw["terrain"]
    if not isinstance(terrain, str):
        raise ValueError(f"{where}: terrain must be a string, got {terrain!r}")
    try:
        terrain_index(terrain)
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None
    numbers = (raw["length_m"], raw.get("turn_deg", 0.0))
    if any(isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) for v in numbers):
        # float() would read True as 1 m and "2" as 2 m
        raise ValueError(f"{where}: length_m and turn_deg must be numbers, got {dict(raw)!r}")
    length, turn = float(numbers[0]), float(numbers[1])
    if not math.isfinite(length) or not MIN_SEGMENT_M <= length <= MAX_SEGMENT_M:
        raise ValueError(
            f"{where}: length_m={raw['length_m']!r} must be a finite number in "
            f"[{MIN_SEGMENT_M}, {MAX_SEGMENT_M}] m"
        )
    if turn not in ALLOWED_TURNS_DEG:
        raise ValueError(f"{where}: turn_deg={raw.get('turn_deg')!r} must be one of -90, 0, 90")
    return Segment(terrain, length, turn)


def parse_segments(definition: Iterable[Any]) -> tuple[Segment, ...]:
    """Validate a course definition (segments, mappings or tuples, or a course file's object form
    ``{"segments": [...]}``) and return its segments."""
    if isinstance(definition, Mapping) and set(definition) == {"segments"}:  # its keys were read as segments
        definition = definition["segments"]
    if isinstance(definition, (str, bytes)) or not isinstance(definition, Iterable):
        raise ValueError(f"a course definition must be a list of segments, got {definition!r}")
    segments = tuple(_parse_segment(item, i) for i, item in enumerate(definition))
    if not segments:
        raise ValueError("a course definition needs at least one segment")
    if segments[0].turn_deg != 0.0:
        raise ValueError("course segment 0: the first segment cannot turn (turn_deg must be 0)")
    return segments


def random_segments(
    rng: np.random.Generator,
    n_segments: int = 9,
    length_range_m: tuple[float, float] = (2.0, 5.0),
    turn_probability: float = 0.0,
) -> tuple[Segment, ...]:
    """Draw a random course: classes without immediate repeats, uniform lengths, optional turns.

    Turns alternate left and right so that the course never folds back onto itself.
    """
    if n_segments < 1:
        raise ValueError(f"n_segments must be at least 1, got {n_segments}")
    lo, hi = length_range_m
    if not (MIN_SEGMENT_M <= lo <= hi <= MAX_SEGMENT_M):
        raise ValueError(f"length_range_m {length_range_m} must lie within [{MIN_SEGMENT_M}, {MAX_SEGMENT_M}] m")
    segments: list[Segment] = []
    previous = -1
    next_turn = 90.0
    for i in range(n_segments):
        choices = [k for k in range(len(TERRAIN_NAMES)) if k != previous]
        k = int(rng.choice(choices))
        length = float(rng.uniform(lo, hi))
        turn = 0.0
        if i > 0 and rng.random() < turn_probability:
            turn, next_turn = next_turn, -next_turn
        segments.append(Segment(TERRAIN_NAMES[k], length, turn))
        previous = k
    return tuple(segments)


def course_definition(course: str | Path | Iterable[Any]) -> tuple[str, tuple[Segment, ...]]:
    """Resolve ``course`` (a named course, a JSON file of segments, or segments) to segments.

    A string is a named course if there is one of that name, else a file if it ends in ``.json``
    or names an existing file (of any suffix)."""
    if isinstance(course, Path) or (isinstance(course, str) and course not in NAMED_COURSES
                                    and (course.endswith(".json") or Path(course).is_file())):
        path = Path(course)
        try:
            # utf-8-sig: a byte-order mark (Notepad, PowerShell 5's Out-File) was "not valid JSON", and
            # the locale's encoding read the file on Windows
            data = json.loads(path.read_text(encoding="utf-8-sig"))
        except FileNotFoundError:
            raise ValueError(f"course file {str(path)!r} does not exist") from None
        except OSError as err:  # a folder, an unreadable file: was a bare "[Errno 21] Is a directory", exit 1
            raise ValueError(f"course file {str(path)!r} cannot be read ({err.strerror or err}); give a JSON file "
                             "of segments") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"course file {str(path)!r} is not valid JSON: {err}") from None
        if isinstance(data, Mapping):
            if not isinstance(data.get("segments"), list):  # its keys would be read as segments
                held = (f"its \"segments\" is {data['segments']!r:.40}, not a list" if "segments" in data
                        else f"got keys {sorted(data)}")  # {"segments": 5} read as if the key were missing
                raise ValueError(f"course file {str(path)!r}: an object needs a \"segments\" list, {held}; "
                                 "or give the list of segments itself")
            if set(data) != {"segments"}:  # a "name" or "seed" there would be ignored silently
                raise ValueError(f"course file {str(path)!r}: an object holds only \"segments\", got also "
                                 f"{sorted(set(data) - {'segments'})}; the course is named after the file, and "
                                 "its seed is make_course's seed (the environment's course_seed)")
            data = data["segments"]
        try:
            return path.stem, _within_reach(parse_segments(data))
        except ValueError as err:
            raise ValueError(f"course file {str(path)!r}: {err}") from None
    if isinstance(course, str):
        if course not in NAMED_COURSES:
            raise ValueError(
                f"unknown course {course!r}; choose one of: {', '.join(NAMED_COURSES)}, "
                "'random', or a .json file of segments"
            )
        return course, NAMED_COURSES[course]
    return "custom", _within_reach(parse_segments(course))


MAX_COURSE_M = 1_000.0
"""Longest course a course file or a definition may lay (m). The simulator builds the whole
ground at once, about 6 MB of memory a metre (PyBullet's 2 cm heightfields and the 5 mm
profiles: two 50 m patches took 745 MB): 1 km is about 6 GB, where a 2 KB file of 100 m
segments had asked for tens of gigabytes."""


def _within_reach(segments: tuple[Segment, ...]) -> tuple[Segment, ...]:
    total = sum(s.length_m for s in segments)
    if total > MAX_COURSE_M:
        raise ValueError(f"the course is {total:,.0f} m long, beyond the {MAX_COURSE_M:,.0f} m a course may lay "
                         f"(its ground takes about 6 MB of memory a metre); split it into several courses")
    return segments


def _snap(value: float) -> float:
    return max(1, round(value / GRID_M)) * GRID_M


class Course:
    """A built course: patches with drawn parameters, a path, and lazily generated profiles.

    Parameters
    ----------
    segments : the course definition (validated with :func:`parse_segments`).
    rng : generator for the per-patch parameters and profile seeds.
    name : used in location ids (``"{name}/{patch index}"``).
    width_m : patch width across the path (snapped to :data:`GRID_M`).
    """

    def __init__(
        self,
        segments: Sequence[Any],
        rng: np.random.Generator,
        name: str = "custom",
        width_m: float = COURSE_WIDTH_M,
    ) -> None:
        check_course_width(width_m)
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy Generator, e.g. np.random.default_rng(0), got {type(rng).__name__}; "
                            "or use make_course(..., seed=0)")
        self.name = name
        self.segments = parse_segments(segments)
        self.width_m = _snap(width_m)
        self._profiles: dict[int, np.ndarray] = {}
        self.patches, self.path_xy = self._layout(rng)
        self._check_no_overlap()
        bounds = np.array([[p.x_min, p.x_max, p.y_min, p.y_max] for p in self.patches])
        self._bounds = bounds

    # -- construction -------------------------------------------------------------------
    def _layout(self, rng: np.random.Generator) -> tuple[tuple[Patch, ...], np.ndarray]:
        half = self.width_m / 2.0
        cursor = np.zeros(2)
        heading = 0.0
        waypoints = [cursor.copy()]
        rects: list[list[float]] = []  # [start_x, start_y, length, heading]
        for k, seg in enumerate(self.segments):
            length = _snap(seg.length_m)
            if seg.turn_deg != 0.0:
                d_prev = np.array([math.cos(heading), math.sin(heading)])
                rects[-1][2] += self.width_m  # the corner square belongs to the previous patch
                corner = cursor + half * d_prev
                waypoints.append(corner)
                heading = (heading + math.radians(seg.turn_deg)) % (2 * math.pi)
                d_new = np.array([math.cos(heading), math.sin(heading)])
                cursor = corner + half * d_new
            d = np.array([math.cos(heading), math.sin(heading)])
            rects.append([cursor[0], cursor[1], length, heading])
            cursor = cursor + length * d
        waypoints.append(cursor.copy())

        patches = []
        for k, (sx, sy, length, heading) in enumerate(rects):
            seg = self.segments[k]
            d = np.array([math.cos(heading), math.sin(heading)])
            n = np.array([-d[1], d[0]])
            start = np.array([sx, sy])
            corners = np.array([start + a * d + b * n for a in (0.0, length) for b in (-half, half)])
            x_min, y_min = np.round(corners.min(axis=0) / GRID_M) * GRID_M
            x_max, y_max = np.round(corners.max(axis=0) / GRID_M) * GRID_M
            params = sample_patch_params(seg.terrain, rng)
            patches.append(
                Patch(
                    index=k,
                    terrain=seg.terrain,
                    location_id=f"{self.name}/{k}",
                    x_min=float(x_min), x_max=float(x_max), y_min=float(y_min), y_max=float(y_max),
                    heading_rad=float(round(heading / (math.pi / 2)) % 4 * (math.pi / 2)),
                    params=params,
                    profile_seed=int(rng.integers(0, 2**63 - 1)),
                )
            )
        return tuple(patches), np.array(waypoints)

    def _check_no_overlap(self) -> None:
        eps = 1e-6
        for a in self.patches:
            for b in self.patches[a.index + 1 :]:
                if (a.x_min < b.x_max - eps and b.x_min < a.x_max - eps
                        and a.y_min < b.y_max - eps and b.y_min < a.y_max - eps):
                    raise ValueError(
                        f"malformed course: segment {b.index} ({b.terrain}) overlaps segment "
                        f"{a.index} ({a.terrain}); change the turns or lengths so the path "
                        "does not cross itself"
                    )

    # -- queries --------------------------------------------------------------------------
    @cached_property
    def polyline(self) -> Polyline:
        return Polyline(self.path_xy)

    @property
    def path_length_m(self) -> float:
        return self.polyline.length_m

    def patch_at(self, xy: npt.ArrayLike) -> np.ndarray:
        """Index of the patch containing each point, ``-1`` outside the course.

        ``xy`` has shape ``(..., 2)``; the result has shape ``(...)``. Points on a shared edge
        belong to the later patch (the one the robot is entering).
        """
        pts = np.asarray(xy, dtype=float)
        if pts.ndim == 0 or pts.shape[-1] != 2:  # x's and y's as rows, (2, n): read as points, silently
            hint = "; these look like x's and y's as rows: pass their transpose, xy.T" if pts.ndim == 2 \
                and pts.shape[0] == 2 else ""
            raise ValueError(f"points must have shape (..., 2), one (x, y) per row, got shape {pts.shape}{hint} "
                             "(np.column_stack([x, y]) makes them from x's and y's)")
        x, y = pts[..., 0, None], pts[..., 1, None]
        b = self._bounds
        inside = (x >= b[:, 0]) & (x <= b[:, 1]) & (y >= b[:, 2]) & (y <= b[:, 3])
        last = inside.shape[-1] - 1 - np.argmax(inside[..., ::-1], axis=-1)
        return np.where(inside.any(axis=-1), last, -1)

    def terrain_at(self, xy: npt.ArrayLike) -> np.ndarray:
        """Class index under each point (shape ``(...)``), :data:`OFF_COURSE` outside."""
        idx = self.patch_at(xy)
        table = np.array([p.terrain_index for p in self.patches] + [OFF_COURSE])
        return table[idx]

    def profile(self, patch_index: int) -> np.ndarray:
        """World-aligned surface heights of a patch, metres, shape ``(n_x, n_y)``.

        Sample ``[i, j]`` lies at ``(x_min + i * PROFILE_RESOLUTION_M, y_min + j * ...)``.
        Generated from the patch's own seed on first use, then cached.
        """
        cached = self._profiles.get(patch_index)
        if cached is not None:
            return cached
        if not (isinstance(patch_index, (int, np.integer)) and 0 <= patch_index < len(self.patches)):
            raise IndexError(f"patch_index must be 0 to {len(self.patches) - 1} (the course's patches), got {patch_index!r}")
        patch = self.patches[patch_index]
        quarter = int(round(patch.heading_rad / (math.pi / 2))) % 4
        along, across = (patch.size_xy if quarter % 2 == 0 else patch.size_xy[::-1])
        local = generate_profile(
            patch.terrain, patch.params.profile_params, along, across, PROFILE_RESOLUTION_M,
            np.random.default_rng(patch.profile_seed),
        )
        # local[u, v]: u along the heading, v to its left. Rotate into world (x, y) axes.
        world = np.rot90(local, k=quarter)
        world = np.ascontiguousarray(world, dtype=np.float32)
        self._profiles[patch_index] = world
        return world

    def height_at(self, xy: npt.ArrayLike) -> np.ndarray:
        """Surface height (m) under each point ``(n, 2)``, bilinear in the patch profile; 0 off the course."""
        pts = np.atleast_2d(np.asarray(xy, dtype=float))
        return self.heights_on(self.patch_at(pts), pts[:, 0], pts[:, 1])

    def heights_on(self, patch: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Surface height (m) at points ``(x, y)`` known to lie on patches ``patch`` (-1: off the
        course, height 0): bilinear on the 5 mm world grid. Shapes ``(n,)``."""
        h = np.zeros(len(patch))
        if len(patch) == 0:
            return h
        res = PROFILE_RESOLUTION_M
        uniform = bool((patch == patch[0]).all())  # usually all points lie on one patch
        for k in ([patch[0]] if uniform else np.unique(patch)):
            if k < 0:
                continue
            sel = slice(None) if uniform else patch == k
            p = self.patches[int(k)]
            grid = self.profile(int(k))
            fx = np.clip((x[sel] - p.x_min) / res, 0.0, grid.shape[0] - 1.000001)
            fy = np.clip((y[sel] - p.y_min) / res, 0.0, grid.shape[1] - 1.000001)
            ix, iy = fx.astype(np.intp), fy.astype(np.intp)
            tx, ty = fx - ix, fy - iy
            h00, h01 = grid[ix, iy], grid[ix, iy + 1]
            h10, h11 = grid[ix + 1, iy], grid[ix + 1, iy + 1]
            h[sel] = (h00 + (h01 - h00) * ty) * (1.0 - tx) + (h10 + (h11 - h10) * ty) * tx
        return h

    def progress(self, xy: np.ndarray) -> float:
        """Arc length (m) of the path point nearest to ``xy``."""
        return self.polyline.project(float(xy[0]), float(xy[1]))


def make_course(
    course: str | Path | Iterable[Any] = "all_terrains",
    seed: int | None = 0,
    width_m: float = COURSE_WIDTH_M,
    n_random_segments: int = 9,
    name: str | None = None,
) -> Course:
    """Build a named course, a JSON-defined one, explicit segments, or ``"random"``.

    The seed draws each patch's parameters and surface, and for ``"random"`` the layout too.
    ``name`` names a course given as segments (default ``"custom"``; a named course and a file
    take their own name, the file's stem); its location ids are ``"{name}-s{seed}/{patch}"``.
    ``seed=None`` draws a fresh seed, which the name then holds, so that the course can be rebuilt.
    """
    if seed is None:  # every such course was named "X-sNone": other courses, one name and one set of location ids
        seed = int(np.random.default_rng().integers(2**31))
    check_seed(seed)
    rng = np.random.default_rng(seed)
    if isinstance(course, str) and course == "random":
        own_name, segments = "random", random_segments(rng, n_segments=n_random_segments)
    else:
        own_name, segments = course_definition(course)
    if name is not None and own_name != "custom":
        raise ValueError(f"name={name!r} names a course given as segments; course {course!r} has its own name")
    name = f"{own_name if name is None else name}-s{seed}"
    width_m = check_course_width(width_m)  # an argument's error, not the course file's
    try:
        return Course(segments, rng, name=name, width_m=width_m)
    except ValueError as err:  # a layout that crosses itself: name the file, as the environment does
        if isinstance(course, Path) or (isinstance(course, str) and course not in (*NAMED_COURSES, "random")):
            raise ValueError(f"course file {str(course)!r}: {err}") from None
        raise
