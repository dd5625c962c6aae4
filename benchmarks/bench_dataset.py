"""Dataset generation throughput, one worker.

``generate_realtime_factor``: hours of audio per hour of wall time for ``generate`` with one
worker, physics included (target >= 25x). ``render_traces_realtime_factor``: the same for
``render-traces`` re-rendering the saved traces with another microphone (target >= 150x).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from terrain_gym.dataset.generator import GenerateParams, generate, render_traces


def run(quick: bool) -> dict[str, float]:
    params = GenerateParams(hours=0.015 if quick else 0.06, seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        start = time.perf_counter()
        manifest = generate(root / "generated", params, workers=1)
        gen_wall = time.perf_counter() - start
        audio_s = manifest["duration_s"]["total"]
        start = time.perf_counter()
        render_traces(root / "generated", root / "rendered", mic="phone")
        render_wall = time.perf_counter() - start
    return {
        "generate_realtime_factor": round(audio_s / gen_wall, 1),
        "render_traces_realtime_factor": round(audio_s / render_wall, 1),
        "generate_audio_s_measured": round(audio_s, 1),
    }
