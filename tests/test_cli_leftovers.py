"""Failed and interrupted `drive`, `record`, `audio` and `figures` runs leave no empty output
folders (nor the parents they made) and no mix of two runs' outputs; `record` refuses a
speed that never reaches the end of the course, as `drive` does."""

from __future__ import annotations

import json
import os
import re
import signal
import threading

import pytest

from terrain_gym.cli import main

COURSE = [["asphalt", 1.5], ["cobble", 1.5]]


def _course(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps(COURSE))
    return path


@pytest.fixture
def sigint_default():
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signals reach the main thread only")
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


def test_figures_with_a_bad_speed_leaves_no_empty_out_folder(tmp_path, capsys):
    out = tmp_path / "figs"
    assert main(["figures", "spectrograms", "--speed", "1.5", "--out", str(out), "--quiet"]) == 2
    assert "outside [0, 1.2]" in capsys.readouterr().err
    assert not out.exists()


def test_audio_with_a_bad_terrain_leaves_no_empty_folder(tmp_path, capsys):
    out = tmp_path / "new" / "clip.wav"
    assert main(["audio", "--terrain", "gravel", "--out", str(out)]) == 2
    assert "unknown terrain 'gravel'" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()


def test_an_interrupted_drive_leaves_no_empty_out_folders(tmp_path, monkeypatch, capsys):
    import terrain_gym.drive

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(terrain_gym.drive, "drive_course", interrupted)
    out = tmp_path / "a" / "b"
    assert main(["drive", "--course", str(_course(tmp_path)), "--out", str(out), "--quiet"]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()  # the parent it made too


def test_an_interrupted_record_leaves_no_parent_folder_it_made(tmp_path, monkeypatch):
    from terrain_gym.envs import rollout

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(rollout, "run_episode", interrupted)
    out = tmp_path / "a" / "rec"
    assert main(["record", "--course", str(_course(tmp_path)), "--belief-source", "oracle",
                 "--out", str(out), "--quiet"]) == 130
    assert not (tmp_path / "a").exists()


@pytest.mark.parametrize("speed", ["0", "0.01"])
def test_record_refuses_a_speed_that_never_arrives(tmp_path, monkeypatch, capsys, speed):
    from terrain_gym.envs import rollout

    monkeypatch.setattr(rollout, "run_episode", None)  # refused before the episode, or this fails
    out = tmp_path / "rec"
    assert main(["record", "--course", str(_course(tmp_path)), "--belief-source", "oracle",
                 "--speed", speed, "--out", str(out), "--quiet"]) == 2
    assert "at least 0.05 m/s" in capsys.readouterr().err
    assert not out.exists()


def test_ctrl_c_while_record_writes_leaves_one_episode(tmp_path, monkeypatch, sigint_default):
    import matplotlib.image

    course = _course(tmp_path)
    out = tmp_path / "rec"
    argv = ["record", "--course", str(course), "--belief-source", "oracle", "--frame-every", "2",
            "--out", str(out), "--quiet"]
    assert main([*argv, "--seed", "0"]) == 0
    real = matplotlib.image.imsave

    def imsave(*args, **kwargs):  # Ctrl-C while the frames are written, after episode.wav
        os.kill(os.getpid(), signal.SIGINT)
        return real(*args, **kwargs)

    monkeypatch.setattr(matplotlib.image, "imsave", imsave)
    assert main([*argv, "--seed", "1"]) == 130
    wav = (out / "episode.wav").stat().st_mtime_ns
    assert json.loads((out / "episode.json").read_text())["seed"] == 1  # not the first run's beside this run's WAV
    assert all(f.stat().st_mtime_ns >= wav for f in (out / "frames").glob("frame_*.png"))


def test_ctrl_c_while_drive_writes_leaves_one_run(tmp_path, monkeypatch, sigint_default):
    import terrain_gym.plots

    course = _course(tmp_path)
    out = tmp_path / "drive"
    argv = ["drive", "--course", str(course), "--out", str(out), "--quiet", "--save-trace"]
    assert main([*argv, "--speed", "0.8"]) == 0
    real = terrain_gym.plots.trajectory_figure

    def figure(*args, **kwargs):  # Ctrl-C while the figure is drawn, before the summary and the trace
        os.kill(os.getpid(), signal.SIGINT)
        return real(*args, **kwargs)

    monkeypatch.setattr(terrain_gym.plots, "trajectory_figure", figure)
    assert main([*argv, "--speed", "0.5"]) == 130
    assert json.loads((out / "drive_summary.json").read_text())["speed_mps"] == 0.5
    import numpy as np

    assert np.load(out / "trace.npz")["commanded_speed_mps"].max() == pytest.approx(0.5)


def test_a_drive_without_save_trace_removes_an_earlier_drives_trace(tmp_path):
    course = _course(tmp_path)
    out = tmp_path / "drive"
    assert main(["drive", "--course", str(course), "--out", str(out), "--quiet", "--save-trace"]) == 0
    assert (out / "trace.npz").is_file()
    assert main(["drive", "--course", str(course), "--out", str(out), "--quiet", "--speed", "0.5"]) == 0
    assert not (out / "trace.npz").exists()  # it was the 0.6 m/s drive's, beside the 0.5 m/s summary


def test_drive_names_the_terrains_its_table_leaves_out(tmp_path, capsys):
    # A patch too short for a steady stretch, or driven while the speed ramped, was left out of
    # the table without a word (0.28.0).
    course = tmp_path / "short.json"
    course.write_text(json.dumps([["asphalt", 1.5], ["wood", 0.6], ["cobble", 1.5]]))
    out = tmp_path / "drive"
    assert main(["drive", "--course", str(course), "--out", str(out), "--quiet", "--speed", "1.2"]) == 0
    printed = capsys.readouterr().out
    assert re.search(r"not in the table: wood: both wheels on it for at most 0\.\d\d s at a time; .*a longer patch", printed)
    assert re.search(r"not in the table: asphalt: the speed was still ramping while on it", printed)
    # Where it stopped along the path (the spawn offset included), not "distance" (0.28.0).
    assert re.search(r"simulated \d+\.\d s, stopped \d+\.\d m along the 3\.6 m path", printed)
    summary = json.loads((out / "drive_summary.json").read_text())
    assert [row["terrain"] for row in summary["terrains"]] == ["cobble"] and sorted(summary["left_out"]) == ["asphalt", "wood"]


def test_left_out_terrains_count_rows_as_the_table_does():
    """A run of exactly the settling rows has no steady row: "too short", not "still ramping" (at
    a constant commanded speed), however the clock's floats sum: 3 rows of 0.1 s came to
    0.30000000000000027 s, over a 0.3 s settle, where steady_mask counts round(0.3 / 0.1) rows."""
    from types import SimpleNamespace

    import numpy as np

    from terrain_gym.drive import left_out_terrains, steady_mask
    from terrain_gym.terrains import TERRAIN_NAMES

    class Trace(SimpleNamespace):
        def __len__(self) -> int:
            return len(self.time_s)

    index = np.zeros((30, 2), dtype=np.int64)
    index[10:13] = 3  # 3 rows with both wheels on terrain 3
    trace = Trace(time_s=np.arange(30) * 0.1, terrain_index=index, commanded_speed_mps=np.full(30, 0.6))
    assert not steady_mask(trace, 3, 0.3).any()
    course = SimpleNamespace(patches=[SimpleNamespace(terrain_index=0), SimpleNamespace(terrain_index=3)])
    why = left_out_terrains(course, trace, [SimpleNamespace(terrain=TERRAIN_NAMES[0])], settle_s=0.3)
    assert list(why) == [TERRAIN_NAMES[3]] and why[TERRAIN_NAMES[3]].startswith("both wheels on it for at most 0.30 s")
