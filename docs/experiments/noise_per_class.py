"""Which classes does a classifier still hear through one noise at one SNR? (one-off measurement,
model card "Limitations")

Mixes a noise category into every test clip at ``--snr`` exactly as ``evaluate-classifier
--snr-grid --seed`` does (its noise bank and its draws, so the accuracy equals the grid's cell)
and prints each class's recall and the two classes it is most often heard as.

    python docs/experiments/noise_per_class.py --data DIR --checkpoint M --noise white --snr -10
"""

from __future__ import annotations

import argparse

import numpy as np

from classifiers.checkpoint import load_checkpoint
from classifiers.evaluate import snr_grid_corruptor
from classifiers.metrics import predict_windows
from classifiers.train import WindowSet
from terrain_gym.audio.noise import NoiseBank
from terrain_gym.terrains import TERRAIN_NAMES


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="generated dataset (its test split)")
    parser.add_argument("--checkpoint", required=True, help="DCNN-ST checkpoint")
    parser.add_argument("--noise", default="white", help="noise category")
    parser.add_argument("--snr", type=float, default=-10.0, help="SNR, dB")
    parser.add_argument("--seed", type=int, default=0, help="the grid's noise seed")
    args = parser.parse_args()
    loaded = load_checkpoint(args.checkpoint)
    test = WindowSet(args.data, "test", loaded.model.config.window, 0.1)
    corrupt = snr_grid_corruptor(NoiseBank.evaluation(args.seed), args.noise, args.snr, args.seed)
    predicted = predict_windows(loaded.model, loaded.frontend, test, corrupt)
    truth = test.window_labels
    print(f"{args.noise} at {args.snr:g} dB: accuracy {100 * (predicted == truth).mean():.1f} %")
    for k, name in enumerate(TERRAIN_NAMES):
        heard = np.bincount(predicted[truth == k], minlength=len(TERRAIN_NAMES)) / max((truth == k).sum(), 1)
        first, second = np.argsort(heard)[::-1][:2]
        print(f"  {name:<18} recall {100 * heard[k]:5.1f} %; most heard as {TERRAIN_NAMES[first]} "
              f"({100 * heard[first]:.0f} %), then {TERRAIN_NAMES[second]} ({100 * heard[second]:.0f} %)")


if __name__ == "__main__":
    main()
