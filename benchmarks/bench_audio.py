"""Audio rendering throughput at 44.1 kHz on one core, from a recorded 30 s trace.

``audio_procedural_realtime_factor`` / ``audio_sample_realtime_factor`` (targets 200x, 500x):
the two wheels' sound from the trace (control stream plus two wheel voices, procedural or the
shipped sample bank), fed in 1 s chunks as the dataset generator renders. Beside them:
``*_200ms`` the same in the environment's 200 ms clips, and ``audio_pipeline_*`` the whole
renderer (wheels, motors, shotgun chain) in 200 ms clips; ``noise_synthesis_realtime_factor_slowest``
the slowest of the seven synthetic noise stand-ins. Physics runs before timing starts; each
figure is the best of three runs (two for the noise).
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from terrain_gym.audio.bankgen import load_bank
from terrain_gym.audio.controls import ControlStream
from terrain_gym.audio.renderer import AcousticRenderer
from terrain_gym.courses import make_course
from terrain_gym.simulator import TerrainSimulator
from terrain_gym.trace import ContactTrace

PHYSICS_HZ = 240


def _best_factor(run: Callable[[], None], seconds: float, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    return round(seconds / best, 1)


def _wheels(renderer: AcousticRenderer, chunks: list[ContactTrace]) -> Callable[[], None]:
    def run() -> None:
        renderer.reset()
        controls = ControlStream(PHYSICS_HZ)
        for chunk in chunks:
            block = controls.push(chunk)
            for voice in renderer.voices:
                voice.render(block)
    return run


def _pipeline(renderer: AcousticRenderer, chunks: list[ContactTrace]) -> Callable[[], None]:
    def run() -> None:
        renderer.reset()
        for chunk in chunks:
            renderer.render(chunk)
    return run


def run(quick: bool) -> dict[str, float]:
    course = make_course("all_terrains", seed=0)
    seconds = 5.0 if quick else 30.0
    with TerrainSimulator(course) as sim:
        sim.set_target_speed(0.8)
        sim.run_for(seconds)
        trace = sim.drain_trace()
    second = [trace[i : i + PHYSICS_HZ] for i in range(0, len(trace), PHYSICS_HZ)]
    clips = [trace[i : i + 48] for i in range(0, len(trace), 48)]
    out: dict[str, float] = {}
    for name, bank in (("procedural", None), ("sample", load_bank())):
        renderer = AcousticRenderer(course, "shotgun", seed=0, bank=bank)
        renderer.render(trace)  # warm-up: per-patch texture tables and filters are cached
        out[f"audio_{name}_realtime_factor"] = _best_factor(_wheels(renderer, second), seconds)
        out[f"audio_{name}_realtime_factor_200ms"] = _best_factor(_wheels(renderer, clips), seconds)
        out[f"audio_pipeline_{name}_realtime_factor"] = _best_factor(_pipeline(renderer, clips), seconds)
    # The slowest ambient-noise stand-in: 10 s of each synthesised (was a timed unit test, < 0.3 s).
    from terrain_gym.audio.noise import NOISE_CATEGORIES, synthesize

    out["noise_synthesis_realtime_factor_slowest"] = min(
        _best_factor(lambda: synthesize(cat, 10 * 44_100, np.random.default_rng(0)), 10.0, repeats=2)
        for cat in NOISE_CATEGORIES)
    return out
