"""The paper's training augmentations (section 3.1), on log spectrograms, seeded.

Applied to ``S_log`` (dB) before the max normalisation: random volume gain (a constant dB
offset; the default ``peak_db`` normalisation subtracts the clip's maximum, so it takes the
gain out again: the gain changes only ``ratio``-normalised features), random equalisation (a
smooth random curve over frequency), frequency offsets (a shift of a few bins), time offsets
(a shift of one frame; both shifts repeat the edge bin or frame into the gap, as the paper's
affine shift does, since 0.21.0: before, they wrapped around) and time stretching (resampling
the time axis by 0.9-1.1, which also covers tempo changes). Optionally a random treble roll-off
(``rolloff_probability``): a Butterworth low-pass's response, the equalisation of a duller
microphone chain (a phone's capsule and anti-aliasing filter), which the +-3 dB curve cannot
reach.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from terrain_gym.arguments import check_number


@dataclass(frozen=True)
class AugmentConfig:
    """Ranges of the augmentations (each drawn uniformly per clip). Ours: the paper (3.1) names
    the augmentations, not their ranges."""

    gain_db: float = 6.0          # volume gain within +-6 dB
    eq_db: float = 3.0            # equalisation curve within +-3 dB (4 control points)
    freq_shift_bins: int = 4      # +-4 bins = +-86 Hz at 21.5 Hz a bin
    time_shift_frames: int = 1    # +-1 frame = +-23 ms
    stretch: float = 0.1          # time stretch factor within 1 +- 0.1
    rolloff_probability: float = 0.0  # share of clips given a treble roll-off (0: off, the paper's set)
    rolloff_hz: tuple[float, float] = (4000.0, 16000.0)  # its corner, log-uniform: phone capsules to studio mics
    rolloff_order: tuple[float, float] = (1.0, 4.0)  # its order, uniform: 6 to 24 dB an octave
    bin_hz: float = 44100 / 2048  # the spectrogram's bin spacing (the paper's front end)

    def __post_init__(self) -> None:
        def number(name: str, value: object, low: float, high: float) -> None:
            check_number(value, f"AugmentConfig.{name}", low, high)
        number("gain_db", self.gain_db, 0.0, 60.0)
        number("eq_db", self.eq_db, 0.0, 60.0)
        number("freq_shift_bins", self.freq_shift_bins, 0.0, 1e6)
        number("time_shift_frames", self.time_shift_frames, 0.0, 1e6)
        number("stretch", self.stretch, 0.0, 0.9)  # a factor 1 - 1 would divide by zero, below it run backwards
        number("rolloff_probability", self.rolloff_probability, 0.0, 1.0)
        number("bin_hz", self.bin_hz, 1e-6, 1e6)
        for name, (low, high), least in (("rolloff_hz", self.rolloff_hz, 1.0), ("rolloff_order", self.rolloff_order, 0.5)):
            number(f"{name}[0]", low, least, 1e6)
            number(f"{name}[1]", high, low, 1e6)


def augment_log_spectrogram(spec: torch.Tensor, generator: torch.Generator,
                            config: AugmentConfig = AugmentConfig()) -> torch.Tensor:
    """Augment a batch of log spectrograms ``(B, bins, frames)`` (dB); returns the same shape."""
    if not isinstance(spec, torch.Tensor) or spec.ndim != 3:
        raise ValueError(f"expected a batch of log spectrograms, a tensor of shape (batch, bins, frames), got "
                         f"{tuple(spec.shape) if isinstance(spec, torch.Tensor) else type(spec).__name__}")
    if not isinstance(generator, torch.Generator):
        raise TypeError(f"generator must be a torch.Generator (e.g. torch.Generator().manual_seed(0)), "
                        f"got {type(generator).__name__}")
    b, bins, frames = spec.shape
    u = lambda *shape: torch.rand(*shape, generator=generator) * 2 - 1  # noqa: E731  U(-1, 1)
    out = spec + config.gain_db * u(b, 1, 1)
    knots = config.eq_db * u(b, 1, 4)
    curve = F.interpolate(knots, size=bins, mode="linear", align_corners=True)  # (B, 1, bins)
    out = out + curve.transpose(1, 2)
    shifts = torch.round(u(b) * config.freq_shift_bins).long()
    tshifts = torch.round(u(b) * config.time_shift_frames).long()
    stretch = 1.0 + config.stretch * u(b)
    # Shifts as one gather, out[i, f, t] <- out[i, f - s_i, t - r_i], the edge bin or frame repeated
    # into the gap: the paper's affine shift (3.1), not a roll (which put 11 kHz at DC, the last frame first).
    fidx = (torch.arange(bins)[None, :] - shifts[:, None]).clamp(0, bins - 1)  # (B, bins)
    out = out.gather(1, fidx[:, :, None].expand(b, bins, frames))
    tidx = (torch.arange(frames)[None, :] - tshifts[:, None]).clamp(0, frames - 1)  # (B, frames)
    # Stretch: read the frames at t / factor (linear interpolation, clamped at the ends).
    base = torch.arange(frames, dtype=torch.float32)
    t = ((base[None, :] - (frames - 1) / 2) / stretch[:, None] + (frames - 1) / 2).clamp(0, frames - 1)
    lo = t.floor().long()
    hi = (lo + 1).clamp(max=frames - 1)
    w = (t - lo.float())[:, None, :]  # (B, 1, frames)
    lo_src = tidx.gather(1, lo)[:, None, :].expand(b, bins, frames)  # shifted-then-stretched frame index
    hi_src = tidx.gather(1, hi)[:, None, :].expand(b, bins, frames)
    out = out.gather(2, lo_src) * (1 - w) + out.gather(2, hi_src) * w
    if config.rolloff_probability > 0:  # drawn only when on: the paper's set keeps its random stream
        out = out + treble_rolloff_db(b, bins, generator, config)[:, :, None]
    return out


def treble_rolloff_db(n: int, bins: int, generator: torch.Generator, config: AugmentConfig) -> torch.Tensor:
    """Random treble roll-offs ``(n, bins)`` in dB: ``-10 log10(1 + (f / f_c)^(2 k))``, the gain of
    a Butterworth low-pass of order ``k`` and corner ``f_c``, on ``rolloff_probability`` of the
    rows (0 dB on the others)."""
    lo, hi = config.rolloff_hz
    corner = lo * (hi / lo) ** torch.rand(n, 1, generator=generator)
    order = config.rolloff_order[0] + (config.rolloff_order[1] - config.rolloff_order[0]) * torch.rand(n, 1, generator=generator)
    on = (torch.rand(n, 1, generator=generator) < config.rolloff_probability).float()
    hz = torch.arange(bins) * config.bin_hz  # bin k lies at k f_s / N_f
    return on * -10.0 * torch.log10(1.0 + (hz[None, :] / corner) ** (2.0 * order))
