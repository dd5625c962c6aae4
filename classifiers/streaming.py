"""Streaming terrain beliefs: the classifier side of :class:`terrain_gym.beliefs.BeliefSource`.

:class:`StreamingClassifier` keeps the per-clip features of the last ``window`` clips; each new
clip costs one pass of the convolutional part and one LSTM pass over the window (the paper's
windowed LSTM starts from a zero state at each window). :func:`batch_beliefs` computes the
same beliefs for a whole recording at once; the two agree (tested to 1e-5).
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch

from classifiers.dcnn import DCNN
from classifiers.frontend import FrontEnd
from terrain_gym.terrains import TERRAIN_NAMES


class StreamingClassifier:
    """Beliefs over terrain classes, one probability vector per new clip.

    Parameters
    ----------
    model, frontend : a trained :class:`~classifiers.dcnn.DCNN` and its front end.
    classes : the class names of the model's outputs.
    """

    def __init__(self, model: DCNN, frontend: FrontEnd, classes: tuple[str, ...] = TERRAIN_NAMES) -> None:
        if model.config.n_classes != len(classes):
            raise ValueError(f"the model has {model.config.n_classes} outputs but {len(classes)} class names")
        self.model = model.eval()
        self.frontend = frontend.eval()
        self.classes = tuple(classes)
        self._features: deque[torch.Tensor] = deque(maxlen=model.config.window if model.config.lstm else 1)

    @property
    def clip_samples(self) -> int:
        return self.frontend.config.clip_samples

    def reset(self) -> None:
        """Forget earlier clips (a new episode)."""
        self._features.clear()

    @torch.inference_mode()  # no autograd bookkeeping: a batch-1 call is dominated by overheads
    def __call__(self, clip: np.ndarray) -> np.ndarray:
        audio = torch.as_tensor(np.asarray(clip, dtype=np.float32))
        if audio.shape != (self.clip_samples,):
            raise ValueError(f"expected one clip of shape ({self.clip_samples},), got {tuple(audio.shape)}")
        if not torch.isfinite(audio).all():
            raise ValueError("the clip contains NaN or infinite samples")
        feature = self.model.clip_features(self.frontend(audio[None]))  # (1, fc_units)
        self._features.append(feature)
        logits = self.model.head(torch.stack(list(self._features), dim=1))  # (1, n_classes)
        return torch.softmax(logits, dim=-1)[0].double().numpy()


@torch.inference_mode()
def batch_beliefs(model: DCNN, frontend: FrontEnd, clips: np.ndarray) -> np.ndarray:
    """Beliefs for consecutive clips of one recording, shape ``(n, n_classes)``.

    Clip ``i`` is classified from clips ``max(0, i - W + 1) .. i``, as the streaming classifier
    does after a reset.
    """
    model.eval()
    frontend.eval()
    audio = torch.as_tensor(np.asarray(clips, dtype=np.float32))
    features = model.clip_features(frontend(audio))  # (n, fc_units)
    window = model.config.window if model.config.lstm else 1
    first = min(window - 1, len(features))
    out = [model.head(features[: i + 1][None]) for i in range(first)]  # shorter windows at the start
    if len(features) > first:
        # Every later clip has a full window: all of them in one LSTM call.
        full = features.unfold(0, window, 1).transpose(1, 2)  # (n - W + 1, W, fc_units)
        out.append(model.head(full))
    return torch.softmax(torch.cat(out), dim=-1).double().numpy()
