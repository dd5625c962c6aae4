"""Physics throughput: the nine-terrain course with contact snapshots, one core.

Figures: ``physics_steps_per_s`` (physics steps per wall-clock second, snapshot included) and
``physics_realtime_factor`` (simulated seconds per wall-clock second). Target: >= 20x.
"""

from __future__ import annotations

import time

from terrain_gym.courses import make_course
from terrain_gym.simulator import SimConfig, TerrainSimulator


def run(quick: bool) -> dict[str, float | int]:
    config = SimConfig()
    course = make_course("all_terrains", seed=0)
    with TerrainSimulator(course, config) as sim:
        sim.set_target_speed(0.8)
        steps = 0
        chunk = 60
        limit = 2_000 if quick else 1_000_000
        start = time.perf_counter()
        while steps < limit and not sim.finished:
            sim.step(chunk)
            sim.drain_trace()
            steps += chunk
        wall = time.perf_counter() - start
    return {
        "physics_steps_per_s": round(steps / wall, 1),
        "physics_realtime_factor": round(steps * config.dt_s / wall, 2),
        "physics_hz": config.physics_hz,
        "physics_solver_iterations": config.solver_iterations,
        "physics_steps_measured": steps,
    }
