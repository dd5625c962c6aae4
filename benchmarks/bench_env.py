"""The environment's full loop: physics, audio and classifier per 200 ms step, one core.

Figures: ``env_steps_per_s`` (steps per wall-clock second with the shipped clean DCNN-ST; a
step is 200 ms, so 50 steps/s is 10x real time; target >= 50), ``env_realtime_factor``, and
``env_overhead_ratio``: the full step time over the same environment's step time with audio
and classifier switched off (``belief_source="oracle"``; target <= 1.5). Both drive the
all-terrain course at 0.8 m/s after one untimed reset, the two environments stepped in
alternation (the same machine load for both).
"""

from __future__ import annotations

import time

import numpy as np


def _paired_step_seconds(full_source, n_steps: int) -> tuple[float, float]:
    """Wall time of ``n_steps`` steps of the full environment and of the bare one (oracle beliefs,
    no audio), stepped in alternation with the same actions, so that a busy machine slows both
    alike and the ratio stays meaningful."""
    from terrain_gym.envs.speed_adapt import SpeedAdaptEnv

    envs = [SpeedAdaptEnv(course="all_terrains", course_seed=0, belief_source=src) for src in (full_source, "oracle")]
    action = np.array([2.0 * 0.8 / 1.2 - 1.0], dtype=np.float32)
    wall = [0.0, 0.0]
    try:
        for env in envs:
            env.reset(seed=0)
        for step in range(n_steps):
            for i, env in enumerate(envs):
                start = time.perf_counter()
                _, _, terminated, truncated, _ = env.step(action)
                wall[i] += time.perf_counter() - start
                if terminated or truncated:
                    env.reset(seed=step + 1)
    finally:
        for env in envs:
            env.close()
    return wall[0], wall[1]


def run(quick: bool) -> dict[str, float | int | str]:
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)  # one core for the whole loop
    n = 20 if quick else 400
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
    with threadpool_limits(1):  # numpy's BLAS on one core too (the classifier's products)
        full_s, bare_s = _paired_step_seconds(source, n)
    full, bare = n / full_s, n / bare_s
    return {
        "env_steps_per_s": round(full, 1),
        "env_realtime_factor": round(full * 0.2, 2),
        "env_bare_steps_per_s": round(bare, 1),
        "env_overhead_ratio": round(bare / full, 3),
        "env_steps_measured": n,
        "env_bench_classifier": which,
    }
