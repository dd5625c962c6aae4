"""Behaviour of the PyBullet simulator: tracking, contact labels, terrain physics, isolation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pybullet
import pytest

from terrain_gym.courses import make_course
from terrain_gym.drive import terrain_stats
from terrain_gym.simulator import SimConfig, TerrainSimulator
from terrain_gym.terrains import TERRAIN_NAMES, terrain_index
from terrain_gym.trace import TRACE_LAYOUT

from conftest import single_patch


def _stats(trace):
    return {s.terrain: s for s in terrain_stats(trace)}


def test_speed_tracking_on_asphalt_within_5_percent():
    with TerrainSimulator(single_patch("asphalt", 8.0)) as sim:
        sim.set_target_speed(0.5)
        sim.run_for(2.5)  # 1 s ramp at 0.5 m/s^2, then settling
        sim.drain_trace()
        sim.run_for(3.0)
        trace = sim.drain_trace()
    speed = np.linalg.norm(trace.base_linear_velocity_mps[:, :2], axis=1)
    window = int(0.25 * sim.config.physics_hz)
    means = speed[: len(speed) // window * window].reshape(-1, window).mean(axis=1)
    assert np.all(np.abs(means - 0.5) <= 0.025), means


def test_recorded_terrain_matches_layout(all_terrains_drive):
    course, trace = all_terrains_drive
    touching = trace.in_contact
    x = trace.contact_position_m[..., 0]
    # all_terrains: class k spans x in [3k, 3k + 3) m; computed here from the layout alone.
    expected = np.clip(np.floor(x / 3.0), 0, 8).astype(int)
    inner = touching & (np.abs(x / 3.0 - np.round(x / 3.0)) > 0.01)
    assert inner.sum() > 0.9 * touching.size
    assert np.array_equal(trace.terrain_index[inner], expected[inner])
    # Every class is visited, in order; a label only steps back where the contact point
    # itself moves back across a boundary (within 3 cm of it).
    labels = trace.terrain_index[:, 0]
    first_visits = list(dict.fromkeys(labels.tolist()))
    assert first_visits == list(range(9))
    back = np.flatnonzero(np.diff(labels) < 0) + 1
    assert np.all(np.abs(x[back, 0] / 3.0 - np.round(x[back, 0] / 3.0)) * 3.0 < 0.03)


def test_wheels_on_different_patches_at_a_turn(campus_drive):
    course, trace = campus_drive
    left, right = trace.patch_index[:, 0], trace.patch_index[:, 1]
    split = (left != right) & (left >= 0) & (right >= 0) & trace.in_contact.all(axis=1)
    assert split.sum() > 10, "the turn should put the wheels on different patches for a while"
    for w in range(2):
        xy = trace.contact_position_m[split, w, :2]
        for (x, y), k in zip(xy, trace.patch_index[split, w]):
            p = course.patches[k]
            assert p.x_min <= x <= p.x_max and p.y_min <= y <= p.y_max
        terrain = trace.terrain_index[split, w]
        assert np.array_equal(terrain, [course.patches[k].terrain_index for k in trace.patch_index[split, w]])
    # Different patches under the two wheels: different terrains at least some of the time.
    assert np.any(trace.terrain_index[split, 0] != trace.terrain_index[split, 1])
    # The contact points sit where the wheels are: about half a track either side of the axle.
    centre = trace.contact_position_m[:, :, :2].mean(axis=1)
    spread = np.linalg.norm(trace.contact_position_m[:, 0, :2] - trace.contact_position_m[:, 1, :2], axis=1)
    both = trace.in_contact.all(axis=1)
    # A sphere wheel on a lateral slope touches off-centre (R sin(slope): 1.7 cm at 10 deg).
    assert abs(np.median(spread[both]) - 0.33) < 0.01
    assert np.quantile(np.abs(spread[both] - 0.33), 0.99) < 0.05
    assert np.all(np.linalg.norm(centre[both] - trace.base_position_m[both, :2], axis=1) < 0.1)


def test_rough_terrains_shake_more_than_asphalt(all_terrains_drive):
    stats = _stats(all_terrains_drive[1])
    asphalt = stats["asphalt"].vertical_acc_rms_mps2
    assert stats["cobble"].vertical_acc_rms_mps2 > 1.5 * asphalt
    assert stats["offroad"].vertical_acc_rms_mps2 > 1.5 * asphalt


def test_soft_terrains_need_more_motor_effort_than_linoleum(all_terrains_drive):
    stats = _stats(all_terrains_drive[1])
    lino = stats["linoleum"].motor_effort_nm
    for name in ("mowed_grass", "grass_medium_high", "carpet"):
        assert stats[name].motor_effort_nm > 2.0 * lino, name


def _launch_slip(terrain: str) -> float:
    config = SimConfig(max_acceleration_mps2=20.0)  # a hard launch: the ramp no longer limits
    with TerrainSimulator(single_patch(terrain, 6.0), config) as sim:
        sim.set_target_speed(1.2)
        sim.run_for(1.0)
        trace = sim.drain_trace()
    return float(np.abs(trace.slip_velocity_mps).mean())


def test_linoleum_slips_more_than_asphalt_under_hard_acceleration():
    assert _launch_slip("linoleum") > 2.0 * _launch_slip("asphalt")


def _run(course_name: str, seed: int, steps: int = 600, speed: float = 0.7, camera: bool = True):
    with TerrainSimulator(make_course(course_name, seed=seed), camera=camera) as sim:
        sim.set_target_speed(speed)
        sim.step(steps)
        return sim.drain_trace()


def _identical(a, b) -> bool:
    return all(np.array_equal(getattr(a, name), getattr(b, name)) for name in TRACE_LAYOUT)


def test_same_seed_bit_identical_other_seed_differs():
    a, b = _run("all_terrains", 3), _run("all_terrains", 3)
    assert _identical(a, b)
    assert not np.array_equal(a.base_position_m, _run("all_terrains", 4).base_position_m)


def test_without_camera_same_physics_and_camera_image_refused():
    # camera=False only unloads the software renderer: the contacts must not change.
    assert _identical(_run("all_terrains", 3, steps=300), _run("all_terrains", 3, steps=300, camera=False))
    with TerrainSimulator(make_course("all_terrains", seed=3), camera=False) as sim:
        with pytest.raises(RuntimeError, match="camera=True"):
            sim.camera_image()
    with TerrainSimulator(make_course("all_terrains", seed=3)) as sim:
        assert sim.camera_image(32, 24).shape == (24, 32, 3)


def test_physics_grid_is_the_max_of_each_cell():
    # The physics heightfield node k takes the maximum of profile samples within half a cell.
    from scipy.ndimage import maximum_filter

    from terrain_gym.simulator import _max_pool

    heights = np.random.default_rng(0).normal(size=(4 * 9 + 1, 4 * 5 + 1))
    expected = maximum_filter(heights, size=5, mode="nearest")[::4, ::4]
    assert np.array_equal(_max_pool(heights, 4), expected)


def test_reset_reproduces_a_fresh_run():
    fresh = _run("all_terrains", 5, steps=300)
    with TerrainSimulator(make_course("all_terrains", seed=5)) as sim:
        sim.set_target_speed(0.3)
        sim.step(200)
        sim.reset()
        sim.set_target_speed(0.7)
        sim.step(300)
        again = sim.drain_trace()
    assert _identical(fresh, again)


def test_two_simulators_do_not_interfere_and_close_releases_client():
    alone = _run("all_terrains", 7, steps=400)
    a = TerrainSimulator(make_course("all_terrains", seed=7))
    b = TerrainSimulator(make_course("campus", seed=8))
    a.set_target_speed(0.7)
    b.set_target_speed(1.1)
    for _ in range(8):
        a.step(50)
        b.step(37)
    assert _identical(alone, a.drain_trace())
    client_id = a.client._client
    a.close()
    assert not pybullet.isConnected(physicsClientId=client_id)
    with pytest.raises(RuntimeError, match="closed"):
        a.step(1)
    b.step(10)  # the other simulator still runs
    assert len(b.drain_trace()) > 0
    b.close()
    a.close()  # idempotent


@pytest.mark.parametrize("terrain", TERRAIN_NAMES)
def test_never_falls_through_or_sticks(terrain):
    course = single_patch(terrain, 6.0, seed=11)
    with TerrainSimulator(course) as sim:
        sim.set_target_speed(0.8)
        sim.step(1000)
        trace = sim.drain_trace()
        chassis_contacts = [cp for cp in sim.client.getContactPoints(bodyA=sim._robot) if cp[3] == -1]
    z = trace.base_position_m[:, 2]
    ground = course.height_at(trace.base_position_m[:, :2])
    clearance = z - ground
    # The chassis centre stays near its 0.1535 m ride height: neither sunk nor launched.
    assert np.all(clearance > 0.12) and np.all(clearance < 0.19), (clearance.min(), clearance.max())
    assert trace.in_contact.mean() > 0.9
    assert not chassis_contacts
    moved = course.progress(trace.base_position_m[-1, :2]) - course.progress(trace.base_position_m[0, :2])
    assert moved > 2.0, f"robot stuck on {terrain}: moved {moved:.2f} m in 1000 steps"
    assert np.all(trace.terrain_index[trace.in_contact] == terrain_index(terrain))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -0.1, 1.5, "fast", None])
def test_bad_speed_raises_clear_error(bad):
    with TerrainSimulator(single_patch("asphalt", 2.0)) as sim:
        with pytest.raises(ValueError, match="speed"):
            sim.set_target_speed(bad)


def test_config_rates_are_consistent():
    cfg = SimConfig()
    assert cfg.control_every * cfg.control_hz == pytest.approx(cfg.physics_hz)
    faster = dataclasses.replace(cfg, physics_hz=480.0)
    assert faster.dt_s == pytest.approx(cfg.dt_s / 2)


def test_bad_settings_and_step_counts_are_refused():
    for bad in (dict(solver_iterations=0), dict(physics_hz=-1.0), dict(control_hz=0.0),
                dict(max_wheel_torque_nm=math.nan), dict(heightfield_stride=0), dict(settle_s=-1.0)):
        with pytest.raises(ValueError, match=f"SimConfig.{next(iter(bad))} must be"):
            SimConfig(**bad)
    sim = TerrainSimulator(single_patch("asphalt", 2.0), camera=False)
    for n in (-1, 2.7, math.nan, True):
        with pytest.raises(ValueError, match="n_steps must be a whole number of physics steps >= 0"):
            sim.step(n)
    for seconds in (-1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="seconds must be a finite time >= 0"):
            sim.run_for(seconds)
    assert sim.pending_steps == 0  # nothing ran
    sim.close()
    with pytest.raises(RuntimeError, match="closed"):
        sim.set_target_speed(0.3)


def test_a_course_too_short_or_wrong_arguments_are_refused_by_name(tmp_path):
    # A one-segment course of the shortest segment (0.6 m) spawned the robot finished: drive's
    # trace was empty and it died on an IndexError; record wrote a one-step episode.
    import json

    import gymnasium as gym

    short = make_course([("asphalt", 0.6)], seed=0)
    with pytest.raises(ValueError, match=r"is 0\.60 m long: .* so a course needs at least 0\.7\d m; lengthen"):
        TerrainSimulator(short)
    from terrain_gym.cli import main

    (tmp_path / "short.json").write_text(json.dumps([["asphalt", 0.6]]))
    assert main(["drive", "--course", str(tmp_path / "short.json"), "--out", str(tmp_path / "d"), "--quiet"]) == 2
    assert not (tmp_path / "d").exists()  # refused before --out was made
    with pytest.raises(TypeError, match=r"TerrainSimulator takes a built Course \(e\.g\. make_course\('campus'\)\)"):
        TerrainSimulator("campus")
    with pytest.raises(TypeError, match=r"config must be a SimConfig"):
        TerrainSimulator(make_course("campus"), config={"physics_hz": 240})
    with TerrainSimulator(make_course([("asphalt", 2.0)], seed=0), camera=False) as sim:
        for bad in (True, "0.5"):  # taken as 1.0 and 0.5 m/s before
            with pytest.raises(ValueError, match="speed must be a number in m/s"):
                sim.set_target_speed(bad)
    # The environment checks a course's layout when it is made (an overlap waited for reset),
    # naming the file; the file's object form works from Python too; a folder is not a file.
    overlap = tmp_path / "overlap.json"
    overlap.write_text(json.dumps([["asphalt", 2.0], ["wood", 0.6, 90], ["cobble", 0.6, 90], ["carpet", 3.0, 90]]))
    for course, message in ((overlap, r"course file '.*overlap\.json': malformed course: segment 3 \(carpet\) overlaps"),
                            ([("asphalt", 0.6)], r"course: course 'custom' is 0\.60 m long")):
        with pytest.raises(ValueError, match=message):
            gym.make("TerrainGym/SpeedAdapt-v1", course=course, belief_source="oracle")
    assert len(make_course({"segments": [("asphalt", 2.0), ("wood", 1.0)]}).patches) == 2
    (tmp_path / "folder.json").mkdir()
    with pytest.raises(ValueError, match=r"course file '.*folder\.json' cannot be read"):
        make_course(tmp_path / "folder.json")


def test_settings_of_the_wrong_kind_are_refused_and_numpy_numbers_taken():
    # True was taken as 1 Hz (the robot flew to 7.7 m), "no" as friction cones on (or failed in
    # int() at reset), None as the pursuit settings (an AttributeError at the first step).
    from terrain_gym.controller import PursuitConfig

    for bad, message in (({"physics_hz": True}, "physics_hz must be a positive finite number, got True"),
                         ({"solver_iterations": True}, "solver_iterations must be a whole number >= 1"),
                         ({"cone_friction": "no"}, "cone_friction must be True or False, got 'no'"),
                         ({"slip_sinkage": 1}, "slip_sinkage must be True or False, got 1"),
                         ({"pursuit": None}, r"pursuit must be a PursuitConfig \(e\.g\. PursuitConfig\(lookahead_m")):
        with pytest.raises(ValueError, match=f"SimConfig.{message}"):
            SimConfig(**bad)
    for bad in ({"lookahead_m": 0.0}, {"max_yaw_rate_radps": -1.0}, {"lookahead_m": math.nan}):
        with pytest.raises(ValueError, match=f"PursuitConfig.{next(iter(bad))} must be a positive finite number"):
            PursuitConfig(**bad)
    # numpy's numbers are numbers (np.int64(20) was "must be a whole number >= 1, got np.int64(20)")
    cfg = SimConfig(solver_iterations=np.int64(20), heightfield_stride=np.int64(4), physics_hz=np.float32(240.0))
    with TerrainSimulator(single_patch("asphalt", 2.0), cfg, camera=False) as sim:
        sim.set_target_speed(0.4)
        sim.run_for(np.int64(1))
        assert sim.pending_steps == 240
        with pytest.raises(ValueError, match="seconds must be a finite time >= 0, got True"):
            sim.run_for(True)  # 1 s before
    slower = SimConfig(max_speed_mps=0.5)
    with TerrainSimulator(single_patch("asphalt", 2.0), slower, camera=False) as sim, pytest.raises(
            ValueError, match=r"outside \[0, 0\.5\] m/s \(SimConfig\.max_speed_mps"):
        sim.set_target_speed(0.6)  # "the P3-DX's range" before, which is 1.2 m/s


def test_a_heightfield_stride_must_fit_the_patches():
    # A stride of 1 (the 5 mm profile itself) failed in numpy ("inhomogeneous shape"); one of 3
    # built a 1 m patch's ground 1 cm short, silently.
    from scipy.ndimage import maximum_filter

    from terrain_gym.simulator import _max_pool

    heights = np.random.default_rng(1).normal(size=(4 * 6 + 1, 4 * 3 + 1))
    assert np.array_equal(_max_pool(heights, 1), heights)
    assert np.array_equal(_max_pool(heights, 2), maximum_filter(heights, size=3, mode="nearest")[::2, ::2])
    with TerrainSimulator(single_patch("cobble", 1.0), SimConfig(heightfield_stride=1), camera=False) as sim:
        sim.set_target_speed(0.4)
        sim.step(120)
        assert sim.drain_trace().in_contact.all()
    with pytest.raises(ValueError, match=r"heightfield_stride=3 \(1\.5 cm physics grid\) does not fit patch 0 "
                                         r"\(cobble, 1\.00 x 1\.60 m\).*use a stride of 1, 2 or 4"):
        TerrainSimulator(single_patch("cobble", 1.0), SimConfig(heightfield_stride=3))
    TerrainSimulator(single_patch("cobble", 1.2), SimConfig(heightfield_stride=8), camera=False).close()  # 4 cm fits


@pytest.mark.parametrize("size", [(-1, 10), (0, 0), (10, 0), (10.5, 10), (True, 10), ("a", 10), (100_000, 10)])
def test_camera_image_sizes_are_refused_by_name(size):
    # (-1, 10) and (100000, 10) aborted the whole process (std::bad_alloc), (0, 0) divided by zero.
    with TerrainSimulator(single_patch("asphalt", 2.0)) as sim:
        with pytest.raises(ValueError, match=r"camera_image's (width|height) must be a whole number of pixels from 1 to 4096"):
            sim.camera_image(*size)
        assert sim.camera_image(np.int64(8), 6).shape == (6, 8, 3)


def test_drive_course_refuses_a_speed_that_never_arrives_and_stops_at_max_time():
    from terrain_gym.drive import drive_course

    course = single_patch("wood", 2.0)
    # At 0 m/s it returned 70 s of a robot standing still (1,630 s on all_terrains).
    with pytest.raises(ValueError, match=r"drive_course at 0\.0 m/s: .* needs at least 0\.05 m/s .* give max_time_s="):
        drive_course(course, 0.0)
    assert len(drive_course(course, 0.0, max_time_s=0.5)) == 120  # standing still for a while, when asked
    # max_time_s=1.0 drove 1.25 s: the sum of 240 steps of 1/240 s is under 1.0
    assert len(drive_course(course, 0.3, max_time_s=1.0)) == 240
    assert len(drive_course(course, 0.3, max_time_s=np.float32(0.3))) == 72
    with pytest.raises(ValueError, match="max_time_s must be a positive number of seconds"):
        drive_course(course, 0.3, max_time_s=True)
