"""Which frequency bands of ambient noise hurt a classifier? (one-off measurement, README "Ambient noise")

Mixes band-limited Gaussian noise, or a stand-in category, into every test clip at 10, 0 and
-10 dB exactly as ``evaluate-classifier --snr-grid`` does (per clip, digitally) and prints the
accuracy over all test windows. Bands: ``lp:F`` (below F Hz), ``hp:F`` (above), ``bp:A-B``;
any other word is a noise category of :func:`terrain_gym.audio.noise.synthesize`.

    python docs/experiments/noise_band_probe.py --data DIR --checkpoint M lp:200 bp:2000-5000 nature
"""

from __future__ import annotations

import argparse

import numpy as np
import scipy.signal as sps
import torch

from classifiers.checkpoint import load_checkpoint
from classifiers.metrics import predict_windows
from classifiers.train import WindowSet
from terrain_gym.audio import SAMPLE_RATE
from terrain_gym.audio.noise import mix_at_snr, synthesize

SECONDS = 30.0  # noise recording length, as the grid's bank


def band_noise(spec: str, rng: np.random.Generator) -> np.ndarray:
    kind, _, arg = spec.partition(":")
    n = int(SECONDS * SAMPLE_RATE)
    if kind not in ("lp", "hp", "bp"):
        return synthesize(spec, n, rng)
    x = rng.standard_normal(n)
    lo, hi = {"lp": (None, arg), "hp": (arg, None), "bp": tuple(arg.split("-"))}[kind]
    if hi:
        x = sps.sosfilt(sps.butter(4, float(hi), fs=SAMPLE_RATE, output="sos"), x)
    if lo:
        x = sps.sosfilt(sps.butter(4, float(lo), btype="high", fs=SAMPLE_RATE, output="sos"), x)
    return x.astype(np.float32)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("noises", nargs="+")
    args = ap.parse_args()
    torch.set_num_threads(2)
    loaded = load_checkpoint(args.checkpoint)
    test = WindowSet(args.data, "test", loaded.model.config.window, 0.1)
    truth = test.window_labels
    clean = predict_windows(loaded.model, loaded.frontend, test)
    print(f"clean {np.mean(clean == truth):.3f} ({len(truth)} windows); columns: 10, 0, -10 dB")
    for spec in args.noises:
        noise = band_noise(spec, np.random.default_rng(7))
        row = []
        for snr in (10.0, 0.0, -10.0):
            rng = np.random.default_rng(1)

            def corrupt(audio: torch.Tensor, snr: float = snr, rng: np.random.Generator = rng) -> torch.Tensor:
                flat = audio.reshape(-1, audio.shape[-1]).numpy()
                starts = rng.integers(0, len(noise) - flat.shape[1], len(flat))
                mixed = [mix_at_snr(c, noise[s : s + len(c)], snr)[0] for c, s in zip(flat, starts)]
                return torch.from_numpy(np.stack(mixed).astype(np.float32)).reshape(audio.shape)

            row.append(np.mean(predict_windows(loaded.model, loaded.frontend, test, corrupt) == truth))
        print(spec, " ".join(f"{a:.3f}" for a in row), flush=True)


if __name__ == "__main__":
    main()
