"""The paper's spectrogram front end (Valada & Burgard 2017, section 3.1), in torch.

``log_spectrogram`` is a pure, batched function: Hamming window of ``N_f = 2048`` samples
(``w[n] = 0.54 - 0.46 cos(2 pi n / (M - 1))``, the symmetric window), 50 % overlap, no padding,
``S_log = 20 log10 |X|``, and the lower 512 of the 1024 Fourier coefficients (0 to 11 kHz at
44.1 kHz). :class:`FrontEnd` adds the two normalisations: by the clip's maximum and
subtraction of the dataset's mean spectrum, stored as a buffer with the model.

"Normalise by the maximum" has two readings, selected by ``FrontEndConfig.normalisation``:

- ``"peak_db"`` (default): ``|X| / max |X|`` before the logarithm, i.e. ``S_log - max S_log``,
  scaled by :data:`PEAK_DB_SCALE`. A pure shift in dB, so the features do not depend on the
  recording level.
- ``"ratio"``: ``S_log / max S_log`` literally, on dB values. Measured on our 1 h dataset
  this is ill-conditioned: clip peaks lie between -17 and +49 dB, so the divisor passes
  near 0 dB (1 % of the training clips reach normalised values below -7, the worst -316) and
  the scale of the features changes with the level; DCNN-ST trained on it reached 62 % val.
  Kept for checkpoints written before the option existed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable, Iterable, NamedTuple

import torch
from torch import nn

from terrain_gym.arguments import check_whole

LOG_FLOOR = 1e-10
"""Added to |X| before the logarithm (-200 dB): a digital-silence bin would otherwise be -inf."""

PEAK_DB_SCALE = 10.0
"""dB per unit of the ``peak_db`` features: after the mean subtraction they have a standard
deviation of about 0.8 on our data (measured), O(1) as the Xavier initialisation assumes."""

PEAK_DB_FLOOR = -120.0
"""``peak_db`` values are clamped here (dB under the clip's peak): below 16-bit quantisation
noise, so only digital silence (-200 dB bins) is affected, and it cannot dominate a batch."""

NORMALISATIONS = ("peak_db", "ratio")


@dataclass(frozen=True)
class FrontEndConfig:
    """Spectrogram settings (defaults: the paper's, for 200 ms clips at 44.1 kHz)."""

    sample_rate: int = 44_100
    clip_samples: int = 8_820
    n_fft: int = 2_048
    hop: int = 1_024
    n_bins: int = 512
    normalisation: str = "peak_db"  # see the module docstring

    def __post_init__(self) -> None:
        for name in ("sample_rate", "clip_samples", "n_fft", "hop", "n_bins"):
            check_whole(getattr(self, name), f"FrontEndConfig.{name}", 1)  # a hop of 0 divides by zero
        if self.normalisation not in NORMALISATIONS:
            raise ValueError(f"normalisation must be one of {NORMALISATIONS}, got {self.normalisation!r}")
        if self.clip_samples < self.n_fft:
            raise ValueError(f"a clip of {self.clip_samples} samples is shorter than the {self.n_fft}-point window")
        if not 0 < self.n_bins <= self.n_fft // 2:
            raise ValueError(f"n_bins must be in [1, {self.n_fft // 2}], got {self.n_bins}")

    @property
    def n_frames(self) -> int:
        return 1 + (self.clip_samples - self.n_fft) // self.hop

    @property
    def clip_ms(self) -> float:
        return 1000.0 * self.clip_samples / self.sample_rate

    def as_dict(self) -> dict[str, int | str]:
        return asdict(self)


def log_spectrogram(audio: torch.Tensor, config: FrontEndConfig = FrontEndConfig(),
                    window: torch.Tensor | None = None) -> torch.Tensor:
    """``20 log10 |STFT|`` of clips, lower ``n_bins`` coefficients.

    Parameters
    ----------
    audio : ``(..., clip_samples)`` float tensor.

    Returns
    -------
    ``(..., n_bins, n_frames)`` tensor (frequency bins as rows, frames as columns).

    ``window`` may pass a precomputed Hamming window (the front end keeps one: streaming
    classification calls this once per 200 ms clip).
    """
    if not (isinstance(audio, torch.Tensor) and audio.is_floating_point()):
        kind = (f"a {audio.dtype} tensor" if isinstance(audio, torch.Tensor)
                else f"{type(audio).__module__}.{type(audio).__name__}")
        raise TypeError(f"the front end takes a floating-point torch.Tensor of audio in [-1, 1], shape "
                        f"(..., clip_samples), got {kind}; convert it, e.g. torch.from_numpy(x).float() "
                        "(16-bit samples: divide by 32768)")
    if audio.ndim == 0 or audio.shape[-1] != config.clip_samples:
        raise ValueError(f"expected clips of {config.clip_samples} samples, got shape {tuple(audio.shape)}")
    if audio.numel() == 0:  # an empty batch: torch's FFT fails on it
        return audio.new_empty((*audio.shape[:-1], config.n_bins, config.n_frames))
    if window is None or window.dtype != audio.dtype or window.device != audio.device:
        window = torch.hamming_window(config.n_fft, periodic=False, dtype=audio.dtype, device=audio.device)
    frames = audio.unfold(-1, config.n_fft, config.hop)  # (..., n_frames, n_fft)
    spectrum = torch.fft.rfft(frames * window, dim=-1)[..., : config.n_bins]
    return (20.0 * torch.log10(spectrum.abs() + LOG_FLOOR)).transpose(-1, -2)


def normalise_by_max(spectrogram: torch.Tensor) -> torch.Tensor:
    """``S / max S`` per clip (over bins and frames), as the paper writes it.

    The maximum is taken in magnitude and floored at 1e-6 so that a near-silent clip, whose
    log spectrum is all negative, is scaled rather than flipped or divided by zero.
    """
    peak = spectrogram.amax(dim=(-2, -1), keepdim=True).abs().clamp_min(1e-6)
    return spectrogram / peak


def normalise_to_peak_db(spectrogram: torch.Tensor) -> torch.Tensor:
    """``(S_log - max S_log) / PEAK_DB_SCALE`` per clip, floored at ``PEAK_DB_FLOOR``: the log of
    ``|X| / max |X|`` (the ``peak_db`` reading of the paper's max normalisation)."""
    rel = spectrogram - spectrogram.amax(dim=(-2, -1), keepdim=True)
    return rel.clamp_min(PEAK_DB_FLOOR) / PEAK_DB_SCALE


class FeatureMoments(NamedTuple):
    """Per-bin mean and standard deviation of normalised log-spectrum features, over ``clips``
    clips of ``frames`` spectrogram frames in all (:meth:`FrontEnd.feature_moments`)."""

    mean: torch.Tensor
    std: torch.Tensor
    clips: int
    frames: int


class FrontEnd(nn.Module):
    """Spectrogram, max normalisation and mean-spectrum subtraction.

    ``forward`` maps ``(..., clip_samples)`` audio to ``(..., n_bins, n_frames)`` features; the
    dataset mean spectrum (``(n_bins,)``, a buffer saved with the model) is set by
    :meth:`fit_mean`.
    """

    # Buffers (register_buffer), typed here: nn.Module's __getattr__ types them Tensor | Module.
    mean_spectrum: torch.Tensor
    feature_scale: torch.Tensor
    window: torch.Tensor

    def __init__(self, config: FrontEndConfig = FrontEndConfig()) -> None:
        super().__init__()
        self.config = config
        self.register_buffer("mean_spectrum", torch.zeros(config.n_bins))
        # Per-bin gain after the mean subtraction: ones from training, set by a microphone
        # adaptation (classifiers.adapt); x * 1.0 is x exactly, so an unadapted model is unchanged.
        self.register_buffer("feature_scale", torch.ones(config.n_bins))
        # Not saved with the model: it follows from the configuration.
        self.register_buffer("window", torch.hamming_window(config.n_fft, periodic=False), persistent=False)

    def normalised(self, audio: torch.Tensor, augment: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
        """Max-normalised log spectrogram; ``augment`` (training) acts on the dB values first."""
        return self.normalise_log(log_spectrogram(audio, self.config, self.window), augment)

    def from_log_spectrogram(self, spec: torch.Tensor,
                             augment: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
        """The model's input from precomputed :func:`log_spectrogram` output (training caches it)."""
        return self.standardised(self.normalise_log(spec, augment))

    def normalise_log(self, spec: torch.Tensor, augment: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
        if augment is not None:
            spec = augment(spec.reshape(-1, *spec.shape[-2:])).reshape(spec.shape)
        if self.config.normalisation == "ratio":
            return normalise_by_max(spec)
        return normalise_to_peak_db(spec)

    def standardised(self, normalised: torch.Tensor) -> torch.Tensor:
        """The model's input from :meth:`normalised` features: the mean spectrum subtracted, and
        each bin scaled by ``feature_scale`` (ones unless adapted to another microphone)."""
        return (normalised - self.mean_spectrum[:, None]) * self.feature_scale[:, None]

    def forward(self, audio: torch.Tensor, augment: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
        return self.standardised(self.normalised(audio, augment))

    @torch.no_grad()
    def feature_moments(self, batches: Iterable[torch.Tensor]) -> FeatureMoments:
        """Each bin's mean and standard deviation of :meth:`normalised` over ``batches`` of audio
        (summed in float64), and how many clips and frames they hold.

        Each batch is a floating-point tensor ``(..., clip_samples)``: clips ``(B, clip_samples)``,
        windows ``(B, W, clip_samples)`` (the loader's ``window=``; each of their clips counts), or
        one clip; integer samples are refused, as :meth:`forward` refuses them."""
        total = torch.zeros(self.config.n_bins, dtype=torch.float64)
        squares, clips, frames = total.clone(), 0, 0
        for audio in batches:
            if isinstance(audio, torch.Tensor) and audio.is_floating_point():  # others: log_spectrogram says what to do
                audio = audio.to(torch.float32)
            s = self.normalised(audio).to(torch.float64)
            s = s.reshape(-1, *s.shape[-2:])  # (clips, bins, frames): windows and a lone clip summed (0, 2) wrongly
            total += s.sum(dim=(0, 2))
            squares += (s**2).sum(dim=(0, 2))
            clips += s.shape[0]
            frames += s.shape[0] * s.shape[2]
        mean = total / max(frames, 1)
        std = (squares / max(frames, 1) - mean**2).clamp_min(0.0).sqrt()
        return FeatureMoments(mean.float(), std.float(), clips, frames)

    def fit_mean(self, batches: Iterable[torch.Tensor]) -> torch.Tensor:
        """Set the mean spectrum to the average normalised spectrum over ``batches`` of audio
        (each ``(..., clip_samples)``, as :meth:`feature_moments` takes them)."""
        moments = self.feature_moments(batches)
        if moments.clips == 0:
            raise ValueError("fit_mean needs at least one clip")
        if not torch.all(torch.isfinite(moments.mean)):  # the mean is saved with the model: keep NaN out of it
            raise ValueError("fit_mean: the clips contain NaN or infinite samples; check the training audio")
        self.mean_spectrum.copy_(moments.mean.to(self.mean_spectrum.dtype))  # a buffer: no gradient to track
        return self.mean_spectrum
