"""Atomic file writing: write to a temporary file in the target folder, then rename."""

from __future__ import annotations

import contextlib
import glob
import hashlib
import json
import math
import os
import re
import shutil
import signal
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    On any exception the temporary file is removed and ``path`` is left as it was.

    Raises
    ------
    OSError
        With a message naming the folder when it cannot be created or written.
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        # The temporary name adds about 30 characters: a target name near the file system's
        # 255-byte limit gets a shortened (still recognisable) prefix. It carries the writer's
        # process id, so that a later write of the same file removes what a killed one left.
        stem = target.name[:120]
        if not getattr(_sweeps, "deferred", False):
            remove_stale_temporaries(folder, stem)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{stem}.{os.getpid()}.", suffix=suffix + ".tmp")
    except OSError as err:
        raise OSError(f"cannot write to folder {str(folder)!r}: {_why(folder, err)}") from err
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        if tmp_path.exists():  # mkstemp makes 0600 files; give the result the permissions open() would
            os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, target)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


_sweeps = threading.local()


@contextlib.contextmanager
def stale_sweeps_deferred() -> Iterator[None]:
    """Inside the block, :func:`atomic_path` does not look for a killed writer's temporaries of
    the file it writes. That look lists the whole folder, about 1 us an entry (10 ms a write
    beside 10,000 files), so a writer of many files into one folder sweeps the folders with
    :func:`remove_stale_temporaries` itself, once at its start and once at its end (the dataset
    generator's episodes)."""
    before = getattr(_sweeps, "deferred", False)
    _sweeps.deferred = True
    try:
        yield
    finally:
        _sweeps.deferred = before


@contextlib.contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) back until the block ends, then raise ``KeyboardInterrupt``: files
    that must be written together (a best model and its resume state) are all written. Outside
    the main thread, or where SIGINT is not Python's, the block runs as it is."""
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return
    caught: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if caught:
        raise KeyboardInterrupt


@contextlib.contextmanager
def no_empty_folders_left(*folders: str | os.PathLike[str]) -> Iterator[None]:
    """On an exception (Ctrl-C too) inside, remove those of ``folders`` that did not exist on
    entry and are still empty, and the folders above them that did not exist either, the last
    first (give a parent before its children): a command that fails or is interrupted leaves no
    empty output folder behind."""
    made: list[Path] = []  # the top first
    for folder in map(Path, folders):
        made += [p for p in _missing_folders(folder) if p not in made]
    try:
        yield
    except BaseException:
        _remove_empty(made[::-1])
        raise


def _missing_folders(folder: Path) -> list[Path]:
    """``folder`` and the folders above it that are not there (``mkdir(parents=True)`` would make
    them), the top first; one that may be there (:func:`_existed`) is left out."""
    return [p for p in reversed((folder, *folder.parents)) if not _existed(p)]


def _existed(path: Path) -> bool:
    """Whether ``path`` is there, or may be: a link whose target is missing is (rmdir removes a
    Windows directory link itself), and so is a path whose '..' names a folder that is there
    ("new/../runs" is "runs" once mkdir has made "new"): when in doubt a folder is left, not removed."""
    return os.path.lexists(path) or os.path.lexists(os.path.abspath(path))


def remove_stale_temporaries(folder: str | os.PathLike[str], stem: str | None = None) -> int:
    """Delete the temporary files in ``folder`` whose writer process is gone, those of the file
    ``stem`` or (``None``) of any file: a run killed while writing left them, and a resumed run
    that did not rewrite the file (an episode finished meanwhile) kept them. Returns how many;
    a live process's, this one's included, are kept."""
    # .STEM.PID.XXXXXXXX[.SUFFIX].tmp, XXXXXXXX mkstemp's (or copy_file's) 8 characters: strict, so
    # that the temporary of another file whose name begins with STEM ("r.json.5") never matches.
    name = ".+" if stem is None else re.escape(stem)
    ours = re.compile(rf"\.{name}\.(\d+)\.[a-z0-9_]{{8}}(\.[^.]+)*\.tmp")
    removed = 0
    for path in orphans(folder, ".*.tmp" if stem is None else f".{glob.escape(stem)}.*.tmp", ours):
        path.unlink(missing_ok=True)
        removed += 1
    return removed


def orphans(folder: str | os.PathLike[str], pattern: str, name: re.Pattern[str]) -> Iterator[Path]:
    """The entries of ``folder`` matching the glob ``pattern`` whose name ``name`` matches whole,
    its first group the id of the process that made them, when that process is gone: what a
    killed writer left (its temporary files, a staging folder)."""
    for path in Path(folder).glob(pattern):
        match = name.fullmatch(path.name)
        if match and not process_alive(int(match.group(1))):
            yield path


def process_alive(pid: int) -> bool:
    """Whether a process with id ``pid`` exists (another user's counts)."""
    if _WINDOWS:  # there os.kill(pid, 0) sends Ctrl-C to the console, or fails with WinError 87
        return _windows_process_alive(pid)
    try:
        os.kill(pid, 0)  # signal 0: asks only whether the process exists
    except (ProcessLookupError, OverflowError):  # none with that id (or no such id at all)
        return False
    except PermissionError:  # another user's
        return True
    return not _zombie(pid)


def _proc_stat(pid: int) -> list[bytes] | None:
    """The fields of Linux's ``/proc/PID/stat`` after the command name (which may hold ")"), the
    state first; None without /proc (macOS, Windows) or when the process is gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as handle:
            fields = handle.read().rsplit(b")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return fields or None


def _zombie(pid: int) -> bool:
    """Whether ``pid`` has ended and waits only to be reaped by its parent (Linux's /proc; a killed
    run whose parent has not waited for it yet writes nothing more, and its lock was refused)."""
    fields = _proc_stat(pid)
    return fields is not None and fields[0] in (b"Z", b"X")


def process_start(pid: int) -> str | None:
    """Which process ``pid`` is, where the system tells: this boot's id and the process's start
    time in clock ticks since boot (Linux's /proc; None elsewhere). A pid is reused by another
    process once its own has ended, after a reboot above all; the pair is not."""
    fields = _proc_stat(pid)
    try:
        boot = Path("/proc/sys/kernel/random/boot_id").read_text(encoding="ascii").strip()
        ticks = int(fields[19]) if fields is not None else None  # stat's 22nd field; the state is the 3rd
    except (OSError, IndexError, ValueError):
        return None
    return f"{boot}:{ticks}" if ticks is not None and boot else None


_INIT_PID_NAMESPACE = "pid:[4026531836]"  # the kernel's own (PROC_PID_INIT_INO): a host's, not a container's


def pid_namespace() -> str | None:
    """This process's pid namespace (``pid:[INODE]``, Linux's /proc; None elsewhere). A pid names a
    process only within its namespace: a container's main process is pid 1 there, while pid 1
    here is another process (a host's init), alive, whose start time is not the container's."""
    try:
        return os.readlink("/proc/self/ns/pid")
    except (OSError, AttributeError):
        return None


def _booted_at() -> float | None:
    """When this machine booted (Unix time, from Linux's /proc/uptime; None elsewhere)."""
    try:
        return time.time() - float(Path("/proc/uptime").read_text(encoding="ascii").split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _pid_taken_since(pid: int, theirs: str, their_namespace: object, written: object) -> bool:
    """Whether the live process ``pid`` of this host is not the one that wrote a lock naming
    ``theirs`` (its :func:`process_start`) in the pid namespace ``their_namespace`` at Unix time
    ``written``. Only where the pid means the same here: within this process's pid namespace,
    or, across a reboot, between two of a host's own processes, for a lock written before this
    boot (one of another boot written since was written by another machine of this host name).
    Else (another namespace's lock, one naming none) unknown, and the live pid holds it."""
    now = process_start(pid)
    ours = pid_namespace()
    if now is None or now == theirs or ours is None or their_namespace != ours:
        return False
    if now.rpartition(":")[0] == theirs.rpartition(":")[0]:  # this boot: another process has the pid now
        return True
    booted = _booted_at()
    return (ours == _INIT_PID_NAMESPACE and booted is not None and isinstance(written, (int, float))
            and written < booted - 60)  # a minute's margin for clocks set at boot


_WINDOWS = os.name == "nt"


def _windows_process_alive(pid: int) -> bool:
    import _winapi  # CPython's own module on Windows

    api: Any = _winapi  # typeshed declares its functions on win32 only; the tests run this with a stand-in anywhere
    try:
        handle = api.OpenProcess(0x00100000, False, pid)  # SYNCHRONIZE: enough to wait on it
    except OSError as err:
        return getattr(err, "winerror", None) == 5  # access denied: it exists (another user's); else none
    try:
        return api.WaitForSingleObject(handle, 0) == 0x102  # WAIT_TIMEOUT: still running
    except OSError:  # WAIT_FAILED: unknown, so taken as running (its files are left alone)
        return True
    finally:
        api.CloseHandle(handle)


LOCK_NAME = ".terrain-gym.lock"
"""The lock file inside an output folder while a run writes it (generate, render-traces, train-agent)."""


class OutputInUse(RuntimeError):
    """Another run holds the lock of the output that this run would write."""


def lock_holder(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """Who holds the lock file ``path``: its ``pid``, ``host``, ``started`` and ``command``, or
    None where there is no lock, or its process, of this host, is gone (a killed run's; also where
    its pid is another process's now, which :func:`process_start` tells on Linux). A lock
    of another host counts as held (its process cannot be asked); one without a readable holder
    as held by ``{}`` (just being written, or damaged)."""
    try:
        raw = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError:
        return {}
    return _live_holder(raw)


def _live_holder(raw: str) -> dict[str, Any] | None:
    try:
        holder = json.loads(raw)
        pid = int(holder["pid"])
    except (ValueError, TypeError, KeyError):
        return {}
    if holder.get("host") == socket.gethostname():
        if not process_alive(pid):
            return None
        theirs = holder.get("process_start")  # locks before 0.27.0 name none: their pid alone decides
        if isinstance(theirs, str) and _pid_taken_since(pid, theirs, holder.get("pid_namespace"),
                                                        holder.get("written_unix")):
            return None  # the pid is another process's now: the run that took the lock is gone
    return holder


def describe_holder(holder: dict[str, Any]) -> str:
    """The run a lock names (:func:`lock_holder`'s dict), for a message: "pid P on HOST, started T"."""
    return f"pid {holder['pid']} on {holder.get('host', '?')}, started {holder.get('started', '?')}"


def _held_message(lock: Path, what: str, holder: dict[str, Any]) -> str:
    if not holder:
        return (f"{what} is in use: its lock file {lock} names no run (one is starting, or it is damaged); wait a "
                f"moment and rerun, or, if no run writes there, delete {lock}")
    theirs = describe_holder(holder) + (f": `{holder['command']}`" if holder.get("command") else "")
    here = holder.get("host") == socket.gethostname()
    return (f"{what} is being written by another run ({theirs}); two runs into one output mix their files. Wait "
            f"for it to end, or give another output; if that {'process' if here else 'run (on another machine)'} "
            f"is gone, delete {lock} and rerun")


@contextlib.contextmanager
def output_lock(path: str | os.PathLike[str], what: str) -> Iterator[None]:
    """Hold the lock file ``path`` while the block runs, so that no second run writes the same
    output at once (``what`` names the output in the message: "--out runs/d").

    The file is made with O_CREAT | O_EXCL and names this process (pid, host, start, command,
    and :func:`process_start`); it is removed when the block ends, on an exception or Ctrl-C too.
    A lock that a killed run of this host left (its process gone, or its pid now another
    process's) is taken over; one of a live process, or of another
    host, raises :class:`OutputInUse` naming that run and the file to delete if it is gone.
    Folders made for the lock are removed at the end if empty (a refused run leaves none).
    """
    lock = Path(path)
    made = _missing_folders(lock.parent)[::-1]  # the deepest first, as _remove_empty takes them
    mine = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%d %H:%M:%S"),
                       "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv and sys.argv[0] else "",
                       "process_start": process_start(os.getpid()), "pid_namespace": pid_namespace(),
                       "written_unix": round(time.time(), 3)})
    try:
        try:
            lock.parent.mkdir(parents=True, exist_ok=True)
            _take_lock(lock, mine, what)
        except OSError as err:  # a file where the folder goes, no permission
            raise OSError(f"{what}: cannot write to folder {str(lock.parent)!r} ({_why(lock.parent, err)})") from None
    except BaseException:
        _remove_empty(made)
        raise
    owner = os.getpid()
    restore = _released_on_sigterm(lock, mine, owner)
    try:
        yield
    finally:
        restore()
        _release(lock, mine, owner)
        _remove_empty(made)


def _release(lock: Path, mine: str, owner: int) -> None:
    if os.getpid() != owner:  # a forked child (a DataLoader worker) leaves its parent's lock alone
        return
    with contextlib.suppress(OSError):
        if lock.read_text(encoding="utf-8") == mine:  # only ours: a lock deleted by hand and retaken stays
            lock.unlink()


def _released_on_sigterm(lock: Path, mine: str, owner: int) -> Any:
    """While the lock is held, SIGTERM (``docker stop``, Slurm's time limit or ``scancel``, a
    Kubernetes eviction) removes it before the process ends as that signal ends it: no ``finally``
    runs then, and a lock left by a container, pod or node that is gone names another host, so
    the rerun was refused until the file was deleted by hand. Only where SIGTERM has Python's
    default action (a program's own handler is left alone), in the main thread; returns the
    function that puts the previous handler back."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "SIGTERM"):
        return lambda: None
    previous = signal.getsignal(signal.SIGTERM)
    if previous is not signal.SIG_DFL and not getattr(previous, "releases_output_lock", False):
        return lambda: None

    def on_sigterm(signum: int, frame: Any) -> None:
        _release(lock, mine, owner)
        if callable(previous):  # an enclosing lock's: it releases its own, then ends the process
            previous(signum, frame)
            return
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)  # ended by the signal, as without the handler (status -15 / 143)

    on_sigterm.releases_output_lock = True  # type: ignore[attr-defined]
    signal.signal(signal.SIGTERM, on_sigterm)

    def restore() -> None:
        if signal.getsignal(signal.SIGTERM) is on_sigterm:
            signal.signal(signal.SIGTERM, previous)

    return restore


def _take_lock(lock: Path, mine: str, what: str) -> None:
    for attempt in range(20):
        try:
            fd = os.open(lock, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            try:
                raw = lock.read_text(encoding="utf-8")
            except FileNotFoundError:  # its run just ended
                continue
            holder = _live_holder(raw)
            if holder == {} and attempt < 19:  # made, not yet written: look again
                time.sleep(0.05)
                continue
            if holder is not None:
                raise OutputInUse(_held_message(lock, what, holder)) from None
            _break_stale(lock, raw)  # a killed run's, of this host: take it over
            continue
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as handle:
                handle.write(mine)
        except BaseException:  # a full disk, Ctrl-C: left empty, it would name no run and block every later one
            with contextlib.suppress(OSError):
                lock.unlink()
            raise
        return
    raise OutputInUse(_held_message(lock, what, lock_holder(lock) or {}))


def _break_stale(lock: Path, raw: str) -> None:
    """Remove the stale lock whose text is ``raw``, holding ``LOCK.break`` (made with O_EXCL) while
    it reads the lock again and deletes it: of two runs taking over the same stale lock one
    deletes it, and neither deletes a lock that a run made meanwhile. (Moving the lock aside and
    linking it back lost a new run's lock where the file system has no hard links, or where a
    third run made one in between, and both runs went on.)"""
    breaker = lock.with_name(f"{lock.name}.break")
    try:
        fd = os.open(breaker, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:  # another run is taking it over: look again
        with contextlib.suppress(OSError):
            if time.time() - breaker.stat().st_mtime > 10:  # its run killed within the microseconds it holds it
                breaker.unlink()
        time.sleep(0.05)
        return
    os.close(fd)
    try:
        try:
            if lock.read_text(encoding="utf-8") != raw:  # taken over already: a live run's now
                return
        except FileNotFoundError:
            return
        with contextlib.suppress(OSError):  # gone already; on Windows, open in a reader: look again
            lock.unlink()
    finally:
        breaker.unlink(missing_ok=True)


def _remove_empty(folders: list[Path]) -> None:
    for folder in folders:  # the deepest first
        with contextlib.suppress(OSError):
            folder.rmdir()  # only if still empty


def write_bytes(path: str | os.PathLike[str], data: bytes | memoryview, suffix: str = "") -> None:
    """Write ``data`` atomically. Callers encode in memory first (WAV, torch): Python's write
    then reports a full disk as ``OSError`` ENOSPC, where the encoders' own file writers do not."""
    with atomic_path(path, suffix=suffix) as tmp:
        tmp.write_bytes(data)


def check_writable_file(path: str | os.PathLike[str], option: str) -> None:
    """Raise ``OSError`` naming ``option`` now if ``path`` could not be written later: a folder
    in its place, or a folder for it that cannot be created or written. Commands call it before
    their work, so that a long evaluation is not lost to a bad output path."""
    target = Path(path)
    if len(os.fsencode(target.name)) > 255:  # what most file systems allow for one name
        raise OSError(f"{option}: the file name {target.name[:40]!r}... is {len(os.fsencode(target.name))} bytes long; "
                      "most file systems take at most 255, choose a shorter name")
    if target.is_dir():
        raise OSError(f"{option} {str(target)!r} is a folder; give the path of a file (inside it, if you like)")
    _check_folder(target.parent if str(target.parent) else Path("."), option)


def check_writable_folder(path: str | os.PathLike[str], option: str, what: str = "folder") -> None:
    """Like :func:`check_writable_file` for an output folder (created if missing); ``what``
    names it in the message."""
    target = Path(path)
    if target.exists() and not target.is_dir():
        raise OSError(f"{option} {str(target)!r} is a file; give a folder")
    _check_folder(target, option, what)


def _check_folder(folder: Path, option: str, what: str = "folder") -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".write-test.")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise OSError(f"{option}: cannot write to {what} {str(folder)!r} ({_why(folder, err)}); "
                      f"choose a writable {option}") from None


def _why(folder: Path, err: OSError) -> str:
    """What stopped ``folder`` from being made or written: a file where a folder must be, named
    (mkdir says only "File exists" or "Not a directory"), else the system's reason."""
    for above in (folder, *folder.parents):
        if above.exists() or above.is_symlink():
            if not above.is_dir():
                return f"{str(above)!r} is a file, not a folder"
            break
    return err.strerror or str(err)


def _umask() -> int:
    mask = os.umask(0o022)  # reading the umask means setting it; put it straight back
    os.umask(mask)
    return mask


def write_json(path: str | os.PathLike[str], data: Any) -> None:
    """Write ``data`` as indented JSON, atomically.

    A NaN or infinite number is written as ``null``, as JavaScript's ``JSON.stringify`` does:
    Python's ``NaN`` is not JSON, and strict parsers (Node's, jq's, serde's) refuse the file.
    """
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(strict_json(data), indent=2, sort_keys=True, allow_nan=False,
                                  default=_json_default) + "\n")


def strict_json(value: Any) -> Any:
    """``value`` with every non-finite float (numpy's too, inside arrays as well) as None."""
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return strict_json(value.tolist())
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def _json_default(value: Any) -> Any:
    """numpy numbers and arrays as their Python values (json knows neither); else refuse by type."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"cannot write a {type(value).__name__} as JSON ({value!r:.80}); convert it to numbers, "
                    "strings, lists or dicts")


def copy_file(source: str | os.PathLike[str], target: str | os.PathLike[str], hard_link: bool = True) -> bool:
    """Put ``source``'s bytes at ``target`` atomically; returns whether it hard-linked them.

    With ``hard_link``, a hard link where the file system allows one: no bytes copied, no space
    taken, and safe as long as neither file is changed in place (every file here is written
    through :func:`atomic_path`, which replaces a file and never changes one). Else a copy.
    """
    target = Path(target)
    if hard_link:
        tmp = target.with_name(f".{target.name}.{os.getpid()}.{os.urandom(4).hex()}.link.tmp")
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            os.link(source, tmp)
        except OSError:  # another file system, or one without hard links: copy
            pass
        else:
            try:
                os.replace(tmp, target)
            finally:
                # Gone after a rename; still there when target already was a link of source,
                # for which POSIX's rename does nothing (a resumed run re-links its traces).
                tmp.unlink(missing_ok=True)
            return True
    with atomic_path(target, suffix=".copy") as copy:
        shutil.copyfile(source, copy)
    return False


def sha256_of(path: str | os.PathLike[str]) -> str:
    """The SHA-256 of a file's bytes, as hex (read in 1 MiB blocks)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
