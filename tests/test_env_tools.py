"""The environment's tools: slip sinkage, calibrate and the cost table, record, episode figures."""

from __future__ import annotations

import json

import numpy as np
import pytest
import soundfile

from terrain_gym.cli import main
from terrain_gym.courses import Segment, make_course
from terrain_gym.envs.costs import CostTable, calibrate
from terrain_gym.envs.speed_adapt import ENV_SIM_CONFIG
from terrain_gym.simulator import SimConfig, TerrainSimulator
from terrain_gym.terrains import SINKAGE, TERRAIN_NAMES


def _rut_after(terrain: str, speed: float, config: SimConfig, seconds: float = 8.0) -> float:
    course = make_course([Segment("asphalt", 1.0), Segment(terrain, 10.0)], seed=2)
    with TerrainSimulator(course, config) as sim:
        sim.set_target_speed(speed)
        deepest = 0.0
        while sim.time_s < seconds and not sim.finished:
            sim.step(48)
            deepest = max(deepest, *sim.rut_depth_m)
    return deepest


def test_sinkage_only_on_soft_soils_and_only_when_enabled():
    assert set(SINKAGE) == {"mowed_grass", "grass_medium_high", "offroad"}
    assert _rut_after("grass_medium_high", 1.2, SimConfig()) == 0.0  # off by default (the generator)
    assert _rut_after("asphalt", 1.2, ENV_SIM_CONFIG) == 0.0
    assert _rut_after("grass_medium_high", 1.2, ENV_SIM_CONFIG) > 10 * _rut_after("grass_medium_high", 0.4, ENV_SIM_CONFIG)


def test_calibrate_measures_speed_dependent_costs(tmp_path):
    table = calibrate(speeds_mps=(0.3, 1.1), seeds=(0,), length_m=2.0)
    k = TERRAIN_NAMES.index("cobble")
    assert table.vibration_mps2[k, 1] > 2 * table.vibration_mps2[k, 0]
    assert table.safe_speed_mps.shape == (9,) and set(table.safe_speed_mps) <= {0.3, 1.1}
    # A terrain's safe speed is the fastest whose vibration (mean + std) keeps to the limit with no
    # stuck try, else the slowest; cobble shakes harder than the smooth floor.
    within = (table.vibration_mps2 + table.vibration_std_mps2 <= table.vibration_limit_mps2) & (table.stuck_rate == 0)
    assert np.array_equal(table.safe_speed_mps, np.where(within[:, 1], 1.1, 0.3))
    assert table.vibration_mps2[k, 1] > 1.5 * table.vibration_mps2[TERRAIN_NAMES.index("linoleum"), 1]
    table.save(tmp_path / "t.json")
    again = CostTable.load(tmp_path / "t.json")
    np.testing.assert_allclose(again.vibration_mps2, table.vibration_mps2, atol=1e-5)
    vib, slip = again.expected(0.7)
    assert vib[k] == pytest.approx(np.interp(0.7, (0.3, 1.1), again.vibration_mps2[k]))
    with pytest.raises(ValueError, match="at least two speeds"):
        calibrate(speeds_mps=(0.5,))
    # Refused before any drive (0.21.0: duplicates ran the whole calibration, then failed; the length as a segment's).
    with pytest.raises(ValueError, match=r"speeds \(--speeds\) must differ, got 0.4 m/s more than once"):
        calibrate(speeds_mps=(0.4, 0.4, 0.8), seeds=(0,))
    with pytest.raises(ValueError, match=r"patch length length_m \(--length\) must be a number in \[0.6, 100\]"):
        calibrate(speeds_mps=(0.4, 0.8), seeds=(0,), length_m=0.0)


def test_calibrate_refuses_a_patch_too_short_to_measure_a_speed():
    # A 1 m patch is crossed at 1.2 m/s before the measured steps begin: that cell took the 0.2 m/s
    # figures as a bogged terrain's would, and a safe speed of 1.2 m/s with them, without a word.
    progress = []
    with pytest.raises(ValueError, match=r"--length\) 1 m is too short at 1.2 m/s: no step of mowed_grass \(seed 0\)"):
        calibrate(speeds_mps=(0.2, 1.2), seeds=(0,), length_m=1.0, on_progress=lambda done, total: progress.append(done))
    assert progress == [1, 2, 3]  # asphalt at both speeds, mowed grass at 0.2 m/s: refused at its first short run


def test_shipped_cost_table_and_bad_tables(tmp_path):
    table = CostTable.load()
    assert table.classes == TERRAIN_NAMES and table.speeds_mps[0] < table.speeds_mps[-1]
    k = TERRAIN_NAMES.index
    assert table.safe_speed_mps[k("cobble")] < table.safe_speed_mps[k("linoleum")]
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not a valid cost table"):
        CostTable.load(bad)
    other = table.to_json()
    other["classes"] = list(reversed(other["classes"]))
    (tmp_path / "other.json").write_text(json.dumps(other))
    with pytest.raises(ValueError, match="calibrated for classes"):
        CostTable.load(tmp_path / "other.json")
    with pytest.raises(FileNotFoundError, match="terrain-gym calibrate"):
        CostTable.load(tmp_path / "missing.json")


def test_an_interrupted_record_leaves_no_empty_out_folder(tmp_path, monkeypatch, capsys):
    import terrain_gym.envs.rollout as rollout

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(rollout, "run_episode", interrupted)
    out = tmp_path / "rec"
    assert main(["record", "--course", "all_terrains", "--belief-source", "oracle", "--out", str(out), "--quiet"]) == 130
    assert not out.exists() and "interrupted" in capsys.readouterr().err


def test_record_writes_audio_frames_and_figures(tmp_path, monkeypatch, capsys):
    course = tmp_path / "c.json"
    course.write_text(json.dumps([["asphalt", 1.5], ["cobble", 1.5]]))
    out = tmp_path / "rec"
    assert main(["record", "--course", str(course), "--speed", "0.8", "--belief-source", "oracle",
                 "--frame-every", "4", "--out", str(out), "--quiet", "--course-width", "2.0"]) == 0
    audio, rate = soundfile.read(out / "episode.wav")
    summary = json.loads((out / "episode.json").read_text())
    assert summary["course_width_m"] == 2.0
    assert {k: summary[k] for k in ("belief_source", "microphone", "noise", "snr_db", "bank", "demand",
                                    "course_seed")} == {
        "belief_source": "oracle", "microphone": "shotgun", "noise": "none", "snr_db": None, "bank": None,
        "demand": None, "course_seed": 0}  # what made the recording (0.27.0)
    assert summary["microphone_drawn"].startswith("shotgun microphone: ")  # --mic random's draw, named
    assert rate == 44_100 and len(audio) == summary["steps"] * 8820
    assert summary["completed"] == 1.0 and summary["belief_accuracy"] == 1.0
    assert len(list((out / "frames").glob("frame_*.png"))) == (summary["steps"] + 3) // 4
    for name in ("trajectory.png", "belief_timeline.png"):
        assert (out / name).stat().st_size > 1000
    # Again into the same folder with fewer frames: the first run's extra frames are gone.
    assert main(["record", "--course", str(course), "--speed", "0.8", "--belief-source", "oracle",
                 "--frame-every", "8", "--out", str(out), "--quiet", "--bank", "default"]) == 0
    assert len(list((out / "frames").glob("frame_*.png"))) == (summary["steps"] + 7) // 8
    banked, _ = soundfile.read(out / "episode.wav")  # the same drive, the wheels played from the shipped bank
    assert len(banked) == len(audio) and not np.allclose(banked, audio)
    assert main(["record", "--course", "moon", "--out", str(out)]) == 2
    blocker = tmp_path / "file"
    blocker.write_text("x")
    import terrain_gym.envs.rollout

    monkeypatch.setattr(terrain_gym.envs.rollout, "run_episode", None)  # refused before the episode, or this fails
    assert main(["record", "--course", str(course), "--belief-source", "oracle", "--out", str(blocker / "r")]) == 1
    assert "cannot write to folder" in capsys.readouterr().err


def test_record_mixes_a_demand_folders_noise(tmp_path):
    # record had no --demand, though "every command that mixes noise" was said to take one (0.27.0).
    (tmp_path / "demand" / "STRAFFIC").mkdir(parents=True)
    noise = 0.1 * np.random.default_rng(0).standard_normal(16_000)
    soundfile.write(tmp_path / "demand" / "STRAFFIC" / "ch01.wav", noise, 16_000, subtype="PCM_16")
    course = tmp_path / "c.json"
    course.write_text(json.dumps([["asphalt", 1.5], ["cobble", 1.5]]))
    out = tmp_path / "rec"
    assert main(["record", "--course", str(course), "--belief-source", "oracle", "--noise", "street", "--snr", "0",
                 "--demand", str(tmp_path / "demand"), "--frame-every", "0", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "episode.json").read_text())
    assert summary["demand"] == str(tmp_path / "demand") and summary["noise"] == "street"


def test_record_refuses_a_demand_folder_without_its_category_in_the_cli_words(tmp_path, capsys, street_hum_demand):
    # The environment's refusal named "demand=dem" and "drop demand=" to a user who typed --demand.
    out = tmp_path / "rec"
    assert main(["record", "--noise", "domestic", "--snr", "0", "--demand", str(street_hum_demand),
                 "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"--demand {street_hum_demand} holds no domestic recording" in err and "drop --demand" in err
    assert "demand=" not in err and not out.exists()
