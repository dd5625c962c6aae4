"""The classifier checkpoints shipped in the package (``assets/models``)."""

from __future__ import annotations

import os
from pathlib import Path

from terrain_gym.resources import shipped_file

SHIPPED = {
    "clean": "dcnn_st_clean.pt",
    "noise-aware": "dcnn_st_noise_aware.pt",
    "mic-robust": "dcnn_st_mic_robust.pt",  # fine-tuned on random microphones (MODEL_CARD.md)
}


SHIPPED_DATA = {"data_seed": 0, "data_episodes": 294}
"""``generate --seed`` and episode count of the shipped models' training data (MODEL_CARD.md:
236 / 29 / 29 episodes): their checkpoints predate these entries, so they are recorded here."""


def shipped_checkpoint(kind: str = "clean") -> Path:
    """Filesystem path of a shipped checkpoint (``clean``, ``noise-aware`` or ``mic-robust``)."""
    if kind not in SHIPPED:
        raise ValueError(f"unknown shipped model {kind!r}; choose one of: {', '.join(SHIPPED)}")
    return shipped_file("models", SHIPPED[kind], missing=(
        f"the {kind} DCNN-ST checkpoint is not shipped in this build (assets/models/{SHIPPED[kind]}); "
        "pass --checkpoint PATH, or train one with `terrain-gym train-classifier`"))


def resolve_checkpoint(spec: str | os.PathLike[str]) -> Path:
    """A shipped model's name (``clean``, ``noise-aware``, ``mic-robust``) as its file, any other
    value as a path (unchecked: :func:`~classifiers.checkpoint.load_checkpoint` says what is wrong
    with it). A name wins over a file of that name in the working folder: write ``./clean`` for it."""
    if isinstance(spec, str) and spec in SHIPPED:
        return shipped_checkpoint(spec)
    return Path(spec)


def is_shipped(path: str | os.PathLike[str]) -> bool:
    """Whether the file at ``path`` is one of the shipped checkpoints (or a copy of one), however
    it was named: by name, by its path in the package or in a checkout, or copied elsewhere."""
    from terrain_gym.fileio import sha256_of

    target = Path(path)
    if not target.is_file():
        return False
    digest = None
    for kind in SHIPPED:
        try:
            shipped = shipped_checkpoint(kind)
        except FileNotFoundError:
            continue
        if shipped.stat().st_size == target.stat().st_size:  # the cheap test first
            digest = digest or sha256_of(target)
            if sha256_of(shipped) == digest:
                return True
    return False
