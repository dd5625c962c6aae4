"""Stream a generated dataset's shards into torch batches, one shard at a time.

A dataset folder (see :mod:`terrain_gym.dataset.shards`) holds one uncompressed ``.npz``
shard per episode. :class:`ClipShardDataset` is a :class:`torch.utils.data.IterableDataset`
that reads those shards one after another, keeping at most ``shuffle_buffer_shards`` of them
in memory, and yields one clip at a time; :func:`make_loader` wraps it in a
:class:`~torch.utils.data.DataLoader` whose default collate stacks the clips into batches::

    loader = make_loader("data/", split="train", batch_size=256, num_workers=2)
    weights = class_weights("data/", split="train")
    for epoch in range(n_epochs):
        loader.dataset.set_epoch(epoch)      # a new shard permutation and clip shuffle
        for batch in loader:
            batch["audio"]                   # (B, clip_samples) float32 in [-1, 1)
            batch["terrain"]                 # (B,) int64 class index

Shuffling draws only from a :class:`numpy.random.Generator` seeded by
``(seed, epoch, worker id)``, never from global random state, so an epoch's order is
reproducible. Under a multi-worker DataLoader each worker streams a disjoint, fixed subset of
the shards (``shards[worker_id::num_workers]``), so every clip is seen exactly once per epoch.

This module imports torch; :mod:`terrain_gym.dataset` does not import it, so the rest of the
package stays importable without torch. It never imports ``classifiers`` or ``agents``.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from terrain_gym.arguments import check_bool, check_seed, check_whole
from terrain_gym.dataset.shards import (
    SPLITS,
    DatasetError,
    read_manifest,
    read_shard,
    shard_paths,
)
from terrain_gym.terrains import TERRAIN_NAMES

__all__ = ["ClipShardDataset", "class_weights", "make_loader"]

AUDIO_SCALE = np.float32(1.0 / 32768.0)
"""int16 full scale to float: ``audio / 32768`` (a power of two, so the scaling is exact)."""

SCALAR_FIELDS: dict[str, torch.dtype] = {
    "terrain": torch.int64,
    "pure": torch.bool,
    "speed_mps": torch.float32,
    "force_n": torch.float32,
    "noise": torch.int64,
    "snr_db": torch.float32,
    "location": torch.int64,
    "episode": torch.int64,
    "start_s": torch.float64,
}
"""Per-clip scalar fields yielded beside ``audio``, and their torch dtypes."""

Sample = dict[str, torch.Tensor]
"""One clip: ``audio`` (clip_samples,) float32 and the 0-d tensors of :data:`SCALAR_FIELDS`."""


@dataclass
class _LoadedShard:
    """One shard in the buffer: its audio, its scalar columns and the rows still to yield."""

    path: Path
    audio: np.ndarray                  # (n_clips, clip_samples) int16
    columns: dict[str, torch.Tensor]   # name -> (n_clips,) tensor
    rows: np.ndarray                   # (n_selected,) int64, in yield order
    pos: int = 0

    @property
    def remaining(self) -> int:
        return len(self.rows) - self.pos


def _read_columns(path: Path, names: Sequence[str]) -> dict[str, np.ndarray]:
    """Read only ``names`` from a shard (an ``.npz`` reads members lazily); no checksum.

    Raises
    ------
    DatasetError
        Naming the shard, when it is unreadable or lacks one of ``names``.
    """
    try:
        with np.load(path) as data:
            missing = [n for n in names if n not in data.files]
            if missing:
                raise DatasetError(f"{path}: not a terrain-gym shard, missing {missing}")
            return {n: data[n] for n in names}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        if isinstance(err, DatasetError):
            raise
        raise DatasetError(f"{path}: not a readable shard ({err}); regenerate it") from None


class ClipShardDataset(IterableDataset):
    """The clips of one split of a generated dataset, streamed shard by shard.

    Parameters
    ----------
    root
        The dataset folder (the one holding ``manifest.json``).
    split
        ``"train"``, ``"val"`` or ``"test"``.
    pure_only
        Skip clips whose ``pure`` flag is false (the wheels crossed a terrain boundary).
    shuffle
        Permute the shard order per epoch and shuffle clips across the shards in the buffer.
        Without it the order is manifest episode order, then clip order, deterministic.
    seed
        Non-negative seed; with the epoch (:meth:`set_epoch`) and the worker id it seeds the
        only generator used.
    shuffle_buffer_shards
        At most this many shards are held in memory at once (the shuffle buffer); without
        shuffle one shard is held.
    verify_checksums
        Check each shard's SHA-256 against the manifest before reading it.
    transform
        Optional callable applied to every sample dict before it is yielded.

    Yields
    ------
    dict[str, torch.Tensor]
        ``audio``: (clip_samples,) float32, int16 / 32768, in [-1, 1); ``terrain``: () int64;
        ``pure``: () bool; ``speed_mps``, ``force_n``, ``snr_db``: () float32 (``snr_db`` is
        +inf when clean); ``noise`` (-1 when clean), ``location``, ``episode``: () int64;
        ``start_s``: () float64, the clip's start in its episode's recording.

    Raises
    ------
    DatasetError
        When ``root`` is not a dataset, the split holds no episodes, a shard is missing, or
        (while iterating) a shard is corrupt or inconsistent with the manifest.
    ValueError
        For an unknown split or invalid arguments.
    """

    def __init__(
        self,
        root: str | os.PathLike[str],
        split: str = "train",
        pure_only: bool = True,
        shuffle: bool = True,
        seed: int = 0,
        shuffle_buffer_shards: int = 4,
        verify_checksums: bool = True,
        transform: Callable[[Sample], Any] | None = None,
    ) -> None:
        super().__init__()
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; choose one of: {', '.join(SPLITS)}")
        for name, value in (("pure_only", pure_only), ("shuffle", shuffle), ("verify_checksums", verify_checksums)):
            check_bool(value, name, numpy=True)
        check_whole(shuffle_buffer_shards, "shuffle_buffer_shards", numpy=True)
        check_seed(seed)
        self.root = Path(root)
        if self.root.is_file() and self.root.name == "manifest.json":
            raise DatasetError(f"{self.root}: give the dataset's folder, {str(self.root.parent)!r}, not its manifest")
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: no such folder; pass the folder written by "
                               "`terrain-gym generate --out DIR`")
        manifest = read_manifest(self.root)
        episodes = manifest.get("episodes")
        if not isinstance(episodes, list) or "files" not in manifest:
            raise DatasetError(f"{self.root / 'manifest.json'}: lacks its 'episodes' or 'files' "
                               "list; the dataset is incomplete, rerun the generator")
        try:
            shards = shard_paths(self.root, split)
        except KeyError as err:
            raise DatasetError(f"{self.root / 'manifest.json'}: no checksum entry for shard {err}; "
                               "the manifest is inconsistent, rerun the generator") from None
        if not shards:
            present = {s: sum(1 for e in episodes if e.get("split") == s) for s in SPLITS}
            have = ", ".join(f"{s}: {n}" for s, n in present.items())
            raise DatasetError(
                f"{self.root}: split {split!r} has no episodes (episodes per split: {have}); "
                "choose a split that has episodes, or generate more episodes (a larger --hours: "
                "val and test take a tenth each, at least one episode each from three episodes on)")
        for path, _ in shards:
            if not path.is_file():
                raise DatasetError(f"{path}: listed in the manifest but missing; rerun the "
                                   "generator with the same command to restore it")
        self.split = split
        self.pure_only = bool(pure_only)
        self.shuffle = bool(shuffle)
        self.seed = int(seed)
        self.shuffle_buffer_shards = int(shuffle_buffer_shards)
        self.verify_checksums = bool(verify_checksums)
        self.transform = transform
        self.shards: list[tuple[Path, str]] = shards
        classes = manifest.get("classes")
        self.classes: tuple[str, ...] = tuple(classes) if classes else TERRAIN_NAMES
        params = manifest.get("parameters", {})
        self.clip_samples: int | None = None
        if "clip_ms" in params and "sample_rate" in params:
            self.clip_samples = round(params["clip_ms"] * params["sample_rate"] / 1000.0)
        self._epoch = 0
        self._count: int | None = None
        self._class_counts: np.ndarray | None = None

    # -- epochs and sizes ------------------------------------------------------------------

    @property
    def epoch(self) -> int:
        """The epoch whose order the next iteration produces."""
        return self._epoch

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch: with shuffle, each epoch has its own shard and clip order.

        Call it before iterating each epoch (also through a DataLoader: its workers copy the
        dataset when an iteration starts); otherwise every epoch repeats the same order.
        """
        if int(epoch) < 0:
            raise ValueError(f"epoch must be a non-negative integer, got {epoch}")
        self._epoch = int(epoch)

    def _scan(self) -> None:
        """Read the ``pure`` and ``terrain`` columns of every shard (no audio, no checksum)."""
        total = 0
        counts = np.zeros(len(self.classes), dtype=np.int64)
        for path, _ in self.shards:
            cols = _read_columns(path, ("pure", "terrain"))
            pure = cols["pure"].astype(bool)
            terrain = cols["terrain"].astype(np.int64)
            if pure.shape != terrain.shape or pure.ndim != 1:
                raise DatasetError(f"{path}: 'pure' {pure.shape} and 'terrain' {terrain.shape} "
                                   "differ in length; the shard is malformed, regenerate it")
            if self.pure_only:
                terrain = terrain[pure]
            self._check_terrain(path, terrain)
            total += len(terrain)
            counts += np.bincount(terrain, minlength=len(self.classes))
        self._count, self._class_counts = total, counts

    def count(self) -> int:
        """Number of clips one epoch yields (over all workers); computed once, then cached.

        Reads only the shards' ``pure`` and ``terrain`` arrays, not their audio.
        """
        if self._count is None:
            self._scan()
        assert self._count is not None
        return self._count

    def class_counts(self) -> np.ndarray:
        """Clips per class among those one epoch yields, shape (n_classes,) int64; cached."""
        if self._class_counts is None:
            self._scan()
        assert self._class_counts is not None
        return self._class_counts.copy()

    # -- reading ---------------------------------------------------------------------------

    def _check_terrain(self, path: Path, terrain: np.ndarray) -> None:
        bad = terrain[(terrain < 0) | (terrain >= len(self.classes))]
        if bad.size:
            raise DatasetError(f"{path}: terrain labels {sorted(set(bad.tolist()))[:5]} outside "
                               f"0..{len(self.classes) - 1}; the shard is malformed, regenerate it")

    def _load(self, path: Path, sha256: str, rng: np.random.Generator | None) -> _LoadedShard:
        """Read one shard, check it, and pick (and with ``rng`` shuffle) its rows to yield."""
        try:
            arrays = read_shard(path, sha256 if self.verify_checksums else None)
        except (EOFError, zipfile.BadZipFile) as err:  # CRC errors when checksums are off
            raise DatasetError(f"{path}: not a readable shard ({err}); regenerate it") from None
        audio = arrays["audio"]
        n = len(audio)
        if audio.ndim != 2 or (self.clip_samples is not None and audio.shape[1] != self.clip_samples):
            raise DatasetError(f"{path}: audio has shape {audio.shape}, expected (n_clips, "
                               f"{self.clip_samples}) from the manifest's clip_ms and sample_rate; "
                               "regenerate the shard")
        lengths = {k: len(arrays[k]) for k in SCALAR_FIELDS}
        if any(v != n for v in lengths.values()):
            raise DatasetError(f"{path}: fields differ in length ({lengths}, audio {n}); "
                               "the shard is malformed, regenerate it")
        pure = arrays["pure"].astype(bool)
        rows = np.flatnonzero(pure) if self.pure_only else np.arange(n)
        self._check_terrain(path, arrays["terrain"][rows].astype(np.int64))
        if rng is not None:
            rows = rng.permutation(rows)
        columns = {k: torch.from_numpy(np.ascontiguousarray(arrays[k])).to(dt)
                   for k, dt in SCALAR_FIELDS.items()}
        return _LoadedShard(path=path, audio=audio, columns=columns, rows=rows.astype(np.int64))

    def _sample(self, shard: _LoadedShard, row: int) -> Any:
        sample: Sample = {
            "audio": torch.from_numpy(np.multiply(shard.audio[row], AUDIO_SCALE, dtype=np.float32)),
        }
        for name, column in shard.columns.items():
            sample[name] = column[row]
        return self.transform(sample) if self.transform is not None else sample

    def worker_shards(self, worker_id: int = 0, num_workers: int = 1) -> list[tuple[Path, str]]:
        """The ``(path, sha256)`` shards worker ``worker_id`` of ``num_workers`` streams."""
        return self.shards[worker_id::num_workers]

    def __iter__(self) -> Iterator[Any]:
        info = get_worker_info()
        worker_id, num_workers = (info.id, info.num_workers) if info is not None else (0, 1)
        mine = self.worker_shards(worker_id, num_workers)
        if not self.shuffle:
            for path, sha in mine:
                shard = self._load(path, sha, None)
                for row in shard.rows:
                    yield self._sample(shard, int(row))
                del shard
            return

        rng = np.random.default_rng([self.seed, self._epoch, worker_id])
        pending = [mine[i] for i in rng.permutation(len(mine))]
        pending.reverse()  # pop() from the end takes them in permuted order
        buffer: list[_LoadedShard] = []
        while True:
            # Fill the buffer; a shard is read only when another has been released.
            while len(buffer) < self.shuffle_buffer_shards and pending:
                path, sha = pending.pop()
                loaded = self._load(path, sha, rng)
                if loaded.remaining:
                    buffer.append(loaded)
                del loaded
            if not buffer:
                return
            # A uniform draw among all clips still in the buffer.
            remaining = np.fromiter((s.remaining for s in buffer), dtype=np.int64, count=len(buffer))
            pick = int(rng.integers(int(remaining.sum())))
            index = int(np.searchsorted(np.cumsum(remaining), pick, side="right"))
            shard = buffer[index]
            row = int(shard.rows[shard.pos])
            shard.pos += 1
            if not shard.remaining:
                buffer.pop(index)  # released before the next shard is read
            sample = self._sample(shard, row)
            del shard
            yield sample
            del sample


def make_loader(
    root: str | os.PathLike[str],
    split: str = "train",
    batch_size: int = 256,
    num_workers: int = 0,
    **dataset_kwargs: Any,
) -> DataLoader:
    """A DataLoader over :class:`ClipShardDataset` with the default collate.

    Parameters
    ----------
    root, split
        The dataset folder and split.
    batch_size
        Clips per batch; the last batch of an epoch may be smaller (``drop_last=False``).
    num_workers
        Worker processes; each streams a disjoint subset of the shards. Workers are not
        persistent: call ``loader.dataset.set_epoch(epoch)`` before each epoch.
    **dataset_kwargs
        Passed to :class:`ClipShardDataset` (``pure_only``, ``shuffle``, ``seed``, ...).

    Returns
    -------
    torch.utils.data.DataLoader
        Batches are dicts of stacked tensors: ``audio`` (B, clip_samples) float32,
        ``terrain`` (B,) int64, and the other fields of :class:`ClipShardDataset`, (B,) each.
    """
    dataset = ClipShardDataset(root, split=split, **dataset_kwargs)
    return DataLoader(dataset, batch_size=batch_size, num_workers=num_workers,
                      persistent_workers=False, drop_last=False)


def class_weights(
    root: str | os.PathLike[str],
    split: str = "train",
    pure_only: bool = True,
) -> torch.Tensor:
    """Inverse-frequency class weights for imbalanced training (e.g. ``CrossEntropyLoss``).

    ``w_c = N / (K * n_c)`` for the K classes present (``n_c > 0``) and ``w_c = 0`` for
    absent ones, where ``n_c`` counts the clips of class c the loader yields and N their sum;
    so the mean weight over the split's clips is 1.

    Parameters
    ----------
    root, split
        The dataset folder and split.
    pure_only
        Count only pure clips (match the loader's ``pure_only``).

    Returns
    -------
    torch.Tensor
        Shape (n_classes,) float32 (nine classes, in the manifest's order).
    """
    dataset = ClipShardDataset(root, split=split, pure_only=pure_only, shuffle=False,
                               verify_checksums=False)
    counts = dataset.class_counts().astype(np.float64)
    present = counts > 0
    weights = np.zeros_like(counts)
    if present.any():
        weights[present] = counts.sum() / (present.sum() * counts[present])
    return torch.from_numpy(weights.astype(np.float32))
