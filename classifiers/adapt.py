"""Adapting a trained classifier to another microphone from unlabelled audio.

A microphone's fixed frequency response (its band-pass, a duller capsule) adds a constant to
each bin of the log spectrum, and its dynamics (AGC, soft clipping) change each bin's spread.
:func:`adapt_to_microphone` measures each bin's mean and standard deviation of the normalised
log spectrum (:meth:`FrontEnd.normalised <classifiers.frontend.FrontEnd.normalised>`) over audio
heard through the microphone the model was trained on (``reference``) and through the new one
(``target``), and sets the front end's mean spectrum and ``feature_scale`` so that the target's
features have the reference's moments, bin by bin (a diagonal moment matching). The weights do
not change, and no label is read: of a generated dataset only the audio of clips that move
(the robot's odometry, as training's ``--min-speed`` does), of a folder of recordings (your own
drives through your own microphone) every clip that is not silent. So the target may be any
unlabelled drives over mixed terrains.

Measured (session 35, acoustic model 0.4, the shipped clean model; README "Across microphones"):
it undoes the phone's chain (band-pass, AGC, clipping: 55.2 -> 97.2 %, the shotgun's own 97.2 %)
but not its placement (the motors and the right wheel louder, which add to the spectrum rather
than scale it: 38.5 -> 77.5 %).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from classifiers.checkpoint import (
    is_torch_file,
    load_checkpoint,
    resolve_checkpoint,
    save_checkpoint,
)
from classifiers.frontend import FeatureMoments, FrontEnd
from terrain_gym.audio.wavio import SILENCE_RMS, read_audio
from terrain_gym.dataset.shards import (
    DEFAULT_MIN_SPEED_MPS,
    DatasetError,
    check_min_speed,
    clip_samples_of,
    manifest_id,
    moving_clips,
    read_manifest,
    read_shard,
    shard_paths,
)
from terrain_gym.fileio import sha256_of

MIN_STD = 1e-3
"""A bin whose features spread less than this (feature units, about 0.01 dB) is not rescaled:
digital silence or a bin the microphone removes entirely would give it an unbounded gain."""


Moments = FeatureMoments
"""Per-bin mean and standard deviation of the normalised features (:meth:`FrontEnd.feature_moments`)."""


SOUND_SUFFIXES = (".wav", ".flac", ".ogg", ".aiff", ".aif")
"""The recordings a folder of your own drives is read from (any rate and channel count)."""


def is_dataset(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a generated dataset's folder, finished or not (else: recordings)."""
    p = Path(path)
    return (p / "manifest.json").exists() or (p / "parameters.json").is_file() or (p / "shards").is_dir()


def _datasets_inside(root: Path) -> list[Path]:
    """The generated datasets in ``root``'s subfolders (a folder of recordings that holds them
    would read their recordings, of any microphone, as one)."""
    return sorted({p.parent for name in ("manifest.json", "parameters.json") for p in root.rglob(name)
                   if is_dataset(p.parent)})


def feature_moments(frontend: FrontEnd, data: str | os.PathLike[str], split: str | None = "train",
                    min_speed_mps: float = DEFAULT_MIN_SPEED_MPS) -> Moments:
    """Each bin's mean and standard deviation of ``frontend.normalised`` over ``data``: a generated
    dataset's ``split`` (None: all), its clips that move at ``min_speed_mps`` or faster, or a
    folder of recordings (every whole clip of every sound file in it and its subfolders, silent
    clips left out; ``split`` and the speed do not apply). Labels are not read."""
    return _moments(frontend, *_open(frontend, data, split, min_speed_mps)[:2])


def _open(frontend: FrontEnd, data: str | os.PathLike[str], split: str | None,
          min_speed_mps: float) -> tuple[Iterator[np.ndarray], str, dict[str, Any]]:
    """``data``'s clips to measure, the message for too few and what the record names it by, its
    folder checked now (before anything is read: a bad --target is said without first reading
    the whole --reference)."""
    if is_dataset(data):
        too_few = (f"{os.fspath(data)}: split {split or 'all'!r} has {{clips}} clip(s) moving at "
                   f"{min_speed_mps} m/s or faster; adapting needs more: generate more data, or lower --min-speed")
        clips = _dataset_clips(frontend, data, split, min_speed_mps)
        return clips, too_few, {"data": os.fspath(data), "data_manifest_id": manifest_id(data), "split": split or "all"}
    too_few = (f"{os.fspath(data)}: its recordings hold {{clips}} whole clip(s) that are not silent; "
               "adapting needs more: record longer drives")
    files = _recording_files(data)  # named by their content, as a DEMAND folder is
    named = {"recordings": os.fspath(data), "sha256": {p.relative_to(data).as_posix(): sha256_of(p) for p in files}}
    return _recording_clips(frontend, files), too_few, named


def _dataset_clips(frontend: FrontEnd, data: str | os.PathLike[str], split: str | None,
                   min_speed_mps: float) -> Iterator[np.ndarray]:
    manifest = read_manifest(data)
    if clip_samples_of(manifest) != frontend.config.clip_samples:
        ms = 1000.0 * clip_samples_of(manifest) / frontend.config.sample_rate
        raise ValueError(f"{data} holds {ms:g} ms clips; the classifier takes {frontend.config.clip_ms:g} ms clips: "
                         f"adapt it with data generated with --clip-ms {frontend.config.clip_ms:g}")
    paths = shard_paths(data, split)
    if not paths:
        raise DatasetError(f"{data}: split {split!r} has no episodes; give --split all, or another split")
    return _shard_clips(paths, min_speed_mps)


def _shard_clips(paths: list[tuple[Path, str]], min_speed_mps: float) -> Iterator[np.ndarray]:
    for path, sha in paths:
        shard = read_shard(path, sha)
        yield shard["audio"][moving_clips(shard["speed_mps"], min_speed_mps)] / np.float32(32768.0)


def _recording_files(folder: str | os.PathLike[str]) -> list[Path]:
    root = Path(folder)
    if not root.is_dir():
        raise ValueError(f"{os.fspath(folder)!r} is not a folder: give a generated dataset's folder or a folder of "
                         "recordings")
    inside = _datasets_inside(root)
    if inside:
        names = ", ".join(repr(os.fspath(p)) for p in inside[:3]) + (f" and {len(inside) - 3} more" if len(inside) > 3 else "")
        raise ValueError(f"{os.fspath(folder)!r} is not a dataset but holds {len(inside)} generated dataset(s) "
                         f"({names}): read as a folder of recordings it would take all their recordings as one "
                         "microphone's; give one dataset's folder")
    files = _sound_files(root)
    if not files:
        if (root.parent / "manifest.json").is_file():  # DIR/shards, DIR/episodes: a folder of a dataset
            raise ValueError(f"{os.fspath(folder)!r} is a folder inside the dataset {os.fspath(root.parent)!r} and "
                             f"holds no recordings; give the dataset's folder, {os.fspath(root.parent)!r}")
        raise ValueError(f"{os.fspath(folder)!r} holds neither a generated dataset (manifest.json) nor recordings "
                         f"({', '.join(SOUND_SUFFIXES)} files); give one of them")
    return files


def _recording_clips(frontend: FrontEnd, files: list[Path]) -> Iterator[np.ndarray]:
    n = frontend.config.clip_samples
    for path in files:
        audio = read_audio(path, frontend.config.sample_rate, allow_silent=True)
        clips = audio[: len(audio) // n * n].reshape(-1, n)
        yield clips[np.sqrt(np.mean(clips.astype(np.float64) ** 2, axis=1)) >= SILENCE_RMS]


def _sound_files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.suffix.lower() in SOUND_SUFFIXES and p.is_file()
                  and not p.name.startswith("."))


def _moments(frontend: FrontEnd, batches: Iterable[np.ndarray], too_few: str, batch_size: int = 512) -> Moments:
    moments = frontend.feature_moments(torch.from_numpy(audio[start : start + batch_size])
                                       for audio in batches for start in range(0, len(audio), batch_size))
    if moments.clips < 2:
        raise DatasetError(too_few.format(clips=moments.clips))
    return moments


def match_moments(frontend: FrontEnd, reference: Moments, target: Moments) -> None:
    """Set ``frontend``'s mean spectrum and feature scale so that features with the ``target``
    moments reach the model as features with the ``reference`` moments reached it before.

    With the front end's mean ``m`` and scale ``s``, a reference feature ``x_r`` reached the model
    as ``(x_r - m) s``: mean ``(mu_r - m) s``, spread ``sd_r s``. The new scale ``s sd_r / sd_t``
    and mean ``mu_t - (mu_r - m) sd_t / sd_r`` give a target feature the same two moments. A bin
    that barely moves in either (under :data:`MIN_STD`) keeps its scale and is only shifted."""
    m, s = frontend.mean_spectrum.clone(), frontend.feature_scale.clone()
    ratio = torch.where((reference.std >= MIN_STD) & (target.std >= MIN_STD),
                        target.std / reference.std.clamp_min(MIN_STD), torch.ones_like(target.std))
    frontend.feature_scale.copy_(s / ratio)
    frontend.mean_spectrum.copy_(target.mean - (reference.mean - m) * ratio)


def _check_not_the_same(reference: str | os.PathLike[str], target: str | os.PathLike[str]) -> None:
    """Refuse one folder (or one dataset, copied) as both, or a dataset and its own recordings
    folder: the result would be the checkpoint unchanged (or matched only to the stops that the
    recordings keep and the dataset's moving clips leave out), recorded as adapted."""
    (ref, ref_own), (tgt, tgt_own) = _dataset_of(reference), _dataset_of(target)
    same = Path(reference).resolve() == Path(target).resolve()
    if not same and ref is not None and tgt is not None:
        same = ref == tgt or _same_manifest(ref, tgt)
    if same:
        why = (", a dataset and its own recordings folder, heard through one microphone: there is nothing to adapt to"
               if ref_own != tgt_own else ": adapting would change nothing")  # DS and DS/recordings: read twice
        raise ValueError(f"--reference {os.fspath(reference)!r} and --target {os.fspath(target)!r} are the same "
                         f"drives{why}; give the new microphone's drives as --target")


def _same_manifest(a: Path, b: Path) -> bool:
    """Whether datasets ``a`` and ``b`` have one manifest (a copy); False where one cannot be read
    (said when it is read)."""
    try:
        return manifest_id(a) == manifest_id(b)
    except (DatasetError, OSError, ValueError):
        return False


def _dataset_of(path: str | os.PathLike[str]) -> tuple[Path | None, bool]:
    """The generated dataset (resolved) whose drives ``path`` holds, and whether ``path`` is its
    recordings folder (``DS/recordings``: the same drives as ``DS``); (None, False) for neither."""
    p = Path(path).resolve()
    if is_dataset(p):
        return p, False
    if p.name == "recordings" and is_dataset(p.parent):
        return p.parent, True
    return None, False


REFERENCE_OFFSET = 0.25
"""The root mean square over bins of the reference's mean feature as the model sees it (the
features spread about 0.8) above which, and above the target's, the reference is refused: audio
a checkpoint was trained or adapted on is within about 0.1 of its mean spectrum (0.11 for a
0.03 h shotgun dataset and the shipped clean model), the phone 0.78 off."""


def _offset(frontend: FrontEnd, moments: Moments) -> float:
    """How far ``moments``' mean feature is from the mean the model was trained on, as it sees it."""
    return float(((moments.mean - frontend.mean_spectrum) * frontend.feature_scale).pow(2).mean().sqrt())


def _check_reference(adaptations: list[dict[str, Any]], reference: str | os.PathLike[str],
                     target: str | os.PathLike[str], ref_offset: float, tgt_offset: float) -> None:
    """Refuse a reference the checkpoint hears less right than the target: the two swapped, or an
    adapted checkpoint given the microphone it was adapted away from."""
    if ref_offset <= max(tgt_offset, REFERENCE_OFFSET):
        return
    why = ("are --reference and --target swapped? --reference takes drives heard through the microphone it was "
           "trained on" if not adaptations else
           "it is adapted: --reference takes drives heard through the microphone it was last adapted to "
           f"({source_name(adaptations[-1]['target'])}), not the one it was trained on (or are the two swapped?)")
    raise ValueError(f"--reference {os.fspath(reference)!r} is not audio the checkpoint hears right: its mean spectrum "
                     f"is {ref_offset:.2f} off the checkpoint's (root mean square over bins, in feature units; "
                     f"--target's is {tgt_offset:.2f}, audio a model was trained on about 0.1): {why}")


def source_name(part: dict[str, Any]) -> str:
    """The dataset or folder of recordings an adaptation record's ``reference`` or ``target`` names."""
    return str(part.get("data", part.get("recordings", "?")))


def adapt_to_microphone(checkpoint: str | os.PathLike[str], reference: str | os.PathLike[str],
                        target: str | os.PathLike[str], out: str | os.PathLike[str], split: str | None = "train",
                        min_speed_mps: float = DEFAULT_MIN_SPEED_MPS) -> dict[str, Any]:
    """Write ``out``: ``checkpoint`` with its front end matched to the microphone of ``target``.

    ``reference``: drives heard through the microphone the model was trained on (its training
    data, or any dataset generated as it was); ``target``: drives heard through the new one
    (``render-traces --mic``, or a folder of your own recordings; labels are not read). Each is a
    generated dataset, of which ``split`` (None: every clip) is measured (give the split the
    evaluation does not score), or a folder of recordings (see :func:`feature_moments`). Returns what
    the checkpoint's ``extra["adaptations"]`` adds (a list: an adapted checkpoint can be adapted
    again, with audio it hears right as the reference)."""
    check_min_speed(min_speed_mps)
    if Path(out).resolve() == resolve_checkpoint(checkpoint).resolve():
        raise ValueError(f"--out {os.fspath(out)!r} is the checkpoint being adapted; give another file name")
    if Path(out).is_file() and Path(out).stat().st_size > 0 and not is_torch_file(Path(out)):  # as train-classifier
        raise ValueError(f"--out {os.fspath(out)!r} is a file and not a checkpoint, which adapting would overwrite; "
                         "give another --out (a .pt path), or delete that file first")
    loaded = load_checkpoint(checkpoint)
    frontend = loaded.frontend
    _check_not_the_same(reference, target)
    opened = _open(frontend, reference, split, min_speed_mps), _open(frontend, target, split, min_speed_mps)
    ref, tgt = (_moments(frontend, clips, too_few) for clips, too_few, _ in opened)
    offsets = _offset(frontend, ref), _offset(frontend, tgt)
    _check_reference(loaded.meta["extra"].get("adaptations", []), reference, target, *offsets)
    match_moments(frontend, ref, tgt)
    (_, _, ref_named), (_, _, tgt_named) = opened
    record = {"checkpoint": os.fspath(checkpoint),
              "reference": {**ref_named, "clips": ref.clips, "frames": ref.frames},
              "target": {**tgt_named, "clips": tgt.clips, "frames": tgt.frames}, "min_speed_mps": min_speed_mps,
              "max_scale": float(frontend.feature_scale.max()), "min_scale": float(frontend.feature_scale.min()),
              "reference_offset": offsets[0], "target_offset": offsets[1]}
    extra = {**loaded.meta["extra"], "adaptations": [*loaded.meta["extra"].get("adaptations", []), record]}
    save_checkpoint(out, loaded.model, frontend, classes=tuple(loaded.meta["classes"]),
                    data_manifest_id=loaded.meta["data_manifest_id"], extra=extra)
    return record
