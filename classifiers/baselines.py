"""Hand-crafted audio features with SVM / kNN classifiers: the baselines of the paper's Table 1.

Valada and Burgard (IJRR 2017), section 3.4 names the feature sets and section 5.1 the
protocol: linear and RBF SVMs (one-vs-all) and kNN with inverse-distance weights, on
zero-mean features, hyperparameters chosen by grid search with cross-validation
(scikit-learn and LibSVM in the paper; scikit-learn here).

Framing (all feature sets)
--------------------------
Every per-frame quantity is computed on frames of ``FRAME_LENGTH = 1024`` samples (23.2 ms at
44.1 kHz: the ~23 ms analysis window of Tzanetakis and Cook 2002, the source of the timbral
set) with ``HOP_LENGTH = 512`` (50 % overlap and a Hamming window, as the paper's own STFT,
section 3.1), ``center=False`` (no padding: every frame is real audio; a 200 ms clip gives 16
frames, a 300 ms clip 24). A clip's feature is the mean over its frames (the timbral set adds
variances, as its source does).

Feature sets (``FEATURE_SETS``; dimension in brackets)
-------------------------------------------------------
``ginna`` (5): ZCR, short-time energy, spectral centroid, 95 % rolloff, spectral flux, the five
    quantities the paper lists for Giannakopoulos et al. 2006 (the paper calls the vector
    six-dimensional but names five; we keep the five it names).
``shape`` (4): centroid, spread (standard deviation), skewness, excess kurtosis of the power
    spectrum taken as a distribution over frequency (Wellman et al. 1997; the moment
    definitions of Peeters 2004). The paper's equations, read literally, take the moments
    of the bin values instead; we use the usual frequency moments (librosa's
    ``spectral_bandwidth`` is the same spread).
``ginna_shape`` (8): Ginna plus spread, skewness, kurtosis (the "Ginna & Shape" row of Table 1,
    the best set of Libby and Stentz 2012; the shared centroid is kept once).
``mfcc_chroma`` (24): MFCC c0..c11 and 12 chroma bins, means over frames (Ellis 2007).
``timbral`` (19): means and variances of spectral centroid, 85 % rolloff, flux and ZCR (8), the
    low-energy fraction (1), means and variances of MFCC c1..c5 (10, c0 excluded): exactly the
    19-D timbral-texture vector of Tzanetakis and Cook 2002, section 4.1.
``cepstral`` (35): MFCC c0..c12 (13), line spectral frequencies of a 10th-order LPC (10) and
    LPC cepstral coefficients c1..c12 (12), means over frames (Verma 2008 lists these).

Classifiers (``CLASSIFIERS``)
-----------------------------
``linear_svm``: one-vs-rest liblinear SVM (``LinearSVC``; scales to large training sets where
    libsvm's linear kernel is quadratic in the clip count), grid C.
``rbf_svm``: one-vs-rest ``SVC(kernel="rbf")`` (libsvm), grid C x gamma, gamma relative to
    scikit-learn's "scale" value 1 / (d var X).
``knn``: ``KNeighborsClassifier(weights="distance")`` (inverse-distance weights), grid k.

Features are centred (the paper's "zero mean") and, by default, also scaled to unit variance
(``with_std=True``): centring alone leaves Hz-valued columns (centroid, rolloff) thousands of
times larger than ZCR or chroma, so the RBF kernel and kNN distances would see little else;
unit variance is the scaling that the libsvm guide (Hsu, Chang and Lin) recommends. Pass
``with_std=False`` for the literal zero-mean-only preprocessing. The scaler sits inside the
cross-validated pipeline, so it is fitted on training folds only.

Model selection: the train and val splits are pooled (``use_val=True``) and a 3-fold grid
search chooses the hyperparameters on that pool; when every class has at least three
locations (terrain patches) in the pool the folds are grouped by location
(``StratifiedGroupKFold``, as the paper keeps locations apart between its train and
validation sets), otherwise they are stratified over clips. The chosen model is refitted on
the whole pool; the test split is used only for the reported scores.
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from terrain_gym import __version__
from terrain_gym.arguments import check_seed
from terrain_gym.audio import SAMPLE_RATE
from terrain_gym.audio.wavio import check_sample_rate
from terrain_gym.dataset.shards import (
    DEFAULT_MIN_SPEED_MPS,
    SPLITS,
    check_min_speed,
    manifest_id,
    missing_file,
    moving_clips,
    read_columns,
    read_manifest,
    read_shard,
    shard_paths,
)
from terrain_gym.terrains import TERRAIN_NAMES

__all__ = [
    "CLASSIFIERS",
    "FEATURE_DIMS",
    "FEATURE_SETS",
    "FRAME_LENGTH",
    "HOP_LENGTH",
    "LPCC_COUNT",
    "LPC_ORDER",
    "PAPER_ROWS",
    "PAPER_TABLE1",
    "BaselineResult",
    "BaselineTable",
    "extract_features",
    "lpc_autocorrelation",
    "lpc_to_lpcc",
    "lpc_to_lsf",
    "run_baselines",
]

FRAME_LENGTH = 1024
"""Analysis frame, samples (23.2 ms at 44.1 kHz; Tzanetakis and Cook 2002 use ~23 ms)."""
HOP_LENGTH = 512
"""Frame hop, samples (50 % overlap, as the paper's STFT)."""
WINDOW = "hamming"
"""Analysis window (the paper's STFT window, section 3.1)."""
N_MELS = 40
"""Mel bands for the MFCCs (the common 40-band filterbank; 1024-point frames leave no band empty)."""
LPC_ORDER = 10
"""LPC order for LSP and LPCC (10 is the usual order for 8-10 kHz-wide spectra; even, as LSP needs)."""
LPCC_COUNT = 12
"""LPC cepstral coefficients c1..c12 (the gain term c0 is left out: MFCC c0 already carries level)."""
GINNA_ROLLOFF = 0.95
"""Ginna rolloff: the paper's definition (95 % of the power)."""
TIMBRAL_ROLLOFF = 0.85
"""Timbral rolloff: Tzanetakis and Cook 2002 (85 % of the magnitude)."""

_CHUNK_CLIPS = 256  # clips analysed at once (bounds the STFT's memory, ~34 MB at 200 ms)


# -- LPC, LSP, LPCC ---------------------------------------------------------------------------------
def lpc_autocorrelation(frames: np.ndarray, order: int = LPC_ORDER) -> tuple[np.ndarray, np.ndarray]:
    """LPC by the autocorrelation method (Levinson-Durbin), vectorised over leading axes.

    ``frames`` (..., n) -> ``a`` (..., order + 1) with ``a[..., 0] == 1`` for
    A(z) = 1 + a1 z^-1 + ... + ap z^-p (librosa's sign convention), and the prediction-error
    power (..., ). Written here rather than with ``librosa.lpc`` (Burg) because the
    autocorrelation method is guaranteed minimum-phase (LSFs then interlace on the unit
    circle), silent frames need no special case (a tiny white-noise correction of the lag-0
    term gives A = 1), and every frame of every clip is solved in one numpy pass.
    """
    x = np.asarray(frames, dtype=np.float64)
    n = x.shape[-1]
    if order < 1 or order >= n:
        raise ValueError(f"LPC order must be in [1, {n - 1}] for {n}-sample frames, got {order}")
    r = np.stack([np.einsum("...i,...i->...", x[..., : n - k], x[..., k:]) for k in range(order + 1)], axis=-1)
    r[..., 0] = r[..., 0] * (1.0 + 1e-9) + 1e-12  # white-noise correction: keeps the system definite
    a = np.zeros(r.shape[:-1] + (order + 1,))
    a[..., 0] = 1.0
    err = r[..., 0].copy()
    for i in range(1, order + 1):
        acc = r[..., i] + np.einsum("...j,...j->...", a[..., 1:i], r[..., i - 1 : 0 : -1])
        k = np.clip(-acc / err, -1.0 + 1e-12, 1.0 - 1e-12)
        a[..., 1:i] = a[..., 1:i] + k[..., None] * a[..., i - 1 : 0 : -1]
        a[..., i] = k
        err = err * (1.0 - k * k)
    return a, err


def _batched_roots(coeffs: np.ndarray) -> np.ndarray:
    """Roots of monic polynomials (..., m + 1), highest power first, via companion matrices."""
    m = coeffs.shape[-1] - 1
    companion = np.zeros(coeffs.shape[:-1] + (m, m))
    companion[..., 0, :] = -coeffs[..., 1:] / coeffs[..., :1]
    companion[..., np.arange(1, m), np.arange(m - 1)] = 1.0
    return np.linalg.eigvals(companion)


def lpc_to_lsf(a: np.ndarray) -> np.ndarray:
    """Line spectral frequencies (radians in (0, pi), ascending) of LPC polynomials (..., p + 1).

    P(z) = A(z) + z^-(p+1) A(1/z) and Q(z) = A(z) - z^-(p+1) A(1/z) have their roots on the
    unit circle for a minimum-phase A; for even p, P has the trivial root z = -1 and Q the root
    z = +1, and the other p roots of each come in conjugate pairs. The p LSFs are the angles
    of those pairs (Itakura 1975; Soong and Juang 1984).
    """
    a = np.asarray(a, dtype=np.float64)
    p = a.shape[-1] - 1
    if p < 2 or p % 2:
        raise ValueError(f"LSFs need an even LPC order >= 2, got {p}")
    ext = np.concatenate([a, np.zeros(a.shape[:-1] + (1,))], axis=-1)
    rev = ext[..., ::-1]
    # Coefficients in powers of z^-1 are those of z^(p+1) ... z^0: highest power first.
    w_p = np.sort(np.abs(np.angle(_batched_roots(ext + rev))), axis=-1)  # [t1 t1 ... tq tq pi]
    w_q = np.sort(np.abs(np.angle(_batched_roots(ext - rev))), axis=-1)  # [0 s1 s1 ... sq sq]
    return np.sort(np.concatenate([w_p[..., 0:p:2], w_q[..., 1 : p + 1 : 2]], axis=-1), axis=-1)


def lpc_to_lpcc(a: np.ndarray, n_coeffs: int = LPCC_COUNT) -> np.ndarray:
    """LPC cepstral coefficients c1..c_n of 1 / A(z), vectorised over leading axes.

    The recursion c_n = -a_n - sum_{k=1}^{n-1} (k / n) c_k a_{n-k} (a_j = 0 for j > p), the
    cepstrum of the all-pole model (Rabiner and Juang 1993, eq. 3.83, for our sign of a).
    """
    a = np.asarray(a, dtype=np.float64)
    p = a.shape[-1] - 1
    c = np.zeros(a.shape[:-1] + (n_coeffs + 1,))
    for n in range(1, n_coeffs + 1):
        acc = -a[..., n] if n <= p else np.zeros(a.shape[:-1])
        for k in range(max(1, n - p), n):
            acc = acc - (k / n) * c[..., k] * a[..., n - k]
        c[..., n] = acc
    return c[..., 1:]


# -- per-clip analysis -------------------------------------------------------------------------------
def _librosa() -> Any:
    try:
        import librosa
    except ImportError as err:  # pragma: no cover - librosa is a declared dependency
        raise ImportError("the baseline features need librosa: pip install librosa") from err
    return librosa


def _safe_div(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    den = np.broadcast_to(den, np.broadcast_shapes(np.shape(num), np.shape(den)))
    return np.divide(num, den, out=np.zeros(np.broadcast_shapes(np.shape(num), den.shape)), where=den > 0)


class _Analysis:
    """Per-frame quantities of a batch of clips, each computed once and shared by all feature sets.

    Arrays are (n_clips, ..., n_frames); nothing depends on the other clips in the batch.
    """

    def __init__(self, audio: np.ndarray, sample_rate: int) -> None:
        y = np.asarray(audio)
        if y.ndim == 1:
            y = y[None, :]
        if y.ndim != 2:
            raise ValueError(f"audio must be (n_clips, n_samples), got shape {np.shape(audio)}")
        if y.shape[1] < FRAME_LENGTH + HOP_LENGTH:
            raise ValueError(f"clips of {y.shape[1]} samples are too short: the features need at least "
                             f"two {FRAME_LENGTH}-sample frames ({FRAME_LENGTH + HOP_LENGTH} samples)")
        if y.dtype.kind != "f":  # 16-bit samples would give energies 32768^2 times too large
            raise ValueError(f"audio must be floating point in [-1, 1], got {y.dtype} samples; "
                             "convert 16-bit samples with x / 32768")
        if not np.all(np.isfinite(y)):
            raise ValueError("audio contains NaN or infinite samples")
        check_sample_rate(sample_rate)
        self.y = np.ascontiguousarray(y, dtype=np.float32)
        self.sr = int(sample_rate)
        self.lr = _librosa()

    @cached_property
    def freqs(self) -> np.ndarray:
        return self.lr.fft_frequencies(sr=self.sr, n_fft=FRAME_LENGTH)

    @cached_property
    def frames(self) -> np.ndarray:  # (n, FRAME_LENGTH, T), Hamming-windowed
        f = self.lr.util.frame(self.y, frame_length=FRAME_LENGTH, hop_length=HOP_LENGTH, axis=-1)
        return f * self.lr.filters.get_window(WINDOW, FRAME_LENGTH, fftbins=True)[:, None].astype(np.float32)

    @cached_property
    def magnitude(self) -> np.ndarray:  # (n, bins, T)
        return np.abs(self.lr.stft(self.y, n_fft=FRAME_LENGTH, hop_length=HOP_LENGTH, window=WINDOW,
                                   center=False)).astype(np.float64)

    @cached_property
    def power(self) -> np.ndarray:
        return self.magnitude ** 2

    @cached_property
    def zcr(self) -> np.ndarray:  # (n, T): fraction of sample pairs that change sign
        return self.lr.feature.zero_crossing_rate(self.y, frame_length=FRAME_LENGTH, hop_length=HOP_LENGTH,
                                                  center=False)[:, 0, :].astype(np.float64)

    @cached_property
    def ste(self) -> np.ndarray:  # (n, T): mean square of the windowed frame (paper eq. for STE)
        return np.mean(self.frames.astype(np.float64) ** 2, axis=1)

    @cached_property
    def rms(self) -> np.ndarray:  # (n, T): unwindowed frame RMS (Tzanetakis's low-energy feature)
        return self.lr.feature.rms(y=self.y, frame_length=FRAME_LENGTH, hop_length=HOP_LENGTH,
                                   center=False)[:, 0, :].astype(np.float64)

    @cached_property
    def power_moments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Centroid, spread, skewness, excess kurtosis of the power spectrum over frequency."""
        total = self.power.sum(axis=1, keepdims=True)
        w = _safe_div(self.power, total)
        f = self.freqs[None, :, None]
        centroid = np.sum(w * f, axis=1)
        dev = f - centroid[:, None, :]
        var = np.sum(w * dev ** 2, axis=1)
        spread = np.sqrt(var)
        skew = _safe_div(np.sum(w * dev ** 3, axis=1), spread ** 3)
        kurt = np.where(var > 0, _safe_div(np.sum(w * dev ** 4, axis=1), var ** 2) - 3.0, 0.0)
        return centroid, spread, skew, kurt

    def centroid(self, spectrum: np.ndarray) -> np.ndarray:
        return self.lr.feature.spectral_centroid(S=spectrum, sr=self.sr, n_fft=FRAME_LENGTH,
                                                 freq=self.freqs)[:, 0, :]

    def rolloff(self, spectrum: np.ndarray, fraction: float) -> np.ndarray:
        return self.lr.feature.spectral_rolloff(S=spectrum, sr=self.sr, n_fft=FRAME_LENGTH, freq=self.freqs,
                                                roll_percent=fraction)[:, 0, :]

    @cached_property
    def flux(self) -> np.ndarray:  # (n, T - 1)
        """L2 distance between successive magnitude spectra, each normalised to unit sum.

        The paper's equation is an L2 norm of successive differences; normalising each frame
        follows Tzanetakis and Cook 2002 and Giannakopoulos's pyAudioAnalysis, so flux measures
        change of spectral shape, not loudness. (librosa's ``onset_strength`` is a rectified
        log-mel novelty curve, a different quantity.)
        """
        m = self.magnitude
        n = _safe_div(m, m.sum(axis=1, keepdims=True))
        return np.sqrt(np.sum(np.diff(n, axis=-1) ** 2, axis=1))

    @cached_property
    def mfcc(self) -> np.ndarray:  # (n, 13, T): c0..c12
        mel = self.lr.feature.melspectrogram(S=self.power, sr=self.sr, n_fft=FRAME_LENGTH, n_mels=N_MELS)
        # top_db=None: librosa's default clips at 80 dB below the batch maximum, which would
        # make a clip's features depend on the other clips of its batch.
        return self.lr.feature.mfcc(S=self.lr.power_to_db(mel, top_db=None), n_mfcc=13)

    @cached_property
    def chroma(self) -> np.ndarray:  # (n, 12, T)
        # tuning=0: a fixed A440 reference (no per-clip tuning estimate, so bins mean the same
        # pitch classes in every clip; terrain audio has no tuning to estimate).
        return self.lr.feature.chroma_stft(S=self.power, sr=self.sr, n_fft=FRAME_LENGTH, tuning=0.0,
                                           n_chroma=12)

    @cached_property
    def lpc(self) -> tuple[np.ndarray, np.ndarray]:  # a: (n, T, p + 1), error power (n, T)
        return lpc_autocorrelation(np.moveaxis(self.frames, 1, -1), LPC_ORDER)


def _mean(x: np.ndarray) -> np.ndarray:
    return x.mean(axis=-1)


def _ginna(a: _Analysis) -> np.ndarray:
    return np.column_stack([
        _mean(a.zcr),                             # ZCR (librosa)
        _mean(a.ste),                             # short-time energy, mean square of windowed frame
        _mean(a.centroid(a.power)),               # centroid of the power spectrum (paper's X = power)
        _mean(a.rolloff(a.power, GINNA_ROLLOFF)),  # 95 % power rolloff (paper, section 3.4)
        _mean(a.flux),                            # spectral flux (see _Analysis.flux)
    ])


def _shape(a: _Analysis) -> np.ndarray:
    centroid, spread, skew, kurt = a.power_moments  # librosa has no skewness/kurtosis: numpy
    return np.column_stack([_mean(centroid), _mean(spread), _mean(skew), _mean(kurt)])


def _ginna_shape(a: _Analysis) -> np.ndarray:
    return np.column_stack([_ginna(a), _shape(a)[:, 1:]])  # centroid once (it is in both)


def _mfcc_chroma(a: _Analysis) -> np.ndarray:
    return np.column_stack([_mean(a.mfcc[:, :12]), _mean(a.chroma)])


def _timbral(a: _Analysis) -> np.ndarray:
    track = [a.centroid(a.magnitude),                # Tzanetakis: magnitude-weighted centroid
             a.rolloff(a.magnitude, TIMBRAL_ROLLOFF),  # 85 % of the magnitude
             a.flux,
             a.zcr]
    cols = []
    for t in track:
        cols += [t.mean(axis=-1), t.var(axis=-1)]
    low_energy = np.mean(a.rms < a.rms.mean(axis=-1, keepdims=True), axis=-1)  # fraction of frames
    mf = a.mfcc[:, 1:6]                              # c1..c5 (c0, the DC/level term, excluded)
    return np.column_stack(cols + [low_energy, mf.mean(axis=-1), mf.var(axis=-1)])


def _cepstral(a: _Analysis) -> np.ndarray:
    lpc, _ = a.lpc
    return np.column_stack([
        _mean(a.mfcc),                              # 13 MFCCs c0..c12
        lpc_to_lsf(lpc).mean(axis=1),               # 10 LSFs (radians)
        lpc_to_lpcc(lpc, LPCC_COUNT).mean(axis=1),  # 12 LPCCs c1..c12
    ])


_FEATURE_IMPLS: dict[str, Callable[[_Analysis], np.ndarray]] = {
    "ginna": _ginna,
    "shape": _shape,
    "ginna_shape": _ginna_shape,
    "mfcc_chroma": _mfcc_chroma,
    "timbral": _timbral,
    "cepstral": _cepstral,
}

FEATURE_DIMS: Mapping[str, int] = {"ginna": 5, "shape": 4, "ginna_shape": 8, "mfcc_chroma": 24, "timbral": 19,
                                   "cepstral": 13 + LPC_ORDER + LPCC_COUNT}
"""Dimension of each feature set."""


def _public(name: str) -> Callable[[np.ndarray, int], np.ndarray]:
    impl = _FEATURE_IMPLS[name]

    def features(audio: np.ndarray, sample_rate: int = SAMPLE_RATE) -> np.ndarray:
        return np.asarray(impl(_Analysis(audio, sample_rate)), dtype=np.float64)

    features.__name__ = name
    features.__doc__ = (f"The {name!r} baseline features ({FEATURE_DIMS[name]}-D) of clips "
                        "(n_clips, n_samples) float -> (n_clips, d) float64; see the module docstring.")
    return features


FEATURE_SETS: Mapping[str, Callable[[np.ndarray, int], np.ndarray]] = {name: _public(name) for name in _FEATURE_IMPLS}
"""Feature-set name -> fn(audio (n_clips, n_samples) float32, sample_rate) -> (n_clips, d) float64."""


# -- the paper's numbers ---------------------------------------------------------------------------
PAPER_TABLE1: Mapping[str, Mapping[str, tuple[float, float]]] = {
    "Ginna": {"linear_svm": (44.87, 0.70), "rbf_svm": (37.51, 0.74), "knn": (57.26, 0.60)},
    "Spectral": {"linear_svm": (84.48, 0.36), "rbf_svm": (78.65, 0.45), "knn": (76.02, 0.43)},
    "Ginna & Shape": {"linear_svm": (85.50, 0.34), "rbf_svm": (80.37, 0.55), "knn": (78.17, 0.37)},
    "MFCC & Chroma": {"linear_svm": (88.95, 0.21), "rbf_svm": (88.55, 0.20), "knn": (88.43, 0.15)},
    "Trimbral": {"linear_svm": (89.07, 0.12), "rbf_svm": (86.74, 0.25), "knn": (84.82, 0.54)},
    "Cepstral": {"linear_svm": (89.93, 0.21), "rbf_svm": (78.93, 0.62), "knn": (88.63, 0.06)},
}
"""Table 1 of the paper: accuracy % (mean, +-) on real recordings, 300 ms clips, by row and classifier."""

PAPER_ROWS: Mapping[str, str] = {
    "ginna": "Ginna",
    "shape": "Spectral",  # inferred: Table 1 has no "Shape" row; its "Spectral" row is the spectral-shape set
    "ginna_shape": "Ginna & Shape",
    "mfcc_chroma": "MFCC & Chroma",
    "timbral": "Trimbral",  # sic in the paper
    "cepstral": "Cepstral",
}
"""Our feature-set name -> the row of ``PAPER_TABLE1`` it reproduces."""

_ROW_LABELS = {"ginna": "Ginna", "shape": "Shape", "ginna_shape": "Ginna & Shape", "mfcc_chroma": "MFCC & Chroma",
               "timbral": "Timbral", "cepstral": "Cepstral"}


# -- classifiers -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class _ClassifierSpec:
    label: str
    make: Callable[[int], Any]
    grid: Callable[[int, int, float], dict[str, list[Any]]]  # (n_pool, n_features, var of X) -> grid


def _linear_svm(seed: int) -> Any:
    from sklearn.multiclass import OneVsRestClassifier
    from sklearn.svm import LinearSVC
    return OneVsRestClassifier(LinearSVC(C=1.0, max_iter=5000, random_state=seed))


def _rbf_svm(seed: int) -> Any:
    from sklearn.multiclass import OneVsRestClassifier
    from sklearn.svm import SVC
    return OneVsRestClassifier(SVC(kernel="rbf", C=1.0, gamma="scale", random_state=seed))


def _knn(seed: int) -> Any:
    from sklearn.neighbors import KNeighborsClassifier
    return KNeighborsClassifier(n_neighbors=5, weights="distance")


def _knn_grid(n_pool: int, d: int, var: float) -> dict[str, list[Any]]:
    fold_train = max(1, (n_pool * 2) // 3 - 1)  # smallest training fold of 3-fold CV, roughly
    ks = [k for k in (1, 3, 5, 9, 15) if k <= fold_train] or [1]
    return {"clf__n_neighbors": ks}


def _rbf_grid(n_pool: int, d: int, var: float) -> dict[str, list[Any]]:
    scale = 1.0 / (d * var) if var > 0 else 1.0  # scikit-learn's gamma="scale"
    return {"clf__estimator__C": [1.0, 10.0, 100.0],
            "clf__estimator__gamma": [f * scale for f in (0.1, 1.0, 10.0)]}


CLASSIFIERS: Mapping[str, _ClassifierSpec] = {
    "linear_svm": _ClassifierSpec("SVM linear", _linear_svm,
                                  lambda n, d, v: {"clf__estimator__C": [0.01, 0.1, 1.0, 10.0]}),
    "rbf_svm": _ClassifierSpec("SVM RBF", _rbf_svm, _rbf_grid),
    "knn": _ClassifierSpec("k-NN", _knn, _knn_grid),
}
"""Classifier name -> estimator factory and (small) hyperparameter grid."""


# -- data ------------------------------------------------------------------------------------------
def _check_names(kind: str, names: Iterable[str] | None, choices: Mapping[str, Any]) -> list[str]:
    if names is None:
        return list(choices)
    if isinstance(names, str):
        names = [names]
    names = list(names)
    if not names:
        raise ValueError(f"no {kind}s given; choose from: {', '.join(choices)}")
    unknown = [n for n in names if n not in choices]
    if unknown:
        raise ValueError(f"unknown {kind} {', '.join(map(repr, unknown))}; choose from: {', '.join(choices)}")
    return list(dict.fromkeys(names))


def _balanced_pick(terrain: np.ndarray, max_clips: int, rng: np.random.Generator) -> np.ndarray:
    """Boolean mask of at most ``max_clips`` clips, as evenly spread over the classes as they allow."""
    n = len(terrain)
    order = rng.permutation(n)
    rank = np.empty(n, dtype=np.int64)  # position of each clip within its class, in shuffled order
    for c in np.unique(terrain):
        members = order[terrain[order] == c]
        rank[members] = np.arange(len(members))
    keys = np.lexsort((rng.random(n), rank))  # round-robin over classes, random class order per round
    mask = np.zeros(n, dtype=bool)
    mask[keys[:max_clips]] = True
    return mask


def _read_labels(path: os.PathLike[str], min_speed_mps: float,
                 root: str | os.PathLike[str] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Terrain, the mask of the clips used (pure, moving at least ``min_speed_mps``), location,
    and the count of pure clips left out as slower. A missing or unreadable shard is named with
    the command that restores it (``root``: its dataset)."""
    p = Path(path)
    folder = Path(root) if root is not None else p.parent.parent
    if not p.is_file():  # was a bare "[Errno 2] No such file or directory"
        raise missing_file(p, folder)
    data = read_columns(p, ("pure", "speed_mps", "terrain", "location"), folder)  # was a BadZipFile traceback
    pure = data["pure"].astype(bool)
    used = pure & moving_clips(data["speed_mps"], min_speed_mps)  # the loader's rule
    return (data["terrain"].astype(np.int64), used, data["location"].astype(np.int64),
            int(pure.sum() - used.sum()))


def _split_labels(root: str | os.PathLike[str], split: str, required: bool = True,
                  min_speed_mps: float = DEFAULT_MIN_SPEED_MPS) -> tuple[list, list, int, int]:
    """The shards of ``split``, their labels, the count of clips used (pure and moving) and of
    the pure ones left out as slower than ``min_speed_mps``; raises ``ValueError`` for a split
    without clips to use when ``required``."""
    shards = shard_paths(root, split)
    labels = [_read_labels(path, min_speed_mps, root) for path, _ in shards]
    n_used = sum(int(p.sum()) for _, p, _, _ in labels)
    n_slow = sum(slow for *_, slow in labels)
    if n_used == 0 and required:
        if n_slow:
            raise ValueError(f"split {split!r} of {root} has no clip moving at {min_speed_mps:g} m/s or faster "
                             f"({n_slow} pure clips are slower); lower --min-speed")
        what = f"{len(shards)} shard(s) but no pure clips" if shards else "no episodes"
        raise ValueError(f"split {split!r} of {root} is empty: it has {what}; generate a larger dataset "
                         "(more hours) so that every split gets episodes")
    return shards, labels, n_used, n_slow


def _extract(root: str | os.PathLike[str], split: str, names: Sequence[str], max_clips: int | None,
             seed: int, progress: bool, required: bool = True, min_speed_mps: float = DEFAULT_MIN_SPEED_MPS,
             ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, int]:
    """Features of every name for the pure clips of ``split`` moving at ``min_speed_mps`` or
    faster: ({name: X}, y, location, clip samples).

    Two passes, one shard at a time: labels first (to pick a class-balanced subset when
    ``max_clips`` is given), then the audio of each shard, analysed in chunks and dropped.
    """
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose one of: {', '.join(SPLITS)}")
    if max_clips is not None and max_clips < 1:
        raise ValueError(f"--max-clips must be a positive number of clips (or left out), got {max_clips}")
    check_seed(seed, "--seed")
    manifest = read_manifest(root)
    sample_rate = int(manifest.get("parameters", {}).get("sample_rate", SAMPLE_RATE))
    shards, labels, n_pure, _ = _split_labels(root, split, required, min_speed_mps)
    if n_pure == 0:
        return {n: np.zeros((0, FEATURE_DIMS[n])) for n in names}, np.zeros(0, np.int64), np.zeros(0, np.int64), 0
    selected = [p for _, p, _, _ in labels]
    if max_clips is not None and max_clips < n_pure:
        terrain = np.concatenate([t[p] for t, p, _, _ in labels])
        mask = _balanced_pick(terrain, max_clips, np.random.default_rng([seed, SPLITS.index(split)]))
        bounds = np.cumsum([0] + [int(p.sum()) for p in selected])
        selected = []
        for (t, p, _, _), lo, hi in zip(labels, bounds[:-1], bounds[1:]):
            keep = np.zeros_like(p)
            keep[np.flatnonzero(p)] = mask[lo:hi]
            selected.append(keep)
    feats: dict[str, list[np.ndarray]] = {n: [] for n in names}
    ys, locs, clip_samples = [], [], 0
    from tqdm.auto import tqdm
    for (path, sha), keep, (t, _, loc, _) in tqdm(list(zip(shards, selected, labels)), desc=f"features {split}",
                                               unit="shard", disable=not progress, leave=False):
        if not keep.any():
            continue
        audio = read_shard(path, sha)["audio"]
        clip_samples = audio.shape[1]
        rows = np.flatnonzero(keep)
        for lo in range(0, len(rows), _CHUNK_CLIPS):
            idx = rows[lo : lo + _CHUNK_CLIPS]
            analysis = _Analysis(audio[idx].astype(np.float32) / 32768.0, sample_rate)
            for n in names:
                feats[n].append(np.asarray(_FEATURE_IMPLS[n](analysis), dtype=np.float64))
        ys.append(t[rows])
        locs.append(loc[rows])
        del audio
    return ({n: np.concatenate(v) for n, v in feats.items()}, np.concatenate(ys), np.concatenate(locs),
            clip_samples)


def extract_features(root: str | os.PathLike[str], split: str, feature_set: str, max_clips: int | None = None,
                     *, seed: int = 0, progress: bool = False,
                     min_speed_mps: float = DEFAULT_MIN_SPEED_MPS) -> tuple[np.ndarray, np.ndarray]:
    """Features ``X`` (n, d) float64 and terrain labels ``y`` (n,) int64 of the pure clips of
    ``split`` moving at ``min_speed_mps`` or faster (DCNN-ST's default, 0.1 m/s; 0 keeps all).

    Reads one shard at a time. With ``max_clips``, a class-balanced subset (seeded by
    ``seed``) of at most that many clips. Raises ``ValueError`` for an unknown split or feature
    set (naming the choices) and for a split with no pure clips.
    """
    (name,) = _check_names("feature set", [feature_set], FEATURE_SETS)
    check_min_speed(min_speed_mps)
    X, y, _, _ = _extract(root, split, [name], max_clips, seed, progress, min_speed_mps=min_speed_mps)
    return X[name], y


# -- results ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BaselineResult:
    """One (feature set, classifier) cell: scores on the test split (fractions) and fit time."""

    feature_set: str
    classifier: str
    accuracy: float
    precision_macro: float
    recall_macro: float
    fit_s: float
    best_params: dict[str, Any]
    cv_accuracy: float
    n_train: int
    n_test: int

    @property
    def paper_accuracy(self) -> float | None:
        """The paper's Table 1 accuracy (%) for this cell (real data, 300 ms clips), or None."""
        row = PAPER_TABLE1.get(PAPER_ROWS.get(self.feature_set, ""), {})
        return row[self.classifier][0] if self.classifier in row else None


@dataclass
class BaselineTable:
    """All cells of a :func:`run_baselines` run, with what it ran on."""

    results: list[BaselineResult]
    feature_sets: list[str]
    classifiers: list[str]
    n_train: int
    n_test: int
    clip_ms: float
    cv: str
    with_std: bool
    extract_s: float
    notes: list[str] = field(default_factory=list)
    min_speed_mps: float = DEFAULT_MIN_SPEED_MPS  # clips slower than this were left out,
    excluded_slow: int = 0  # this many of the pure ones (before any --max-clips subset)
    # what identifies the run for a rerun: its seed and clip cap, the data's content, the code
    seed: int | None = None
    max_clips_per_split: int | None = None
    data_manifest_id: str | None = None
    code_version: str | None = None

    def get(self, feature_set: str, classifier: str) -> BaselineResult:
        for r in self.results:
            if r.feature_set == feature_set and r.classifier == classifier:
                return r
        raise KeyError(f"no result for ({feature_set!r}, {classifier!r})")

    def best(self) -> BaselineResult:
        """The most accurate cell."""
        return max(self.results, key=lambda r: r.accuracy)

    def as_dict(self) -> dict[str, Any]:
        """The table for JSON: what it ran on, then one row per cell (:meth:`as_rows`)."""
        return {"n_train": self.n_train, "n_test": self.n_test, "clip_ms": self.clip_ms,
                "min_speed_mps": self.min_speed_mps, "excluded_slow": self.excluded_slow, "cv": self.cv,
                "seed": self.seed, "max_clips_per_split": self.max_clips_per_split,
                "data_manifest_id": self.data_manifest_id, "code_version": self.code_version,
                "features": "standardised" if self.with_std else "centred", "extract_s": round(self.extract_s, 2),
                "notes": list(self.notes), "best": {"feature_set": self.best().feature_set,
                                                    "classifier": self.best().classifier,
                                                    "accuracy": self.best().accuracy},
                "results": self.as_rows()}

    def as_rows(self) -> list[dict[str, Any]]:
        """One plain dict per cell (for JSON or CSV); the macro averages under both their names,
        this JSON's first (``precision_macro``) and ``evaluate-classifier``'s (``macro_precision``)."""
        return [{"feature_set": r.feature_set, "classifier": r.classifier, "accuracy": r.accuracy,
                 "precision_macro": r.precision_macro, "recall_macro": r.recall_macro,
                 "macro_precision": r.precision_macro, "macro_recall": r.recall_macro, "fit_s": r.fit_s,
                 "cv_accuracy": r.cv_accuracy, "best_params": dict(r.best_params),
                 "paper_accuracy_pct": r.paper_accuracy} for r in self.results]

    def format(self, details: bool = False) -> str:
        """Table 1 layout: rows feature sets, columns classifiers, test accuracy in %.

        The paper's value (real recordings, 300 ms clips) follows each cell in brackets. With
        ``details``, a second block gives macro precision / recall, fit time and the chosen
        hyperparameters of every cell.
        """
        width = 20
        lines = [(f"Baseline test accuracy (%): {self.n_train} training clips, {self.n_test} test clips "
                  f"of {self.clip_ms:g} ms; [paper, Table 1: real recordings, 300 ms clips]"),
                 f"{'Features':<16}" + "".join(f"{CLASSIFIERS[c].label:>{width}}" for c in self.classifiers)]
        for fs in self.feature_sets:
            cells = []
            for c in self.classifiers:
                r = self.get(fs, c)
                paper = r.paper_accuracy
                cell = f"{100 * r.accuracy:6.2f}" + (f" [{paper:5.2f}]" if paper is not None else " " * 8)
                cells.append(f"{cell:>{width}}")
            lines.append(f"{_ROW_LABELS.get(fs, fs):<16}" + "".join(cells))
        b = self.best()
        tied = ", ".join(f"{r.feature_set} + {r.classifier}" for r in self.results
                         if r is not b and r.accuracy == b.accuracy)
        lines.append(f"best: {b.feature_set} + {b.classifier} {100 * b.accuracy:.2f} %"
                     f"{f' (tied with {tied})' if tied else ''} (paper's best baseline: Cepstral + SVM linear 89.93 %)")
        lines.append(f"model selection: {self.cv}; features {'standardised' if self.with_std else 'centred'}; "
                     f"feature extraction {self.extract_s:.1f} s")
        lines.append(f"clips: the pure ones moving at {self.min_speed_mps:g} m/s or faster ({self.excluded_slow} "
                     "slower left out; --min-speed)" if self.min_speed_mps > 0 else
                     "clips: every pure one, the slow ones too (--min-speed 0)")
        lines += [f"note: {n}" for n in self.notes]
        if details:
            lines.append(f"{'features':<14}{'classifier':<12}{'acc %':>7}{'prec %':>8}{'rec %':>7}{'cv %':>7}"
                         f"{'fit s':>8}  best params")
            for r in self.results:
                params = ", ".join(f"{k.split('__')[-1]}={v:.3g}" if isinstance(v, float) else
                                   f"{k.split('__')[-1]}={v}" for k, v in r.best_params.items())
                lines.append(f"{r.feature_set:<14}{r.classifier:<12}{100 * r.accuracy:7.2f}"
                             f"{100 * r.precision_macro:8.2f}{100 * r.recall_macro:7.2f}"
                             f"{100 * r.cv_accuracy:7.2f}{r.fit_s:8.2f}  {params}")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.format()


# -- the experiment --------------------------------------------------------------------------------
def _cv_splitter(y: np.ndarray, groups: np.ndarray, seed: int) -> tuple[Any, str]:
    from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold
    classes, clips = np.unique(y, return_counts=True)
    if clips.min() < 3:  # sklearn's own error names neither the class nor the option
        raise ValueError(f"the 3-fold grid search needs at least 3 training clips of each class; class "
                         f"{TERRAIN_NAMES[int(classes[clips.argmin()])]} has {int(clips.min())}: raise --max-clips or generate more data")
    per_class = [len(np.unique(groups[y == c])) for c in classes]
    if min(per_class) >= 3:
        return (StratifiedGroupKFold(n_splits=3, shuffle=True, random_state=seed),
                "3-fold grid search grouped by location")
    return (StratifiedKFold(n_splits=3, shuffle=True, random_state=seed),
            "3-fold grid search stratified over clips (fewer than 3 locations per class)")


def run_baselines(
    root: str | os.PathLike[str],
    feature_sets: Iterable[str] | None = None,
    classifiers: Iterable[str] | None = None,
    max_clips_per_split: int | None = None,
    seed: int = 0,
    progress: bool = True,
    *,
    with_std: bool = True,
    use_val: bool = True,
    min_speed_mps: float = DEFAULT_MIN_SPEED_MPS,
) -> BaselineTable:
    """Fit and score every (feature set, classifier) on the dataset at ``root``.

    Uses the pure clips moving at ``min_speed_mps`` or faster only, the clips DCNN-ST trains and
    is scored on (0 keeps the slow ones, mostly motor hum): train (+ val with ``use_val``) for
    the grid search and the final fit, test for the scores. ``max_clips_per_split`` caps each split with a class-balanced
    subset. ``feature_sets`` / ``classifiers`` default to all of ``FEATURE_SETS`` /
    ``CLASSIFIERS``. Raises ``ValueError`` for unknown names (listing the choices), an empty
    train or test split, or a training pool with fewer than two classes.
    """
    from sklearn.base import clone
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.metrics import accuracy_score, precision_recall_fscore_support
    from sklearn.model_selection import GridSearchCV
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler
    from tqdm.auto import tqdm

    names = _check_names("feature set", feature_sets, FEATURE_SETS)
    clfs = _check_names("classifier", classifiers, CLASSIFIERS)
    check_min_speed(min_speed_mps)
    read_manifest(root)  # a clear error for a folder that is not a dataset, before any work
    excluded_slow = 0  # an empty split was told only after the training features: now, before any work
    for split in ("train", "val", "test") if use_val else ("train", "test"):
        excluded_slow += _split_labels(root, split, split != "val", min_speed_mps)[3]
    t0 = time.perf_counter()
    X_tr, y_tr, g_tr, clip = _extract(root, "train", names, max_clips_per_split, seed, progress,
                                      min_speed_mps=min_speed_mps)
    notes: list[str] = []
    if use_val:
        X_va, y_va, g_va, _ = _extract(root, "val", names, max_clips_per_split, seed, progress, required=False,
                                       min_speed_mps=min_speed_mps)
        if len(y_va) == 0:
            notes.append("val split empty: trained on train only")
        X_tr = {n: np.concatenate([X_tr[n], X_va[n]]) for n in names}
        y_tr, g_tr = np.concatenate([y_tr, y_va]), np.concatenate([g_tr, g_va])
    X_te, y_te, _, _ = _extract(root, "test", names, max_clips_per_split, seed, progress,
                                min_speed_mps=min_speed_mps)
    extract_s = time.perf_counter() - t0
    classes = np.unique(y_tr)
    if len(classes) < 2:
        raise ValueError(f"the training clips of {root} hold {len(classes)} class(es) "
                         f"({', '.join(map(str, classes))}); a classifier needs at least 2: "
                         "generate a dataset with more episodes")
    missing = sorted(set(np.unique(y_te)) - set(classes))
    if missing:
        notes.append(f"test classes {missing} never seen in training")
    cv, cv_text = _cv_splitter(y_tr, g_tr, seed)
    sample_rate = int(read_manifest(root).get("parameters", {}).get("sample_rate", SAMPLE_RATE))

    results: list[BaselineResult] = []
    n_warn = 0
    combos = [(f, c) for f in names for c in clfs]
    for fs, cname in tqdm(combos, desc="baselines", unit="fit", disable=not progress):
        spec = CLASSIFIERS[cname]
        X = X_tr[fs]
        var = float(StandardScaler(with_std=with_std).fit_transform(X).var())  # for gamma="scale"
        pipe = Pipeline([("scale", StandardScaler(with_mean=True, with_std=with_std)),
                         ("clf", spec.make(seed))])
        search = GridSearchCV(clone(pipe), spec.grid(len(y_tr), X.shape[1], var), cv=cv, n_jobs=1,
                              scoring="accuracy", refit=True, error_score="raise")
        start = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            warnings.filterwarnings("ignore", message=".*least populated class.*")
            search.fit(X, y_tr, groups=g_tr)
        fit_s = time.perf_counter() - start
        n_warn += sum(issubclass(w.category, ConvergenceWarning) for w in caught)
        pred = search.predict(X_te[fs])
        # Macro over the test set's classes, as DCNN-ST's metrics_from_confusion (sklearn's default
        # would also count a class only predicted, at 0).
        prec, rec, _, _ = precision_recall_fscore_support(y_te, pred, labels=np.unique(y_te), average="macro",
                                                          zero_division=0)
        results.append(BaselineResult(
            feature_set=fs, classifier=cname, accuracy=float(accuracy_score(y_te, pred)),
            precision_macro=float(prec), recall_macro=float(rec), fit_s=fit_s,
            best_params=dict(search.best_params_), cv_accuracy=float(search.best_score_),
            n_train=len(y_tr), n_test=len(y_te)))
    if n_warn:
        notes.append(f"{n_warn} liblinear convergence warning(s) (max_iter=5000) during the grid searches")
    return BaselineTable(results=results, feature_sets=names, classifiers=clfs, n_train=len(y_tr),
                         n_test=len(y_te), clip_ms=1000.0 * clip / sample_rate, cv=cv_text, with_std=with_std,
                         extract_s=extract_s, notes=notes, min_speed_mps=float(min_speed_mps),
                         excluded_slow=excluded_slow, seed=seed, max_clips_per_split=max_clips_per_split,
                         data_manifest_id=manifest_id(root), code_version=__version__)
