"""Sample-based wheel audio: a bank of terrain recordings and a chunk-exact granular player.

Bank format
-----------
A bank is a folder with one subfolder per terrain class, each holding WAV recordings of a
wheel rolling on that terrain, and an optional ``bank.json`` with per-file metadata::

    <bank>/
        bank.json                  (optional)
        cobble/a.wav
        cobble/b.wav
        carpet/x.wav
        ...

``bank.json`` (every key optional)::

    {
      "files": {"cobble/a.wav": {"speed_mps": 0.5, "normal_force_n": 34.0}},
      "default_speed_mps": 0.5,
      "default_normal_force_n": 34.0
    }

- ``files`` maps a path relative to the bank (forward slashes, ``<terrain>/<file>.wav``) to the
  wheel's ground speed (m/s) and contact normal force (N) during that recording; either key may
  be left out, and a file without an entry takes the defaults.
- The defaults themselves default to :data:`DEFAULT_SPEED_MPS` (0.5 m/s) and
  :data:`DEFAULT_NORMAL_FORCE_N` (34 N, the static load on one P3-DX drive wheel).
- Subfolder names must be terrain names from :data:`terrain_gym.terrains.TERRAIN_NAMES`;
  not every terrain needs a folder. Files are read with :func:`terrain_gym.audio.wavio.read_audio`,
  so any sample rate, bit depth and channel count is accepted (downmixed, resampled).
- Hidden entries (names starting with ``.``) and non-WAV files are ignored.

Granular synthesis
------------------
:class:`GranularPlayer` turns per-sample wheel controls (ground speed, normal force, terrain
index) into audio by Hann-windowed overlap-add of grains cut from the bank's recordings:
grain ``k`` starts at absolute sample ``k * hop`` (``hop = grain / 2``, 50 % overlap, so the
windows sum to exactly one) and takes every parameter from the controls at its start sample:

- recording: one of the terrain's recordings, drawn when the terrain under the wheel changes
  and kept while it stays the same, so consecutive grains continue one texture;
- playback rate ``r = |v| / v_rec``, clamped to ``[min_rate, max_rate]`` (0.1x to 4x by
  default); the source is resampled by linear interpolation, so pitch and spectral content move
  with speed;
- gain ``sqrt((F / F_rec) * (|v| / v_rec))`` (the rolling gain law: acoustic power proportional
  to the mechanical power ``F v`` fed into the contact), zero below ``min_speed_mps`` and for
  terrain ``-1`` (off the course / no contact);
- read position: the travelled distance ``sum(|v|) / sample_rate`` (integrated per sample)
  converted to recording samples (``/ v_rec``), plus a per-recording random offset and a small
  per-grain jitter, wrapped at the end of the recording.

Randomness comes from a counter-based hash of ``(seed, grain index)`` (and of ``(seed,
recording)`` for the offsets), never from the order or size of the render calls.

Scheduling and latency: a grain is scheduled by the call that contains its start sample, and
output sample ``t`` only needs grains that start at or before ``t``, so the player has **zero
latency**: ``render`` returns the finished audio for exactly the samples whose controls it was
given; the parts of grains that run past the end of a call are carried to the next one as an
overlap-add tail. Chunking the controls arbitrarily therefore gives bit-identical output.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from terrain_gym.audio import SAMPLE_RATE
from terrain_gym.audio.wavio import read_audio, write_wav
from terrain_gym.fileio import write_json
from terrain_gym.terrains import OFF_COURSE, TERRAIN_NAMES, terrain_index

DEFAULT_SPEED_MPS = 0.5
"""Recording speed assumed when ``bank.json`` gives none (m/s; mid-range of the paper's 0.1-1.0)."""

DEFAULT_NORMAL_FORCE_N = 34.0
"""Recording normal force assumed when ``bank.json`` gives none (N): about 9 kg * 9.81 / 2.6,
the share of the robot's weight on one drive wheel (the caster carries the rest)."""

BANK_JSON = "bank.json"
"""Name of the optional metadata file at the top of a bank folder."""

_FILE_KEYS = ("speed_mps", "normal_force_n")
_TOP_KEYS = ("files", "default_speed_mps", "default_normal_force_n")
_MASK64 = (1 << 64) - 1
_DIST_QUANTUM = 2.0 ** -20
"""Speed quantum of the fixed-point distance integral (m/s; about 1e-6 m/s)."""
_MAX_SPEED_MPS = 1e4
"""Largest accepted |speed| (m/s): far beyond any wheel, small enough for int64 distance sums."""
_INV_2_32 = 2.0 ** -32


@dataclass(frozen=True, eq=False)
class Recording:
    """One recording of a wheel rolling on a terrain.

    Attributes
    ----------
    path : pathlib.Path
        Where it was read from (or the file name it is saved under, for banks built in memory).
    audio : np.ndarray
        Mono float32 samples at the bank's sample rate, shape ``(n,)``, values in [-1, 1].
    speed_mps : float
        The wheel's ground speed during the recording (m/s, > 0).
    normal_force_n : float
        The wheel's contact normal force during the recording (N, > 0).
    """

    path: Path
    audio: np.ndarray
    speed_mps: float
    normal_force_n: float


def _positive(value: Any, what: str, where: str) -> float:
    """Return ``value`` as a float, or raise ValueError unless it is a finite number > 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{where}: {what} must be a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out) or out <= 0.0:
        raise ValueError(f"{where}: {what} must be finite and > 0, got {value!r}")
    return out


class SampleBank:
    """Recordings of wheel audio per terrain class, at one sample rate.

    Parameters
    ----------
    recordings : Mapping[str, Sequence[Recording]]
        Terrain name -> its recordings (at least one each). Terrains may be missing.
    sample_rate : int
        Sample rate of every recording's audio (Hz).

    Raises
    ------
    ValueError
        For an unknown terrain name, a terrain with no recordings, or a recording whose audio
        is not a non-empty finite 1-D array or whose speed/force is not finite and positive.
    """

    def __init__(self, recordings: Mapping[str, Sequence[Recording]],
                 sample_rate: int = SAMPLE_RATE) -> None:
        if int(sample_rate) <= 0:
            raise ValueError(f"sample_rate must be > 0 Hz, got {sample_rate!r}")
        self._sample_rate = int(sample_rate)
        by_terrain: dict[str, list[Recording]] = {}
        for name, recs in recordings.items():
            terrain_index(name)  # raises, listing the valid names
            recs = list(recs)
            if not recs:
                raise ValueError(f"terrain {name!r} has no recordings; drop it or add one")
            checked = []
            for rec in recs:
                audio = np.asarray(rec.audio, dtype=np.float32)
                where = f"{rec.path}"
                if audio.ndim != 1 or audio.size == 0:
                    raise ValueError(f"{where}: audio must be a non-empty mono array of shape "
                                     f"(n,), got shape {audio.shape}")
                if not np.all(np.isfinite(audio)):
                    raise ValueError(f"{where}: audio contains NaN or infinite samples")
                checked.append(Recording(Path(rec.path), audio,
                                         _positive(rec.speed_mps, "speed_mps", where),
                                         _positive(rec.normal_force_n, "normal_force_n", where)))
            by_terrain[name] = checked
        self._recordings = {n: by_terrain[n] for n in TERRAIN_NAMES if n in by_terrain}

    @property
    def sample_rate(self) -> int:
        """Sample rate of the recordings (Hz)."""
        return self._sample_rate

    @property
    def terrains(self) -> tuple[str, ...]:
        """The terrains the bank holds, in :data:`~terrain_gym.terrains.TERRAIN_NAMES` order."""
        return tuple(self._recordings)

    def __contains__(self, terrain: object) -> bool:
        return terrain in self._recordings

    def __repr__(self) -> str:
        counts = ", ".join(f"{n}: {len(r)}" for n, r in self._recordings.items())
        return f"SampleBank({self._sample_rate} Hz; {counts})"

    def recordings(self, terrain: str) -> list[Recording]:
        """The recordings of ``terrain`` (a new list; the recordings themselves are shared).

        Raises
        ------
        ValueError
            When ``terrain`` is not a terrain name, or the bank has no recordings of it
            (the message names the terrains the bank has).
        """
        terrain_index(terrain)
        if terrain not in self._recordings:
            raise ValueError(self._missing_message(terrain))
        return list(self._recordings[terrain])

    def _missing_message(self, terrain: str) -> str:
        have = ", ".join(self.terrains) or "none"
        return (f"the sample bank has no recordings of terrain {terrain!r}; it has: {have}. "
                f"Add a {terrain}/ folder of WAV files to the bank or keep the wheel off "
                f"that terrain")

    # ------------------------------------------------------------------ loading and saving

    @classmethod
    def load(cls, folder: str | os.PathLike[str], sample_rate: int = SAMPLE_RATE) -> SampleBank:
        """Read a bank folder (format in the module docstring), resampling to ``sample_rate``.

        Parameters
        ----------
        folder : str or os.PathLike
            The bank folder.
        sample_rate : int
            Sample rate of the loaded audio (Hz).

        Returns
        -------
        SampleBank

        Raises
        ------
        ValueError
            Naming the offending path and what to do: the folder is missing or holds no terrain
            subfolders; a subfolder is not a terrain name; a terrain folder holds no ``.wav``
            file; a file is corrupt, empty or silent; ``bank.json`` is malformed.
        """
        root = Path(folder)
        if not root.exists():
            raise ValueError(f"sample bank folder {str(root)!r} does not exist; pass the folder "
                             f"that holds one subfolder of WAV files per terrain")
        if not root.is_dir():
            raise ValueError(f"sample bank {str(root)!r} is not a folder; pass the folder that "
                             f"holds one subfolder of WAV files per terrain")
        subdirs = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
        if not subdirs:
            raise ValueError(f"sample bank folder {str(root)!r} has no terrain subfolders; "
                             f"create <bank>/<terrain>/*.wav with terrain one of: "
                             f"{', '.join(TERRAIN_NAMES)}")
        files: dict[str, tuple[str, Path]] = {}
        for sub in subdirs:
            if sub.name not in TERRAIN_NAMES:
                raise ValueError(f"{sub}: folder name {sub.name!r} is not a terrain; rename it "
                                 f"to one of: {', '.join(TERRAIN_NAMES)}")
            wavs = sorted(p for p in sub.iterdir() if p.is_file()
                          and p.suffix.lower() == ".wav" and not p.name.startswith("."))
            if not wavs:
                raise ValueError(f"{sub}: terrain folder holds no .wav files; add recordings "
                                 f"or remove the folder")
            for wav in wavs:
                files[f"{sub.name}/{wav.name}"] = (sub.name, wav)
        meta = cls._read_meta(root / BANK_JSON, set(files))
        default_v = meta.get("default_speed_mps", DEFAULT_SPEED_MPS)
        default_f = meta.get("default_normal_force_n", DEFAULT_NORMAL_FORCE_N)
        per_file: dict[str, dict[str, float]] = meta.get("files", {})
        recordings: dict[str, list[Recording]] = {}
        for rel, (terrain, path) in files.items():
            entry = per_file.get(rel, {})
            audio = read_audio(path, sample_rate)  # ValueError naming the file
            recordings.setdefault(terrain, []).append(Recording(
                path, audio, entry.get("speed_mps", default_v),
                entry.get("normal_force_n", default_f)))
        return cls(recordings, sample_rate)

    @staticmethod
    def _read_meta(path: Path, known_files: set[str]) -> dict[str, Any]:
        """Parse and validate ``bank.json`` (empty dict when absent)."""
        if not path.exists():
            return {}
        fix = "fix it or delete it to use the defaults"
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ValueError(f"{path}: not valid JSON ({err}); {fix}") from None
        if not isinstance(data, dict):
            raise ValueError(f"{path}: must hold a JSON object with keys among "
                             f"{', '.join(_TOP_KEYS)}; {fix}")
        unknown = sorted(set(data) - set(_TOP_KEYS))
        if unknown:
            raise ValueError(f"{path}: unknown keys {unknown}; allowed: {', '.join(_TOP_KEYS)}")
        out: dict[str, Any] = {}
        for key in ("default_speed_mps", "default_normal_force_n"):
            if key in data:
                out[key] = _positive(data[key], key, str(path))
        files = data.get("files", {})
        if not isinstance(files, dict):
            raise ValueError(f"{path}: 'files' must map '<terrain>/<file>.wav' to objects; {fix}")
        out["files"] = {}
        for rel, entry in files.items():
            where = f"{path} entry {rel!r}"
            if rel not in known_files:
                raise ValueError(f"{where}: no such WAV file in the bank (keys are paths like "
                                 f"'cobble/a.wav' relative to {path.parent}); remove the entry "
                                 f"or add the file")
            if not isinstance(entry, dict):
                raise ValueError(f"{where}: must be an object with keys among "
                                 f"{', '.join(_FILE_KEYS)}")
            bad = sorted(set(entry) - set(_FILE_KEYS))
            if bad:
                raise ValueError(f"{where}: unknown keys {bad}; allowed: {', '.join(_FILE_KEYS)}")
            out["files"][rel] = {k: _positive(v, k, where) for k, v in entry.items()}
        return out

    def save(self, folder: str | os.PathLike[str], overwrite: bool = False) -> None:
        """Write the bank in the format :meth:`load` reads (16-bit WAV plus ``bank.json``).

        Each recording is written as ``<folder>/<terrain>/<name>.wav`` with ``name`` taken from
        its ``path`` (made unique within the terrain); ``bank.json`` lists every file's speed
        and force. Audio beyond [-1, 1] is clipped by the 16-bit writer.

        Parameters
        ----------
        folder : str or os.PathLike
            Target folder; created if missing.
        overwrite : bool
            When false, a folder that already holds anything is refused. When true, the
            ``.wav`` files in its terrain subfolders and its ``bank.json`` are deleted first
            (other files are left alone).

        Raises
        ------
        ValueError
            When ``folder`` is a file, or is not empty and ``overwrite`` is false.
        """
        root = Path(folder)
        if root.exists() and not root.is_dir():
            raise ValueError(f"{root}: exists and is not a folder; choose another target")
        if root.is_dir() and any(root.iterdir()):
            if not overwrite:
                raise ValueError(f"{root}: folder is not empty; choose an empty folder or pass "
                                 f"overwrite=True to replace its bank")
            for name in TERRAIN_NAMES:
                sub = root / name
                if sub.is_dir():
                    for wav in sub.iterdir():
                        if wav.is_file() and wav.suffix.lower() == ".wav":
                            wav.unlink()
                    if not any(sub.iterdir()):
                        shutil.rmtree(sub)
            (root / BANK_JSON).unlink(missing_ok=True)
        entries: dict[str, dict[str, float]] = {}
        for terrain, recs in self._recordings.items():
            used: set[str] = set()
            for i, rec in enumerate(recs):
                stem = Path(rec.path).stem or f"{terrain}_{i}"
                name = f"{stem}.wav"
                if name.lower() in used:
                    name = f"{stem}_{i}.wav"
                used.add(name.lower())
                write_wav(root / terrain / name, rec.audio, self._sample_rate)
                entries[f"{terrain}/{name}"] = {"speed_mps": rec.speed_mps,
                                                "normal_force_n": rec.normal_force_n}
        write_json(root / BANK_JSON, {"files": entries,
                                      "default_speed_mps": DEFAULT_SPEED_MPS,
                                      "default_normal_force_n": DEFAULT_NORMAL_FORCE_N})


# ---------------------------------------------------------------------- counter-based random


def _mix64(z: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser on a uint64 array (a bijective, well-mixing hash)."""
    z = z ^ (z >> np.uint64(30))
    z = z * np.uint64(0xBF58476D1CE4E5B9)
    z = z ^ (z >> np.uint64(27))
    z = z * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def _uniform(key: int, counters: np.ndarray, stream: int) -> np.ndarray:
    """Uniform floats in [0, 1) that depend only on ``(key, counter, stream)``.

    Parameters
    ----------
    key : int
        A 64-bit key (the hashed seed).
    counters : np.ndarray
        Non-negative integers, shape ``(m,)`` (grain or recording indices).
    stream : int
        Which independent stream (jitter, recording choice, offsets).

    Returns
    -------
    np.ndarray
        float64, shape ``(m,)``.
    """
    z = _hash(key, counters, stream)
    return (z >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)  # 2**53


def _hash(key: int, counters: np.ndarray, stream: int) -> np.ndarray:
    """64 random bits per counter, depending only on ``(key, counter, stream)``; uint64 ``(m,)``."""
    base = np.uint64((key + stream * 0xD1B54A32D192ED03) & _MASK64)
    return _mix64(np.asarray(counters, dtype=np.uint64) * np.uint64(0x9E3779B97F4A7C15) ^ base)


def _seed_key(seed: int) -> int:
    """Hash an arbitrary Python int seed to a 64-bit key."""
    z = np.array([int(seed) & _MASK64], dtype=np.uint64)
    hi = np.array([(int(seed) >> 64) & _MASK64], dtype=np.uint64)  # big seeds still differ
    return int(_mix64(_mix64(z) ^ hi)[0])


# ---------------------------------------------------------------------- the granular player


class GranularPlayer:
    """Stateful, chunk-exact granular overlap-add player of a :class:`SampleBank`.

    Parameters
    ----------
    bank : SampleBank
        The recordings; the output sample rate is ``bank.sample_rate``.
    seed : int
        Seed of every random choice (recording per terrain run, per-grain jitter, offsets).
    grain_s : float
        Grain length (s); the hop is half of it (50 % overlap). 40 ms keeps the texture of a
        recording while following speed changes at 20 ms resolution.
    jitter_s : float
        Half-width of the uniform per-grain read-position jitter (s). 3 ms is longer than the
        correlation time of wheel noise, so overlapping grains sum incoherently and loop seams
        are masked, yet short against the grain, so slower texture continues.
    min_rate, max_rate : float
        Clamp of the playback rate ``|v| / v_rec`` (0.1x to 4x by default: beyond 4x a 40 ms
        grain would read 160 ms of source and smear transients).
    min_speed_mps : float
        Below this ground speed (m/s) a grain is silent (0.1 m/s: the slowest speed the paper
        recorded; a wheel rolling slower makes no usable sound).

    Notes
    -----
    Grain ``k`` starts at absolute sample ``k * hop_samples`` and is scheduled by the call that
    contains that sample; the player has zero latency (:attr:`latency_samples` is 0). See the
    module docstring for the parameter laws.
    """

    def __init__(self, bank: SampleBank, seed: int, grain_s: float = 0.04,
                 jitter_s: float = 0.003, min_rate: float = 0.1, max_rate: float = 4.0,
                 min_speed_mps: float = 0.1) -> None:
        if not bank.terrains:
            raise ValueError("the sample bank is empty; load a bank with at least one terrain")
        sr = bank.sample_rate
        hop = int(round(float(grain_s) * sr / 2.0))
        if not math.isfinite(grain_s) or hop < 2:
            raise ValueError(f"grain_s={grain_s!r} gives a hop of {hop} samples at {sr} Hz; "
                             f"use a grain of at least {4 / sr:.2e} s")
        if not (math.isfinite(min_rate) and math.isfinite(max_rate) and 0 < min_rate <= max_rate):
            raise ValueError(f"need 0 < min_rate <= max_rate, got {min_rate!r}, {max_rate!r}")
        if not (math.isfinite(jitter_s) and jitter_s >= 0):
            raise ValueError(f"jitter_s must be finite and >= 0, got {jitter_s!r}")
        if not (math.isfinite(min_speed_mps) and min_speed_mps >= 0):
            raise ValueError(f"min_speed_mps must be finite and >= 0, got {min_speed_mps!r}")
        self._bank = bank
        self._seed = int(seed)
        self._key = _seed_key(self._seed)
        self._sr = sr
        self._hop = hop
        self._len = 2 * hop
        self._min_rate = float(min_rate)
        self._max_rate = float(max_rate)
        self._jitter = float(jitter_s) * sr  # in samples
        self._min_speed = float(min_speed_mps)
        # Periodic Hann: w[j] + w[j + hop] == 1 exactly in exact arithmetic (50 % overlap-add).
        j = np.arange(self._len, dtype=np.float64)
        self._window = (0.5 - 0.5 * np.cos(2.0 * np.pi * j / self._len)).astype(np.float32)
        self._jj = np.arange(self._len, dtype=np.float32)
        # All recordings in one flat array, each followed by a cyclic copy of its start long
        # enough for the farthest read of one grain (+4: interpolation partner and rounding).
        pad = int(math.ceil(self._max_rate * (self._len - 1))) + 4
        chunks, base, length, v_rec, f_rec = [], [], [], [], []
        first = np.zeros(len(TERRAIN_NAMES) + 1, dtype=np.int64)  # index 0 is terrain -1
        count = np.ones(len(TERRAIN_NAMES) + 1, dtype=np.int64)
        self._has = np.zeros(len(TERRAIN_NAMES) + 1, dtype=bool)
        offset = 0
        for t, name in enumerate(TERRAIN_NAMES):
            if name not in bank:
                continue
            recs = bank.recordings(name)
            first[t + 1], count[t + 1] = len(base), len(recs)
            self._has[t + 1] = True
            for rec in recs:
                n = rec.audio.size
                chunks.append(np.resize(rec.audio, n + pad))  # np.resize repeats cyclically
                base.append(offset)
                length.append(n)
                v_rec.append(rec.speed_mps)
                f_rec.append(rec.normal_force_n)
                offset += n + pad
        self._flat = np.concatenate(chunks).astype(np.float32)
        self._diff = np.empty_like(self._flat)  # flat[i + 1] - flat[i], for interpolation
        self._diff[:-1] = self._flat[1:] - self._flat[:-1]
        self._diff[-1] = 0.0
        self._base = np.asarray(base, dtype=np.int64)
        self._rec_len = np.asarray(length, dtype=np.float64)
        self._v_rec = np.asarray(v_rec, dtype=np.float64)
        self._f_rec = np.asarray(f_rec, dtype=np.float64)
        self._first = first
        self._count = count
        # A random start per recording, so different seeds read different parts.
        self._rec_offset = _uniform(self._key, np.arange(len(base)), 2) * self._rec_len
        self.reset()

    # -------------------------------------------------------------------------- properties

    @property
    def sample_rate(self) -> int:
        """Output sample rate (Hz), the bank's."""
        return self._sr

    @property
    def hop_samples(self) -> int:
        """Distance between grain starts (samples)."""
        return self._hop

    @property
    def grain_samples(self) -> int:
        """Grain length (samples), twice the hop."""
        return self._len

    @property
    def latency_samples(self) -> int:
        """Output delay (samples): 0, a grain is scheduled when its start sample is rendered."""
        return 0

    @property
    def position(self) -> int:
        """The absolute sample index the next :meth:`render` call must start at."""
        return self._next

    def reset(self) -> None:
        """Forget all state; the next :meth:`render` starts at sample 0."""
        self._next = 0
        self._tail = np.zeros(self._len, dtype=np.float32)  # overlap-add of [next, next + len)
        self._dist = 0  # sum of |v| over samples < next (_DIST_QUANTUM m/s * samples)
        self._prev_terrain = -2  # terrain of the last scheduled grain (-2: none yet)
        self._prev_rec = 0  # global recording index of the last scheduled grain

    # ------------------------------------------------------------------------------ render

    def render(self, start_sample: int, speed_mps: np.ndarray, normal_force_n: np.ndarray,
               terrain_index: np.ndarray) -> np.ndarray:
        """Render the audio of ``n`` consecutive samples from per-sample wheel controls.

        Parameters
        ----------
        start_sample : int
            Absolute index of the first sample; must equal :attr:`position` (calls are
            contiguous; :meth:`reset` starts again at 0).
        speed_mps : np.ndarray
            The wheel's ground speed per sample (m/s), shape ``(n,)``; the sign is ignored.
        normal_force_n : np.ndarray
            The contact normal force per sample (N), shape ``(n,)``; negative values count as 0.
        terrain_index : np.ndarray
            Integer class index per sample, shape ``(n,)``; ``-1`` means no contact (silence).

        Returns
        -------
        np.ndarray
            float32 audio, shape ``(n,)``, at :attr:`sample_rate`. Splitting the controls into
            any consecutive chunks gives bit-identical concatenated output.

        Raises
        ------
        ValueError
            When the call is not contiguous, the arrays differ in length or are not 1-D,
            ``terrain_index`` is not integer, speed or force is not finite, a terrain index is
            out of range, or the bank lacks a terrain that a grain starts on. The player's
            state is unchanged when it raises.

        Notes
        -----
        Speed enters every sample (it is integrated into the travelled distance); force and
        terrain are read only at grain starts (every :attr:`hop_samples` samples).
        """
        if isinstance(start_sample, (bool, np.bool_)) or not isinstance(
                start_sample, (int, np.integer)):
            raise ValueError(f"start_sample must be an int, got {start_sample!r}")
        start = int(start_sample)
        if start != self._next:
            raise ValueError(f"render calls must be contiguous: expected start_sample="
                             f"{self._next}, got {start}; call reset() to start again at 0")
        speed = np.asarray(speed_mps)
        force = np.asarray(normal_force_n)
        terrain = np.asarray(terrain_index)
        n = speed.shape[0] if speed.ndim == 1 else -1
        if n < 0 or force.shape != (n,) or terrain.shape != (n,):
            raise ValueError(f"speed_mps, normal_force_n and terrain_index must be 1-D arrays of "
                             f"one length, got shapes {speed.shape}, {force.shape}, "
                             f"{terrain.shape}")
        if n and not np.issubdtype(terrain.dtype, np.integer):
            raise ValueError(f"terrain_index must be an integer array, got dtype {terrain.dtype}")
        if n == 0:
            return np.zeros(0, dtype=np.float32)

        # Travelled distance in fixed point (units of _DIST_QUANTUM m/s * samples): integer
        # sums are exact in any order, so the distance at a grain start does not depend on
        # where the chunk boundaries fall.
        vabs = np.abs(speed, dtype=np.float64)
        vmax = float(vabs.max())
        if not vmax <= _MAX_SPEED_MPS:  # also catches NaN
            raise ValueError(f"speed_mps must be finite with |v| <= {_MAX_SPEED_MPS:g} m/s, "
                             f"got {vmax!r}")
        vabs *= 1.0 / _DIST_QUANTUM
        quanta = vabs.astype(np.int64)  # truncation: a bias below 1e-6 m/s

        hop, glen = self._hop, self._len
        k0 = -(-start // hop)  # first grain starting in [start, start + n)
        k1 = -(-(start + n) // hop)
        g = k1 - k0
        if g:
            ks = np.arange(k0, k1, dtype=np.int64)
            local = ks * hop - start  # grain starts relative to this call
            tk = terrain[local].astype(np.int64)
            bad = (tk < OFF_COURSE) | (tk >= len(TERRAIN_NAMES))
            if bad.any():
                raise ValueError(f"terrain_index must lie in [-1, {len(TERRAIN_NAMES) - 1}], got "
                                 f"{int(tk[bad][0])} at sample {start + int(local[bad][0])}")
            lacking = ~self._has[tk + 1] & (tk >= 0)
            if lacking.any():
                raise ValueError(self._bank._missing_message(TERRAIN_NAMES[int(tk[lacking][0])]))
            fk = force[local].astype(np.float64)
            if not np.all(np.isfinite(fk)):
                raise ValueError("normal_force_n contains NaN or infinite values")
            vk = np.abs(speed[local].astype(np.float64))

            # Distance before each grain start: segment sums between grain starts.
            lead = int(local[0] > 0)
            bounds = np.concatenate(([0], local)) if lead else local
            seg = np.add.reduceat(quanta, bounds)
            before = np.cumsum(seg) - seg + self._dist  # before[j]: up to bounds[j]
            dist_end = int(before[-1] + seg[-1])
            dk = before[lead:].astype(np.float64) * _DIST_QUANTUM

            # One hash per grain: high 32 bits -> jitter, low 32 bits -> recording choice.
            z = _hash(self._key, ks, 0)
            u_jit = (z >> np.uint64(32)).astype(np.float64) * _INV_2_32
            u_rec = (z & np.uint64(0xFFFFFFFF)).astype(np.float64) * _INV_2_32

            # Recording: drawn at the first grain of each run of one terrain, then kept.
            prev = np.empty(g, dtype=np.int64)
            prev[0] = self._prev_terrain
            prev[1:] = tk[:-1]
            run_start = tk != prev
            rec = np.full(g, self._prev_rec, dtype=np.int64)
            if run_start.any():
                pick = self._first[tk + 1] + (u_rec * self._count[tk + 1]).astype(np.int64)
                src = np.maximum.accumulate(np.where(run_start, np.arange(g), -1))
                rec = np.where(src >= 0, pick[np.maximum(src, 0)], rec)

            v_rec = self._v_rec[rec]
            ratio = vk / v_rec
            rate = np.clip(ratio, self._min_rate, self._max_rate)
            gain = np.sqrt(np.maximum(fk, 0.0) / self._f_rec[rec] * ratio)
            active = (tk >= 0) & (vk >= self._min_speed) & (gain > 0.0)
            jitter = (2.0 * u_jit - 1.0) * self._jitter
            pos = np.mod(self._rec_offset[rec] + dk / v_rec + jitter, self._rec_len[rec])
        else:
            dist_end = self._dist + int(quanta.sum())

        # Nothing is mutated above this line, so a raising call leaves the state as it was.
        acc = np.zeros(n + glen, dtype=np.float32)
        acc[:glen] += self._tail
        if g and active.any():
            if active.all():
                grains = self._grains(pos, rate, gain, rec)
            else:
                idx = np.flatnonzero(active)
                grains = np.zeros((g, glen), dtype=np.float32)
                grains[idx] = self._grains(pos[idx], rate[idx], gain[idx], rec[idx])
            # Overlap-add: hop-long segment i of the output gets the first half of grain i and
            # the second half of grain i - 1 -- at most two addends per sample, added onto a
            # zero-initialised buffer, so the float32 sum is the same in every chunking.
            lo = int(local[0])
            segments = acc[lo:lo + (g + 1) * hop].reshape(g + 1, hop)
            segments[:g] += grains[:, :hop]
            segments[1:] += grains[:, hop:]
        self._tail = acc[n:].copy()
        self._dist = dist_end
        if g:
            self._prev_terrain = int(tk[-1])
            self._prev_rec = int(rec[-1])
        self._next = start + n
        return acc[:n]

    def _grains(self, pos: np.ndarray, rate: np.ndarray, gain: np.ndarray,
                rec: np.ndarray) -> np.ndarray:
        """Windowed, resampled, scaled grains.

        Parameters
        ----------
        pos : np.ndarray
            Read position of each grain's first sample in its recording (samples, float64,
            in ``[0, length)``), shape ``(m,)``.
        rate : np.ndarray
            Playback rate (source samples per output sample), shape ``(m,)``.
        gain : np.ndarray
            Linear gain, shape ``(m,)``.
        rec : np.ndarray
            Global recording index, shape ``(m,)``.

        Returns
        -------
        np.ndarray
            float32, shape ``(m, grain_samples)``.
        """
        ipos = np.floor(pos)
        y = rate.astype(np.float32)[:, None] * self._jj[None, :]
        y += (pos - ipos).astype(np.float32)[:, None]  # read offset from ipos, >= 0
        whole = np.floor(y)
        y -= whole  # now the interpolation fraction in [0, 1)
        index = whole.astype(np.int64)
        index += (self._base[rec] + ipos.astype(np.int64))[:, None]
        out = self._flat[index]
        y *= self._diff[index]
        out += y  # linear interpolation a + frac * (b - a)
        out *= self._window[None, :]
        out *= gain.astype(np.float32)[:, None]
        return out


# ---------------------------------------------------------------------- benchmark helper


def _noise_recording(rng: np.random.Generator, seconds: float, sample_rate: int,
                     lo_hz: float, hi_hz: float) -> np.ndarray:
    """Band-limited Gaussian noise (FFT brick-wall), RMS 0.1, float32 shape ``(n,)``."""
    n = int(seconds * sample_rate)
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, 1.0 / sample_rate)
    spec[(f < lo_hz) | (f > hi_hz)] = 0.0
    x = np.fft.irfft(spec, n)
    return (0.1 * x / np.sqrt(np.mean(x ** 2))).astype(np.float32)


def benchmark_realtime_factor(seconds: float = 5.0, chunk_s: float = 0.2, seed: int = 0) -> float:
    """Measure how much faster than real time two wheels are rendered on one core.

    Builds an in-memory bank (nine terrains, two 2 s band-limited noise recordings each) and
    renders ``seconds`` of audio for two wheels (two players) from varying controls (speed
    0.2-1.2 m/s, force around 34 N, terrain changing every 0.5 s, off the course 5 % of the time), in chunks
    of ``chunk_s`` seconds (0.2 s: one classifier clip). Setup is not timed.

    Parameters
    ----------
    seconds : float
        Audio length per wheel (s).
    chunk_s : float
        Length of one ``render`` call (s).
    seed : int
        Seed of the test bank, controls and players.

    Returns
    -------
    float
        Real-time factor for the pair of wheels: ``seconds / wall time to render both`` (the
        project's target is at least 500).
    """
    sr = SAMPLE_RATE
    rng = np.random.default_rng(seed)
    recs = {name: [Recording(Path(f"{name}_{i}.wav"),
                             _noise_recording(rng, 2.0, sr, 100.0 + 200 * t, 3000.0 + 1500 * t),
                             DEFAULT_SPEED_MPS, DEFAULT_NORMAL_FORCE_N) for i in range(2)]
            for t, name in enumerate(TERRAIN_NAMES)}
    bank = SampleBank(recs, sr)
    n = int(seconds * sr)
    t = np.arange(n) / sr
    controls = []
    for wheel in range(2):
        speed = 0.7 + 0.5 * np.sin(2 * np.pi * 0.3 * t + wheel)
        force = 34.0 + 3.0 * rng.standard_normal(n)
        terrain = rng.integers(0, len(TERRAIN_NAMES), int(seconds * 2) + 1)[(t * 2).astype(int)]
        terrain[(t % 1.0) > 0.95] = OFF_COURSE
        controls.append((speed, force, terrain.astype(np.int64)))
    players = [GranularPlayer(bank, seed + w) for w in range(2)]
    step = max(1, int(chunk_s * sr))
    begin = time.perf_counter()
    for player, (speed, force, terrain) in zip(players, controls):
        for s in range(0, n, step):
            player.render(s, speed[s:s + step], force[s:s + step], terrain[s:s + step])
    wall = time.perf_counter() - begin
    return float(seconds / wall)
