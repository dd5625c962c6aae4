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
- Hidden entries (names starting with ``.``) and non-WAV files are ignored; sound files of other
  formats in a terrain folder (``.flac``, ``.ogg``, ``.aiff``, ...: :data:`~terrain_gym.audio.wavio.OTHER_AUDIO_SUFFIXES`)
  and WAV files at the bank's top level draw a warning and are not read.

Granular synthesis
------------------
:class:`GranularPlayer` turns per-sample wheel controls (ground speed, normal force, terrain
index) into audio by Hann-windowed overlap-add of grains cut from the bank's recordings:
grain ``k`` starts at absolute sample ``k * hop`` (``hop = grain / 2``, 50 % overlap, so the
windows sum to one) and takes every parameter from the controls at its start sample:

- recording: one of the terrain's recordings, drawn when the terrain under the wheel changes
  and kept while it stays the same, so consecutive grains continue one texture;
- playback rate ``r = |v| / v_rec``, clamped to ``[min_rate, max_rate]`` (0.1x to 4x by
  default); the source is resampled by linear interpolation, so pitch and spectral content move
  with speed. Above 1x a grain reads a copy of the recording low-passed for its octave of rates
  (``r`` in ``(2**(k-1), 2**k]`` reads copy ``k``, cut at ``sample_rate / 2**(k+1)``), so that
  nothing folds back below Nyquist: played at 2.4x, a recording's treble above 4.6 kHz would
  land at up to 2.4 times its frequency, and beyond 22.05 kHz fold into the band a classifier
  reads (white noise: 39 % of the output's power in 0.1-11 kHz was such alias before 0.24.0). Every
  copy keeps what lands below a quarter of the sample rate (11 kHz), at any rate;
- gain ``sqrt((F / F_rec) * (|v| / v_rec))`` (the rolling gain law: acoustic power proportional
  to the mechanical power ``F v`` fed into the contact), zero below ``min_speed_mps`` and for
  terrain ``-1`` (off the course / no contact);
- read position: the travelled distance ``sum(|v|) / sample_rate`` up to the grain start
  (integrated per sample, in fixed point so that the sum is exact in any chunking) converted to
  recording samples (``/ v_rec``), plus a per-recording random offset and a small per-grain
  jitter, wrapped at the end of the recording. At a steady speed consecutive grains therefore
  read the same source samples where they overlap and the recording is played continuously.

Randomness comes from a counter-based hash of ``(seed, grain index)`` (and of ``(seed,
recording)`` for the offsets), never from the order or size of the render calls.

Scheduling and latency: a grain is scheduled by the call that contains its start sample, and
output sample ``t`` only needs grains that start at or before ``t``, so the player has **zero
latency**: ``render`` returns the finished audio for exactly the samples whose controls it was
given; the parts of grains that run past the end of a call are carried to the next one as an
overlap-add tail. Chunking the controls arbitrarily therefore gives bit-identical output.
"""

from __future__ import annotations

import glob
import json
import math
import os
import re
import shutil
import tempfile
import time
import unicodedata
import warnings
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import soundfile as sf

from terrain_gym.arguments import check_bool, check_seed
from terrain_gym.audio import SAMPLE_RATE
from terrain_gym.audio.wavio import OTHER_AUDIO_SUFFIXES, SILENCE_RMS, read_audio, write_wav
from terrain_gym.fileio import interrupts_deferred, orphans, sha256_of, write_json
from terrain_gym.terrains import OFF_COURSE, TERRAIN_NAMES, terrain_index

DEFAULT_SPEED_MPS = 0.5
"""Recording speed assumed when ``bank.json`` gives none (m/s; mid-range of the paper's
0.1-1.0 m/s)."""

DEFAULT_NORMAL_FORCE_N = 34.0
"""Recording normal force assumed when ``bank.json`` gives none (N): the load on one P3-DX drive
wheel, about 38 % of the 9 kg robot's 88 N weight (the rear caster carries the other 23 %)."""

BANK_JSON = "bank.json"
"""Name of the optional metadata file at the top of a bank folder."""

# Shortest recording a bank takes: the player loops a recording, and one shorter than its 40 ms
# grain would repeat within a grain, a tone at sample_rate / n Hz instead of the terrain's texture.
MIN_RECORDING_S = 0.05

_FILE_KEYS = ("speed_mps", "normal_force_n")
_TOP_KEYS = ("files", "default_speed_mps", "default_normal_force_n")
_MASK64 = (1 << 64) - 1
_DIST_QUANTUM = 2.0 ** -20
"""Speed quantum of the fixed-point distance integral (m/s; about 1e-6 m/s)."""
_MAX_SPEED_MPS = 1e4
"""Largest accepted |speed| (m/s): far beyond any wheel, small enough for int64 distance sums."""
_INV_2_53 = 2.0 ** -53
_STREAM_JITTER, _STREAM_RECORDING, _STREAM_OFFSET = 0, 1, 2  # independent random streams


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



def _terrain_wavs(folder: Path) -> list[Path]:
    """The recordings a bank reads from one terrain folder: its ``.wav`` files, hidden ones not."""
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() == ".wav"
                  and not p.name.startswith("."))


def _check_bank_layout(root: Path, subdirs: list[Path]) -> None:
    """Refuse, saying what was given, the folders that are mistaken for a bank most often: a
    generated dataset (``--bank`` for ``--data``: its ``manifest.json`` drew "rename it to
    bank.json", its ``episodes/`` "rename it to a terrain"), the folder above a bank ("rename
    'my_bank' to a terrain") and a bank's own terrain folder ("create terrain subfolders")."""
    if (root / "manifest.json").is_file() and (root / "shards").is_dir():
        raise ValueError(f"{str(root)!r} is a generated dataset (manifest.json, shards/), not a sample bank; "
                         "give the folder that holds one subfolder of WAV files per terrain")
    if any(sub.name in TERRAIN_NAMES for sub in subdirs):
        return
    holding = [sub for sub in subdirs if any(d.is_dir() and d.name in TERRAIN_NAMES for d in sub.iterdir())]
    if holding:  # the bank lies one level down
        raise ValueError(f"sample bank folder {str(root)!r} has no terrain subfolders, but {str(holding[0])!r} "
                         "has: give that folder as the bank")
    if root.name in TERRAIN_NAMES and _terrain_wavs(root):  # one terrain's folder of the bank
        raise ValueError(f"sample bank folder {str(root)!r} is one terrain's folder ({root.name}/*.wav); give "
                         f"the bank folder that holds it, {str(root.parent)!r}")
    if not subdirs and _terrain_wavs(root):  # recordings straight in the folder
        raise ValueError(f"sample bank folder {str(root)!r} has no terrain subfolders: its WAV files must lie in "
                         f"a subfolder named after their terrain, <bank>/<terrain>/*.wav, terrain one of: "
                         f"{', '.join(TERRAIN_NAMES)}")


def _mix_peak(path: Path, audio: np.ndarray, info: Any, sample_rate: int) -> float:
    """The largest magnitude of ``path``'s mono mix at its own rate (``audio`` is that mix
    resampled to ``sample_rate``: it is the mix itself where the rates agree)."""
    if info.samplerate == sample_rate:
        return float(np.abs(audio).max())
    peak = 0.0
    for block in sf.blocks(str(path), blocksize=1 << 16, dtype="float32", always_2d=True):
        peak = max(peak, float(np.abs(block.mean(axis=1)).max()))
    return peak


def _bank_files(folder: str | os.PathLike[str]) -> dict[str, Path]:
    """The files :meth:`SampleBank.load` reads in ``folder``: ``terrain/name.wav`` (and ``bank.json``) -> path."""
    root = Path(folder)
    files = {f"{sub.name}/{wav.name}": wav for sub in sorted(root.iterdir())
             if sub.is_dir() and sub.name in TERRAIN_NAMES for wav in _terrain_wavs(sub)}
    if (root / BANK_JSON).is_file():
        files[BANK_JSON] = root / BANK_JSON
    return files


def bank_checksums(folder: str | os.PathLike[str]) -> dict[str, str]:
    """The SHA-256 of each file :meth:`SampleBank.load` reads in ``folder`` (its terrain folders'
    WAV files and ``bank.json``): ``terrain/name.wav`` -> hex digest. A dataset stores them, so a
    resumed run with other recordings in the folder is noticed."""
    return {rel: sha256_of(path) for rel, path in _bank_files(folder).items()}


def bank_signature(folder: str | os.PathLike[str]) -> tuple[tuple[str, int, int, int, int], ...]:
    """What a bank's files look like without reading them: each one's name, size, inode,
    modification and status-change time (nanoseconds). Equal signatures: the same files, as far
    as a cache of the loaded bank cares. The status-change time and inode are there because
    ``cp -p``, ``rsync -a`` and ``tar`` keep a replaced file's modification time (and a
    recording of the same length has the same size); no copy can set them back."""
    return tuple((rel, (st := path.stat()).st_size, st.st_ino, st.st_mtime_ns, st.st_ctime_ns)
                 for rel, path in _bank_files(folder).items())


def check_bank_folder(folder: str | os.PathLike[str], overwrite: bool, flag: str = "overwrite=True") -> None:
    """Raise ``ValueError`` if a bank cannot be saved to ``folder``: a file there, or a folder
    that holds anything while ``overwrite`` is false (``flag`` names the option in the message)."""
    check_bool(overwrite, "overwrite")  # bool("no") is True: the bank there would be deleted
    root = Path(folder)
    if root.exists() and not root.is_dir():
        raise ValueError(f"{root}: exists and is not a folder; choose another target")
    if root.is_dir() and any(root.iterdir()) and not overwrite:
        raise ValueError(f"{root}: folder is not empty; pass {flag} to replace its bank, or choose an empty folder")
    blocking = [name for name in TERRAIN_NAMES if (root / name).exists() and not (root / name).is_dir()]
    if blocking:  # the bank's terrain folders would go there
        raise ValueError(f"{root}: {', '.join(blocking)} there are files, where the bank's terrain folders go; "
                         "move them or choose another target")
    linked = [name for name in TERRAIN_NAMES if _is_link(root / name)]
    if linked:  # replacing its WAVs would delete the recordings in the folder it links to
        raise ValueError(f"{root}: {', '.join(linked)} there {'is a link' if len(linked) == 1 else 'are links'} to "
                         f"another folder ({os.path.realpath(root / linked[0])}), whose WAV files saving a bank over "
                         "it would delete; remove the link or choose another target")


def _is_link(path: Path) -> bool:
    """Whether ``path`` is a symbolic link or a Windows directory junction (``mklink /J``, which
    needs no administrator rights, unlike a symbolic link there): ``is_symlink`` is false for a
    junction, and its folder's files are the target's."""
    if path.is_symlink():
        return True
    is_junction = getattr(path, "is_junction", None)  # Python 3.12
    if is_junction is not None:
        return bool(is_junction())
    try:
        st = os.lstat(path)
    except OSError:
        return False
    # A junction's reparse tag (Windows only; Python 3.12's is_junction asks the same): any reparse
    # point is not one, OneDrive's folders (IO_REPARSE_TAG_CLOUD_*) and deduplicated files are too.
    return bool(getattr(st, "st_file_attributes", 0) & 0x400) and getattr(st, "st_reparse_tag", 0) == 0xA0000003

def _first_few(names: Sequence[str]) -> str:
    """The first three of ``names`` for a message, with ", ..." when there are more."""
    return ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")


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
        is not a non-empty finite 1-D array, is silent (RMS below :data:`~terrain_gym.audio.wavio.SILENCE_RMS`,
        as :meth:`load` refuses a file) or whose speed/force is not finite and positive.
    """

    def __init__(self, recordings: Mapping[str, Sequence[Recording]],
                 sample_rate: int = SAMPLE_RATE) -> None:
        if (isinstance(sample_rate, bool) or not isinstance(sample_rate, (int, np.integer))
                or not 1000 <= sample_rate <= 768_000):  # 44100.7 was cut to 44100, "44100" taken as it was
            raise ValueError(f"sample_rate must be a whole number of Hz in [1000, 768000], got {sample_rate!r}")
        self._sample_rate = int(sample_rate)
        by_terrain: dict[str, list[Recording]] = {}
        for name, recs in recordings.items():
            terrain_index(name)  # raises, listing the valid names
            recs = list(recs)
            if not recs:
                raise ValueError(f"terrain {name!r} has no recordings; drop it or add one")
            checked = []
            for i, rec in enumerate(recs):
                where = f"{rec.path}"
                if np.asarray(rec.audio).dtype.kind not in "f":  # int16 samples as floats peaked at 32767
                    raise ValueError(f"{where}: audio must be float samples in [-1, 1], got {np.asarray(rec.audio).dtype}; "
                                     "scale integer samples first (int16: audio / 32768)")
                audio = np.asarray(rec.audio, dtype=np.float32)
                if audio.ndim != 1 or audio.size == 0:
                    raise ValueError(f"{where}: audio must be a non-empty mono array of shape "
                                     f"(n,), got shape {audio.shape}")
                if not np.all(np.isfinite(audio)):
                    raise ValueError(f"{where}: audio contains NaN or infinite samples")
                if float(np.sqrt(np.mean(audio.astype(np.float64) ** 2))) < SILENCE_RMS:  # as load() refuses the file
                    raise ValueError(f"{name} recording {i + 1} of {len(recs)} ({where}): the audio is silent (RMS below "
                                     f"-120 dBFS); give a recording of the wheel rolling on {name}, or leave it out")
                if audio.size < MIN_RECORDING_S * self._sample_rate:
                    raise ValueError(f"{where}: {audio.size} samples ({audio.size / self._sample_rate:.3g} s) is "
                                     f"too short; a recording must last at least {MIN_RECORDING_S:g} s "
                                     f"({int(math.ceil(MIN_RECORDING_S * self._sample_rate))} samples at "
                                     f"{self._sample_rate} Hz); record a longer stretch of the terrain")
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

    def check_covers(self, terrains: Iterable[str], driven_by: str,
                     remedy: str = "Add a folder of WAV files for each, or render a whole bank with "
                                   "`terrain-gym make-bank`") -> None:
        """Raise ``ValueError`` unless the bank has recordings of every one of ``terrains``; the
        message names the missing ones, says that ``driven_by`` ("the course drives") and ends
        with ``remedy``."""
        missing = [t for t in dict.fromkeys(terrains) if t not in self._recordings]
        if missing:
            raise ValueError(f"the sample bank has no recordings of {', '.join(missing)}, which {driven_by}; it has: "
                             f"{', '.join(self.terrains) or 'none'}. {remedy}")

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
        if isinstance(folder, str) and not folder.strip():  # Path("") is the working folder
            raise ValueError("the sample bank folder is empty (''); pass the folder that holds one subfolder "
                             "of WAV files per terrain")
        root = Path(folder)
        if not root.exists():
            raise ValueError(f"sample bank folder {str(root)!r} does not exist; pass the folder "
                             f"that holds one subfolder of WAV files per terrain (--bank default: the shipped bank)")
        if not root.is_dir():
            raise ValueError(f"sample bank {str(root)!r} is not a folder; pass the folder that "
                             f"holds one subfolder of WAV files per terrain")
        subdirs = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
        _check_bank_layout(root, subdirs)  # a dataset, a bank one level down or up: said as such
        if not subdirs:
            raise ValueError(f"sample bank folder {str(root)!r} has no terrain subfolders; "
                             f"create <bank>/<terrain>/*.wav with terrain one of: "
                             f"{', '.join(TERRAIN_NAMES)}")
        if (root / BANK_JSON).is_dir():  # said "folder name 'bank.json' is not a terrain; rename it"
            raise ValueError(f"{root / BANK_JSON}: is a folder; the bank's metadata is a JSON file of that name "
                             "(or none: the defaults); remove the folder")
        metadata = root / BANK_JSON
        other_json = sorted(p.name for p in root.iterdir() if p.is_file() and p.suffix.lower() == ".json"
                            and p.name != BANK_JSON and not p.name.startswith(".")
                            and not (metadata.is_file() and p.samefile(metadata)))  # macOS: Bank.json is read
        if other_json:  # Bank.json, bank.JSON, banks.json: read by nothing, so every file took the defaults
            warnings.warn(f"sample bank {str(root)!r}: {_first_few(other_json)} "
                          f"at its top level {'is' if len(other_json) == 1 else 'are'} not read: only {BANK_JSON} "
                          f"gives the recordings' speeds and forces (else {DEFAULT_SPEED_MPS:g} m/s, "
                          f"{DEFAULT_NORMAL_FORCE_N:g} N); rename it to {BANK_JSON}", stacklevel=2)
        stray = sorted(p.name for p in root.iterdir() if p.is_file() and p.suffix.lower() == ".wav")
        if stray:  # read by nothing: a bank's recordings live in its terrain folders
            warnings.warn(f"sample bank {str(root)!r}: {len(stray)} WAV file(s) at its top level are not read "
                          f"({_first_few(stray)}); move each into the "
                          f"folder of its terrain, <bank>/<terrain>/", stacklevel=2)
        files: dict[str, tuple[str, Path]] = {}
        nested = sorted(str(w.relative_to(root)) for sub in subdirs if sub.name in TERRAIN_NAMES
                        for w in sub.rglob("*") if w.parent != sub and w.is_file() and w.suffix.lower() == ".wav")
        if nested:  # read by nothing either: a terrain's recordings lie in its folder itself
            warnings.warn(f"sample bank {str(root)!r}: {len(nested)} WAV file(s) in folders inside a terrain folder "
                          f"are not read ({_first_few(nested)}); move each up "
                          "into <bank>/<terrain>/", stacklevel=2)
        other_audio: list[str] = []  # a.flac beside a.wav was passed over without a word
        for sub in subdirs:
            if sub.name not in TERRAIN_NAMES:
                raise ValueError(f"{sub}: folder name {sub.name!r} is not a terrain; rename it "
                                 f"to one of: {', '.join(TERRAIN_NAMES)}")
            wavs = _terrain_wavs(sub)
            others = sorted(p.name for p in sub.iterdir() if p.suffix.lower() in OTHER_AUDIO_SUFFIXES
                            and p.is_file() and not p.name.startswith("."))
            if not wavs:
                held = (f" ({_first_few(others)} "
                        f"{'is' if len(others) == 1 else 'are'} not WAV: only .wav files are read, convert to WAV)"
                        if others else "")
                raise ValueError(f"{sub}: terrain folder holds no .wav files{held}; add recordings "
                                 f"or remove the folder")
            other_audio += (f"{sub.name}/{name}" for name in others)
            for wav in wavs:  # names in NFC: macOS stores them decomposed, bank.json holds them as typed
                rel = unicodedata.normalize("NFC", f"{sub.name}/{wav.name}")
                if rel in files:  # Linux keeps both forms of one name apart: one would be lost
                    raise ValueError(f"{sub}: {files[rel][1].name!r} and {wav.name!r} are one name in two Unicode "
                                     "forms (composed and decomposed); rename one of them")
                files[rel] = (sub.name, wav)
        if other_audio:
            warnings.warn(f"sample bank {str(root)!r}: {len(other_audio)} sound file(s) in its terrain folders are not "
                          f"WAV, so not read ({_first_few(other_audio)}); "
                          "only .wav files are read: convert them to WAV to use them, or move them out of the bank",
                          stacklevel=2)
        meta = cls._read_meta(root / BANK_JSON, set(files))
        default_v = meta.get("default_speed_mps", DEFAULT_SPEED_MPS)
        default_f = meta.get("default_normal_force_n", DEFAULT_NORMAL_FORCE_N)
        per_file: dict[str, dict[str, float]] = meta.get("files", {})
        recordings: dict[str, list[Recording]] = {}
        upsampled: dict[str, int] = {}
        loud: dict[str, float] = {}  # peaks beyond full scale (float WAVs hold them)
        for rel, (terrain, path) in files.items():
            entry = per_file.get(rel, {})
            audio = read_audio(path, sample_rate)  # ValueError naming the file
            info = sf.info(str(path))
            # Only a float file can hold samples beyond full scale; the peak is the file's own mix,
            # not the resampled one: a 48 kHz file normalised to 0 dBFS overshoots a hair when
            # resampled, and "scale them into [-1, 1]" was said of a file already there.
            if info.subtype in ("FLOAT", "DOUBLE") and (peak := _mix_peak(path, audio, info, sample_rate)) > 1.0:
                loud[rel] = peak
            if (rate := info.samplerate) < sample_rate:
                upsampled[rel] = rate
            recordings.setdefault(terrain, []).append(Recording(
                path, audio, entry.get("speed_mps", default_v),
                entry.get("normal_force_n", default_f)))
        if loud:  # a float WAV may hold samples beyond full scale; a 16-bit render clips them
            worst = max(loud, key=loud.__getitem__)
            warnings.warn(f"sample bank {str(root)!r}: {len(loud)} of {len(files)} recordings go beyond full scale "
                          f"(the loudest: {worst}, peak {20 * math.log10(loud[worst]):+.1f} dBFS); renders of them "
                          "clip in 16-bit audio: scale them into [-1, 1]", stacklevel=2)
        if upsampled:
            # Accepted (documented), but the band above the file's Nyquist is silent: the DCNN's
            # front end reads up to 11 kHz, so a bank of 16 kHz files sounds unlike the procedural model.
            lowest = min(upsampled, key=upsampled.__getitem__)
            warnings.warn(
                f"sample bank {str(root)!r}: {len(upsampled)} of {len(files)} recordings are below {sample_rate} Hz "
                f"(the lowest: {lowest} at {upsampled[lowest]} Hz); upsampled, each holds nothing above half its "
                f"rate ({upsampled[lowest] / 2:g} Hz there). Record or export at {sample_rate} Hz for the full band",
                stacklevel=2)
        return cls(recordings, sample_rate)

    @staticmethod
    def _read_meta(path: Path, known_files: set[str]) -> dict[str, Any]:
        """Parse and validate ``bank.json`` (empty dict when absent)."""
        if not path.exists():
            return {}
        fix = "fix it or delete it to use the defaults"
        try:
            data = json.loads(path.read_text(encoding="utf-8-sig"))  # -sig: an editor's byte-order mark too
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ValueError(f"{path}: not valid JSON ({err}); {fix}") from None
        if not isinstance(data, dict):
            raise ValueError(f"{path}: must hold a JSON object with keys among "
                             f"{', '.join(_TOP_KEYS)}; {fix}")
        unknown = sorted(set(data) - set(_TOP_KEYS))
        if unknown:
            typed = next((k for k in unknown if k.lower().endswith(".wav") or "/" in k), None)
            where = (f"; a file's entry goes under 'files': {{\"files\": {{{json.dumps(typed)}: {{\"speed_mps\": 0.5, "
                     f"\"normal_force_n\": 34.0}}}}}}" if typed is not None else "")  # as typed at the top level, it was only "unknown"
            raise ValueError(f"{path}: unknown keys {unknown}; allowed: {', '.join(_TOP_KEYS)}{where}")
        out: dict[str, Any] = {}
        for key in ("default_speed_mps", "default_normal_force_n"):
            if key in data:
                out[key] = _positive(data[key], key, str(path))
        files = data.get("files", {})
        if not isinstance(files, dict):
            raise ValueError(f"{path}: 'files' must map '<terrain>/<file>.wav' to objects; {fix}")
        out["files"] = {}
        for typed, entry in files.items():
            where = f"{path} entry {typed!r}"
            rel = unicodedata.normalize("NFC", typed) if isinstance(typed, str) else typed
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
            if rel in out["files"]:  # the same file typed twice, in two Unicode forms: one entry would be lost
                raise ValueError(f"{where}: names the same file as another entry (the same name in another "
                                 "Unicode form); keep one of the two")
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
            ``.wav`` files in its terrain subfolders and its ``bank.json`` are replaced (other
            files are left alone), once the new bank is written whole in a staging folder
            beside it: a failed save leaves the old bank as it was.

        Raises
        ------
        ValueError
            When ``folder`` is a file, or is not empty and ``overwrite`` is false.
        """
        root = Path(folder)
        check_bank_folder(root, overwrite)
        if not self._recordings:  # load() would refuse the folder
            raise ValueError("the bank is empty; add recordings of at least one terrain before saving it")
        # Written into a staging folder beside it first: a failure there (a full disk) leaves the
        # old bank whole; then the old files go and the new ones are renamed in, bank.json last.
        root.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_staging(root)
        staging = Path(tempfile.mkdtemp(prefix=f".{root.name}.staging-{os.getpid()}-", dir=root.parent))
        try:
            self._write(staging)
            with interrupts_deferred():  # Ctrl-C while the files move would leave half a bank
                self._replace(root, staging)
        finally:
            shutil.rmtree(staging, ignore_errors=True)

    @staticmethod
    def _replace(root: Path, staging: Path) -> None:
        """Move the bank written in ``staging`` into ``root``, deleting ``root``'s old bank."""
        root.mkdir(exist_ok=True)
        if any(root.iterdir()):
            for name in TERRAIN_NAMES:
                sub = root / name
                if sub.is_dir():
                    for wav in sub.iterdir():
                        if wav.is_file() and wav.suffix.lower() == ".wav":
                            wav.unlink()
                    if not any(sub.iterdir()):
                        shutil.rmtree(sub)
            (root / BANK_JSON).unlink(missing_ok=True)
        for wav in sorted(staging.glob("*/*.wav")):
            (root / wav.parent.name).mkdir(exist_ok=True)
            os.replace(wav, root / wav.parent.name / wav.name)
        os.replace(staging / BANK_JSON, root / BANK_JSON)

    def _write(self, root: Path) -> None:
        """The bank's WAV files and ``bank.json`` into the empty folder ``root``."""
        entries: dict[str, dict[str, float]] = {}
        for terrain, recs in self._recordings.items():
            used: set[str] = set()
            for i, rec in enumerate(recs):
                stem = Path(rec.path).stem.lstrip(".") or f"{terrain}_{i}"  # load() skips hidden files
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


def _remove_stale_staging(root: Path) -> None:
    """Delete the staging folders that a killed :meth:`SampleBank.save` into ``root`` left
    beside it (``.NAME.staging-PID-XXXXXXXX``, its process gone): nothing else removes them."""
    ours = re.compile(rf"\.{re.escape(root.name)}\.staging-(\d+)-[a-z0-9_]{{8}}")
    for path in orphans(root.parent, f".{glob.escape(root.name)}.staging-*", ours):
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)


# ---------------------------------------------------------------------- counter-based random

_GOLDEN = 0x9E3779B97F4A7C15  # SplitMix64's increment (2**64 / golden ratio)


def _mix64(z: int) -> int:
    """SplitMix64 finaliser: a bijective, well-mixing hash of a 64-bit integer."""
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    return z ^ (z >> 31)


def _seed_key(seed: int) -> int:
    """Hash an arbitrary Python int seed (any size or sign) to a 64-bit key."""
    seed = int(seed)
    z = _mix64(seed & _MASK64)
    rest = seed >> 64
    while rest not in (0, -1):  # fold in the high words of big seeds
        z = _mix64(z ^ (rest & _MASK64))
        rest >>= 64
    return _mix64(z ^ (_GOLDEN if seed < 0 else 0))


def _uniform(key: int, counter: int, stream: int) -> float:
    """A uniform float in [0, 1) that depends only on ``(key, counter, stream)``."""
    z = _mix64((key ^ _mix64((counter * _GOLDEN + stream) & _MASK64)) & _MASK64)
    return (z >> 11) * _INV_2_53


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
        grain would read 160 ms of source and smear transients). The player holds
        ``1 + ceil(log2(max_rate))`` copies of the bank (three by default; one up to 1x): the recordings and
        one anti-aliased copy per octave of rates above 1x.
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
        if not isinstance(bank, SampleBank):
            raise TypeError(f"bank must be a SampleBank (e.g. SampleBank.load(folder)), got {type(bank).__name__}")
        if not bank.terrains:
            raise ValueError("the sample bank is empty; load a bank with at least one terrain")
        sr = bank.sample_rate
        if not math.isfinite(grain_s) or int(round(float(grain_s) * sr / 2.0)) < 2:
            raise ValueError(f"grain_s={grain_s!r} is too short at {sr} Hz; use a grain of at "
                             f"least {4 / sr:.2e} s")
        if grain_s > 1.0:  # each recording is padded by max_rate grains: gigabytes beyond this
            raise ValueError(f"grain_s={grain_s!r} is too long; use a grain of at most 1 s (default 0.04)")
        if not (math.isfinite(min_rate) and math.isfinite(max_rate) and 0 < min_rate <= max_rate <= 64):
            raise ValueError(f"need 0 < min_rate <= max_rate <= 64, got {min_rate!r}, {max_rate!r}")
        check_seed(seed)
        if not (math.isfinite(jitter_s) and jitter_s >= 0):
            raise ValueError(f"jitter_s must be finite and >= 0, got {jitter_s!r}")
        if not (math.isfinite(min_speed_mps) and min_speed_mps >= 0):
            raise ValueError(f"min_speed_mps must be finite and >= 0, got {min_speed_mps!r}")
        self._bank = bank
        self._seed = int(seed)
        self._key = _seed_key(self._seed)
        self._sr = sr
        self._hop = int(round(float(grain_s) * sr / 2.0))
        self._len = 2 * self._hop
        self._min_rate = float(min_rate)
        self._max_rate = float(max_rate)
        self._jitter = float(jitter_s) * sr  # in samples
        self._min_speed = float(min_speed_mps)
        # Periodic Hann: w[j] + w[j + hop] == 1 (50 % overlap-add reconstructs a steady source).
        j = np.arange(self._len, dtype=np.float64)
        self._window = (0.5 - 0.5 * np.cos(2.0 * np.pi * j / self._len)).astype(np.float32)
        self._ramp = np.arange(self._len, dtype=np.float32)
        # All recordings in one flat table (see _bank_table), shared by the players of one bank.
        pad = int(math.ceil(self._max_rate * (self._len - 1))) + 4
        self._table, layout, self._level_size = _bank_table(bank, pad, 1 + _rate_level(self._max_rate))
        self._recs: list[tuple[int, int, float, float, float]] = []  # base, len, v, F, offset
        self._terrain_recs: dict[int, tuple[int, int]] = {}  # class -> (first, count)
        for t, recs in layout:
            self._terrain_recs[t] = (len(self._recs), len(recs))
            for base, rec in recs:
                n = rec.audio.size
                # A random start per recording, so different seeds read different parts.
                offset = _uniform(self._key, len(self._recs), _STREAM_OFFSET) * n
                self._recs.append((base, n, rec.speed_mps, rec.normal_force_n, offset))
        self._index_dtype = np.int32 if self._table.size < 2**31 - 1 else np.int64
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
        self._prev_terrain: int | None = None  # terrain of the last scheduled grain
        self._prev_rec = 0  # recording of the last scheduled grain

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
            ``terrain_index`` is not integer, a speed is not finite (or above 1e4 m/s), a force
            is not finite, a terrain index is out of range, or the bank lacks a terrain that a
            grain starts on. The player's state is unchanged when it raises.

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
        if n and terrain.dtype.kind not in "iu":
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

        hop = self._hop
        k0 = -(-start // hop)  # first grain starting in [start, start + n)
        g = -(-(start + n) // hop) - k0
        acc = np.zeros(n + self._len, dtype=np.float32)
        if g == 0:
            dist = self._dist + int(quanta.sum())
            params: list[tuple[float, float, float, int]] = []
        else:
            first = k0 * hop - start  # first grain start relative to this call
            local = slice(first, n, hop)
            # Sums of |v| between grain starts (a leading segment when the first grain starts
            # after sample 0): the distance before each grain, exactly.
            bounds = np.arange(first - hop if first else 0, n, hop)
            bounds[0] = 0
            seg = np.add.reduceat(quanta, bounds).tolist()
            params, dist, prev_terrain, prev_rec = self._schedule(
                k0, first, seg, speed[local].tolist(), force[local].tolist(),
                terrain[local].tolist())
        # Nothing is mutated above this line, so a raising call leaves the state as it was.
        acc[:self._len] += self._tail
        if params:
            active = [i for i, p in enumerate(params) if p[2] > 0.0]
            if active:
                grains = self._grains([params[i] for i in active])
                if len(active) < g:
                    full = np.zeros((g, self._len), dtype=np.float32)
                    full[active] = grains
                    grains = full
                # Overlap-add: hop-long segment i of the output gets the first half of grain
                # i and the second half of grain i - 1 -- at most two addends per sample onto
                # a zero-initialised buffer, so the float32 sums agree in every chunking.
                segments = acc[first:first + (g + 1) * hop].reshape(g + 1, hop)
                segments[:g] += grains[:, :hop]
                segments[1:] += grains[:, hop:]
        self._tail = acc[n:].copy()
        self._dist = dist
        if g:
            self._prev_terrain, self._prev_rec = prev_terrain, prev_rec
        self._next = start + n
        return acc[:n]

    def _schedule(self, k0: int, first: int, seg: list[int], speeds: list[float],
                  forces: list[float], terrains: list[int]
                  ) -> tuple[list[tuple[float, float, float, int]], int, int | None, int]:
        """Parameters of the grains that start in this call, without touching the state.

        Parameters
        ----------
        k0 : int
            Absolute index of the first grain.
        first : int
            Its start relative to the call (samples).
        seg : list[int]
            Sums of the speed quanta between consecutive grain starts (a leading segment
            before the first grain when ``first > 0``).
        speeds, forces, terrains : list
            The controls at the grain starts (m/s, N, class index).

        Returns
        -------
        params : list[tuple[float, float, float, int]]
            Per grain ``(fraction of the read position, playback rate, gain, index of the read
            position's sample in the flat table)``; gain 0 for a silent grain.
        dist : int
            The distance sum at the end of the call.
        prev_terrain, prev_rec : int
            Terrain and recording of the last grain (None and 0 before the first grain).
        """
        lead = 1 if first else 0
        dist = self._dist + (seg[0] if lead else 0)
        prev_t, rec = self._prev_terrain, self._prev_rec
        key, min_speed, lo, hi = self._key, self._min_speed, self._min_rate, self._max_rate
        params: list[tuple[float, float, float, int]] = []
        for j, (v, f, t) in enumerate(zip(speeds, forces, terrains)):
            k = k0 + j
            if t != prev_t:  # a new run of one terrain: draw its recording
                if t != OFF_COURSE:
                    if t not in self._terrain_recs:
                        if 0 <= t < len(TERRAIN_NAMES):
                            raise ValueError(self._bank._missing_message(TERRAIN_NAMES[t]))
                        raise ValueError(f"terrain_index must lie in [-1, "
                                         f"{len(TERRAIN_NAMES) - 1}], got {t} at sample "
                                         f"{k * self._hop}")
                    first_rec, count = self._terrain_recs[t]
                    rec = first_rec + int(_uniform(key, k, _STREAM_RECORDING) * count)
                prev_t = t
            if not math.isfinite(f):
                raise ValueError(f"normal_force_n is {f!r} at sample {k * self._hop}; forces "
                                 f"must be finite")
            v = abs(v)
            if t != OFF_COURSE and v >= min_speed and f > 0.0:
                base, length, v_rec, f_rec, offset = self._recs[rec]
                ratio = v / v_rec
                jitter = (2.0 * _uniform(key, k, _STREAM_JITTER) - 1.0) * self._jitter
                pos = (offset + dist * _DIST_QUANTUM / v_rec + jitter) % length
                whole = math.floor(pos)
                rate = min(max(ratio, lo), hi)
                params.append((pos - whole, rate, math.sqrt(f / f_rec * ratio),
                               base + _rate_level(rate) * self._level_size + whole))
            else:
                params.append((0.0, 0.0, 0.0, 0))
            dist += seg[j + lead]
        return params, dist, prev_t, rec

    def _grains(self, params: list[tuple[float, float, float, int]]) -> np.ndarray:
        """Windowed, resampled, scaled grains.

        Parameters
        ----------
        params : list[tuple[float, float, float, int]]
            ``m`` grains as returned by :meth:`_schedule`.

        Returns
        -------
        np.ndarray
            float32, shape ``(m, grain_samples)``.
        """
        p = np.array(params, dtype=np.float64)  # start indices < 2**53 are exact
        y = p[:, 1].astype(np.float32)[:, None] * self._ramp[None, :]
        y += p[:, 0].astype(np.float32)[:, None]  # read offset from the start index, >= 0
        whole = np.floor(y)
        y -= whole  # now the interpolation fraction in [0, 1)
        index = whole.astype(self._index_dtype)
        index += p[:, 3].astype(self._index_dtype)[:, None]
        ends = np.take(self._table, index)  # sample (real) and forward difference (imag)
        y *= ends.imag
        y += ends.real  # linear interpolation a + frac * (b - a)
        y *= self._window[None, :] * p[:, 2].astype(np.float32)[:, None]
        return y


_TABLES: weakref.WeakKeyDictionary[SampleBank, dict[tuple[int, int], tuple[np.ndarray, list, int]]] = \
    weakref.WeakKeyDictionary()


def _bank_table(bank: SampleBank, pad: int, levels: int
                ) -> tuple[np.ndarray, list[tuple[int, list[tuple[int, Recording]]]], int]:
    """The players' read-only table of ``bank``: its recordings one after another, each followed
    by a cyclic copy of its start ``pad`` samples long (the farthest read of one grain), then the
    same for each anti-aliased copy (:func:`_octave_copy`) up to ``levels``; each sample
    interleaved with its forward difference (one complex64 gather fetches both ends of a linear
    interpolation). Returns the table, ``(class index, [(base, recording), ...])`` per terrain,
    and the size of one level. Kept per bank and settings, as long as the bank lives: the
    environment makes a renderer, with a player per wheel, at every reset, and the copies take
    about 90 ms to make for the default bank."""
    cached = _TABLES.setdefault(bank, {})
    if (pad, levels) in cached:
        return cached[(pad, levels)]
    layout: list[tuple[int, list[tuple[int, Recording]]]] = []
    chunks: list[list[np.ndarray]] = [[] for _ in range(levels)]  # per level, per recording
    base = 0
    for t, name in enumerate(TERRAIN_NAMES):
        if name not in bank:
            continue
        recs = []
        for rec in bank.recordings(name):
            for level, copy in enumerate(_octave_copies(rec.audio, levels)):
                chunks[level].append(np.resize(copy, rec.audio.size + pad))  # np.resize repeats cyclically
            recs.append((base, rec))
            base += rec.audio.size + pad
        layout.append((t, recs))
    flat = np.concatenate([c for level in chunks for c in level]).astype(np.float32)
    table = np.empty(flat.size, dtype=np.complex64)
    table.real = flat
    table.imag[:-1] = flat[1:] - flat[:-1]
    table.imag[-1] = 0.0
    table.flags.writeable = False
    cached[(pad, levels)] = (table, layout, base)
    return table, layout, base


def _rate_level(rate: float) -> int:
    """The anti-aliased copy a grain at playback ``rate`` reads: 0 (the recording) up to 1x,
    ``k`` for rates in ``(2**(k-1), 2**k]``."""
    return 0 if rate <= 1.0 else math.ceil(math.log2(rate))


def _octave_copies(audio: np.ndarray, levels: int) -> list[np.ndarray]:
    """``audio`` and its copies low-passed for the rates of levels 1 to ``levels - 1``
    (:func:`_rate_level`): copy ``k`` flat up to ``sample_rate / 2**(k+1)``, which those rates
    raise to Nyquist at most, and a raised-cosine roll-off to zero at 1.1 times that, whose
    little alias lands above 0.45 of the sample rate (19.8 kHz), outside the band a classifier
    reads. Zero-phase and cyclic (a product of spectra over the whole recording), since the
    player loops the recording."""
    copies = [audio]
    if levels > 1:
        n = audio.size
        spectrum = np.fft.rfft(audio.astype(np.float64))
        f = np.fft.rfftfreq(n)  # cycles per sample
        for level in range(1, levels):
            cut = 0.5 / 2 ** level
            roll = np.clip((f - cut) / (0.1 * cut), 0.0, 1.0)
            copies.append(np.fft.irfft(spectrum * (0.5 + 0.5 * np.cos(np.pi * roll)), n).astype(np.float32))
    return copies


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
    0.2-1.2 m/s, force around 34 N, terrain changing every 0.5 s, off the course 5 % of the
    time), in chunks of ``chunk_s`` seconds (0.2 s: one classifier clip). Setup is not timed.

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
