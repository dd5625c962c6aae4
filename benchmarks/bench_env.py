"""The environment's full loop: physics, audio and classifier per 200 ms step, one core.

Figures: ``env_steps_per_s`` (steps per wall-clock second with the shipped clean DCNN-ST; a
step is 200 ms, so 50 steps/s is 10x real time; target >= 50), ``env_realtime_factor``, and
``env_overhead_ratio``: the full step time over the same environment's step time with audio
and classifier switched off (``belief_source="oracle"``; target <= 1.5). Both drive the
all-terrain course at 0.8 m/s after one untimed reset.
"""

from __future__ import annotations

import time

import numpy as np


def _steps_per_s(belief_source, n_steps: int) -> float:
    from terrain_gym.envs.speed_adapt import SpeedAdaptEnv

    env = SpeedAdaptEnv(course="all_terrains", course_seed=0, belief_source=belief_source)
    action = np.array([2.0 * 0.8 / 1.2 - 1.0], dtype=np.float32)
    env.reset(seed=0)
    done, steps, wall = False, 0, 0.0
    while steps < n_steps:
        if done:
            env.reset(seed=steps)
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        wall += time.perf_counter() - start
        done = terminated or truncated
        steps += 1
    env.close()
    return steps / wall


def run(quick: bool) -> dict[str, float | int | str]:
    import torch

    torch.set_num_threads(1)  # one core for the whole loop
    n = 20 if quick else 150
    from classifiers.shipped import shipped_checkpoint

    try:
        shipped_checkpoint("clean")
        source, which = "clean", "shipped clean DCNN-ST"
    except FileNotFoundError:  # an untrained DCNN-ST of the same size runs at the same speed
        from classifiers.dcnn import DCNN, DCNNConfig
        from classifiers.frontend import FrontEnd
        from classifiers.streaming import StreamingClassifier

        frontend = FrontEnd()
        frontend.fit_mean([torch.zeros(1, 8820)])
        source, which = StreamingClassifier(DCNN(DCNNConfig.variant("m4")), frontend), "untrained DCNN-ST"
    full = _steps_per_s(source, n)
    bare = _steps_per_s("oracle", n)
    return {
        "env_steps_per_s": round(full, 1),
        "env_realtime_factor": round(full * 0.2, 2),
        "env_bare_steps_per_s": round(bare, 1),
        "env_overhead_ratio": round(bare / full, 3),
        "env_steps_measured": n,
        "env_bench_classifier": which,
    }
