"""Audio through the CLI, the shipped sample bank, and the renderer with a bank."""

from __future__ import annotations

import numpy as np
import pytest
import soundfile as sf

from terrain_gym.audio.bankgen import load_bank
from terrain_gym.audio.renderer import AcousticRenderer
from terrain_gym.cli import main
from terrain_gym.courses import make_course
from terrain_gym.simulator import TerrainSimulator
from terrain_gym.terrains import TERRAIN_NAMES


def test_shipped_default_bank_loads_from_the_package():
    bank = load_bank()
    assert set(bank.terrains) == set(TERRAIN_NAMES)
    for terrain in TERRAIN_NAMES:
        recs = bank.recordings(terrain)
        assert len(recs) == 2 and all(r.speed_mps == 0.5 for r in recs)
        assert all(len(r.audio) == int(1.5 * 44100) for r in recs)


def test_shipped_default_bank_is_what_make_bank_renders_with_its_defaults():
    # The README says `make-bank --out DIR` makes the shipped bank: it must stay true when the
    # acoustic model changes (re-render assets/banks/default then). A tolerance, not bytes:
    # numpy's CPU-specific kernels may move the last bits, and a sample by one 16-bit step. The
    # bank was re-rendered by 0.25.0's make-bank (0.9 steps at most from its floats, read back).
    from terrain_gym.audio.bankgen import render_bank

    shipped, fresh = load_bank(), render_bank()
    for terrain in TERRAIN_NAMES:
        for old, new in zip(shipped.recordings(terrain), fresh.recordings(terrain), strict=True):
            assert old.path.name == new.path.name
            assert old.normal_force_n == pytest.approx(new.normal_force_n)
            assert np.max(np.abs(old.audio - new.audio)) < 2.5 / 32768, f"{terrain}/{old.path.name} differs from make-bank's"


def test_cli_says_a_banks_warnings_as_notes_and_refuses_an_empty_bank(tmp_path, capsys):
    bank = tmp_path / "bank"
    (bank / "wood").mkdir(parents=True)
    noise = (0.1 * np.random.default_rng(0).standard_normal(22050)).astype(np.float32)
    sf.write(bank / "wood" / "a.wav", noise, 44100)
    sf.write(bank / "stray.wav", noise, 44100)  # read by nothing: a warning of SampleBank.load
    assert main(["audio", "--terrain", "wood", "--bank", str(bank), "--seconds", "0.3", "--out",
                 str(tmp_path / "a.wav")]) == 0
    err = capsys.readouterr().err
    assert "terrain-gym: note: sample bank" in err and "stray.wav" in err and "UserWarning" not in err
    assert main(["audio", "--terrain", "wood", "--bank", "", "--out", str(tmp_path / "b.wav")]) == 2
    assert "--bank is empty: give a folder, default (the shipped bank) or none" in capsys.readouterr().err
    assert main(["audio", "--terrain", "wood", "--bank", "none", "--seconds", "0.3", "--out",
                 str(tmp_path / "c.wav")]) == 0
    assert "procedural model" in capsys.readouterr().out


def test_renderer_with_bank_is_chunk_exact_and_follows_the_course():
    course = make_course([("carpet", 2.0), ("cobble", 3.0)], seed=1)
    with TerrainSimulator(course) as sim:
        sim.set_target_speed(0.8)
        sim.run_for(5.0)
        trace = sim.drain_trace()
    bank = load_bank()
    whole = AcousticRenderer(course, seed=2, bank=bank).render(trace)
    renderer = AcousticRenderer(course, seed=2, bank=bank)
    chunked = np.concatenate([renderer.render(trace[i : i + 37]) for i in range(0, len(trace), 37)])
    assert np.array_equal(whole, chunked)
    on_cobble = np.flatnonzero(trace.terrain_index[:, 0] == TERRAIN_NAMES.index("cobble"))
    on_carpet = np.flatnonzero(trace.terrain_index[:, 0] == TERRAIN_NAMES.index("carpet"))
    assert on_cobble.size and on_carpet.size
    # The bank's cobble recordings are louder than its carpet ones; so is the render.
    def level(rows):
        samples = (trace.time_s[rows] * 44100).astype(int)
        samples = samples[samples < len(whole)]
        return float(np.sqrt(np.mean(whole[samples[len(samples) // 4 :]] ** 2)))
    assert level(on_cobble) > level(on_carpet)


def test_cli_audio_writes_a_16_bit_clip(tmp_path, capsys):
    out = tmp_path / "clip.wav"
    assert main(["audio", "--terrain", "cobble", "--speed", "0.6", "--seconds", "1", "--mic", "phone",
                 "--out", str(out), "--seed", "3"]) == 0
    info = sf.info(str(out))
    assert (info.samplerate, info.channels, info.subtype) == (44100, 1, "PCM_16")
    assert info.frames == 44100
    assert "phone microphone" in capsys.readouterr().out
    again = tmp_path / "again.wav"
    assert main(["audio", "--terrain", "cobble", "--speed", "0.6", "--seconds", "1", "--mic", "phone",
                 "--out", str(again), "--seed", "3"]) == 0
    assert out.read_bytes() == again.read_bytes()


def test_cli_audio_with_a_random_microphone_drawn_from_the_seed(tmp_path, capsys):
    paths = [tmp_path / f"{k}.wav" for k in range(3)]
    for path, seed in zip(paths, (4, 4, 5)):
        assert main(["audio", "--terrain", "wood", "--seconds", "0.5", "--mic", "random", "--seed", str(seed),
                     "--out", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.count("random microphone: wheels") == 3
    lines = out.strip().splitlines()
    assert lines[0].split("; ")[-1] == lines[1].split("; ")[-1] != lines[2].split("; ")[-1]
    assert paths[0].read_bytes() == paths[1].read_bytes() != paths[2].read_bytes()


def test_cli_audio_from_a_bank_folder(tmp_path):
    bank_dir = tmp_path / "bank"
    load_bank().save(bank_dir)
    out = tmp_path / "b.wav"
    assert main(["audio", "--terrain", "wood", "--seconds", "0.5", "--bank", str(bank_dir), "--out", str(out)]) == 0
    # "default" names the shipped bank from any working folder: the same sound as its copy.
    named = tmp_path / "named.wav"
    assert main(["audio", "--terrain", "wood", "--seconds", "0.5", "--bank", "default", "--out", str(named)]) == 0
    assert named.read_bytes() == out.read_bytes()
    assert sf.info(str(out)).frames == 22050


@pytest.mark.parametrize(
    "argv, message",
    [
        (["audio", "--terrain", "lava"], "unknown terrain 'lava'"),
        (["audio", "--terrain", "wood", "--mic", "lapel"], "unknown microphone 'lapel'; choose one of: shotgun, phone, random"),
        (["audio", "--terrain", "wood", "--bank", "/nonexistent/bank"], "/nonexistent/bank"),
        (["audio", "--terrain", "wood", "--demand", "/some/DEMAND"], "--demand needs --noise"),
        (["audio", "--terrain", "wood", "--noise", "street", "--snr", "0", "--demand", "/no/DEMAND"], "/no/DEMAND"),
    ],
)
def test_cli_audio_bad_input(argv, message, capsys, tmp_path):
    assert main([*argv, "--seconds", "0.5", "--out", str(tmp_path / "x.wav")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_cli_noise_spectra_figure_and_band_snr_table(tmp_path, capsys):
    import json

    from terrain_gym.audio.noise import NOISE_BANDS_HZ, NOISE_CATEGORIES

    assert main(["figures", "noise-spectra", "--out", str(tmp_path), "--seconds", "0.5", "--quiet"]) == 0
    png = (tmp_path / "noise_spectra.png").read_bytes()
    assert png[:4] == b"\x89PNG" and len(png) > 50_000
    table = json.loads((tmp_path / "noise_band_snr.json").read_text())
    assert set(table["band_snr_db"]) == set(NOISE_CATEGORIES)
    assert all(len(row) == len(NOISE_BANDS_HZ) for row in table["band_snr_db"].values())
    snr = table["band_snr_db"]
    # Wind-like nature and engine-like transportation noise lie low: the wheels' 2-5 kHz band
    # keeps a far better SNR under them than under white noise.
    assert snr["nature"][2] > snr["white"][2] + 10 and snr["transportation"][2] > snr["white"][2] + 10
    assert "2-5 kHz" in capsys.readouterr().out


def test_cli_spectrogram_figure(tmp_path):
    assert main(["figures", "spectrograms", "--out", str(tmp_path), "--seconds", "0.5", "--quiet"]) == 0
    png = (tmp_path / "spectrograms.png").read_bytes()
    assert png[:4] == b"\x89PNG" and len(png) > 50_000


@pytest.mark.parametrize("category", ["street", "nature", "white"])
def test_clip_with_ambient_noise_has_the_requested_snr(category):
    from terrain_gym.audio.clips import record_terrain
    from terrain_gym.audio.noise import measure_snr_db

    clip = record_terrain("paving", 0.6, 1.0, microphone="phone", seed=1, noise=category, snr_db=5.0)
    assert measure_snr_db(clip.capsule, clip.ambient) == pytest.approx(5.0, abs=0.1)
    clean = record_terrain("paving", 0.6, 1.0, microphone="phone", seed=1)
    assert np.array_equal(clean.capsule, clip.capsule)
    assert not np.array_equal(clean.audio, clip.audio)


def test_cli_audio_with_noise_and_unknown_category(tmp_path, capsys):
    out = tmp_path / "n.wav"
    assert main(["audio", "--terrain", "cobble", "--seconds", "0.5", "--noise", "street", "--snr", "10",
                 "--out", str(out)]) == 0
    assert "street noise at 10.0 dB SNR" in capsys.readouterr().out
    assert main(["audio", "--terrain", "cobble", "--seconds", "0.5", "--noise", "jazz", "--snr", "10",
                 "--out", str(out)]) == 2
    assert "unknown noise category 'jazz'" in capsys.readouterr().err


def test_cli_notes_a_demand_file_named_after_no_recording_once(tmp_path, capsys, street_hum_demand):
    import shutil

    folder = tmp_path / "demand"
    shutil.copytree(street_hum_demand, folder)
    shutil.copy(street_hum_demand / "STRAFFIC" / "ch01.wav", folder / "SCAFFE.wav")  # SCAFE misspelt
    assert main(["audio", "--terrain", "cobble", "--seconds", "0.5", "--noise", "street", "--snr", "0",
                 "--demand", str(folder), "--out", str(tmp_path / "d.wav")]) == 0
    err = capsys.readouterr().err
    assert err.count("terrain-gym: note: DEMAND folder") == 1, err  # the folder is searched twice: said once
    assert "SCAFFE.wav (did you mean SCAFE?) is named after no DEMAND recording, so not read" in err


def test_cli_audio_mixes_a_demand_recording(tmp_path, capsys, street_hum_demand):
    from terrain_gym.audio.clips import record_terrain

    out = tmp_path / "d.wav"
    assert main(["audio", "--terrain", "cobble", "--seconds", "0.5", "--noise", "street", "--snr", "0",
                 "--demand", str(street_hum_demand), "--out", str(out)]) == 0
    assert f"(DEMAND folder {street_hum_demand})" in capsys.readouterr().out
    clip = record_terrain("cobble", 0.6, 0.5, noise="street", snr_db=0.0, demand=street_hum_demand)
    spectrum = np.abs(np.fft.rfft(clip.ambient))
    assert np.fft.rfftfreq(len(clip.ambient), 1 / 44100)[spectrum.argmax()] == pytest.approx(300.0, abs=3.0)
    assert sf.read(str(out))[0] == pytest.approx(clip.audio, abs=1 / 32768)
