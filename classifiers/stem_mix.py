"""Stem re-mixing augmentations: one sound source of the robot mixed back in, louder or quieter.

A microphone placed elsewhere on the robot hears its sources in another balance. The phone on
the top plate, 0.15 m from the motors and 0.35 m from both contacts, hears the motors about
13 dB and the right wheel about 14 dB louder against the left wheel than the shotgun, which is
aimed at the left wheel from 0.15 m and hears the right one from 0.40 m, off axis
(``terrain_gym.audio.microphones``). A model trained on one placement leans on that balance.
These augmentations teach it not to:

- ``--ego-noise``: the ``motors`` stem (the robot's ego-noise);
- ``--wheel-balance``: a ``left-wheel`` or ``right-wheel`` stem (the balance of the two wheels).

A stem (``terrain-gym render-traces --sources ...``) is the same drives through the same
microphone with the other sources silent, as if that source were recorded alone. It is added
to each clip scaled so that its source comes out ``U(lo, hi)`` dB louder, on a share of the
clips. The chain of the shotgun is linear, so clip + (g - 1) stem is the clip with that source g
times louder, up to the 16-bit rounding and the shotgun's self-noise (-96 dBFS).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from terrain_gym.audio.microphones import RANDOM_MICROPHONE, microphone_spec
from terrain_gym.dataset.shards import DatasetError, read_manifest, read_shard, shard_paths, stack_clips

STEM_MIX_PROBABILITY = 0.8
"""Default share of the training clips whose source is re-levelled, per stem (``--stem-share``):
that of session 16's best ego-noise probe (0.5 for 8 epochs gave 65.1 % on the phone, 0.8 for 16
epochs 72.3 %; share and epochs not separated). Session 17, from scratch: 1.0 with
``--treble-rolloff 1`` is better on the phone, 86.3 % against 82.1 % at 0.8 with roll-off 0.8
(the motors' stem alone; with the right wheel's too, 85.6 % against 78.2 %)."""

STEM_OPTIONS: dict[str, tuple[str, ...]] = {"--ego-noise": ("motors",), "--wheel-balance": ("left-wheel", "right-wheel")}
"""The training option that mixes a stem back in, and the stems it takes."""


def check_stem(data: str | Path, stem: str | Path, option: str = "--ego-noise") -> None:
    """Refuse a stem that is not a stem of ``data`` (same drives, clips and microphone) that
    ``option`` takes (:data:`STEM_OPTIONS`)."""
    kinds = STEM_OPTIONS[option]
    dm = read_manifest(data)
    make = f"`terrain-gym render-traces --data {data} --out STEM --sources {kinds[-1]}`"
    if not (Path(stem) / "manifest.json").is_file():  # read_manifest's advice (generate) would not make a stem
        raise DatasetError(f"{option} {stem}: not a rendered dataset (no manifest.json); make the stem with {make}")
    sm = read_manifest(stem)
    dp, sp = dm["parameters"], sm["parameters"]
    if sp.get("sources", "all") not in kinds:
        raise DatasetError(f"{stem} is not a {' or '.join(kinds)} stem (its sources: {sp.get('sources', 'all')}), "
                           f"which {option} takes; make one with {make}")
    if dp.get("sources", "all") != "all":
        raise DatasetError(f"{data} is itself a {dp['sources']} stem; train on a full rendering")
    for key in ("mic", "clip_ms", "seed", "bank"):
        if dp.get(key) != sp.get(key):
            raise DatasetError(f"{stem} was rendered with {key} {sp.get(key)!r}, {data} with {dp.get(key)!r}: "
                               f"render the stem from {data}")
    mic = dp.get("mic")
    spec = None if mic == RANDOM_MICROPHONE else microphone_spec(mic)
    if spec is None or spec.agc or spec.clip_drive > 0:
        raise DatasetError(f"{data} was recorded with the {mic} microphone, whose chain may level or clip its input "
                           "(AGC, soft clipping): a stem added to its clips would not be its source made louder; "
                           "use a dataset of a linear microphone (the shotgun)")
    traces = lambda m: [(e["name"], e["split"], e["n_clips"], m["files"][e["trace"]]["sha256"])  # noqa: E731
                        for e in m["episodes"]]
    if traces(dm) != traces(sm):
        raise DatasetError(f"{stem} holds other drives than {data} (episodes, clips or traces differ): "
                           f"render the stem from {data}")


class StemMix:
    """A stem of one split, and its mixing into clips (see the module docstring).

    Parameters
    ----------
    data, stem : the training dataset and its stem (checked by :func:`check_stem`).
    split : the split whose clips are mixed (the stem's shards are read in the same episode order).
    level_db : ``(lo, hi)``, the range of the source's new level against its recorded one.
    option : the training option it serves (:data:`STEM_OPTIONS`), for the checks and messages.
    share : the share of the clips it is mixed into.
    """

    def __init__(self, data: str | Path, stem: str | Path, split: str, level_db: tuple[float, float],
                 option: str = "--ego-noise", share: float = STEM_MIX_PROBABILITY) -> None:
        lo, hi = level_db
        if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
            raise ValueError(f"{option}-db must be two finite numbers LO <= HI, got {lo} {hi}")
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"--stem-share is a share of the clips, in [0, 1], got {share}")
        check_stem(data, stem, option)
        self.level_db = (float(lo), float(hi))
        self.share = float(share)
        self.audio = [read_shard(path, sha)["audio"] for path, sha in shard_paths(stem, split)]

    def mix(self, audio: torch.Tensor, keys: np.ndarray, generator: torch.Generator | None) -> torch.Tensor:
        """``audio`` ``(U, samples)`` float32 of the clips ``keys`` ``(U, 2)`` (episode, clip), with
        the stem's source re-levelled on a ``share`` of them (``generator`` None: torch's global one)."""
        n = len(keys)
        lo, hi = self.level_db
        level = lo + (hi - lo) * torch.rand(n, 1, generator=generator)
        on = (torch.rand(n, 1, generator=generator) < self.share).float()
        stem = torch.from_numpy(stack_clips(self.audio, keys))
        return audio + on * (10.0 ** (level / 20.0) - 1.0) * stem
