"""The on-disk format of generated datasets: shards of fixed-length clips and a manifest.

Layout of a dataset folder::

    manifest.json                   format, parameters, episodes, splits, checksums, counts
    shards/episode_00012.npz        the clips of one episode (uncompressed, see SHARD_FIELDS)
    recordings/episode_00012.wav    the episode's whole recording, 16-bit 44.1 kHz mono
    recordings/episode_00012.labels.npz   its time-aligned label track (LABEL_FIELDS)
    traces/episode_00012.trace.npz  the contact trace it was rendered from
    traces/episode_00012.heights.npz  the profile heights under its wheels (PATH_FIELDS)
    episodes/episode_00012.json     the episode's record (written last: "this episode is done")

Every file is written atomically (temporary file, then rename), so a file that exists is
complete; the manifest's SHA-256 checksums detect later corruption.
"""

from __future__ import annotations

import json
import os
import shlex
import socket
import subprocess
import zipfile
from pathlib import Path, PurePosixPath
from typing import Any, Mapping, Sequence

import numpy as np

from terrain_gym import __version__
from terrain_gym.arguments import check_number
from terrain_gym.audio import SAMPLE_RATE
from terrain_gym.fileio import LOCK_NAME, atomic_path, describe_holder, lock_holder, sha256_of

FORMAT = "terrain-gym-dataset/1"
SPLITS = ("train", "val", "test")

SHARD_FIELDS: Mapping[str, Any] = {
    "audio": np.int16,          # (n_clips, clip_samples): the microphone signal, full scale 32768
    "terrain": np.int16,        # (n_clips,): class under both wheels for most of the clip
    "pure": np.bool_,           # (n_clips,): both wheels on that one class for the whole clip
    "speed_mps": np.float32,    # (n_clips,): mean ground speed of the two wheels
    "force_n": np.float32,      # (n_clips,): mean normal force per wheel
    "noise": np.int16,          # (n_clips,): ambient noise category index, -1 when clean
    "snr_db": np.float32,       # (n_clips,): SNR of the added noise at the capsule (README), +inf when clean
    "location": np.int32,       # (n_clips,): global location (patch) index, see manifest
    "episode": np.int32,        # (n_clips,): episode index
    "split": np.int8,           # (n_clips,): 0 train, 1 val, 2 test (the episode's split)
    "start_s": np.float64,      # (n_clips,): clip start in the episode's recording
}
"""Arrays of a shard and their dtypes (one row per clip)."""

LABEL_FIELDS: Mapping[str, Any] = {
    "time_s": np.float64,        # (n,): frame centre, 10 ms frames
    "terrain": np.int16,         # (n, 2): class under each wheel (left, right); -1 off course
    "speed_mps": np.float32,     # (n, 2): wheel ground speed
    "force_n": np.float32,       # (n, 2): wheel normal force
    "location": np.int32,        # (n, 2): global location index under each wheel; -1 off course
    "noise": np.int16,           # (n,): noise category index, -1 clean
    "snr_db": np.float32,        # (n,): SNR of the added noise at the capsule, +inf clean
}
"""Arrays of an episode's label track (one row per 10 ms frame)."""

PATH_FIELDS: Mapping[str, Any] = {
    "height_m": np.float64,      # (n_points, 2): profile height under each wheel centre at every
                                 # 2.1 kHz control point (terrain_gym.audio.controls.path_heights)
}
"""Arrays of an episode's wheel-path heights: re-rendering reads them instead of the profiles."""


class DatasetError(ValueError):
    """A dataset folder is missing files, corrupt, or of another format."""


def write_npz(path: str | os.PathLike[str], arrays: Mapping[str, np.ndarray], fields: Mapping[str, Any]) -> None:
    """Write ``arrays`` (exactly the keys of ``fields``, cast to their dtypes) atomically."""
    missing, extra = set(fields) - set(arrays), set(arrays) - set(fields)
    if missing or extra:
        raise ValueError(f"{path}: arrays missing {sorted(missing)}, unexpected {sorted(extra)}")
    typed = {k: np.asarray(arrays[k], dtype=fields[k]) for k in fields}
    with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as handle:
        np.savez(handle, **typed)  # type: ignore[arg-type]  # numpy's stub reads a name as allow_pickle= (numpy < 2.2 has none)


def rerun_command(root: str | os.PathLike[str]) -> str | None:
    """The command that resumes or repairs the dataset run in ``root``, from its
    ``parameters.json`` (``None`` without a readable one): ``generate`` with the run's parameters,
    or ``render-traces`` from the dataset it re-rendered. A rerun keeps the intact episodes and
    redoes the rest, so it also restores a missing or corrupt file (the worker count does not
    change the output, so it is left out)."""
    try:
        p = json.loads((Path(root) / "parameters.json").read_text())
        if not isinstance(p, dict):
            return None
        if "rendered_from" in p:  # render-traces keeps the source's other settings
            words = ["render-traces", "--data", p["rendered_from"], "--out", str(root), "--mic", p["mic"],
                     "--noise", p["noise"]]
        else:
            words = ["generate", "--out", str(root), "--hours", str(p["hours"]), "--clip-ms", str(p["clip_ms"]),
                     "--seed", str(p["seed"]), "--mic", p["mic"], "--noise", p["noise"],
                     "--seconds-per-class", str(p["seconds_per_class"])]
        if p.get("snr_db") is not None:
            words += ["--snr", str(p["snr_db"])]
        if p["noise"] == "aware":
            words += ["--snr-std", str(p["snr_std_db"])]
        rendered = "rendered_from" in p  # render-traces takes an unset option from the source: say every one
        for key, flag in (("bank", "--bank"), ("demand", "--demand")):
            if p.get(key) is not None:
                words += [flag, str(p[key])]
            elif rendered and key == "bank":
                words += [flag, "none"]
        if p.get("sources", "all") != "all" or rendered:
            words += ["--sources", p.get("sources", "all")]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if os.name == "nt":  # cmd.exe keeps POSIX single quotes as part of the word
        return "terrain-gym " + cmd_exe_words(words)
    return "terrain-gym " + " ".join(shlex.quote(w) for w in words)


def cmd_exe_words(words: list[str]) -> str:
    """``words`` as one cmd.exe command line: quoted for the C runtime's argument parsing
    (``subprocess.list2cmdline``), and any word holding one of cmd.exe's own operators
    (``& | < > ^ ( )``, legal in Windows folder names: ``D:\\R&D``) inside double quotes too,
    where list2cmdline quotes only words with spaces: unquoted, ``&`` ended the command there."""
    out = []
    for w in words:
        q = subprocess.list2cmdline([w])
        if not q.startswith('"') and any(c in w for c in "&|<>^()"):
            trail = len(q) - len(q.rstrip("\\"))  # backslashes before the closing quote are doubled
            q = '"' + q + "\\" * trail + '"'
        out.append(q)
    return " ".join(out)


def _writer_now(root: str | os.PathLike[str], others_only: bool = True) -> str | None:
    """`` (pid P on HOST, ...)`` when a run (``generate``, ``render-traces``; with ``others_only``,
    another process's) holds the dataset's lock now, ``""`` when its holder is unreadable, else None."""
    holder = lock_holder(Path(root) / LOCK_NAME)
    if holder is None or (others_only and holder.get("pid") == os.getpid()
                          and holder.get("host") == socket.gethostname()):
        return None  # none, or this process's own run (its final verification)
    return f" ({describe_holder(holder)})" if holder else ""


def _being_written(root: str | os.PathLike[str], writer: str, then: str = "") -> str:
    """The advice while a run (``writer``: `` (pid P on HOST, ...)`` or "") writes the dataset at ``root``."""
    return (f"{root} is being written by a run now{writer}; wait for it to finish{' ' + then if then else ''} "
            f"(if that run is gone, delete {Path(root) / LOCK_NAME} and rerun it)")


def _rerun_hint(root: Path, what: str) -> str:
    """``rerun `COMMAND` to <what>`` when the run's command is known, else the generic advice;
    while a run is writing the folder (a resumed one repairing it), to wait for it instead: a
    rerun would be refused by its lock."""
    writer = _writer_now(root)
    if writer is not None:
        return _being_written(root, writer, "and read it again")
    command = rerun_command(root)
    if command is None:
        return f"rerun the command that made the dataset to {what}"
    theirs = _made_by(root)
    if theirs is not None and theirs != __version__:  # another version refuses to resume it
        return f"with terrain-gym {theirs} installed (the version that made it; this is {__version__}), rerun `{command}` to {what}"
    return f"rerun `{command}` to {what}"


def _made_by(root: Path) -> str | None:
    """The terrain-gym version that began the run in ``root`` (``parameters.json``), if known."""
    try:
        version = json.loads((Path(root) / "parameters.json").read_text()).get("generator_version")
    except (OSError, ValueError, AttributeError):
        return None
    return version if isinstance(version, str) else None


def rebuild_hint(root: str | os.PathLike[str]) -> str:
    """``rerun `COMMAND` to rebuild ...``: the advice for a manifest that disagrees with its files."""
    return _rerun_hint(Path(root), "rebuild the manifest from the episode records and restore "
                                   "any damaged file (intact episodes are kept)")


def missing_file(path: Path, root: Path) -> DatasetError:
    """The error for a file of the dataset at ``root`` that its manifest lists but is gone."""
    return DatasetError(f"{path}: listed in the manifest but missing; {_rerun_hint(root, 'restore it')}")


def unreadable_shard(path: Path, root: Path, err: BaseException) -> DatasetError:
    """The error for a shard of the dataset at ``root`` that exists but does not parse (truncated,
    or bytes changed inside an array: the zip's CRC)."""
    return DatasetError(f"{path}: not a readable shard ({err}): the file is damaged; "
                        f"{_rerun_hint(root, 'restore it (intact episodes are kept)')}")


def read_columns(path: Path, names: Sequence[str], root: str | os.PathLike[str] | None = None) -> dict[str, np.ndarray]:
    """Read only ``names`` from a shard (an ``.npz`` reads members lazily: labels without the
    audio); no checksum.

    Raises
    ------
    DatasetError
        Naming the shard, when it is unreadable (with the command that restores it: ``root`` is
        its dataset, by default the folder above its ``shards/``) or lacks one of ``names``.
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
        raise unreadable_shard(path, Path(root) if root is not None else path.parent.parent, err) from None


def checksum_mismatch(path: Path, root: Path, expected: str, actual: str) -> DatasetError:
    """The error for a file of the dataset at ``root`` whose SHA-256 is not its manifest's.

    The episode's record (``episodes/episode_NNNNN.json``, written with the files) tells which
    side changed: a file that still matches its record means the manifest was edited.
    """
    rel = path.relative_to(root).as_posix() if path.is_relative_to(root) else path.name
    record = root / "episodes" / (path.name.split(".", 1)[0] + ".json")
    try:
        recorded = json.loads(record.read_text(encoding="utf-8"))["files"][rel]["sha256"]
    except (OSError, ValueError, KeyError, TypeError):
        recorded = None
    seen = f"(expected {expected[:12]}..., got {actual[:12]}...)"
    if recorded == actual:
        return DatasetError(f"{path}: checksum mismatch {seen}: the file matches its episode record "
                            f"({record.relative_to(root).as_posix()}) but not manifest.json, so the manifest "
                            f"was edited; {rebuild_hint(root)}")
    return DatasetError(f"{path}: checksum mismatch {seen}: the file is corrupt; "
                        f"{_rerun_hint(root, 'restore it (intact episodes are kept)')}")


def read_shard(path: str | os.PathLike[str], expected_sha256: str | None = None) -> dict[str, np.ndarray]:
    """Read one shard; with ``expected_sha256``, refuse a file whose checksum differs.

    Raises
    ------
    DatasetError
        Naming the shard, when it is unreadable, lacks fields, or fails its checksum.
    """
    p = Path(path)
    if not p.is_file():  # was a bare "[Errno 2] No such file or directory" from the checksum's open
        raise missing_file(p, p.parent.parent)
    if expected_sha256 is not None:
        actual = sha256_of(p)
        if actual != expected_sha256:
            raise checksum_mismatch(p, p.parent.parent, expected_sha256, actual)
    try:
        with np.load(p) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:  # BadZipFile: a CRC error, unchecksummed
        raise unreadable_shard(p, p.parent.parent, err) from None
    missing = set(SHARD_FIELDS) - set(arrays)
    if missing:
        raise DatasetError(f"{p}: not a terrain-gym shard, missing {sorted(missing)}")
    return arrays


DEFAULT_MIN_SPEED_MPS = 0.1
"""``--min-speed`` of the classifier commands: slower clips are left out (the acoustic model's
rolling sound has faded in fully at 0.1 m/s; below it they are mostly the motors' hum)."""


def check_min_speed(min_speed_mps: object) -> None:
    """Raise ``ValueError`` unless ``min_speed_mps`` (``--min-speed``) is a speed >= 0."""
    check_number(min_speed_mps, "--min-speed")


def moving_clips(speed_mps: np.ndarray, min_speed_mps: float) -> np.ndarray:
    """Which clips count as rolling: mean ground speed at least ``min_speed_mps``; every clip at
    0 (a stopped robot's mean speed can be a hair below zero)."""
    speed = np.asarray(speed_mps)
    return speed >= min_speed_mps if min_speed_mps > 0 else np.ones(speed.shape, dtype=bool)


def window_clips(ends: np.ndarray, window: int) -> np.ndarray:
    """The clips ``(n, window)`` of the windows ending at clips ``ends``; a window that would start
    before its episode repeats the first clip."""
    return np.clip(np.asarray(ends)[:, None] + np.arange(-window + 1, 1)[None, :], 0, None)


def stack_clips(audio: list[np.ndarray], keys: np.ndarray) -> np.ndarray:
    """The int16 clips ``audio[episode][clip]`` of ``keys`` ``(U, 2)`` as float32 in [-1, 1), ``(U, samples)``."""
    return np.stack([audio[e][c] for e, c in keys]) / np.float32(32768.0)


def read_manifest(root: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check a dataset's ``manifest.json``."""
    folder = Path(root)
    if folder.is_file():
        raise DatasetError(f"{root} is a file: give the dataset's folder (the one holding manifest.json)")
    path = folder / "manifest.json"
    if not path.is_file():
        writer = _writer_now(folder, others_only=False)
        if writer is not None:  # "rerun to finish it" would start a second writer
            raise DatasetError(f"{path} does not exist yet: {_being_written(root, writer)}")
        if (folder / "parameters.json").is_file():  # a run that stopped before writing its manifest
            raise DatasetError(f"{path} does not exist: {root} holds an unfinished dataset run; "
                               + _rerun_hint(folder, "finish it (its finished episodes are kept)"))
        if (folder.parent / "manifest.json").is_file():  # DIR/shards, DIR/recordings: a folder of the dataset
            raise DatasetError(f"{path} does not exist: {root} is a folder inside the dataset {str(folder.parent)!r}; "
                               f"give the dataset's folder, {str(folder.parent)!r}, the one holding manifest.json")
        raise DatasetError(f"{path} does not exist: {root} is not a generated dataset "
                           "(make one with `terrain-gym generate --out DIR`)")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:  # truncated, or another file written over it
        why = f"not valid JSON ({err})" if isinstance(err, json.JSONDecodeError) else f"not a text file ({err.reason})"
        raise DatasetError(f"{path}: {why}; "
                           + _rerun_hint(folder, "rebuild it (the dataset's other files are verified and kept)")) from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        found = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise DatasetError(f"{path}: format {found!r}, expected {FORMAT!r}; "
                           + _rerun_hint(folder, "rebuild it (the dataset's other files are verified and kept)"))
    _check_structure(manifest, path)
    _check_paths(manifest, path)
    _check_splits(manifest, path)
    return manifest


_EPISODE_PATHS = ("shard", "recording", "labels", "trace", "heights")


_MANIFEST_KEYS = {"parameters": dict, "episodes": list, "files": dict}
"""The manifest's entries that every reader needs, and their JSON types (a generated manifest
has more; a hand-made one for the loader needs only these, with the parameters' ``clip_ms``)."""


def _check_structure(manifest: dict[str, Any], path: Path) -> None:
    """Refuse a manifest lacking an entry the commands read (one edited or written by hand), so
    that none of them fails later on a bare ``KeyError``."""
    kinds = {int: "a whole number", list: "a JSON list", dict: "a JSON object"}
    wrong = [(f"{k!r}", kinds[t], k in manifest) for k, t in _MANIFEST_KEYS.items() if not isinstance(manifest.get(k), t)]
    params, episodes = manifest.get("parameters"), manifest.get("episodes")
    if isinstance(params, dict):
        ms = params.get("clip_ms")
        if isinstance(ms, bool) or not (isinstance(ms, int) or (isinstance(ms, float) and ms.is_integer() and ms > 0)):
            wrong.append(("parameters 'clip_ms'", kinds[int], "clip_ms" in params))
    if isinstance(episodes, list):
        for i, episode in enumerate(episodes):
            if not isinstance(episode, dict) or not all(k in episode for k in ("id", "split", "shard")):
                wrong.append((f"episodes[{i}] 'id', 'split' and 'shard'", "entries", False))
                break
    if wrong:
        what, kind, present = wrong[0]
        more = f"; {len(wrong) - 1} more entries are missing or malformed" if len(wrong) > 1 else ""
        raise DatasetError(f"{path}: {'has a malformed' if present else 'lacks'} {what} ({kind}{more}): "
                           "the manifest is damaged or was edited; " + rebuild_hint(path.parent))


def _outside(relative: object) -> bool:
    """Whether a manifest's path would lead out of the dataset folder: not a string, absolute, a
    drive or backslashes (Windows), or a ``..`` part."""
    if not isinstance(relative, str) or not relative or "\\" in relative or ":" in relative:
        return True
    parts = PurePosixPath(relative)
    return parts.is_absolute() or ".." in parts.parts


def _check_paths(manifest: dict[str, Any], path: Path) -> None:
    """Refuse a manifest naming a file outside its folder, or an episode name that is no plain
    file name: ``render-traces`` reads, links and writes by these (a crafted dataset could make
    it overwrite the user's files beside or above its output folder)."""
    bad = [(f"files entry {k!r}", k) for k in manifest["files"] if _outside(k)]
    for i, episode in enumerate(manifest["episodes"]):
        bad += [(f"episodes[{i}] {k!r}", episode[k]) for k in _EPISODE_PATHS if k in episode and _outside(episode[k])]
        name = episode.get("name", "episode")
        if _outside(name) or "/" in name or name == ".":  # a name is a file name, not a path
            bad.append((f"episodes[{i}] 'name'", name))
    if bad:
        what, relative = bad[0]
        raise DatasetError(f"{path}: its {what} names {relative!r}, outside the dataset folder (a manifest names "
                           "its files by paths inside it, such as 'shards/episode_00000.npz'): the manifest was "
                           "edited or was not written by terrain-gym; do not use it, or " + rebuild_hint(path.parent))


def manifest_id(root: str | os.PathLike[str]) -> str:
    """A short id of a dataset: the SHA-256 of its manifest file (first 16 hex digits), as
    checkpoints and evaluation reports record it."""
    return sha256_of(Path(root) / "manifest.json")[:16]


def clip_samples_of(manifest: Mapping[str, Any]) -> int:
    """Samples per clip of a dataset: the manifest's ``clip_samples``, else from its parameters'
    ``clip_ms`` and ``sample_rate`` (a hand-made manifest may give only those)."""
    if "clip_samples" in manifest:
        return int(manifest["clip_samples"])
    params = manifest["parameters"]
    return round(params["clip_ms"] * params.get("sample_rate", SAMPLE_RATE) / 1000.0)


def _check_splits(manifest: dict[str, Any], path: Path) -> None:
    """Refuse a manifest whose ``splits`` table and episodes' ``split`` disagree (an edited one:
    the loader reads the episodes', so an episode moved in one of them only would go unnoticed)."""
    episodes, table = manifest.get("episodes"), manifest.get("splits")
    if not isinstance(episodes, list) or not isinstance(table, dict):
        return
    listed: dict[int, str] = {}
    for s in SPLITS:
        for i in table.get(s, ()):
            if isinstance(i, int) and listed.setdefault(i, s) != s:  # one episode in two splits
                raise DatasetError(f"{path}: the splits table lists episode {i} under {listed[i]!r} and {s!r}: the "
                                   "manifest was edited; " + rebuild_hint(path.parent))
    for episode in episodes:
        if not isinstance(episode, dict) or "id" not in episode:
            continue
        ident, split = episode["id"], episode.get("split")
        if listed.get(ident) != split:
            raise DatasetError(
                f"{path}: episode {ident} is in split {split!r} but the splits table lists it under "
                f"{listed.get(ident)!r}: the manifest was edited (an episode's split is fixed when it is "
                "generated, so that no location is in two splits); " + rebuild_hint(path.parent))


def verify_dataset(root: str | os.PathLike[str], folders: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Recompute every checksum listed in the manifest (only of the files in ``folders``, e.g.
    ``("traces",)``, when given); raise naming the first bad file."""
    manifest = read_manifest(root)
    for rel, info in sorted(manifest["files"].items()):
        if folders is not None and rel.split("/", 1)[0] not in folders:
            continue
        path = Path(root) / rel
        if not path.is_file():
            raise missing_file(path, Path(root))
        actual = sha256_of(path)
        if actual != info["sha256"]:
            raise checksum_mismatch(path, Path(root), info["sha256"], actual)
    return manifest


def shard_paths(root: str | os.PathLike[str], split: str | None = None) -> list[tuple[Path, str]]:
    """``(path, sha256)`` of the shards of ``split`` (all when None), in episode order."""
    manifest = read_manifest(root)
    if split is not None and split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose one of: {', '.join(SPLITS)}")
    out = []
    for episode in manifest["episodes"]:
        if split is None or episode["split"] == split:
            rel = episode["shard"]
            out.append((Path(root) / rel, manifest["files"][rel]["sha256"]))
    return out
