"""Compact log spectrograms of clips, the ``audio`` observation of end-to-end policies."""

from __future__ import annotations

import numpy as np

FRAME = 2048  # the paper's N_f: Hamming window, 50 % overlap, the lower 512 bins (paper, section 3.1)
HOP = FRAME // 2
BINS = 512
BANDS = 32  # 512 bins pooled into 32 bands of 345 Hz: an MLP's input stays small (7 x 32 a clip)
FLOOR_DB = -80.0  # dynamic range kept below the clip's peak


def n_frames(clip_samples: int) -> int:
    if clip_samples < FRAME:
        raise ValueError(f"a clip needs at least {FRAME} samples for the spectrogram, got {clip_samples}")
    return 1 + (clip_samples - FRAME) // HOP


def log_spectrogram(clip: np.ndarray) -> np.ndarray:
    """``(frames, 32)`` band energies in dB relative to the clip's peak, scaled to ``[-1, 0]``."""
    x = np.asarray(clip, dtype=np.float64)
    frames = n_frames(x.size)
    idx = np.arange(FRAME)[None, :] + HOP * np.arange(frames)[:, None]
    spec = np.abs(np.fft.rfft(x[idx] * np.hamming(FRAME), axis=1))[:, :BINS] ** 2
    bands = spec.reshape(frames, BANDS, BINS // BANDS).mean(axis=2)
    db = 10.0 * np.log10(bands + 1e-20)
    db = np.maximum(db - db.max(), FLOOR_DB)
    return (db / -FLOOR_DB).astype(np.float32)
