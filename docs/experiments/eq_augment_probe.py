"""Does strong random equalisation teach a shotgun-trained model to hear through the phone?
(one-off measurement, model card "Limitations")

Fine-tunes a clean checkpoint on shotgun audio alone with the paper's augmentations plus a
random equalisation curve on a log-frequency axis (``--knots`` points from 20 Hz to 11 kHz,
each uniform within +-``--eq-db``): the motors louder or quieter than the wheels, a brighter or
duller chain. Evaluate the result on a phone rendering of the same test split with
``terrain-gym evaluate-classifier --data PHONE_DIR``. Session 14: 57.5 % on the phone (the
clean model 55.1 %) at 93.3 % on the shotgun (98.2 %), so it is not the way to the target.

    python docs/experiments/eq_augment_probe.py --data data/clean-4h --init assets/models/dcnn_st_clean.pt \
        --out eq.pt --eq-db 12 --knots 8 --epochs 8 --lr 0.003
"""

from __future__ import annotations

import argparse

import torch
import torch.nn.functional as F

import classifiers.train as training
from classifiers.augment import augment_log_spectrogram
from classifiers.frontend import FrontEndConfig

FRONT_END = FrontEndConfig()
LOW_HZ = 20.0
HIGH_HZ = FRONT_END.n_bins * FRONT_END.sample_rate / FRONT_END.n_fft  # the top of the bins kept: 11 kHz


def log_frequency_eq(spec: torch.Tensor, generator: torch.Generator, eq_db: float, knots: int) -> torch.Tensor:
    """Add to each log spectrogram ``(B, bins, frames)`` (dB) a random curve, linear in log f."""
    b, bins, _ = spec.shape
    hz = (torch.arange(bins) + 0.5) * FRONT_END.sample_rate / FRONT_END.n_fft
    position = (torch.log(hz.clamp(min=LOW_HZ) / LOW_HZ) / torch.log(torch.tensor(HIGH_HZ / LOW_HZ))).clamp(0, 1)
    gains = (torch.rand(b, 1, knots, generator=generator) * 2 - 1) * eq_db
    grid = F.interpolate(gains, size=bins, mode="linear", align_corners=True)[:, 0]  # (B, bins) on log f
    return spec + grid[:, (position * (bins - 1)).round().long()][:, :, None]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="a shotgun-microphone dataset")
    parser.add_argument("--init", required=True, help="the clean checkpoint to fine-tune")
    parser.add_argument("--out", required=True)
    parser.add_argument("--eq-db", type=float, default=12.0)
    parser.add_argument("--knots", type=int, default=8)
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--lr", type=float, default=0.003)
    args = parser.parse_args()

    def augment(spec: torch.Tensor, generator: torch.Generator, config: object = None) -> torch.Tensor:
        return log_frequency_eq(augment_log_spectrogram(spec, generator), generator, args.eq_db, args.knots)

    training.augment_log_spectrogram = augment  # the training loop's augmentation, for this run only
    training.train(training.TrainConfig(data=args.data, out=args.out, init=args.init, lr=args.lr,
                                        epochs=args.epochs, patience=args.epochs, run_length=16,
                                        clip_grad_norm=5.0, threads=2, seed=0))


if __name__ == "__main__":
    main()
