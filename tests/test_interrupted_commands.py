"""Interrupted and failed commands: the train-classifier hint without torch, figures' folder after
a Ctrl-C while drawing, and no_empty_folders_left with '..' and dangling links (helper-89's review)."""

from __future__ import annotations

import os
import sys

import pytest

from terrain_gym import cli
from terrain_gym.fileio import check_writable_folder, no_empty_folders_left


def _interrupted(args):
    raise KeyboardInterrupt


def test_the_train_classifier_interrupt_hint_imports_no_torch(tmp_path, monkeypatch, capsys):
    # A Ctrl-C during the command's `import torch` (its first two seconds) left torch half-imported;
    # the hint imported classifiers.train, so torch again: RuntimeError, SystemError or a segfault.
    # None in sys.modules makes that import fail at once, as the half-imported torch did.
    monkeypatch.setattr(cli, "_cmd_train_classifier", _interrupted)
    monkeypatch.setitem(sys.modules, "classifiers.train", None)
    argv = ["train-classifier", "--data", str(tmp_path), "--out", str(tmp_path / "m.pt")]
    assert cli.main(argv) == 130
    assert "nothing to resume: rerun the same command without --resume" in capsys.readouterr().err
    (tmp_path / "m.last.pt").write_bytes(b"")
    assert cli.main(argv) == 130
    assert "with --resume to continue from the last finished epoch" in capsys.readouterr().err


@pytest.mark.parametrize("out", [".", "/"])
def test_the_train_classifier_interrupt_hint_of_an_out_without_a_name(tmp_path, monkeypatch, capsys, out):
    # Path(".").with_name(...) raised ValueError in the KeyboardInterrupt handler: a traceback.
    monkeypatch.setattr(cli, "_cmd_train_classifier", _interrupted)
    assert cli.main(["train-classifier", "--data", str(tmp_path), "--out", out]) == 130
    assert "terrain-gym: interrupted" in capsys.readouterr().err


def test_figures_interrupted_while_drawing_leaves_no_empty_out_folder(tmp_path, monkeypatch):
    import terrain_gym.plots

    monkeypatch.setattr(terrain_gym.plots, "spectrogram_figure", lambda *a, **k: _interrupted(None))
    out = tmp_path / "a" / "figs"
    assert cli.main(["figures", "spectrograms", "--seconds", "0.2", "--out", str(out), "--quiet"]) == 130
    assert not (tmp_path / "a").exists()


def test_no_empty_folders_left_keeps_a_folder_named_through_dot_dot(tmp_path, monkeypatch):
    # "new/../keep/sub": "new/../keep" does not exist until mkdir makes "new", so it was taken
    # for a folder this run made, and the user's empty "keep" was removed with "sub".
    monkeypatch.chdir(tmp_path)
    (tmp_path / "keep").mkdir()
    with pytest.raises(KeyboardInterrupt), no_empty_folders_left("new/../keep/sub"):
        check_writable_folder("new/../keep/sub", "--out")
        raise KeyboardInterrupt
    assert sorted(os.listdir(tmp_path)) == ["keep"]  # "new" and "sub", made, are gone; "keep" stays


@pytest.mark.skipif(os.name == "nt", reason="symlinks need privileges on Windows")
def test_no_empty_folders_left_never_counts_a_dangling_link_as_made(tmp_path, monkeypatch):
    # Path.exists() is False for a link whose target is missing; on Windows rmdir removes a
    # directory link itself, so the user's link went with a failed run's folders.
    from terrain_gym import fileio

    link = tmp_path / "link"
    link.symlink_to(tmp_path / "gone", target_is_directory=True)
    removed: list = []
    real = fileio._remove_empty
    monkeypatch.setattr(fileio, "_remove_empty", lambda folders: removed.extend(folders) or real(folders))
    with pytest.raises(KeyboardInterrupt), no_empty_folders_left(link / "out"):
        raise KeyboardInterrupt
    assert link not in removed and link.is_symlink()


@pytest.mark.parametrize("command", ["drive", "record"])
def test_a_first_output_that_fails_leaves_no_empty_out_folder(tmp_path, monkeypatch, command):
    # The outputs were written after the cleanup block: a failing one (not a deferred Ctrl-C) left --out.
    import json

    import terrain_gym.audio.wavio
    import terrain_gym.plots

    def broken(*args, **kwargs):
        raise OSError("the first output failed")

    monkeypatch.setattr(terrain_gym.plots, "trajectory_figure", broken)  # drive's first output
    monkeypatch.setattr(terrain_gym.audio.wavio, "write_wav", broken)  # record's
    course = tmp_path / "c.json"
    course.write_text(json.dumps([["asphalt", 1.5], ["cobble", 1.5]]))
    out = tmp_path / "a" / "out"
    extra = ["--belief-source", "oracle", "--frame-every", "0"] if command == "record" else []
    assert cli.main([command, "--course", str(course), "--out", str(out), "--quiet", *extra]) == 1
    assert not (tmp_path / "a").exists()


def test_an_empty_sound_file_is_named_as_empty(tmp_path):
    from terrain_gym.audio.wavio import read_audio

    (tmp_path / "empty.wav").write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty.wav: the file is empty \(0 bytes\)"):
        read_audio(tmp_path / "empty.wav")  # was "not a readable sound file (... Format not recognised)"
