"""Atomic writes: the result has ordinary permissions, a failure leaves the old file; copies
are hard links where they can be."""

import os
import stat

import pytest

from terrain_gym.fileio import atomic_path, copy_file, write_json


def test_atomic_file_gets_the_umask_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        write_json(tmp_path / "a.json", {"x": 1})
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o644  # not mkstemp's 0600


def test_failed_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "b.json"
    write_json(target, {"x": 1})
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert target.read_text().strip().startswith("{") and '"x": 1' in target.read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.json"]


def test_copy_file_hard_links_and_the_link_outlives_a_rewritten_source(tmp_path):
    source, target = tmp_path / "a.json", tmp_path / "sub" / "b.json"
    write_json(source, {"x": 1})
    assert copy_file(source, target)
    assert target.stat().st_ino == source.stat().st_ino and target.read_text() == source.read_text()
    write_json(source, {"x": 2})  # an atomic write replaces the source and leaves the link alone
    assert '"x": 1' in target.read_text() and '"x": 2' in source.read_text()
    assert sorted(p.name for p in target.parent.iterdir()) == ["b.json"]  # no temporary left


def test_copy_file_copies_when_asked_or_when_links_fail(tmp_path, monkeypatch):
    source = tmp_path / "a.json"
    write_json(source, {"x": 1})
    assert not copy_file(source, tmp_path / "b.json", hard_link=False)

    def no_links(*args):
        raise OSError(18, "Invalid cross-device link")

    monkeypatch.setattr(os, "link", no_links)
    assert not copy_file(source, tmp_path / "c.json")
    for name in ("b.json", "c.json"):
        copy = tmp_path / name
        assert copy.read_bytes() == source.read_bytes() and copy.stat().st_ino != source.stat().st_ino
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.json", "c.json"]


def test_output_paths_are_checked_before_the_work(tmp_path, capsys):
    from terrain_gym.cli import main
    from terrain_gym.fileio import check_writable_file, check_writable_folder, write_json

    folder, afile = tmp_path / "folder", tmp_path / "afile"
    folder.mkdir()
    afile.write_text("x")
    with pytest.raises(OSError, match="--json '.*folder' is a folder; give the path of a file"):
        check_writable_file(folder, "--json")
    with pytest.raises(OSError, match="--figures '.*afile' is a file; give a folder"):
        check_writable_folder(afile, "--figures")
    # Its folder, or one above it, would be a file: named as such (mkdir said only "File exists").
    with pytest.raises(OSError, match=r"--out: cannot write to folder '.*afile' \('.*afile' is a file, not a folder\)"):
        check_writable_file(afile / "x.json", "--out")
    with pytest.raises(OSError, match=r"cannot write to folder '.*afile/sub' \('.*afile' is a file, not a folder\)"):
        check_writable_file(afile / "sub" / "x.json", "--out")
    with pytest.raises(OSError, match=r"cannot write to folder '.*afile': '.*afile' is a file, not a folder"):
        write_json(afile / "x.json", {})
    check_writable_file(tmp_path / "new" / "r.json", "--json")  # a missing folder is made
    check_writable_folder(tmp_path / "figs", "--figures")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "figs", "folder", "new"]
    assert not list((tmp_path / "new").iterdir())  # the probe file is gone
    # The command fails at once, before it evaluates anything (no data is even read).
    assert main(["evaluate-classifier", "--data", str(tmp_path / "nothing"), "--json", str(folder)]) == 1
    assert "is a folder" in capsys.readouterr().err


def test_a_full_disk_while_writing_a_wav_is_an_enospc_oserror(tmp_path, monkeypatch):
    import errno
    from pathlib import Path

    import numpy as np

    from terrain_gym.audio.wavio import write_wav, write_wav_int16

    def full(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_bytes", full)  # libsndfile writing itself said only "System error."
    for write, audio in ((write_wav_int16, np.zeros(100, np.int16)), (write_wav, np.zeros(100, np.float32))):
        with pytest.raises(OSError) as err:
            write(tmp_path / "x.wav", audio)
        assert err.value.errno == errno.ENOSPC
    assert not list(tmp_path.iterdir())  # no partial or temporary file left


def test_ctrl_c_waits_for_files_written_together():
    import os
    import signal
    import threading

    from terrain_gym.fileio import interrupts_deferred

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signals reach the main thread only")
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    written = []
    try:
        with pytest.raises(KeyboardInterrupt):
            with interrupts_deferred():
                os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C between the two files
                written.append("best")
                written.append("last")
        assert written == ["best", "last"]
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        with interrupts_deferred():  # no Ctrl-C: nothing raised
            written.append("again")
    finally:
        signal.signal(signal.SIGINT, before)


def test_a_killed_writers_temporary_file_is_removed_by_the_next_write(tmp_path):
    import subprocess
    import sys

    from terrain_gym.fileio import write_json

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True,
                          check=True)
    dead = int(gone.stdout)  # a process that has exited: what a killed writer is
    stale = tmp_path / f".r.json.{dead}.abc12345.tmp"
    stale.write_text('{"half": ')
    mine = tmp_path / f".r.json.{os.getpid()}.def45678.tmp"  # a live writer's (this process): kept
    mine.write_text("{}")
    other = tmp_path / f".s.json.{dead}.abc12345.tmp"  # another file's: not this write's to judge
    other.write_text("{}")
    longer = tmp_path / f".r.json.5.{dead}.abc12345.tmp"  # the temporary of "r.json.5", whose name begins alike
    longer.write_text("{}")
    # A writer of many files that sweeps its folders itself defers the look (it lists the folder).
    from terrain_gym.fileio import stale_sweeps_deferred

    with stale_sweeps_deferred():
        write_json(tmp_path / "r.json", {"a": 0})
    assert stale.exists()
    write_json(tmp_path / "r.json", {"a": 1})
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["r.json", mine.name, other.name, longer.name])


def test_windows_process_checks_send_no_signal(monkeypatch):
    # On Windows os.kill(pid, 0) is GenerateConsoleCtrlEvent: Ctrl-C to the whole console for a
    # live process, WinError 87 (the folder could never be written again) for a gone one.
    import sys
    import types

    from terrain_gym import fileio

    running, gone, others = 101, 102, 103
    calls = []

    class WindowsError_(OSError):  # OSError takes a winerror only on Windows
        def __init__(self, winerror: int) -> None:
            super().__init__(winerror)
            self.winerror = winerror

    def open_process(access, inherit, pid):
        calls.append(pid)
        if pid == gone:
            raise WindowsError_(87)  # ERROR_INVALID_PARAMETER: no such process
        if pid == others:
            raise WindowsError_(5)  # ERROR_ACCESS_DENIED: another user's
        return pid

    fake = types.SimpleNamespace(OpenProcess=open_process, CloseHandle=lambda handle: None,
                                 WaitForSingleObject=lambda handle, ms: 0x102)
    monkeypatch.setitem(sys.modules, "_winapi", fake)
    monkeypatch.setattr(fileio, "_WINDOWS", True)
    monkeypatch.setattr(fileio.os, "kill", lambda *a: pytest.fail("os.kill called on Windows"))
    assert [fileio.process_alive(p) for p in (running, gone, others)] == [True, False, True]
    fake.WaitForSingleObject = lambda handle, ms: 0  # signalled: it has exited
    assert fileio.process_alive(running) is False and calls == [running, gone, others, running]

    def wait_failed(handle, ms):
        raise WindowsError_(6)  # WAIT_FAILED (ERROR_INVALID_HANDLE): not known to have exited

    fake.WaitForSingleObject = wait_failed
    assert fileio.process_alive(running) is True


def test_the_simulator_starts_where_the_c_library_cannot_be_named(monkeypatch):
    # ctypes.CDLL(None) raises TypeError on Windows: every headless start crashed there.
    import ctypes

    from terrain_gym.simulator import _c_stdout_silenced

    def no_libc(name, *args, **kwargs):
        raise TypeError("argument of type 'NoneType' is not iterable")

    monkeypatch.setattr(ctypes, "CDLL", no_libc)
    with _c_stdout_silenced():
        pass


def test_json_files_are_strict_json_with_nan_and_infinity_as_null(tmp_path):
    # Python wrote NaN as the bare word NaN, which is not JSON: Node's, jq's and serde's parsers
    # refuse the whole file (0.28.0).
    import json
    import math

    import numpy as np

    def no_constants(word):
        raise AssertionError(f"{word} is not JSON")

    data = {"nan": math.nan, "inf": -math.inf, "f32": np.float32("nan"), "array": np.array([1.5, np.nan, np.inf]),
            "nested": [{"t": (2.0, float("nan"))}], "ok": 0.25, "n": np.int64(3), "flag": True, "none": None}
    write_json(tmp_path / "s.json", data)
    back = json.loads((tmp_path / "s.json").read_text(), parse_constant=no_constants)
    assert back == {"nan": None, "inf": None, "f32": None, "array": [1.5, None, None], "nested": [{"t": [2.0, None]}],
                    "ok": 0.25, "n": 3, "flag": True, "none": None}
