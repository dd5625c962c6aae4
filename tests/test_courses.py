"""Courses and the terrain catalogue: layout, validation, per-patch variation."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from terrain_gym.courses import GRID_M, NAMED_COURSES, Course, make_course, parse_segments, random_segments
from terrain_gym.terrains import (
    PHYSICS_PARAMS,
    TERRAIN_NAMES,
    TERRAINS,
    sample_patch_params,
    terrain_index,
)


def test_catalogue_order_and_documented_ranges():
    assert TERRAIN_NAMES == ("asphalt", "mowed_grass", "grass_medium_high", "paving", "cobble",
                             "offroad", "wood", "linoleum", "carpet")
    for name, spec in TERRAINS.items():
        assert spec.index == TERRAIN_NAMES.index(name)
        assert set(spec.physics) == set(PHYSICS_PARAMS)
        for key, rng in {**spec.physics, **spec.profile}.items():
            assert rng.low <= rng.high and rng.reason.strip(), (name, key)
    assert [TERRAINS[n].indoor for n in TERRAIN_NAMES] == [False] * 6 + [True] * 3


def test_catalogue_orders_physics_as_the_terrains_do():
    mid = {n: {k: 0.5 * (r.low + r.high) for k, r in TERRAINS[n].physics.items()} for n in TERRAIN_NAMES}
    assert mid["linoleum"]["lateral_friction"] == min(m["lateral_friction"] for m in mid.values())
    assert mid["carpet"]["rolling_resistance"] > 4 * mid["linoleum"]["rolling_resistance"]
    assert mid["grass_medium_high"]["rolling_resistance"] > mid["mowed_grass"]["rolling_resistance"]
    assert mid["wood"]["restitution"] > mid["carpet"]["restitution"]


def test_patch_parameters_vary_within_ranges():
    rng = np.random.default_rng(0)
    draws = [sample_patch_params("cobble", rng) for _ in range(50)]
    spec = TERRAINS["cobble"]
    for key in PHYSICS_PARAMS:
        values = np.array([getattr(d, key) for d in draws])
        r = spec.physics[key]
        assert np.all((values >= r.low) & (values <= r.high))
        if r.high > r.low:
            assert values.std() > 0.1 * (r.high - r.low)


def test_unknown_terrain_is_named_with_the_choices():
    with pytest.raises(ValueError, match=r"unknown terrain 'lava'.*asphalt.*carpet"):
        terrain_index("lava")
    with pytest.raises(ValueError, match="segment 1: unknown terrain 'lava'"):
        Course([("asphalt", 2.0), ("lava", 2.0)], np.random.default_rng(0))


@pytest.mark.parametrize(
    "definition, message",
    [
        ([], "at least one segment"),
        ("asphalt", "list of segments"),
        ([("asphalt",)], "expected a mapping"),
        ([{"terrain": "asphalt"}], "needs keys"),
        ([{"terrain": "asphalt", "length_m": 3, "colour": "red"}], "needs keys"),
        ([("asphalt", -2.0)], "length_m"),
        ([("asphalt", math.nan)], "length_m"),
        ([("asphalt", "long")], "must be numbers"),
        ([("asphalt", "2")], "must be numbers"),  # float() would read it as 2 m
        ([{"terrain": "wood", "length_m": True}], "must be numbers"),  # and this as 1 m
        ([("asphalt", 3.0), ("wood", 3.0, 45)], "turn_deg"),
        ([("asphalt", 3.0, 90)], "first segment cannot turn"),
        ([(3, 3.0)], "terrain must be a string"),
    ],
)
def test_malformed_course_definitions_raise_clear_errors(definition, message):
    with pytest.raises(ValueError, match=message):
        parse_segments(definition)


def test_self_overlapping_course_is_refused():
    loop = [("asphalt", 2.0), ("wood", 2.0, 90), ("paving", 1.0, 90), ("carpet", 3.0, 90)]
    with pytest.raises(ValueError, match="overlaps"):
        Course(loop, np.random.default_rng(0))


def test_unknown_course_name_and_bad_json(tmp_path):
    with pytest.raises(ValueError, match="unknown course 'moon'.*all_terrains.*campus"):
        make_course("moon")
    with pytest.raises(ValueError, match="does not exist"):
        make_course(str(tmp_path / "missing.json"))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        make_course(str(bad))
    bad.write_bytes(b"\xff\xfe")  # not UTF-8: the file is named too
    with pytest.raises(ValueError, match="course file .*bad.json' is not valid JSON"):
        make_course(str(bad))
    bad.write_text(json.dumps({"segs": []}))  # the keys were read as segments
    with pytest.raises(ValueError, match=r"an object needs a \"segments\" list, got keys \['segs'\]"):
        make_course(str(bad))
    bad.write_text(json.dumps({"segments": 5}))  # read as if the key were missing
    with pytest.raises(ValueError, match=r"an object needs a \"segments\" list, its \"segments\" is 5, not a list"):
        make_course(str(bad))
    bad.write_text(json.dumps([["asphalt", 2.0], ["wood", 0.6, 90], ["cobble", 0.6, 90], ["carpet", 3.0, 90]]))
    with pytest.raises(ValueError, match=r"course file '.*bad\.json': malformed course: segment 3"):
        make_course(str(bad))  # drive's course: the file was not named (the environment named it)
    with pytest.raises(ValueError, match=r"^width_m must be"):  # an argument's error is not the file's
        make_course(str(bad), width_m=50)
    bad.write_text(json.dumps({"segments": [{"terrain": "wood", "length_m": 2.0}], "name": "x", "seed": 3}))
    with pytest.raises(ValueError, match=r"bad.json': an object holds only \"segments\", got also \['name', 'seed'\]"):
        make_course(str(bad))
    for empty in ([], {"segments": []}):  # the file is named with what is wrong in it
        bad.write_text(json.dumps(empty))
        with pytest.raises(ValueError, match="course file .*bad.json': a course definition needs at least one"):
            make_course(str(bad))
    good = tmp_path / "mine.json"
    good.write_text(json.dumps({"segments": [{"terrain": "wood", "length_m": 2.0}]}))
    assert [p.terrain for p in make_course(str(good)).patches] == ["wood"]
    # A byte-order mark (Notepad, PowerShell 5's Out-File -Encoding utf8) was "not valid JSON".
    good.write_bytes(b"\xef\xbb\xbf" + json.dumps([["cobble", 2.0]]).encode())
    assert [p.terrain for p in make_course(str(good)).patches] == ["cobble"]
    # A 2 KB file of 100 m segments asked for tens of gigabytes at the first reset (6 MB a metre).
    bad.write_text(json.dumps([{"terrain": "wood", "length_m": 100.0, "turn_deg": 0}] * 11))
    with pytest.raises(ValueError, match=r"bad.json': the course is 1,100 m long, beyond the 1,000 m a course may lay"):
        make_course(str(bad))
    with pytest.raises(ValueError, match=r"^the course is 1,100 m long, .*split it into several courses"):
        make_course([("wood", 100.0)] * 11)
    assert len(make_course([("wood", 100.0)] * 10, seed=0).patches) == 10  # up to 1 km (its ground is made at reset)


def test_segments_can_be_named_and_named_courses_keep_their_name(tmp_path):
    mine = make_course([("wood", 2.0)], seed=4, name="lab")
    assert mine.name == "lab-s4" and make_course([("wood", 2.0)], seed=4).name == "custom-s4"
    assert [p.params for p in mine.patches] == [p.params for p in make_course([("wood", 2.0)], seed=4).patches]
    (tmp_path / "hall.json").write_text(json.dumps([["wood", 2.0]]))
    for named in ("campus", "random", str(tmp_path / "hall.json")):
        with pytest.raises(ValueError, match="names a course given as segments; course .* has its own name"):
            make_course(named, name="lab")


@pytest.mark.parametrize("width_m", [1.6, 3.0])
def test_patches_tile_the_course_without_gaps_or_overlaps(width_m):
    course = make_course("campus", seed=0, width_m=width_m)
    assert course.width_m == width_m
    # Random points of the strip within 44 % of the width of the centre line, turns included:
    # each lies inside exactly one patch, and the patches' areas add up to the strip's.
    rng = np.random.default_rng(0)
    s = rng.uniform(0.0, course.path_length_m, 4000)
    offsets = rng.uniform(-0.44 * width_m, 0.44 * width_m, 4000)
    pts = []
    for v, off in zip(s, offsets):
        a, b = (np.asarray(course.polyline.point_at(min(max(u, 0.0), course.path_length_m))) for u in (v - 0.01, v + 0.01))
        d = (b - a) / np.linalg.norm(b - a)  # the path's direction here (either leg at a corner)
        pts.append(np.asarray(course.polyline.point_at(v)) + off * np.array([-d[1], d[0]]))
    pts = np.array(pts)
    bounds = np.array([[p.x_min, p.x_max, p.y_min, p.y_max] for p in course.patches])
    inside = ((pts[:, 0, None] > bounds[:, 0]) & (pts[:, 0, None] < bounds[:, 1])
              & (pts[:, 1, None] > bounds[:, 2]) & (pts[:, 1, None] < bounds[:, 3]))
    assert np.all(inside.sum(axis=1) == 1)
    assert np.array_equal(course.patch_at(pts), np.argmax(inside, axis=1))
    area = sum(p.size_xy[0] * p.size_xy[1] for p in course.patches)
    assert area == pytest.approx(course.width_m * course.path_length_m, rel=1e-9)  # the corners' squares included
    for p in course.patches:
        for value in (p.x_min, p.x_max, p.y_min, p.y_max):
            assert abs(value / GRID_M - round(value / GRID_M)) < 1e-6


def test_a_course_width_outside_its_range_is_refused_by_name():
    for bad in (0.5, 25.0, float("nan"), True, "2"):
        with pytest.raises(ValueError, match=r"width_m must be a number of metres in \[0.8, 20\].*got"):
            make_course("campus", width_m=bad)


def test_named_courses():
    all_t = make_course("all_terrains")
    assert [p.terrain for p in all_t.patches] == list(TERRAIN_NAMES)
    campus = make_course("campus")
    kinds = {TERRAINS[p.terrain].indoor for p in campus.patches}
    assert kinds == {True, False}
    assert len({p.location_id for p in campus.patches}) == len(campus.patches)
    assert set(NAMED_COURSES) == {"all_terrains", "campus"}


def test_random_courses_are_seeded():
    a = random_segments(np.random.default_rng(3))
    assert a == random_segments(np.random.default_rng(3))
    assert a != random_segments(np.random.default_rng(4))
    assert all(x.terrain != y.terrain for x, y in zip(a[:-1], a[1:]))
    assert make_course("random", seed=3).name == "random-s3"
    # seed=None draws a seed and names it (0.28.0: every such course was "random-sNone"), so the
    # course can be rebuilt from its name.
    drawn = make_course("random", seed=None)
    assert re.fullmatch(r"random-s\d+", drawn.name) and drawn.name != make_course("random", seed=None).name
    again = make_course("random", seed=int(drawn.name.split("-s")[1]))
    assert again.segments == drawn.segments and again.patches[0].params == drawn.patches[0].params


def test_points_must_be_rows_of_x_and_y():
    # x's and y's as rows, shape (2, n), were read as points without a word (0.28.0).
    course = make_course("all_terrains", seed=0)
    assert course.terrain_at([1.0, 0.0]) == course.terrain_at([[1.0, 0.0]])[0]
    with pytest.raises(ValueError, match=r"got shape \(2, 3\); these look like x's and y's as rows: pass their "
                                         r"transpose, xy\.T"):
        course.terrain_at([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"points must have shape \(\.\.\., 2\)"):
        course.height_at([1.0, 2.0, 3.0])


def test_same_seed_same_surfaces_other_seed_differs():
    a, b, c = (make_course("all_terrains", seed=s) for s in (1, 1, 2))
    assert np.array_equal(a.profile(4), b.profile(4))
    assert a.patches[4].params == b.patches[4].params
    assert not np.array_equal(a.profile(4), c.profile(4))


def test_profiles_are_rotated_into_world_axes():
    course = make_course("campus", seed=0)
    for p in course.patches:
        grid = course.profile(p.index)
        assert grid.shape == (round(p.size_xy[0] / 0.005) + 1, round(p.size_xy[1] / 0.005) + 1)
    # Wood seams run across the direction of travel: on a +y heading patch they are lines of
    # constant y, so height varies much more along y than along x.
    turned = [p for p in course.patches if abs(p.heading_rad - math.pi / 2) < 1e-9]
    assert turned
    wood = Course([("asphalt", 1.0), ("wood", 3.0, 90)], np.random.default_rng(0))
    g = wood.profile(1)
    assert np.abs(np.diff(g, axis=1)).mean() > 3 * np.abs(np.diff(g, axis=0)).mean()


def test_bad_seeds_generators_and_patch_indices_are_named():
    with pytest.raises(ValueError, match="seed must be a whole number >= 0"):
        make_course("campus", seed=-1)
    with pytest.raises(TypeError, match="rng must be a numpy Generator"):
        Course([("wood", 3.0)], 0)
    course = make_course("campus", seed=0)
    for index in (-1, len(course.patches)):  # -1 gave the last patch's profile silently
        with pytest.raises(IndexError, match="patch_index must be 0 to 11"):
            course.profile(index)
