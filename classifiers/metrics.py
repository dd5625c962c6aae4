"""Window predictions and the metrics computed from them, shared by training (validation) and
evaluation (``evaluate-classifier``, the SNR grid, the documented experiments)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from terrain_gym.dataset.shards import window_clips
from terrain_gym.terrains import TERRAIN_NAMES

if TYPE_CHECKING:
    from classifiers.dcnn import DCNN
    from classifiers.frontend import FrontEnd
    from classifiers.train import WindowSet


@torch.inference_mode()
def predict_windows(model: DCNN, frontend: FrontEnd, data: WindowSet, corrupt=None, batch_size: int = 1024) -> np.ndarray:
    """Predicted classes of ``data``'s windows, in ``data.index`` order. Each clip of an
    episode is corrupted (if ``corrupt``) and run through the convolutional part once; every
    window then reuses those features, as the streaming classifier does (the same logits as
    classifying each window's clips afresh, five times cheaper at W = 5)."""
    predicted = np.empty(len(data), dtype=np.int64)
    window = data.window
    for e, audio in enumerate(data.audio):
        mine = np.flatnonzero(data.index[:, 0] == e)
        if len(mine) == 0:
            continue
        ends = data.index[mine, 1]
        clips = torch.from_numpy(audio[: ends.max() + 1] / np.float32(32768.0))
        if corrupt is not None:
            clips = corrupt(clips)
        features = torch.cat([model.clip_features(frontend(clips[s : s + batch_size]))
                              for s in range(0, len(clips), batch_size)])
        rows = window_clips(ends, window)  # (windows, W)
        predicted[mine] = model.head(features[torch.from_numpy(rows)]).argmax(-1).numpy()
    return predicted


def confusion_of(truth: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """Window counts ``(classes, classes)``: rows the true class, columns the predicted one."""
    n = len(TERRAIN_NAMES)
    confusion = np.zeros((n, n), dtype=np.int64)
    np.add.at(confusion, (truth, predicted), 1)
    return confusion


def metrics_from_confusion(confusion: np.ndarray) -> dict[str, Any]:
    """Accuracy, macro precision and recall over the classes present, per-class recall and the
    confusion matrix with its axes spelled out (the JSON of ``evaluate-classifier``).

    Over no window at all (``n == 0``: a window longer than every patch leaves none within one
    terrain) accuracy and the macro averages are ``None``, as ``by_speed``'s empty groups are:
    0.0 read as a model that is always wrong, and numpy's "Mean of empty slice" warning reached
    the command's output as a note."""
    true = confusion.sum(axis=1)
    predicted = confusion.sum(axis=0)
    diag = np.diag(confusion)
    recall = np.where(true > 0, diag / np.maximum(true, 1), np.nan)
    precision = np.where(predicted > 0, diag / np.maximum(predicted, 1), 0.0)  # never predicted: 0
    present = true > 0
    n = int(confusion.sum())
    return {
        "accuracy": float(diag.sum() / n) if n else None,
        "macro_precision": float(precision[present].mean()) if present.any() else None,
        "macro_recall": float(recall[present].mean()) if present.any() else None,
        "per_class_recall": {TERRAIN_NAMES[k]: (None if np.isnan(recall[k]) else float(recall[k])) for k in range(len(recall))},
        # JSON writes keys sorted, so a reader needs the class order and the axes spelled out.
        "classes": list(TERRAIN_NAMES),
        "confusion": confusion.tolist(),
        "confusion_axes": "rows: true class, columns: predicted class (window counts, in the order of classes)",
        "n": n,
    }
