"""Streaming terrain beliefs: the classifier side of :class:`terrain_gym.beliefs.BeliefSource`.

:class:`StreamingClassifier` keeps the last ``window`` clips' LSTM input projections; each new
clip costs one pass of the convolutional part and one LSTM recurrence over the window (the
paper's windowed LSTM starts from a zero state at each window). :func:`batch_beliefs` computes the
same beliefs for a whole recording at once; the two agree (tested to 1e-5).
"""

from __future__ import annotations

from collections import deque
from typing import Sequence

import numpy as np
import torch
from scipy.special import expit
from torch import nn

from classifiers.dcnn import DCNN
from classifiers.frontend import FrontEnd
from terrain_gym.terrains import TERRAIN_NAMES


class FastClipFeatures:
    """:meth:`DCNN.clip_features <classifiers.dcnn.DCNN.clip_features>` for inference, as plain
    matrix products in a time-major layout.

    At batch 1 a 7-frame clip makes every ``Conv1d`` call tiny and torch's per-call overhead
    dominates (1.4 ms for the twelve convolutions, measured); here each kernel-3 convolution is
    one ``addmm`` over the three time-shifted copies of the input ``(T, 3 C)`` against weights
    rearranged once at construction, and each CCCP one ``addmm``. Same results as the model
    (to float rounding; the streaming tests compare against batch inference at 1e-5). Eval mode
    only (no dropout); rebuild it after changing the model's weights.
    """

    def __init__(self, model: DCNN) -> None:
        self.model = model
        self.blocks: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, bool]] = []
        layers = list(model.convolutions)  # [conv, ReLU, cccp, ReLU, (MaxPool1d)] per block
        i = 0
        while i < len(layers):
            conv, cccp = layers[i], layers[i + 2]
            pool = i + 4 < len(layers) and isinstance(layers[i + 4], nn.MaxPool1d)
            w3 = conv.weight.detach().permute(2, 1, 0).reshape(-1, conv.out_channels).contiguous()  # (3 C_in, C_out)
            w1 = cccp.weight.detach()[..., 0].t().contiguous()  # (C, C)
            self.blocks.append((w3, conv.bias.detach(), w1, cccp.bias.detach(), pool))
            i += 5 if pool else 4

    @torch.inference_mode()
    def __call__(self, spec: torch.Tensor) -> torch.Tensor:
        """``(B, bins, frames)`` -> ``(B, fc_units)``."""
        b = spec.shape[0]
        x = spec.transpose(1, 2)  # (B, T, C): time-major
        for w3, b3, w1, b1, pool in self.blocks:
            t = x.shape[1]
            xp = torch.nn.functional.pad(x, (0, 0, 1, 1))  # zero padding 1 in time, as Conv1d(padding=1)
            u = torch.cat([xp[:, :-2], xp[:, 1:-1], xp[:, 2:]], dim=-1).reshape(b * t, -1)
            y = torch.relu_(torch.addmm(b3, u, w3))
            y = torch.relu_(torch.addmm(b1, y, w1)).reshape(b, t, -1)
            if pool:
                if t % 2:  # ceil mode: the last frame pools with itself
                    y = torch.cat([y, y[:, -1:]], dim=1)
                y = y.reshape(b, -1, 2, y.shape[-1]).amax(dim=2)
            x = y
        m = self.model
        if m.config.gsp:
            pooled = torch.cat([x.amax(dim=1), x.pow(2).sum(dim=1).sqrt(), x.mean(dim=1)], dim=-1)
            x = m.gsp_combine(pooled)
        else:
            x = x.transpose(1, 2).flatten(1)  # the model flattens (C, T)
        return m.fc(x)


class FastWindowHead:
    """:meth:`DCNN.head <classifiers.dcnn.DCNN.head>` for one window at a time, in numpy.

    At batch 1 ``nn.LSTM`` over five clips costs about 0.3 ms in per-call overheads; here each
    clip's LSTM input projection ``x W_ih + b_ih + b_hh`` is computed once, when the clip
    arrives (:meth:`project`), and a window costs only the recurrence (:meth:`logits`, about
    0.09 ms at W = 5). Gate order and equations are torch's (i, f, g, o). Rebuild it after
    changing the model's weights.
    """

    def __init__(self, model: DCNN) -> None:
        def array(t: torch.Tensor) -> np.ndarray:
            return t.detach().cpu().numpy().astype(np.float32)

        self.lstm = model.config.lstm
        self.w_out = array(model.classifier.weight).T.copy()
        self.b_out = array(model.classifier.bias)
        if self.lstm:
            lstm = model.lstm
            self.w_ih = array(lstm.weight_ih_l0).T.copy()  # (fc_units, 4 H)
            self.w_hh = array(lstm.weight_hh_l0).T.copy()  # (H, 4 H)
            self.bias = array(lstm.bias_ih_l0 + lstm.bias_hh_l0)
            self.hidden = self.w_hh.shape[0]

    def project(self, feature: np.ndarray) -> np.ndarray:
        """What the window keeps of a clip: its LSTM input projection (its features without an LSTM)."""
        return feature @ self.w_ih + self.bias if self.lstm else feature

    def logits(self, window: Sequence[np.ndarray]) -> np.ndarray:
        """Logits of the window's last clip from the projections of its clips, oldest first."""
        if not self.lstm:
            return window[-1] @ self.w_out + self.b_out
        n = self.hidden
        h = np.zeros(n, dtype=np.float32)
        c = np.zeros(n, dtype=np.float32)
        for projected in window:  # the state starts at zero for each window, as in DCNN.head
            z = projected + h @ self.w_hh
            i, f, o = expit(z[:n]), expit(z[n : 2 * n]), expit(z[3 * n :])
            c = f * c + i * np.tanh(z[2 * n : 3 * n])
            h = o * np.tanh(c)
        return h @ self.w_out + self.b_out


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
        self._window: deque[np.ndarray] = deque(maxlen=model.config.window if model.config.lstm else 1)
        self._clip_features = FastClipFeatures(self.model)
        self._head = FastWindowHead(self.model)

    @property
    def clip_samples(self) -> int:
        return self.frontend.config.clip_samples

    def reset(self) -> None:
        """Forget earlier clips (a new episode)."""
        self._window.clear()

    @torch.inference_mode()  # no autograd bookkeeping: a batch-1 call is dominated by overheads
    def __call__(self, clip: np.ndarray) -> np.ndarray:
        audio = torch.as_tensor(np.asarray(clip, dtype=np.float32))
        if audio.shape != (self.clip_samples,):
            raise ValueError(f"expected one clip of shape ({self.clip_samples},), got {tuple(audio.shape)}")
        if not torch.isfinite(audio).all():
            raise ValueError("the clip contains NaN or infinite samples")
        feature = self._clip_features(self.frontend(audio[None]))[0].numpy()  # (fc_units,)
        self._window.append(self._head.project(feature))
        logits = self._head.logits(self._window).astype(np.float64)
        p = np.exp(logits - logits.max())
        return p / p.sum()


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
