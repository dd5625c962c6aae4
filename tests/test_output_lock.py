"""Two runs into one output at once: the second is refused (a lock file), not mixed in."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import pytest

from terrain_gym import fileio
from terrain_gym.fileio import (
    LOCK_NAME,
    OutputInUse,
    lock_holder,
    output_lock,
    pid_namespace,
    process_start,
)

DEAD_PID = 999_999_999  # no such process (as in test_fileio)


def _hold(lock: Path, pid: int, host: str | None = None, **more: object) -> None:
    lock.parent.mkdir(parents=True, exist_ok=True)
    lock.write_text(json.dumps({"pid": pid, "host": host or socket.gethostname(), "started": "then",
                                "command": "terrain-gym generate --out d", **more}))


def _holding_process(lock: Path) -> subprocess.Popen:
    """Another process holding ``lock`` (``output_lock``) until its stdin is closed; returned once it holds it."""
    script = (f"import sys\nfrom terrain_gym.fileio import output_lock\nwith output_lock({str(lock)!r}, 'x'):\n"
              "    print('held', flush=True)\n    sys.stdin.read()\n")
    holder = subprocess.Popen([sys.executable, "-c", script],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert holder.stdout is not None
    if holder.stdout.readline().strip() != "held":
        holder.kill()
        holder.wait()
        pytest.fail(f"the process meant to hold {lock} did not take it")
    return holder


def test_a_held_lock_is_refused_and_a_killed_runs_is_taken_over(tmp_path):
    lock = tmp_path / "d" / LOCK_NAME
    with output_lock(lock, "--out d"):
        assert lock_holder(lock)["pid"] == os.getpid()
        with pytest.raises(OutputInUse, match=rf"--out d is being written by another run \(pid {os.getpid()} on "
                                              rf".*if that process is gone, delete {lock}"), \
                output_lock(lock, "--out d"):
            pass
        assert lock_holder(lock)["pid"] == os.getpid()  # the refused one left it alone
    assert not lock.exists()
    _hold(lock, DEAD_PID)  # SIGKILL, OOM: a lock of this host whose process is gone
    assert lock_holder(lock) is None
    with output_lock(lock, "--out d"):
        assert lock_holder(lock)["pid"] == os.getpid()
    assert sorted(p.name for p in lock.parent.iterdir()) == []  # nothing left, the stale one's aside neither
    _hold(lock, DEAD_PID, host="node-17")  # another machine's: cannot be asked, so held
    with pytest.raises(OutputInUse, match=r"pid 999999999 on node-17, .*if that run \(on another machine\) is gone"), \
            output_lock(lock, "--out d"):
        pass
    # Folders made for the lock go again when they stay empty.
    with pytest.raises(KeyError), output_lock(tmp_path / "new" / "deeper" / LOCK_NAME, "--out new/deeper"):
        raise KeyError
    assert not (tmp_path / "new").exists()


def test_a_lock_held_by_another_process_is_refused(tmp_path):
    lock = tmp_path / LOCK_NAME
    holder = _holding_process(lock)
    try:
        with pytest.raises(OutputInUse, match=rf"pid {holder.pid} on "), output_lock(lock, "x"):
            pass
    finally:
        holder.communicate("", timeout=60)
    assert not lock.exists()
    with output_lock(lock, "x"):  # free again
        pass


def test_a_lock_whose_pid_another_process_took_since_is_taken_over(tmp_path, monkeypatch):
    # After a reboot (or enough runs) a dead run's pid belongs to another process, and its lock
    # was refused as a live run's until deleted by hand. The lock names its process's start too.
    here = process_start(os.getpid())
    if here is None:
        pytest.skip("Linux's /proc")
    assert process_start(os.getpid()) == here  # the same each time it is asked
    assert process_start(DEAD_PID) is None
    lock = tmp_path / LOCK_NAME
    with output_lock(lock, "x"):
        assert lock_holder(lock)["process_start"] == here
    boot, _, ticks = here.rpartition(":")
    _hold(lock, os.getpid(), process_start=f"{boot}:{int(ticks) - 1}",  # this pid, but not this process
          pid_namespace=pid_namespace())
    assert lock_holder(lock) is None
    # Across a reboot, between a host's own processes (its init pid namespace, made ours here): a
    # lock written before this boot is taken over; one of another boot written since this boot
    # began is another machine's of this host name (cloned VMs), and one that says no time, held.
    monkeypatch.setattr(fileio, "_INIT_PID_NAMESPACE", pid_namespace())
    import time

    for written, held in ((time.time() - 10 * 365 * 86400, False), (time.time(), True), (None, True)):
        _hold(lock, os.getpid(), process_start="an-earlier-boot:12345", pid_namespace=pid_namespace(),
              **({} if written is None else {"written_unix": written}))
        assert (lock_holder(lock) is not None) == held, (written, held)
    lock.unlink()
    with output_lock(lock, "x"):
        assert lock_holder(lock)["process_start"] == here
    _hold(lock, os.getpid(), process_start=here)  # the same process: held
    with pytest.raises(OutputInUse, match=rf"pid {os.getpid()} on "), output_lock(lock, "x"):
        pass
    _hold(lock, os.getpid())  # a lock of 0.26.0 or before names no start: its live pid holds it
    with pytest.raises(OutputInUse, match=rf"pid {os.getpid()} on "), output_lock(lock, "x"):
        pass
    _hold(lock, os.getpid(), host="node-17", process_start="an-earlier-boot:12345")  # another host's: held
    with pytest.raises(OutputInUse, match="on node-17"), output_lock(lock, "x"):
        pass


def test_generate_and_render_traces_refuse_an_output_being_written(tmp_path, monkeypatch):
    from terrain_gym.dataset.generator import GenerateParams, generate, render_traces
    from terrain_gym.dataset.shards import DatasetError, read_manifest

    out = tmp_path / "d"
    _hold(out / LOCK_NAME, os.getpid())  # a live process: this one stands in for the other run
    with pytest.raises(OutputInUse, match=rf"--out {out} is being written by another run \(pid {os.getpid()}"):
        generate(out, GenerateParams(hours=0.003, seconds_per_class=1.0))
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]  # nothing written: no parameters.json either
    # A reader is told the run is going on, not to rerun it (a second writer).
    (out / "parameters.json").write_text("{}")
    with pytest.raises(DatasetError, match=rf"is being written by a run now \(pid {os.getpid()}.*wait for it to finish"):
        read_manifest(out)
    # render-traces takes the same lock (its source, verified first, stands in here).
    from terrain_gym.dataset import generator

    params = asdict(GenerateParams(hours=0.003, seconds_per_class=1.0))
    monkeypatch.setattr(generator, "verify_dataset", lambda *a, **k: {"parameters": params, "episodes": [], "files": {}})
    with pytest.raises(OutputInUse, match=rf"--out {out} is being written by another run"):
        render_traces(tmp_path / "src", out, mic="phone")
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME, "parameters.json"]


def test_train_classifier_refuses_an_out_being_trained(tmp_path):
    from classifiers.train import TrainConfig, train

    out = tmp_path / "m.pt"
    _hold(tmp_path / ".m.last.pt.lock", os.getpid())
    with pytest.raises(OutputInUse, match=rf"--out {out} is being written by another run"):
        train(TrainConfig(data=str(tmp_path / "no-data"), out=str(out), epochs=1), progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".m.last.pt.lock"]


def test_train_agent_refuses_an_out_being_trained(tmp_path):
    from agents.train import AgentConfig, train_agent

    out = tmp_path / "agent"
    _hold(out / LOCK_NAME, os.getpid())
    with pytest.raises(OutputInUse, match=rf"--out {out} is being written by another run"):
        train_agent(AgentConfig(out=str(out), timesteps=64, n_envs=1, vec_env="dummy"), progress=False)
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]


def test_a_second_generate_into_a_folder_being_generated_is_refused(tmp_path, capsys):
    import time

    from terrain_gym.cli import main

    root = tmp_path / "d"
    args = ["generate", "--out", str(root), "--hours", "0.02", "--seconds-per-class", "1", "--quiet"]
    # From tmp_path: `python -m` puts the working folder first on sys.path (see test_killed_run_resumes...).
    first = subprocess.Popen([sys.executable, "-m", "terrain_gym.cli", *args], cwd=tmp_path,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while not (root / "parameters.json").exists() and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert first.poll() is None, "the first run ended before the second started"
        assert main(args) == 1  # without the lock it ran too, into the same files
        assert f"is being written by another run (pid {first.pid} on " in capsys.readouterr().err
        assert first.poll() is None and not (root / "manifest.json").exists()
    finally:
        _, err = first.communicate(timeout=600)
    assert first.returncode == 0, err.decode()[-2000:]
    assert not (root / LOCK_NAME).exists()


def test_a_lock_that_cannot_be_written_is_not_left_behind(tmp_path, monkeypatch):
    # A full disk (or Ctrl-C) between making the lock and writing it left an empty lock, which
    # names no run: every later run was refused until the file was deleted by hand.
    import errno

    lock = tmp_path / "d" / LOCK_NAME
    real = os.fdopen

    class Full:
        def __init__(self, fd):
            self.fd = fd

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            os.close(self.fd)

        def write(self, text):
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fdopen", lambda fd, *a, **k: Full(fd))
    with pytest.raises(OSError, match="No space left on device"), output_lock(lock, "--out d"):
        pass
    monkeypatch.setattr(os, "fdopen", real)
    assert not lock.exists() and not lock.parent.exists()
    with output_lock(lock, "--out d"):  # the disk freed: the rerun goes on
        assert lock_holder(lock)["pid"] == os.getpid()


def test_two_runs_taking_over_one_stale_lock_leave_one_holder(tmp_path, monkeypatch):
    # Runs A and B both read the same killed run's lock; A takes it over first, then B goes on
    # to remove what it read. Moving the lock aside and linking it back lost A's lock where the
    # file system has no hard links (exFAT, some network mounts), and B took the lock too.
    from terrain_gym.fileio import _break_stale, _take_lock

    def no_hard_links(src, dst):
        raise OSError(95, "Operation not supported")

    monkeypatch.setattr(os, "link", no_hard_links)
    lock = tmp_path / LOCK_NAME
    _hold(lock, DEAD_PID)
    raw = lock.read_text()
    mine_a, mine_b = (json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "run": r}) for r in "AB")
    _take_lock(lock, mine_a, "--out d")  # A
    _break_stale(lock, raw)  # B, on the text it read before A's takeover
    assert lock.read_text() == mine_a
    with pytest.raises(OutputInUse):
        _take_lock(lock, mine_b, "--out d")
    assert sorted(p.name for p in tmp_path.iterdir()) == [LOCK_NAME]
    # A takeover in progress (its guard file fresh) is waited for; a guard left by a run killed in
    # those microseconds goes after 10 s, and the stale lock is taken over again.
    lock.unlink()
    _hold(lock, DEAD_PID)
    guard = tmp_path / f"{LOCK_NAME}.break"
    guard.write_text("")
    _break_stale(lock, lock.read_text())
    assert lock_holder(lock) is None and lock.exists()
    os.utime(guard, (0, 0))
    with output_lock(lock, "--out d"):
        assert lock_holder(lock)["pid"] == os.getpid()
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_run_ended_by_sigterm_leaves_no_lock(tmp_path):
    # docker stop, Slurm's time limit or scancel, a Kubernetes eviction: SIGTERM runs no finally,
    # and the lock left names a container, pod or node that is gone (another host): the rerun
    # there was refused until the file was deleted by hand.
    import signal

    if os.name == "nt":
        pytest.skip("POSIX signals")
    lock = tmp_path / "d" / LOCK_NAME
    holder = _holding_process(lock)
    try:
        holder.send_signal(signal.SIGTERM)
        assert holder.wait(timeout=60) == -signal.SIGTERM  # still ended by the signal
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait()
    assert not lock.exists()
    # Here, in this process: from Python's default action (a Ray test before this one on the same
    # worker leaves ray.init's handler, which the lock leaves alone: that is checked below).
    before = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        with output_lock(tmp_path / LOCK_NAME, "x"):
            assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL  # the lock's
            child = os.fork()  # a forked worker (a DataLoader's) ended by SIGTERM leaves its parent's lock alone
            if child == 0:
                os.kill(os.getpid(), signal.SIGTERM)
                os._exit(0)
            os.waitpid(child, 0)
            assert lock_holder(tmp_path / LOCK_NAME)["pid"] == os.getpid()
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # put back after the block

        def theirs(signum, frame):  # a program's own handler
            pass

        signal.signal(signal.SIGTERM, theirs)
        with output_lock(tmp_path / LOCK_NAME, "x"):
            assert signal.getsignal(signal.SIGTERM) is theirs  # left alone
        assert signal.getsignal(signal.SIGTERM) is theirs
    finally:
        signal.signal(signal.SIGTERM, before)


def test_a_killed_run_not_yet_reaped_is_taken_over(tmp_path):
    # A run SIGKILLed by a script that has not waited for it yet is a zombie: gone, but os.kill(pid, 0)
    # still finds it, and its lock was refused as a running one's.
    import signal
    import time

    if not Path("/proc/self/stat").exists():
        pytest.skip("Linux's /proc")
    lock = tmp_path / LOCK_NAME
    holder = _holding_process(lock)
    try:
        os.kill(holder.pid, signal.SIGKILL)
        deadline = time.monotonic() + 30
        while b") Z" not in Path(f"/proc/{holder.pid}/stat").read_bytes() and time.monotonic() < deadline:
            time.sleep(0.02)
        with output_lock(lock, "x"):
            assert lock_holder(lock)["pid"] == os.getpid()
    finally:
        holder.kill()
        holder.wait()


def test_a_lock_of_another_pid_namespace_is_held_while_its_pid_lives_here(tmp_path):
    # A container's run (pid 1 in its own pid namespace; with --network host it has this host's
    # name) and a run here: pid 1 here is another process, alive, whose start time differs. Its
    # pid cannot be checked from here, so a live pid of that number holds the lock (as before 0.27.0);
    # the start time decided, and the container's live run's lock was taken over.
    here = process_start(os.getpid())
    if here is None or pid_namespace() is None:
        pytest.skip("Linux's /proc")
    lock = tmp_path / LOCK_NAME
    boot = here.rpartition(":")[0]
    _hold(lock, 1, process_start=f"{boot}:7", pid_namespace="pid:[4026532999]")
    assert lock_holder(lock) is not None
    with pytest.raises(OutputInUse, match="pid 1 on "), output_lock(lock, "x"):
        pass
    _hold(lock, 1, process_start=f"{boot}:7")  # a lock of 0.27.0's first form, naming no namespace: the same
    assert lock_holder(lock) is not None


def test_a_live_run_in_its_own_pid_namespace_keeps_its_lock(tmp_path):
    import shutil

    if process_start(os.getpid()) is None or shutil.which("unshare") is None or subprocess.run(
            ["unshare", "-rpf", "--mount-proc", "true"], capture_output=True, check=False).returncode != 0:
        pytest.skip("needs unshare and unprivileged pid namespaces")
    lock = tmp_path / LOCK_NAME
    script = (f"import sys\nfrom terrain_gym.fileio import output_lock\nwith output_lock({str(lock)!r}, 'x'):\n"
              "    print('held', flush=True)\n    sys.stdin.read()\n")
    holder = subprocess.Popen(["unshare", "-rpf", "--mount-proc", sys.executable, "-c", script],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        assert json.loads(lock.read_text())["pid"] == 1  # pid 1 there, as a container's main process
        with pytest.raises(OutputInUse, match="pid 1 on "), output_lock(lock, "x"):
            pass
    finally:
        holder.communicate("")
    assert not lock.exists()
