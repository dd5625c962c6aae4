"""Belief sources for the environments: a shipped or saved DCNN-ST as a streaming classifier."""

from __future__ import annotations

import os

from classifiers.checkpoint import load_checkpoint
from classifiers.shipped import SHIPPED, resolve_checkpoint
from classifiers.streaming import StreamingClassifier
from terrain_gym.terrains import TERRAIN_NAMES


def load_belief_source(spec: str | os.PathLike[str] = "clean",
                       classes: tuple[str, ...] = TERRAIN_NAMES) -> StreamingClassifier:
    """``"clean"``, ``"noise-aware"`` or ``"mic-robust"`` (the shipped DCNN-ST models) or a checkpoint path.

    Raises ``CheckpointError`` (a ``ValueError``) for a checkpoint of other classes, and
    ``FileNotFoundError`` for a missing file.
    """
    if isinstance(spec, str) and not spec.strip():  # Path("") is ".": it was called a folder
        raise ValueError(f"classifier {spec!r} is empty; use {', '.join(repr(k) for k in SHIPPED)} (the shipped "
                         "models), the path of a `terrain-gym train-classifier` checkpoint, or (in the environment) "
                         "'oracle' or a callable")
    path = resolve_checkpoint(spec)
    if path.is_dir():
        raise ValueError(f"classifier checkpoint {str(path)!r} is a folder; give the checkpoint file in it "
                         "(`terrain-gym train-classifier --out MODEL.pt` writes MODEL.pt)")
    if not path.is_file():
        raise FileNotFoundError(
            f"classifier checkpoint {str(path)!r} does not exist; use "
            f"{', '.join(repr(k) for k in SHIPPED)} (the shipped models), the path of a "
            "`terrain-gym train-classifier` checkpoint, or (in the environment) 'oracle' or a callable")
    loaded = load_checkpoint(path, classes=classes)
    return StreamingClassifier(loaded.model, loaded.frontend, classes=classes)
