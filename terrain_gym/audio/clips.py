"""Recording a clip of one terrain: drive, render, optionally add ambient noise.

This is the job behind ``terrain-gym audio`` and the spectrogram figures; the environment
and the dataset generator use :class:`~terrain_gym.audio.renderer.AcousticRenderer` directly.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from terrain_gym.arguments import check_seed
from terrain_gym.audio.microphones import MicrophoneSpec, seeded_microphone
from terrain_gym.audio.renderer import AcousticRenderer
from terrain_gym.courses import Course
from terrain_gym.simulator import SimConfig, TerrainSimulator, check_speed
from terrain_gym.terrains import terrain_index
from terrain_gym.trace import ContactTrace


@dataclass(frozen=True)
class TerrainClip:
    """A recorded clip and where it came from.

    Attributes
    ----------
    audio : the microphone signal, float32 ``(n,)`` at 44.1 kHz.
    capsule : the robot's sound at the capsule before noise and microphone chain.
    ambient : the scaled ambient noise at the capsule (zeros when clean).
    trace : the contact trace of the recorded part.
    course : the single-terrain course driven.
    microphone : the microphone it was recorded with (for ``random``, the one drawn from the seed).
    """

    audio: np.ndarray
    capsule: np.ndarray
    ambient: np.ndarray
    trace: ContactTrace
    course: Course
    microphone: MicrophoneSpec


def record_terrain(
    terrain: str,
    speed_mps: float,
    seconds: float,
    microphone: str | MicrophoneSpec = "shotgun",
    seed: int = 0,
    bank: object | None = None,
    noise: str | None = None,
    snr_db: float | None = None,
    noise_bank: object | None = None,
    config: SimConfig | None = None,
    demand: str | os.PathLike[str] | None = None,
) -> TerrainClip:
    """Drive a straight patch of ``terrain`` at ``speed_mps`` and record ``seconds`` of sound.

    The robot first ramps up to speed and settles (not recorded). With ``noise`` (a category
    of :mod:`terrain_gym.audio.noise`), ambient noise is added at the capsule at ``snr_db``
    relative to the robot's sound, then picked up as the microphone does (the shotgun rejects
    10 dB of it), before the microphone chain. ``microphone`` is a spec or a name of
    :data:`~terrain_gym.audio.microphones.MICROPHONE_CHOICES` (``random``: drawn from ``seed``).
    The noise comes from ``noise_bank``, else from the DEMAND folder ``demand`` (categories it
    lacks, and white, synthetic), else from the synthetic stand-ins.
    """
    terrain_index(terrain)
    cfg = config or SimConfig()
    speed = check_speed(speed_mps, cfg.max_speed_mps)
    if not (math.isfinite(seconds) and 0.01 <= seconds <= 600.0):  # under 10 ms: not one sample block
        raise ValueError(f"seconds must be in [0.01, 600], got {seconds}")
    check_seed(seed)
    if noise is not None:  # an unknown name first: adding the SNR would not help
        from terrain_gym.audio.noise import check_category

        check_category(noise)
    if noise is not None and (snr_db is None or (isinstance(snr_db, (int, float, np.integer, np.floating))
                                                  and not math.isfinite(snr_db))):
        raise ValueError("a noise (--noise, noise=) needs a finite SNR in dB (--snr, snr_db=)")
    if noise is not None:
        from terrain_gym.audio.noise import check_demand_covers, check_snr_db

        check_snr_db(snr_db)  # a string or a list is named here, not a TypeError above
        if demand is not None:
            check_demand_covers(demand, noise)
    if demand is not None and noise is None:
        raise ValueError("--demand needs --noise: name the category to mix in")
    if snr_db is not None and noise is None:  # it would be ignored silently
        raise ValueError("an SNR (--snr, snr_db=) needs a noise to mix in (--noise, noise=): name a category or drop it")
    lead_s = speed / cfg.max_acceleration_mps2 + 1.0
    length = max(3.0, speed * (seconds + lead_s) + 1.5)
    course = Course([(terrain, length)], np.random.default_rng(seed), name=f"{terrain}-clip")
    if isinstance(microphone, str):
        microphone = seeded_microphone(microphone, seed)
    renderer = AcousticRenderer(course, microphone, seed=seed, bank=bank, physics_hz=cfg.physics_hz)
    with TerrainSimulator(course, cfg, camera=False) as sim:
        sim.set_target_speed(speed)
        sim.run_for(lead_s)
        renderer.render(sim.drain_trace())  # ramp and settling: rendered to keep state, dropped
        sim.run_for(seconds)
        trace = sim.drain_trace()
    capsule = renderer.render_capsule(trace)
    ambient = np.zeros_like(capsule)
    if noise is not None:
        from terrain_gym.audio.noise import NoiseBank, mix_at_snr

        rng = np.random.default_rng([seed, 0xA3B])
        bank_ = noise_bank if noise_bank is not None else NoiseBank.create(rng, max(10.0, seconds), demand=demand)
        segment = bank_.segment(noise, len(capsule), rng)  # type: ignore[attr-defined]
        _, ambient = mix_at_snr(capsule, segment, float(snr_db))  # type: ignore[arg-type]
    audio = renderer.microphone(capsule, ambient)
    return TerrainClip(audio=audio, capsule=capsule, ambient=ambient, trace=trace, course=course,
                       microphone=microphone)
