"""Reading any WAV into 44.1 kHz mono float32, and writing 16-bit WAV files atomically."""

from __future__ import annotations

import io
import math
import os
from fractions import Fraction
from pathlib import Path

import numpy as np
import soundfile as sf
from scipy.signal import resample_poly

from terrain_gym.audio import SAMPLE_RATE
from terrain_gym.fileio import write_bytes

SILENCE_RMS = 1e-6
"""A file whose RMS is below this (about -120 dBFS) is refused as silent."""

OTHER_AUDIO_SUFFIXES = (".flac", ".ogg", ".oga", ".opus", ".mp3", ".m4a", ".aif", ".aiff", ".w64", ".rf64")
"""Sound files that a folder of recordings may hold but that is not read (a DEMAND folder's and a
sample bank's recordings are WAVs, read as such): each is named in a warning rather than passed over."""


def resample(x: np.ndarray, from_rate: int, to_rate: int = SAMPLE_RATE) -> np.ndarray:
    """Polyphase resampling of ``x`` (shape ``(n,)``) from ``from_rate`` to ``to_rate`` Hz."""
    if from_rate == to_rate:
        return x
    ratio = Fraction(int(to_rate), int(from_rate)).limit_denominator(10_000)
    return resample_poly(x, ratio.numerator, ratio.denominator).astype(np.float32)


CANCELLING_CHANNELS = 0.01
"""A multichannel file whose mono mix is 40 dB below its loudest channel is refused: its
channels cancel (antiphase), so averaging leaves only residue. Real stereo recordings mix
within a few dB of their channels."""


def check_max_seconds(max_seconds: object) -> None:
    """Refuse a ``max_seconds`` that is not a positive number of seconds or ``None``."""
    if max_seconds is not None and not (isinstance(max_seconds, (int, float)) and not isinstance(max_seconds, bool)
                                        and math.isfinite(max_seconds) and max_seconds > 0):
        raise ValueError(f"max_seconds must be a positive number of seconds (or None: whole recordings), got {max_seconds!r}")


MIN_READ_RATE = 8_000
"""The lowest sample rate :func:`read_audio` takes (telephone audio's), unless it is asked for
that rate or lower: a WAV header declaring 1 Hz made a 4 KB file 44,100 times its size when
resampled to 44.1 kHz."""


def check_read_rate(rate: int, sample_rate: int, what: str) -> None:
    """Refuse audio recorded at ``rate`` Hz below :data:`MIN_READ_RATE` (or below ``sample_rate``,
    the rate it is read at, where that is lower: audio read at its own rate is not resampled);
    ``what`` names it in the message (a file's path, "the array")."""
    floor = min(MIN_READ_RATE, sample_rate)
    if rate < floor:
        raise ValueError(f"{what}: recorded at {rate} Hz, below the {floor:,} Hz "
                         "that this package reads (it would hold nothing of a wheel's sound above half that); "
                         "record or export it at 44.1 kHz")


def read_audio(path: str | os.PathLike[str], sample_rate: int = SAMPLE_RATE,
               allow_silent: bool = False, max_seconds: float | None = None) -> np.ndarray:
    """Read a sound file of any rate, bit depth and channel count as mono float32 at ``sample_rate``.

    Channels are averaged; the result has shape ``(n,)``, with values in [-1, 1] for integer
    formats (floating-point files are returned as stored, which may exceed 1). With
    ``max_seconds`` only the first that many seconds are resampled and returned; the checks
    below still see the whole file.

    Raises
    ------
    ValueError
        Naming the file, when it does not exist, cannot be decoded, is recorded below :data:`MIN_READ_RATE`,
        holds no samples, is silent (RMS below
        :data:`SILENCE_RMS`) and ``allow_silent`` is false, or its channels cancel when averaged
        (:data:`CANCELLING_CHANNELS`).
    """
    check_sample_rate(sample_rate)
    check_max_seconds(max_seconds)
    p = Path(path)
    if not p.exists():  # libsndfile says "System error", and "re-export it as WAV" misled
        raise ValueError(f"{p}: no such file; check the path")
    if p.is_file() and p.stat().st_size == 0:  # libsndfile: "Format not recognised"
        raise ValueError(f"{p}: the file is empty (0 bytes): a copy or an export that failed; copy or export it again")
    _check_not_truncated(p)
    try:
        check_read_rate(sf.info(str(p)).samplerate, sample_rate, str(p))  # before reading: resampled, a few KB became gigabytes
        data, rate = sf.read(str(p), dtype="float32", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, TypeError) as err:
        raise ValueError(f"{p}: not a readable sound file ({err}); re-export it as WAV") from None
    if data.size == 0:
        raise ValueError(f"{p}: the file holds no samples")
    mono = data.mean(axis=1, dtype=np.float32)
    if not np.all(np.isfinite(mono)):
        raise ValueError(f"{p}: the file contains NaN or infinite samples")
    mono_rms = float(np.sqrt(np.mean(mono.astype(np.float64) ** 2)))
    if data.shape[1] > 1:  # first: channels in exact antiphase mix to silence, and that is what to say
        loudest = float(np.sqrt(np.mean(data.astype(np.float64) ** 2, axis=0)).max())
        if loudest >= SILENCE_RMS and mono_rms < CANCELLING_CHANNELS * loudest:
            raise ValueError(f"{p}: its {data.shape[1]} channels cancel when averaged to mono (the mix is "
                             f"{20 * math.log10(max(mono_rms, 1e-30) / loudest):.0f} dB below its loudest channel: "
                             "one is in antiphase); export one channel, or invert the other")
    if not allow_silent and mono_rms < SILENCE_RMS:
        raise ValueError(f"{p}: the file is silent (RMS below -120 dBFS)")
    if max_seconds is not None:  # resampling is most of the time: a 5 min 48 kHz file reads in 0.1 s, resamples in 1.2
        keep = int(max_seconds * sample_rate)
        margin = int(rate) // 20  # 50 ms past the end: the polyphase filter's reach, so the kept part is unchanged
        return resample(mono[: int(max_seconds * rate) + margin], int(rate), sample_rate)[: max(1, keep)]
    return resample(mono, int(rate), sample_rate)


_W64_RIFF = b"riff\x2e\x91\xcf\x11\xa5\xd6\x28\xdb\x04\xc1\x00\x00"
_W64_DATA = b"data\xf3\xac\xd3\x11\x8c\xd1\x00\xc0\x4f\x8e\xdb\x8a"


def _truncated(path: Path, declared: int, held: int) -> ValueError:
    return ValueError(f"{path}: the file is truncated: its header declares {declared:,} bytes of "
                      f"samples, it holds {held:,} ({held / declared:.0%}); copy it again, or re-export it")


def _check_not_truncated(path: Path) -> None:
    """Refuse a WAV whose data chunk declares more bytes than the file holds: a copy cut short,
    which libsndfile reads without a word as far as it goes. RIFF WAV, RF64 (the 64-bit WAV of
    EBU Tech 3306 that field recorders write; its sizes are in its ``ds64`` chunk) and Sony Wave64
    are checked. A size of 0 or 0xFFFFFFFF (a stream's header, written before its length was
    known) is not checked."""
    try:
        with open(path, "rb") as handle:
            size = os.fstat(handle.fileno()).st_size
            head = handle.read(40)
            if head[:16] == _W64_RIFF:  # Wave64: 16-byte GUIDs, 64-bit sizes counting the 24-byte header
                at = 40
                while at + 24 <= size:
                    handle.seek(at)
                    chunk = handle.read(24)
                    length = int.from_bytes(chunk[16:24], "little")
                    if chunk[:16] == _W64_DATA:
                        declared, held = length - 24, size - at - 24
                        if declared > 0 and declared > held:
                            raise _truncated(path, declared, held)
                        return
                    if length < 24:
                        return  # malformed: libsndfile judges it
                    at += (length + 7) // 8 * 8  # chunks are aligned to 8 bytes
                return
            if len(head) < 12 or head[:4] not in (b"RIFF", b"RF64") or head[8:12] != b"WAVE":
                return  # not a WAV: libsndfile judges it
            ds64_data: int | None = None  # RF64: the data chunk's size, from the ds64 chunk
            at = 12
            while at + 8 <= size:
                handle.seek(at)
                chunk = handle.read(8)
                declared = int.from_bytes(chunk[4:8], "little")
                if chunk[:4] == b"ds64" and head[:4] == b"RF64" and declared >= 16:
                    ds64_data = int.from_bytes(handle.read(16)[8:16], "little")
                if chunk[:4] == b"data":
                    if declared == 0xFFFFFFFF and ds64_data is not None:
                        declared = ds64_data
                    held = size - at - 8
                    if declared not in (0, 0xFFFFFFFF) and declared > held:
                        raise _truncated(path, declared, held)
                    return
                at += 8 + declared + (declared & 1)  # chunks are padded to an even length
    except OSError:
        return  # unreadable: sf.read names it


def write_wav(path: str | os.PathLike[str], audio: np.ndarray, sample_rate: int = SAMPLE_RATE) -> None:
    """Write mono ``audio`` (float, [-1, 1]; clipped beyond) as 16-bit PCM WAV, atomically."""
    check_sample_rate(sample_rate)
    raw = np.asarray(audio)
    if raw.dtype.kind != "f":  # 16-bit samples would clip to a full-scale square wave
        raise ValueError(f"write_wav expects float audio in [-1, 1], got {raw.dtype}; write int16 samples "
                         "with write_wav_int16, or divide them by 32768")
    x = raw.astype(np.float32)
    if x.size == 0:
        raise ValueError("write_wav was given no samples; a WAV needs at least one")
    if x.ndim != 1:
        raise ValueError(f"write_wav expects mono audio of shape (n,), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("audio contains NaN or infinite samples; refusing to write it")
    # quantize_int16, as the dataset generator's files: libsndfile's own conversion floors
    # (32768 x), a half-step offset, and stored 54 % of random samples one step apart from them.
    _write_pcm16(path, quantize_int16(x), sample_rate)


def quantize_int16(audio: np.ndarray) -> np.ndarray:
    """Float audio in [-1, 1] to int16 (``round(x * 32767)``, clipped): what every 16-bit WAV
    this package writes holds (:func:`write_wav` and the dataset generator's recordings)."""
    raw = np.asarray(audio)
    if raw.dtype.kind != "f":
        raise ValueError(f"quantize_int16 expects float audio in [-1, 1], got {raw.dtype} samples")
    x = raw.astype(np.float32, copy=False)
    if not np.isfinite(np.sum(x, dtype=np.float64)):  # one pass; any NaN or inf shows in the sum
        raise ValueError("audio contains NaN or infinite samples")
    y = x * np.float32(32767.0)
    np.rint(y, out=y)
    np.clip(y, -32768, 32767, out=y)
    return y.astype(np.int16)


def write_wav_int16(path: str | os.PathLike[str], samples: np.ndarray, sample_rate: int = SAMPLE_RATE) -> None:
    """Write int16 mono ``samples`` as a 16-bit PCM WAV exactly as given, atomically."""
    x = np.asarray(samples)
    if x.dtype != np.int16 or x.ndim != 1:
        raise ValueError(f"write_wav_int16 expects int16 mono samples of shape (n,), got {x.dtype} {x.shape}")
    check_sample_rate(sample_rate)
    _write_pcm16(path, x, sample_rate)


def _write_pcm16(path: str | os.PathLike[str], x: np.ndarray, sample_rate: int) -> None:
    """The WAV is encoded in memory and written by Python, atomically: a full disk then raises
    ``OSError`` (ENOSPC) as every other write does, not libsndfile's bare "System error."."""
    encoded = io.BytesIO()
    sf.write(encoded, x, int(sample_rate), subtype="PCM_16", format="WAV")
    write_bytes(path, encoded.getbuffer(), suffix=".wav")


def check_sample_rate(sample_rate: object) -> None:
    """Raise ``ValueError`` unless ``sample_rate`` is a whole number of Hz in [1000, 768000]."""
    if isinstance(sample_rate, bool) or not isinstance(sample_rate, (int, np.integer)) or not 1000 <= sample_rate <= 768_000:
        raise ValueError(f"sample_rate must be a whole number of Hz in [1000, 768000], got {sample_rate!r}")
