"""Classifier inference speed (DCNN-ST, 200 ms clips, W = 5), on the CPU.

``classifier_stream_ms_per_clip`` (target <= 1 ms; the paper: 12.23 ms on a GPU): one torch
thread, batch 1, a :class:`~classifiers.streaming.StreamingClassifier` fed one new 200 ms clip
at a time (spectrogram, the convolutional part for the new clip, the LSTM over the window),
median over the calls. ``classifier_batch_clips_per_s`` (target >= 2000): two torch threads,
:func:`~classifiers.streaming.batch_beliefs` over a recording of consecutive clips (each clip's
features computed once, all full windows in one LSTM call), best of three.

The shipped clean checkpoint is timed when present, else an untrained DCNN-ST of the same
configuration (the speed does not depend on the weights); ``classifier_bench_model`` says which.
``classifiers`` is imported inside :func:`run` (terrain_gym does not import it at module level).
"""

from __future__ import annotations

import statistics
import time

import numpy as np


def _model():
    from classifiers.checkpoint import load_checkpoint
    from classifiers.dcnn import DCNN, DCNNConfig
    from classifiers.frontend import FrontEnd
    from classifiers.shipped import shipped_checkpoint

    try:
        loaded = load_checkpoint(shipped_checkpoint("clean"))
        return loaded.model, loaded.frontend, "shipped clean"
    except FileNotFoundError:
        return DCNN(DCNNConfig()).eval(), FrontEnd().eval(), "untrained DCNN-ST (no shipped checkpoint)"


def run(quick: bool) -> dict[str, float | str]:
    import torch
    from threadpoolctl import threadpool_limits

    from classifiers.streaming import StreamingClassifier, batch_beliefs

    threads = torch.get_num_threads()
    model, frontend, which = _model()
    rng = np.random.default_rng(0)
    clips = (0.05 * rng.standard_normal((200 if quick else 1000, frontend.config.clip_samples))).astype(np.float32)
    try:
        torch.set_num_threads(1)
        stream = StreamingClassifier(model, frontend)
        with threadpool_limits(1):  # one thread: numpy's BLAS too
            for clip in clips[:20]:  # warm-up
                stream(clip)
            stream.reset()
            times = []
            for clip in clips:
                start = time.perf_counter()
                stream(clip)
                times.append(time.perf_counter() - start)
        torch.set_num_threads(2)
        batch_beliefs(model, frontend, clips[:50])  # warm-up
        best = float("inf")
        for _ in range(3):
            start = time.perf_counter()
            batch_beliefs(model, frontend, clips)
            best = min(best, time.perf_counter() - start)
    finally:
        torch.set_num_threads(threads)
    return {
        "classifier_stream_ms_per_clip": round(1000 * statistics.median(times), 3),
        "classifier_batch_clips_per_s": round(len(clips) / best, 1),
        "classifier_bench_model": which,
    }
