"""The classifier checkpoints shipped in the package (``assets/models``)."""

from __future__ import annotations

from importlib.resources import as_file
from pathlib import Path

from terrain_gym.resources import assets_path

SHIPPED = {"clean": "dcnn_st_clean.pt", "noise-aware": "dcnn_st_noise_aware.pt"}


def shipped_checkpoint(kind: str = "clean") -> Path:
    """Filesystem path of a shipped checkpoint (``clean`` or ``noise-aware``)."""
    if kind not in SHIPPED:
        raise ValueError(f"unknown shipped model {kind!r}; choose one of: {', '.join(SHIPPED)}")
    try:
        node = assets_path("models", SHIPPED[kind])
    except FileNotFoundError:
        raise FileNotFoundError(
            f"the {kind} DCNN-ST checkpoint is not shipped in this build (assets/models/{SHIPPED[kind]}); "
            "pass --checkpoint PATH, or train one with `terrain-gym train-classifier`"
        ) from None
    with as_file(node) as path:  # a real file inside an installed package
        return Path(path)
