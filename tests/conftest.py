"""Shared fixtures: drives are expensive, so each one is run once per test session."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from terrain_gym.courses import Course, make_course
from terrain_gym.drive import drive_course
from terrain_gym.trace import ContactTrace


def single_patch(terrain: str, length_m: float = 6.0, seed: int = 0) -> Course:
    return Course([(terrain, length_m)], np.random.default_rng(seed), name=terrain)


@pytest.fixture(scope="session")
def all_terrains_drive() -> tuple[Course, ContactTrace]:
    course = make_course("all_terrains", seed=0)
    return course, drive_course(course, 0.6)


@pytest.fixture(scope="session")
def campus_drive() -> tuple[Course, ContactTrace]:
    course = make_course("campus", seed=1)
    return course, drive_course(course, 0.6)


@pytest.fixture(scope="session")
def street_hum_demand(tmp_path_factory) -> Path:
    """A DEMAND folder holding one street recording, STRAFFIC: a 300 Hz hum, 1 s at 16 kHz."""
    import soundfile as sf

    root = tmp_path_factory.mktemp("demand")
    (root / "STRAFFIC").mkdir()
    t = np.arange(16_000) / 16_000
    sf.write(str(root / "STRAFFIC" / "ch01.wav"), 0.3 * np.sin(2 * np.pi * 300.0 * t), 16_000, subtype="PCM_16")
    return root
