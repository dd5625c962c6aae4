"""The terrain catalogue: the paper's nine classes and their physical parameters.

Order and names follow the paper (section 4, figure 5). Each physical parameter is a
:class:`~terrain_gym.profiles.ParamRange`: the value of one patch ("location") is drawn
uniformly from it with the course's seeded generator, so two patches of the same class differ
as two real places do. Surface geometry parameters live in :mod:`terrain_gym.profiles`.

Friction in PyBullet is the product of the two bodies' coefficients; the wheels carry 1.0
(see ``assets/robots/p3dx.urdf``), so the numbers here are the tyre-terrain coefficients.
Rolling resistance is a dimensionless coefficient ``c_rr`` applied by the simulator as a
contact force ``c_rr * N`` against the wheel's ground velocity: PyBullet's own
``rollingFriction`` destabilised the multibody wheels above about 0.01 (the robot fell through
the heightfield in our test), so it is kept at 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import numpy as np

from terrain_gym.profiles import PROFILE_PARAM_RANGES, ParamRange, sample_profile_params

TERRAIN_NAMES: tuple[str, ...] = (
    "asphalt",
    "mowed_grass",
    "grass_medium_high",
    "paving",
    "cobble",
    "offroad",
    "wood",
    "linoleum",
    "carpet",
)
"""The nine classes in the paper's order; a class's index is its position here."""

TERRAIN_COLOURS: tuple[str, ...] = (
    "#404045", "#8fd175", "#1b7a3a", "#d6604d", "#8073ac", "#e08214", "#8c510a", "#4393c3", "#de77ae",
)
"""Display colour of each class (figures, the PyBullet GUI and camera frames): hues far apart
(ColorBrewer's diverging schemes), so that confusable classes (paving and linoleum, offroad and
wood: the earthy tones of 0.18.0 and before) stay apart in a stacked belief plot."""

OFF_COURSE = -1
"""Terrain index recorded for a point outside every patch."""

PHYSICS_PARAMS: tuple[str, ...] = (
    "lateral_friction",
    "rolling_resistance",
    "spinning_friction_m",
    "restitution",
    "contact_stiffness_n_per_m",
    "contact_damping_n_s_per_m",
)

RIGID = 0.0
"""Contact stiffness value meaning "rigid" (PyBullet's default hard contact)."""


@dataclass(frozen=True)
class TerrainSpec:
    """One terrain class: its description and the ranges of its physical parameters."""

    name: str
    indoor: bool
    description: str
    physics: Mapping[str, ParamRange]

    @property
    def index(self) -> int:
        return TERRAIN_NAMES.index(self.name)

    @property
    def profile(self) -> Mapping[str, ParamRange]:
        return PROFILE_PARAM_RANGES[self.name]


def _rigid() -> dict[str, ParamRange]:
    return {
        "contact_stiffness_n_per_m": ParamRange(RIGID, RIGID, "hard ground: PyBullet's rigid contact"),
        "contact_damping_n_s_per_m": ParamRange(RIGID, RIGID, "hard ground: PyBullet's rigid contact"),
    }


def _soft(k_lo: float, k_hi: float, d_lo: float, d_hi: float, why: str) -> dict[str, ParamRange]:
    return {
        "contact_stiffness_n_per_m": ParamRange(k_lo, k_hi, why),
        "contact_damping_n_s_per_m": ParamRange(
            d_lo, d_hi, "about critical damping 2*sqrt(k*m) for the ~3 kg borne by one wheel"
        ),
    }


def _spec(name: str, indoor: bool, description: str, **physics: ParamRange | dict) -> TerrainSpec:
    merged: dict[str, ParamRange] = {}
    for key, value in physics.items():
        if isinstance(value, dict):
            merged.update(value)
        else:
            merged[key] = value
    missing = set(PHYSICS_PARAMS) - set(merged)
    if missing:
        raise AssertionError(f"terrain {name}: physics parameters missing: {sorted(missing)}")
    return TerrainSpec(name, indoor, description, MappingProxyType(merged))


_R = ParamRange
TERRAINS: Mapping[str, TerrainSpec] = MappingProxyType(
    {
        spec.name: spec
        for spec in (
            _spec(
                "asphalt", False, "Road asphalt: hard, fine aggregate texture.",
                lateral_friction=_R(0.75, 0.90, "dry rubber on asphalt, mu 0.7-0.9 (tyre-road data)"),
                rolling_resistance=_R(0.010, 0.015, "hard rubber tyre on asphalt, c_rr ~0.01-0.015"),
                spinning_friction_m=_R(0.002, 0.004, "mu times ~4 mm contact-patch radius"),
                restitution=_R(0.05, 0.10, "rubber on a hard surface bounces little"),
                rigid=_rigid(),
            ),
            _spec(
                "mowed_grass", False, "Short lawn: soft, slightly uneven, draggy.",
                lateral_friction=_R(0.45, 0.60, "rubber on dry short grass, mu ~0.5"),
                rolling_resistance=_R(0.050, 0.080, "small wheel on lawn, c_rr 0.05-0.1 (Wong, Theory of Ground Vehicles)"),
                spinning_friction_m=_R(0.008, 0.014, "wider sunk contact patch resists turning"),
                restitution=_R(0.0, 0.02, "soft ground absorbs impacts"),
                soft=_soft(6.0e3, 1.2e4, 250.0, 380.0, "sinkage N/k of 3-5 mm under ~30 N per wheel"),
            ),
            _spec(
                "grass_medium_high", False, "Uncut grass over uneven soil: softer and draggier than lawn.",
                lateral_friction=_R(0.40, 0.55, "blades between tyre and soil lower the grip"),
                rolling_resistance=_R(0.080, 0.120, "long grass and soft soil, c_rr 0.08-0.15 (Wong)"),
                spinning_friction_m=_R(0.010, 0.018, "deeper sinkage, larger contact patch"),
                restitution=_R(0.0, 0.02, "soft ground absorbs impacts"),
                soft=_soft(4.0e3, 8.0e3, 200.0, 320.0, "sinkage N/k of 4-8 mm under ~30 N per wheel"),
            ),
            _spec(
                "paving", False, "Concrete paving slabs with joints.",
                lateral_friction=_R(0.65, 0.80, "rubber on concrete pavers, mu ~0.7"),
                rolling_resistance=_R(0.012, 0.020, "hard surface; joints add a little loss"),
                spinning_friction_m=_R(0.002, 0.004, "mu times ~4 mm contact-patch radius"),
                restitution=_R(0.05, 0.12, "hard slabs"),
                rigid=_rigid(),
            ),
            _spec(
                "cobble", False, "Rounded cobblestones (setts) with gaps.",
                lateral_friction=_R(0.55, 0.70, "polished granite setts grip less than asphalt"),
                rolling_resistance=_R(0.020, 0.030, "climbing stone domes costs energy, c_rr ~0.02-0.03"),
                spinning_friction_m=_R(0.002, 0.004, "mu times ~4 mm contact-patch radius"),
                restitution=_R(0.08, 0.15, "hard stone"),
                rigid=_rigid(),
            ),
            _spec(
                "offroad", False, "Gravel path with stones and undulation.",
                lateral_friction=_R(0.50, 0.65, "loose gravel rolls under the tyre"),
                rolling_resistance=_R(0.040, 0.070, "loose gravel, c_rr 0.04-0.08 (Wong)"),
                spinning_friction_m=_R(0.006, 0.012, "gravel piles up against a turning wheel"),
                restitution=_R(0.02, 0.08, "loose material damps bounces"),
                # Rigid: the stones under a 34 N wheel do not yield; looseness shows as drag.
                rigid=_rigid(),
            ),
            _spec(
                "wood", True, "Varnished wooden floor planks with seams.",
                lateral_friction=_R(0.45, 0.60, "rubber on varnished wood, mu ~0.5"),
                rolling_resistance=_R(0.008, 0.012, "hard smooth floor"),
                spinning_friction_m=_R(0.002, 0.003, "mu times ~4 mm contact-patch radius"),
                restitution=_R(0.15, 0.25, "planks on joists spring back (wood resonates)"),
                rigid=_rigid(),
            ),
            _spec(
                "linoleum", True, "Smooth linoleum: low friction.",
                lateral_friction=_R(0.25, 0.35, "hard rubber on polished, dusty linoleum, mu ~0.3"),
                rolling_resistance=_R(0.006, 0.010, "the smoothest floor in the set"),
                spinning_friction_m=_R(0.001, 0.002, "low mu, small contact patch"),
                restitution=_R(0.10, 0.18, "hard floor on screed"),
                rigid=_rigid(),
            ),
            _spec(
                "carpet", True, "Carpet pile: soft, high rolling resistance.",
                lateral_friction=_R(0.60, 0.80, "pile fibres grip the tyre"),
                rolling_resistance=_R(0.050, 0.080, "pile compression loss; small wheels on carpet c_rr 0.05-0.1"),
                spinning_friction_m=_R(0.006, 0.010, "pile resists scrubbing"),
                restitution=_R(0.0, 0.02, "pile absorbs impacts"),
                soft=_soft(1.5e4, 3.0e4, 400.0, 560.0, "pile compresses 1-2 mm under ~30 N"),
            ),
        )
    }
)


def terrain_index(name: str) -> int:
    """Return the class index of ``name``; raise ``ValueError`` listing the valid names."""
    try:
        return TERRAIN_NAMES.index(name)
    except ValueError:
        raise ValueError(
            f"unknown terrain {name!r}; choose one of: {', '.join(TERRAIN_NAMES)}"
        ) from None


@dataclass(frozen=True)
class PatchParams:
    """The drawn parameters of one patch: physics values and surface-profile values."""

    terrain: str
    lateral_friction: float
    rolling_resistance: float
    spinning_friction_m: float
    restitution: float
    contact_stiffness_n_per_m: float
    contact_damping_n_s_per_m: float
    profile: tuple[tuple[str, float], ...] = field(default=())

    @property
    def terrain_index(self) -> int:
        return terrain_index(self.terrain)

    @property
    def is_soft(self) -> bool:
        return self.contact_stiffness_n_per_m > RIGID

    @property
    def profile_params(self) -> dict[str, float]:
        return dict(self.profile)


def sample_patch_params(terrain: str, rng: np.random.Generator) -> PatchParams:
    """Draw one patch's parameters of class ``terrain`` from its documented ranges."""
    spec = TERRAINS[TERRAIN_NAMES[terrain_index(terrain)]]
    physics = {key: spec.physics[key].sample(rng) for key in PHYSICS_PARAMS}
    profile = sample_profile_params(terrain, rng)
    return PatchParams(terrain=terrain, profile=tuple(sorted(profile.items())), **physics)


@dataclass(frozen=True)
class Sinkage:
    """Slip sinkage of a soft terrain: a spinning wheel digs a rut it must then climb out of.

    Slip sinkage is the terramechanics effect that a wheel's sinkage grows with its slip ratio
    (Ding et al. 2011, "Slip-sinkage model for lunar/planetary rovers"; Wong, *Theory of Ground
    Vehicles*, ch. 2). Here, while the slip ratio exceeds ``critical_slip`` the rut deepens by
    ``dig_rate`` metres per metre of rim travel above a 0.7 m/s rim speed and per unit of excess
    slip (a fast-spinning tyre throws the soil out; a slow one compacts it and keeps its grip); rolling without slip the
    wheel climbs out of it over ``relax_m``. A rut of depth ``z`` adds ``2 z / r`` to the
    rolling-resistance coefficient (wheel radius ``r``): high slip feeds more resistance and more
    slip, and the robot bogs down. Linear, not the rut wall's exact slope ``sqrt(2 z / r)``,
    whose infinite gain at ``z = 0`` bogged the robot on any slip spike (measured).
    """

    critical_slip: float
    dig_rate: float
    relax_m: float = 0.2  # about a third of the 0.61 m wheel circumference


SINKAGE: Mapping[str, Sinkage] = MappingProxyType({
    # Critical slip ratios: above the 2-6 % these soils show at a steady walking pace (measured
    # with `terrain-gym drive --course all_terrains`), so a robot that spins its wheels digs in.
    "mowed_grass": Sinkage(critical_slip=0.08, dig_rate=0.6),  # short turf on firm soil: slow to dig
    "grass_medium_high": Sinkage(critical_slip=0.15, dig_rate=0.2),  # long grass over soft soil
    "offroad": Sinkage(critical_slip=0.06, dig_rate=0.8),  # loose gravel and sand
})
"""Terrains with slip sinkage (the hard surfaces have none), outside the per-patch draws so
existing seeds draw the same patches."""
