"""The default sample bank, rendered offline by the project's own procedural model.

``terrain-gym make-bank --out DIR`` drives the robot at 0.5 m/s over two locations of every
terrain and records the left wheel's dry sound (no motor, no microphone chain, no noise) with
the procedural wheel model; the bank shipped in ``assets/banks/default`` was made this way.
Real recordings replace it with ``--bank DIR`` wherever a bank is accepted.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from terrain_gym.arguments import check_seed
from terrain_gym.audio.controls import ControlBlock, ControlStream
from terrain_gym.audio.procedural import WheelVoice
from terrain_gym.audio.samplebank import Recording, SampleBank
from terrain_gym.courses import Course
from terrain_gym.resources import assets_path
from terrain_gym.simulator import SimConfig, TerrainSimulator
from terrain_gym.terrains import TERRAIN_NAMES
from terrain_gym.trace import ContactTrace

DEFAULT_BANK_PARTS = ("banks", "default")
BANK_SPEED_MPS = 0.5


def check_bank_request(seconds: object, locations: object, seed: object) -> None:
    """Raise ``ValueError`` (naming ``make-bank``'s flag) unless :func:`render_bank` can render it."""
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and 0.2 <= seconds <= 60.0):
        raise ValueError(f"--seconds must be a number of seconds in [0.2, 60] per recording, got {seconds}")
    if isinstance(locations, bool) or not isinstance(locations, int) or locations < 1:
        raise ValueError(f"--locations must be at least 1 recording per terrain, got {locations}")
    check_seed(seed, "--seed")


def _block(controls: ControlStream, trace: ContactTrace) -> ControlBlock:
    block = controls.push(trace)
    assert block is not None  # 0.2 s of driving or more (check_bank_request): hundreds of control points
    return block


def render_bank(seconds: float = 1.5, locations: int = 2, seed: int = 0,
                on_progress=None) -> SampleBank:
    """Render a bank: ``locations`` recordings of ``seconds`` per terrain at 0.5 m/s."""
    check_bank_request(seconds, locations, seed)
    cfg = SimConfig()
    recordings: dict[str, list[Recording]] = {}
    for t_index, terrain in enumerate(TERRAIN_NAMES):
        recs = []
        for loc in range(locations):
            loc_seed = seed * 1000 + t_index * 10 + loc
            lead = BANK_SPEED_MPS / cfg.max_acceleration_mps2 + 1.0
            course = Course([(terrain, BANK_SPEED_MPS * (lead + seconds) + 2.0)],
                            np.random.default_rng(loc_seed), name=f"bank-{terrain}-{loc}")
            controls = ControlStream(cfg.physics_hz)
            voice = WheelVoice(course, 0, seed=loc_seed, wheel_wear=0.2)
            with TerrainSimulator(course, cfg, camera=False) as sim:
                sim.set_target_speed(BANK_SPEED_MPS)
                sim.run_for(lead)
                voice.render(_block(controls, sim.drain_trace()))
                sim.run_for(seconds)
                trace = sim.drain_trace()
            audio = voice.render(_block(controls, trace))
            force = float(np.mean(trace.normal_force_n[:, 0]))
            recs.append(Recording(Path(f"{terrain}/location{loc}.wav"), audio, BANK_SPEED_MPS, force))
            if on_progress is not None:
                on_progress()
        recordings[terrain] = recs
    # One gain for the whole bank: the terrains keep their relative levels.
    peak = max(float(np.abs(r.audio).max()) for recs in recordings.values() for r in recs)
    scale = 0.5 / max(peak, 1e-9)
    return SampleBank({t: [Recording(r.path, r.audio * scale, r.speed_mps, r.normal_force_n) for r in recs]
                       for t, recs in recordings.items()})


SHIPPED_BANK = "default"
"""The name that stands for the shipped bank wherever a bank folder is asked for (``--bank
default``); a folder of that name in the working folder is ``./default``."""

PROCEDURAL = "none"
"""The ``--bank`` value (and ``bank=``) that asks for the procedural wheels, as leaving it out does."""


def bank_option(value: Any, option: str = "--bank") -> Any:
    """A bank option as the code keeps it: None for the procedural wheels (None or ``"none"``),
    else the value (a folder, ``"default"``, a ``SampleBank``); an empty string, which would
    name the working folder, is refused naming ``option``."""
    if value is None or (isinstance(value, str) and value == PROCEDURAL):
        return None
    if isinstance(value, str) and not value.strip():
        raise ValueError(f"{option} is empty: give a folder, {SHIPPED_BANK} (the shipped bank) or {PROCEDURAL} "
                         "(the procedural wheels)")
    return value


def load_bank(folder: str | os.PathLike[str] | None = None) -> SampleBank:
    """Load a bank folder, or the shipped default bank when ``folder`` is None or ``"default"``."""
    if folder is not None and folder != SHIPPED_BANK:
        return SampleBank.load(folder)
    from importlib.resources import as_file

    with as_file(assets_path(*DEFAULT_BANK_PARTS)) as path:
        return SampleBank.load(path)
