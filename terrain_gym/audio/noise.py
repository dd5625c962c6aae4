"""Ambient noise: synthetic stand-ins, DEMAND loading, SNR mixing and the noise-aware sampler.

The paper (Valada & Burgard, IJRR 2017, section 3.3) corrupts clean wheel-terrain clips with
ambient noise from the DEMAND database (Thiemann, Ito & Vincent, 2013): a noise type is drawn
from ``Multinomial(mu)`` with ``mu ~ Dirichlet(alpha)``, an SNR from
``Normal(mu_snr, sigma_snr)``, a random start point is taken in the noise recording (looping
recordings shorter than the clip), and the noise is scaled to the SNR and added. The seven
categories group DEMAND's 18 recordings (:data:`DEMAND_CATEGORIES`).

DEMAND cannot be downloaded here, so :func:`synthesize` makes stand-ins with the spectral and
temporal character of each category (traffic rumble with passing vehicles, speech babble with
syllable-rate modulation and reverberation, appliance hums, wind, water and birds, ...).
:data:`SPECTRAL_CHECKS` documents the ranges of spectral centroid and slope each stand-in meets
(measured with :func:`spectral_centroid_hz` and :func:`spectral_slope_db_per_octave`).
:func:`load_demand` reads a real DEMAND folder when a user points at one, and
:class:`NoiseBank` serves random noise segments from either source.

Pieces:

- :func:`synthesize`: one stand-in, float32 of shape ``(n,)`` at RMS 0.1.
- :func:`load_demand`: ``category -> [recording, ...]`` from a DEMAND folder.
- :class:`NoiseBank`: recordings per category; :meth:`NoiseBank.segment` cuts random segments.
- :func:`mix_at_snr`, :func:`measure_snr_db`: exact SNR scaling (power ratio in dB).
- :class:`NoiseAwareSampler`: the paper's Dirichlet-multinomial category and Gaussian SNR draws,
  and :meth:`NoiseAwareSampler.corrupt` to noise a clip.

All randomness comes from a ``numpy.random.Generator`` passed by the caller; nothing is read or
drawn at import time. Audio arrays are mono, float32 on output, in full-scale units ([-1, 1]
nominal); sample rates are in Hz.
"""

from __future__ import annotations

import difflib
import functools
import math
import os
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np
import soundfile as sf
from scipy import fft as sp_fft
from scipy import signal as sps

from terrain_gym.arguments import check_seed
from terrain_gym.audio import SAMPLE_RATE
from terrain_gym.audio.wavio import OTHER_AUDIO_SUFFIXES, SILENCE_RMS, check_max_seconds, read_audio
from terrain_gym.fileio import sha256_of

__all__ = [
    "DEMAND_CATEGORIES",
    "DEMAND_RECORDINGS",
    "SNR_RANGE_DB",
    "SNR_STD_MAX_DB",
    "check_category",
    "check_demand_covers",
    "check_snr_db",
    "NOISE_BANDS_HZ",
    "NOISE_CATEGORIES",
    "SPECTRAL_CHECKS",
    "SYNTHETIC_RMS",
    "NoiseAwareSampler",
    "NoiseBank",
    "NoiseDraw",
    "SpectralCheck",
    "band_power_fractions",
    "band_snr_db",
    "band_snr_from_fractions",
    "load_demand",
    "measure_snr_db",
    "mix_at_snr",
    "modulation_index",
    "normalised_psd_db",
    "power_fraction_below",
    "spectral_centroid_hz",
    "spectral_slope_db_per_octave",
    "synthesize",
]

# --------------------------------------------------------------------------------------------
# Categories
# --------------------------------------------------------------------------------------------

NOISE_CATEGORIES: tuple[str, ...] = (
    "white",
    "domestic",
    "nature",
    "office",
    "public",
    "street",
    "transportation",
)
"""The paper's seven noise categories (section 3.3), in the paper's order."""

DEMAND_CATEGORIES: Mapping[str, tuple[str, ...]] = MappingProxyType({
    "white": (),  # no DEMAND recording: always synthetic
    "domestic": ("DKITCHEN", "DLIVING", "DWASHING"),
    "nature": ("NFIELD", "NRIVER", "NPARK"),
    "office": ("OOFFICE", "OHALLWAY", "OMEETING"),
    "public": ("PCAFETER", "PRESTO", "PSTATION"),
    "street": ("SPSQUARE", "STRAFFIC", "SCAFE"),
    "transportation": ("TBUS", "TCAR", "TMETRO"),
})
"""Category -> the DEMAND recordings in it (the paper's grouping; DEMAND names its 18 environments so)."""

DEMAND_RECORDINGS: tuple[str, ...] = tuple(
    name for cat in NOISE_CATEGORIES for name in DEMAND_CATEGORIES[cat])
"""All 18 DEMAND environment names, category by category."""

SYNTHETIC_RMS = 0.1
"""RMS of every synthetic stand-in (-20 dBFS: leaves headroom for the transients)."""

_SPEED_OF_SOUND_M_S = 343.0  # dry air at 20 degC
_MIN_SAMPLE_RATE = 8_000  # the stand-ins place content up to ~6 kHz; below 8 kHz little is left
_MIN_SYNTH_S = 2.0  # short requests are cut from a 2 s render so slow modulations still exist
_CTRL_RATE_HZ = 700.0  # envelopes / pitch contours carry < 60 Hz: ~700 Hz control rate suffices


# --------------------------------------------------------------------------------------------
# Spectral and temporal measures
# --------------------------------------------------------------------------------------------

def _as_audio(x: np.ndarray, what: str = "x") -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"{what} must be a non-empty 1-D audio array of shape (n,), "
                         f"got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} contains NaN or infinite samples; clean the audio first")
    return a


def _welch(x: np.ndarray, sample_rate: float, shares: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD of ``x``; with ``shares`` (the caller divides by the total power) silence is
    refused instead of giving NaN."""
    a = _as_audio(x)
    if a.size < 256:
        raise ValueError(f"need at least 256 samples for a Welch PSD, got {a.size}")
    if not (isinstance(sample_rate, (int, float)) and math.isfinite(sample_rate) and sample_rate > 0):
        raise ValueError(f"sample_rate must be a positive number of Hz, got {sample_rate!r}")
    # 8192-point Hann segments: 5.4 Hz resolution at 44.1 kHz, enough for 1/3 octaves at 100 Hz.
    nperseg = min(8192, a.size)
    f, p = sps.welch(a, fs=float(sample_rate), window="hann", nperseg=nperseg)
    if shares and not np.sum(p) > 0:
        raise ValueError("x is silent: shares of its power are undefined")
    return f, p


def spectral_centroid_hz(x: np.ndarray, sample_rate: float = SAMPLE_RATE) -> float:
    """Power-weighted mean frequency of the Welch PSD of ``x``.

    Parameters
    ----------
    x : np.ndarray, shape (n,)
        Audio, at least 256 samples.
    sample_rate : float
        Hz.

    Returns
    -------
    float
        ``sum(f * P(f)) / sum(P(f))`` over 0 to ``sample_rate / 2``, in Hz (white noise: fs/4).
    """
    f, p = _welch(x, sample_rate)
    total = float(np.sum(p))
    if total <= 0.0:
        raise ValueError("x is silent: the spectral centroid is undefined")
    return float(np.sum(f * p) / total)


def spectral_slope_db_per_octave(x: np.ndarray, sample_rate: float = SAMPLE_RATE,
                                 f_lo: float = 100.0, f_hi: float = 8000.0) -> float:
    """Least-squares slope of the Welch PSD in dB against log2 frequency over ``[f_lo, f_hi]``.

    The PSD is first power-averaged in 1/3-octave bands (IEC 61260 spacing) so that every octave
    weighs equally in the fit; a plain fit on linear-frequency bins would be dominated by the
    top octave, which holds half of the bins.

    Parameters
    ----------
    x : np.ndarray, shape (n,)
        Audio, at least 256 samples.
    sample_rate : float
        Hz.
    f_lo, f_hi : float
        Band edges in Hz, ``0 < f_lo < f_hi <= sample_rate / 2``.

    Returns
    -------
    float
        dB per octave (white noise: 0; pink: -3; brown: -6).
    """
    if not (0.0 < f_lo < f_hi <= sample_rate / 2.0):
        raise ValueError(f"need 0 < f_lo < f_hi <= sample_rate/2 = {sample_rate / 2:g} Hz, "
                         f"got f_lo={f_lo:g}, f_hi={f_hi:g}")
    f, p = _welch(x, sample_rate)
    n_bands = math.floor(3.0 * math.log2(f_hi / f_lo))
    edges = f_lo * 2.0 ** (np.arange(n_bands + 1) / 3.0)
    band = np.searchsorted(edges, f, side="right") - 1
    inside = (band >= 0) & (band < n_bands)
    counts = np.bincount(band[inside], minlength=n_bands)
    sums = np.bincount(band[inside], weights=p[inside], minlength=n_bands)
    ok = (counts > 0) & (sums > 0)
    if int(np.sum(ok)) < 2:
        raise ValueError("too few frequency bins in the band to fit a slope; pass a longer x")
    centres = np.sqrt(edges[:-1] * edges[1:])[ok]
    level_db = 10.0 * np.log10(sums[ok] / counts[ok])
    slope, _ = np.polyfit(np.log2(centres), level_db, 1)
    return float(slope)


def normalised_psd_db(x: np.ndarray, sample_rate: float = SAMPLE_RATE) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies (Hz) and the Welch PSD of ``x`` (shape ``(n,)``) scaled to unit total power,
    in dB: two signals mixed at 0 dB SNR (:func:`mix_at_snr`) draw on one scale."""
    f, p = _welch(x, sample_rate, shares=True)
    return f, 10.0 * np.log10(np.maximum(p / np.sum(p), 1e-30))


def power_fraction_below(x: np.ndarray, sample_rate: float = SAMPLE_RATE,
                         f_cut: float = 1000.0) -> float:
    """Fraction (0 to 1) of the Welch PSD power of ``x`` (shape ``(n,)``) below ``f_cut`` Hz."""
    if not (isinstance(f_cut, (int, float)) and f_cut > 0):  # NaN compares false everywhere: 0.0
        raise ValueError(f"f_cut must be a positive frequency in Hz, got {f_cut!r}")
    f, p = _welch(x, sample_rate, shares=True)
    return float(np.sum(p[f < f_cut]) / np.sum(p))


def modulation_index(x: np.ndarray, sample_rate: float = SAMPLE_RATE,
                     band_hz: tuple[float, float] = (3.0, 6.0), frame_s: float = 0.01) -> float:
    """RMS modulation of the amplitude envelope of ``x`` within ``band_hz``.

    The envelope is the RMS over ``frame_s`` frames (10 ms: a 100 Hz envelope rate resolves
    syllable-rate 3-6 Hz modulation); it is divided by its mean, and the RMS of its 3-6 Hz
    components (from the periodogram of the normalised envelope) is returned. Speech-like
    signals give about 0.1-0.5; stationary Gaussian noise about 0.01.

    Parameters
    ----------
    x : np.ndarray, shape (n,)
        Audio lasting at least two periods of ``band_hz[1]``; modulation slower than
        ``1 / duration`` is not resolved.
    sample_rate : float
        Hz.
    band_hz : (float, float)
        Modulation band in Hz.
    frame_s : float
        Envelope frame length in seconds.

    Returns
    -------
    float
        Dimensionless modulation depth (RMS of the band-passed normalised envelope).
    """
    a = _as_audio(x)
    frame = max(1, round(frame_s * sample_rate))
    n_frames = a.size // frame
    if not 0.0 < band_hz[0] < band_hz[1] <= 0.5 / frame_s:
        raise ValueError(f"band_hz must satisfy 0 < lo < hi <= {0.5 / frame_s:g} Hz (half the "
                         f"envelope rate), got {band_hz}")
    if n_frames * frame_s < 2.0 / band_hz[1]:
        raise ValueError(f"x is too short for {band_hz[1]:g} Hz modulation: pass at least "
                         f"{2.0 / band_hz[1]:.2f} s")
    env = np.sqrt(np.mean(a[: n_frames * frame].reshape(n_frames, frame) ** 2, axis=1))
    mean = float(np.mean(env))
    if mean <= 0.0:
        raise ValueError("x is silent: modulation is undefined")
    e = env / mean - 1.0
    spec = np.fft.rfft(e)
    fm = np.fft.rfftfreq(n_frames, d=frame / sample_rate)
    sel = (fm >= band_hz[0]) & (fm <= band_hz[1])
    # Parseval: mean(e_band^2) = 2 * sum |X_k|^2 / N^2 over the positive-frequency bins kept.
    return float(np.sqrt(2.0 * np.sum(np.abs(spec[sel]) ** 2)) / n_frames)


@dataclass(frozen=True)
class SpectralCheck:
    """Documented spectral ranges a synthetic stand-in meets (at 44.1 kHz, clips of >= 4 s).

    Measured over the whole clip with :func:`spectral_centroid_hz` and
    :func:`spectral_slope_db_per_octave` (100 Hz - 8 kHz).

    Attributes
    ----------
    centroid_hz : (float, float)
        Allowed range of :func:`spectral_centroid_hz`, Hz.
    slope_db_per_octave : (float, float)
        Allowed range of :func:`spectral_slope_db_per_octave` over 100 Hz - 8 kHz, dB/octave.
    reason : str
        What the ranges encode about the real category.
    """

    centroid_hz: tuple[float, float]
    slope_db_per_octave: tuple[float, float]
    reason: str

    def violations(self, x: np.ndarray, sample_rate: float = SAMPLE_RATE) -> list[str]:
        """The failed checks of ``x`` (shape ``(n,)``) as readable strings; empty if it passes."""
        out = []
        c = spectral_centroid_hz(x, sample_rate)
        s = spectral_slope_db_per_octave(x, sample_rate)
        if not self.centroid_hz[0] <= c <= self.centroid_hz[1]:
            out.append(f"centroid {c:.0f} Hz outside {self.centroid_hz}")
        if not self.slope_db_per_octave[0] <= s <= self.slope_db_per_octave[1]:
            out.append(f"slope {s:.2f} dB/oct outside {self.slope_db_per_octave}")
        return out


SPECTRAL_CHECKS: Mapping[str, SpectralCheck] = MappingProxyType({
    # Ranges: the extremes over 100 seeds of 4 s stand-ins at 44.1 kHz, widened by ~10-20 %.
    "white": SpectralCheck(
        (10_700.0, 11_350.0), (-0.4, 0.4),
        "flat spectrum: centroid fs/4 = 11025 Hz, 0 dB/oct"),
    "domestic": SpectralCheck(
        (1_500.0, 4_000.0), (-4.5, -1.8),
        "hums below 300 Hz against running-water hiss (1-8 kHz) that swells and fades: "
        "broadband, centroid a few kHz, moderate slope"),
    "nature": SpectralCheck(
        (50.0, 85.0), (-8.5, -6.3),
        "wind on the microphone, low-passed at 150 Hz, carries over 99 % of the power below 300 Hz "
        "(94-95 % below 150 Hz; the paper: nature "
        "noise lies mostly in the low frequencies); quiet water and birds keep the slope "
        "shallower than the engine's"),
    "office": SpectralCheck(
        (350.0, 650.0), (-7.0, -4.5),
        "HVAC noise (pink, rolled off above 1 kHz) and fan hum dominate; like NC room curves, "
        "about -5 dB/oct; clicks and distant speech add little power"),
    "public": SpectralCheck(
        (400.0, 1_000.0), (-6.5, -3.5),
        "speech babble: centroid in the speech band (long-term spectrum peaks near 500 Hz and "
        "falls about -6 dB/oct above)"),
    "street": SpectralCheck(
        (60.0, 600.0), (-11.5, -6.5),
        "traffic rumble and tyre noise: centroid well below 1 kHz, steeper than brown noise "
        "(< -6 dB/oct); passing cars move the centroid up"),
    "transportation": SpectralCheck(
        (40.0, 170.0), (-12.5, -8.5),
        "in-vehicle engine harmonics (30-120 Hz) and road rumble below ~250 Hz: a centroid "
        "below 200 Hz and the steepest slope"),
})
"""Category -> :class:`SpectralCheck` each stand-in of :func:`synthesize` meets over seeds."""


# --------------------------------------------------------------------------------------------
# Synthesis building blocks (all vectorised; float64 internally)
# --------------------------------------------------------------------------------------------

def _unit(x: np.ndarray) -> np.ndarray:
    r = float(np.sqrt(np.mean(np.square(x))))
    return x / r if r > 0.0 else x


def _lp(f: np.ndarray, fc: float, order: int) -> np.ndarray:
    """Butterworth low-pass magnitude at frequencies ``f`` (Hz)."""
    return 1.0 / np.sqrt(1.0 + (f / fc) ** (2 * order))


def _hp(f: np.ndarray, fc: float, order: int) -> np.ndarray:
    """Butterworth high-pass magnitude at frequencies ``f`` (Hz)."""
    with np.errstate(divide="ignore"):
        return 1.0 / np.sqrt(1.0 + (fc / np.maximum(f, 1e-12)) ** (2 * order))


def _spectrum_noise(n: int, rng: np.random.Generator, fs: float,
                    amplitude: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Stationary Gaussian noise of length ``n`` whose amplitude spectrum is ``amplitude(f)``.

    Drawn directly in the frequency domain (complex Gaussian bins times the shape, one inverse
    real FFT), normalised to unit RMS.
    """
    nfft = sp_fft.next_fast_len(n, real=True)
    f = np.fft.rfftfreq(nfft, 1.0 / fs)
    amp = amplitude(f)
    amp[0] = 0.0  # no DC
    m = f.size
    spec = (rng.standard_normal(m, dtype=np.float32)
            + 1j * rng.standard_normal(m, dtype=np.float32)) * amp.astype(np.float32)
    return _unit(sp_fft.irfft(spec, nfft)[:n].astype(np.float64))


def _ctrl_factor(fs: float) -> int:
    return max(1, round(fs / _CTRL_RATE_HZ))


def _upsample(c: np.ndarray, factor: int, n: int) -> np.ndarray:
    """Linearly interpolate control signals ``c`` (shape ``(..., m)``, one value every
    ``factor`` samples) to ``n`` samples; needs ``m >= ceil(n / factor) + 1``."""
    m = -(-n // factor) + 1
    w = np.arange(factor) / factor
    out = c[..., : m - 1, None] * (1.0 - w) + c[..., 1:m, None] * w
    return out.reshape(*c.shape[:-1], -1)[..., :n]


def _slow_noise(n_ctrl: int, rng: np.random.Generator, ctrl_rate: float, f_lo: float,
                f_hi: float, rows: int = 1) -> np.ndarray:
    """Unit-variance Gaussian control noise band-limited to ``[f_lo, f_hi]`` Hz, shape
    ``(rows, n_ctrl)`` at ``ctrl_rate`` Hz (rendered long enough to hold ``f_lo``)."""
    m = max(n_ctrl, math.ceil(4.0 * ctrl_rate / f_lo))  # >= 4 periods of f_lo
    nfft = sp_fft.next_fast_len(m, real=True)
    f = np.fft.rfftfreq(nfft, 1.0 / ctrl_rate)
    mask = ((f >= f_lo) & (f <= f_hi)).astype(np.float64)
    spec = (rng.standard_normal((rows, f.size)) + 1j * rng.standard_normal((rows, f.size))) * mask
    x = sp_fft.irfft(spec, nfft, axis=-1)[:, :m]
    sd = np.std(x, axis=-1, keepdims=True)
    x = x / np.where(sd > 0, sd, 1.0)
    return x[:, :n_ctrl]


def _bandpass_sos(lo: float, hi: float, fs: float, order: int = 1) -> np.ndarray:
    hi = min(hi, 0.45 * fs)  # keep edges below Nyquist at low sample rates
    lo = min(lo, 0.5 * hi)
    return sps.butter(order, [lo, hi], btype="bandpass", fs=fs, output="sos")


def _harmonic_sum(phase: np.ndarray, amps: Sequence[float]) -> np.ndarray:
    """``sum_h amps[h-1] * sin(h * phase)`` by the Chebyshev recurrence (one sin, one cos)."""
    s_prev = np.zeros_like(phase)
    s = np.sin(phase)
    c2 = 2.0 * np.cos(phase)
    out = amps[0] * s
    for a in amps[1:]:
        s_prev, s = s, c2 * s - s_prev
        out = out + a * s
    return out


def _phase_from_freq(f_ctrl: np.ndarray, factor: int, n: int, fs: float) -> np.ndarray:
    """Phase (radians, shape ``(..., n)``) of a tone whose frequency (Hz) is ``f_ctrl`` per
    control step; the frequency is held within each step, so the phase is continuous."""
    step = 2.0 * np.pi * f_ctrl * factor / fs
    ph = np.concatenate([np.zeros((*f_ctrl.shape[:-1], 1)), np.cumsum(step, axis=-1)], axis=-1)
    return _upsample(ph, factor, n)


def _event_starts(rng: np.random.Generator, rate_hz: float, n: int, fs: float,
                  lead: int) -> np.ndarray:
    """Poisson event start samples over ``[-lead, n)`` at ``rate_hz`` events per second."""
    count = rng.poisson(rate_hz * (n + lead) / fs)
    return np.sort(rng.integers(-lead, n, size=count))


def _place(n: int, starts: np.ndarray, waves: np.ndarray) -> np.ndarray:
    """Add event waveforms ``waves`` (shape ``(N, L)``) at ``starts`` (shape ``(N,)``) into a
    length-``n`` signal (one ``bincount``: no Python loop over events)."""
    out = np.zeros(n)
    if starts.size == 0:
        return out
    idx = starts[:, None] + np.arange(waves.shape[1])
    ok = (idx >= 0) & (idx < n)
    out += np.bincount(idx[ok], weights=waves[ok], minlength=n)[:n]
    return out


def _stft_noise(n: int, rng: np.random.Generator, fs: float,
                gain: Callable[[np.ndarray, np.ndarray], np.ndarray],
                nfft: int = 1024) -> np.ndarray:
    """Noise with a time-varying amplitude spectrum ``gain(t, f)`` (``t`` frame centres in s,
    shape ``(F, 1)``; ``f`` in Hz, shape ``(1, B)``): random-phase frames, square-root Hann
    windows at 50 % overlap (their squares sum to 1, so stationary gain gives stationary power)."""
    hop = nfft // 2
    n_frames = -(-n // hop) + 1
    t = (np.arange(n_frames) * hop / fs)[:, None]
    f = np.fft.rfftfreq(nfft, 1.0 / fs)[None, :]
    g = gain(t, f)
    spec = (rng.standard_normal(g.shape, dtype=np.float32)
            + 1j * rng.standard_normal(g.shape, dtype=np.float32)) * g.astype(np.float32)
    win = np.sqrt(sps.get_window("hann", nfft, fftbins=True))
    frames = sp_fft.irfft(spec, nfft, axis=1) * win
    out = np.zeros((n_frames + 1) * hop)
    out[: n_frames * hop] += frames[:, :hop].ravel()
    out[hop:] += frames[:, hop:].ravel()
    return out[hop: hop + n]


def _partials(rng: np.random.Generator, count: int, fs: float, dur_s: float,
              f_range: tuple[float, float], n_partials: int,
              decay_range_s: tuple[float, float]) -> np.ndarray:
    """Struck-object transients (cutlery, dishes): inharmonic exponentially decaying partials,
    shape ``(count, dur_s * fs)``, peak ~1."""
    length = max(2, int(dur_s * fs))
    t = np.arange(length) / fs
    f = np.exp(rng.uniform(np.log(f_range[0]), np.log(min(f_range[1], 0.45 * fs)),
                           (count, n_partials, 1)))
    tau = rng.uniform(*decay_range_s, (count, n_partials, 1))
    amp = rng.uniform(0.3, 1.0, (count, n_partials, 1))
    ph = rng.uniform(0.0, 2.0 * np.pi, (count, n_partials, 1))
    attack = np.minimum(1.0, t / 0.0005)  # 0.5 ms attack: no click from a step onset
    w = np.sum(amp * np.exp(-t / tau) * np.sin(2.0 * np.pi * f * t + ph), axis=1) * attack
    return w / max(1e-12, float(np.max(np.abs(w)))) if w.size else w


def _bursts(rng: np.random.Generator, count: int, fs: float, dur_s: float,
            band: tuple[float, float], decay_s: float) -> np.ndarray:
    """Band-passed, exponentially decaying noise bursts (clicks, thuds, rattles), shape
    ``(count, dur_s * fs)``, each of peak ~1."""
    length = max(8, int(dur_s * fs))
    if count == 0:
        return np.zeros((0, length))
    t = np.arange(length) / fs
    sos = _bandpass_sos(band[0], band[1], fs, 2)
    w = sps.sosfilt(sos, rng.standard_normal((count, length)), axis=1)
    w = w * np.exp(-t / decay_s) * np.minimum(1.0, t / 0.0003)
    peak = np.max(np.abs(w), axis=1, keepdims=True)
    return w / np.where(peak > 0, peak, 1.0)


# Vowel formants F1-F3 in Hz (Peterson & Barney 1952, adult male means) for /a/, /i/, /u/, /ae/.
_VOWEL_FORMANTS_HZ = ((730.0, 1090.0, 2440.0), (270.0, 2290.0, 3010.0),
                      (300.0, 870.0, 2240.0), (660.0, 1720.0, 2410.0))
_FORMANT_BW_HZ = (90.0, 120.0, 170.0)  # typical formant bandwidths (Fant 1960)
_FORMANT_GAIN = (1.0, 0.5, 0.25)  # higher formants weaker: the -6 dB/oct glottal tilt


def _babble(n: int, rng: np.random.Generator, fs: float, gains: Sequence[float],
            gate_depth: float = 1.5) -> np.ndarray:
    """Babble of ``len(gains)`` talkers, unit RMS, shape ``(n,)``.

    Each talker: a sawtooth glottal source at a slowly wandering f0 (90-240 Hz, adult range)
    plus 20 % aspiration noise, amplitude-modulated at a syllable rate of 3.5-5.5 Hz
    (conversational speech peaks near 4-5 Hz; Ding et al. 2017), gated into phrases with
    pauses (``gate_depth``: logistic offset, higher = talks more), and filtered by the formants
    of a vowel redrawn every syllable; the sum is band-limited to 200-4000 Hz.

    Rendered at ``fs / r`` (r = the largest integer keeping that rate >= 11 kHz, 4 at 44.1 kHz)
    and interpolated up: the band ends at 4 kHz, and this makes babble r times cheaper.
    """
    r = max(1, int(fs // 11_000))
    fsb = fs / r
    nb = -(-n // r) + 64  # + filter margin for the polyphase interpolation
    k = len(gains)
    dec = _ctrl_factor(fsb)
    crate = fsb / dec
    m = -(-nb // dec) + 2
    # syllable phase: per-talker rate with +-20 % jitter
    rate = rng.uniform(3.5, 5.5, (k, 1)) * np.exp(0.2 * _slow_noise(m, rng, crate, 0.2, 1.0, k))
    syl_phase = np.cumsum(2.0 * np.pi * rate / crate, axis=1) + rng.uniform(0, 2 * np.pi, (k, 1))
    syl_idx = np.floor(syl_phase / (2.0 * np.pi)).astype(np.int64)
    syl_idx -= syl_idx.min()
    n_syl = int(syl_idx.max()) + 1
    syl_gain = rng.lognormal(0.0, 0.35, (k, n_syl))  # syllable stress varies ~ +-3 dB
    syl_vowel = rng.integers(0, len(_VOWEL_FORMANTS_HZ), (k, n_syl))
    bump = (0.5 - 0.5 * np.cos(syl_phase)) ** 2  # raised cosine, squared: consonant dips
    # phrase gating: logistic of slow noise -> talk spurts of ~1-3 s with pauses
    gate = 1.0 / (1.0 + np.exp(-(3.0 * _slow_noise(m, rng, crate, 0.1, 0.6, k) + gate_depth)))
    env_c = bump * gate * np.take_along_axis(syl_gain, syl_idx, axis=1)
    env_c *= np.asarray(gains, dtype=np.float64)[:, None]
    vowel_c = np.take_along_axis(syl_vowel, syl_idx, axis=1)
    # glottal source per talker, f0 with +-8 % intonation
    f0 = rng.uniform(90.0, 240.0, (k, 1)) * np.exp(0.08 * _slow_noise(m, rng, crate, 0.3, 3.0, k))
    ph = _phase_from_freq(f0, dec, nb, fsb) + rng.uniform(0, 2 * np.pi, (k, 1))
    saw = (ph / (2.0 * np.pi)) % 1.0 * 2.0 - 1.0
    env = _upsample(env_c, dec, nb)
    vowel = np.rint(_upsample(vowel_c.astype(np.float64), dec, nb)).astype(np.int8)
    hiss = rng.standard_normal(nb)
    out = np.zeros(nb)
    for v, formants in enumerate(_VOWEL_FORMANTS_HZ):
        ev = env * (vowel == v)
        src = np.sum(ev * saw, axis=0) + 0.2 * np.sqrt(np.sum(ev * ev, axis=0)) * hiss
        for fc, bw, g in zip(formants, _FORMANT_BW_HZ, _FORMANT_GAIN, strict=True):
            out += g * sps.sosfilt(_bandpass_sos(fc - bw / 2, fc + bw / 2, fsb, 1), src)
    out = sps.sosfilt(_bandpass_sos(200.0, 4000.0, fsb, 2), out)
    if r > 1:
        out = sps.resample_poly(out, r, 1)
    return _unit(out[:n])


def _speech_shaped(n: int, rng: np.random.Generator, fs: float) -> np.ndarray:
    """Crowd murmur: stationary noise with the long-term speech spectrum (flat to ~500 Hz,
    then about -6 dB/oct; Byrne et al. 1994), band-limited 200-4000 Hz. Many far talkers sum to
    this (babble of more than ~8 talkers is nearly stationary)."""
    return _spectrum_noise(n, rng, fs,
                           lambda f: _hp(f, 200.0, 2) * _lp(f, 500.0, 1) * _lp(f, 4000.0, 3))


def _reverb(x: np.ndarray, rng: np.random.Generator, fs: float, rt60_s: float,
            wet: float) -> np.ndarray:
    """Add a diffuse tail: convolution with exponentially decaying Gaussian noise (-60 dB at
    ``rt60_s``), truncated at -30 dB (half the RT60), unit energy, scaled by ``wet``."""
    length = max(2, int(0.5 * rt60_s * fs))
    t = np.arange(length) / fs
    decay = np.exp(-6.9 * t / rt60_s).astype(np.float32)  # ln(1000) = 6.9: -60 dB at rt60_s
    ir = rng.standard_normal(length, dtype=np.float32) * decay
    ir /= np.sqrt(np.sum(ir.astype(np.float64) ** 2))
    tail = sps.fftconvolve(x.astype(np.float32), ir)[: x.size]
    return x + wet * tail


# --------------------------------------------------------------------------------------------
# The seven stand-ins. Each returns float64 of shape (n,) at an arbitrary level (synthesize
# normalises). Weights are amplitudes relative to the category's unit-RMS main bed; events are
# rendered with peak ~1, so their weight is their peak relative to the bed's RMS.
# --------------------------------------------------------------------------------------------

def _pink(f: np.ndarray) -> np.ndarray:
    """Pink amplitude spectrum (-3 dB/octave in power)."""
    return 1.0 / np.sqrt(np.maximum(f, 1.0))


def _brown(f: np.ndarray) -> np.ndarray:
    """Brown (red) amplitude spectrum (-6 dB/octave in power)."""
    return 1.0 / np.maximum(f, 1.0)


def _ctrl(n: int, fs: float) -> tuple[int, float, int]:
    """Control-signal grid for ``n`` samples: (decimation factor, rate in Hz, length)."""
    factor = _ctrl_factor(fs)
    return factor, fs / factor, -(-n // factor) + 2


def _white(n: int, rng: np.random.Generator, fs: float) -> np.ndarray:
    """Gaussian white noise: flat spectrum."""
    return rng.standard_normal(n)


def _street(n: int, rng: np.random.Generator, fs: float) -> np.ndarray:
    """Traffic rumble, passing cars (Doppler-swept band swells), pedestrians, steps, horns."""
    dur = n / fs
    dec, crate, m = _ctrl(n, fs)
    # Rumble: brown from 25 Hz, second-order roll-off above 700 Hz (distant traffic loses its
    # highs to air and ground absorption); traffic density drifts over ~10 s (+-25 %).
    rumble = _spectrum_noise(n, rng, fs, lambda f: _hp(f, 25.0, 2) * _brown(f) * _lp(f, 700.0, 2))
    rumble *= _upsample(np.exp(0.25 * _slow_noise(m, rng, crate, 0.05, 0.3)[0]), dec, n)
    # Passing cars: a random-phase STFT whose gain follows each car's 1/r swell (a few seconds)
    # and whose tyre-noise band (peak 400-800 Hz at urban speeds; Sandberg & Ejsmont 2002,
    # "Tyre/Road Noise Reference Book") and engine band are Doppler-shifted by c / (c + v_r):
    # high while approaching, low after the pass.
    n_cars = rng.poisson(0.3 * (dur + 6.0))  # ~ one car every 3 s, incl. passes just outside
    t0 = rng.uniform(-3.0, dur + 3.0, n_cars)  # time of closest approach, s
    speed = rng.uniform(8.0, 17.0, n_cars)  # 30-60 km/h urban traffic, m/s
    dist = rng.uniform(3.0, 15.0, n_cars)  # closest approach: near lane to far side, m
    f_tyre = rng.uniform(400.0, 800.0, n_cars)
    level = rng.uniform(0.5, 1.0, n_cars)  # cars differ by up to 6 dB

    def car_gain(t: np.ndarray, f: np.ndarray) -> np.ndarray:
        g2 = np.zeros(np.broadcast_shapes(t.shape, f.shape))
        logf = np.log2(np.maximum(f, 1.0))
        for i in range(n_cars):
            dt = t - t0[i]
            r = np.sqrt(dist[i] ** 2 + (speed[i] * dt) ** 2)
            doppler = _SPEED_OF_SOUND_M_S / (_SPEED_OF_SOUND_M_S + speed[i] ** 2 * dt / r)
            a2 = (level[i] * dist[i] / r) ** 2  # intensity ~ 1/r^2
            tyre = np.exp(-0.5 * ((logf - np.log2(f_tyre[i] * doppler)) / 0.6) ** 2)  # ~1.4 oct
            engine = _lp(f, 150.0 * doppler, 2) ** 2  # engine/exhaust below ~150 Hz
            g2 = g2 + a2 * (tyre + engine)
        return np.sqrt(g2) * _hp(f, 30.0, 2)

    cars = _stft_noise(n, rng, fs, car_gain)
    # Pedestrians: two nearer talkers over a crowd murmur.
    people = (0.7 * _babble(n, rng, fs, (1.0, 0.7), gate_depth=0.0)
              + 0.7 * _speech_shaped(n, rng, fs))
    # Footsteps: heel thuds (60-400 Hz, 15 ms decay), ~1 per second on average.
    steps = _event_starts(rng, 1.0, n, fs, 0)
    thuds = _place(n, steps, _bursts(rng, steps.size, fs, 0.06, (60.0, 400.0), 0.015))
    # Horns: rare (~1 per 16 s) 400-500 Hz harmonic blasts (typical car-horn pitch), 0.2-0.7 s.
    length = int(0.7 * fs)
    horn_starts = _event_starts(rng, 0.06, n, fs, length)
    t = np.arange(length) / fs
    f_h = rng.uniform(400.0, 500.0, (horn_starts.size, 1))
    dur_h = rng.uniform(0.2, 0.7, (horn_starts.size, 1))
    env = np.clip(t / 0.02, 0, 1) * np.clip((dur_h - t) / 0.03, 0, 1)  # 20 ms on, 30 ms off
    horns = _place(n, horn_starts,
                   _harmonic_sum(2 * np.pi * f_h * t, (1.0, 0.5, 0.35, 0.2, 0.1)) * env)
    return (rumble
            + 0.7 * _unit(cars)  # -3 dB: passes swell over the steady rumble
            + 0.1 * people  # -20 dB: pedestrians heard between cars
            + 0.5 * thuds  # steps peak 6 dB under the rumble RMS
            + 0.35 * horns)  # distant horns


def _transportation(n: int, rng: np.random.Generator, fs: float) -> np.ndarray:
    """Inside a car/bus/metro: road rumble, engine firing harmonics, cabin hiss, rattles."""
    dec, crate, m = _ctrl(n, fs)
    # Road rumble: brown from 20 Hz, third-order roll-off above 250 Hz (the cabin's
    # transmission loss grows with frequency); road texture changes every few seconds.
    road = _spectrum_noise(n, rng, fs, lambda f: _hp(f, 20.0, 2) * _brown(f) * _lp(f, 250.0, 3))
    road *= _upsample(np.exp(0.2 * _slow_noise(m, rng, crate, 0.05, 0.5)[0]), dec, n)
    # Engine: firing frequency of a 4-stroke 4-cylinder = 2 x rpm / 60, i.e. 30-120 Hz for
    # 900-3600 rpm; +-12 % (1 sd) wander over tens of seconds (cruising, throttle changes).
    f0_start = rng.uniform(40.0, 100.0)
    f0 = np.clip(f0_start * np.exp(0.12 * _slow_noise(m, rng, crate, 0.01, 0.1)[0]), 30.0, 120.0)
    phase = _phase_from_freq(f0[None, :], dec, n, fs)[0] + rng.uniform(0, 2 * np.pi)
    engine = _unit(_harmonic_sum(phase, (1.0, 0.6, 0.45, 0.3, 0.2, 0.12, 0.08, 0.05)))
    engine += 0.3 * _unit(np.sin(0.5 * phase))  # half order: cylinder-to-cylinder imbalance
    # Cabin hiss: wind and ventilation, pink 300 Hz - 2 kHz.
    hiss = _spectrum_noise(n, rng, fs, lambda f: _hp(f, 300.0, 2) * _pink(f) * _lp(f, 2000.0, 2))
    # Rattles: 1.5-5 kHz bursts of 3 ms decay (trim, seats), ~5 per second, clustered on bumps.
    bump = rng.random(m) < 0.004 * (1.0 + np.exp(_slow_noise(m, rng, crate, 0.2, 2.0)[0]))
    starts = (np.flatnonzero(bump) * dec + rng.integers(0, dec, int(bump.sum()))).astype(np.int64)
    rattle = _place(n, starts, _bursts(rng, starts.size, fs, 0.012, (1500.0, 5000.0), 0.003))
    return (road
            + engine  # 0 dB: firing harmonics as loud as the road rumble
            + 0.06 * hiss  # -24 dB: a well-sealed cabin
            + 0.12 * rattle)  # "a little rattle": peaks 18 dB under the rumble RMS


def _public(n: int, rng: np.random.Generator, fs: float) -> np.ndarray:
    """Cafeteria/restaurant/station: near talkers over crowd murmur, clatter, reverberation."""
    dec, crate, m = _ctrl(n, fs)
    talkers = _babble(n, rng, fs, (1.0, 0.7, 0.5))  # three nearby talkers at 0/-3/-6 dB
    murmur = _speech_shaped(n, rng, fs)  # the many far talkers
    murmur *= _upsample(np.exp(0.15 * _slow_noise(m, rng, crate, 0.5, 4.0)[0]), dec, n)
    # Cutlery and dishes: inharmonic partials 2-8 kHz decaying in 10-80 ms, ~1.5 per second.
    starts = _event_starts(rng, 1.5, n, fs, 0)
    clatter = _place(n, starts,
                     _partials(rng, starts.size, fs, 0.15, (2000.0, 8000.0), 4, (0.01, 0.08))
                     * rng.uniform(0.3, 1.0, (starts.size, 1)))
    # Ventilation / room tone: pink noise below 1 kHz.
    room = _spectrum_noise(n, rng, fs, lambda f: _hp(f, 40.0, 2) * _pink(f) * _lp(f, 1000.0, 2))
    dry = (talkers
           + 0.45 * murmur  # -7 dB: the crowd under the nearby talkers
           + 0.35 * clatter  # clinks peak near the talkers' RMS
           + 0.15 * room)  # -16 dB
    # Halls and cafeterias: RT60 around 0.8 s; the tail 4.4 dB (x 0.6) under the direct sound.
    return _reverb(dry, rng, fs, rt60_s=0.8, wet=0.6)


def _domestic(n: int, rng: np.random.Generator, fs: float) -> np.ndarray:
    """Kitchen/living room/laundry: mains and motor hums, running water, clinks, door thumps."""
    dec, crate, m = _ctrl(n, fs)
    t = np.arange(n) / fs
    # Mains hum: 50 Hz (DEMAND was recorded in France) and harmonics; transformer
    # magnetostriction makes 100 Hz the strongest.
    mains = _harmonic_sum(2 * np.pi * 50.0 * t + rng.uniform(0, 2 * np.pi),
                          (0.5, 1.0, 0.4, 0.3, 0.2, 0.15))
    # Appliance motor (fridge compressor / washing-machine motor) at 90-180 Hz; the drum's
    # 0.5-1 Hz rotation (30-60 rpm wash cycle) modulates it and its broadband churn by +-60 %.
    f_m = rng.uniform(90.0, 180.0)
    drum = 1.0 + 0.6 * np.sin(2 * np.pi * rng.uniform(0.5, 1.0) * t + rng.uniform(0, 2 * np.pi))
    motor = _harmonic_sum(2 * np.pi * f_m * t, (1.0, 0.5, 0.3, 0.2)) * drum
    churn = _spectrum_noise(n, rng, fs, lambda f: _hp(f, 80.0, 2) * _lp(f, 800.0, 2)) * drum
    # Running water: broadband hiss 1-8 kHz from a tap turned up and down over seconds, never
    # quite off (distant water, dishwasher, the washer's intake: a -10 dB floor).
    water = _spectrum_noise(n, rng, fs, lambda f: _hp(f, 1000.0, 2) * _lp(f, 8000.0, 2))
    gate = 0.3 + 0.7 / (1.0 + np.exp(-4.0 * (_slow_noise(m, rng, crate, 0.05, 0.3)[0] + 0.3)))
    water *= _upsample(gate, dec, n)
    # Sparse transients: dish/cutlery clinks (1.5-6 kHz partials, ~0.8 per second) and door or
    # footstep thumps (50-300 Hz, 60 ms decay, ~1 per 7 s).
    s1 = _event_starts(rng, 0.8, n, fs, 0)
    clinks = _place(n, s1, _partials(rng, s1.size, fs, 0.2, (1500.0, 6000.0), 3, (0.02, 0.15))
                    * rng.uniform(0.3, 1.0, (s1.size, 1)))
    s2 = _event_starts(rng, 0.15, n, fs, 0)
    thumps = _place(n, s2, _bursts(rng, s2.size, fs, 0.25, (50.0, 300.0), 0.06))
    room = _spectrum_noise(n, rng, fs, lambda f: _hp(f, 30.0, 2) * _pink(f))
    return (0.25 * _unit(mains)  # -12 dB: hum is steady but quiet
            + 0.3 * _unit(motor)  # -10 dB
            + 0.3 * churn  # -10 dB
            + 0.6 * water  # the loudest part when the tap runs
            + 1.2 * clinks  # clinks and thumps stand out of the bed
            + 1.5 * thumps
            + 0.2 * room)  # -14 dB


def _office(n: int, rng: np.random.Generator, fs: float) -> np.ndarray:
    """Office/hallway/meeting room: HVAC noise and fan hum, keyboard typing, distant speech."""
    t = np.arange(n) / fs
    # HVAC: pink from 40 Hz, rolling off further above 1 kHz (duct lining absorbs highs):
    # about the -5 dB/oct of the NC room-noise curves (ANSI S12.2).
    hvac = _spectrum_noise(n, rng, fs, lambda f: _hp(f, 40.0, 2) * _pink(f) * _lp(f, 1000.0, 1))
    # Fan blade-pass tone: blades x rpm / 60, e.g. 7 x 1000 / 60 ~ 117 Hz; 90-150 Hz here.
    f_fan = rng.uniform(90.0, 150.0)
    hum = _unit(_harmonic_sum(2 * np.pi * f_fan * t + rng.uniform(0, 2 * np.pi),
                              (1.0, 0.4, 0.15)))
    # Typing: spells (~1 per 5 s) of 8-30 keystrokes at ~6.5 per second (~60 words per
    # minute), each a press click and a softer release click 60-110 ms later; 1-6 kHz, 2 ms.
    spells = _event_starts(rng, 0.2, n, fs, int(3 * fs))
    keys: list[np.ndarray] = []
    for s in spells:
        gaps = rng.exponential(1.0 / 6.5, int(rng.integers(8, 30))) + 0.03  # >= 30 ms apart
        keys.append(s + (np.cumsum(gaps) * fs).astype(np.int64))
    press = np.concatenate(keys) if keys else np.zeros(0, np.int64)
    release = press + (rng.uniform(0.06, 0.11, press.size) * fs).astype(np.int64)
    starts = np.concatenate([press, release])
    amp = np.concatenate([rng.uniform(0.6, 1.0, press.size), rng.uniform(0.2, 0.4, press.size)])
    clicks = _place(n, starts,
                    _bursts(rng, starts.size, fs, 0.01, (1000.0, 6000.0), 0.002) * amp[:, None])
    # Distant speech: two talkers, mostly silent (low gate), muffled above 2.5 kHz by distance.
    speech = _babble(n, rng, fs, (1.0, 0.8), gate_depth=-2.0)
    speech = sps.sosfilt(sps.butter(2, min(2500.0, 0.45 * fs), fs=fs, output="sos"), speech)
    return (hvac
            + 0.3 * hum  # -10 dB
            + 2.5 * clicks  # clicks peak 8 dB over the HVAC RMS: clearly audible, brief
            + 0.25 * speech)  # -12 dB: distant


def _nature(n: int, rng: np.random.Generator, fs: float) -> np.ndarray:
    """Field/river/park: wind gusts carry the power; a distant stream and bird calls on top.

    The paper (section 5.4, table 5) finds nature noise the least damaging, "due to their
    presence mostly only in the low frequencies": so wind dominates and the water and birds
    that lie in the wheels' 0.5-6 kHz band are quiet (up to 0.9.0 the water was as loud as
    the wind, and nature was among the most damaging categories).
    """
    dec, crate, m = _ctrl(n, fs)
    # Wind on the microphone: noise below ~150 Hz (-4 dB/oct, 2nd-order roll-off above) with
    # gusts: log-normal amplitude modulation at 0.1-1 Hz (+-60 % in log amplitude).
    wind = _spectrum_noise(n, rng, fs,
                           lambda f: _hp(f, 20.0, 2) * _brown(f) ** 0.7 * _lp(f, 150.0, 2))
    wind *= _upsample(np.exp(0.6 * _slow_noise(m, rng, crate, 0.1, 1.0)[0]), dec, n)
    # Flowing water: 500 Hz - 5 kHz noise with fast random "bubbly" modulation (8-40 Hz) ...
    flow = _spectrum_noise(n, rng, fs, lambda f: _hp(f, 500.0, 2) * _lp(f, 5000.0, 2))
    flow *= _upsample(np.exp(0.35 * _slow_noise(m, rng, crate, 8.0, 40.0)[0]), dec, n)
    # ... plus individual bubbles (~150 per second): Minnaert resonances 0.7-3 kHz (radii
    # ~1-4.7 mm, the bubbles that dominate a stream's sound) whose pitch rises as they near
    # the surface; damping d = 0.13 f + 0.0072 f^1.5 per s, rise f(t) = f0 (1 + 0.1 d t)
    # (van den Doel 2005, "Physically based models for liquid sounds").
    b_starts = _event_starts(rng, 150.0, n, fs, 0)
    tb = np.arange(int(0.015 * fs)) / fs  # 15 ms: > 5 time constants of the slowest bubble
    f0 = np.exp(rng.uniform(np.log(700.0), np.log(min(3000.0, 0.45 * fs)), (b_starts.size, 1)))
    d = 0.13 * f0 + 0.0072 * f0 ** 1.5
    bub_phase = 2 * np.pi * f0 * (tb + 0.05 * d * tb ** 2)  # integral of f0 (1 + 0.1 d t)
    attack = np.minimum(1.0, tb / 0.0003)  # 0.3 ms onset: no broadband click
    bubbles = (attack * np.exp(-d * tb) * np.sin(bub_phase)
               * rng.lognormal(0.0, 0.5, (b_starts.size, 1)))
    water = _unit(flow) + 0.35 * _unit(_place(n, b_starts, bubbles))  # bubbles at -9 dB
    # Birds: calls (~0.8 per second) of 2-6 notes 80-150 ms apart; each note a 30-100 ms
    # sweep within 2-6 kHz (songbird range) over up to a third of its start frequency.
    calls = _event_starts(rng, 0.8, n, fs, 0)
    notes = [c + (np.arange(rng.integers(2, 7)) * rng.uniform(0.08, 0.15) * fs).astype(np.int64)
             for c in calls]
    n_starts = np.concatenate(notes) if notes else np.zeros(0, np.int64)
    tn = np.arange(int(0.1 * fs)) / fs
    dur_n = rng.uniform(0.03, 0.1, (n_starts.size, 1))
    fa = np.minimum(rng.uniform(2500.0, 5500.0, (n_starts.size, 1)), 0.45 * fs)
    fb = np.clip(fa * rng.uniform(0.75, 1.33, (n_starts.size, 1)), 2000.0, 6000.0)
    fb = np.minimum(fb, 0.45 * fs)
    frac = np.clip(tn / dur_n, 0.0, 1.0)
    ph_n = 2 * np.pi * np.cumsum(fa + (fb - fa) * frac, axis=1) / fs
    env_n = np.where(tn < dur_n, np.sin(np.pi * frac) ** 2, 0.0)
    birds = _place(n, n_starts, env_n * np.sin(ph_n) * rng.uniform(0.3, 1.0, (n_starts.size, 1)))
    return (_unit(wind)
            + 0.04 * water  # -28 dB: a stream some way off, audible above the wind's band
            + 0.15 * birds)  # notes peak 16 dB under the wind's RMS: distant, sparse


_GENERATORS: Mapping[str, Callable[[int, np.random.Generator, float], np.ndarray]] = \
    MappingProxyType({
        "white": _white,
        "domestic": _domestic,
        "nature": _nature,
        "office": _office,
        "public": _public,
        "street": _street,
        "transportation": _transportation,
    })


def check_category(category: str, allowed: Sequence[str] = NOISE_CATEGORIES) -> str:
    """``category`` if it is one of ``allowed`` (the seven noise categories), else ``ValueError``."""
    if not isinstance(category, str) or category not in allowed:
        raise ValueError(f"unknown noise category {category!r}; allowed: {', '.join(allowed)}")
    return category


def _check_rng(rng: object) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise ValueError(  # noqa: TRY004 - every bad argument here is a ValueError (the module's documented contract)
            f"rng must be a numpy.random.Generator (np.random.default_rng(seed)), "
            f"got {type(rng).__name__}")
    return rng


def _check_count(n: object, what: str = "n_samples") -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or int(n) < 1:
        raise ValueError(f"{what} must be a positive integer, got {n!r}")
    return int(n)


def _check_rate(sample_rate: object) -> int:
    ok = (not isinstance(sample_rate, bool)
          and isinstance(sample_rate, (int, float, np.integer, np.floating))
          and math.isfinite(float(sample_rate)) and float(sample_rate).is_integer()
          and float(sample_rate) >= _MIN_SAMPLE_RATE)
    if not ok:
        raise ValueError(f"sample_rate must be a whole number of Hz >= {_MIN_SAMPLE_RATE}, "
                         f"got {sample_rate!r}")
    return int(float(sample_rate))  # type: ignore[arg-type]


def synthesize(category: str, n_samples: int, rng: np.random.Generator,
               sample_rate: int = SAMPLE_RATE) -> np.ndarray:
    """Synthesise a stand-in for one noise category.

    Parameters
    ----------
    category : str
        One of :data:`NOISE_CATEGORIES`.
    n_samples : int
        Length of the result in samples (>= 1). Requests shorter than 2 s are cut from a 2 s
        render so slow modulations (gusts, passing cars) are still present.
    rng : np.random.Generator
        The only source of randomness: the same seed gives the same samples.
    sample_rate : int
        Hz (>= 8000). :data:`SPECTRAL_CHECKS` apply at 44.1 kHz.

    Returns
    -------
    np.ndarray, float32, shape (n_samples,)
        Noise at RMS :data:`SYNTHETIC_RMS` (0.1). Peaks stay within about +-1.3 (babble and
        clatter have crest factors near 20 dB, like real speech and cutlery).

    Notes
    -----
    Character of each stand-in (details in the generator functions):

    - white: Gaussian, flat spectrum.
    - street: brown traffic rumble low-passed at 700 Hz; passing cars (1/r swells over a few
      seconds, Doppler-shifted tyre band); pedestrian babble; footsteps; occasional horns.
    - transportation: road rumble below 250 Hz; engine firing harmonics with a slowly varying
      30-120 Hz fundamental; cabin hiss; rattles.
    - public: three near talkers (formant-filtered glottal sources at a 3.5-5.5 Hz syllable
      rate) over speech-shaped crowd murmur; cutlery clatter; 0.8 s RT60 reverberation.
    - domestic: 50 Hz mains harmonics, appliance motor with drum-rotation modulation, running
      water hiss switched on and off, dish clinks, door thumps.
    - office: HVAC pink noise below 1 kHz, fan blade-pass hum, keyboard typing spells,
      occasional distant speech.
    - nature: wind gusts (0.1-1 Hz modulation) below 150 Hz carry the power; quiet water
      (0.5-5 kHz flow and Minnaert bubbles, -28 dB) and bird chirps sweeping within 2-6 kHz.
    """
    check_category(category)
    n = _check_count(n_samples)
    _check_rng(rng)
    fs = _check_rate(sample_rate)
    n_gen = max(n, int(_MIN_SYNTH_S * fs))
    x = _GENERATORS[category](n_gen, rng, float(fs))[:n]
    rms = float(np.sqrt(np.mean(np.square(x))))
    if not rms > 0.0:  # pragma: no cover - every stand-in has a Gaussian bed
        raise RuntimeError(f"synthesised {category} noise is silent")
    return (x * (SYNTHETIC_RMS / rms)).astype(np.float32)


# --------------------------------------------------------------------------------------------
# DEMAND
# --------------------------------------------------------------------------------------------

def _is_wav(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() == ".wav"


def _pick_wav(directory: Path, channel: str) -> Path | None:
    wavs = sorted((p for p in directory.iterdir() if _is_wav(p)), key=lambda p: p.name.lower())
    for p in wavs:
        if p.stem.lower() == channel.lower():
            return p
    return wavs[0] if wavs else None


def _matches(name: str, rec: str) -> int:
    """0: exactly ``rec``; 1: ``rec_<suffix>`` (e.g. DKITCHEN_16k); -1: no match (any case)."""
    u = name.upper()
    if u == rec:
        return 0
    if u.startswith(rec + "_"):
        return 1
    return -1


def _demand_files(folder: str | os.PathLike[str], channel: str = "ch01") -> dict[str, Path]:
    """Locate one WAV per DEMAND recording found in ``folder``: recording name -> path.

    Searched, in order of preference (the first hit wins for each recording):

    1. a directory ``NAME`` or ``NAME_*`` (e.g. ``DKITCHEN_48k``) directly in ``folder``, then one
       level deeper (``folder/DKITCHEN_16k/DKITCHEN/``), holding WAVs: ``<channel>.wav`` there,
       else its first ``*.wav`` by name;
    2. flat files ``NAME_<channel>.wav``, ``NAME.wav``, then any ``NAME_*.wav`` in ``folder`` or
       one of its subdirectories.

    Names match case-insensitively.
    """
    if isinstance(folder, str) and not folder.strip():  # Path("") is the working folder, read silently
        raise ValueError("the DEMAND folder (--demand, demand=) is empty: give a folder")
    root = Path(folder)
    expected = ", ".join(DEMAND_RECORDINGS)
    if not root.is_dir():
        raise ValueError(f"DEMAND folder {root} does not exist or is not a directory; point at the "
                         f"folder holding the DEMAND recordings ({expected})")
    level1 = sorted((p for p in root.iterdir() if p.is_dir()), key=lambda p: p.name.lower())
    level2 = [q for d in level1 for q in sorted((p for p in d.iterdir() if p.is_dir()),
                                                 key=lambda p: p.name.lower())]
    file_dirs = [root, *level1]
    found: dict[str, Path] = {}
    for rec in DEMAND_RECORDINGS:
        best: tuple[tuple[int, int, int, str], Path] | None = None
        for depth, dirs in ((0, level1), (1, level2)):
            for d in dirs:
                kind = _matches(d.name, rec)
                if kind < 0:
                    continue
                wav = _pick_wav(d, channel)
                if wav is None:
                    continue
                key = (0, depth, kind, str(d).lower())
                if best is None or key < best[0]:
                    best = (key, wav)
        if best is None:
            for depth, d in enumerate(file_dirs):
                for p in (q for q in d.iterdir() if _is_wav(q)):
                    stem = p.stem.upper()
                    if stem == f"{rec}_{channel.upper()}":
                        rank = 0
                    elif stem == rec:
                        rank = 1
                    elif stem.startswith(rec + "_"):
                        rank = 2
                    else:
                        continue
                    key = (1, min(depth, 1), rank, str(p).lower())
                    if best is None or key < best[0]:
                        best = (key, p)
        if best is not None:
            found[rec] = best[1]
    passed_over = _named_after_none(root, level1)
    other_audio = [q.relative_to(root).as_posix() for d in (root, *level1, *level2)
                   if not any(part.startswith(".") for part in d.relative_to(root).parts)  # as _named_after_none
                   for q in sorted(d.iterdir())
                   if q.suffix.lower() in OTHER_AUDIO_SUFFIXES and q.is_file() and not q.name.startswith(".")
                   # a copy or another channel of a recording read from its WAV is no loss
                   and _recording_of(q, root) not in found]
    if not found:
        raise ValueError(f"no DEMAND recordings in {root}: expected subfolders or WAV files named "
                         f"after the DEMAND environments ({expected}), e.g. "
                         f"{root}/DKITCHEN/ch01.wav or {root}/DKITCHEN.wav"
                         + (f"; named after none: {_listed(passed_over)}" if passed_over else "")
                         + (f"; not WAV files, which alone are read: {_listed(other_audio)}" if other_audio else ""))
    if other_audio:  # a DKITCHEN.flac was passed over without a word
        warnings.warn(f"DEMAND folder {root}: {_listed(other_audio)} {'is' if len(other_audio) == 1 else 'are'} "
                      "not WAV, so not read (only .wav files are); convert to WAV to use "
                      f"{'it' if len(other_audio) == 1 else 'them'}, or move {'it' if len(other_audio) == 1 else 'them'} "
                      "out of the folder", stacklevel=1)  # this line: shown once a process, as below
    if passed_over:  # a misspelt DKITCHN.wav was skipped without a word (only demand_sha256 showed it)
        warnings.warn(f"DEMAND folder {root}: {_listed(passed_over)} {'is' if len(passed_over) == 1 else 'are'} "
                      f"named after no DEMAND recording, so not read; rename each to a DEMAND name ({expected}), "
                      f"e.g. {root}/DKITCHEN/ch01.wav or {root}/DKITCHEN.wav, or move it out of the folder",
                      stacklevel=1)  # this line: shown once, however many of a command's steps search the folder
    return found


def _recording_named(name: str) -> str | None:
    """The DEMAND recording a file or folder name names (``DKITCHEN``, ``DKITCHEN_ch01``), or None."""
    return next((rec for rec in DEMAND_RECORDINGS if _matches(name, rec) >= 0), None)


def _recording_of(path: Path, root: Path) -> str | None:
    """The DEMAND recording a file in ``root`` belongs to: named by its folder (below ``root``:
    ``DKITCHEN/ch01.flac``) or by its name (``DKITCHEN_ch01.flac``, ``DKITCHEN.flac``); None for none."""
    names = ([path.parent.name] if path.parent != root else []) + [path.stem]
    return next((rec for rec in map(_recording_named, names) if rec is not None), None)


def _named_after_none(root: Path, level1: Sequence[Path]) -> list[str]:
    """What :func:`_demand_files` passes over in ``root`` for want of a DEMAND name, each with the
    nearest DEMAND name where one is close (``"DKITCHN.wav (did you mean DKITCHEN?)"``): WAV files
    at its top level and in its subfolders of flat files (``wavs/DLIVNG.wav``), and folders of WAVs
    (``KITCHEN/``, ``DKITCHEN_16k/DKITCHN/``: their files are channels, named ``ch01.wav``...).
    Hidden files (macOS's ``._DKITCHEN.wav``) are left out."""
    def named(name: str) -> bool:
        return _recording_named(name) is not None

    def wavs(d: Path) -> list[Path]:
        return sorted((p for p in d.iterdir() if _is_wav(p) and not p.name.startswith(".")),
                      key=lambda p: p.name.lower())

    def subdirs(d: Path) -> list[Path]:
        return sorted((p for p in d.iterdir() if p.is_dir() and not p.name.startswith(".")),
                      key=lambda p: p.name.lower())

    skipped: list[tuple[Path, str]] = [(p, p.stem) for p in wavs(root) if not named(p.stem)]
    for d in (d for d in level1 if not d.name.startswith(".")):
        held = wavs(d)
        if named(d.name) and held:  # a recording's folder: its files are the channels
            continue
        if any(named(p.stem) for p in held):  # a folder of flat files: the odd ones out
            skipped += [(p, p.stem) for p in held if not named(p.stem)]
        elif held:  # the channels of an unnamed recording
            skipped.append((d, d.name))
        skipped += [(e, e.name) for e in subdirs(d) if not named(e.name) and wavs(e)]
    near, other = [], []
    for path, name in skipped:
        shown = path.relative_to(root).as_posix() + ("/" if path.is_dir() else "")
        head = name.upper().split("_")[0]  # DKITCHN_ch01: its recording's part
        close = (difflib.get_close_matches(name.upper(), DEMAND_RECORDINGS, n=1)
                 or difflib.get_close_matches(head, DEMAND_RECORDINGS, n=1))
        if close:
            near.append(f"{shown} (did you mean {close[0]}?)")
        else:
            other.append(shown)
    return near + other  # the likely misspellings first: a list cut short keeps them


def _listed(names: Sequence[str], shown: int = 5) -> str:
    """The first ``shown`` of ``names``, and how many more."""
    more = len(names) - shown
    return ", ".join(names[:shown]) + (f" and {more} more" if more > 0 else "")


MIN_DEMAND_S = 0.2
"""The shortest DEMAND recording taken (DEMAND's own last 5 min): a noise segment loops the
recording, so a few samples would make a tone instead of the scene; 0.2 s repeats at 5 Hz at
worst (cf. the sample bank's 50 ms ``MIN_RECORDING_S``, whose grains are not looped)."""


def _read_recording(path: Path, sample_rate: int, max_seconds: float | None) -> np.ndarray:
    x = read_audio(path, sample_rate, max_seconds=max_seconds)
    info = sf.info(str(path))  # the whole file's length (x may be its first max_seconds)
    if info.frames < MIN_DEMAND_S * info.samplerate:
        raise ValueError(f"{path}: {info.frames / info.samplerate:.3f} s is too short for a DEMAND recording (at "
                         f"least {MIN_DEMAND_S:g} s; looped, it would be a tone, not the scene); use the full recording")
    return np.ascontiguousarray(x, dtype=np.float32)


def check_demand_covers(folder: str | os.PathLike[str], category: str, *, option: str = "--demand",
                        bank: NoiseBank | None = None) -> None:
    """Raise ``ValueError`` if the DEMAND ``folder`` holds no recording of ``category`` (one that
    DEMAND has: white has none), instead of letting the synthetic stand-in take its place
    silently; decoding every recording (resampling only its first 50 ms, a second or so less per
    5-minute recording) also refuses a corrupt, silent or short one now. ``option`` names the
    folder's argument in the message (``--demand``, or the environment's ``demand=``). With
    ``bank``, one made from ``folder``, its :attr:`~NoiseBank.sources` answer and nothing is read."""
    held = load_demand(folder, max_seconds=0.05) if bank is None else bank.real_categories
    if DEMAND_CATEGORIES[check_category(category)] and category not in held:
        given = f"{option}{folder}" if option.endswith("=") else f"{option} {folder}"  # demand=/x, --demand /x
        raise ValueError(
            f"{given} holds no {category} recording ({', '.join(DEMAND_CATEGORIES[category])}), so its noise "
            f"would be the synthetic stand-in; add one, or drop {option} to use the stand-in knowingly"
        )


def demand_checksums(folder: str | os.PathLike[str], channel: str = "ch01") -> dict[str, str]:
    """The SHA-256 of each DEMAND recording found in ``folder`` (the files :func:`load_demand`
    reads): recording name -> hex digest. A dataset stores them, so a resumed run or a
    re-rendering with other recordings is noticed."""
    return {rec: sha256_of(path) for rec, path in _demand_files(folder, channel).items()}


def _read_demand(folder: str | os.PathLike[str], sample_rate: int, channel: str,
                 max_seconds: float | None) -> dict[str, np.ndarray]:
    """Every DEMAND recording found in ``folder``: recording name -> samples."""
    check_max_seconds(max_seconds)  # before the folder is searched
    return {rec: _read_recording(path, sample_rate, max_seconds)
            for rec, path in _demand_files(folder, channel).items()}


@functools.lru_cache(maxsize=1)
def _read_demand_cached(folder: str, sample_rate: int, channel: str,
                        max_seconds: float | None) -> dict[str, np.ndarray]:
    """:func:`_read_demand`, once per process and folder (read-only arrays: banks share them)."""
    recordings = _read_demand(folder, sample_rate, channel, max_seconds)
    for x in recordings.values():
        x.flags.writeable = False
    return recordings


def _by_category(recordings: Mapping[str, np.ndarray]) -> dict[str, list[str]]:
    """Category -> names of the DEMAND recordings found, in :data:`NOISE_CATEGORIES` order;
    categories with none are absent."""
    names = {cat: [r for r in DEMAND_CATEGORIES[cat] if r in recordings] for cat in NOISE_CATEGORIES}
    return {cat: recs for cat, recs in names.items() if recs}


def load_demand(folder: str | os.PathLike[str], sample_rate: int = SAMPLE_RATE,
                channel: str = "ch01",
                max_seconds: float | None = None) -> dict[str, list[np.ndarray]]:
    """Read the DEMAND recordings found in ``folder``, grouped by noise category.

    Parameters
    ----------
    folder : path
        A DEMAND folder in any of its distributed layouts: ``folder/DKITCHEN/ch01.wav`` (one
        file per microphone of the 16-channel array), nested ``folder/DKITCHEN_16k/DKITCHEN/``,
        or flat ``folder/DKITCHEN.wav`` / ``folder/DKITCHEN_ch01.wav``.
    sample_rate : int
        Output rate in Hz; files of any rate (DEMAND ships 16 and 48 kHz) are resampled.
    channel : str
        Which microphone file to take from a per-recording folder (falls back to the first
        ``*.wav`` there).
    max_seconds : float or None
        Keep only the first ``max_seconds`` of each recording (DEMAND's are 5 min each, about
        53 MB apiece as float32 at 44.1 kHz); ``None`` keeps all.

    Returns
    -------
    dict[str, list[np.ndarray]]
        Category -> recordings (float32, shape ``(n_i,)``, mono, at ``sample_rate``), in
        :data:`NOISE_CATEGORIES` order; categories with no recording found are absent.

    Raises
    ------
    ValueError
        When ``folder`` does not exist or holds no DEMAND names (the message names the folder
        and lists the expected names), or a file is corrupt, empty or silent (the message from
        :func:`~terrain_gym.audio.wavio.read_audio` names the file).
    """
    arrays = _read_demand(folder, sample_rate, channel, max_seconds)
    return {cat: [arrays[r] for r in recs] for cat, recs in _by_category(arrays).items()}


# --------------------------------------------------------------------------------------------
# Noise bank
# --------------------------------------------------------------------------------------------

class NoiseBank:
    """Noise recordings per category, and random segments cut from them.

    Parameters
    ----------
    recordings : Mapping[str, Sequence[np.ndarray]]
        Category -> recordings (1-D, any length >= 1, at ``sample_rate``); stored as float32.
    sample_rate : int
        Hz.
    sources : Mapping[str, str] or None
        Category -> where its recordings came from; defaults to ``"user"``.

    Attributes
    ----------
    sample_rate : int
        Hz.
    sources : Mapping[str, str]
        Category -> ``"demand"`` (real DEMAND recordings), ``"synthetic"`` (stand-ins from
        :func:`synthesize`) or ``"user"`` (passed to the constructor).
    recording_names : Mapping[str, tuple[str, ...]]
        Category -> names of its recordings (DEMAND environment names, ``"synthetic"``, or
        ``"<category>[i]"`` for user recordings).

    Notes
    -----
    :meth:`synthetic` banks (and the synthetic fallbacks of :meth:`from_demand`) are lazy: a
    per-category seed is drawn from the passed generator at construction, and the stand-in is
    synthesised from it the first time the category is used. The content therefore does not
    depend on the order in which categories are requested.
    """

    def __init__(self, recordings: Mapping[str, Sequence[np.ndarray]],
                 sample_rate: int = SAMPLE_RATE,
                 sources: Mapping[str, str] | None = None) -> None:
        self.sample_rate = _check_rate(sample_rate)
        self._recordings: dict[str, tuple[np.ndarray, ...]] = {}
        self._pending: dict[str, tuple[int, int]] = {}  # category -> (seed, n_samples)
        src: dict[str, str] = {}
        names: dict[str, tuple[str, ...]] = {}
        for cat, recs in recordings.items():
            check_category(cat)
            arrs = tuple(np.ascontiguousarray(_as_audio(r, f"recording {i} of {cat!r}"),
                                              dtype=np.float32)
                         for i, r in enumerate(recs))
            if not arrs:
                raise ValueError(f"category {cat!r} has no recordings; leave it out of the "
                                 f"mapping instead")
            self._recordings[cat] = arrs
            src[cat] = (sources or {}).get(cat, "user")
            names[cat] = tuple(f"{cat}[{i}]" for i in range(len(arrs)))
        self.sources: dict[str, str] = src
        self.recording_names: dict[str, tuple[str, ...]] = names

    @property
    def real_categories(self) -> list[str]:
        """The categories whose noise comes from DEMAND recordings (``sources`` ``"demand"``)."""
        return [c for c, source in self.sources.items() if source == "demand"]

    # -- constructors ---------------------------------------------------------------------

    @classmethod
    def synthetic(cls, rng: np.random.Generator, seconds: float = 10.0,
                  sample_rate: int = SAMPLE_RATE,
                  categories: Sequence[str] = NOISE_CATEGORIES) -> NoiseBank:
        """A bank of one synthetic stand-in of ``seconds`` per category (synthesised lazily).

        Parameters
        ----------
        rng : np.random.Generator
            Source of the per-category seeds.
        seconds : float
            Length of each stand-in in seconds (> 0).
        sample_rate : int
            Hz.
        categories : sequence of str
            Which categories to hold (default all seven).
        """
        bank = cls({}, sample_rate)
        bank._add_synthetic(rng, seconds, categories)
        return bank

    @classmethod
    def from_demand(cls, folder: str | os.PathLike[str], rng: np.random.Generator, *,
                    sample_rate: int = SAMPLE_RATE, channel: str = "ch01",
                    synthetic_seconds: float = 10.0, max_seconds: float | None = None,
                    cache: bool = False) -> NoiseBank:
        """Real DEMAND recordings from ``folder``, synthetic stand-ins for the other categories.

        White has no DEMAND recording and is always synthetic; so is any category the folder
        lacks. :attr:`sources` says which is which. Arguments as in :func:`load_demand`;
        ``rng`` seeds the fallbacks, ``synthetic_seconds`` sets their length. With ``cache``
        the recordings are read once per process and shared by every bank made from the same
        folder (the generator makes one bank per episode; all 18 recordings of 5 min take about
        1 GB as float32 at 44.1 kHz).
        """
        fs = _check_rate(sample_rate)
        arrays = (_read_demand_cached(str(Path(folder).resolve()), fs, channel, max_seconds) if cache
                  else _read_demand(folder, fs, channel, max_seconds))
        bank = cls({}, fs)
        for cat, recs in _by_category(arrays).items():
            bank._recordings[cat] = tuple(arrays[r] for r in recs)
            bank.sources[cat] = "demand"
            bank.recording_names[cat] = tuple(recs)
        bank._add_synthetic(rng, synthetic_seconds,
                            [c for c in NOISE_CATEGORIES if c not in bank._recordings])
        return bank

    @classmethod
    def create(cls, rng: np.random.Generator, seconds: float,
               demand: str | os.PathLike[str] | None = None, cache: bool = False) -> NoiseBank:
        """The bank a command line uses: :meth:`from_demand` when ``demand`` names a DEMAND
        folder (``seconds`` then sizes the synthetic fallbacks; ``cache`` as there), else
        :meth:`synthetic`."""
        if demand is None:
            return cls.synthetic(rng, seconds=seconds)
        return cls.from_demand(demand, rng, synthetic_seconds=seconds, cache=cache)

    @classmethod
    def evaluation(cls, seed: int = 0, demand: str | os.PathLike[str] | None = None) -> NoiseBank:
        """The bank of the classifier's SNR grid (``evaluate-classifier --snr-grid --seed``) and of
        ``figures noise-spectra``: 30 s recordings per category drawn from ``seed``, or ``demand``'s."""
        return cls.create(np.random.default_rng([check_seed(seed), 0xE7A1]), 30.0, demand)

    def _add_synthetic(self, rng: np.random.Generator, seconds: float,
                       categories: Sequence[str]) -> None:
        _check_rng(rng)
        if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
            raise ValueError(f"seconds must be a positive finite number, got {seconds!r}")
        n = max(1, round(seconds * self.sample_rate))
        cats = [check_category(c) for c in categories]
        seeds = rng.integers(0, 2**63 - 1, size=len(NOISE_CATEGORIES))  # one per category slot
        for c in cats:
            self._pending[c] = (int(seeds[NOISE_CATEGORIES.index(c)]), n)
            self.sources[c] = "synthetic"
            self.recording_names[c] = ("synthetic",)

    # -- access ---------------------------------------------------------------------------

    @property
    def categories(self) -> tuple[str, ...]:
        """Categories this bank holds, in :data:`NOISE_CATEGORIES` order."""
        return tuple(c for c in NOISE_CATEGORIES if c in self._recordings or c in self._pending)

    def describe(self) -> str:
        """Where each category comes from, e.g. ``"white synthetic, domestic demand (DKITCHEN,
        DLIVING), ..."`` (the names of real recordings in brackets)."""
        return ", ".join(
            f"{c} {self.sources[c]}" + (f" ({', '.join(self.recording_names[c])})"
                                        if self.sources[c] == "demand" else "")
            for c in self.categories)

    def recordings(self, category: str) -> tuple[np.ndarray, ...]:
        """The recordings of ``category`` (float32, shape ``(n_i,)``), synthesising if pending."""
        check_category(category)
        if category not in self._recordings:
            if category not in self._pending:
                held = ", ".join(self.categories) or "nothing (an empty bank: give it recordings, or use NoiseBank.synthetic)"
                raise ValueError(f"this bank holds no {category!r} noise; it holds: {held}")
            seed, n = self._pending.pop(category)
            self._recordings[category] = (
                synthesize(category, n, np.random.default_rng(seed), self.sample_rate),)
        return self._recordings[category]

    def segment(self, category: str, n_samples: int, rng: np.random.Generator) -> np.ndarray:
        """A random noise segment of ``category``.

        A recording is chosen uniformly, then a start point uniformly; a recording at least
        ``n_samples`` long gives a contiguous slice, a shorter one is looped (concatenated from
        the random start; paper section 3.3).

        Parameters
        ----------
        category : str
            One of :data:`NOISE_CATEGORIES` held by the bank.
        n_samples : int
            Segment length in samples (>= 1).
        rng : np.random.Generator
            Chooses recording and start.

        Returns
        -------
        np.ndarray, float32, shape (n_samples,)
        """
        check_category(category)
        n = _check_count(n_samples)
        _check_rng(rng)
        recs = self.recordings(category)
        rec = recs[int(rng.integers(len(recs)))]
        if rec.size >= n:
            start = int(rng.integers(rec.size - n + 1))
            return rec[start: start + n].copy()
        start = int(rng.integers(rec.size))
        return rec[(start + np.arange(n)) % rec.size]


# --------------------------------------------------------------------------------------------
# SNR mixing
# --------------------------------------------------------------------------------------------

def _pair(signal: np.ndarray, noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(signal, dtype=np.float64)
    z = np.asarray(noise, dtype=np.float64)
    if s.shape != z.shape:
        raise ValueError(f"signal and noise must have the same shape, got {s.shape} and "
                         f"{z.shape}; cut the noise to the signal's length "
                         f"(NoiseBank.segment(category, len(signal), rng))")
    if s.size == 0:
        raise ValueError("signal and noise are empty; pass at least one sample")
    for what, a in (("signal", s), ("noise", z)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{what} contains NaN or infinite samples; clean it before mixing")
    return s, z


def measure_snr_db(signal: np.ndarray, noise: np.ndarray) -> float:
    """SNR in dB: ``10 log10(mean(signal^2) / mean(noise^2))``, in float64.

    Parameters
    ----------
    signal, noise : np.ndarray, same shape
        Clean signal and the noise that was added to it.

    Returns
    -------
    float
        dB; ``inf`` for all-zero noise, ``-inf`` for an all-zero signal.
    """
    s, z = _pair(signal, noise)
    ps, pn = float(np.mean(s * s)), float(np.mean(z * z))
    if ps == 0.0 and pn == 0.0:
        raise ValueError("signal and noise are both all zeros: the SNR is undefined")
    if pn == 0.0:
        return math.inf
    if ps == 0.0:
        return -math.inf
    return 10.0 * math.log10(ps / pn)


SNR_RANGE_DB = (-40.0, 60.0)
"""SNRs a user may ask for, dB: -40 is noise 10,000 times the robot's power (the paper's grid
stops at -10), +60 noise below the 16-bit floor of a quiet robot; beyond them a mix is all noise
(it clips at full scale) or all robot, and far beyond them the scaling overflows."""

SNR_STD_MAX_DB = 40.0
"""Widest spread of a requested SNR distribution, dB (generate's ``--snr-std`` and the
noise-aware sampler): wider ones put draws past mix_at_snr's +-200 dB."""


def check_snr_db(value: object, what: str = "--snr") -> float:
    """Return a requested SNR as a float, or raise ``ValueError`` naming ``what`` and the range."""
    try:  # a string or a bool is a mistake, not a number ("5" was taken as 5 dB, True as 1 dB)
        snr = math.nan if isinstance(value, (str, bytes, bool, np.bool_)) else float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        snr = math.nan
    if not (math.isfinite(snr) and SNR_RANGE_DB[0] <= snr <= SNR_RANGE_DB[1]):
        raise ValueError(f"{what} must be a number of dB in [{SNR_RANGE_DB[0]:g}, {SNR_RANGE_DB[1]:g}], "
                         f"got {value!r}")
    return snr


def mix_at_snr(signal: np.ndarray, noise: np.ndarray,
               snr_db: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Scale ``noise`` to ``snr_db`` relative to ``signal`` and add it.

    Parameters
    ----------
    signal : np.ndarray, shape (n,)
        Clean clip (not silent: RMS >= 1e-6).
    noise : np.ndarray, shape (n,)
        Noise of the same shape (not silent).
    snr_db : float or None
        Target ``10 log10(mean(signal^2) / mean(scaled_noise^2))`` in dB; ``None`` or ``+inf``
        means clean.

    Returns
    -------
    mixture : np.ndarray, float32, shape (n,)
        ``signal + scaled_noise`` (not clipped: at low SNR it may exceed [-1, 1]).
    scaled_noise : np.ndarray, float32, shape (n,)
        The noise as added (zeros when clean).

    Raises
    ------
    ValueError
        On different shapes, NaN / -inf / non-numeric ``snr_db``, non-finite samples, or a
        silent signal or noise.
    """
    s, z = _pair(signal, noise)
    if snr_db is None or (isinstance(snr_db, (int, float, np.floating, np.integer))
                          and not isinstance(snr_db, bool) and float(snr_db) == math.inf):
        return s.astype(np.float32), np.zeros(s.shape, np.float32)
    if isinstance(snr_db, bool) or not isinstance(snr_db, (int, float, np.floating, np.integer)) \
            or not math.isfinite(float(snr_db)):
        raise ValueError(f"snr_db must be a finite number of dB (or None / math.inf for clean), "
                         f"got {snr_db!r}")
    if abs(float(snr_db)) > 200.0:  # 10^20 in power: beyond it the scaling overflows or the mix is one source
        raise ValueError(f"snr_db {snr_db!r} is beyond +-200 dB: the mix would be all noise or all signal; "
                         f"requests take [{SNR_RANGE_DB[0]:g}, {SNR_RANGE_DB[1]:g}] dB (check_snr_db)")
    ps, pn = float(np.mean(s * s)), float(np.mean(z * z))
    if math.sqrt(ps) < SILENCE_RMS:
        raise ValueError(f"signal is silent (RMS {math.sqrt(ps):.3g} < {SILENCE_RMS:g}): an SNR "
                         f"relative to it is meaningless; pass the clean clip, not zeros")
    if math.sqrt(pn) < SILENCE_RMS:
        raise ValueError(f"noise is silent (RMS {math.sqrt(pn):.3g} < {SILENCE_RMS:g}): it "
                         f"cannot be scaled to an SNR; pass snr_db=None for a clean clip, or "
                         f"real noise")
    scale = math.sqrt(ps / (pn * 10.0 ** (float(snr_db) / 10.0)))
    scaled = z * scale
    return (s + scaled).astype(np.float32), scaled.astype(np.float32)


NOISE_BANDS_HZ: tuple[tuple[float, float], ...] = ((20.0, 500.0), (500.0, 2000.0), (2000.0, 5000.0),
                                                 (5000.0, 11025.0), (11025.0, 22050.0))
"""Bands of :func:`band_snr_db` (Hz): motors, wind and traffic; the middle; 2-5 kHz, where
noise hurts the shipped classifiers most (model card, band probe); the rest of the front end's
0-11 kHz; and above it, which the SNR counts but the front end (the lower 512 bins) never sees."""


def band_power_fractions(x: np.ndarray, bands: Sequence[tuple[float, float]] = NOISE_BANDS_HZ,
                         sample_rate: float = SAMPLE_RATE) -> list[float]:
    """Each band's share (0 to 1) of the Welch PSD power of ``x`` (shape ``(n,)``)."""
    f, p = _welch(x, sample_rate, shares=True)
    total = np.sum(p)
    out = []
    for lo, hi in bands:
        if not 0.0 <= lo < hi:
            raise ValueError(f"a band must be (low, high) Hz with 0 <= low < high, got ({lo}, {hi})")
        out.append(float(np.sum(p[(f >= lo) & (f < hi)]) / total))
    return out


def band_snr_db(signal: np.ndarray, noise: np.ndarray, snr_db: float = 0.0,
                bands: Sequence[tuple[float, float]] = NOISE_BANDS_HZ,
                sample_rate: float = SAMPLE_RATE) -> list[float]:
    """The SNR within each band (dB) when ``noise`` is mixed into ``signal`` at ``snr_db`` over
    the whole spectrum, as :func:`mix_at_snr` mixes: ``snr_db + 10 log10(S_band / S) -
    10 log10(N_band / N)`` from the Welch PSDs (``S``, ``N``: total powers). A band where the
    noise is weaker than average gets a better SNR than ``snr_db``, one where it is stronger a
    worse one."""
    return band_snr_from_fractions(band_power_fractions(signal, bands, sample_rate),
                                   band_power_fractions(noise, bands, sample_rate), snr_db)


def band_snr_from_fractions(signal: Sequence[float], noise: Sequence[float], snr_db: float = 0.0) -> list[float]:
    """:func:`band_snr_db` from the bands' power shares of the signal and the noise
    (:func:`band_power_fractions`), for many pairs without a PSD each time."""
    if len(signal) != len(noise):  # zip would drop the unmatched bands silently
        raise ValueError(f"need one share per band for both, got {len(signal)} for the signal and {len(noise)} for the noise")
    return [float(snr_db + 10.0 * np.log10(max(s, 1e-30)) - 10.0 * np.log10(max(n, 1e-30)))
            for s, n in zip(signal, noise)]


# --------------------------------------------------------------------------------------------
# The noise-aware sampler (paper section 3.3)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class NoiseDraw:
    """One draw of the noise-aware scheme: a category and an SNR in dB."""

    category: str
    snr_db: float


@dataclass(frozen=True)
class NoiseAwareSampler:
    """The paper's noise draws: ``mu ~ Dir(alpha)``, category ~ ``Mult(mu)``, SNR ~ ``N(m, s)``.

    A fresh ``mu`` is drawn for every draw, so the marginal category frequencies are
    ``alpha / sum(alpha)``; larger ``sum(alpha)`` changes nothing in the marginal (it would only
    matter if ``mu`` were shared by a batch).

    Parameters
    ----------
    alpha : tuple of float
        Dirichlet concentrations, one per category (positive; default 1.0 each).
    snr_mean_db : float
        Mean SNR in dB (default 10).
    snr_std_db : float
        Standard deviation of the SNR in dB (>= 0; default 10).
    categories : tuple of str or None
        Subset of :data:`NOISE_CATEGORIES` to draw from (``alpha`` then has one entry per
        element); ``None`` means all seven.
    """

    alpha: tuple[float, ...] = (1.0,) * len(NOISE_CATEGORIES)
    snr_mean_db: float = 10.0
    snr_std_db: float = 10.0
    categories: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if isinstance(self.categories, str):  # tuple("street") would be its letters
            raise ValueError(f"categories must be a tuple of category names, e.g. ({self.categories!r},), "
                             f"got the string {self.categories!r}")
        cats = NOISE_CATEGORIES if self.categories is None else tuple(self.categories)
        if not cats:
            raise ValueError("categories is empty; pass None for all seven or a non-empty subset")
        for c in cats:
            check_category(c)
        if len(set(cats)) != len(cats):
            raise ValueError(f"categories contains duplicates: {cats}")
        try:
            alpha = tuple(float(a) for a in self.alpha)
        except (TypeError, ValueError):
            raise ValueError(f"alpha must be a sequence of positive numbers, "
                             f"got {self.alpha!r}") from None
        if len(alpha) != len(cats):
            raise ValueError(f"alpha has {len(alpha)} entries but there are {len(cats)} categories "
                             f"({', '.join(cats)}); give one concentration per category, e.g. "
                             f"alpha=(1.0,) * {len(cats)}")
        if not all(math.isfinite(a) and a > 0.0 for a in alpha):
            raise ValueError(f"alpha entries must be positive and finite, got {alpha}; "
                             f"use e.g. 1.0 for a uniform base distribution")
        for name in ("snr_mean_db", "snr_std_db"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                    or not math.isfinite(float(v)):
                raise ValueError(f"{name} must be a finite number of dB, got {v!r}")
        if self.snr_std_db < 0:
            raise ValueError(f"snr_std_db must be >= 0 dB, got {self.snr_std_db}")
        # As generate's --snr and --snr-std: beyond these a draw would fail mix_at_snr at random.
        if not SNR_RANGE_DB[0] <= self.snr_mean_db <= SNR_RANGE_DB[1] or self.snr_std_db > SNR_STD_MAX_DB:
            raise ValueError(f"the noise-aware sampler's SNR distribution must have its mean in "
                             f"[{SNR_RANGE_DB[0]:g}, {SNR_RANGE_DB[1]:g}] dB and its spread in [0, {SNR_STD_MAX_DB:g}] dB, got "
                             f"N({self.snr_mean_db:g}, {self.snr_std_db:g}) dB")
        object.__setattr__(self, "alpha", alpha)
        object.__setattr__(self, "categories", cats if self.categories is not None else None)
        object.__setattr__(self, "snr_mean_db", float(self.snr_mean_db))
        object.__setattr__(self, "snr_std_db", float(self.snr_std_db))

    @property
    def category_names(self) -> tuple[str, ...]:
        """The categories drawn from, in order matching :attr:`alpha`."""
        return NOISE_CATEGORIES if self.categories is None else self.categories

    @property
    def expected_frequencies(self) -> np.ndarray:
        """Marginal category probabilities ``alpha / sum(alpha)``, shape ``(K,)``."""
        a = np.asarray(self.alpha)
        return a / a.sum()

    def sample(self, rng: np.random.Generator) -> NoiseDraw:
        """One draw: a fresh ``mu ~ Dir(alpha)``, a category ~ ``Mult(1, mu)``, an SNR in dB."""
        _check_rng(rng)
        mu = rng.dirichlet(self.alpha)
        k = int(np.searchsorted(np.cumsum(mu), rng.random(), side="right"))
        k = min(k, len(mu) - 1)  # guard against cumsum rounding just below 1
        snr = float(rng.normal(self.snr_mean_db, self.snr_std_db))
        return NoiseDraw(self.category_names[k], snr)

    def sample_many(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` independent draws at once (same distribution as :meth:`sample`).

        Returns
        -------
        categories : np.ndarray of str, shape (n,)
        snr_db : np.ndarray of float64, shape (n,)
        """
        n = _check_count(n, "n")
        _check_rng(rng)
        mu = rng.dirichlet(self.alpha, size=n)  # (n, K)
        u = rng.random((n, 1))
        k = np.minimum(np.sum(np.cumsum(mu, axis=1) <= u, axis=1), len(self.alpha) - 1)
        snr = rng.normal(self.snr_mean_db, self.snr_std_db, size=n)
        return np.asarray(self.category_names)[k], snr

    def corrupt(self, clip: np.ndarray, bank: NoiseBank,
                rng: np.random.Generator) -> tuple[np.ndarray, NoiseDraw]:
        """Draw a category and SNR, cut a noise segment of the clip's length, and mix.

        Parameters
        ----------
        clip : np.ndarray, shape (n,)
            Clean clip at ``bank.sample_rate``.
        bank : NoiseBank
            Must hold every category this sampler can draw.
        rng : np.random.Generator

        Returns
        -------
        mixture : np.ndarray, float32, shape (n,)
        draw : NoiseDraw
        """
        x = _as_audio(clip, "clip")
        if not isinstance(bank, NoiseBank):
            raise ValueError(  # noqa: TRY004 - every bad argument here is a ValueError (the module's documented contract)
                f"bank must be a NoiseBank, got {type(bank).__name__}")
        missing = [c for c in self.category_names if c not in bank.categories]
        if missing:
            raise ValueError(f"the bank lacks categories this sampler draws: {', '.join(missing)}; "
                             f"build it with NoiseBank.synthetic or NoiseBank.from_demand, or "
                             f"restrict the sampler's categories")
        draw = self.sample(rng)
        noise = bank.segment(draw.category, x.size, rng)
        mixture, _ = mix_at_snr(x, noise, draw.snr_db)
        return mixture, draw
