"""Can a shotgun-trained classifier hear through the phone once its front end is matched to the
phone's unlabelled audio? (one-off measurement, README "Across microphones")

A fixed linear microphone response adds a constant to every frequency bin of the log spectrum,
which the front end's mean subtraction could absorb if the mean came from the new microphone.
This re-estimates, from the target rendering's *training* split (its audio only, never its
labels), either the per-bin mean of the normalised log spectrum (``--match mean``) or its mean
and standard deviation (``--match meanstd``, a diagonal moment matching), maps the target's
features onto the source's moments, and scores the target's test split. The classifier is not
retrained.

    terrain-gym generate --out ds --hours 0.6 --seed 35 --workers 2
    terrain-gym render-traces --data ds --out ds-phone --mic phone --workers 2
    python docs/experiments/phone_moment_matching.py --checkpoint clean --source ds --target ds-phone

Session 35, acoustic model 0.4, on those 40 episodes (test split: 4 episodes a class, 1,061
windows): the shipped clean model hears the phone at 52.7 % (97.2 % on the shotgun); with the
phone's mean 72.2 %, with its mean and spread 75.7 % (within one terrain 75.7 and 79.0 %).
The mic-robust model falls from 89.4 % to 84.1 % with it (its training audio is not the
shotgun's, so the source moments are the wrong ones for it). So the phone's fixed response is
about half of what breaks the transfer; the placement (the motors and the right wheel louder,
which add to the spectrum rather than scale it) is not undone by per-bin statistics.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from classifiers.checkpoint import load_checkpoint
from classifiers.frontend import FrontEnd
from classifiers.metrics import predict_windows
from classifiers.train import WindowSet

MIN_SPEED_MPS = 0.1  # the clips training and evaluation score


@torch.no_grad()
def moments(frontend: FrontEnd, data: str, window: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-bin mean and standard deviation of the normalised log spectrum over ``data``'s
    training split (the last clip of each window, as the training's mean spectrum is fitted)."""
    windows = WindowSet(data, "train", window, MIN_SPEED_MPS)
    total = torch.zeros(frontend.config.n_bins, dtype=torch.float64)
    squares, count = total.clone(), 0
    for start in range(0, len(windows), 512):
        audio = windows.batch(np.arange(start, min(start + 512, len(windows))))[0][:, -1]
        x = frontend.normalised(audio).to(torch.float64)
        total += x.sum(dim=(0, 2))
        squares += (x**2).sum(dim=(0, 2))
        count += x.shape[0] * x.shape[2]
    mean = total / count
    return mean.float(), (squares / count - mean**2).clamp_min(1e-12).sqrt().float()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", default="clean", help="a checkpoint or a shipped model's name")
    parser.add_argument("--source", required=True, help="a dataset heard through the training microphone")
    parser.add_argument("--target", required=True, help="the same kind of dataset heard through another microphone")
    parser.add_argument("--match", choices=("mean", "meanstd"), default="meanstd")
    args = parser.parse_args()

    loaded = load_checkpoint(args.checkpoint)
    frontend, model = loaded.frontend, loaded.model
    window = model.config.window if model.config.lstm else 1
    source_mean, source_std = moments(frontend, args.source, window)
    target_mean, target_std = moments(frontend, args.target, window)
    test = WindowSet(args.target, "test", window, MIN_SPEED_MPS)
    labels, inside = np.asarray(test.window_labels), np.asarray(test.within_terrain)

    def score(name: str) -> None:
        predicted = np.asarray(predict_windows(model, frontend, test))
        print(f"{name}: {100 * np.mean(predicted == labels):.2f} % over all {len(labels)} test windows, "
              f"{100 * np.mean(predicted[inside] == labels[inside]):.2f} % within one terrain")

    score(f"{args.checkpoint} on {args.target}")
    plain = frontend.normalise_log
    scale = source_std / target_std if args.match == "meanstd" else torch.ones_like(source_std)

    def matched(spec: torch.Tensor, augment: object = None) -> torch.Tensor:
        return (plain(spec, augment) - target_mean[:, None]) * scale[:, None] + source_mean[:, None]  # type: ignore[arg-type]

    frontend.normalise_log = matched  # type: ignore[method-assign]
    score(f"the same, matched to {args.target}'s {args.match}")


if __name__ == "__main__":
    main()
