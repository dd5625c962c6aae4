"""Surface-profile (heightfield) generators for the nine terrain classes.

A *profile* is a regular grid of surface heights in metres, ``h[i, j]`` at
``(u, v) = (i * resolution_m, j * resolution_m)``, where ``u`` (axis 0) is the direction of
travel over the patch and ``v`` (axis 1) runs across it. Heights are relative to the nominal
ground level 0 of the course.

The same grid serves two consumers:

* the physics engine, which builds a ``GEOM_HEIGHTFIELD`` collision shape from a (usually
  downsampled, 1-2 cm) copy of it, and
* the audio model, which samples it along the wheel path at 5 mm (spatial frequencies become
  temporal ones through the wheel speed) and turns steps and edges (joints, gaps, seams) into
  impacts, see :func:`step_positions` and :func:`sample_along`.

Design
------
* **Geometry is built from physical primitives, not from a spectrum alone.** Each class has
  one private generator (registered in ``_GENERATORS``, no if/elif chain) that composes a few
  vectorised building blocks: a bounded long-wave undulation (sum of a few plane waves), band-
  limited random texture (Gaussian-filtered white noise), rectangular slab / plank layouts with
  joints and chamfers, a Voronoi stone mosaic (jittered staggered grid, nearest centre among
  the 3 x 3 neighbouring grid slots) with domed tops, and sparse embedded stones.
* **Millimetre plausibility and traversability.** Joints, gaps and seams are real grooves with
  the widths/depths of :data:`PROFILE_PARAM_RANGES`; a groove narrower than the grid step is
  widened to one grid step so that point sampling never skips it (at 5 mm this only touches
  wood and linoleum seams, whose depth - what the wheel feels - is kept). The ranges keep
  every vertical step below the P3-DX's 2.5 cm traversable step (wheel radius 0.0975 m,
  width ~0.047 m) and every groove shallower than 2 cm below its edges; grooves are at most
  2 cm wide, so the wheel sinks < 1 mm into them. As a last safeguard all
  heights pass a smooth limiter onto ``(-0.025, 0.03)`` m; with the documented ranges it only
  acts on offroad and grass_medium_high, where undulation extremes and stones or tufts
  coincide (typically none, below 1 % of the samples even at the ranges' extreme corners).
* **Parameters are per patch ("location").** :data:`PROFILE_PARAM_RANGES` documents, for every
  class, each parameter's range with a one-line reason; :func:`sample_profile_params` draws a
  location, :func:`generate_profile` realises it. :func:`generate_profile` rejects values
  outside the documented ranges, so the guarantees above always hold.
* **Reproducible.** All randomness comes from the generator passed in (no global RNG); the same
  generator state gives a bit-identical array. The large-scale geometry (undulation, slab /
  plank / stone layout) is drawn first and with a number of draws that depends only on the
  patch size, so it is the same at every resolution for the same seed; only the fine texture,
  drawn last per grid sample, changes with the resolution. For physics and audio to agree,
  generate once at the audio resolution and downsample (e.g. ``h[::4, ::4]``) for physics.
* **Fast.** Everything is vectorised numpy/scipy; a 3 m x 1.6 m patch at 5 mm (601 x 321
  samples) takes a few tens of milliseconds for the most complex class (cobble).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Callable, Mapping

import numpy as np

__all__ = [
    "HEIGHT_MAX_M",
    "HEIGHT_MIN_M",
    "PROFILE_PARAM_RANGES",
    "ParamRange",
    "generate_profile",
    "sample_along",
    "sample_profile_params",
    "step_positions",
]

HEIGHT_MIN_M: float = -0.025
"""Lowest height any profile reaches (m): no hole the wheel could get stuck in."""

HEIGHT_MAX_M: float = 0.03
"""Highest height any profile reaches (m)."""

_MAX_SAMPLES = 20_000_000
"""Largest grid :func:`generate_profile` builds (guards against a unit mistake, e.g. mm as m)."""

_LIMIT_KNEE_M = 0.003
"""Width (m) of the soft knee of the final height limiter."""


# --------------------------------------------------------------------------------------------
# Parameter ranges
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ParamRange:
    """A documented range of one parameter, drawn uniformly per patch.

    Attributes
    ----------
    low, high : float
        Inclusive bounds, in the parameter's unit (the name's suffix: ``_m`` metres,
        ``_per_m2`` per square metre, none: dimensionless). ``low == high`` fixes the value.
    reason : str
        One line: why this range (a source or a physical argument).
    """

    low: float
    high: float
    reason: str

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high)):
            raise ValueError(f"ParamRange bounds must be finite, got [{self.low}, {self.high}]")
        if self.low > self.high:
            raise ValueError(f"ParamRange needs low <= high, got [{self.low}, {self.high}]")

    def sample(self, rng: np.random.Generator) -> float:
        """Draw one value uniformly in ``[low, high]``.

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of randomness; not touched when ``low == high``.

        Returns
        -------
        float
            ``low`` if the range is a single value, else a uniform draw.
        """
        if self.low == self.high:
            return float(self.low)
        return float(rng.uniform(self.low, self.high))

    def contains(self, value: float, rel_tol: float = 1e-9) -> bool:
        """Whether ``value`` lies in ``[low, high]`` (with a tiny relative tolerance)."""
        slack = rel_tol * max(abs(self.low), abs(self.high), 1e-12)
        return self.low - slack <= value <= self.high + slack


_R = ParamRange

_UNDULATION_ROUGH: dict[str, ParamRange] = {
    "undulation_wavelength_m": _R(
        0.5, 1.5, "unpaved ground: ruts, settled soil, filled potholes at 0.5-1.5 m wavelengths"),
    "undulation_amp_m": _R(
        0.010, 0.025, "bound on |undulation| of rough ground; <= 2.5 cm keeps slopes below ~0.3"),
}
"""Undulation shared by offroad and grass_medium_high (the paper's hard-to-separate pair)."""

PROFILE_PARAM_RANGES: Mapping[str, Mapping[str, ParamRange]] = MappingProxyType({
    terrain: MappingProxyType(ranges) for terrain, ranges in {
        "asphalt": {
            "aggregate_size_m": _R(
                0.005, 0.010, "chip faces of dense wearing courses (AC 8, AC 11, SMA 8): 5-10 mm"),
            "texture_depth_m": _R(
                0.0005, 0.0015, "macrotexture (mean profile depth, ISO 13473-1) of dense asphalt"),
        },
        "mowed_grass": {
            "undulation_wavelength_m": _R(
                0.3, 1.0, "lawn soil unevenness (settling, mole hills, mower ruts) at 0.3-1 m"),
            "undulation_amp_m": _R(
                0.005, 0.015, "a kept lawn stays within ~1.5 cm of a 1 m straight edge"),
            "tuft_size_m": _R(0.02, 0.04, "short-cut turf tillers form clumps of 2-4 cm"),
            "tuft_amp_m": _R(
                0.001, 0.004, "a 3-5 cm sward pressed by a loaded wheel keeps a few mm of relief"),
        },
        "grass_medium_high": {
            **_UNDULATION_ROUGH,
            "tuft_size_m": _R(0.03, 0.06, "longer grass grows in larger tussocks of 3-6 cm"),
            "tuft_amp_m": _R(
                0.003, 0.008, "a 10-20 cm sward compresses to a lumpy mat of up to ~8 mm relief"),
        },
        "paving": {
            "slab_length_m": _R(
                0.2, 0.4, "paver/flag sizes 20x10 to 40x40 cm; the joint pitch along travel"),
            "slab_width_m": _R(0.1, 0.4, "the same product range, across the travel direction"),
            "bond_offset": _R(
                0.25, 0.5, "running bond: consecutive rows staggered by 1/4 to 1/2 of a unit"),
            "joint_width_m": _R(
                0.005, 0.010, "paver joints 3-5 mm plus wear, flag joints up to ~10 mm"),
            "joint_depth_m": _R(
                0.003, 0.006, "joint sand settles or washes out a few mm below the wear face"),
            "bevel_m": _R(0.001, 0.003, "concrete pavers carry a 45 deg chamfer (arris) of 1-3 mm"),
            "lip_m": _R(
                0.0, 0.002, "laying tolerance between neighbouring units ~2 mm (ZTV Pflaster-StB)"),
            "texture_rms_m": _R(
                0.0001, 0.0003, "fine-aggregate concrete wear face: sub-mm texture"),
        },
        "cobble": {
            "stone_size_m": _R(
                0.08, 0.14, "small natural-stone setts 8-11 cm, large ones up to ~14 cm"),
            "position_jitter": _R(
                0.05, 0.25, "hand-laid stones stray from a regular grid by a fraction of a stone"),
            "gap_width_m": _R(
                0.008, 0.020, "cobble joints are 8-15 mm, up to 20 mm for rough-hewn stones"),
            "gap_depth_m": _R(
                0.005, 0.015, "joint fill washes out 5-15 mm below the stone edges; no wheel trap"),
            "dome_height_m": _R(
                0.006, 0.015, "worn, rounded cobble tops rise 0.6-1.5 cm above their edges"),
            "height_jitter_m": _R(
                0.0, 0.003, "setting heights of neighbouring hand-laid stones differ by a few mm"),
            "texture_rms_m": _R(0.0001, 0.0004, "split or worn stone faces carry sub-mm roughness"),
        },
        "offroad": {
            **_UNDULATION_ROUGH,
            "gravel_size_m": _R(
                0.005, 0.020, "fine to medium gravel grains (ISO 14688-1 gravel: 2-63 mm)"),
            "gravel_rms_m": _R(
                0.002, 0.004, "loose track gravel shows about a fifth of its grain size as relief"),
            "stone_size_m": _R(
                0.03, 0.08, "coarse gravel and small cobbles of 3-8 cm scattered on the track"),
            "stone_density_per_m2": _R(
                6.0, 16.0, "a worn track: a stone every 25-40 cm along each wheel path"),
            "stone_protrusion": _R(
                0.10, 0.25, "partly embedded: <= 25 % of 8 cm = 2 cm, under the P3-DX 2.5 cm step"),
        },
        "wood": {
            "plank_width_m": _R(0.08, 0.20, "floorboard and parquet strip widths 8-20 cm"),
            "seam_width_m": _R(
                0.002, 0.005, "gaps between the boards of older floors open 2-5 mm (shrinkage)"),
            "seam_depth_m": _R(
                0.001, 0.003, "the wheel feels only eased edges and the dirt-filled gap: 1-3 mm"),
            "plank_offset_m": _R(
                0.0, 0.0009, "neighbouring boards differ in height (overwood, cupping) by < 1 mm"),
            "grain_amp_m": _R(
                0.00002, 0.0001, "sanded, finished wood grain relief is tens of micrometres"),
        },
        "linoleum": {
            "texture_rms_m": _R(
                0.00001, 0.00005, "calendered linoleum is smooth: RMS tens of um, peaks < 0.2 mm"),
            "seam_spacing_m": _R(1.5, 2.5, "sheet linoleum is made in ~2 m wide rolls"),
            "seam_depth_m": _R(0.0001, 0.0004, "cut or welded sheet seams leave < 0.5 mm relief"),
        },
        "carpet": {
            "pile_scale_m": _R(
                0.001, 0.003, "tuft/loop pitch of machine-made carpet (1/10-1/8 in gauge): 1-3 mm"),
            "pile_amp_m": _R(0.001, 0.002, "pile tips vary by 1-2 mm under a light load"),
        },
    }.items()
})
"""Per terrain (canonical class order), the profile parameters and their documented ranges.

Units follow the parameter name's suffix (``_m``: metres; ``_per_m2``: per square metre;
none: dimensionless fraction). Amplitudes called ``*_amp_m`` are bounds or peak values,
``*_rms_m`` are standard deviations; see each generator for its exact use.
"""


def _check_terrain(terrain: str) -> Mapping[str, ParamRange]:
    ranges = PROFILE_PARAM_RANGES.get(terrain) if isinstance(terrain, str) else None
    if ranges is None:
        raise ValueError(
            f"unknown terrain {terrain!r}; allowed: {', '.join(PROFILE_PARAM_RANGES)}"
        )
    return ranges


def sample_profile_params(terrain: str, rng: np.random.Generator) -> dict[str, float]:
    """Draw the profile parameters of one patch ("location") of a terrain.

    Parameters
    ----------
    terrain : str
        Class name, one of the keys of :data:`PROFILE_PARAM_RANGES`.
    rng : numpy.random.Generator
        Source of randomness. Parameters are drawn in sorted key order, so the result depends
        only on the generator state.

    Returns
    -------
    dict[str, float]
        One value per parameter, each uniform in its :class:`ParamRange`.

    Raises
    ------
    ValueError
        For an unknown terrain (the message lists the allowed names).
    """
    ranges = _check_terrain(terrain)
    return {key: ranges[key].sample(rng) for key in sorted(ranges)}


# --------------------------------------------------------------------------------------------
# Building blocks
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Grid:
    """Sample coordinates of a profile: ``u`` shape ``(n_u,)``, ``v`` shape ``(n_v,)``, metres."""

    u: np.ndarray
    v: np.ndarray
    res: float
    length: float
    width: float

    @property
    def shape(self) -> tuple[int, int]:
        return (self.u.size, self.v.size)


_Generator = Callable[[_Grid, Mapping[str, float], np.random.Generator], np.ndarray]


def _undulation(
    grid: _Grid, rng: np.random.Generator, wavelength: float, amp: float, n_waves: int = 6
) -> np.ndarray:
    """Long-wave ground undulation, bounded by ``|z| <= amp`` (m), shape ``grid.shape``.

    A sum of ``n_waves`` plane waves with random directions, wavelengths log-uniform in
    ``[wavelength / sqrt(2), wavelength * sqrt(2)]``, random phases and positive weights that
    sum to one. Evaluated separably (``cos(a + b) = cos a cos b - sin a sin b``) as two small
    matrix products, independent of the resolution.
    """
    theta = rng.uniform(0.0, 2.0 * np.pi, n_waves)
    lam = wavelength * np.exp(rng.uniform(-0.5 * np.log(2.0), 0.5 * np.log(2.0), n_waves))
    phase = rng.uniform(0.0, 2.0 * np.pi, n_waves)
    weight = rng.uniform(0.5, 1.0, n_waves)
    weight *= amp / weight.sum()
    k = 2.0 * np.pi / lam
    a = np.outer(grid.u, k * np.cos(theta)) + phase  # (n_u, n_waves)
    b = np.outer(k * np.sin(theta), grid.v)  # (n_waves, n_v)
    return (np.cos(a) * weight) @ np.cos(b) - (np.sin(a) * weight) @ np.sin(b)


def _noise(
    grid: _Grid, rng: np.random.Generator, size_u_m: float, size_v_m: float | None = None
) -> np.ndarray:
    """Band-limited Gaussian texture with zero mean and unit standard deviation.

    White noise on the grid, low-passed by a Gaussian of standard deviation ``size / 4`` along
    each axis, so that bumps are about ``size`` (m) across. Features smaller than the grid step
    cannot be represented; they then degrade gracefully to per-sample white noise.

    Returns
    -------
    numpy.ndarray
        float64, shape ``grid.shape``.
    """
    size_v_m = size_u_m if size_v_m is None else size_v_m
    white = rng.standard_normal(grid.shape)
    sigma = (0.25 * size_u_m / grid.res, 0.25 * size_v_m / grid.res)
    # Imported here, not at module level: scipy.ndimage is 0.3 s of `import terrain_gym`.
    from scipy.ndimage import gaussian_filter

    field = gaussian_filter(white, sigma=sigma, mode="reflect", truncate=3.0)
    field -= field.mean()
    std = field.std()
    return field / std if std > 0.0 else field


def _groove_mask(dist_m: np.ndarray, width_m: float, res: float) -> np.ndarray:
    """Samples inside a groove of ``width_m`` centred on ``dist_m == 0``.

    The groove is widened to one grid step if narrower, so point sampling never skips it.
    """
    return dist_m < 0.5 * max(width_m, res)


def _soft_limit(h: np.ndarray, lo: float, hi: float, knee: float = _LIMIT_KNEE_M) -> np.ndarray:
    """Identity on ``[lo + knee, hi - knee]``, smoothly saturating (tanh) onto ``(lo, hi)``."""
    out = h.copy()
    top, bot = hi - knee, lo + knee
    over = out > top
    out[over] = top + knee * np.tanh((out[over] - top) / knee)
    under = out < bot
    out[under] = bot + knee * np.tanh((out[under] - bot) / knee)
    return out


# --------------------------------------------------------------------------------------------
# Generators (one per geometry); each returns float64 heights of shape grid.shape
# --------------------------------------------------------------------------------------------


def _asphalt(grid: _Grid, p: Mapping[str, float], rng: np.random.Generator) -> np.ndarray:
    """Fine aggregate texture only: RMS = texture_depth / 2, bumps ~ aggregate size."""
    return 0.5 * p["texture_depth_m"] * _noise(grid, rng, p["aggregate_size_m"])


def _grass(grid: _Grid, p: Mapping[str, float], rng: np.random.Generator) -> np.ndarray:
    """Undulation (bounded by undulation_amp) plus non-negative tuft bumps in [0, tuft_amp]."""
    base = _undulation(grid, rng, p["undulation_wavelength_m"], p["undulation_amp_m"])
    tufts = 0.5 * p["tuft_amp_m"] * (1.0 + np.tanh(_noise(grid, rng, p["tuft_size_m"])))
    return base + tufts


def _paving(grid: _Grid, p: Mapping[str, float], rng: np.random.Generator) -> np.ndarray:
    """Running-bond slabs with chamfered, sand-filled joints.

    Rows of slabs run across the travel direction, so straight joints cross every path at the
    slab-length pitch; the joints between the slabs of a row run along travel and are staggered
    by ``bond_offset`` slab widths from row to row. Each slab gets a height offset and a tilt
    (total ``|top| <= lip / 2``, so neighbours differ by at most ``lip``). Joint bottoms sit at
    ``-joint_depth``; the slab edges are chamfered at 45 deg over ``bevel``.
    """
    slab_l, slab_w = p["slab_length_m"], p["slab_width_m"]
    joint_w, depth, bevel, lip = p["joint_width_m"], p["joint_depth_m"], p["bevel_m"], p["lip_m"]
    # Layout draws (count depends on the patch size only).
    u0, v0 = rng.uniform(0.0, slab_l), rng.uniform(0.0, slab_w)
    n_rows = int(math.ceil(grid.length / slab_l)) + 2
    n_cols = int(math.ceil(grid.width / slab_w)) + 4
    offset = rng.uniform(-lip / 3.0, lip / 3.0, (n_rows, n_cols))
    tilt_u = rng.uniform(-lip / 6.0, lip / 6.0, (n_rows, n_cols))
    tilt_v = rng.uniform(-lip / 6.0, lip / 6.0, (n_rows, n_cols))

    uu = grid.u - u0 + slab_l  # >= 0 everywhere, row index starts at 0
    # Indices are clipped: the last sample may lie up to half a step beyond length_m.
    row = np.minimum(np.floor(uu / slab_l).astype(np.intp), n_rows - 1)  # (n_u,)
    du = uu - row * slab_l
    shift = v0 + np.mod(row * p["bond_offset"], 1.0) * slab_w  # (n_u,), in [0, 2 slab_w)
    vv = grid.v[None, :] - shift[:, None] + 2.0 * slab_w  # >= 0
    col = np.minimum(np.floor(vv / slab_w).astype(np.intp), n_cols - 1)  # (n_u, n_v)
    dv = vv - col * slab_w

    r2 = np.broadcast_to(row[:, None], col.shape)
    top = (
        offset[r2, col]
        + tilt_u[r2, col] * (du[:, None] / slab_l - 0.5)
        + tilt_v[r2, col] * (dv / slab_w - 0.5)
    )
    edge = np.minimum(np.minimum(du, slab_l - du)[:, None], np.minimum(dv, slab_w - dv))
    half = 0.5 * max(joint_w, grid.res)
    chamfer = np.clip(half + bevel - edge, 0.0, bevel)
    h = np.maximum(top - chamfer, -depth)
    h = np.where(edge < half, -depth, h)
    return h + p["texture_rms_m"] * _noise(grid, rng, 0.003)


def _voronoi_edges(
    grid: _Grid, cu: np.ndarray, cv: np.ndarray, u0: float, v0: float, size: float
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest stone and distance to its cell edge for every sample.

    The centres ``cu, cv`` (m, shape ``(n_rows, n_cols)``) sit on a staggered grid of pitch
    ``size``: row ``r`` at ``u0 + (r - 1) * size``, column ``c`` at
    ``v0 + (c - 2 + (r % 2) / 2) * size``, each jittered by at most a quarter pitch. The nearest
    centre and its Voronoi neighbours are then among the 3 x 3 grid slots around a sample
    (verified against an exhaustive k-d tree search), so two passes over those 9 candidates give the
    owner and the exact distance to the cell edge (the nearest perpendicular bisector). The
    loops keep every temporary at one plane of ``grid.shape`` (cache-friendly: ~3x faster
    than one (n_u, n_v, 9) block). Coordinates are float32 (um accuracy over metres).

    Returns
    -------
    owner : numpy.ndarray
        Flat index ``r * n_cols + c`` of the nearest centre, intp, shape ``grid.shape``.
    edge : numpy.ndarray
        Distance (m) to the owner's cell boundary, float64, shape ``grid.shape``.
    """
    n_rows, n_cols = cu.shape
    su, sv = cu.astype(np.float32).ravel(), cv.astype(np.float32).ravel()
    uf, vf = grid.u.astype(np.float32)[:, None], grid.v.astype(np.float32)[None, :]
    row0 = np.rint((grid.u - u0) / size).astype(np.intp) + 1
    slots = []
    for dr in (-1, 0, 1):
        row = np.clip(row0 + dr, 0, n_rows - 1)
        col0 = np.rint((grid.v[None, :] - v0) / size - 0.5 * (row % 2)[:, None]).astype(np.intp) + 2
        for dc in (-1, 0, 1):
            slots.append(row[:, None] * n_cols + np.clip(col0 + dc, 0, n_cols - 1))
    best = np.full(grid.shape, np.inf, dtype=np.float32)
    owner = np.zeros(grid.shape, dtype=np.intp)
    for slot in slots:
        d2 = (uf - su[slot]) ** 2 + (vf - sv[slot]) ** 2
        closer = d2 < best
        np.copyto(best, d2, where=closer)
        np.copyto(owner, slot, where=closer)
    ou, ov = su[owner], sv[owner]
    edge = np.full(grid.shape, np.inf, dtype=np.float32)
    for slot in slots:
        a, b = su[slot], sv[slot]
        sep = np.hypot(a - ou, b - ov)
        with np.errstate(divide="ignore", invalid="ignore"):
            bis = ((uf - a) ** 2 + (vf - b) ** 2 - best) / (2.0 * sep)
        bis[slot == owner] = np.inf  # the owner itself, also when clipping duplicated a slot
        np.minimum(edge, bis, out=edge)
    return owner, edge.astype(np.float64)


def _cobble(grid: _Grid, p: Mapping[str, float], rng: np.random.Generator) -> np.ndarray:
    """Domed stones on a jittered, staggered grid (Voronoi cells) with sand-filled gaps.

    Stones are laid in rows across the travel direction, alternate rows shifted by half a
    stone, centres jittered by ``position_jitter`` x size. Each sample belongs to its nearest
    centre (see :func:`_voronoi_edges`); within ``gap_width / 2`` of the cell edge it is gap,
    at ``-gap_depth``. Inside, the stone rises from its edge (height = per-stone jitter,
    uniform in ``+-height_jitter``) by ``dome * (1 - (1 - e / rho)^2)`` with ``e`` the distance
    from the stone edge, ``rho = 0.45 size - gap / 2`` the rounding radius and ``dome`` the
    dome height x U(0.85, 1.15) per stone; a faint texture covers everything.
    """
    size, gap = p["stone_size_m"], p["gap_width_m"]
    jit = p["position_jitter"]
    n_rows = int(math.ceil(grid.length / size)) + 3
    n_cols = int(math.ceil(grid.width / size)) + 4
    u0, v0 = rng.uniform(0.0, size, 2)
    r_idx, c_idx = np.meshgrid(np.arange(n_rows), np.arange(n_cols), indexing="ij")
    cu = u0 + (r_idx - 1) * size + jit * size * rng.uniform(-1.0, 1.0, r_idx.shape)
    cv = (v0 + (c_idx - 2 + 0.5 * (r_idx % 2)) * size
          + jit * size * rng.uniform(-1.0, 1.0, r_idx.shape))
    base = rng.uniform(-1.0, 1.0, cu.size) * p["height_jitter_m"]
    dome = p["dome_height_m"] * rng.uniform(0.85, 1.15, cu.size)

    owner, edge = _voronoi_edges(grid, cu, cv, u0, v0, size)
    e_in = edge - 0.5 * max(gap, grid.res)
    rho = max(0.45 * size - 0.5 * gap, grid.res)
    x = np.clip(e_in / rho, 0.0, 1.0)
    top = base[owner] + dome[owner] * (1.0 - (1.0 - x) ** 2)
    h = np.where(e_in >= 0.0, top, -p["gap_depth_m"])
    return h + p["texture_rms_m"] * _noise(grid, rng, 0.004)


def _offroad(grid: _Grid, p: Mapping[str, float], rng: np.random.Generator) -> np.ndarray:
    """Undulating gravel track with sparse, partly embedded larger stones.

    Gravel is a rectified (``|n|``), tanh-saturated band-limited texture (rounded grain tops,
    sharp valleys; std ``gravel_rms``). Stones (Poisson count, diameters ``stone_size`` x
    U(0.75, 1.25) clipped to the documented 3-8 cm) are ellipsoidal caps protruding
    ``stone_protrusion`` x diameter above the gravel mean; the surface is the higher of the
    two, on top of the undulation.
    """
    base = _undulation(grid, rng, p["undulation_wavelength_m"], p["undulation_amp_m"])
    size_range = PROFILE_PARAM_RANGES["offroad"]["stone_size_m"]
    lo, hi = size_range.low, size_range.high
    r_max = 0.5 * hi
    area = (grid.length + 2 * r_max) * (grid.width + 2 * r_max)
    n_stones = int(rng.poisson(p["stone_density_per_m2"] * area))
    su = rng.uniform(-r_max, grid.length + r_max, n_stones)
    sv = rng.uniform(-r_max, grid.width + r_max, n_stones)
    diam = np.clip(p["stone_size_m"] * rng.uniform(0.75, 1.25, n_stones), lo, hi)

    g = np.tanh(0.5 * np.abs(_noise(grid, rng, p["gravel_size_m"])))
    g -= g.mean()
    std = g.std()
    g *= p["gravel_rms_m"] / std if std > 0.0 else 0.0
    res = grid.res
    n_u, n_v = grid.shape
    for cu, cv, d in zip(su, sv, diam):
        rad = 0.5 * d
        i0 = max(int(math.floor((cu - rad) / res)), 0)
        i1 = min(int(math.ceil((cu + rad) / res)) + 1, n_u)
        j0 = max(int(math.floor((cv - rad) / res)), 0)
        j1 = min(int(math.ceil((cv + rad) / res)) + 1, n_v)
        if i0 >= i1 or j0 >= j1:
            continue
        r2 = ((grid.u[i0:i1, None] - cu) ** 2 + (grid.v[None, j0:j1] - cv) ** 2) / rad**2
        dome = p["stone_protrusion"] * d * np.sqrt(np.clip(1.0 - r2, 0.0, 1.0))
        cap = np.where(r2 < 1.0, dome, -np.inf)
        np.maximum(g[i0:i1, j0:j1], cap, out=g[i0:i1, j0:j1])
    return base + g


def _wood(grid: _Grid, p: Mapping[str, float], rng: np.random.Generator) -> np.ndarray:
    """Planks running across the travel direction, seams at the plank-width pitch.

    Per-plank heights are uniform in ``+-plank_offset / 2`` (neighbours differ by less than
    ``plank_offset``); seams are grooves ``seam_width`` wide and ``seam_depth`` below 0; the
    grain is a faint texture elongated along the planks (bumps ~2 mm across, ~8 cm along).
    """
    w = p["plank_width_m"]
    u0 = rng.uniform(0.0, w)
    n_planks = int(math.ceil(grid.length / w)) + 2
    offset = rng.uniform(-0.5, 0.5, n_planks) * p["plank_offset_m"]
    uu = grid.u - u0 + w
    k = np.minimum(np.floor(uu / w).astype(np.intp), n_planks - 1)  # see _paving
    du = uu - k * w
    seam = _groove_mask(np.minimum(du, w - du), p["seam_width_m"], grid.res)
    h_row = np.where(seam, -p["seam_depth_m"], offset[k])
    grain = p["grain_amp_m"] * _noise(grid, rng, 0.002, 0.08)
    return h_row[:, None] + grain


def _linoleum(grid: _Grid, p: Mapping[str, float], rng: np.random.Generator) -> np.ndarray:
    """Very smooth sheet with tiny grooves (3 mm wide) at the sheet seams across travel."""
    spacing = p["seam_spacing_m"]
    u0 = rng.uniform(0.0, spacing)
    d = np.abs(np.mod(grid.u - u0 + 0.5 * spacing, spacing) - 0.5 * spacing)
    h_row = np.where(_groove_mask(d, 0.003, grid.res), -p["seam_depth_m"], 0.0)
    return h_row[:, None] + p["texture_rms_m"] * _noise(grid, rng, 0.002)


def _carpet(grid: _Grid, p: Mapping[str, float], rng: np.random.Generator) -> np.ndarray:
    """Flat base with a fibrous pile texture: bumps ~ pile_scale, std = pile_amp / 2."""
    return 0.5 * p["pile_amp_m"] * _noise(grid, rng, p["pile_scale_m"])


_GENERATORS: dict[str, _Generator] = {
    "asphalt": _asphalt,
    "mowed_grass": _grass,
    "grass_medium_high": _grass,
    "paving": _paving,
    "cobble": _cobble,
    "offroad": _offroad,
    "wood": _wood,
    "linoleum": _linoleum,
    "carpet": _carpet,
}
if tuple(_GENERATORS) != tuple(PROFILE_PARAM_RANGES):  # pragma: no cover - import-time guard
    raise RuntimeError("profile generator registry and PROFILE_PARAM_RANGES disagree")


# --------------------------------------------------------------------------------------------
# Public entry points
# --------------------------------------------------------------------------------------------


def _positive(name: str, value: float) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}") from None
    if not (math.isfinite(x) and x > 0.0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return x


def _check_params(terrain: str, params: Mapping[str, float]) -> dict[str, float]:
    ranges = _check_terrain(terrain)
    missing = sorted(set(ranges) - set(params))
    unknown = sorted(set(params) - set(ranges))
    if missing or unknown:
        parts = []
        if missing:
            parts.append(f"missing {missing}")
        if unknown:
            parts.append(f"unknown {unknown}")
        raise ValueError(
            f"bad profile parameters for {terrain!r}: {'; '.join(parts)} "
            f"(expected {sorted(ranges)})"
        )
    out: dict[str, float] = {}
    for key in sorted(ranges):
        rng_ = ranges[key]
        try:
            value = float(params[key])
        except (TypeError, ValueError):
            raise ValueError(
                f"profile parameter {key!r} of {terrain!r} must be a number, got {params[key]!r}"
            ) from None
        if not math.isfinite(value) or not rng_.contains(value):
            raise ValueError(
                f"profile parameter {key!r} of {terrain!r} is {value!r}, "
                f"outside its range [{rng_.low}, {rng_.high}]"
            )
        out[key] = value
    return out


def generate_profile(
    terrain: str,
    params: Mapping[str, float],
    length_m: float,
    width_m: float,
    resolution_m: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Generate the surface heightfield of one terrain patch.

    Parameters
    ----------
    terrain : str
        Class name, one of the keys of :data:`PROFILE_PARAM_RANGES`.
    params : Mapping[str, float]
        Exactly the terrain's profile parameters (e.g. from :func:`sample_profile_params`),
        each inside its documented :class:`ParamRange`.
    length_m : float
        Patch extent along the direction of travel (axis 0, ``u``), metres.
    width_m : float
        Patch extent across it (axis 1, ``v``), metres.
    resolution_m : float
        Grid step, metres (5 mm for audio; downsample for physics). At most
        ``min(length_m, width_m)``.
    rng : numpy.random.Generator
        The only source of randomness; the same state gives a bit-identical result.

    Returns
    -------
    numpy.ndarray
        float32 heights in metres, shape ``(n_u, n_v)`` with
        ``n_u = round(length_m / resolution_m) + 1`` and
        ``n_v = round(width_m / resolution_m) + 1``; sample ``[i, j]`` lies at
        ``(i * resolution_m, j * resolution_m)``. Heights are relative to the nominal ground
        level 0 (patch mean between about -1 mm and +1 cm) and lie in
        ``[HEIGHT_MIN_M, HEIGHT_MAX_M] = [-0.025, 0.03]``.

    Raises
    ------
    ValueError
        Unknown terrain (the message lists the allowed names); missing, unknown or out-of-range
        parameters (named in the message); non-positive or non-finite sizes; a resolution
        coarser than the patch or a grid of more than 2e7 samples.
    TypeError
        If ``rng`` is not a :class:`numpy.random.Generator`.
    """
    checked = _check_params(terrain, params)  # also rejects an unknown terrain
    generator = _GENERATORS[terrain]
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    length = _positive("length_m", length_m)
    width = _positive("width_m", width_m)
    res = _positive("resolution_m", resolution_m)
    if res > min(length, width):
        raise ValueError(
            f"resolution_m={res} is coarser than the patch ({length} m x {width} m)"
        )
    n_u, n_v = int(round(length / res)) + 1, int(round(width / res)) + 1
    if n_u * n_v > _MAX_SAMPLES:
        raise ValueError(
            f"profile of {n_u} x {n_v} samples exceeds {_MAX_SAMPLES}; check the units "
            f"(length_m={length}, width_m={width}, resolution_m={res})"
        )
    grid = _Grid(u=np.arange(n_u) * res, v=np.arange(n_v) * res, res=res,
                 length=length, width=width)
    h = generator(grid, checked, rng)
    # 1 um inside the envelope so that float32 rounding cannot leave it.
    h = _soft_limit(np.asarray(h, dtype=np.float64), HEIGHT_MIN_M + 1e-6, HEIGHT_MAX_M - 1e-6)
    return np.ascontiguousarray(h, dtype=np.float32)


def step_positions(
    profile_row: np.ndarray, resolution_m: float, min_step_m: float = 0.001
) -> np.ndarray:
    """Positions of steps and edges (joints, gaps, seams, lips) along one profile row.

    A step is a height change of more than ``min_step_m`` within one or two samples, measured
    against the local trend: the running median (over ~4 cm, at least 5 differences) of the
    sample-to-sample differences is subtracted first, so slopes and gentle undulation are not
    steps. Consecutive samples whose excess has the same sign form one edge; its position is
    the excess-weighted centre. A groove therefore yields two positions, its falling and its
    rising edge, about one groove width apart; merge positions closer than a few centimetres to
    count features. The row is used as given: to keep only what a wheel feels, contact-filter
    it first (the wheel bridges sub-contact-patch texture such as carpet pile).

    Parameters
    ----------
    profile_row : numpy.ndarray
        Heights (m) along the travel direction, shape ``(n,)``, e.g. ``profile[:, j]`` or
        :func:`sample_along` output on a path sampled every ``resolution_m``.
    resolution_m : float
        Sample spacing, metres.
    min_step_m : float, optional
        Threshold on the step height, metres (default 1 mm).

    Returns
    -------
    numpy.ndarray
        float64, shape ``(n_steps,)``, increasing positions in metres from sample 0.

    Raises
    ------
    ValueError
        If the row is not one-dimensional or not finite, or a size is not positive and finite.
    """
    h = np.asarray(profile_row, dtype=np.float64)
    if h.ndim != 1:
        raise ValueError(f"profile_row must be one-dimensional, got shape {h.shape}")
    if not np.all(np.isfinite(h)):
        raise ValueError("profile_row contains non-finite heights")
    res = _positive("resolution_m", resolution_m)
    thr = _positive("min_step_m", min_step_m)
    if h.size < 2:
        return np.zeros(0)
    d = np.diff(h)  # difference k sits at (k + 0.5) * res
    win = max(5, int(round(0.04 / res)) | 1)
    win = min(win, d.size if d.size % 2 else d.size - 1)
    from scipy.ndimage import median_filter  # lazily, as gaussian_filter above

    r = d - median_filter(d, size=win, mode="nearest") if win >= 3 else d
    sign = np.sign(r)
    mark = np.abs(r) > thr
    if r.size >= 2:
        pair = (sign[:-1] == sign[1:]) & (sign[:-1] != 0) & (np.abs(r[:-1] + r[1:]) > thr)
        mark[:-1] |= pair
        mark[1:] |= pair
    if not mark.any():
        return np.zeros(0)
    idx = np.flatnonzero(mark)
    # A new edge starts where the marked run is interrupted or the sign flips.
    new = np.ones(idx.size, dtype=bool)
    new[1:] = (np.diff(idx) > 1) | (sign[idx[1:]] != sign[idx[:-1]])
    label = np.cumsum(new) - 1
    weight = np.abs(r[idx])
    pos = (idx + 0.5) * res
    num = np.bincount(label, weights=weight * pos)
    den = np.bincount(label, weights=weight)
    return num / den


def sample_along(
    profile: np.ndarray, resolution_m: float, u_m: np.ndarray, v_m: np.ndarray
) -> np.ndarray:
    """Bilinear interpolation of a profile at arbitrary positions.

    Parameters
    ----------
    profile : numpy.ndarray
        Heights (m), shape ``(n_u, n_v)``, sample ``[i, j]`` at ``(i, j) * resolution_m``.
    resolution_m : float
        Grid step, metres.
    u_m, v_m : numpy.ndarray
        Positions along / across the patch, metres, any mutually broadcastable shapes.
        Positions outside the grid are clamped to its edges.

    Returns
    -------
    numpy.ndarray
        float64 heights (m), the broadcast shape of ``u_m`` and ``v_m``; exactly the grid
        value at grid points.

    Raises
    ------
    ValueError
        If ``profile`` is not a non-empty 2-D array, positions are not finite, or
        ``resolution_m`` is not positive and finite.
    """
    grid = np.asarray(profile)
    if grid.ndim != 2 or grid.size == 0:
        raise ValueError(f"profile must be a non-empty 2-D array, got shape {grid.shape}")
    res = _positive("resolution_m", resolution_m)
    u, v = np.broadcast_arrays(np.asarray(u_m, dtype=np.float64), np.asarray(v_m, dtype=np.float64))
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(v))):
        raise ValueError("sample positions must be finite")

    def _index(x_m: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        x = np.clip(x_m / res, 0.0, n - 1.0)
        snap = np.rint(x)
        x = np.where(np.abs(x - snap) < 1e-9, snap, x)  # exact grid values at grid points
        i0 = np.minimum(np.floor(x).astype(np.intp), max(n - 2, 0))
        return i0, x - i0

    n_u, n_v = grid.shape
    i0, fu = _index(u, n_u)
    j0, fv = _index(v, n_v)
    i1, j1 = np.minimum(i0 + 1, n_u - 1), np.minimum(j0 + 1, n_v - 1)
    # Gather first, then widen: casting the whole grid per call would copy it.
    g00, g01 = grid[i0, j0].astype(np.float64), grid[i0, j1].astype(np.float64)
    g10, g11 = grid[i1, j0].astype(np.float64), grid[i1, j1].astype(np.float64)
    return (g00 * (1.0 - fv) + g01 * fv) * (1.0 - fu) + (g10 * (1.0 - fv) + g11 * fv) * fu
