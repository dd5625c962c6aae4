"""The dataset generator: drive, render, label and shard synthetic terrain audio.

``terrain-gym generate`` plans ``ceil(hours * 3600 / episode length)`` episodes (see
:mod:`.episodes`), runs each one (physics, then audio, then files) in worker processes, and
writes the files described in :mod:`.shards`. An episode is a pure function of the dataset
seed and its index, so the output is byte-identical whatever the worker count or backend;
every file is written atomically and an episode's record is written last, so an interrupted
run resumes where it stopped: finished episodes are verified and skipped, and the manifest is
rebuilt from the records and verified.
"""

from __future__ import annotations

import errno
import json
import math
import numbers
import os
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, fields
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from terrain_gym import __version__
from terrain_gym.arguments import check_seed
from terrain_gym.audio import SAMPLE_RATE, SOURCES
from terrain_gym.audio.controls import path_heights
from terrain_gym.audio.microphones import MICROPHONE_CHOICES, RANDOM_MICROPHONE, seeded_microphone
from terrain_gym.audio.noise import (
    NOISE_CATEGORIES,
    SNR_STD_MAX_DB,
    NoiseAwareSampler,
    NoiseBank,
    check_demand_covers,
    check_snr_db,
    demand_checksums,
    load_demand,
    mix_at_snr,
)
from terrain_gym.audio.bankgen import SHIPPED_BANK, bank_option
from terrain_gym.audio.renderer import AcousticRenderer
from terrain_gym.audio.samplebank import SampleBank, bank_checksums, bank_signature
from terrain_gym.audio.wavio import quantize_int16, write_wav_int16
from terrain_gym.courses import Course, Segment
from terrain_gym.dataset.episodes import EpisodePlan, assign_splits, check_distinct_courses, plan_episode
from terrain_gym.dataset.shards import (
    FORMAT,
    DatasetError,
    LABEL_FIELDS,
    PATH_FIELDS,
    SHARD_FIELDS,
    SPLITS,
    verify_dataset,
    write_npz,
)
from terrain_gym.fileio import (
    LOCK_NAME,
    check_writable_folder,
    copy_file,
    output_lock,
    remove_stale_temporaries,
    sha256_of,
    stale_sweeps_deferred,
    write_json,
)
from terrain_gym.simulator import SimConfig, TerrainSimulator
from terrain_gym.terrains import TERRAIN_NAMES
from terrain_gym.trace import ContactTrace

LABEL_FRAME_S = 0.01
"""Label-track frame: 10 ms (the paper labels whole recordings; 10 ms resolves boundaries)."""

LOCATIONS_PER_EPISODE = 1000
"""Global location index = episode * 1000 + patch index (an episode has 9 patches)."""

RENDER_CHUNK_STEPS = 240  # 1 s: long chunks render fastest (see benchmarks/bench_audio.py)


DEFAULT_SNR_STD_DB = 10.0
"""The noise-aware sampler's SNR spread: SNR ~ N(mean, 10 dB) (paper section 3.3)."""


@dataclass(frozen=True)
class GenerateParams:
    """Everything that determines a generated dataset (stored in its manifest).

    Attributes
    ----------
    hours : total audio to generate, hours.
    clip_ms : clip length of the shards, ms (a multiple of 10 ms).
    seed : dataset seed.
    mic : ``shotgun``, ``phone`` or ``random`` (a new placement and chain for every episode,
        drawn from its seed by :func:`~terrain_gym.audio.microphones.random_microphone`).
    noise : ``none``, ``aware`` (the paper's noise-aware sampler per clip) or a category.
    snr_db : SNR for a fixed category; the sampler's mean SNR with ``aware``.
    snr_std_db : the sampler's SNR standard deviation with ``aware``.
    seconds_per_class : driving time per class and episode (the episode is nine of these).
    bank : sample-bank folder, or ``None`` for the procedural model.
    demand : a DEMAND folder whose recordings replace the synthetic noise stand-ins (white
        stays synthetic), or ``None``; needs ``noise`` other than ``none``. The manifest's
        parameters hold the checksums of the recordings it found (``demand_sha256``).
    sources : ``all``, or ``wheels``, ``motors``, ``left-wheel`` or ``right-wheel`` alone: a stem
        of the same drives, clip for clip, for re-mixing augmentations (``train-classifier
        --ego-noise`` takes a ``motors`` stem of its training data, ``--wheel-balance`` a one-wheel
        stem); needs ``noise`` ``none``.
    """

    hours: float
    clip_ms: int = 200
    seed: int = 0
    mic: str = "shotgun"
    noise: str = "none"
    snr_db: float | None = None
    snr_std_db: float = DEFAULT_SNR_STD_DB
    seconds_per_class: float = 6.0
    bank: str | None = None
    demand: str | None = None
    sources: str = "all"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.hours) and self.hours > 0):
            raise ValueError(f"--hours must be a positive number, got {self.hours}")
        ms = self.clip_ms
        if isinstance(ms, bool) or not isinstance(ms, numbers.Real) or not float(ms).is_integer() or ms <= 0:
            raise ValueError(f"--clip-ms must be a whole number of ms, a positive multiple of 10, got {ms!r}")
        if self.clip_ms % 10:
            raise ValueError(f"--clip-ms must be a positive multiple of 10 ms, got {self.clip_ms}")
        object.__setattr__(self, "clip_ms", int(self.clip_ms))  # 200.0 was written as such and read back refused
        allowed = ("none", "aware", *NOISE_CATEGORIES)
        if self.noise not in allowed:
            raise ValueError(f"unknown --noise {self.noise!r}; choose one of: {', '.join(allowed)}")
        if self.noise not in ("none", "aware") and (self.snr_db is None or not math.isfinite(self.snr_db)):
            raise ValueError(f"--noise {self.noise} needs a finite --snr in dB")
        if self.snr_db is not None:
            check_snr_db(self.snr_db)
            if self.noise == "none":  # it would be recorded in the manifest and mean nothing
                raise ValueError(f"--snr {self.snr_db:g} sets the level of the noise, but --noise none mixes "
                                 "in none: drop --snr, or name a --noise (aware or a category)")
        if self.snr_std_db != DEFAULT_SNR_STD_DB and self.noise != "aware":
            raise ValueError(f"--snr-std {self.snr_std_db:g} is the noise-aware sampler's spread; with --noise "
                             f"{self.noise} the SNR is {'fixed' if self.noise != 'none' else 'not used'}: "
                             "drop --snr-std, or use --noise aware")
        if not (math.isfinite(self.snr_std_db) and 0.0 <= self.snr_std_db <= SNR_STD_MAX_DB):
            raise ValueError(f"--snr-std must be a number of dB in [0, {SNR_STD_MAX_DB:g}], got {self.snr_std_db}")
        check_seed(self.seed, "--seed")
        if self.demand is not None and self.noise == "none":
            raise ValueError("--demand needs --noise aware or a category: with --noise none no noise is mixed in")
        if self.mic not in MICROPHONE_CHOICES:
            raise ValueError(f"unknown --mic {self.mic!r}; choose one of: {', '.join(MICROPHONE_CHOICES)}")
        if self.sources not in SOURCES:
            raise ValueError(f"unknown --sources {self.sources!r}; choose one of: {', '.join(SOURCES)}")
        if self.sources != "all" and self.noise != "none":
            raise ValueError(f"--sources {self.sources} renders a stem for re-mixing, whose SNR would mean "
                             "nothing: use --noise none")
        if not 1.0 <= self.seconds_per_class <= 600.0:
            raise ValueError(f"--seconds-per-class must be in [1, 600], got {self.seconds_per_class}")
        if self.clip_ms > 1000 * self.seconds_per_class:  # training then said "generate more data"
            raise ValueError(f"--clip-ms {self.clip_ms} is longer than each patch is driven (--seconds-per-class "
                             f"{self.seconds_per_class:g} s), so no clip would lie on one terrain; use a shorter "
                             "--clip-ms or a larger --seconds-per-class")
        if isinstance(self.demand, str) and not self.demand.strip():  # "" is the working folder
            raise ValueError("--demand is empty: give a folder")
        object.__setattr__(self, "bank", bank_option(self.bank))  # "none": the procedural wheels; "" refused
        # Folders as absolute paths: a relative one, stored as typed, named another folder (or
        # none) when the dataset was resumed or re-rendered from elsewhere.
        for name in ("bank", "demand"):
            value = getattr(self, name)
            if value is not None and not (name == "bank" and value == SHIPPED_BANK):
                object.__setattr__(self, name, str(Path(value).resolve()))

    @property
    def clip_samples(self) -> int:
        return self.clip_ms * SAMPLE_RATE // 1000

    @property
    def n_episodes(self) -> int:
        return max(1, math.ceil(self.hours * 3600.0 / (len(TERRAIN_NAMES) * self.seconds_per_class)))

    def as_dict(self) -> dict[str, Any]:
        """The manifest's parameters; with ``demand`` or a ``bank`` folder, the checksums of their
        recordings too (the shipped bank is fixed by ``generator_version``)."""
        extra = {"demand_sha256": demand_checksums(self.demand)} if self.demand is not None else {}
        if self.bank not in (None, SHIPPED_BANK) and Path(self.bank).is_dir():  # a missing one is named later
            extra["bank_sha256"] = bank_checksums(self.bank)
        return {**asdict(self), **extra, "sample_rate": SAMPLE_RATE, "physics_hz": SimConfig().physics_hz,
                "generator_version": __version__}


def episode_name(index: int) -> str:
    return f"episode_{index:05d}"


# -- physics -------------------------------------------------------------------------------------
def drive_episode(plan: EpisodePlan, config: SimConfig | None = None) -> tuple[Course, ContactTrace]:
    """Drive the planned course: each segment at its speed, with its stop; return the trace."""
    course = Course(plan.segments, np.random.default_rng(plan.seed), name=episode_name(plan.index))
    starts = np.array([p.x_min for p in course.patches])
    ends = np.array([p.x_max for p in course.patches])
    limit = 1.5 * plan.nominal_s + 15.0
    pieces = []
    with TerrainSimulator(course, config, camera=False) as sim:
        decide = max(1, int(round(0.05 * sim.config.physics_hz)))  # speed decisions every 50 ms
        stop_left = [s for s in plan.stops_s]
        stopping_since: float | None = None
        stopping_on = -1  # the patch whose stop the timer counts
        # The episode ends when the drive axle reaches the end of the course, so the last
        # segment is driven in full (the chassis front overhangs the end).
        end = float(ends[-1]) - 0.02
        while sim.time_s < limit:
            x = sim.base_pose()[0][0] + sim.geometry.axle_ahead_m
            if x >= end:
                break
            k = int(np.clip(np.searchsorted(starts, x, side="right") - 1, 0, len(starts) - 1))
            target = plan.speeds_mps[k]
            middle = 0.5 * (starts[k] + ends[k])
            if stop_left[k] > 0 and x >= middle:
                if stopping_since is None or stopping_on != k:  # 0.27.0: a stop not held before (the robot
                    stopping_since, stopping_on = sim.time_s, k  # braked past its patch) cut this one short
                target = 0.0
                if sim.time_s - stopping_since >= stop_left[k] + plan.speeds_mps[k] / sim.config.max_acceleration_mps2:
                    stop_left[k], stopping_since = 0.0, None  # braking time + the stop itself
            sim.set_target_speed(target)
            sim.step(decide)
            if sim.pending_steps >= 2400:  # drain in 10 s pieces
                pieces.append(sim.drain_trace())
        pieces.append(sim.drain_trace())
    return course, ContactTrace.concatenate(pieces)


# -- audio and labels ------------------------------------------------------------------------------
def _noise_per_clip(params: GenerateParams, n_clips: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Noise category index (-1 clean) and SNR (inf clean) of every clip."""
    if params.noise == "none":
        return np.full(n_clips, -1), np.full(n_clips, np.inf)
    if params.noise == "aware":
        sampler = NoiseAwareSampler(snr_mean_db=params.snr_db if params.snr_db is not None else 10.0,
                                    snr_std_db=params.snr_std_db)
        names, snrs = sampler.sample_many(n_clips, rng)
        return np.array([NOISE_CATEGORIES.index(n) for n in names]), np.asarray(snrs, dtype=float)
    assert params.snr_db is not None  # GenerateParams refuses a category without --snr
    return np.full(n_clips, NOISE_CATEGORIES.index(params.noise)), np.full(n_clips, float(params.snr_db))


def label_track(trace: ContactTrace, episode: int, n_samples: int) -> dict[str, np.ndarray]:
    """Per 10 ms frame of the recording: what is under each wheel then (the trace row at or
    just after the frame's centre, on the audio's clock: sample n is at n / 44,100 s)."""
    n_frames = n_samples // int(round(LABEL_FRAME_S * SAMPLE_RATE))  # integers: 441 samples a frame
    centres = (np.arange(n_frames) + 0.5) * LABEL_FRAME_S
    rows = np.minimum(np.searchsorted(trace.time_s, centres - 1e-9, side="left"), len(trace) - 1)
    patch = trace.patch_index[rows].astype(np.int32)
    return {
        "time_s": centres,
        "terrain": trace.terrain_index[rows],
        "speed_mps": trace.ground_speed_mps[rows],
        "force_n": trace.normal_force_n[rows],
        "location": np.where(patch >= 0, episode * LOCATIONS_PER_EPISODE + patch, -1),
        "noise": np.full(n_frames, -1),
        "snr_db": np.full(n_frames, np.inf),
    }


def clip_labels(labels: dict[str, np.ndarray], clip_samples: int, n_clips: int) -> dict[str, np.ndarray]:
    """Per clip: majority class and location under the wheels, purity, mean speed and force."""
    frames = clip_samples // int(round(LABEL_FRAME_S * SAMPLE_RATE))

    def per_clip(a: np.ndarray) -> np.ndarray:
        return a[: n_clips * frames].reshape(n_clips, frames, *a.shape[1:])
    terrain = per_clip(labels["terrain"]).reshape(n_clips, -1)
    location = per_clip(labels["location"]).reshape(n_clips, -1)
    majority = np.array([np.bincount(t[t >= 0], minlength=len(TERRAIN_NAMES)).argmax() if (t >= 0).any() else -1
                         for t in terrain])
    loc_major = np.array([np.bincount(l[l >= 0]).argmax() if (l >= 0).any() else -1 for l in location])
    return {
        "terrain": majority,
        "pure": np.all(terrain == majority[:, None], axis=1) & (majority >= 0),
        "speed_mps": per_clip(labels["speed_mps"]).mean(axis=(1, 2)),
        "force_n": per_clip(labels["force_n"]).mean(axis=(1, 2)),
        "location": loc_major,
    }


def render_episode(
    course: Course, trace: ContactTrace, params: GenerateParams, episode: int, seed: int, bank: object | None,
    heights: np.ndarray | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray], np.ndarray]:
    """Render an episode's recording (int16) with its label track, clip table and the trace's
    path heights (``heights``, when known, spares generating the profiles)."""
    renderer = AcousticRenderer(course, seeded_microphone(params.mic, seed), seed=seed, bank=bank,
                                path_heights=heights, keep_path_heights=heights is None, sources=params.sources)
    capsule = np.concatenate([renderer.render_capsule(trace[i : i + RENDER_CHUNK_STEPS])
                              for i in range(0, len(trace), RENDER_CHUNK_STEPS)])
    if heights is None:  # read by the procedural wheels as they rendered; sample banks read none
        heights = renderer.kept_path_heights()
        heights = path_heights(course, trace) if heights is None else heights
    clip = params.clip_samples
    n_clips = len(capsule) // clip
    rng = np.random.default_rng([seed, 0x4015E])
    noise_idx, snr = _noise_per_clip(params, n_clips, rng)
    ambient = None  # no noise: the microphone hears the capsule alone (no zeros to add)
    if params.noise != "none":
        ambient = np.zeros_like(capsule)
        bank_ = NoiseBank.create(rng, 30.0, demand=params.demand, cache=True)  # DEMAND: read once per worker
        for c in range(n_clips):
            sl = slice(c * clip, (c + 1) * clip)
            segment = bank_.segment(NOISE_CATEGORIES[noise_idx[c]], clip, rng)
            _, ambient[sl] = mix_at_snr(capsule[sl], segment, float(snr[c]))
    audio = np.concatenate([renderer.microphone(capsule[i : i + SAMPLE_RATE],
                                                None if ambient is None else ambient[i : i + SAMPLE_RATE])
                            for i in range(0, len(capsule), SAMPLE_RATE)])
    samples = quantize_int16(audio)
    labels = label_track(trace, episode, len(samples))
    frames_per_clip = int(round(clip / SAMPLE_RATE / LABEL_FRAME_S))
    for c in range(n_clips):
        labels["noise"][c * frames_per_clip : (c + 1) * frames_per_clip] = noise_idx[c]
        labels["snr_db"][c * frames_per_clip : (c + 1) * frames_per_clip] = snr[c]
    table = clip_labels(labels, clip, n_clips)
    table.update(
        audio=samples[: n_clips * clip].reshape(n_clips, clip),
        noise=noise_idx, snr_db=snr, episode=np.full(n_clips, episode),
        start_s=np.arange(n_clips) * clip / SAMPLE_RATE,
    )
    return samples, labels, table, heights


def _write_episode(root: Path, name: str, samples: np.ndarray, labels: dict, table: dict,
                   trace: ContactTrace | tuple[Path, dict], heights: np.ndarray | tuple[Path, dict],
                   record: dict[str, Any], hard_link: bool = True) -> dict[str, Any]:
    """Write an episode's files, then its record (last: the record says "done").

    ``trace`` and ``heights`` are the contact trace and its path heights, or (re-rendering) the
    path and the verified ``{"sha256", "bytes"}`` entry of a saved one to hard-link (with
    ``hard_link``, where the file system allows) or copy.
    """
    # Many files into folders of one per episode: the folders are swept at the run's start and end
    # instead of at every write (fileio.stale_sweeps_deferred).
    with stale_sweeps_deferred():
        files = {
            "shard": f"shards/{name}.npz",
            "recording": f"recordings/{name}.wav",
            "labels": f"recordings/{name}.labels.npz",
            "trace": f"traces/{name}.trace.npz",
            "heights": f"traces/{name}.heights.npz",
        }
        write_npz(root / files["shard"], table, SHARD_FIELDS)
        write_wav_int16(root / files["recording"], samples)
        write_npz(root / files["labels"], labels, LABEL_FIELDS)
        known_files = {}  # links or copies of verified files keep their checksums

        def put(key: str, item: Any, save: Callable[[Any, Path], None]) -> None:
            if isinstance(item, tuple):  # (a saved file, its verified entry): link or copy it
                copy_file(item[0], root / files[key], hard_link=hard_link)
                known_files[files[key]] = item[1]
            else:
                save(item, root / files[key])

        put("trace", trace, lambda t, path: t.save(path))
        put("heights", heights, lambda h, path: write_npz(path, {"height_m": h}, PATH_FIELDS))
        record.update({k: v for k, v in files.items()})
        record["files"] = {rel: known_files.get(rel) or {"sha256": sha256_of(root / rel), "bytes": (root / rel).stat().st_size}
                           for rel in files.values()}
        record["n_clips"] = int(len(table["terrain"]))
        record["n_pure_clips"] = int(np.count_nonzero(table["pure"]))
        record["duration_s"] = len(samples) / SAMPLE_RATE
        record["clipped_samples"] = int(np.count_nonzero(np.abs(samples.astype(np.int32)) >= 32767))  # at full scale
        record["class_clips"] = {TERRAIN_NAMES[k]: int(np.count_nonzero(table["pure"] & (table["terrain"] == k)))
                                 for k in range(len(TERRAIN_NAMES))}
        write_json(root / "episodes" / f"{name}.json", record)
        return record


def generate_episode(root: str, params: GenerateParams, index: int, split: str) -> dict[str, Any]:
    """Generate episode ``index`` into ``root`` (physics, audio, files); returns its record."""
    plan = plan_episode(params.seed, index, params.seconds_per_class)
    course, trace = drive_episode(plan)
    bank = _load_bank(params.bank)
    samples, labels, table, heights = render_episode(course, trace, params, index, plan.seed, bank)
    table["split"] = np.full(len(table["terrain"]), SPLITS.index(split))
    record = {
        "id": index, "name": episode_name(index), "split": split, "seed": plan.seed,
        "segments": [asdict(s) for s in plan.segments], "speeds_mps": list(plan.speeds_mps),
        "stops_s": list(plan.stops_s),
        "locations": _locations(course, index),
        **_drive_record(course, labels, index), **_microphone_record(params, plan.seed),
    }
    return _write_episode(Path(root), episode_name(index), samples, labels, table, trace, heights, record)


def _locations(course: Course, episode: int) -> list[int]:
    """The global location ids of an episode's patches (what the labels' ``location`` holds)."""
    return [episode * LOCATIONS_PER_EPISODE + p.index for p in course.patches]


STANDING_MPS = 0.01
"""Ground speed below which a label frame counts as standing still (``stood_s``)."""


def _drive_record(course: Course, labels: dict[str, np.ndarray], episode: int) -> dict[str, Any]:
    """What the drive realised, per patch: its rectangle (``x_min, x_max, y_min, y_max``, m; the
    segments' ``length_m`` is the plan, which the course snaps to its 2 cm grid) and the time both
    wheels stood on it (a planned stop needs room to brake, so a short segment may hold none)."""
    standing = np.abs(labels["speed_mps"]).max(axis=1) < STANDING_MPS
    stood = [np.count_nonzero(standing & (labels["location"] == loc).all(axis=1)) for loc in _locations(course, episode)]
    return {"patch_bounds_m": [[round(float(v), 6) for v in (p.x_min, p.x_max, p.y_min, p.y_max)] for p in course.patches],
            "stood_s": [round(n * LABEL_FRAME_S, 2) for n in stood]}


def _microphone_record(params: GenerateParams, seed: int) -> dict[str, Any]:
    """For a random microphone, the episode's drawn spec (named microphones are in the parameters)."""
    return {"microphone": asdict(seeded_microphone(params.mic, seed))} if params.mic == RANDOM_MICROPHONE else {}


_BANKS: dict[str, tuple[Any, SampleBank]] = {}  # this process's loaded banks: folder -> (signature, bank)


def _load_bank(path: str | None) -> SampleBank | None:
    """The bank of ``--bank`` (None: procedural wheels), loaded once per process: a worker renders
    many episodes, and a bank of long 48 kHz recordings took seconds to read and resample each
    time (measured, session 27). Reloaded if its files' sizes or times change."""
    if path is None:
        return None
    from terrain_gym.audio.bankgen import load_bank

    signature = bank_signature(path) if path != SHIPPED_BANK and Path(path).is_dir() else None
    cached = _BANKS.get(path)
    if cached is None or cached[0] != signature:
        _BANKS[path] = (signature, load_bank(path))
    return _BANKS[path][1]


def _changed_files(before: Mapping[str, str], after: Mapping[str, str]) -> str:
    """Which files of two checksum lists differ: "changed a.wav; added b.wav; removed c.wav"."""
    parts = [(what, sorted(names)) for what, names in (
        ("changed", [k for k in before if k in after and before[k] != after[k]]),
        ("added", [k for k in after if k not in before]), ("removed", [k for k in before if k not in after]))]
    return "; ".join(f"{what} {', '.join(names[:5])}{', ...' if len(names) > 5 else ''}" for what, names in parts if names)


# -- the whole dataset -------------------------------------------------------------------------------
def _episode_done(root: Path, index: int) -> dict[str, Any] | None:
    """The record of a finished episode whose files are intact, else None."""
    path = root / "episodes" / f"{episode_name(index)}.json"
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
        for rel, info in record["files"].items():
            f = root / rel
            if not f.is_file() or f.stat().st_size != info["bytes"] or sha256_of(f) != info["sha256"]:
                return None
    except (OSError, ValueError, KeyError):
        return None
    return record


def _check_inputs(params: GenerateParams, workers: int, backend: str) -> dict[str, Any]:
    """Check what a run reads (workers, backend, DEMAND folder, sample bank) before it writes;
    return the parameters to store."""
    if not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"--workers must be at least 1, got {workers}")
    if backend not in ("local", "ray"):
        raise ValueError(f"unknown --backend {backend!r}; choose local or ray")
    parameters = params.as_dict()  # a missing DEMAND folder fails here
    if params.demand is not None:  # a corrupt recording fails now, not in a worker
        if params.noise in NOISE_CATEGORIES:
            check_demand_covers(params.demand, params.noise)
        else:
            load_demand(params.demand, max_seconds=0.05)
    bank = _load_bank(params.bank)  # a bad bank fails now, not in a worker
    if bank is not None:
        try:
            bank.check_covers(TERRAIN_NAMES, "every episode drives (all nine terrains)")
        except ValueError as err:
            raise ValueError(f"--bank {params.bank}: {err}") from None
    return parameters


def _shown(value: Any) -> str:
    """A parameter's value for a message: its repr, cut at 60 characters (checksum lists are long)."""
    text = "none" if value is None else repr(value)  # render-traces leaves --snr, --bank unset: "None" read as a bug
    return text if len(text) <= 60 else text[:57] + "..."


def _check_parameters(root: Path, params: dict[str, Any]) -> None:
    path = root / "parameters.json"
    if path.is_file():
        remedy = "it records the run's parameters, so restore it, or delete the folder and generate afresh"
        try:
            stored = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise DatasetError(f"{path} is damaged: not valid JSON ({err}); {remedy}") from None
        if not isinstance(stored, dict):
            raise DatasetError(f"{path} is damaged: not a JSON object; {remedy}")
        diff = sorted(k for k in set(stored) | set(params) if stored.get(k) != params.get(k))
        if diff:
            said = "; ".join(f"{k}: {_changed_files(stored[k], params[k])} since the dataset began"
                             if isinstance(stored.get(k), dict) and isinstance(params.get(k), dict) else
                             f"{k}: the dataset's {_shown(stored.get(k))}, this run's {_shown(params.get(k))}"
                             for k in diff)
            theirs = stored.get("generator_version")
            remedy = ("use another --out folder, the same parameters to resume, or delete the folder to start afresh"
                      if "generator_version" not in diff else
                      f"terrain-gym {theirs} began it and only that version resumes or repairs it (pip install "
                      f"terrain-gym=={theirs}); else use another --out folder, or delete this one to start afresh")
            raise ValueError(f"{root} holds a dataset generated with other parameters ({said}); {remedy}")
    else:
        foreign = sorted(p.name for p in root.iterdir() if not p.name.startswith("."))  # a .gitkeep is no clash
        if foreign:
            shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
            raise ValueError(f"{root} is not empty ({shown}) and holds no dataset run; give a new or empty --out "
                             "folder, so that no file of yours is overwritten")
        write_json(path, params)


def build_manifest(root: Path, params: GenerateParams | dict[str, Any], records: list[dict[str, Any]]) -> dict[str, Any]:
    """The manifest from the episode records (deterministic: no times, sorted keys)."""
    p = params.as_dict() if isinstance(params, GenerateParams) else params
    records = sorted(records, key=lambda r: r["id"])
    files: dict[str, Any] = {}
    for r in records:
        files.update(r["files"])
    counts = {s: {c: 0 for c in TERRAIN_NAMES} for s in SPLITS}
    seconds = {s: 0.0 for s in SPLITS}
    for r in records:
        for c, n in r["class_clips"].items():
            counts[r["split"]][c] += n
        seconds[r["split"]] += r["duration_s"]
    return {
        "format": FORMAT,
        "generator_version": __version__,
        "parameters": p,
        "classes": list(TERRAIN_NAMES),
        "noise_categories": list(NOISE_CATEGORIES),
        "episodes": [{k: v for k, v in r.items() if k != "files"} for r in records],
        "splits": {s: [r["id"] for r in records if r["split"] == s] for s in SPLITS},
        "files": files,
        "class_clips": counts,
        "duration_s": {**seconds, "total": sum(seconds.values())},
        "clip_samples": int(p["clip_ms"]) * SAMPLE_RATE // 1000,
    }


BYTES_PER_AUDIO_SECOND = 290_000
"""What a dataset takes on disk per second of audio: the WAV, its shard, label track, contact
trace and path heights (1.04 GB an hour, measured, session 27; re-rendered datasets link
their traces, so they take about two thirds: ``_note_free_space`` asks for the whole)."""


DRIVEN_PER_NOMINAL = 1.03
"""Audio seconds per planned second of an episode (its segments' length over speed, and its
stops): the accelerations between segments add a little (seed 0's 294 episodes: 4.86 h for
4.70 h planned). Short ``--seconds-per-class`` drive less than planned, since a stop needs room
to brake (at 1 s a class, seed 3's 8 episodes: 121 s for 151 s planned), so this overestimates
them, the safe side for the free-space note."""


def estimated_audio_seconds(seed: int, episodes: Iterable[int], seconds_per_class: float) -> float:
    """About how much audio the ``episodes`` of a dataset of ``seed`` hold, from their plans."""
    return DRIVEN_PER_NOMINAL * sum(plan_episode(seed, i, seconds_per_class).nominal_s for i in episodes)


def _note_free_space(out: Path, parameters: Mapping[str, Any], remaining: list[int]) -> None:
    """Warn when the episodes still to run would need more than the free space where ``out`` is:
    a note, not a refusal (compressing file systems, space freed meanwhile); a full disk stops
    the run later with what to do."""
    import shutil
    import warnings

    if not remaining:
        return
    seconds = estimated_audio_seconds(parameters["seed"], remaining, parameters["seconds_per_class"])
    need = seconds * BYTES_PER_AUDIO_SECOND
    folder = out
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return
    if need > free:
        warnings.warn(f"the {len(remaining)} episodes to run need about {need / 1e9:.3g} GB, and {free / 1e9:.3g} GB are free "
                      f"where {out} is: free some space first, or generate fewer --hours (a full disk stops the run, "
                      "keeping the finished episodes)", stacklevel=3)


def _disk_full_message(err: OSError, root: Path, done: int) -> OSError:
    if err.errno == errno.ENOSPC:
        return OSError(f"disk full while writing to {root}: free some space and rerun the same command; "
                       f"the {done} finished episodes are kept and will be skipped")
    return err


def generate(
    root: str | os.PathLike[str],
    params: GenerateParams,
    workers: int = 1,
    backend: str = "local",
    on_progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Generate (or resume) a dataset in ``root``; return its verified manifest."""
    out = Path(root)
    # Every input is checked before the folder is touched: a mistake leaves nothing behind.
    parameters = _check_inputs(params, workers, backend)
    n = params.n_episodes
    check_distinct_courses(params.seed, n)  # no location shared between episodes, so none between splits
    check_writable_folder(out, "--out", "output folder")
    with output_lock(out / LOCK_NAME, f"--out {out}"):  # a second run into it refused, not mixed in
        _check_parameters(out, parameters)
        splits = assign_splits(n, params.seed)
        jobs = {i: (str(out), params, i, splits[i]) for i in range(n)}
        return _run_episodes(out, parameters, generate_episode, jobs, workers, backend, on_progress)


def _run_episodes(
    out: Path, parameters: dict[str, Any], function: Callable[..., dict[str, Any]],
    jobs: dict[int, tuple[Any, ...]], workers: int, backend: str, on_progress: Callable[[int, int], None] | None,
) -> dict[str, Any]:
    """Skip the episodes already finished intact, run the others' jobs, then write and verify
    the manifest (the resume logic shared by ``generate`` and ``render_traces``)."""
    records = {i: r for i in jobs if (r := _episode_done(out, i)) is not None}
    _note_free_space(out, parameters, [i for i in jobs if i not in records])
    _sweep_stale_temporaries(out)  # a killed run's; episodes' writes do not look (stale_sweeps_deferred)
    if on_progress:
        on_progress(len(records), len(jobs))
    try:
        pending = [job for i, job in jobs.items() if i not in records]
        for record in _execute(function, pending, workers, backend):
            records[record["id"]] = record
            if on_progress:
                on_progress(len(records), len(jobs))
    except OSError as err:
        raise _disk_full_message(err, out, len(records)) from None
    _check_bank_unchanged(out, parameters)
    _sweep_stale_temporaries(out)  # what a worker killed during this run left
    write_json(out / "manifest.json", build_manifest(out, parameters, list(records.values())))
    return verify_dataset(out)


def _sweep_stale_temporaries(out: Path) -> None:
    for sub in ("shards", "recordings", "traces", "episodes", "."):
        remove_stale_temporaries(out / sub)


def _check_bank_unchanged(out: Path, parameters: Mapping[str, Any]) -> None:
    """Raise ``DatasetError`` if the ``--bank`` folder's files changed while the episodes were
    rendered (the manifest would record the first bank for episodes rendered with two)."""
    if "bank_sha256" not in parameters:
        return
    now = bank_checksums(parameters["bank"]) if Path(parameters["bank"]).is_dir() else {}
    if now != parameters["bank_sha256"]:
        raise DatasetError(f"the sample bank {parameters['bank']} changed while {out} was rendered "
                           f"({_changed_files(parameters['bank_sha256'], now)}), so its episodes mix two banks "
                           "and no manifest was written: delete the folder and run again, leaving the bank as it is "
                           "until the run ends (or copy it first and give the copy)")


def _quiet_bank_warnings() -> None:
    """A worker process's start: the bank's warnings (a stray WAV, a file below 44.1 kHz) and
    the DEMAND folder's (a file named after no recording) were printed by the parent, which
    loaded both first (:func:`_check_inputs`), as ``note:`` lines; each spawned worker loading
    them again printed them once more as Python's ``UserWarning`` with a line of source."""
    warnings.filterwarnings("ignore", message="sample bank ", category=UserWarning)
    warnings.filterwarnings("ignore", message="DEMAND folder ", category=UserWarning)


def _execute(function: Callable[..., dict[str, Any]], jobs: list[tuple[Any, ...]], workers: int,
             backend: str) -> Iterable[dict[str, Any]]:
    """Run ``function(*job)`` for each job in this process, local worker processes, or Ray."""
    if not jobs:
        return
    if backend == "ray":
        from terrain_gym.dataset.ray_backend import run_on_ray

        yield from run_on_ray(function, jobs, workers, initializer=_quiet_bank_warnings)
    elif workers == 1:
        for job in jobs:
            yield function(*job)
    else:
        # spawn: no PyBullet or BLAS state is inherited from the parent process.
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                                 initializer=_quiet_bank_warnings) as pool:
            futures = [pool.submit(function, *job) for job in jobs]
            try:
                for future in as_completed(futures):
                    yield future.result()
            except BaseException:  # one episode failed (a full disk) or Ctrl-C: the queued ones are not started
                pool.shutdown(wait=True, cancel_futures=True)  # (leaving the block waited for every one)
                raise


def rerender_episode(source: str, root: str, params: GenerateParams, record: dict[str, Any],
                     hard_link: bool = True) -> dict[str, Any]:
    """Render a saved episode's trace again with ``params`` (microphone, noise, bank): no physics.

    ``record`` is the episode's entry in the verified source manifest, with the manifest's
    ``files`` entries of its trace and path heights, which are hard-linked (``hard_link``, where
    the file system allows) or copied.
    """
    name = record["name"]
    src = Path(source)
    trace_file = src / record["trace"]
    trace = ContactTrace.load(trace_file)
    segments = [Segment(**s) for s in record["segments"]]
    course = Course(segments, np.random.default_rng(record["seed"]), name=name)
    stored = None  # datasets of terrain-gym 0.5.0 and earlier saved no path heights
    if "heights" in record:
        with np.load(src / record["heights"]) as saved:
            stored = saved["height_m"]
    samples, labels, table, heights = render_episode(course, trace, params, record["id"], record["seed"],
                                                     _load_bank(params.bank), stored)
    # A saved heights file is linked or copied; heights looked up now (an older dataset) are written.
    heights_out = heights if stored is None else (src / record["heights"], record["files"][record["heights"]])
    table["split"] = np.full(len(table["terrain"]), SPLITS.index(record["split"]))
    keep = {k: record[k] for k in ("id", "name", "split", "seed", "segments", "speeds_mps", "stops_s", "locations")}
    keep.update(_drive_record(course, labels, record["id"]), **_microphone_record(params, record["seed"]))
    return _write_episode(Path(root), name, samples, labels, table, (trace_file, record["files"][record["trace"]]),
                          heights_out, keep, hard_link)


def render_traces(
    source: str | os.PathLike[str],
    root: str | os.PathLike[str],
    mic: str | None = None,
    noise: str | None = None,
    snr_db: float | None = None,
    bank: str | None = None,
    workers: int = 1,
    backend: str = "local",
    on_progress: Callable[[int, int], None] | None = None,
    demand: str | None = None,
    hard_link: bool = True,
    sources: str | None = None,
    snr_std_db: float | None = None,
) -> dict[str, Any]:
    """Re-render every episode of the dataset in ``source`` into ``root`` from its saved contact
    traces, with another microphone, noise, sample bank, DEMAND folder or sources; returns the new
    verified manifest. Unset arguments keep the source's settings, except those the new noise
    does not use: ``noise="none"`` drops the source's DEMAND folder and SNR, a noise other than
    ``aware`` the sampler's SNR spread.

    The saved traces and path heights, unchanged, are hard links to the source's where the file
    system allows (``hard_link``; they are over a third of a dataset's bytes), else copies.
    Nothing here changes a dataset's file in place, so the two datasets stay independent unless
    a file is edited in place by other means; ``hard_link=False`` copies."""
    src = Path(source)
    manifest = verify_dataset(src, folders=("traces",))  # the only files re-rendering reads
    old = manifest["parameters"]
    if Path(root).resolve() == src.resolve():
        raise ValueError("render-traces writes a new dataset: give an --out folder other than --data")
    keys = [f.name for f in fields(GenerateParams)]  # a field added later is kept from the source too
    merged = {k: old[k] for k in keys if k in old}  # datasets before 0.11.0 have no "demand", 0.14.0 no "sources"
    changes = (("mic", mic), ("noise", noise), ("snr_db", snr_db), ("bank", bank), ("demand", demand),
               ("sources", sources), ("snr_std_db", snr_std_db))
    merged.update({k: v for k, v in changes if v is not None})
    if bank == "none":  # back to the procedural model (as --noise none drops the noise)
        merged["bank"] = None
    if merged["noise"] == "none":  # clean audio mixes no noise, real or synthetic, at no SNR
        if demand is None:
            merged["demand"] = None
        if snr_db is None:
            merged["snr_db"] = None
    if merged["noise"] != "aware" and snr_std_db is None:
        merged["snr_std_db"] = DEFAULT_SNR_STD_DB
    for name, given, fallback in (("bank", bank, ", or --bank none for the procedural wheels"), ("demand", demand, "")):
        kept = merged.get(name)
        if given is None and kept not in (None, SHIPPED_BANK) and not Path(kept).is_dir():
            raise ValueError(f"{source} was rendered with the {'sample bank' if name == 'bank' else 'DEMAND folder'} "
                             f"{kept}, which is not there any more: give it with --{name} FOLDER (where it is now)"
                             f"{fallback}")
    params = GenerateParams(**merged)
    out = Path(root)
    parameters = {**_check_inputs(params, workers, backend), "rendered_from": str(src.resolve())}
    if (bank is None and "bank_sha256" in old and params.bank == old.get("bank")
            and parameters.get("bank_sha256") != old["bank_sha256"]):
        # The folder is kept, not its files: its recordings now are rendered, and the new dataset
        # records their checksums; with the same settings the shards would differ from the source's.
        warnings.warn(f"the sample bank {params.bank} changed since {source} was rendered with it "
                      f"({_changed_files(old['bank_sha256'], parameters.get('bank_sha256', {}))}): the new dataset "
                      "is rendered from its files as they are now; restore them to render the source's bank",
                      stacklevel=2)
    check_writable_folder(out, "--out", "output folder")
    with output_lock(out / LOCK_NAME, f"--out {out}"):
        _check_parameters(out, parameters)
        jobs = {e["id"]: (str(src), str(out), params, {**e, "files": {rel: manifest["files"][rel] for rel in
                                                              (e["trace"], e.get("heights")) if rel}}, hard_link)
                for e in manifest["episodes"]}
        return _run_episodes(out, parameters, rerender_episode, jobs, workers, backend, on_progress)
