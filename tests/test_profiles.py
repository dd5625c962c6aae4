"""Tests of terrain_gym.profiles: heightfield generators, parameter ranges, step detection."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from terrain_gym.profiles import (
    HEIGHT_MAX_M,
    HEIGHT_MIN_M,
    PROFILE_PARAM_RANGES,
    ParamRange,
    generate_profile,
    sample_along,
    sample_profile_params,
    step_positions,
)

TERRAINS = (
    "asphalt", "mowed_grass", "grass_medium_high", "paving", "cobble",
    "offroad", "wood", "linoleum", "carpet",
)
RES = 0.005
LENGTH, WIDTH = 3.0, 1.6


def _patch(terrain: str, seed: int, length: float = LENGTH, width: float = WIDTH,
           res: float = RES) -> tuple[dict[str, float], np.ndarray]:
    rng = np.random.default_rng(seed)
    params = sample_profile_params(terrain, rng)
    return params, generate_profile(terrain, params, length, width, res, rng)


def _corner(terrain: str, side: str) -> dict[str, float]:
    return {k: getattr(r, side) for k, r in PROFILE_PARAM_RANGES[terrain].items()}


def _features(pos: np.ndarray, merge_m: float = 0.04) -> np.ndarray:
    """One position per feature: a groove's falling and rising edges count once."""
    if pos.size == 0:
        return pos
    return pos[np.concatenate([[True], np.diff(pos) > merge_m])]


def _highpass_std(h: np.ndarray, res: float = RES, cutoff_m: float = 0.02) -> float:
    h = h.astype(np.float64)
    return float(np.std(h - gaussian_filter(h, cutoff_m / res)))


# ----------------------------------------------------------------------------- ranges


def test_terrains_in_canonical_order_with_documented_ranges() -> None:
    assert tuple(PROFILE_PARAM_RANGES) == TERRAINS
    for terrain, ranges in PROFILE_PARAM_RANGES.items():
        assert ranges, terrain
        for name, r in ranges.items():
            assert isinstance(r, ParamRange)
            assert math.isfinite(r.low) and math.isfinite(r.high) and r.low <= r.high, name
            assert r.reason.strip() and "\n" not in r.reason, (terrain, name)
            if name.endswith("_m"):
                assert 0.0 <= r.low and r.high < 3.0, (terrain, name)


def test_ranges_are_read_only() -> None:
    with pytest.raises(TypeError):
        PROFILE_PARAM_RANGES["asphalt"]["x_m"] = ParamRange(0, 1, "x")  # type: ignore[index]


def test_hard_pair_shares_undulation() -> None:
    a, b = PROFILE_PARAM_RANGES["offroad"], PROFILE_PARAM_RANGES["grass_medium_high"]
    for key in ("undulation_wavelength_m", "undulation_amp_m"):
        assert (a[key].low, a[key].high) == (b[key].low, b[key].high)


def test_param_range_sample() -> None:
    rng = np.random.default_rng(0)
    fixed = ParamRange(0.3, 0.3, "fixed")
    state = rng.bit_generator.state
    assert fixed.sample(rng) == 0.3
    assert rng.bit_generator.state == state  # a fixed value draws nothing
    r = ParamRange(-1.0, 2.0, "range")
    draws = np.array([r.sample(rng) for _ in range(500)])
    assert draws.min() >= -1.0 and draws.max() <= 2.0
    assert draws.min() < -0.5 and draws.max() > 1.5  # spread over the whole range
    with pytest.raises(ValueError):
        ParamRange(1.0, 0.0, "inverted")
    with pytest.raises(ValueError):
        ParamRange(0.0, math.inf, "infinite")


@pytest.mark.parametrize("terrain", TERRAINS)
def test_sample_profile_params_in_ranges_and_sorted_order(terrain: str) -> None:
    ranges = PROFILE_PARAM_RANGES[terrain]
    for seed in range(20):
        params = sample_profile_params(terrain, np.random.default_rng(seed))
        assert set(params) == set(ranges)
        for key, value in params.items():
            assert isinstance(value, float)
            assert ranges[key].low <= value <= ranges[key].high, key
    rng = np.random.default_rng(42)
    expected = {k: ranges[k].sample(rng) for k in sorted(ranges)}
    assert sample_profile_params(terrain, np.random.default_rng(42)) == expected


def test_sample_profile_params_unknown_terrain() -> None:
    with pytest.raises(ValueError, match="gravel_pit.*asphalt.*carpet"):
        sample_profile_params("gravel_pit", np.random.default_rng(0))


# ----------------------------------------------------------------------------- profiles


@pytest.mark.parametrize("terrain", TERRAINS)
def test_shape_dtype_and_determinism(terrain: str) -> None:
    params, h = _patch(terrain, 3, length=1.234, width=0.567, res=0.01)
    assert h.shape == (round(1.234 / 0.01) + 1, round(0.567 / 0.01) + 1)
    assert h.dtype == np.float32 and np.all(np.isfinite(h))
    _, again = _patch(terrain, 3, length=1.234, width=0.567, res=0.01)
    assert again.tobytes() == h.tobytes()
    other = generate_profile(terrain, params, 1.234, 0.567, 0.01, np.random.default_rng(4))
    assert not np.array_equal(other, h)


def test_no_global_random_state_used() -> None:
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    for terrain in TERRAINS:
        _patch(terrain, 0, length=0.5, width=0.3)
    assert np.array_equal(np.random.get_state()[1], before)


@pytest.mark.parametrize("terrain", TERRAINS)
def test_heights_bounded_and_traversable(terrain: str) -> None:
    for seed in range(3):
        _, h = _patch(terrain, seed)
        assert HEIGHT_MIN_M == -0.025 and HEIGHT_MAX_M == 0.03
        assert h.min() >= -0.025 and h.max() <= 0.03, (seed, h.min(), h.max())
        assert -0.002 <= h.mean() <= 0.02, (seed, h.mean())
        # no vertical step a 0.0975 m wheel could not climb (P3-DX: 2.5 cm)
        jump = max(np.abs(np.diff(h, axis=0)).max(), np.abs(np.diff(h, axis=1)).max())
        assert jump < 0.025, (seed, jump)
        # the safety limiter is (almost) never what shapes the surface
        near_limit = np.mean((h > HEIGHT_MAX_M - 0.003) | (h < HEIGHT_MIN_M + 0.003))
        assert near_limit < 0.01, (seed, near_limit)


@pytest.mark.parametrize("terrain", TERRAINS)
@pytest.mark.parametrize("side", ["low", "high"])
def test_extreme_params_stay_in_envelope(terrain: str, side: str) -> None:
    params = _corner(terrain, side)
    h = generate_profile(terrain, params, 2.0, 1.0, RES, np.random.default_rng(11))
    assert h.min() >= -0.025 and h.max() <= 0.03
    assert np.all(np.isfinite(h))


def test_roughness_ordering() -> None:
    """High-pass RMS: linoleum < asphalt < cobble and offroad, over the parameter ranges."""
    for seed in range(4):
        rough = {t: _highpass_std(_patch(t, seed)[1]) for t in
                 ("linoleum", "asphalt", "cobble", "offroad")}
        assert rough["linoleum"] < rough["asphalt"] < min(rough["cobble"], rough["offroad"]), rough
    # the closest corners: roughest asphalt against the smoothest offroad / cobble
    rng = np.random.default_rng(5)
    asphalt = _highpass_std(generate_profile("asphalt", _corner("asphalt", "high"), LENGTH, WIDTH,
                                             RES, rng))
    offroad = _corner("offroad", "low") | {"gravel_size_m": 0.02}
    for terrain, params in (("offroad", offroad), ("cobble", _corner("cobble", "low"))):
        h = generate_profile(terrain, params, LENGTH, WIDTH, RES, rng)
        assert asphalt < _highpass_std(h), terrain


@pytest.mark.parametrize(
    ("terrain", "pitch_key", "depth_key"),
    [
        ("paving", "slab_length_m", "joint_depth_m"),
        ("cobble", "stone_size_m", "gap_depth_m"),
        ("wood", "plank_width_m", "seam_depth_m"),
    ],
)
def test_joint_spacing_along_travel(terrain: str, pitch_key: str, depth_key: str) -> None:
    """Joints/gaps/seams cross the travel direction at the slab/stone/plank pitch."""
    for seed in range(3):
        params, h = _patch(terrain, 100 + seed)
        pitch = params[pitch_key]
        medians = []
        for j in range(10, h.shape[1], 40):  # several wheel tracks across the patch
            features = _features(step_positions(h[:, j], RES, 0.5 * params[depth_key]))
            if features.size > 2:
                medians.append(np.median(np.diff(features)))
        assert len(medians) >= 6
        assert 0.8 * pitch <= np.median(medians) <= 1.25 * pitch, (seed, pitch, medians)


def test_paving_transverse_joints_span_the_width() -> None:
    params, h = _patch("paving", 7)
    thr = 0.5 * params["joint_depth_m"]
    rows = [_features(step_positions(h[:, j], RES, thr)) for j in (20, h.shape[1] - 20)]
    n_expected = LENGTH / params["slab_length_m"]
    for feats in rows:
        assert feats.size >= n_expected - 1
    # most joints of one track reappear at the same place on a track 1.4 m away
    shared = [np.min(np.abs(rows[1] - x)) < 0.01 for x in rows[0]]
    assert np.mean(shared) > 0.8


def test_linoleum_has_almost_no_steps() -> None:
    for seed in range(3):
        _, h = _patch("linoleum", seed)
        for j in (0, 80, 160, 240, 320):
            assert step_positions(h[:, j], RES).size <= 1


def test_layout_is_resolution_independent() -> None:
    """Large-scale geometry (here: plank seams) comes from the same draws at any resolution."""
    params = sample_profile_params("wood", np.random.default_rng(9))
    coarse = generate_profile("wood", params, 2.0, 0.4, 0.005, np.random.default_rng(10))
    fine = generate_profile("wood", params, 2.0, 0.4, 0.0025, np.random.default_rng(10))
    thr = 0.5 * params["seam_depth_m"]
    a = _features(step_positions(coarse[:, 10], 0.005, thr))
    b = _features(step_positions(fine[:, 20], 0.0025, thr))
    assert a.size == b.size > 5
    assert np.max(np.abs(a - b)) < 0.006


# ----------------------------------------------------------------------------- bad inputs


def test_unknown_terrain_raises_with_allowed_names() -> None:
    with pytest.raises(ValueError, match="lava") as err:
        generate_profile("lava", {}, 1.0, 1.0, RES, np.random.default_rng(0))
    assert all(name in str(err.value) for name in TERRAINS)


def test_missing_and_unknown_params_are_named() -> None:
    params = sample_profile_params("paving", np.random.default_rng(0))
    rng = np.random.default_rng(0)
    missing = {k: v for k, v in params.items() if k != "joint_depth_m"}
    with pytest.raises(ValueError, match=r"missing \['joint_depth_m'\]"):
        generate_profile("paving", missing, 1.0, 1.0, RES, rng)
    with pytest.raises(ValueError, match=r"unknown \['moss_m'\]"):
        generate_profile("paving", params | {"moss_m": 0.001}, 1.0, 1.0, RES, rng)
    with pytest.raises(ValueError, match="lip_m"):
        generate_profile("paving", params | {"lip_m": 0.05}, 1.0, 1.0, RES, rng)
    with pytest.raises(ValueError, match="lip_m"):
        generate_profile("paving", params | {"lip_m": math.nan}, 1.0, 1.0, RES, rng)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
@pytest.mark.parametrize("which", ["length_m", "width_m", "resolution_m"])
def test_bad_sizes_raise(which: str, bad: float) -> None:
    sizes = {"length_m": 1.0, "width_m": 0.5, "resolution_m": RES} | {which: bad}
    params = sample_profile_params("wood", np.random.default_rng(0))
    with pytest.raises(ValueError, match=which):
        generate_profile("wood", params, rng=np.random.default_rng(0), **sizes)


def test_rng_must_be_a_generator() -> None:
    params = sample_profile_params("wood", np.random.default_rng(0))
    with pytest.raises(TypeError):
        generate_profile("wood", params, 1.0, 0.5, RES, 0)  # type: ignore[arg-type]


def test_resolution_coarser_than_patch_raises() -> None:
    params = sample_profile_params("wood", np.random.default_rng(0))
    with pytest.raises(ValueError, match="resolution"):
        generate_profile("wood", params, 1.0, 0.05, 0.1, np.random.default_rng(0))


# ----------------------------------------------------------------------------- helpers


def test_sample_along_matches_grid_points_and_interpolates() -> None:
    _, h = _patch("cobble", 1, length=0.8, width=0.4)
    i = np.array([0, 5, 17, h.shape[0] - 1])
    j = np.array([0, 3, 40, h.shape[1] - 1])
    ii, jj = np.meshgrid(i, j, indexing="ij")
    got = sample_along(h, RES, ii * RES, jj * RES)
    assert got.shape == ii.shape and got.dtype == np.float64
    np.testing.assert_array_equal(got, h[ii, jj].astype(np.float64))
    # bilinear: centre of a cell is the mean of its corners; mid-edge the mean of two
    centre = sample_along(h, RES, 10.5 * RES, 20.5 * RES)
    assert centre == pytest.approx(float(h[10:12, 20:22].astype(np.float64).mean()), abs=1e-12)
    mid = sample_along(h, RES, np.array([4.5 * RES]), np.array([7 * RES]))
    assert mid[0] == pytest.approx(0.5 * (float(h[4, 7]) + float(h[5, 7])), abs=1e-12)
    # clamped outside the grid
    far = sample_along(h, RES, np.array([-1.0, 99.0]), np.array([-1.0, 99.0]))
    np.testing.assert_array_equal(far, [h[0, 0], h[-1, -1]])
    # broadcasting a path across one track
    track = sample_along(h, RES, np.arange(h.shape[0]) * RES, 12 * RES)
    np.testing.assert_allclose(track, h[:, 12], atol=1e-9)


def test_sample_along_bad_inputs() -> None:
    h = np.zeros((4, 5), dtype=np.float32)
    with pytest.raises(ValueError):
        sample_along(h[0], RES, 0.0, 0.0)
    with pytest.raises(ValueError):
        sample_along(h, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        sample_along(h, RES, np.array([math.nan]), 0.0)


def test_step_positions_on_synthetic_rows() -> None:
    x = np.arange(400) * RES
    slope = 0.2 * x  # a 20 % ramp is no step
    assert step_positions(slope, RES).size == 0
    wave = 0.02 * np.sin(2 * np.pi * x / 0.5)  # 2 cm undulation, 0.5 m wavelength
    assert step_positions(wave, RES).size == 0
    step = slope + np.where(x >= 1.0, 0.003, 0.0)  # 3 mm lip between samples 199 and 200
    pos = step_positions(step, RES)
    assert pos.size == 1 and pos[0] == pytest.approx(0.9975, abs=1e-9)
    assert step_positions(step, RES, min_step_m=0.004).size == 0
    ramp2 = np.where(x >= 1.0, 0.0006, 0.0) + np.where(x >= 1.005, 0.0006, 0.0)
    assert step_positions(ramp2, RES).size == 1  # 1.2 mm over two samples
    groove = np.where(np.abs(x - 0.5) < 0.004, -0.002, 0.0)  # 8 mm wide joint
    pos = step_positions(groove, RES)
    assert pos.size == 2 and np.all(np.abs(pos - 0.5) < 0.01) and pos[0] < pos[1]
    seam = np.zeros_like(x)
    seam[[100, 300]] = -0.002  # one-sample seams
    assert _features(step_positions(seam, RES)).size == 2
    assert step_positions(np.zeros(1), RES).size == 0


def test_step_positions_bad_inputs() -> None:
    with pytest.raises(ValueError):
        step_positions(np.zeros((3, 3)), RES)
    with pytest.raises(ValueError):
        step_positions(np.zeros(10), -RES)
    with pytest.raises(ValueError):
        step_positions(np.zeros(10), RES, min_step_m=0.0)
    with pytest.raises(ValueError):
        step_positions(np.array([0.0, math.nan, 0.0]), RES)
