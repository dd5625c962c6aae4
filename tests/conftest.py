"""Shared fixtures: drives are expensive, so each one is run once per test session (once per
pytest-xdist worker: the suite runs on two, see pyproject.toml)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from terrain_gym.courses import Course, make_course
from terrain_gym.drive import drive_course
from terrain_gym.trace import ContactTrace

if os.environ.get("PYTEST_XDIST_WORKER"):
    # Two workers share two cores: torch's default of a thread per core would make each spin
    # against the other (classifiers/train.py: 1 thread trained 3-4x faster than 2 beside another job).
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # the processes the tests start, too
    import torch

    torch.set_num_threads(1)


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


@pytest.fixture
def ray_instance_to_itself(tmp_path_factory) -> Iterator[None]:
    """Holds a lock shared by every xdist worker (and every pytest run of this user) while the
    test runs: Ray does not support two local instances on one machine (ray.init's docs), and
    each Ray test starts its own."""
    from filelock import FileLock

    with FileLock(str(tmp_path_factory.getbasetemp().parent / "terrain-gym-ray.lock")):
        yield


@pytest.fixture(scope="session")
def street_hum_demand(tmp_path_factory) -> Path:
    """A DEMAND folder holding one street recording, STRAFFIC: a 300 Hz hum, 1 s at 16 kHz."""
    import soundfile as sf

    root = tmp_path_factory.mktemp("demand")
    (root / "STRAFFIC").mkdir()
    t = np.arange(16_000) / 16_000
    sf.write(str(root / "STRAFFIC" / "ch01.wav"), 0.3 * np.sin(2 * np.pi * 300.0 * t), 16_000, subtype="PCM_16")
    return root
