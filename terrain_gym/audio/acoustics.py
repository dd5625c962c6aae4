"""Acoustic parameters of the nine terrains, per patch ("location"), and of the robot.

Values are drawn per patch from documented ranges with a generator seeded by the patch's own
profile seed, so the sound of a location is as fixed as its surface. The ranges of the paper's
hard pairs (paving/offroad, wood/linoleum, offroad/grass_medium_high, cobble/offroad) overlap on
purpose, and no class owns a frequency or a level: the robot's resonances are shared by all
classes (terrains change only their damping), and texture centres, grain rates and impact
gains of different classes overlap.
"""

from __future__ import annotations

import math

from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

import numpy as np

from terrain_gym.arguments import check_number, check_whole
from terrain_gym.profiles import ParamRange
from terrain_gym.terrains import TERRAIN_NAMES

_R = ParamRange

ACOUSTIC_PARAMS: tuple[str, ...] = (
    "texture_level",
    "texture_wavenumber_per_m",
    "texture_bandwidth_octaves",
    "impact_gain",
    "grain_density_per_m",
    "grain_frequency_hz",
    "grain_level",
    "modal_damping_scale",
    "floor_mode_hz",
    "floor_mode_level",
)
"""Per-patch acoustic parameters (see :data:`ACOUSTIC_RANGES` for meanings and ranges)."""


def _ranges(**kw: ParamRange) -> Mapping[str, ParamRange]:
    missing = set(ACOUSTIC_PARAMS) - set(kw)
    if missing:
        raise AssertionError(f"acoustic parameters missing: {sorted(missing)}")
    return MappingProxyType(kw)


_NO_GRAINS = {
    "grain_density_per_m": _R(0.0, 0.0, "no loose material on this surface"),
    "grain_frequency_hz": _R(2000.0, 2000.0, "unused without grains"),
    "grain_level": _R(0.0, 0.0, "no loose material on this surface"),
}
_NO_FLOOR = {
    "floor_mode_hz": _R(150.0, 150.0, "no suspended floor: mode unused"),
    "floor_mode_level": _R(0.0, 0.0, "ground-bearing surface, no floor resonance"),
}

ACOUSTIC_RANGES: Mapping[str, Mapping[str, ParamRange]] = MappingProxyType({
    # texture_level: rolling micro-texture level relative to the other parts (linear).
    # texture_wavenumber_per_m: centre of the micro-texture's spatial spectrum, cycles/m; the
    #   sound's centre frequency is this times the ground speed (spectra shift with speed).
    # impact_gain: strength of impacts at profile edges per unit impact velocity.
    # grain_*: Poisson grains (blades, pebbles) per metre travelled, their band and level.
    # modal_damping_scale: the robot's resonance Q is multiplied by this (soft ground damps).
    # floor_mode_*: resonance of a suspended floor excited through the wheel.
    "asphalt": _ranges(
        texture_level=_R(0.85, 1.2, "tyre-road noise grows with macrotexture (0.5-1.5 mm here): the main sound"),
        texture_wavenumber_per_m=_R(3000.0, 4500.0, "sub-mm aggregate asperities (0.2-0.3 mm)"),
        texture_bandwidth_octaves=_R(2.5, 3.5, "broadband tyre-road hiss"),
        impact_gain=_R(0.1, 0.3, "traffic-rounded aggregate edges give only a faint crackle"),
        modal_damping_scale=_R(0.9, 1.1, "rigid ground leaves the robot's modes undamped"),
        **_NO_GRAINS, **_NO_FLOOR,
    ),
    "mowed_grass": _ranges(
        texture_level=_R(0.25, 0.45, "soft contact: little rolling noise"),
        texture_wavenumber_per_m=_R(1500.0, 3000.0, "blades brushing the tread"),
        texture_bandwidth_octaves=_R(2.0, 3.0, "diffuse swish"),
        impact_gain=_R(0.05, 0.15, "soft turf swallows impacts"),
        grain_density_per_m=_R(250.0, 550.0, "short blades snapping under the tread"),
        grain_frequency_hz=_R(3000.0, 4500.0, "high, soft swish of short, thin blades"),
        grain_level=_R(0.45, 0.7, "the swish dominates on a lawn"),
        modal_damping_scale=_R(0.5, 0.65, "firm lawn soil damps the chassis less than long grass"),
        **_NO_FLOOR,
    ),
    "grass_medium_high": _ranges(
        texture_level=_R(0.2, 0.4, "soft contact: little rolling noise"),
        texture_wavenumber_per_m=_R(1000.0, 2500.0, "long blades and stems against the tyre"),
        texture_bandwidth_octaves=_R(2.0, 3.5, "diffuse rustle"),
        impact_gain=_R(0.1, 0.3, "hidden clods and stems; overlaps offroad's lower range"),
        grain_density_per_m=_R(700.0, 1200.0, "long blades and stems brushing and snapping"),
        grain_frequency_hz=_R(1500.0, 3000.0, "lower rustle of stems, overlapping gravel crackle (hard pair)"),
        grain_level=_R(0.8, 1.0, "rustle dominates in long grass"),
        modal_damping_scale=_R(0.35, 0.55, "soft soil damps the chassis"),
        **_NO_FLOOR,
    ),
    "paving": _ranges(
        texture_level=_R(0.45, 0.62, "slab faces are smoother than asphalt (texture RMS 0.1-0.3 mm): quieter rolling"),
        texture_wavenumber_per_m=_R(1500.0, 2500.0, "the slab face's fine-aggregate wear pattern"),
        texture_bandwidth_octaves=_R(1.5, 2.2, "smoother face, narrower noise than asphalt"),
        impact_gain=_R(0.8, 1.3, "joints and lips knock; overlaps offroad (hard pair)"),
        grain_density_per_m=_R(0.0, 40.0, "occasional sand and grit on the slabs"),
        grain_frequency_hz=_R(1500.0, 3500.0, "grit crunch, as gravel"),
        grain_level=_R(0.1, 0.3, "faint"),
        modal_damping_scale=_R(0.9, 1.1, "rigid ground"),
        **_NO_FLOOR,
    ),
    "cobble": _ranges(
        texture_level=_R(0.5, 0.9, "rough stone faces"),
        texture_wavenumber_per_m=_R(1200.0, 3000.0, "worn stone faces, coarser than asphalt"),
        texture_bandwidth_octaves=_R(2.0, 3.0, "broadband"),
        impact_gain=_R(0.9, 1.4, "stone-to-stone drops; overlaps offroad (hard pair)"),
        grain_density_per_m=_R(0.0, 60.0, "grit in the gaps"),
        grain_frequency_hz=_R(1500.0, 3500.0, "grit crunch"),
        grain_level=_R(0.1, 0.3, "faint"),
        modal_damping_scale=_R(0.9, 1.1, "rigid ground"),
        **_NO_FLOOR,
    ),
    "offroad": _ranges(
        texture_level=_R(0.5, 0.9, "gravel surface noise"),
        texture_wavenumber_per_m=_R(1200.0, 3000.0, "as cobble: stone surfaces (hard pair)"),
        texture_bandwidth_octaves=_R(2.0, 3.5, "broadband"),
        impact_gain=_R(0.6, 1.1, "stones knock; overlaps paving and cobble (hard pairs)"),
        grain_density_per_m=_R(300.0, 800.0, "pebbles shifting and crushing under the tyre"),
        grain_frequency_hz=_R(1500.0, 3200.0, "gravel crunch, overlapping long-grass rustle (hard pair)"),
        grain_level=_R(0.5, 0.9, "crunch is a main part of the gravel sound"),
        modal_damping_scale=_R(0.6, 0.85, "loose bed damps a little"),
        **_NO_FLOOR,
    ),
    "wood": _ranges(
        texture_level=_R(0.3, 0.5, "grain relief 20-100 um: quiet rolling; overlaps linoleum (hard pair)"),
        texture_wavenumber_per_m=_R(2500.0, 5000.0, "open grain and varnish texture, coarser than linoleum"),
        texture_bandwidth_octaves=_R(1.5, 2.5, "smooth surfaces give narrower noise"),
        impact_gain=_R(0.3, 0.6, "eased plank seams tick softly"),
        modal_damping_scale=_R(1.1, 1.4, "hard floor, the robot rings a little longer"),
        floor_mode_hz=_R(90.0, 220.0, "boards on joists (span 0.4-0.6 m) resonate low"),
        floor_mode_level=_R(0.5, 0.9, "wood resonates (hollow drum), also driven by the rolling load"),
        **_NO_GRAINS,
    ),
    "linoleum": _ranges(
        texture_level=_R(0.25, 0.45, "calendered sheet (RMS 10-50 um): quiet rolling; overlaps wood (hard pair)"),
        texture_wavenumber_per_m=_R(4800.0, 7000.0, "very fine texture, above asphalt's"),
        texture_bandwidth_octaves=_R(1.5, 2.5, "narrower noise"),
        impact_gain=_R(0.2, 0.5, "rare sheet seams"),
        modal_damping_scale=_R(1.0, 1.3, "hard floor on screed"),
        floor_mode_hz=_R(150.0, 300.0, "screed barely moves: a weak, stiff mode"),
        floor_mode_level=_R(0.05, 0.15, "slab-on-grade floors hardly resonate"),
        **_NO_GRAINS,
    ),
    "carpet": _ranges(
        texture_level=_R(0.15, 0.3, "pile muffles rolling noise (the flattest spectrum)"),
        texture_wavenumber_per_m=_R(1000.0, 3000.0, "fibres brushing the tread"),
        texture_bandwidth_octaves=_R(3.0, 4.0, "flat, diffuse spectrum (paper: carpet is flat)"),
        impact_gain=_R(0.0, 0.05, "pile absorbs impacts"),
        grain_density_per_m=_R(100.0, 300.0, "fibres released from the tread"),
        grain_frequency_hz=_R(4800.0, 6500.0, "fine fibres: the highest, softest brushing"),
        grain_level=_R(0.1, 0.25, "faint"),
        modal_damping_scale=_R(0.3, 0.5, "pile and underlay damp the chassis strongly"),
        **_NO_FLOOR,
    ),
})


@dataclass(frozen=True)
class AcousticPatchParams:
    """The drawn acoustic parameters of one patch (see :data:`ACOUSTIC_RANGES`)."""

    terrain: str
    texture_level: float
    texture_wavenumber_per_m: float
    texture_bandwidth_octaves: float
    impact_gain: float
    grain_density_per_m: float
    grain_frequency_hz: float
    grain_level: float
    modal_damping_scale: float
    floor_mode_hz: float
    floor_mode_level: float


def sample_acoustic_params(terrain: str, seed: int) -> AcousticPatchParams:
    """Draw a patch's acoustic parameters from a generator seeded by ``(seed, 0xA0D10)``.

    ``seed`` is the patch's profile seed, so a location sounds the same in every run.
    """
    if terrain not in ACOUSTIC_RANGES:
        raise ValueError(f"unknown terrain {terrain!r}; choose one of: {', '.join(TERRAIN_NAMES)}")
    rng = np.random.default_rng([seed, 0xA0D10])
    ranges = ACOUSTIC_RANGES[terrain]
    return AcousticPatchParams(terrain=terrain, **{k: ranges[k].sample(rng) for k in ACOUSTIC_PARAMS})


@dataclass(frozen=True)
class RobotAcoustics:
    """Sound sources of the robot itself, shared by every terrain.

    Attributes
    ----------
    modes_hz, modes_q, modes_gain : wheel, tyre-cavity and chassis-panel resonances (4 modes);
        typical of a 0.4 m aluminium chassis and 195 mm pneumatic tyres.
    gear_ratio : motor turns per wheel turn; the P3-DX's 12 V motors drive the wheels through
        a 38.3:1 gearhead (Pioneer 3 operations manual).
    gear_teeth : teeth of the first gear stage; the mesh frequency is shaft rate times this.
    commutator_segments : brush commutation events per motor turn (noise bursts).
    motor_level, electronics_hiss_level : levels of the motors (at full torque) and of the
        always-on electronics hiss, relative to rolling noise at 0.5 m/s and 34 N.
    reference_speed_mps, reference_force_n : where the gain law ``sqrt(F v)`` equals 1.
    rolling_threshold_mps : below this ground speed the rolling part is silent; it fades in over
        the next 0.05 m/s, so it is at full level from 0.10 m/s, the slowest speed the paper drove
        (section 4) and the slowest that datasets and classifiers count as rolling (``min_speed_mps``).
    edge_slope : profile slope above which the wheel meets an "edge" and an impact sounds.
    """

    modes_hz: tuple[float, ...] = (185.0, 430.0, 980.0, 2350.0)
    modes_q: tuple[float, ...] = (9.0, 14.0, 18.0, 22.0)
    modes_gain: tuple[float, ...] = (1.0, 0.8, 0.6, 0.35)
    gear_ratio: float = 38.3
    gear_teeth: int = 12
    commutator_segments: int = 7
    motor_level: float = 0.08
    electronics_hiss_level: float = 0.004
    reference_speed_mps: float = 0.5
    reference_force_n: float = 34.0
    rolling_threshold_mps: float = 0.05  # acoustic model 0.3; 0.1 before (fade ended at 0.15 m/s)
    edge_slope: float = 0.25

    def __post_init__(self) -> None:
        modes = (self.modes_hz, self.modes_q, self.modes_gain)
        if len({len(m) for m in modes}) != 1 or not self.modes_hz:
            raise ValueError(f"RobotAcoustics: modes_hz, modes_q and modes_gain must have one entry per mode, "
                             f"got lengths {[len(m) for m in modes]}")
        if not all(isinstance(f, (int, float)) and 0 < f < 20_000 for f in self.modes_hz):
            raise ValueError(f"RobotAcoustics.modes_hz must lie in (0, 20000) Hz, got {self.modes_hz}")
        for name, values in (("modes_q", self.modes_q), ("modes_gain", self.modes_gain)):
            if not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in values):
                raise ValueError(f"RobotAcoustics.{name} must be positive finite numbers, got {values}")
        # The gain law divides by the references: 0 or less would make every sample NaN.
        for name in ("gear_ratio", "reference_speed_mps", "reference_force_n"):
            check_number(getattr(self, name), f"RobotAcoustics.{name}", open_low=True)
        for name in ("motor_level", "electronics_hiss_level", "rolling_threshold_mps", "edge_slope"):
            check_number(getattr(self, name), f"RobotAcoustics.{name}")
        for name in ("gear_teeth", "commutator_segments"):
            check_whole(getattr(self, name), f"RobotAcoustics.{name}")
