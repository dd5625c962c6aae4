"""The Pioneer P3-DX model: geometry read from the shipped URDF (the single source of truth)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache

from terrain_gym.resources import assets_path

URDF_PARTS = ("robots", "p3dx.urdf")
WHEEL_JOINTS = ("left_wheel_joint", "right_wheel_joint")


@dataclass(frozen=True)
class RobotGeometry:
    """Numbers the controller and the contact sensing need, parsed from the URDF.

    Attributes
    ----------
    wheel_radius_m : drive-wheel radius (collision sphere radius).
    track_m : distance between the two drive-wheel centres.
    axle_height_m : wheel-centre height above flat ground, i.e. the wheel radius.
    base_height_m : height of the base link's origin (chassis centre) above flat ground.
    total_mass_kg : sum of the link masses.
    axle_ahead_m : how far the drive axle sits ahead of the base link's origin.
    length_m, width_m : chassis collision-box footprint.
    """

    wheel_radius_m: float
    track_m: float
    axle_height_m: float
    base_height_m: float
    total_mass_kg: float
    axle_ahead_m: float
    length_m: float
    width_m: float


def _xyz(text: str | None) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in (text or "0 0 0").split())
    return x, y, z


@lru_cache(maxsize=1)
def robot_geometry() -> RobotGeometry:
    """Parse the shipped P3-DX URDF once and return its geometry."""
    root = ET.fromstring(assets_path(*URDF_PARTS).read_text())
    links = {link.get("name"): link for link in root.iter("link")}
    joints = {joint.get("name"): joint for joint in root.iter("joint")}
    left, right = (joints[name] for name in WHEEL_JOINTS)
    wheel_link = links[left.find("child").get("link")]  # type: ignore[union-attr]
    sphere = wheel_link.find("collision/geometry/sphere")
    if sphere is None:
        raise ValueError("p3dx.urdf: the wheel collision shape must be a sphere")
    radius = float(sphere.get("radius"))  # type: ignore[arg-type]
    x_axle, y_left, z_axle = _xyz(left.find("origin").get("xyz"))  # type: ignore[union-attr]
    _, y_right, _ = _xyz(right.find("origin").get("xyz"))  # type: ignore[union-attr]
    box = links["chassis"].find("collision/geometry/box")
    length, width, _ = _xyz(box.get("size"))  # type: ignore[union-attr]
    mass = sum(float(m.attrib["value"]) for m in root.iter("mass"))
    return RobotGeometry(
        wheel_radius_m=radius,
        track_m=abs(y_left - y_right),
        axle_height_m=radius,
        base_height_m=radius - z_axle,
        total_mass_kg=mass,
        axle_ahead_m=x_axle,
        length_m=length,
        width_m=width,
    )
