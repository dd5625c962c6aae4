"""Stream a generated dataset's shards into torch batches, one shard at a time.

A dataset folder (see :mod:`terrain_gym.dataset.shards`) holds one uncompressed ``.npz``
shard per episode. :class:`ClipShardDataset` is a :class:`torch.utils.data.IterableDataset`
that reads those shards one after another and yields one clip at a time; :func:`make_loader`
wraps it in a :class:`ClipLoader`, a :class:`~torch.utils.data.DataLoader` whose default
collate stacks the clips into batches and whose every iteration is a new epoch::

    loader = make_loader("data/", split="train", batch_size=256, num_workers=2, min_speed_mps=0.1)
    weights = class_weights("data/", split="train", min_speed_mps=0.1)
    for epoch in range(n_epochs):
        for batch in loader:                 # epochs 0, 1, 2, ...: a new order each time
            batch["audio"]                   # (B, clip_samples) float32 in [-1, 1)
            batch["terrain"]                 # (B,) int64 class index

Epochs advance by themselves: the loader's first iteration uses epoch 0 (or the epoch given to
``loader.dataset.set_epoch``), each later iteration the next epoch, unless ``set_epoch`` was
called since the previous iteration: then that epoch is used. ``set_epoch`` is optional, and
calling it before every epoch gives the same orders as letting the loader advance. Iterating the
bare dataset, or a plain DataLoader over it, does not advance its epoch: it repeats the order
until ``set_epoch`` is called (the ``DistributedSampler`` convention). The epoch is kept in shared
memory, so DataLoader workers, persistent ones too, start each iteration with the current epoch.

Shuffling draws only from a :class:`numpy.random.Generator` seeded by
``(seed, epoch, worker id)``, never from global random state, so an epoch's order is
reproducible. Under a multi-worker DataLoader each worker streams a disjoint, fixed subset of
the shards (``shards[worker_id::num_workers]``), so every clip is seen exactly once per epoch.
Each worker keeps its own shuffle buffer of at most ``shuffle_buffer_shards`` shards (so up to
``num_workers * shuffle_buffer_shards`` shards are in memory), and with ``num_workers > 0``
each batch holds the clips of one worker's shards; the workers' batches take turns.

``len(loader)`` is not defined: the clips per epoch are known only by reading the shards.
``loader.dataset.count()`` gives them (reading only the label columns, once).

This module imports torch; :mod:`terrain_gym.dataset` does not import it, so the rest of the
package stays importable without torch. It never imports ``classifiers`` or ``agents``.
"""

from __future__ import annotations

import difflib
import inspect
import os
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from terrain_gym.arguments import check_bool, check_number, check_seed, check_whole
from terrain_gym.dataset.shards import (
    SPLITS,
    DatasetError,
    missing_file,
    moving_clips,
    read_columns,
    read_manifest,
    read_shard,
    rebuild_hint,
    shard_paths,
    unreadable_shard,
    window_clips,
)
from terrain_gym.terrains import TERRAIN_NAMES

if TYPE_CHECKING:  # DataLoader's iterator type is private to torch
    from torch.utils.data.dataloader import _BaseDataLoaderIter

__all__ = ["ClipLoader", "ClipShardDataset", "class_weights", "make_loader"]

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
    min_speed_mps
        Skip clips whose ``speed_mps`` is below this (m/s; a finite number >= 0, 0 keeps all).
        ``terrain-gym train-classifier`` and ``evaluate-classifier`` leave out clips slower than
        ``--min-speed`` (0.1 by default): give the same value to select the same clips.
    window
        Clips per sample: 1 yields single clips; W > 1 yields the window of W consecutive clips
        of one episode that ends at each selected clip (for sequence models such as DCNN-ST's
        LSTM; ``train-classifier --window``'s windows, a window that would start before its
        episode repeats the first clip). The scalar fields are those of the window's last clip,
        its label.

    Yields
    ------
    dict[str, torch.Tensor]
        ``audio``: (clip_samples,) float32, int16 / 32768, in [-1, 1) (``(window,
        clip_samples)`` with a ``window``, oldest clip first, and ``within_terrain``: () bool,
        whether all its clips are selectable clips of the last one's class); ``terrain``: () int64;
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
        min_speed_mps: float = 0.0,
        window: int = 1,
    ) -> None:
        super().__init__()
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; choose one of: {', '.join(SPLITS)}")
        for name, value in (("pure_only", pure_only), ("shuffle", shuffle), ("verify_checksums", verify_checksums)):
            check_bool(value, name, numpy=True)
        check_whole(shuffle_buffer_shards, "shuffle_buffer_shards", numpy=True)
        check_seed(seed)
        check_number(min_speed_mps, "min_speed_mps")
        self.window = check_whole(window, "window", minimum=1, numpy=True)
        self.root = Path(root)
        if self.root.is_file() and self.root.name == "manifest.json":
            raise DatasetError(f"{self.root}: give the dataset's folder, {str(self.root.parent)!r}, not its manifest")
        if self.root.is_file():
            # A shard lies at DIR/shards/episode_*.npz: name the dataset holding it, if any.
            holder = next((p for p in list(self.root.parents)[:2] if (p / "manifest.json").is_file()), None)
            which = f", {str(holder)!r}," if holder is not None else ","
            raise DatasetError(f"{self.root}: is a file, not a dataset folder; give the dataset's "
                               f"folder{which} the one holding manifest.json (written by "
                               "`terrain-gym generate --out DIR`)")
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: no such folder; pass the folder written by "
                               "`terrain-gym generate --out DIR`")
        manifest = read_manifest(self.root)  # its entries are checked there
        episodes = manifest["episodes"]
        try:
            shards = shard_paths(self.root, split)
        except KeyError as err:
            raise DatasetError(f"{self.root / 'manifest.json'}: no checksum entry for shard {err}; the "
                               "manifest is inconsistent; "
                               + rebuild_hint(self.root)) from None
        if not shards:
            present = {s: sum(1 for e in episodes if e.get("split") == s) for s in SPLITS}
            have = ", ".join(f"{s}: {n}" for s, n in present.items())
            raise DatasetError(
                f"{self.root}: split {split!r} has no episodes (episodes per split: {have}); "
                "choose a split that has episodes, or generate more episodes (a larger --hours: "
                "val and test take a tenth each, at least one episode each from three episodes on)")
        for path, _ in shards:
            if not path.is_file():
                raise missing_file(path, self.root)
        self.split = split
        self.pure_only = bool(pure_only)
        self.shuffle = bool(shuffle)
        self.seed = int(seed)
        self.shuffle_buffer_shards = int(shuffle_buffer_shards)
        self.verify_checksums = bool(verify_checksums)
        self.transform = transform
        self.min_speed_mps = float(min_speed_mps)
        self.shards: list[tuple[Path, str]] = shards
        classes = manifest.get("classes")
        self.classes: tuple[str, ...] = tuple(classes) if classes else TERRAIN_NAMES
        params = manifest.get("parameters", {})
        self.clip_samples: int | None = None
        if "clip_ms" in params and "sample_rate" in params:
            self.clip_samples = round(params["clip_ms"] * params["sample_rate"] / 1000.0)
        # The epoch lives in shared memory, so that DataLoader workers, persistent ones too, read
        # the epoch set in the main process when their next iteration starts.
        self._shared_epoch = torch.zeros((), dtype=torch.int64)
        self._share_epoch()
        self._epoch_sets = 0  # set_epoch calls so far: ClipLoader tells from it whether to advance
        self._count: int | None = None
        self._class_counts: np.ndarray | None = None

    def _share_epoch(self) -> bool:
        """Put the epoch in shared memory (if not there yet); False where the system refuses it
        (a locked-down container: ClipLoader then refuses persistent workers)."""
        if not self._shared_epoch.is_shared():
            try:
                self._shared_epoch.share_memory_()
            except RuntimeError:
                return False
        return True

    def __setstate__(self, state: dict[str, Any]) -> None:
        # A DataLoader worker's copy keeps the shared epoch (torch pickles it by handle); a deepcopy
        # or a plain pickle round trip gets its own, which is shared anew here.
        self.__dict__.update(state)
        self._share_epoch()

    # -- epochs and sizes ------------------------------------------------------------------

    @property
    def epoch(self) -> int:
        """The epoch whose order the next iteration of the bare dataset produces.

        A :class:`ClipLoader` advances it by one before each iteration after its first, unless
        :meth:`set_epoch` was called since its previous iteration.
        """
        return self._epoch

    @property
    def _epoch(self) -> int:
        return int(self._shared_epoch)

    @_epoch.setter
    def _epoch(self, value: int) -> None:
        self._shared_epoch.fill_(value)

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch: with shuffle, each epoch has its own shard and clip order.

        Optional under :func:`make_loader` (a :class:`ClipLoader`): it advances the epoch at each
        iteration itself, and an epoch set here is the one its next iteration uses. Under a plain
        :class:`~torch.utils.data.DataLoader`, and iterating the bare dataset, the epoch changes
        only here: call it before each epoch, as with ``DistributedSampler``. Workers, persistent
        ones too, read the epoch from shared memory when an iteration starts.

        Raises
        ------
        ValueError
            Unless ``epoch`` is a whole number >= 0 (an int or a numpy integer; not a bool).
        """
        self._epoch = check_whole(epoch, "epoch", minimum=0, numpy=True)
        self._epoch_sets += 1

    def _selected(self, path: Path, columns: dict[str, np.ndarray]) -> np.ndarray:
        """The rows to yield: pure ones with ``pure_only``, at least ``min_speed_mps`` fast."""
        pure = columns["pure"].astype(bool)
        if pure.ndim != 1:
            raise DatasetError(f"{path}: 'pure' has shape {pure.shape}, expected (n_clips,); "
                               "the shard is malformed, regenerate it")
        keep = pure if self.pure_only else np.ones(len(pure), dtype=bool)
        if self.min_speed_mps > 0:  # the speed column is read only then (_scan)
            keep = keep & moving_clips(columns["speed_mps"], self.min_speed_mps)
        return np.flatnonzero(keep)

    def _scan(self) -> None:
        """Read the ``pure``, ``terrain`` and ``split`` columns of every shard, and ``speed_mps``
        with a ``min_speed_mps`` (no audio, no checksum)."""
        total = 0
        counts = np.zeros(len(self.classes), dtype=np.int64)
        names = ("pure", "terrain", "split", *(("speed_mps",) if self.min_speed_mps > 0 else ()))
        for path, _ in self.shards:
            cols = read_columns(path, names)
            shapes = {n: np.shape(cols[n]) for n in names}
            if len(set(shapes.values())) != 1:
                have = ", ".join(f"{n!r} {shape}" for n, shape in shapes.items())
                raise DatasetError(f"{path}: {have} differ in length; the shard is malformed, "
                                   "regenerate it")
            terrain = cols["terrain"].astype(np.int64)[self._selected(path, cols)]
            self._check_terrain(path, terrain)
            self._check_split(path, cols["split"])
            total += len(terrain)
            counts += np.bincount(terrain, minlength=len(self.classes))
        self._count, self._class_counts = total, counts

    def count(self) -> int:
        """Number of clips one epoch yields (over all workers); computed once, then cached.

        Reads only the shards' ``pure``, ``terrain`` and ``split`` arrays (and ``speed_mps`` with a
        ``min_speed_mps``), not their audio. ``len()`` of a loader is not defined: use this.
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
                               f"0..{len(self.classes) - 1}, the manifest's {len(self.classes)} classes: the "
                               "shard or the manifest's 'classes' was altered; " + rebuild_hint(self.root))

    def _check_split(self, path: Path, column: np.ndarray) -> None:
        split = np.unique(column)
        if split.size and not np.array_equal(split, [SPLITS.index(self.split)]):
            found = ", ".join(SPLITS[i] if 0 <= i < len(SPLITS) else str(i) for i in split.tolist())
            raise DatasetError(f"{path}: its clips are of split {found}, but the manifest puts the episode "
                               f"in {self.split!r}: the manifest was edited (an episode's split is fixed when "
                               "it is generated, so that no location is in two splits); " + rebuild_hint(self.root))

    def _load(self, path: Path, sha256: str, rng: np.random.Generator | None) -> _LoadedShard:
        """Read one shard, check it, and pick (and with ``rng`` shuffle) its rows to yield."""
        try:
            arrays = read_shard(path, sha256 if self.verify_checksums else None)
        except (EOFError, zipfile.BadZipFile) as err:  # CRC errors when checksums are off
            raise unreadable_shard(path, self.root, err) from None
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
        rows = self._selected(path, arrays)
        self._check_terrain(path, arrays["terrain"][rows].astype(np.int64))
        self._check_split(path, arrays["split"])
        if rng is not None:
            rows = rng.permutation(rows)
        columns = {k: torch.from_numpy(np.ascontiguousarray(arrays[k])).to(dt)
                   for k, dt in SCALAR_FIELDS.items()}
        return _LoadedShard(path=path, audio=audio, columns=columns, rows=rows.astype(np.int64))

    def _sample(self, shard: _LoadedShard, row: int) -> Any:
        if self.window == 1:
            sample: Sample = {
                "audio": torch.from_numpy(np.multiply(shard.audio[row], AUDIO_SCALE, dtype=np.float32)),
            }
        else:
            clips = window_clips(np.array([row]), self.window)[0]
            cols = shard.columns
            usable = cols["pure"][clips]  # torch tensors here: moving_clips's rule, in torch
            if self.min_speed_mps > 0:
                usable = usable & (cols["speed_mps"][clips] >= self.min_speed_mps)
            sample = {
                "audio": torch.from_numpy(np.multiply(shard.audio[clips], AUDIO_SCALE, dtype=np.float32)),
                "within_terrain": (usable & (cols["terrain"][clips] == cols["terrain"][row])).all(),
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


class ClipLoader(DataLoader):
    """A :class:`~torch.utils.data.DataLoader` over a :class:`ClipShardDataset` that advances
    the dataset's epoch itself, so that every pass over it has a new order.

    Its first iteration uses the dataset's epoch (0, or the one given to ``set_epoch``); each
    later iteration uses the next epoch, unless ``loader.dataset.set_epoch`` was called since
    the previous iteration: then that epoch. The workers read the epoch from shared memory when
    an iteration starts, so this holds for any ``num_workers``, with ``persistent_workers=True``
    too. Other arguments are :class:`~torch.utils.data.DataLoader`'s.

    Raises
    ------
    TypeError
        When ``dataset`` is not a :class:`ClipShardDataset`.
    ValueError
        For a ``sampler`` or ``batch_sampler`` (the dataset orders its clips itself).
    """

    dataset: ClipShardDataset  # DataLoader's is a Dataset: without this, loader.dataset.count() is untyped

    def __init__(self, dataset: ClipShardDataset, **kwargs: Any) -> None:
        if not isinstance(dataset, ClipShardDataset):
            raise TypeError(f"ClipLoader takes a ClipShardDataset, got {type(dataset).__name__}; "
                            "use torch.utils.data.DataLoader for other datasets")
        if kwargs.get("persistent_workers") and kwargs.get("num_workers") and not dataset._share_epoch():
            raise ValueError("persistent_workers=True needs the dataset's epoch in shared memory, which this system "
                             "refused, for the workers to follow the epoch (they would repeat the first epoch's "
                             "order); leave it out (workers then restart at each epoch, with that epoch's order)")
        for name in ("sampler", "batch_sampler"):
            if kwargs.get(name) is not None:
                raise ValueError(f"{name}= does not apply: the dataset streams and orders its "
                                 "clips itself; leave it out, and choose the order with the "
                                 "dataset's shuffle=, seed= and shuffle_buffer_shards=")
        super().__init__(dataset, **kwargs)
        self._epoch_sets_seen: int | None = None  # the dataset's set_epoch count at the last iteration

    def __iter__(self) -> _BaseDataLoaderIter:
        dataset = self.dataset
        assert isinstance(dataset, ClipShardDataset)
        if self._epoch_sets_seen is not None and dataset._epoch_sets == self._epoch_sets_seen:
            dataset._epoch += 1  # no set_epoch since the previous iteration: the next epoch
        self._epoch_sets_seen = dataset._epoch_sets
        return super().__iter__()

    def __len__(self) -> int:
        raise TypeError("len() of a ClipLoader is not defined: its ClipShardDataset streams shards "
                        "without knowing their clips in advance; loader.dataset.count() gives the "
                        "clips per epoch")


_DATASET_ARGUMENTS = tuple(n for n in inspect.signature(ClipShardDataset.__init__).parameters
                           if n not in ("self", "root", "split"))
"""Keyword arguments of :func:`make_loader` that go to :class:`ClipShardDataset`."""

_LOADER_ARGUMENTS = tuple(n for n in inspect.signature(DataLoader.__init__).parameters
                          if n not in ("self", "dataset", "batch_size", "num_workers")
                          and n not in _DATASET_ARGUMENTS)
"""Keyword arguments of :func:`make_loader` that go to :class:`~torch.utils.data.DataLoader`
(``shuffle``, a dataset argument, is not among them)."""


def make_loader(
    root: str | os.PathLike[str],
    split: str = "train",
    batch_size: int = 256,
    num_workers: int = 0,
    **kwargs: Any,
) -> ClipLoader:
    """A :class:`ClipLoader` (a DataLoader) over :class:`ClipShardDataset`, default collate.

    Every iteration of the loader is a new epoch: the first uses epoch 0, each later one the
    next epoch, unless ``loader.dataset.set_epoch(epoch)`` was called since the previous
    iteration (then that epoch is used), so ``for epoch in range(n): for batch in loader:``
    shuffles anew each epoch, with or without ``set_epoch``.

    Parameters
    ----------
    root, split
        The dataset folder and split.
    batch_size
        Clips per batch; the last batch of an epoch may be smaller (unless ``drop_last=True``).
        With ``num_workers > 0`` each batch comes from one worker's shards, and each worker's
        last batch may be smaller.
    num_workers
        Worker processes; each streams a disjoint subset of the shards and keeps its own
        shuffle buffer of ``shuffle_buffer_shards`` shards (so up to ``num_workers *
        shuffle_buffer_shards`` shards are in memory). ``persistent_workers=True`` keeps them
        between epochs; each epoch's order is the same either way.
    **kwargs
        Arguments of :class:`ClipShardDataset` (``pure_only``, ``shuffle``, ``seed``,
        ``shuffle_buffer_shards``, ``verify_checksums``, ``transform``, ``min_speed_mps``,
        ``window``) go to the dataset; the others to :class:`~torch.utils.data.DataLoader` (``pin_memory``,
        ``drop_last``, ``prefetch_factor``, ``collate_fn``, ``worker_init_fn``, ...).

    Returns
    -------
    ClipLoader
        Batches are dicts of stacked tensors: ``audio`` (B, clip_samples) float32 (with a
        ``window``: (B, window, clip_samples), and ``within_terrain`` (B,) bool),
        ``terrain`` (B,) int64, and the other fields of :class:`ClipShardDataset`, (B,) each.
        ``len(loader)`` is not defined (the dataset is an IterableDataset); the clips per
        epoch are ``loader.dataset.count()``.

    Raises
    ------
    TypeError
        For a keyword argument that neither the dataset nor DataLoader takes, naming it.
    ValueError
        For a ``sampler`` or ``batch_sampler`` (the dataset orders its clips itself), or invalid
        dataset arguments.
    DatasetError
        As :class:`ClipShardDataset` raises it, and when the selection holds no clip (every
        epoch would be empty), naming the settings to change.
    """
    unknown = [name for name in kwargs if name not in _DATASET_ARGUMENTS + _LOADER_ARGUMENTS]
    if unknown:
        name = unknown[0]
        offered = ("batch_size", "num_workers", *_DATASET_ARGUMENTS,  # not sampler= or batch_sampler=: refused
                   *(n for n in _LOADER_ARGUMENTS if n not in ("sampler", "batch_sampler")))
        close = difflib.get_close_matches(name, offered, n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise TypeError(f"make_loader() got an unexpected keyword argument {name!r}; {hint}it takes "
                        f"the dataset's ({', '.join(_DATASET_ARGUMENTS)}) and DataLoader's "
                        f"({', '.join(_LOADER_ARGUMENTS)})")
    dataset = ClipShardDataset(root, split=split,
                               **{k: v for k, v in kwargs.items() if k in _DATASET_ARGUMENTS})
    if dataset.count() == 0:  # every epoch would yield no batch, silently (labels only: no audio is read)
        remedies = [*(["lower min_speed_mps"] if dataset.min_speed_mps > 0 else []),
                    *(["pass pure_only=False"] if dataset.pure_only else []), "or choose another split"]
        raise DatasetError(f"no clip of split {split!r} of {root} is selected (pure_only={dataset.pure_only}, "
                           f"min_speed_mps={dataset.min_speed_mps:g}): {', '.join(remedies)}")
    loader_kwargs = {k: v for k, v in kwargs.items() if k in _LOADER_ARGUMENTS}
    return ClipLoader(dataset, batch_size=batch_size, num_workers=num_workers, **loader_kwargs)


def class_weights(
    root: str | os.PathLike[str],
    split: str = "train",
    pure_only: bool = True,
    min_speed_mps: float = 0.0,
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
    min_speed_mps
        Count only clips at least this fast, m/s (match the loader's ``min_speed_mps``).

    Returns
    -------
    torch.Tensor
        Shape (n_classes,) float32 (nine classes, in the manifest's order).
    """
    dataset = ClipShardDataset(root, split=split, pure_only=pure_only, shuffle=False,
                               verify_checksums=False, min_speed_mps=min_speed_mps)
    counts = dataset.class_counts().astype(np.float64)
    present = counts > 0
    weights = np.zeros_like(counts)
    if present.any():
        weights[present] = counts.sum() / (present.sum() * counts[present])
    return torch.from_numpy(weights.astype(np.float32))
