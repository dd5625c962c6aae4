"""Audio rendering throughput: two wheels (plus motors and microphone), 44.1 kHz, one core.

``audio_procedural_realtime_factor``: the procedural model through the full renderer
(wheels, motors, shotgun chain), fed in 200 ms chunks as the environment does.
``audio_sample_realtime_factor``: the same with the shipped sample bank instead of the
procedural wheels. Targets: >= 200x and >= 500x. Physics is run before timing starts.
"""

from __future__ import annotations

import time

from terrain_gym.audio.bankgen import load_bank
from terrain_gym.audio.renderer import AcousticRenderer
from terrain_gym.courses import make_course
from terrain_gym.simulator import TerrainSimulator

CHUNK_STEPS = 48  # 200 ms at 240 Hz


def _realtime_factor(course, trace, bank=None) -> float:
    renderer = AcousticRenderer(course, "shotgun", seed=0, bank=bank)
    renderer.render(trace)  # warm-up: texture tables and filter designs are cached per patch
    renderer.reset()
    start = time.perf_counter()
    for i in range(0, len(trace), CHUNK_STEPS):
        renderer.render(trace[i : i + CHUNK_STEPS])
    return len(trace) / 240.0 / (time.perf_counter() - start)


def run(quick: bool) -> dict[str, float]:
    course = make_course("all_terrains", seed=0)
    with TerrainSimulator(course) as sim:
        sim.set_target_speed(0.8)
        sim.run_for(5.0 if quick else 30.0)
        trace = sim.drain_trace()
    return {
        "audio_procedural_realtime_factor": round(_realtime_factor(course, trace), 1),
        "audio_sample_realtime_factor": round(_realtime_factor(course, trace, bank=load_bank()), 1),
        "audio_chunk_s": CHUNK_STEPS / 240.0,
    }
