"""Streaming terrain beliefs: the classifier side of :class:`terrain_gym.beliefs.BeliefSource`.

:class:`StreamingClassifier` keeps the last ``window`` clips' LSTM input projections; each new
clip costs one pass of the convolutional part and one LSTM recurrence over the window (the
paper's windowed LSTM starts from a zero state at each window). :func:`batch_beliefs` computes the
same beliefs for a whole recording at once; the two agree (tested to 1e-5).
"""

from __future__ import annotations

import os
import warnings
from collections import deque
from typing import Sequence

import numpy as np
import torch
from scipy.special import expit
from torch import nn

from classifiers.dcnn import DCNN
from classifiers.frontend import LOG_FLOOR, PEAK_DB_FLOOR, PEAK_DB_SCALE, FrontEnd
from terrain_gym.audio.wavio import SILENCE_RMS
from terrain_gym.terrains import TERRAIN_NAMES


def _array(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy().astype(np.float32)


class FastFrontEnd:
    """:class:`~classifiers.frontend.FrontEnd` for one clip, in numpy (for the streaming
    classifier: the same reason as :class:`FastClipFeatures`; 0.2 ms instead of 0.4 ms per clip
    in the environment's loop, measured). Same values to float rounding."""

    def __init__(self, frontend: FrontEnd) -> None:
        self.config = frontend.config
        self.window = _array(frontend.window)
        self.mean = _array(frontend.mean_spectrum)[:, None]
        scale = _array(frontend.feature_scale)[:, None]
        self.scale = None if np.all(scale == 1.0) else scale  # an unadapted model skips the product

    def __call__(self, audio: np.ndarray) -> np.ndarray:
        """``(clip_samples,)`` float32 -> ``(n_bins, n_frames)``."""
        c = self.config
        frames = np.lib.stride_tricks.sliding_window_view(audio, c.n_fft)[:: c.hop]  # (n_frames, n_fft)
        spectrum = np.fft.rfft(frames * self.window, axis=-1)[:, : c.n_bins]
        spec = (np.float32(20.0) * np.log10(np.abs(spectrum) + np.float32(LOG_FLOOR))).T
        if c.normalisation == "ratio":
            spec = spec / max(abs(float(spec.max())), 1e-6)
        else:
            spec = np.maximum(spec - spec.max(), np.float32(PEAK_DB_FLOOR)) / np.float32(PEAK_DB_SCALE)
        return spec - self.mean if self.scale is None else (spec - self.mean) * self.scale


class FastClipFeatures:
    """:meth:`DCNN.clip_features <classifiers.dcnn.DCNN.clip_features>` of one clip, in numpy,
    as plain matrix products in a time-major layout.

    At batch 1 a 7-frame clip makes every ``Conv1d`` call tiny and torch's per-call overhead
    dominates (1.4 ms for the twelve convolutions, measured); here each kernel-3 convolution is
    one matrix product of the three time-shifted copies of the input ``(T, 3 C)`` with weights
    rearranged once at construction, and each CCCP one product. numpy rather than torch: in the
    environment, between physics and audio, torch's per-operation dispatch ran 2.5 times slower
    than in a tight loop (cold caches), numpy's far less (0.5 ms against 1.2 ms per clip there,
    measured). The products go through numpy's BLAS, which may use several threads for the
    larger ones: where several environments share the cores, limit it to one per process
    (``threadpoolctl.threadpool_limits(1)``, as ``train-agent``'s environment workers and the
    benchmarks do). Same results as the model (to float rounding; the streaming tests compare
    against batch inference at 1e-5). Eval mode only (no dropout); rebuild it after changing
    the model's weights.
    """

    def __init__(self, model: DCNN) -> None:
        self.blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]] = []
        layers = list(model.convolutions)  # [conv, ReLU, cccp, ReLU, (MaxPool1d)] per block
        i = 0
        while i < len(layers):
            conv, cccp = layers[i], layers[i + 2]
            assert isinstance(conv, nn.Conv1d) and isinstance(cccp, nn.Conv1d)  # as DCNN builds its blocks
            assert conv.bias is not None and cccp.bias is not None
            pool = i + 4 < len(layers) and isinstance(layers[i + 4], nn.MaxPool1d)
            w3 = _array(conv.weight.permute(2, 1, 0).reshape(-1, conv.out_channels))  # (3 C_in, C_out)
            w1 = _array(cccp.weight[..., 0].t())  # (C, C)
            self.blocks.append((w3, _array(conv.bias), w1, _array(cccp.bias), pool))
            i += 5 if pool else 4
        self.gsp = model.config.gsp
        if self.gsp:
            self.w_gsp, self.b_gsp = _array(model.gsp_combine.weight).T.copy(), _array(model.gsp_combine.bias)
        fc11, fc12 = model.fc[0], model.fc[3]
        assert isinstance(fc11, nn.Linear) and isinstance(fc12, nn.Linear)  # DCNN.fc: [fc11, ReLU, Dropout] * 2
        self.w_fc = [(_array(fc.weight).T.copy(), _array(fc.bias)) for fc in (fc11, fc12)]

    def __call__(self, spec: np.ndarray) -> np.ndarray:
        """``(bins, frames)`` float32 -> ``(fc_units,)``."""
        x = np.ascontiguousarray(spec.T)  # (T, C): time-major
        for w3, b3, w1, b1, pool in self.blocks:
            t, c = x.shape
            u = np.zeros((t, 3 * c), dtype=np.float32)  # zero padding 1 in time, as Conv1d(padding=1)
            u[1:, :c] = x[:-1]
            u[:, c : 2 * c] = x
            u[:-1, 2 * c :] = x[1:]
            y = u @ w3
            y += b3
            np.maximum(y, 0.0, out=y)
            y = y @ w1
            y += b1
            np.maximum(y, 0.0, out=y)
            if pool:
                if t % 2:  # ceil mode: the last frame pools with itself
                    y = np.concatenate([y, y[-1:]])
                y = y.reshape(-1, 2, y.shape[1]).max(axis=1)
            x = y
        if self.gsp:
            pooled = np.concatenate([x.max(axis=0), np.sqrt((x * x).sum(axis=0)), x.mean(axis=0)])
            x = pooled @ self.w_gsp + self.b_gsp
        else:
            x = x.T.ravel()  # the model flattens (C, T)
        for w, b in self.w_fc:
            x = x @ w + b
            np.maximum(x, 0.0, out=x)
        return x


class FastWindowHead:
    """:meth:`DCNN.head <classifiers.dcnn.DCNN.head>` for one window at a time, in numpy.

    At batch 1 ``nn.LSTM`` over five clips costs about 0.3 ms in per-call overheads; here each
    clip's LSTM input projection ``x W_ih + b_ih + b_hh`` is computed once, when the clip
    arrives (:meth:`project`), and a window costs only the recurrence (:meth:`logits`, about
    0.09 ms at W = 5). Gate order and equations are torch's (i, f, g, o). Rebuild it after
    changing the model's weights.
    """

    def __init__(self, model: DCNN) -> None:
        self.lstm = model.config.lstm
        self.w_out = _array(model.classifier.weight).T.copy()
        self.b_out = _array(model.classifier.bias)
        if self.lstm:
            # get_parameter: the LSTM registers its weights by name, which types them as attributes Tensor | Module
            p = model.lstm.get_parameter
            self.w_ih = _array(p("weight_ih_l0")).T.copy()  # (fc_units, 4 H)
            self.w_hh = _array(p("weight_hh_l0")).T.copy()  # (H, 4 H)
            self.bias = _array(p("bias_ih_l0") + p("bias_hh_l0"))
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
    model, frontend : a trained :class:`~classifiers.dcnn.DCNN` and its front end. Their weights
        are copied when the classifier is made (it runs them in numpy, as in eval mode: no
        dropout), so later training of ``model`` does not reach it: make a new one to hear the
        new weights. Their train/eval modes are left as they are.
    classes : the class names of the model's outputs.
    """

    def __init__(self, model: DCNN, frontend: FrontEnd, classes: tuple[str, ...] = TERRAIN_NAMES) -> None:
        if model.config.n_classes != len(classes):
            raise ValueError(f"the model has {model.config.n_classes} outputs but {len(classes)} class names")
        model.config.check_input(frontend.config)
        # Not model.eval(): the numpy copies below never run dropout, and a model still in training
        # (a closed-loop check between epochs) would have gone on training without it.
        self.model = model
        self.frontend = frontend
        self.classes = tuple(classes)
        self._window: deque[np.ndarray] = deque(maxlen=model.config.window if model.config.lstm else 1)
        self._frontend = FastFrontEnd(self.frontend)
        self._clip_features = FastClipFeatures(self.model)
        self._head = FastWindowHead(self.model)

    @property
    def clip_samples(self) -> int:
        return self.frontend.config.clip_samples

    def reset(self) -> None:
        """Forget earlier clips (a new episode)."""
        self._window.clear()

    def __call__(self, clip: np.ndarray) -> np.ndarray:
        """The belief after ``clip``: float samples in [-1, 1], mono, at the model's rate
        (44.1 kHz; nothing here can check the rate: :func:`recording_beliefs` resamples). A
        digitally silent clip draws a warning, as in :func:`batch_beliefs`."""
        _check_not_integer(clip)
        audio = np.asarray(clip, dtype=np.float32)
        if audio.shape != (self.clip_samples,):
            raise ValueError(f"expected one clip of shape ({self.clip_samples},), got {tuple(audio.shape)}"
                             f"{_shape_hint(audio.shape, self.clip_samples)}")
        if not np.isfinite(audio).all():
            raise ValueError("the clip contains NaN or infinite samples")
        if float(audio @ audio) < len(audio) * SILENCE_RMS**2:  # as batch_beliefs warns (a few us a clip)
            warnings.warn("a digitally silent clip (RMS below -120 dBFS): its belief means nothing (a dropout "
                          "or gap in the audio reads as a confident class)", stacklevel=2)
        spec = self._frontend(audio)  # (bins, frames)
        self._window.append(self._head.project(self._clip_features(spec)))
        logits = self._head.logits(self._window).astype(np.float64)
        p = np.exp(logits - logits.max())
        return p / p.sum()


def _check_not_integer(audio: object) -> None:
    """Refuse integer samples (16-bit PCM read as such): the models take floats in [-1, 1]."""
    if np.asarray(audio).dtype.kind in "iu":  # no copy for an array (the streaming path's)
        raise ValueError("the audio holds integer samples: give floats in [-1, 1] (divide 16-bit samples by "
                         "32768, or read the file with terrain_gym.audio.wavio.read_audio)")


def _shape_hint(shape: tuple[int, ...], clip_samples: int) -> str:
    """What to do with audio of ``shape`` instead of clips of ``clip_samples``: a hint or ''."""
    if len(shape) == 1 and shape[0] > clip_samples:
        return (f": a recording at 44.1 kHz is cut into clips with x[: len(x) // {clip_samples} * {clip_samples}]"
                f".reshape(-1, {clip_samples}); one at any other rate is given whole to "
                "classifiers.streaming.recording_beliefs, which resamples it")
    if (len(shape) == 1 and shape[0] < clip_samples) or (len(shape) == 2 and shape[0] == 0):
        return (f": a clip is {clip_samples} samples ({clip_samples / 44.1:.0f} ms at 44.1 kHz), and shorter "
                "audio makes none")
    if len(shape) == 2 and shape[-1] == clip_samples and shape[0] >= 1:
        return (": the streaming classifier takes one clip a call (for clip in clips: source(clip)); "
                "classifiers.streaming.batch_beliefs takes many")
    if len(shape) == 3 or (len(shape) == 2 and shape[-1] <= 8):  # (samples, channels), (clips, samples, channels)
        return ": mix the channels to mono first (x.mean(axis=-1) for (samples, channels)), or give the " \
               "recording to classifiers.streaming.recording_beliefs"
    return ""


def recording_beliefs(audio: np.ndarray | str | os.PathLike[str], sample_rate: int | None = None,
                      checkpoint: str | os.PathLike[str] = "clean") -> np.ndarray:
    """Beliefs for every whole clip of a recording, shape ``(n_clips, n_classes)``: clip ``k`` is
    its samples from ``k`` clip lengths on (200 ms for the shipped models), classified as
    :func:`batch_beliefs` does.

    Parameters
    ----------
    audio : a sound file's path (any format libsndfile reads, any rate and channel count: read with
        :func:`terrain_gym.audio.wavio.read_audio`, which mixes to mono and resamples), or an array
        of float samples in [-1, 1], ``(n,)`` mono or ``(n, channels)``.
    sample_rate : the array's rate in Hz (required for an array: nothing else can tell it, and a
        wrong rate gives confident wrong beliefs); a file's own rate is read from it.
    checkpoint : a shipped model's name (``clean``, ``noise-aware``, ``mic-robust``) or a path;
        the audio is resampled to the checkpoint's rate (44.1 kHz for the shipped models; a model
        of one's own at another rate is taken too).

    Raises
    ------
    ValueError
        For an array without ``sample_rate`` or at a rate a file would be refused at (below 8 kHz),
        integer samples, NaN, audio shorter than one clip, or
        a file :func:`~terrain_gym.audio.wavio.read_audio` refuses; the checkpoint's own errors.
    """
    from classifiers.checkpoint import load_checkpoint
    from classifiers.shipped import resolve_checkpoint
    from terrain_gym.audio.wavio import check_read_rate, check_sample_rate, read_audio, resample

    loaded = load_checkpoint(resolve_checkpoint(checkpoint), sample_rate=None)  # any: the audio is resampled to it
    rate, clip = loaded.frontend.config.sample_rate, loaded.frontend.config.clip_samples
    if isinstance(audio, (str, os.PathLike)):
        mono = read_audio(audio, rate)
    else:
        if sample_rate is None:
            raise ValueError(f"give the array's sample_rate (the model takes {rate} Hz; audio at another rate is "
                             "resampled here, and without the rate it would be classified as if it were at it)")
        check_sample_rate(sample_rate)
        check_read_rate(int(sample_rate), rate, "the array")  # as a file at that rate is refused
        _check_not_integer(audio)
        array = np.asarray(audio, dtype=np.float32)
        if array.ndim == 2 and array.shape[1] <= 8:  # (samples, channels); more channels are refused below
            array = array.mean(axis=1, dtype=np.float32)
        if array.ndim != 1:
            raise ValueError(f"expected audio of shape (n,) or (n, channels) with samples first and at most 8 "
                             f"channels, got {tuple(np.shape(audio))} (a (channels, n) array: pass its .T)")
        if not np.all(np.isfinite(array)):
            raise ValueError("the audio contains NaN or infinite samples")
        mono = array if int(sample_rate) == rate else resample(array, int(sample_rate), rate)
    n = len(mono) // clip
    if n == 0:
        raise ValueError(f"the recording is {len(mono) / rate * 1000:.0f} ms long, shorter than one "
                         f"{clip / rate * 1000:.0f} ms clip: no belief to give")
    return batch_beliefs(loaded.model, loaded.frontend, mono[: n * clip].reshape(n, clip))


@torch.inference_mode()
def batch_beliefs(model: DCNN, frontend: FrontEnd, clips: np.ndarray) -> np.ndarray:
    """Beliefs for consecutive clips of one recording, shape ``(n, n_classes)``: float samples in
    [-1, 1], mono, at the model's rate (44.1 kHz; :func:`recording_beliefs` takes any file or rate).
    A digitally silent clip draws a warning: its belief means nothing.

    Clip ``i`` is classified from clips ``max(0, i - W + 1) .. i``, as the streaming classifier
    does after a reset. (Training pads a window that would start before its episode with the
    first clip instead; in closed loop the shorter windows were right more often on an episode's
    first two clips, 58 / 92 % against 53 / 87 % over 60 random courses at 0.6 m/s, session 27, and the
    shipped policy was trained on them, so they stay.) The model and front end run in eval mode
    (no dropout) and are put back in the modes they came in, so a validation call inside a
    training loop leaves the model training.
    """
    model.config.check_input(frontend.config)
    n_samples = frontend.config.clip_samples
    _check_not_integer(clips)
    array = np.asarray(clips, dtype=np.float32)
    if array.ndim != 2 or array.shape[0] < 1 or array.shape[1] != n_samples:
        raise ValueError(f"expected consecutive clips of shape (n >= 1, {n_samples}), got {tuple(array.shape)}"
                         f"{_shape_hint(array.shape, n_samples)}")
    if not np.all(np.isfinite(array)):
        raise ValueError("the clips contain NaN or infinite samples")
    energy = np.einsum("ij,ij->i", array, array)  # 1.5 ms for 1,000 clips (float64 squares took 18)
    silent = int(np.count_nonzero(energy < n_samples * SILENCE_RMS**2))
    if silent:  # peak normalisation of a flat spectrum leaves the mean spectrum's negative: "asphalt", confidently
        warnings.warn(f"{silent} of {len(array)} clips are digitally silent (RMS below -120 dBFS): their beliefs "
                      "mean nothing (a dropout or gap in the recording reads as a confident class)", stacklevel=2)
    modes = [(m, m.training) for m in (*model.modules(), *frontend.modules())]  # each its own: a frozen part stays so
    model.eval()
    frontend.eval()
    try:
        audio = torch.as_tensor(array)
        features = model.clip_features(frontend(audio))  # (n, fc_units)
        window = model.config.window if model.config.lstm else 1
        first = min(window - 1, len(features))
        out = [model.head(features[: i + 1][None]) for i in range(first)]  # shorter windows at the start
        if len(features) > first:
            # Every later clip has a full window: all of them in one LSTM call.
            full = features.unfold(0, window, 1).transpose(1, 2)  # (n - W + 1, W, fc_units)
            out.append(model.head(full))
    finally:
        for module, training in modes:
            module.training = training
    return torch.softmax(torch.cat(out), dim=-1).double().numpy()
