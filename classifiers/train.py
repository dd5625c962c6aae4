"""Training DCNN-ST (and M1-M3) on a generated dataset, as in the paper (section 3.2).

Minibatch SGD with momentum, batch 256, initial learning rate 0.01 with the poly policy
``lr_n = lr_0 (1 - n / n_max)^c``; validation on the held-out locations of the ``val`` split
after every epoch, early stopping on validation accuracy, the best model written atomically,
and a ``.last.pt`` file beside it from which an interrupted run resumes. Noise-aware
fine-tuning (section 3.3) starts from clean weights at a tenth of the learning rate and
corrupts every training window with the paper's sampler (category ~ Multinomial(mu), mu ~
Dirichlet(alpha), SNR ~ Normal).

Training samples are windows of ``W`` consecutive clips of one episode whose last clip is
pure (both wheels on one class) and rolling (mean ground speed at least ``min_speed_mps``);
the label is that clip's class.
"""

from __future__ import annotations

import math
import time
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch
from torch import nn

from classifiers.adapt import source_name
from classifiers.augment import AugmentConfig, augment_log_spectrogram
from classifiers.checkpoint import is_torch_file, load_checkpoint, plain, save_checkpoint
from classifiers.dcnn import DCNN, VARIANTS, DCNNConfig
from classifiers.frontend import FrontEnd, FrontEndConfig, log_spectrogram
from classifiers.metrics import confusion_of, metrics_from_confusion, predict_windows
from classifiers.run_files import last_checkpoint_path
from classifiers.shipped import resolve_checkpoint
from classifiers.stem_mix import STEM_MIX_PROBABILITY, StemMix
from terrain_gym.arguments import check_seed
from terrain_gym.fileio import check_writable_file, interrupts_deferred, output_lock, sha256_of
from terrain_gym.dataset.shards import (DEFAULT_MIN_SPEED_MPS, DatasetError, check_min_speed, clip_samples_of,
                                        manifest_id, moving_clips, read_manifest, read_shard, shard_paths,
                                        stack_clips, window_clips)
from terrain_gym.terrains import TERRAIN_NAMES


NOISE_SCENES: tuple[str, ...] = ("window", "clip")
"""Values of :attr:`TrainConfig.noise_scene`."""

VALIDATION_SCENE_CLIPS = 20
"""Noisy validation draws a category and an SNR per this many consecutive clips (4 s at 200 ms):
a condition that holds over windows, as in evaluation, with hundreds of draws over the split."""

_SAVED_BEFORE_FIELD: dict[str, Any] = {"noise_scene": "clip"}
"""Settings added with a new default behaviour: the value that a run saved without them used."""

CHANGEABLE_ON_RESUME = frozenset({"patience"})
"""Settings a resumed run may change: they decide when training stops, not what it learns
(``--resume --patience 50`` lets a run that early stopping ended finish its schedule)."""


@dataclass(frozen=True)
class TrainConfig:
    """Settings of ``terrain-gym train-classifier`` (the paper's values where it gives them).

    Attributes
    ----------
    data, out : dataset folder and checkpoint path.
    model : m1, m2, m3 or m4 (DCNN-ST).
    window : LSTM window W (clips); 1 for M1 and M2.
    batch_size, lr, momentum : the paper's 256, 0.01 and SGD with momentum (0.9, Caffe's usual).
    poly_power : c of the poly policy (Caffe's common 0.9; the paper tuned it, value unpublished).
    weight_decay : L2 regularisation (Caffe's usual 5e-4).
    epochs, patience : at most ``epochs`` passes; stop after ``patience`` without a better val accuracy.
    augment : the paper's spectrogram augmentations on training windows.
    noise_aware, init : noise-aware fine-tuning from the clean checkpoint ``init`` at lr / 10.
    snr_mean_db, snr_std_db : the noise-aware sampler's SNR distribution.
    noise_alpha : its Dirichlet concentrations, one per category of ``NOISE_CATEGORIES`` (None:
        1.0 each, the uniform base distribution). With a fresh ``mu`` per draw, category ``k`` is
        drawn ``alpha_k / sum(alpha)`` of the time: (2, 1, 1, 1, 1, 1, 1) trains on white noise twice as often.
    demand : a DEMAND folder whose recordings the noise-aware sampler uses instead of the
        synthetic stand-ins (white, and any category the folder lacks, stay synthetic); None:
        the stand-ins.
    noise_scene : how much audio one draw of the sampler covers. ``"window"`` (0.8.0): one
        category, one SNR and one contiguous noise segment for all the clips of a training
        window (with ``run_length``, of a run of consecutive windows), since ambient noise holds
        over seconds, as over an episode in the evaluation grid and the environment.
        ``"clip"`` (0.7.0 and earlier): a new draw for every clip, so that a window mixes
        conditions and the LSTM learns to lean on its cleanest clip, which the evaluation never
        offers. Validation draws once per :data:`VALIDATION_SCENE_CLIPS` consecutive clips.
    max_windows : cap on training windows per epoch (quick runs; None: all).
    channels, fc_units, lstm_units : layer widths (see :class:`~classifiers.dcnn.DCNNConfig`).
    seed : seeds weights, sampling, augmentation and noise.
    min_speed_mps : windows whose last clip is slower are left out (training, validation and
        test alike). The acoustic model's rolling part fades out below 0.1 m/s and is silent
        under 0.05 m/s (``RobotAcoustics.rolling_threshold_mps``), so such clips hold mostly
        motor hum, much the same for every class: 7-9 % of the 1 h dataset's pure clips, at
        about -54 dB against -31 dB for rolling ones (measured, acoustic model 0.2). The paper
        drove 0.1 to 1.0 m/s.
    clip_grad_norm : rescale the gradient to at most this L2 norm (None: off). A documented
        stabiliser, not in the paper; see ``warmup_iters``.
    warmup_iters : the learning rate ramps linearly from 0 over this many iterations before
        the poly policy takes over (0: off).
    normalisation : the front end's reading of "normalise by the maximum" (see
        :mod:`classifiers.frontend`).
    threads : torch threads (0: torch's default). On a 2-core machine shared with another
        job, 1 thread trained 3-4x faster than 2 (measured: 2 threads spin against the other job).
    run_length : batches are made of runs of this many consecutive windows (in shuffled order),
        and each clip's convolutional features are computed once per batch and shared by the
        windows that hold it. 1 (the default, the paper's sampling): independent windows, each
        clip computed afresh in every window. At W = 5 a run of 16 computes 20 clips for 16
        windows instead of 80: an epoch of the 4.9 h data took 19.5 s instead of 50 s
        (measured). The windows of a batch are then correlated and share each clip's
        augmentation, so more epochs are needed (40 instead of 20 for the same accuracy).
    boundary_weight : loss weight of the training windows that are not within one terrain
        (they cross a patch boundary or hold a slow or mixed clip; ``WindowSet.within_terrain``)
        against 1 for the others; 1 (the default): every window alike, as in the paper.
    treble_rolloff : share of the training clips given a random treble roll-off
        (:func:`~classifiers.augment.treble_rolloff_db`); 0 (the default): the paper's set.
    ego_noise, ego_noise_db : a ``motors`` stem of ``data`` (``render-traces --sources
        motors``) and the range of levels, dB, at which the motors are mixed back in
        (:mod:`classifiers.stem_mix`); None (the default): off.
    wheel_balance, wheel_balance_db : likewise a ``left-wheel`` or ``right-wheel`` stem, and the
        range of that wheel's new level; None (the default): off. With either stem each clip's
        spectrogram is computed afresh every epoch, as in noise-aware training.
    stem_share : the share of the training clips each stem is mixed into.
    """

    data: str
    out: str
    model: str = "m4"
    window: int = 5
    batch_size: int = 256
    lr: float = 0.01
    momentum: float = 0.9
    poly_power: float = 0.9
    weight_decay: float = 5e-4
    epochs: int = 30
    patience: int = 5
    augment: bool = True
    noise_aware: bool = False
    init: str | None = None
    snr_mean_db: float = 10.0
    snr_std_db: float = 10.0
    noise_alpha: tuple[float, ...] | None = None
    demand: str | None = None
    noise_scene: str = "window"
    max_windows: int | None = None
    channels: int = 128
    fc_units: int = 256
    lstm_units: int = 128
    seed: int = 0
    min_speed_mps: float = DEFAULT_MIN_SPEED_MPS
    clip_grad_norm: float | None = None
    warmup_iters: int = 0
    normalisation: str = "peak_db"
    threads: int = 0
    run_length: int = 1
    boundary_weight: float = 1.0
    treble_rolloff: float = 0.0
    ego_noise: str | None = None
    ego_noise_db: tuple[float, float] = (-6.0, 16.0)
    wheel_balance: str | None = None
    wheel_balance_db: tuple[float, float] = (-6.0, 16.0)
    stem_share: float = STEM_MIX_PROBABILITY

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"--lr must be a positive learning rate, got {self.lr}")
        if not (math.isfinite(self.momentum) and 0.0 <= self.momentum < 1.0):
            raise ValueError(f"momentum must be in [0, 1), got {self.momentum}")
        if not (math.isfinite(self.poly_power) and self.poly_power >= 0):  # < 0 would make the rate grow
            raise ValueError(f"poly_power must be a finite number >= 0, got {self.poly_power}")
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0):
            raise ValueError(f"weight_decay must be a finite number >= 0, got {self.weight_decay}")
        if self.clip_grad_norm is not None and not (math.isfinite(self.clip_grad_norm) and self.clip_grad_norm > 0):
            # a negative norm would reverse the gradients; leave the option out to clip nothing
            raise ValueError(f"--clip-grad-norm must be a positive norm (or left out), got {self.clip_grad_norm}")
        check_min_speed(self.min_speed_mps)
        check_seed(self.seed, "--seed")
        if self.patience < 1:
            raise ValueError(f"--patience must be at least 1 epoch, got {self.patience}")
        if self.noise_aware:
            if not self.init:
                raise ValueError("--noise-aware fine-tunes a clean model: give it with --init CHECKPOINT")
            # A bad SNR distribution fails here, not after the data are loaded.
            try:
                _sampler(self)
            except ValueError as err:
                raise ValueError(f"{err} (snr_mean_db, snr_std_db and alpha: the CLI's --snr-mean, --snr-std and "
                                 "--noise-alpha)") from None
        elif self.demand is not None or self.noise_alpha is not None:
            option = "--demand" if self.demand is not None else "--noise-alpha"
            raise ValueError(f"{option} sets the noise of noise-aware training: add --noise-aware "
                             f"(and --init CHECKPOINT), or drop {option}")
        if self.noise_scene not in NOISE_SCENES:
            raise ValueError(f"--noise-scene must be one of {', '.join(NOISE_SCENES)}, got {self.noise_scene!r}")
        if self.window < 1:
            raise ValueError(f"--window must be at least 1, got {self.window}")
        if self.batch_size < 1 or self.epochs < 1:
            raise ValueError("--batch-size and --epochs must be positive")
        if self.max_windows is not None and self.max_windows < 1:
            raise ValueError(f"--max-windows must be at least 1 (leave it out for all windows), got {self.max_windows}")
        if self.warmup_iters < 0:
            raise ValueError(f"--warmup must be a number of iterations >= 0, got {self.warmup_iters}")
        if self.threads < 0:
            raise ValueError(f"--threads must be a number of torch threads >= 0 (0: torch's default), got {self.threads}")
        if not (math.isfinite(self.boundary_weight) and self.boundary_weight > 0):
            raise ValueError(f"--boundary-weight must be a positive number, got {self.boundary_weight}")
        if not 0.0 <= self.treble_rolloff <= 1.0:
            raise ValueError(f"--treble-rolloff is a share of the clips, in [0, 1], got {self.treble_rolloff}")
        if not 0.0 <= self.stem_share <= 1.0:
            raise ValueError(f"--stem-share is a share of the clips, in [0, 1], got {self.stem_share}")
        if self.treble_rolloff and not self.augment:
            raise ValueError("--treble-rolloff is one of the augmentations: drop --no-augment, or drop --treble-rolloff")
        if not 1 <= self.run_length <= self.batch_size:
            raise ValueError(f"--run-length must be in [1, --batch-size {self.batch_size}], got {self.run_length}")


class WindowSet:
    """Clips of one split held as int16 audio per episode, and the windows that end in a pure clip.

    ``within_terrain[r]`` marks the windows all of whose clips are pure, of one class and at
    least ``min_speed_mps``: the windows of the paper's recordings, each made on one terrain.
    The others (about a sixth of a generated dataset's) cross a patch boundary or a slow or
    mixed clip; a window's label ``window_labels[r]`` is its last clip's class.
    ``slowest_mps[r]`` is the lowest mean ground speed of window ``r``'s clips, and
    ``trailing_clips[r]`` (1 to ``window``) how many clips at its end are pure clips of its
    label's class: after a patch boundary it counts the clips heard on the new terrain.
    """

    def __init__(self, root: str | Path, split: str | None, window: int, min_speed_mps: float = 0.0) -> None:
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise ValueError(f"window must be a whole number of clips >= 1, got {window!r}")
        self.window = window
        self.excluded_slow = 0  # pure clips left out for moving slower than min_speed_mps
        self.audio: list[np.ndarray] = []
        index, within, slowest, trailing, window_labels = [], [], [], [], []
        for e, (path, sha) in enumerate(shard_paths(root, split)):
            shard = read_shard(path, sha)
            self.audio.append(shard["audio"])
            moving = moving_clips(shard["speed_mps"], min_speed_mps)
            self.excluded_slow += int(np.sum(shard["pure"] & ~moving))
            usable = shard["pure"] & moving
            ends = np.flatnonzero(usable)
            index += [(e, int(i)) for i in ends]
            clips, terrain = window_clips(ends, window), shard["terrain"].astype(np.int64)
            same = shard["pure"][clips] & (terrain[clips] == terrain[ends, None])
            within.append((usable[clips] & same).all(axis=1))
            trailing.append(np.cumprod(same[:, ::-1], axis=1).sum(axis=1))  # the run of same clips at the end
            window_labels.append(terrain[ends])
            slowest.append(shard["speed_mps"][clips].min(axis=1))
        if not index:
            if self.excluded_slow:
                raise DatasetError(f"{root}: split {split!r}: all its {self.excluded_slow} pure clips are slower than "
                                   f"the minimum speed {min_speed_mps} m/s (--min-speed); lower it")
            episodes = len(shard_paths(root, split))
            if not episodes:  # the splits take a tenth each for val and test, one each from three episodes on
                total = len(shard_paths(root))
                raise DatasetError(f"{root}: split {split!r} has no episodes (the dataset has {total}; val and test "
                                   "get one each from three episodes on): generate more data, a larger --hours")
            raise DatasetError(f"{root}: split {split!r} holds no pure clips in its {episodes} episodes; "
                               "generate more data")
        longest = max(len(a) for a in self.audio)
        if window > longest:  # every window would repeat the episode's first clip to fill itself
            raise ValueError(f"--window {window} is longer than the longest episode of split {split!r} "
                             f"({longest} clips); use a window of at most {longest} clips")
        self.index = np.array(index)
        self.within_terrain = np.concatenate(within)
        self.slowest_mps = np.concatenate(slowest)
        self.trailing_clips = np.concatenate(trailing)
        self.window_labels = np.concatenate(window_labels)
        self.log_specs: list[torch.Tensor] | None = None  # see cache_log_spectrograms
        self.clip_samples = self.audio[0].shape[1]

    def __len__(self) -> int:
        return len(self.index)

    def batch(self, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Audio ``(B, W, samples)`` float32 and labels ``(B,)``; windows that would start before
        the episode repeat its first clip (only at the very start of an episode)."""
        e, clips, labels = self._windows(rows)
        out = np.empty((len(rows), self.window, self.clip_samples), dtype=np.float32)
        for j, (ej, cj) in enumerate(zip(e, clips)):
            out[j] = self.audio[ej][cj] / np.float32(32768.0)
        return torch.from_numpy(out), labels

    def cache_log_spectrograms(self, config: FrontEndConfig) -> None:
        """Compute every clip's log spectrogram once (clean training: the STFT is deterministic
        and the augmentations act on its dB values, so each epoch need not repeat it)."""
        window = torch.hamming_window(config.n_fft, periodic=False)
        self.log_specs = [torch.cat([log_spectrogram(torch.from_numpy(a[s : s + 1024] / np.float32(32768.0)), config, window)
                                     for s in range(0, len(a), 1024)]) for a in self.audio]

    def _windows(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, torch.Tensor]:
        """Episode ``(B,)`` and clips ``(B, W)`` of windows ``rows``, and their labels ``(B,)``."""
        e, i = self.index[rows, 0], self.index[rows, 1]
        return e, window_clips(i, self.window), torch.from_numpy(self.window_labels[rows])

    def _cached_log_specs(self) -> list[torch.Tensor]:
        if self.log_specs is None:
            raise RuntimeError("no cached log spectrograms: call cache_log_spectrograms first")
        return self.log_specs

    def batch_log_spectrograms(self, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Like :meth:`batch` from the cache: log spectrograms ``(B, W, bins, frames)`` and labels."""
        e, clips, labels = self._windows(rows)
        log_specs = self._cached_log_specs()
        return torch.stack([log_specs[ek][torch.from_numpy(ck)] for ek, ck in zip(e, clips)]), labels

    def shared_clips(self, rows: np.ndarray) -> tuple[np.ndarray, torch.Tensor, torch.Tensor]:
        """The distinct clips of windows ``rows``: their ``(episode, clip)`` keys ``(U, 2)``, each
        window's clips as indices into them ``(B, W)``, and the labels ``(B,)``."""
        e, clips, labels = self._windows(rows)
        episodes = np.broadcast_to(e[:, None], clips.shape)
        keys, inverse = np.unique(np.stack([episodes.ravel(), clips.ravel()], axis=1), axis=0, return_inverse=True)
        return keys, torch.from_numpy(inverse.reshape(clips.shape)), labels

    def clip_audio(self, keys: np.ndarray) -> torch.Tensor:
        """Audio ``(U, samples)`` float32 of the clips ``keys`` (see :meth:`shared_clips`)."""
        return torch.from_numpy(stack_clips(self.audio, keys))

    def clip_log_spectrograms(self, keys: np.ndarray) -> torch.Tensor:
        """Cached log spectrograms ``(U, bins, frames)`` of the clips ``keys``."""
        log_specs = self._cached_log_specs()
        return torch.stack([log_specs[e][c] for e, c in keys])

    def class_counts(self) -> np.ndarray:
        return np.bincount(self.window_labels, minlength=len(TERRAIN_NAMES))


def epoch_order(n_windows: int, run_length: int, rng: np.random.Generator) -> np.ndarray:
    """A shuffled order of the windows: runs of ``run_length`` consecutive ones (the windows are
    stored episode by episode in time order), the runs in random order."""
    if run_length == 1:
        return rng.permutation(n_windows)
    runs = np.arange(0, n_windows, run_length)
    return np.concatenate([np.arange(r, min(r + run_length, n_windows)) for r in rng.permutation(runs)])


def settings_differ(saved: dict[str, Any], cfg: TrainConfig) -> list[str]:
    """The settings in which ``cfg`` differs from a run's saved configuration, as text, leaving out
    :data:`CHANGEABLE_ON_RESUME`. A setting added to :class:`TrainConfig` since that run was saved
    counts at its default, which keeps the earlier behaviour (so an interrupted run of an older
    version resumes)."""
    defaults = {f.name: f.default for f in fields(TrainConfig) if f.default is not MISSING}
    saved = {**defaults, **_SAVED_BEFORE_FIELD, **saved}
    return [f"{name}: that run {saved.get(name)!r}, this one {value!r}"
            for name, value in plain(asdict(cfg)).items()
            if name not in CHANGEABLE_ON_RESUME and name not in PLACES and saved.get(name) != value]


PLACES = frozenset({"data", "out"})
"""Settings that name places, not compared as text on resume: ``--out`` is the run resumed
(its ``.last.pt`` was found there, however the path is spelled) and ``--data`` is compared by
the checkpoint's manifest id, so "data/small/", "../data/small" and a moved copy are the same
data, and other data at the same path is not."""


def poly_lr(lr0: float, iteration: int, max_iterations: int, power: float, warmup: int = 0) -> float:
    """The paper's poly policy ``lr0 (1 - n / n_max)^c``, after an optional linear warmup."""
    if iteration < warmup:
        return lr0 * (iteration + 1) / warmup
    return lr0 * max(0.0, 1.0 - iteration / max(max_iterations, 1)) ** power


def _sampler(cfg: TrainConfig) -> Any:
    """The noise-aware sampler of ``cfg`` (its SNR distribution and Dirichlet concentrations)."""
    from terrain_gym.audio.noise import NoiseAwareSampler

    if cfg.noise_alpha is None:
        return NoiseAwareSampler(snr_mean_db=cfg.snr_mean_db, snr_std_db=cfg.snr_std_db)
    return NoiseAwareSampler(snr_mean_db=cfg.snr_mean_db, snr_std_db=cfg.snr_std_db, alpha=tuple(cfg.noise_alpha))


def _corrupt(audio: torch.Tensor, rng: np.random.Generator, cfg: TrainConfig, bank: Any,
             scenes: np.ndarray | None = None) -> torch.Tensor:
    """Noise-aware corruption of the clips of ``audio`` (``(..., samples)``). ``scenes`` gives
    each clip (in ``audio.reshape(-1, samples)`` order) a scene number: the clips of a scene
    share one draw of the sampler and a contiguous noise segment, each clip mixed at the drawn
    SNR as the evaluation does. With ``cfg.noise_scene == "clip"`` or no ``scenes`` every clip is
    its own scene. All-zero clips stay silent."""
    from terrain_gym.audio.noise import mix_at_snr

    sampler = _sampler(cfg)
    flat = audio.reshape(-1, audio.shape[-1]).numpy()
    n_samples = flat.shape[1]
    if scenes is None or cfg.noise_scene == "clip":
        scenes = np.arange(len(flat))
    out = np.empty_like(flat)
    starts = np.flatnonzero(np.r_[True, scenes[1:] != scenes[:-1]])
    for first, stop in zip(starts, np.r_[starts[1:], len(flat)]):
        draw = sampler.sample(rng)
        noise = bank.segment(draw.category, (stop - first) * n_samples, rng).reshape(-1, n_samples)
        for k in range(first, stop):
            out[k] = mix_at_snr(flat[k], noise[k - first], draw.snr_db)[0] if np.any(flat[k]) else flat[k]
    return torch.from_numpy(out).reshape(audio.shape)


def _run_scenes(keys: np.ndarray) -> np.ndarray:
    """Scene numbers of the distinct clips ``keys`` (``(U, 2)`` sorted (episode, clip) pairs):
    a new scene wherever the episode changes or clips stop being consecutive, so each run of
    consecutive windows hears one noise condition."""
    breaks = (np.diff(keys[:, 0]) != 0) | (np.diff(keys[:, 1]) > 1)
    return np.cumsum(np.r_[False, breaks])


def window_loss(logits: torch.Tensor, labels: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
    """Cross-entropy of a batch of windows: the mean, or with ``weight`` ``(B,)`` the weighted mean
    (see ``TrainConfig.boundary_weight``)."""
    if weight is None:
        return nn.functional.cross_entropy(logits, labels)
    return (nn.functional.cross_entropy(logits, labels, reduction="none") * weight).sum() / weight.sum()


def _training_logits(model: DCNN, frontend: FrontEnd, data: WindowSet, rows: np.ndarray, cfg: TrainConfig,
                     augment: Callable[[torch.Tensor], torch.Tensor] | None, rng: np.random.Generator,
                     noise_bank: Any, stems: Sequence[StemMix] = (),
                     generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Logits and labels of the training windows ``rows`` (sources re-levelled by ``stems``, in
    order, noise mixed in when ``noise_bank``: then from the audio, else from the cached
    spectrograms)."""
    from_audio = noise_bank is not None or bool(stems)

    def features_of(audio: torch.Tensor, keys: np.ndarray | None, scenes: np.ndarray) -> torch.Tensor:
        for stem in stems:
            assert keys is not None  # both callers below give the clips' keys whenever there are stems
            audio = stem.mix(audio.reshape(len(keys), -1), keys, generator).reshape(audio.shape)
        if noise_bank is not None:
            audio = _corrupt(audio, rng, cfg, noise_bank, scenes)
        return frontend(audio, augment)

    keys: np.ndarray | None  # each clip's (episode, clip)
    if cfg.run_length > 1:  # each distinct clip once, its features shared by its windows
        keys, shared, labels = data.shared_clips(rows)
        if from_audio:
            features = features_of(data.clip_audio(keys), keys, _run_scenes(keys))
        else:
            features = frontend.from_log_spectrogram(data.clip_log_spectrograms(keys), augment)
        return model.head(model.clip_features(features)[shared]), labels
    if from_audio:
        audio, labels = data.batch(rows)  # (B, W, samples)
        keys = None  # each clip's (episode, clip), window by window: only the stems need them
        if stems:
            e, clips, _ = data._windows(rows)
            keys = np.stack([np.repeat(e, data.window), clips.ravel()], axis=1)
        features = features_of(audio, keys, np.repeat(np.arange(len(rows)), data.window))  # a scene per window
    else:
        specs, labels = data.batch_log_spectrograms(rows)
        features = frontend.from_log_spectrogram(specs, augment)
    return model(features).logits, labels


def _noisy_validation(model: DCNN, frontend: FrontEnd, data: WindowSet, cfg: TrainConfig, bank: Any) -> dict[str, Any]:
    """Noise-aware runs select and stop on validation clips corrupted by the same sampler (the
    same draws every epoch): on clean validation the least adapted epoch would win."""
    rng = np.random.default_rng([cfg.seed, 0x5A1])
    model.eval()
    predicted = predict_windows(model, frontend, data,  # each call: one episode's clips
                             lambda a: _corrupt(a, rng, cfg, bank, np.arange(len(a)) // VALIDATION_SCENE_CLIPS))
    return metrics_from_confusion(confusion_of(data.window_labels, predicted))


@torch.no_grad()
def evaluate(model: DCNN, frontend: FrontEnd, data: WindowSet, batch_size: int = 256) -> dict[str, Any]:
    """Accuracy, macro precision and recall, per-class recall and the confusion matrix."""
    model.eval()
    truth, predicted = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)]  # so that no window concatenates
    cached = getattr(data, "log_specs", None) is not None
    for start in range(0, len(data), batch_size):
        rows = np.arange(start, min(start + batch_size, len(data)))
        if cached:
            specs, labels = data.batch_log_spectrograms(rows)
            logits = model(frontend.from_log_spectrogram(specs)).logits
        else:
            audio, labels = data.batch(rows)
            logits = model(frontend(audio)).logits
        truth.append(labels.numpy())
        predicted.append(logits.argmax(-1).numpy())
    return metrics_from_confusion(confusion_of(np.concatenate(truth), np.concatenate(predicted)))


def _check_init_architecture(cfg: TrainConfig, theirs: DCNNConfig, window: int) -> None:
    """Refuse an ``--init`` checkpoint whose architecture is not the one the flags ask for (it
    would be trained and recorded under settings it does not have), naming what differs."""
    asked = DCNNConfig.variant(cfg.model, n_frames=theirs.n_frames, window=max(window, 1), channels=cfg.channels,
                               fc_units=cfg.fc_units, lstm_units=cfg.lstm_units)
    flags = {"window": "--window ", "channels": "channels=", "fc_units": "fc_units=", "lstm_units": "lstm_units="}
    if not asked.lstm:  # m1 and m2 take one clip whatever --window says: the model's difference says it all
        flags.pop("window")
    differ = [f"{flag}{getattr(asked, k)} (the checkpoint: {getattr(theirs, k)})"
              for k, flag in flags.items() if getattr(asked, k) != getattr(theirs, k)]
    if (asked.gsp, asked.lstm) != (theirs.gsp, theirs.lstm):
        name = next(n for n, f in VARIANTS.items() if (f["gsp"], f["lstm"]) == (theirs.gsp, theirs.lstm))
        differ.insert(0, f"--model {cfg.model} (the checkpoint: {name})")
    if differ:
        raise ValueError(f"--init {cfg.init} is another architecture than asked: {'; '.join(differ)}; "
                         "pass the checkpoint's settings, or train from scratch without --init")


def _check_adapted_init(cfg: TrainConfig, adaptations: list[dict[str, Any]], data_id: str, resume: bool) -> None:
    """Refuse to fine-tune an adapted ``--init`` on the very data its adaptation mapped away from:
    heard through the adapted front end, the model would unlearn the adaptation."""
    away = [a for a in adaptations if a["reference"].get("data_manifest_id") == data_id]
    if away and not resume:
        raise ValueError(f"--init {cfg.init} is adapted from the microphone of --data {cfg.data} to another "
                         f"({source_name(away[-1]['target'])}): trained on {cfg.data} through that front end, the model would "
                         f"unlearn the adaptation; fine-tune the checkpoint it was adapted from "
                         f"({away[-1]['checkpoint']}) and adapt the result again (adapt-classifier)")


def _check_out(cfg: TrainConfig, resume: bool, last_path: Path) -> None:
    """Refuse an ``--out`` that this run must not write: one holding another run (without
    ``--resume``), none to resume (with it), an unwritable path, or a file that is not a checkpoint."""
    if resume and not last_path.is_file():  # as train-agent: a mistyped --out is not a new run
        raise FileNotFoundError(f"--resume: no {last_path} to resume from; start without --resume")
    if not resume and last_path.is_file():  # as train-agent: a new run there overwrote an interrupted one's state
        raise ValueError(f"--out {cfg.out} holds a run already ({last_path.name}): add --resume to continue it (a "
                         f"finished run resumes as done), or delete {last_path} (or give another --out) to train afresh")
    check_writable_file(cfg.out, "--out")  # now, not after the first epoch
    out_file = Path(cfg.out)
    init_file = resolve_checkpoint(cfg.init) if cfg.init else None
    if init_file is not None and not resume and out_file.is_file() and init_file.resolve() == out_file.resolve():
        raise ValueError(f"--out {cfg.out} is the --init checkpoint, which training would overwrite; give another "
                         "--out (or copy the checkpoint and --init the copy)")
    if out_file.is_file() and out_file.stat().st_size > 0 and not is_torch_file(out_file):  # a checkpoint or an empty file is replaced
        raise ValueError(f"--out {cfg.out} is a file and not a checkpoint, which training would overwrite; "
                         "give another --out (a .pt path), or delete that file first")


def _check_resumable(previous: Any, cfg: TrainConfig, last_path: Path, data_id: str) -> None:
    """Refuse to resume the run saved in ``previous`` (its ``.last.pt``) with other settings or on
    other data: the data compared by manifest id, or by path for checkpoints that record none."""
    saved = previous.meta["extra"].get("train_config") or {}
    if previous.meta["extra"].get("torch_threads") is not None:
        # The threads are compared by the count in force (_check_threads), not as the flag: a run
        # of --threads 0 on 8 cores goes on with --threads 8 elsewhere, as that check advises.
        saved = {**saved, "threads": cfg.threads}
    differ = settings_differ(saved, cfg)
    if differ:
        raise ValueError(f"{last_path} was written by a run with other settings ({'; '.join(differ)}); "
                         "rerun with those or drop --resume")
    theirs = previous.meta["data_manifest_id"]
    saved_data = (previous.meta["extra"].get("train_config") or {}).get("data")
    if not theirs and saved_data is not None and Path(saved_data).resolve() != Path(cfg.data).resolve():
        raise ValueError(f"{last_path} was trained on {saved_data}, not {cfg.data} (it records no manifest id to "
                         "compare the data by); resume with that --data, or drop --resume")
    if theirs and theirs != data_id:  # other data (at the same --data path or another)
        raise ValueError(f"{last_path} was trained on another dataset (manifest id {theirs}) than the one now in "
                         f"{cfg.data} ({data_id}); resume on that dataset, or drop --resume")


def _versions() -> dict[str, Any]:
    """The machine and libraries of a training run: ``bench.machine_info``'s (as the benchmarks and
    evaluate-agent record it; PyBullet's, which the classifier never uses, left out), with torch's
    and scipy's versions."""
    import scipy

    from terrain_gym.bench import machine_info

    return {**machine_info(physics=False), "torch": torch.__version__, "scipy": scipy.__version__}  # no pybullet banner


def _check_threads(previous: Any, cfg: TrainConfig, last_path: Path, threads: int) -> None:
    """Refuse to resume on another number of torch threads than the run's (``--threads 0`` is
    the machine's core count): the same run would go on with sums rounded otherwise."""
    theirs = previous.meta["extra"].get("torch_threads")  # checkpoints before 0.24.0 record none
    state = previous.meta["extra"].get("state") or {}
    if state.get("epoch", 0) >= cfg.epochs or state.get("stale", 0) >= cfg.patience:
        return  # a finished run resumes as done: it trains no further, on any count
    if theirs is not None and theirs != threads:
        given = f"--threads {cfg.threads}" if cfg.threads else "--threads 0: this machine's cores"
        raise ValueError(f"{last_path} was trained on {theirs} torch threads, this run has {threads} ({given}); "
                         f"resume with --threads {theirs}: another count rounds the sums otherwise, and the run "
                         "would not go on as it would have")


def train(cfg: TrainConfig, resume: bool = False, log: Callable[[str], None] = print,
          progress: bool = True) -> dict[str, Any]:
    """Train (or fine-tune, or resume) a model; returns the best validation metrics and history.

    A lock file ``.NAME.last.pt.lock`` beside ``--out`` is held while it runs: a second run of the
    same ``--out`` (or ``.last.pt``) is refused, not interleaved with this one's checkpoints."""
    last_path = last_checkpoint_path(cfg.out)
    with output_lock(last_path.with_name(f".{last_path.name}.lock"), f"--out {cfg.out}"):
        return _train(cfg, resume, log, progress, last_path)


def _train(cfg: TrainConfig, resume: bool, log: Callable[[str], None], progress: bool,
           last_path: Path) -> dict[str, Any]:
    from tqdm import tqdm

    _check_out(cfg, resume, last_path)
    manifest = read_manifest(cfg.data)
    stems = [StemMix(cfg.data, stem, "train", level_db, option, cfg.stem_share)  # a bad stem fails first
             for option, stem, level_db in (("--ego-noise", cfg.ego_noise, cfg.ego_noise_db),
                                            ("--wheel-balance", cfg.wheel_balance, cfg.wheel_balance_db)) if stem]
    clip_samples = clip_samples_of(manifest)
    window = cfg.window if cfg.model in ("m3", "m4") else 1
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng([cfg.seed, 0x7A1])
    generator = torch.Generator().manual_seed(cfg.seed)
    train_set = WindowSet(cfg.data, "train", window, cfg.min_speed_mps)
    val_set = WindowSet(cfg.data, "val", window, cfg.min_speed_mps)
    fe_config = FrontEndConfig(clip_samples=clip_samples, normalisation=cfg.normalisation)
    lr0 = cfg.lr
    # What a rerun needs beside the settings: the thread count in force (another rounds the sums
    # differently: 1e-4 in the weights after 4 epochs), the libraries, the --init file's content.
    run_info: dict[str, Any] = {"torch_threads": torch.get_num_threads(), "versions": _versions()}
    if cfg.init:
        init_path = resolve_checkpoint(cfg.init)
        start = load_checkpoint(init_path)
        model, frontend = start.model, start.frontend
        run_info["init"] = {"sha256": sha256_of(init_path), "code_version": start.meta["code_version"]}
        if frontend.config.clip_samples != fe_config.clip_samples:
            raise ValueError(f"--init {cfg.init} was trained on {frontend.config.clip_ms:.0f} ms clips, the data has "
                             f"{fe_config.clip_ms:.0f} ms; give an --init of {fe_config.clip_ms:.0f} ms clips, train "
                             f"without --init, or use data of {frontend.config.clip_ms:.0f} ms clips (generate "
                             f"--clip-ms {frontend.config.clip_ms:.0f})")
        _check_init_architecture(cfg, model.config, window)
        if frontend.config.normalisation != cfg.normalisation and not resume:
            # The --init front end is kept: the flag went unused while train_config recorded it (before 0.30.0).
            raise ValueError(f"--init {cfg.init} normalises by the maximum as {frontend.config.normalisation!r}, not "
                             f"--normalisation {cfg.normalisation}: fine-tuning keeps the checkpoint's front end; pass "
                             f"--normalisation {frontend.config.normalisation}, or train from scratch without --init")
        adaptations = start.meta["extra"].get("adaptations")
        if adaptations:  # its front end is kept, adapted: the record of how goes with it
            _check_adapted_init(cfg, adaptations, manifest_id(cfg.data), resume)
            run_info["adaptations"] = adaptations
            log(f"note: --init {cfg.init} is adapted to another microphone (adapt-classifier, --target "
                f"{source_name(adaptations[-1]['target'])}); training keeps its adapted front end, so --data should be heard "
                "through that microphone. To fine-tune on the microphone it was trained on, fine-tune the checkpoint "
                f"it was adapted from ({adaptations[0]['checkpoint']}) and adapt the result again")
        if cfg.noise_aware:
            lr0 = cfg.lr / 10.0  # paper 3.3: fine-tuning from the clean weights at a tenth of the rate
    else:
        model = DCNN(DCNNConfig.variant(cfg.model, n_frames=fe_config.n_frames, window=max(window, 1),
                                        channels=cfg.channels, fc_units=cfg.fc_units, lstm_units=cfg.lstm_units))
        frontend = FrontEnd(fe_config)
        # The dataset mean spectrum, from the training clips (last clip of each window).
        frontend.fit_mean(train_set.batch(np.arange(s, min(s + 512, len(train_set))))[0][:, -1]
                          for s in range(0, len(train_set), 512))
    optimizer = torch.optim.SGD(model.parameters(), lr=lr0, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    per_epoch = min(len(train_set), cfg.max_windows or len(train_set))
    iters_per_epoch = math.ceil(per_epoch / cfg.batch_size)
    max_iters = cfg.epochs * iters_per_epoch
    state: dict[str, Any] = {"epoch": 0, "iteration": 0, "best_accuracy": -1.0, "stale": 0, "history": []}
    # evaluation finds test episodes that were this data's training episodes (same seed)
    seed = manifest["parameters"].get("seed")
    data_info = {"data_seed": None if seed is None else int(seed), "data_episodes": len(manifest["episodes"])}
    data_id = manifest_id(cfg.data)
    if resume:
        previous = load_checkpoint(last_path)
        _check_resumable(previous, cfg, last_path, data_id)
        _check_threads(previous, cfg, last_path, run_info["torch_threads"])
        if cfg.init:  # the file the run started from, as it recorded it: that path may hold another file now
            kept = previous.meta["extra"].get("init")
            if kept is None:  # a run before 0.24.0: what it started from is not known
                run_info.pop("init")
            else:
                run_info["init"] = kept
            if "adaptations" in previous.meta["extra"]:  # as the run recorded them, as "init" above
                run_info["adaptations"] = previous.meta["extra"]["adaptations"]
            else:
                run_info.pop("adaptations", None)
        model.load_state_dict(previous.model.state_dict())
        frontend.load_state_dict(previous.frontend.state_dict())
        optimizer.load_state_dict(previous.meta["extra"]["optimizer"])
        state = previous.meta["extra"]["state"]
        saved_rng = previous.meta["extra"].get("rng_state")
        if saved_rng is not None:  # where the interrupted run's random streams stood: it goes on as uninterrupted
            rng.bit_generator.state = saved_rng["numpy"]
            generator.set_state(saved_rng["torch_generator"])
            torch.set_rng_state(saved_rng["torch"])
        else:  # a .last.pt before 0.20.0 kept no streams: new ones for the epochs left
            rng = np.random.default_rng([cfg.seed, 0x7A1, state["epoch"]])
            generator.manual_seed(cfg.seed + 1000 * state["epoch"])
        log(f"resuming after epoch {state['epoch']} (best val accuracy {100 * state['best_accuracy']:.2f} %)")
    if not cfg.noise_aware and not stems:
        train_set.cache_log_spectrograms(frontend.config)
    val_set.cache_log_spectrograms(frontend.config)
    noise_bank = val_noise_bank = None
    if cfg.noise_aware:
        from terrain_gym.audio.noise import NoiseBank

        noise_bank = NoiseBank.create(np.random.default_rng([cfg.seed, 0xB4]), 30.0, cfg.demand)
        # Validation's own stand-ins (seeded apart; before 0.21.0 it heard the training noise), so that the
        # epoch kept is chosen on noise the model has not trained on (DEMAND recordings are shared by both).
        val_noise_bank = NoiseBank.create(np.random.default_rng([cfg.seed, 0xB5]), 30.0, cfg.demand)
        log(f"training noise: {noise_bank.describe()}")
    augment_config = AugmentConfig(rolloff_probability=cfg.treble_rolloff,
                                   bin_hz=frontend.config.sample_rate / frontend.config.n_fft)
    augment = (lambda s: augment_log_spectrogram(s, generator, augment_config)) if cfg.augment else None
    window_weight = (None if cfg.boundary_weight == 1.0 else  # 1: the plain mean, as in the paper
                     torch.from_numpy(np.where(train_set.within_terrain, 1.0, cfg.boundary_weight).astype(np.float32)))
    while state["epoch"] < cfg.epochs and state["stale"] < cfg.patience:
        model.train()
        order = epoch_order(len(train_set), cfg.run_length, rng)[:per_epoch]
        started = time.perf_counter()
        total_loss = 0.0
        bar = tqdm(range(iters_per_epoch), desc=f"epoch {state['epoch'] + 1}/{cfg.epochs}", disable=not progress, leave=False)
        for b in bar:
            rows = order[b * cfg.batch_size : (b + 1) * cfg.batch_size]
            for group in optimizer.param_groups:
                group["lr"] = poly_lr(lr0, state["iteration"], max_iters, cfg.poly_power, cfg.warmup_iters)
            logits, labels = _training_logits(model, frontend, train_set, rows, cfg, augment, rng, noise_bank,
                                              stems, generator)
            loss = window_loss(logits, labels, None if window_weight is None else window_weight[torch.from_numpy(rows)])
            optimizer.zero_grad()
            loss.backward()
            if cfg.clip_grad_norm:
                grad_norm = float(nn.utils.clip_grad_norm_(model.parameters(), cfg.clip_grad_norm))
                state["max_grad_norm"] = max(state.get("max_grad_norm", 0.0), grad_norm)
            optimizer.step()
            state["iteration"] += 1
            total_loss += loss.item()
            bar.set_postfix(loss=f"{loss.item():.3f}")
        if val_noise_bank is not None:
            val = _noisy_validation(model, frontend, val_set, cfg, val_noise_bank)
        else:
            val = evaluate(model, frontend, val_set)
        state["epoch"] += 1
        entry = {"epoch": state["epoch"], "loss": total_loss / iters_per_epoch, "val_accuracy": val["accuracy"],
                 "seconds": round(time.perf_counter() - started, 1)}
        state["history"].append(entry)
        log(f"epoch {entry['epoch']}: loss {entry['loss']:.4f}, {'noisy ' if cfg.noise_aware else ''}val accuracy "
            f"{100 * val['accuracy']:.2f} % ({entry['seconds']} s)")
        # lr0: the rate used (a noise-aware run's lr / 10), beside train_config's --lr.
        extra = {"train_config": asdict(cfg), "lr0": lr0, "val": val, "history": state["history"], **data_info,
                 **run_info}
        with interrupts_deferred():  # Ctrl-C between the two saves left a best model with no .last.pt to resume
            if val["accuracy"] > state["best_accuracy"]:
                state["best_accuracy"], state["stale"] = val["accuracy"], 0
                save_checkpoint(cfg.out, model, frontend, data_manifest_id=data_id, extra=extra)
            else:
                state["stale"] += 1
            save_checkpoint(last_path, model, frontend, data_manifest_id=data_id,
                            extra={**extra, "optimizer": optimizer.state_dict(), "state": state,
                                   "rng_state": {"numpy": rng.bit_generator.state,
                                                 "torch_generator": generator.get_state(),
                                                 "torch": torch.get_rng_state()}})
    best = load_checkpoint(cfg.out)
    # The saved model is that of the first epoch reaching the best accuracy (only a better one replaces it).
    best_epoch = next((e["epoch"] for e in state["history"] if e["val_accuracy"] == state["best_accuracy"]), None)
    return {"best_val_accuracy": state["best_accuracy"], "val_noisy": cfg.noise_aware, "lr0": lr0,
            "epochs": state["epoch"], "best_epoch": best_epoch,
            "history": state["history"],
            "val": best.meta["extra"]["val"], "train_windows": len(train_set), "val_windows": len(val_set),
            "train_class_counts": train_set.class_counts().tolist(), "excluded_slow": train_set.excluded_slow}
