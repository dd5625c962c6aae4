"""Contact traces, drive statistics, the CLI, the benchmark harness and the package data."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from terrain_gym import assets_path
from terrain_gym.cli import main
from terrain_gym.drive import steady_mask, terrain_stats
from terrain_gym.robot import robot_geometry
from terrain_gym.trace import TRACE_LAYOUT, ContactTrace


def test_trace_round_trip_slice_and_concatenate(all_terrains_drive, tmp_path):
    _, trace = all_terrains_drive
    path = tmp_path / "t.npz"
    trace.save(path)
    loaded = ContactTrace.load(path)
    for name, (shape, dtype) in TRACE_LAYOUT.items():
        assert np.array_equal(getattr(loaded, name), getattr(trace, name))
        assert getattr(loaded, name).dtype == dtype and getattr(loaded, name).shape[1:] == shape
    halves = ContactTrace.concatenate([trace[:100], trace[100:]])
    assert np.array_equal(halves.base_position_m, trace.base_position_m)
    assert not list(tmp_path.glob("*.tmp"))  # atomic write leaves no temporary file


def test_load_refuses_a_foreign_file(tmp_path):
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ValueError, match="missing arrays"):
        ContactTrace.load(other)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")  # numpy's own message spoke of pickled data and allow_pickle
    with pytest.raises(ValueError, match=r"junk\.npz: not a contact trace \(not an \.npz archive"):
        ContactTrace.load(junk)
    with pytest.raises(ValueError, match="cannot read a contact trace"):  # a missing file: numpy's error, named
        ContactTrace.load(tmp_path / "nowhere.npz")


def test_trace_fields_are_physically_consistent(all_terrains_drive):
    _, trace = all_terrains_drive
    r = robot_geometry().wheel_radius_m
    assert np.allclose(trace.rolling_speed_mps, trace.wheel_angular_speed_radps * r)
    assert np.allclose(trace.slip_velocity_mps, trace.rolling_speed_mps - trace.ground_speed_mps)
    assert np.all(np.diff(trace.time_s) > 0)
    # The wheels carry most of the 88 N weight (the caster about a quarter of it).
    weight = robot_geometry().total_mass_kg * 9.81
    share = trace.normal_force_n.sum(axis=1).mean() / weight
    assert 0.65 < share < 0.85
    # The IMU acceleration integrates back to the velocity.
    dt = np.diff(trace.time_s)
    integrated = trace.base_linear_velocity_mps[0] + np.cumsum(trace.base_linear_acceleration_mps2[1:] * dt[:, None], axis=0)
    assert np.allclose(integrated, trace.base_linear_velocity_mps[1:], atol=1e-6)


def test_steady_mask_skips_ramp_and_entry(all_terrains_drive):
    _, trace = all_terrains_drive
    m = steady_mask(trace, 0)
    assert m.any()
    first = np.flatnonzero(m)[0]
    ramp_end = np.flatnonzero(np.diff(trace.commanded_speed_mps) != 0).max() + 1
    assert trace.time_s[first] >= trace.time_s[ramp_end] + 0.5 - 1e-9
    assert {s.terrain for s in terrain_stats(trace)} == set(
        ["asphalt", "mowed_grass", "grass_medium_high", "paving", "cobble", "offroad", "wood", "linoleum", "carpet"])


def test_cli_drive_writes_figure_and_summary(tmp_path, capsys):
    out = tmp_path / "drive"
    assert main(["drive", "--course", "all_terrains", "--speed", "0.9", "--out", str(out), "--quiet",
                 "--save-trace", "--course-width", "2.4"]) == 0
    printed = capsys.readouterr().out
    for name in ("asphalt", "carpet", "acc_z RMS", "effort Nm"):
        assert name in printed
    assert f"drive_summary.json and {out / 'trace.npz'}" in printed  # the saved trace was left out of "wrote"
    png = (out / "trajectory.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    summary = json.loads((out / "drive_summary.json").read_text())
    assert len(summary["terrains"]) == 9 and summary["course_width_m"] == 2.4
    assert ContactTrace.load(out / "trace.npz").time_s.size > 0


@pytest.mark.parametrize(
    "argv, message",
    [
        (["drive", "--speed", "nan"], "speed must be finite"),
        (["drive", "--speed", "-1"], "outside"),
        (["drive", "--course", "moon"], "unknown course 'moon'"),
    ],
)
def test_cli_errors_are_one_line_with_nonzero_exit(argv, message, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("terrain-gym: error:") and message in err and "\n" not in err


@pytest.mark.parametrize("command, said", [
    ("generate", "rerun the same command to continue (finished episodes are kept)"),
    ("train-agent", "rerun the same command with --resume to continue from the newest checkpoint (without --resume "
                    "if it stopped before writing one)"),
    ("demo", "it cannot resume: a rerun starts again"),  # 0.21.0 said nothing of it for these two
    ("figures", "it cannot resume: a rerun starts again"),
])
def test_ctrl_c_says_whether_a_rerun_continues(command, said, capsys):
    import argparse

    from terrain_gym.cli import _run

    def interrupted(args):
        raise KeyboardInterrupt

    assert _run(interrupted, argparse.Namespace(command=command)) == 130
    assert capsys.readouterr().err == f"terrain-gym: interrupted; {said}\n"


def test_cli_version_is_the_package_version(capsys):
    from importlib.metadata import version

    import terrain_gym

    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"terrain-gym {terrain_gym.__version__}"
    assert version("terrain-gym") == terrain_gym.__version__  # pyproject reads it from there


def test_python_m_terrain_gym_is_the_command(tmp_path):
    import subprocess
    import sys

    import terrain_gym

    done = subprocess.run([sys.executable, "-m", "terrain_gym", "--version"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"terrain-gym {terrain_gym.__version__}"


def test_cli_unwritable_output_folder(tmp_path, capsys, monkeypatch):
    import terrain_gym.bench
    import terrain_gym.drive

    blocker = tmp_path / "file"
    blocker.write_text("x")
    # Refused before the work: the drive and the benchmarks would fail the test if they ran.
    monkeypatch.setattr(terrain_gym.drive, "drive_course", None)
    monkeypatch.setattr(terrain_gym.bench, "run_benchmarks", None)
    code = main(["drive", "--course", "all_terrains", "--speed", "1.2", "--out", str(blocker / "sub"), "--quiet"])
    assert code == 1
    assert "cannot write to folder" in capsys.readouterr().err
    assert main(["drive", "--course", "all_terrains", "--speed", "1.2", "--out", str(blocker), "--quiet"]) == 1
    assert "is a file; give a folder" in capsys.readouterr().err
    assert main(["figures", "spectrograms", "--out", str(blocker), "--quiet"]) == 1
    assert "is a file; give a folder" in capsys.readouterr().err
    assert main(["bench", "--quick", "--json", str(tmp_path)]) == 1
    assert "is a folder; give the path of a file" in capsys.readouterr().err


def test_bench_quick_writes_json(tmp_path):
    path = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--only", "physics", "--json", str(path)]) == 0
    result = json.loads(path.read_text())
    assert result["physics_steps_per_s"] > 0 and result["physics_realtime_factor"] > 0
    assert result["physics_hz"] == 240.0 and result["machine_info"]["cpu_count"] >= 1
    # The yardstick that makes figures of different days comparable: the CPU and its speed.
    assert result["machine_info"]["cpu_model"] and result["machine_python_mops"] > 0
    assert result["machine_python_mops_end"] > 0


def test_a_checkout_without_its_assets_says_how_to_load_the_installed_package(monkeypatch):
    # `python -m terrain_gym.cli` from a checkout's root imports the bare terrain_gym/ folder,
    # where no terrain_gym.assets exists: the error names the cause and the fix.
    import terrain_gym.resources as resources_module

    def missing(name):
        raise ModuleNotFoundError(f"No module named {name!r}")

    monkeypatch.setattr(resources_module.resources, "files", missing)
    with pytest.raises(FileNotFoundError, match="shadows the installed package.*terrain-gym command"):
        assets_path("robots", "p3dx.urdf")
    # The shipped models' loaders pass it on, not "not shipped in this build" (reinstalling would not help).
    from agents.policies import shipped_policy_path
    from classifiers.shipped import shipped_checkpoint

    for load in (shipped_checkpoint, shipped_policy_path):
        with pytest.raises(FileNotFoundError, match="shadows the installed package"):
            load()


def test_a_simulator_prints_nothing_on_stdout(tmp_path):
    # PyBullet's C code prints "argv[0]=" on stdout when a client connects; a command's piped
    # output (tables, JSON) must not carry it. A subprocess: pytest's capture hides fd 1 here.
    import subprocess
    import sys

    code = ("from terrain_gym.courses import make_course; from terrain_gym.simulator import TerrainSimulator; "
            "sim = TerrainSimulator(make_course('all_terrains'), camera=False); sim.step(10); sim.close(); "
            "print('only this')")
    # From another folder: in the checkout's root, `python -c` would import its bare terrain_gym/.
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True,
                         cwd=tmp_path)
    assert run.stdout == "only this\n"


def test_assets_ship_in_the_package():
    urdf = assets_path("robots", "p3dx.urdf")
    assert "pioneer_p3dx" in urdf.read_text()
    with pytest.raises(FileNotFoundError, match="reinstall"):
        assets_path("robots", "missing.urdf")
    g = robot_geometry()
    assert (g.wheel_radius_m, g.track_m, g.total_mass_kg) == (0.0975, 0.33, 9.0)


def test_shipped_files_kept_as_paths_are_real_files_or_refused(tmp_path, monkeypatch):
    # A checkpoint or policy path outlives the call: it must be the installed file itself, not
    # a temporary copy that importlib.resources.as_file deletes on leaving its context.
    import zipfile

    import terrain_gym.resources as resources_module
    from agents.policies import shipped_policy_path
    from classifiers.shipped import shipped_checkpoint

    for path in (shipped_checkpoint("clean"), shipped_policy_path()):
        assert path.is_file() and path.stat().st_size > 100_000
    archive = tmp_path / "site.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("models/dcnn_st_clean.pt", b"weights")
    monkeypatch.setattr(resources_module, "assets_path", lambda *parts: zipfile.Path(archive, "/".join(parts)))
    with pytest.raises(FileNotFoundError, match="not on disk.*zip file.*pip install"):
        shipped_checkpoint("clean")


def test_bench_from_a_checkout_without_the_mapped_benchmarks_says_how(monkeypatch):
    import builtins

    from terrain_gym import bench

    real_import = builtins.__import__

    def no_benchmarks(name, *args, **kwargs):
        if name.startswith("terrain_gym.benchmarks"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_benchmarks)
    with pytest.raises(FileNotFoundError, match="benchmarks.*shadows the installed package.*terrain-gym command"):
        bench.discover()


def test_every_source_package_is_listed_for_the_wheel():
    """pyproject.toml lists packages explicitly (assets/ and benchmarks/ are mapped in), so a
    new sub-package must be added there or a non-editable install silently lacks it."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(root).parts) for p in root.glob("terrain_gym/**/__init__.py")}
    found |= {"classifiers", "agents"} | {f"terrain_gym.{n}" for n in ("assets", "benchmarks")}
    assert found <= listed, f"add to pyproject.toml [tool.setuptools] packages: {sorted(found - listed)}"


def test_terrain_gym_imports_no_classifier_or_agent_at_module_level():
    """Layering: beliefs enter terrain_gym through terrain_gym.beliefs, never by import."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "terrain_gym"
    for path in root.rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in tree.body:  # module level only; imports inside functions are lazy
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert name.split(".")[0] not in ("classifiers", "agents"), f"{path}: imports {name}"


def test_cli_refuses_a_negative_seed_and_a_demand_folder_without_the_category(tmp_path, capsys, street_hum_demand):
    for argv in (["audio", "--seed", "-1"], ["drive", "--seed", "x"], ["record", "--course-seed", "-2"],
                 ["evaluate-agent", "--seed", "-1"]):
        with pytest.raises(SystemExit) as caught:
            main(argv)
        assert caught.value.code == 2 and "must be a whole number >= 0" in capsys.readouterr().err
    with pytest.raises(SystemExit) as caught:  # a bare --only ran every benchmark
        main(["bench", "--only"])
    assert caught.value.code == 2 and "--only: expected at least one argument" in capsys.readouterr().err
    out = tmp_path / "x.wav"
    assert main(["audio", "--terrain", "cobble", "--noise", "domestic", "--snr", "0", "--demand", str(street_hum_demand),
                 "--out", str(out)]) == 2
    assert "holds no domestic recording" in capsys.readouterr().err and not out.exists()


def test_cli_refuses_numbers_that_would_hang_crash_or_do_nothing(tmp_path, capsys):
    for argv, message in (
        (["drive", "--speed", "0", "--out", str(tmp_path / "d")], "needs at least 0.05 m/s"),
        (["bench", "--only", "nosuch"], "--only nosuch matches no benchmark; choose from: audio"),
        (["make-bank", "--out", str(tmp_path / "b"), "--seconds", "0"], r"--seconds must be a number of seconds in \[0.2, 60\]"),
        (["make-bank", "--out", str(tmp_path / "b"), "--locations", "0"], "--locations must be at least 1"),
        (["audio", "--terrain", "cobble", "--noise", "white", "--snr", "1e6", "--out", str(tmp_path / "a.wav")],
         r"--snr must be a number of dB in \[-40, 60\]"),
        (["calibrate", "--speeds", "abc", "--out", str(tmp_path / "c.json")], "--speeds must be comma-separated numbers"),
        # 0 would evaluate (or save a checkpoint) at every step of the training
        (["train-agent", "--eval-every", "0", "--out", str(tmp_path / "ta")], "--eval-every must be a whole number >= 1"),
        (["train-agent", "--checkpoint-every", "0", "--out", str(tmp_path / "ta")], "--checkpoint-every must be a whole number >= 1"),
        (["train-agent", "--eval-episodes", "0", "--out", str(tmp_path / "ta")], "--eval-episodes must be a whole number >= 1"),
        (["record", "--frame-every", "-1", "--out", str(tmp_path / "r")], "--frame-every must be a number of steps >= 0"),
        # The environment's checks name the command line's flag beside the keyword.
        (["record", "--noise", "street", "--out", str(tmp_path / "r")], r"needs a finite snr_db in dB \(record's --snr, \"snr_db\" in --env-kwargs\)"),
        (["record", "--snr", "5", "--out", str(tmp_path / "r")], r"snr_db= \(record's --snr, \"snr_db\" in --env-kwargs\) sets the SNR"),
        (["audio", "--terrain", "cobble", "--snr", "5", "--out", str(tmp_path / "a.wav")], r"an SNR \(--snr, snr_db=\) needs a noise"),
        (["audio", "--terrain", "wood", "--noise", "foo", "--out", str(tmp_path / "a.wav")], "unknown noise category 'foo'"),
        (["audio", "--terrain", "wood", "--out", str(tmp_path / "a.mp3")], "audio writes a 16-bit WAV file; give a name ending in .wav"),
        (["figures", "spectrograms", "--demand", str(tmp_path), "--out", str(tmp_path / "f")], "spectrograms draws no noise"),
        # Checked before nine terrains are rendered.
        (["figures", "noise-spectra", "--demand", str(tmp_path / "none"), "--out", str(tmp_path / "f")],
         "DEMAND folder .*none does not exist"),
        # A missing input file is bad input (2), as in evaluate-classifier, not a failure (1).
        (["record", "--belief-source", str(tmp_path / "no.pt"), "--out", str(tmp_path / "r")],
         "classifier checkpoint .*no.pt' does not exist"),
        (["evaluate-agent", "--policy", str(tmp_path / "no.zip"), "--grid", "clean", "--quiet"], "policy .*no.zip' does not exist"),
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert re.search(message, err), (argv, err)
    assert not list(tmp_path.iterdir())  # nothing was written
    full = tmp_path / "full"
    full.mkdir()
    (full / "mine.wav").write_bytes(b"x")
    assert main(["make-bank", "--out", str(full)]) == 2
    assert "is not empty; pass --overwrite" in capsys.readouterr().err
    # Noise 10,000 times the robot's power overloads the WAV: said, not silently clipped.
    assert main(["audio", "--terrain", "cobble", "--seconds", "0.5", "--noise", "white", "--snr", "-40",
                 "--out", str(tmp_path / "loud.wav")]) == 0
    assert "over full scale and are clipped in the WAV" in capsys.readouterr().out


def test_unusual_datasets_are_noted_before_training_or_evaluation(capsys):
    from terrain_gym.cli import _note_unusual_data

    _note_unusual_data("d", {"sources": "all", "noise": "street", "snr_db": 0.0})  # a noisy recording: fine
    assert capsys.readouterr().out == ""
    _note_unusual_data("d", {"sources": "motors", "noise": "none"})  # trained and evaluated silently before
    assert "note: d is a stem, the motors alone (generated with --sources motors)" in capsys.readouterr().out
    _note_unusual_data("d", {"sources": "all", "noise": "street", "snr_db": 0.0}, snr_grid=True)
    assert "holds street noise at 0 dB already, so the grid's clean column is that noise" in capsys.readouterr().out


def test_a_negative_number_in_any_notation_is_an_options_value(tmp_path, capsys):
    """argparse before Python 3.14 took -1e1 for an option ("--snr: expected one argument"), so that
    --snr -1e1 needed --snr=-1e1; an option of several numbers cannot take that form: the error
    says how to write the number."""
    from terrain_gym.cli import build_parser

    parser = build_parser()
    for argv, snr in ((["audio", "--terrain", "cobble", "--noise", "white", "--snr", "-1e1"], -10.0),
                      (["generate", "--out", "d", "--hours", "1", "--noise", "street", "--snr", "-2.5E+1"], -25.0),
                      (["render-traces", "--data", "d", "--out", "e", "--noise", "street", "--snr", "-1_0"], -10.0),
                      (["record", "--noise", "street", "--snr", "-1e-1"], -0.1),
                      (["audio", "--terrain", "cobble", "--snr", "-10"], -10.0),
                      (["audio", "--terrain", "cobble", "--snr=-1e1"], -10.0)):
        assert parser.parse_args(argv).snr == snr, argv
    args = parser.parse_args(["train-classifier", "--data", "d", "--out", "o.pt", "--snr-mean", "-5e0",
                              "--ego-noise-db", "-6", "1e1"])
    assert args.snr_mean == -5.0 and args.ego_noise_db == [-6.0, 10.0]
    assert parser.parse_args(["evaluate-classifier", "--checkpoint", "c.pt", "--data", "d", "--snr-grid"]).snr_grid
    with pytest.raises(SystemExit) as caught:
        parser.parse_args(["train-classifier", "--data", "d", "--out", "o.pt", "--ego-noise-db", "-6e0", "16"])
    err = capsys.readouterr().err
    assert caught.value.code == 2 and "expected 2 arguments (-6e0 reads as an option here, not as a number: write it as -6)" in err
    # Taken as a value, a non-finite SNR meets the option's own check, which names it.
    out = tmp_path / "x.wav"
    assert main(["audio", "--terrain", "cobble", "--noise", "white", "--snr", "-inf", "--out", str(out)]) == 2
    assert "needs a finite SNR in dB (--snr, snr_db=)" in capsys.readouterr().err and not out.exists()


def test_help_shows_the_defaults_its_text_does_not(capsys):
    with pytest.raises(SystemExit):
        main(["train-classifier", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "at most this many epochs (default: 30)" in text and "(default: 0.01)" in text
    assert "--seed SEED seed (default: 0)" in text  # 0 == False: a 0 default was hidden
    assert "default: None" not in text and "default: False" not in text
    assert "clip length, ms; default: the dataset's" in text  # said in its own words: not twice
    # A text that names "default" for another reason hid the option's own ("0: torch's default").
    assert "torch threads; 0: torch's own count (default: 0)" in text


def test_a_trace_takes_rows_given_as_any_sequence():
    # __getitem__ is typed for a Sequence[int]: a tuple was read by numpy as one index per axis
    # (IndexError: too many indices), where a list gave the rows.
    trace = ContactTrace(**{n: np.arange(5 * int(np.prod(s or (1,)))).reshape(5, *s).astype(d)
                            for n, (s, d) in TRACE_LAYOUT.items()})
    for rows in ([0, 3], (0, 3), range(0, 4, 3), np.array([0, 3])):
        assert trace[rows].time_s.tolist() == [0.0, 3.0]
    assert len(trace[(True, False, False, True, False)]) == 2
    # One row's number: a trace of that row (0.28.0; trace[3] was a trace of scalars whose len() raised).
    assert len(trace[3]) == 1 and trace[np.int64(-2)].time_s.tolist() == [3.0]
    assert trace[np.array(2)].time_s.tolist() == [2.0]
    with pytest.raises(TypeError, match="not by the bool True"):  # numpy read it as a new axis
        trace[True]


def test_a_trajectory_figure_of_an_empty_trace_is_refused_by_name(tmp_path):
    # numpy's "a cannot be empty" before, from inside the speed smoothing, with the figure left open
    from terrain_gym.courses import make_course
    from terrain_gym.plots import trajectory_figure
    from terrain_gym.trace import empty_trace

    with pytest.raises(ValueError, match="trajectory_figure needs a trace of at least one step; this one is empty"):
        trajectory_figure(make_course("all_terrains"), empty_trace(), tmp_path / "map.png")
    assert not (tmp_path / "map.png").exists()
