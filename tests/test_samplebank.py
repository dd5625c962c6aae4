"""Tests of the sample bank (loading, validation, saving) and the chunk-exact granular player."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from scipy.signal import butter, sosfilt

from terrain_gym.audio import SAMPLE_RATE
from terrain_gym.audio.samplebank import (
    DEFAULT_NORMAL_FORCE_N,
    DEFAULT_SPEED_MPS,
    GranularPlayer,
    Recording,
    SampleBank,
    bank_signature,
    benchmark_realtime_factor,
)
from terrain_gym.audio.wavio import read_audio

SR = SAMPLE_RATE


def band_noise(seconds: float, lo_hz: float, hi_hz: float, seed: int = 0,
               rate: int = SR, rms: float = 0.1) -> np.ndarray:
    """Band-limited Gaussian noise, float32 ``(n,)``."""
    n = int(round(seconds * rate))
    spec = np.fft.rfft(np.random.default_rng(seed).standard_normal(n))
    f = np.fft.rfftfreq(n, 1.0 / rate)
    spec[(f < lo_hz) | (f > hi_hz)] = 0.0
    x = np.fft.irfft(spec, n)
    return (rms * x / np.sqrt(np.mean(x ** 2))).astype(np.float32)


def memory_bank(terrains: tuple[str, ...] = ("cobble", "carpet", "wood"), seconds: float = 0.5,
                speed: float = 0.5, force: float = 34.0) -> SampleBank:
    recs = {name: [Recording(Path(f"{name}_{i}.wav"),
                             band_noise(seconds, 200 + 300 * t, 4000 + 1000 * t, seed=10 * t + i),
                             speed, force) for i in range(2)]
            for t, name in enumerate(terrains)}
    return SampleBank(recs, SR)


def write(path: Path, data: np.ndarray, rate: int = SR, subtype: str = "PCM_16") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    sf.write(str(path), data, rate, subtype=subtype, format="WAV")
    return path


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.asarray(x, dtype=np.float64) ** 2)))


def centroid(x: np.ndarray) -> float:
    mag = np.abs(np.fft.rfft(x.astype(np.float64)))
    f = np.fft.rfftfreq(x.size, 1.0 / SR)
    return float(np.sum(f * mag) / np.sum(mag))


def controls(n: int, speed: float = 0.5, force: float = 34.0, terrain: int = 4
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.full(n, speed), np.full(n, force), np.full(n, terrain, dtype=np.int64)


def varied_controls(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speed sweeping 0-1.3 m/s (below the silence threshold at times), varying force, and
    terrain changing every 0.15 s among cobble (4), wood (6), carpet (8) and off-course (-1)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / SR
    speed = 0.65 + 0.65 * np.sin(2 * np.pi * 0.9 * t)
    speed[(t > 0.3) & (t < 0.36)] *= -1.0  # reversing: the sign is ignored
    force = 34.0 + 8.0 * np.sin(2 * np.pi * 3.1 * t) + rng.normal(0, 1, n)
    choices = np.array([4, 6, 8, -1, 4, 4, 8])
    terrain = choices[(t / 0.15).astype(int) % choices.size].astype(np.int64)
    return speed, force, terrain


def render_chunks(player: GranularPlayer, sizes: list[int], speed: np.ndarray,
                  force: np.ndarray, terrain: np.ndarray) -> np.ndarray:
    player.reset()
    out, start = [], 0
    for size in sizes:
        stop = min(start + size, speed.size)
        out.append(player.render(start, speed[start:stop], force[start:stop],
                                 terrain[start:stop]))
        start = stop
    assert start == speed.size
    return np.concatenate(out)


# ------------------------------------------------------------------------------ loading


def test_load_any_rate_depth_and_channels(tmp_path: Path) -> None:
    stereo = band_noise(0.5, 100, 6000, seed=1, rate=48_000)
    write(tmp_path / "cobble" / "stereo48k.wav", np.stack([stereo, 0.5 * stereo], axis=1), 48_000)
    write(tmp_path / "wood" / "u8.wav", band_noise(0.5, 100, 6000, seed=2, rms=0.3), SR, "PCM_U8")
    mono16 = band_noise(0.5, 100, 6000, seed=3, rate=16_000)
    write(tmp_path / "carpet" / "mono16k.wav", mono16, 16_000)
    (tmp_path / "carpet" / "notes.txt").write_text("ignored")

    # Accepted, but the upsampled file is silent above its Nyquist frequency: said once.
    with pytest.warns(UserWarning, match=r"1 of 3 recordings are below 44100 Hz \(the lowest: carpet/mono16k.wav at "
                                         r"16000 Hz\); upsampled, each holds nothing above half its rate \(8000 Hz") as said:
        bank = SampleBank.load(tmp_path)
    assert len(said) == 1
    assert bank.sample_rate == SR
    assert bank.terrains == ("cobble", "wood", "carpet")  # TERRAIN_NAMES order
    for terrain in bank.terrains:
        (rec,) = bank.recordings(terrain)
        assert rec.audio.dtype == np.float32 and rec.audio.ndim == 1
        assert rec.audio.size == SR // 2  # 0.5 s at 44.1 kHz, whatever the source rate
        assert rec.speed_mps == DEFAULT_SPEED_MPS == 0.5
        assert rec.normal_force_n == DEFAULT_NORMAL_FORCE_N == 34.0
    # Stereo is downmixed: the mean of x and 0.5 x has 0.75 of x's RMS.
    assert rms(bank.recordings("cobble")[0].audio) == pytest.approx(0.75 * rms(stereo), rel=0.03)
    assert rms(bank.recordings("carpet")[0].audio) == pytest.approx(rms(mono16), rel=0.03)
    assert rms(bank.recordings("wood")[0].audio) == pytest.approx(0.3, rel=0.05)
    # A WAV beside the terrain folders is read by nothing: said, not skipped without a word.
    write(tmp_path / "cobble.wav", stereo, 48_000)
    with pytest.warns(UserWarning) as said:  # beside the 16 kHz file's warning
        assert SampleBank.load(tmp_path).terrains == bank.terrains
    assert [str(w.message).split(": ", 1)[1] for w in said if "top level" in str(w.message)] == [
        ("1 WAV file(s) at its top level are not read (cobble.wav); move each into the folder of its terrain, "
         "<bank>/<terrain>/")]
    write(tmp_path / "wood" / "take2" / "b.WAV", stereo, 48_000)  # one level too deep: said too (any case)
    with pytest.warns(UserWarning) as said:
        assert SampleBank.load(tmp_path).terrains == bank.terrains
    assert any("1 WAV file(s) in folders inside a terrain folder are not read (wood/take2/b.WAV); move each up"
               in str(w.message) for w in said)


def test_names_typed_in_bank_json_match_decomposed_file_names_and_a_byte_order_mark_is_read(tmp_path: Path) -> None:
    import json
    import unicodedata

    decomposed = unicodedata.normalize("NFD", "Küche.wav")  # as macOS stores the name
    write(tmp_path / "wood" / decomposed, band_noise(0.2, 100, 5000), SR)
    entry = {"files": {unicodedata.normalize("NFC", "wood/Küche.wav"): {"speed_mps": 0.8}}}  # as typed
    (tmp_path / "bank.json").write_text(json.dumps(entry, ensure_ascii=False), encoding="utf-8-sig")  # with a BOM
    (rec,) = SampleBank.load(tmp_path).recordings("wood")
    assert rec.speed_mps == 0.8
    twice = {"files": {**entry["files"], decomposed.join(["wood/", ""]): {"speed_mps": 0.5}}}  # both forms typed
    (tmp_path / "bank.json").write_text(json.dumps(twice, ensure_ascii=False), encoding="utf-8")
    with pytest.raises(ValueError, match=r"names the same file as another entry \(the same name in another Unicode"):
        SampleBank.load(tmp_path)
    (tmp_path / "bank.json").unlink()
    write(tmp_path / "wood" / unicodedata.normalize("NFC", "Küche.wav"), band_noise(0.2, 100, 5000), SR)
    with pytest.raises(ValueError, match=r"are one name in two Unicode forms \(composed and decomposed\); rename"):
        SampleBank.load(tmp_path)  # Linux keeps both files: one recording would have been dropped
    (tmp_path / "wood" / decomposed).unlink()
    with pytest.raises(ValueError, match=r"the sample bank folder is empty \(''\)"):
        SampleBank.load("")  # Path("") would be the working folder


def test_integer_samples_a_fractional_rate_and_audio_beyond_full_scale(tmp_path: Path) -> None:
    noise = band_noise(0.2, 100, 5000)
    with pytest.raises(ValueError, match=r"audio must be float samples in \[-1, 1\], got int16; scale integer samples "
                                         r"first \(int16: audio / 32768\)"):
        SampleBank({"wood": [Recording(Path("w.wav"), (noise * 32767).astype(np.int16), 0.5, 34)]})
    for rate in (44100.7, "44100", True, 10):
        with pytest.raises(ValueError, match="sample_rate must be a whole number of Hz"):
            SampleBank({"wood": [Recording(Path("w.wav"), noise, 0.5, 34)]}, sample_rate=rate)
    # A float WAV may hold samples beyond full scale: loaded, and said (a 16-bit render clips them).
    write(tmp_path / "wood" / "loud.wav", noise * 40, SR, "FLOAT")
    write(tmp_path / "wood" / "quiet.wav", noise, SR, "FLOAT")
    with pytest.warns(UserWarning, match=r"1 of 2 recordings go beyond full scale \(the loudest: wood/loud.wav, peak "
                                         r"\+\d+\.\d dBFS\); renders of them clip"):
        bank = SampleBank.load(tmp_path)
    assert np.abs(bank.recordings("wood")[0].audio).max() > 1.0


def test_bank_json_metadata_and_defaults(tmp_path: Path) -> None:
    write(tmp_path / "cobble" / "a.wav", band_noise(0.2, 100, 5000))
    write(tmp_path / "cobble" / "b.wav", band_noise(0.2, 100, 5000, seed=1))
    write(tmp_path / "offroad" / "c.wav", band_noise(0.2, 100, 5000, seed=2))
    (tmp_path / "bank.json").write_text(json.dumps({
        "files": {"cobble/a.wav": {"speed_mps": 0.8, "normal_force_n": 40.0},
                  "offroad/c.wav": {"speed_mps": 1.1}},
        "default_speed_mps": 0.3, "default_normal_force_n": 30.0}))
    bank = SampleBank.load(tmp_path)
    a, b = bank.recordings("cobble")
    (c,) = bank.recordings("offroad")
    assert (a.path.name, a.speed_mps, a.normal_force_n) == ("a.wav", 0.8, 40.0)
    assert (b.speed_mps, b.normal_force_n) == (0.3, 30.0)
    assert (c.speed_mps, c.normal_force_n) == (1.1, 30.0)


def _bad_json(text: str):
    def make(root: Path) -> str:
        write(root / "cobble" / "a.wav", band_noise(0.1, 100, 5000))
        (root / "bank.json").write_text(text)
        return "bank.json"
    return make


def _make_empty(root: Path) -> str:
    root.mkdir(exist_ok=True)
    return str(root)


def _make_unknown_terrain(root: Path) -> str:
    write(root / "cobble" / "a.wav", band_noise(0.1, 100, 5000))
    write(root / "gravel" / "a.wav", band_noise(0.1, 100, 5000))
    return "gravel"


def _make_no_wavs(root: Path) -> str:
    write(root / "cobble" / "a.wav", band_noise(0.1, 100, 5000))
    (root / "wood").mkdir()
    (root / "wood" / "readme.txt").write_text("no audio here")
    return "wood"


def _make_corrupt(root: Path) -> str:
    (root / "cobble").mkdir(parents=True)
    (root / "cobble" / "broken.wav").write_bytes(b"RIFF\x00\x00garbage-not-a-wave-file" * 8)
    return "broken.wav"


def _make_silent(root: Path) -> str:
    write(root / "cobble" / "a.wav", band_noise(0.1, 100, 5000))
    write(root / "cobble" / "quiet.wav", np.zeros(4410, dtype=np.float32))
    return "quiet.wav"


def _make_antiphase(root: Path) -> str:
    write(root / "cobble" / "a.wav", band_noise(0.1, 100, 5000))
    x = band_noise(0.1, 100, 5000, seed=2)
    write(root / "cobble" / "antiphase.wav", np.stack([x, -x], axis=1))  # mixed to mono: 16-bit residue only
    return "antiphase.wav"


def _make_exact_antiphase(root: Path) -> str:
    write(root / "cobble" / "a.wav", band_noise(0.1, 100, 5000))
    x = band_noise(0.1, 100, 5000, seed=2)
    write(root / "cobble" / "exact.wav", np.stack([x, -x], axis=1), subtype="FLOAT")  # mixes to exact zeros
    return "exact.wav"


def _make_truncated(root: Path) -> str:
    write(root / "cobble" / "cut.wav", band_noise(0.5, 100, 5000))
    whole = (root / "cobble" / "cut.wav").read_bytes()
    (root / "cobble" / "cut.wav").write_bytes(whole[: len(whole) // 2])  # was read as half the recording, silently
    return "cut.wav"


def _make_missing(root: Path) -> str:
    return str(root)  # never created


@pytest.mark.parametrize("make, extra", [
    (_make_missing, "does not exist"),
    (_make_empty, "no terrain subfolders"),
    (_make_unknown_terrain, "mowed_grass"),  # the valid names are listed
    (_make_no_wavs, "no .wav files"),
    (_make_corrupt, "not a readable sound file"),
    (_make_truncated, "the file is truncated: its header declares 44,100 bytes of samples, it holds 22,028"),
    (_make_silent, "silent"),
    (_make_antiphase, "channels cancel when averaged to mono"),
    (_make_exact_antiphase, "channels cancel when averaged to mono"),  # not "silent" (0.21.0)
    (_bad_json("{not json"), "not valid JSON"),
    (_bad_json('{"default_speed_mps": -0.5}'), "> 0"),
    (_bad_json('{"default_normal_force_n": 0}'), "> 0"),
    (_bad_json('{"default_speed_mps": NaN}'), "finite"),
    (_bad_json('{"files": {"cobble/a.wav": {"speed_mps": "fast"}}}'), "must be a number"),
    (_bad_json('{"files": {"cobble/a.wav": {"normal_force_n": Infinity}}}'), "finite"),
    (_bad_json('{"files": {"cobble/zzz.wav": {"speed_mps": 0.5}}}'), "cobble/zzz.wav"),
    (_bad_json('{"files": {"cobble/a.wav": {"speed": 0.5}}}'), "unknown keys"),
    (_bad_json('{"default_speed": 0.5}'), "unknown keys"),
    (_bad_json('[1, 2]'), "JSON object"),
], ids=["missing", "empty", "unknown-terrain", "no-wavs", "corrupt", "truncated", "silent", "antiphase", "exact-antiphase",
        "json-syntax",
        "json-neg-speed", "json-zero-force", "json-nan", "json-string", "json-inf",
        "json-no-such-file", "json-bad-entry-key", "json-bad-top-key", "json-not-object"])
def test_bad_banks_fail_naming_the_culprit(tmp_path: Path, make, extra: str) -> None:
    root = tmp_path / "bank"
    culprit = make(root)
    with pytest.raises(ValueError) as info:
        SampleBank.load(root)
    message = str(info.value)
    assert culprit in message and extra in message


def test_bank_constructor_validates() -> None:
    audio = band_noise(0.1, 100, 5000)
    with pytest.raises(ValueError, match="unknown terrain 'gravel'"):
        SampleBank({"gravel": [Recording(Path("a.wav"), audio, 0.5, 34.0)]})
    with pytest.raises(ValueError, match="no recordings"):
        SampleBank({"cobble": []})
    with pytest.raises(ValueError, match="speed_mps"):
        SampleBank({"cobble": [Recording(Path("a.wav"), audio, 0.0, 34.0)]})
    with pytest.raises(ValueError, match="NaN"):
        SampleBank({"cobble": [Recording(Path("a.wav"), audio * np.nan, 0.5, 34.0)]})
    # Three samples would loop into a 14.7 kHz tone; 50 ms is the shortest a bank takes.
    with pytest.raises(ValueError, match=r"a.wav: 3 samples .* too short; a recording must last at least 0.05 s"):
        SampleBank({"cobble": [Recording(Path("a.wav"), audio[:3], 0.5, 34.0)]})
    SampleBank({"cobble": [Recording(Path("a.wav"), audio[: int(0.05 * SR)], 0.5, 34.0)]})
    # Silent audio, which load() refuses in a file (wavio.SILENCE_RMS), is refused in memory too, by terrain and place.
    with pytest.raises(ValueError, match=r"^cobble recording 2 of 2 \(b.wav\): the audio is silent \(RMS below -120 dBFS\)"):
        SampleBank({"cobble": [Recording(Path("a.wav"), audio, 0.5, 34.0),
                               Recording(Path("b.wav"), np.zeros_like(audio), 0.5, 34.0)]})


def test_sound_files_of_other_formats_in_a_terrain_folder_are_said_once(tmp_path: Path) -> None:
    noise = band_noise(0.1, 100, 5000)
    write(tmp_path / "cobble" / "a.wav", noise)
    write(tmp_path / "wood" / "a.wav", noise)
    for name in ("cobble/x.opus", "wood/a.flac", "wood/b.ogg", "wood/c.aiff", "wood/d.FLAC"):
        (tmp_path / name).write_bytes(b"audio in a format the bank does not read")
    (tmp_path / "wood" / "._a.flac").write_bytes(b"macOS's metadata: hidden, not said")
    (tmp_path / "wood" / "notes.txt").write_text("no audio: not said")
    with pytest.warns(UserWarning) as said:  # were passed over without a word
        bank = SampleBank.load(tmp_path)
    assert bank.terrains == ("cobble", "wood") and len(bank.recordings("wood")) == 1
    assert [str(w.message).split(": ", 1)[1] for w in said] == [
        ("5 sound file(s) in its terrain folders are not WAV, so not read (cobble/x.opus, wood/a.flac, wood/b.ogg, ...); "
         "only .wav files are read: convert them to WAV to use them, or move them out of the bank")]
    (tmp_path / "carpet").mkdir()
    (tmp_path / "carpet" / "rug.flac").write_bytes(b"flac")
    with pytest.raises(ValueError, match=r"carpet: terrain folder holds no .wav files \(rug.flac is not WAV: only "
                                         r"\.wav files are read, convert to WAV\); add recordings"):
        SampleBank.load(tmp_path)


def test_the_renderer_refuses_a_bank_at_another_rate_or_without_a_terrain_of_the_course() -> None:
    from terrain_gym.audio.renderer import AcousticRenderer
    from terrain_gym.courses import make_course

    course = make_course([("cobble", 1.0), ("asphalt", 1.0), ("wood", 1.0)], seed=0)
    # Before, both were accepted: 16 kHz grains played 2.76x fast (a 1 kHz tone at 2.8 kHz), and a
    # missing terrain stopped the render when a wheel reached it.
    slow = SampleBank({"cobble": [Recording(Path("a.wav"), band_noise(0.5, 200, 4000, rate=16_000), 0.5, 34.0)]},
                      16_000)
    with pytest.raises(ValueError, match=r"holds 16000 Hz audio and the renderer plays 44100 Hz.*SampleBank.load"):
        AcousticRenderer(make_course([("cobble", 1.0)], seed=0), bank=slow)
    with pytest.raises(ValueError, match="no recordings of asphalt, which the course drives; it has: cobble, wood, carpet"):
        AcousticRenderer(course, bank=memory_bank())
    AcousticRenderer(course, bank=memory_bank(("cobble", "asphalt", "wood")))
    with pytest.raises(ValueError, match="bank must be a SampleBank, e.g. load_bank\\(folder\\).*got str"):
        AcousticRenderer(course, bank="my_bank")


# ------------------------------------------------------------------------------ saving


def test_save_load_round_trip(tmp_path: Path) -> None:
    bank = SampleBank({
        "cobble": [Recording(Path("x.wav"), band_noise(0.3, 100, 5000, seed=1), 0.7, 30.0),
                   Recording(Path("x.wav"), band_noise(0.2, 100, 5000, seed=2), 0.4, 36.0)],
        "carpet": [Recording(Path("/elsewhere/soft.wav"), band_noise(0.25, 100, 9000), 0.5, 34.0)],
    })
    bank.save(tmp_path / "out")
    again = SampleBank.load(tmp_path / "out")
    assert again.terrains == bank.terrains
    for terrain in bank.terrains:
        before, after = bank.recordings(terrain), again.recordings(terrain)
        assert len(before) == len(after)
        for a, b in zip(before, after):
            assert (a.speed_mps, a.normal_force_n) == (b.speed_mps, b.normal_force_n)
            assert a.audio.shape == b.audio.shape
            np.testing.assert_allclose(a.audio, b.audio, atol=1.0 / 32768 + 1e-7)  # 16-bit
    assert sorted(p.name for p in (tmp_path / "out" / "cobble").iterdir()) == ["x.wav", "x_1.wav"]

    with pytest.raises(ValueError, match="not empty"):
        bank.save(tmp_path / "out")
    smaller = SampleBank({"wood": [Recording(Path("w.wav"), band_noise(0.1, 100, 5000), 0.5, 34)]})
    smaller.save(tmp_path / "out", overwrite=True)
    assert SampleBank.load(tmp_path / "out").terrains == ("wood",)
    # A save that fails part-way (a full disk, say) leaves the old bank whole and no staging folder.
    import terrain_gym.audio.samplebank as samplebank

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(samplebank, "write_json", full)  # after every WAV is written
        with pytest.raises(OSError, match="No space left"):
            bank.save(tmp_path / "out", overwrite=True)
    assert SampleBank.load(tmp_path / "out").terrains == ("wood",)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    (tmp_path / "out" / "cobble").write_text("x")  # a file where a terrain folder goes: refused first
    with pytest.raises(ValueError, match="cobble there are files, where the bank's terrain folders go"):
        bank.save(tmp_path / "out", overwrite=True)
    assert SampleBank.load(tmp_path / "out").terrains == ("wood",)
    # A terrain folder that links elsewhere: replacing its WAVs deleted the recordings there.
    (tmp_path / "out" / "cobble").unlink()
    mine = tmp_path / "my_recordings"
    write(mine / "take.wav", band_noise(0.1, 100, 5000))
    (tmp_path / "out" / "cobble").symlink_to(mine, target_is_directory=True)
    with pytest.raises(ValueError, match=r"out: cobble there is a link to another folder \(.*my_recordings\), whose "
                                         r"WAV files saving a bank over it would delete"):
        bank.save(tmp_path / "out", overwrite=True)
    assert [p.name for p in mine.iterdir()] == ["take.wav"]


def test_a_windows_junction_is_refused_as_a_link(tmp_path: Path, monkeypatch) -> None:
    # On Windows a junction (mklink /J, no administrator rights needed) is no symlink to
    # is_symlink(), and saving over it deleted the WAV files of the folder it joins.
    import os

    bank = SampleBank({"wood": [Recording(Path("a.wav"), band_noise(0.1, 100, 5000), 0.5, 34)]})
    joined = tmp_path / "out" / "cobble"
    write(joined / "take.wav", band_noise(0.1, 100, 5000))
    real_lstat = os.lstat

    class Junction:  # what os.lstat gives for a junction on Windows: a reparse point
        def __init__(self, st):
            self._st, self.st_file_attributes = st, 0x10 | 0x400
            self.st_reparse_tag = tag

        def __getattr__(self, name):
            return getattr(self._st, name)

    tag = 0xA0000003  # IO_REPARSE_TAG_MOUNT_POINT
    monkeypatch.setattr(os, "lstat", lambda p, *a, **k: Junction(real_lstat(p, *a, **k))
                        if os.fspath(p) == os.fspath(joined) else real_lstat(p, *a, **k))
    monkeypatch.delattr(Path, "is_junction", raising=False)
    with pytest.raises(ValueError, match=r"out: cobble there is a link to another folder"):
        bank.save(tmp_path / "out", overwrite=True)
    assert [p.name for p in joined.iterdir()] == ["take.wav"]
    # A folder in OneDrive is a reparse point too (Files On-Demand), of a cloud tag: no link, its
    # bank is replaced (before, on Python 3.11 any reparse point was refused as a link).
    tag = 0x9000701A  # IO_REPARSE_TAG_CLOUD_7
    bank.save(tmp_path / "out", overwrite=True)
    assert (tmp_path / "out" / "wood").is_dir() and not joined.exists()


def test_bank_signature_sees_a_recording_replaced_with_its_size_and_modification_time(tmp_path: Path) -> None:
    import os
    import shutil

    SampleBank({"wood": [Recording(Path("w.wav"), band_noise(0.1, 100, 5000, seed=1), 0.5, 34)]}).save(tmp_path / "a")
    SampleBank({"wood": [Recording(Path("w.wav"), band_noise(0.1, 100, 5000, seed=2), 0.5, 34)]}).save(tmp_path / "b")
    before = bank_signature(tmp_path / "a")
    assert bank_signature(tmp_path / "a") == before  # nothing changed
    wav = tmp_path / "a" / "wood" / "w.wav"
    stat = wav.stat()
    shutil.copyfile(tmp_path / "b" / "wood" / "w.wav", wav)  # as `cp -p` does: same size, same mtime
    os.utime(wav, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert wav.stat().st_size == stat.st_size and wav.stat().st_mtime_ns == stat.st_mtime_ns
    assert bank_signature(tmp_path / "a") != before  # the cached bank is not served for other audio


def test_save_sweeps_a_killed_saves_staging_and_finishes_through_ctrl_c(tmp_path: Path) -> None:
    import os
    import signal
    import threading

    from terrain_gym.audio import samplebank

    bank = SampleBank({"wood": [Recording(Path("w.wav"), band_noise(0.1, 100, 5000), 0.5, 34)]})
    dead = tmp_path / ".out.staging-999999999-abcd1234"  # no such process: a save killed mid-way
    alive = tmp_path / f".out.staging-{os.getpid()}-abcd1234"  # a save still running: kept
    other = tmp_path / ".outer.staging-999999999-abcd1234"  # another bank's: kept
    for folder in (dead, alive, other):
        (folder / "wood").mkdir(parents=True)
    bank.save(tmp_path / "out")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["out", alive.name, other.name])

    # Ctrl-C while the new files move in: the move finishes, then the interrupt is raised.
    replace = samplebank.SampleBank._replace

    def interrupted(root, staging):
        os.kill(os.getpid(), signal.SIGINT)
        replace(root, staging)

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signals reach the main thread only")
    smaller = SampleBank({"cobble": [Recording(Path("c.wav"), band_noise(0.2, 100, 5000), 0.5, 34)]})
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(samplebank.SampleBank, "_replace", staticmethod(interrupted))
            with pytest.raises(KeyboardInterrupt):
                smaller.save(tmp_path / "out", overwrite=True)
    finally:
        signal.signal(signal.SIGINT, before)
    assert SampleBank.load(tmp_path / "out").terrains == ("cobble",)


# ------------------------------------------------------------------------------ player


def test_missing_terrain_raises_and_leaves_state() -> None:
    bank = memory_bank(("cobble",))
    with pytest.raises(ValueError, match="no recordings of terrain 'wood'; it has: cobble"):
        bank.recordings("wood")
    with pytest.raises(ValueError, match="choose one of: asphalt"):
        bank.recordings("gravel")
    player = GranularPlayer(bank, seed=0)
    speed, force, _ = controls(4000)
    terrain = np.full(4000, 4, dtype=np.int64)
    terrain[2000:] = 6  # wood
    with pytest.raises(ValueError, match="'wood'; it has: cobble"):
        player.render(0, speed, force, terrain)
    assert player.position == 0  # a failed call changes nothing
    ok = player.render(0, speed, force, np.full(4000, 4, dtype=np.int64))
    assert ok.shape == (4000,) and rms(ok) > 0
    with pytest.raises(ValueError, match="terrain_index must lie in"):
        player.render(4000, speed, force, np.full(4000, 9, dtype=np.int64))
    player.reset()
    with pytest.raises(ValueError, match="terrain_index must lie in"):
        player.render(0, speed, force, np.full(4000, -2, dtype=np.int64))


def test_bad_controls_raise() -> None:
    player = GranularPlayer(memory_bank(), seed=0)
    speed, force, terrain = controls(2000)
    with pytest.raises(ValueError, match="contiguous: expected start_sample=0"):
        player.render(5, speed, force, terrain)
    with pytest.raises(ValueError, match="one length"):
        player.render(0, speed[:-1], force, terrain)
    with pytest.raises(ValueError, match="integer"):
        player.render(0, speed, force, terrain.astype(float))
    bad = speed.copy()
    bad[1500] = np.nan
    with pytest.raises(ValueError, match="finite"):
        player.render(0, bad, force, terrain)
    bad_force = force.copy()
    bad_force[0] = np.inf
    with pytest.raises(ValueError, match="finite"):
        player.render(0, speed, bad_force, terrain)
    player.render(0, speed, force, terrain)
    with pytest.raises(ValueError, match="expected start_sample=2000"):
        player.render(0, speed, force, terrain)
    assert player.render(2000, speed[:0], force[:0], terrain[:0]).shape == (0,)


def test_seed_determinism() -> None:
    bank = memory_bank()
    speed, force, terrain = varied_controls(SR // 2)
    a = GranularPlayer(bank, seed=7).render(0, speed, force, terrain)
    b = GranularPlayer(bank, seed=7).render(0, speed, force, terrain)
    c = GranularPlayer(bank, seed=8).render(0, speed, force, terrain)
    assert a.dtype == np.float32 and a.shape == speed.shape
    assert np.array_equal(a.view(np.uint32), b.view(np.uint32))
    assert not np.allclose(a, c)
    player = GranularPlayer(bank, seed=7)
    player.render(0, speed[:1000], force[:1000], terrain[:1000])
    player.reset()
    again = player.render(0, speed, force, terrain)
    assert np.array_equal(again.view(np.uint32), a.view(np.uint32))


def test_chunked_rendering_is_bit_exact() -> None:
    bank = memory_bank()
    n = int(0.8 * SR)
    speed, force, terrain = varied_controls(n, seed=3)
    player = GranularPlayer(bank, seed=11)
    hop = player.hop_samples
    whole = render_chunks(player, [n], speed, force, terrain)
    assert rms(whole) > 0.01 and np.any(whole == 0.0)  # sound and silent stretches
    rng = np.random.default_rng(0)
    chunkings = {
        "ones-then-rest": [1] * 1500 + [n],
        "prime-7": [7] * (n // 7 + 1),
        "hop": [hop] * (n // hop + 1),
        "hop+1": [hop + 1] * (n // hop + 1),
        "mid-grain": [hop // 2 + 3, 1, 2 * hop - 1] * (n // hop + 1),
        "clips": [int(0.2 * SR)] * 5,
        "random": list(rng.integers(1, 3 * hop, size=n)),
        "random-small": list(rng.integers(1, 200, size=n)),
    }
    for name, sizes in chunkings.items():
        got = render_chunks(player, sizes, speed, force, terrain)
        assert np.array_equal(got.view(np.uint32), whole.view(np.uint32)), name


def test_grains_continue_the_texture() -> None:
    """With no jitter and a constant speed, overlapping grains read the same source positions,
    so a steady sine recording comes out as a steady sine (no restarts, no hop-rate ripple),
    at the recording's pitch times speed / recording speed."""
    n_rec = SR // 2
    sine = (0.5 * np.sin(2 * np.pi * 441.0 * np.arange(n_rec) / SR)).astype(np.float32)
    bank = SampleBank({"wood": [Recording(Path("sine.wav"), sine, 0.5, 34.0)]})
    for speed, pitch in ((0.5, 441.0), (1.0, 882.0), (0.25, 220.5)):
        player = GranularPlayer(bank, seed=1, jitter_s=0.0)
        out = player.render(0, *controls(SR, speed=speed, terrain=6))
        steady = out[player.hop_samples:]
        gain = np.sqrt(speed / 0.5)
        peaks = np.abs(steady[: steady.size // 441 * 441]).reshape(-1, 441).max(axis=1)
        np.testing.assert_allclose(peaks, 0.5 * gain, rtol=0.01)
        spec = np.abs(np.fft.rfft(steady * np.hanning(steady.size)))
        assert np.fft.rfftfreq(steady.size, 1 / SR)[np.argmax(spec)] == pytest.approx(pitch, abs=3)


def test_playback_rate_follows_speed() -> None:
    bank = SampleBank({"cobble": [Recording(Path("n.wav"), band_noise(1.0, 800, 2500), 0.5, 34)]})
    fast = GranularPlayer(bank, seed=2).render(0, *controls(SR, speed=1.0))
    slow = GranularPlayer(bank, seed=2).render(0, *controls(SR, speed=0.25))
    same = GranularPlayer(bank, seed=2).render(0, *controls(SR, speed=0.5))
    assert centroid(fast) > 2.5 * centroid(slow)  # 4x in theory
    assert centroid(same) == pytest.approx(centroid(band_noise(1.0, 800, 2500)), rel=0.1)


def test_faster_playback_folds_nothing_back_below_nyquist() -> None:
    """Played faster than recorded, treble goes beyond Nyquist and must leave, not fold back:
    12-20 kHz played at 2x to 3.8x lands at 24-76 kHz, all of it above 22.05 kHz (before
    0.24.0 it came out at full level, folded into 0.1-11 kHz). What stays under Nyquist
    keeps its level, in every octave of rates."""
    treble, middle = band_noise(1.0, 12_000, 20_000), band_noise(1.0, 1_000, 4_000)
    for name, audio in (("treble", treble), ("middle", middle)):
        bank = SampleBank({"cobble": [Recording(Path("n.wav"), audio, 0.5, 34)]})
        at_own = GranularPlayer(bank, seed=2).render(0, *controls(SR, speed=0.5))
        for speed in (0.6, 1.0, 1.2, 1.9):  # rates 1.2, 2, 2.4, 3.8: three octaves of copies
            out = GranularPlayer(bank, seed=2).render(0, *controls(SR, speed=speed))
            level = rms(out) / rms(at_own) / np.sqrt(speed / 0.5)  # the gain law taken out
            if name == "treble":
                assert level < 0.01, (speed, level)
            else:
                assert level == pytest.approx(1.0, abs=0.05), (speed, level)
    # the copies follow the rate when it changes mid-render, chunk-exactly (see above)
    speed = np.linspace(0.3, 1.9, SR)
    force, terrain = np.full(SR, 34.0), np.full(SR, 4, dtype=np.int64)
    player = GranularPlayer(SampleBank({"cobble": [Recording(Path("n.wav"), treble, 0.5, 34)]}), seed=3)
    whole = render_chunks(player, [SR], speed, force, terrain)
    np.testing.assert_array_equal(render_chunks(player, [997] * (SR // 997) + [SR % 997], speed, force, terrain), whole)
    late = whole[int(0.4 * SR):]  # rate above 1.2x: silent but for the roll-off's edge
    assert rms(late) < 0.01 * rms(whole[: int(0.05 * SR)])


def test_players_of_one_bank_share_its_table() -> None:
    # The environment makes two players at every reset: the bank's copies are made once.
    bank = memory_bank()
    a, b = GranularPlayer(bank, seed=1), GranularPlayer(bank, seed=2)
    assert a._table is b._table and not a._table.flags.writeable
    assert GranularPlayer(bank, seed=1, max_rate=8.0)._table is not a._table  # one more copy, another pad
    assert GranularPlayer(memory_bank(), seed=1)._table is not a._table  # another bank


def test_gain_follows_force_and_speed() -> None:
    bank = SampleBank({"cobble": [Recording(Path("n.wav"), band_noise(1.0, 300, 3000), 0.5, 34)]})
    n = SR

    def play(speed: float, force: float, terrain: int = 4) -> np.ndarray:
        return GranularPlayer(bank, seed=5).render(0, *controls(n, speed, force, terrain))

    base = play(0.5, 34.0)
    heavy = play(0.5, 136.0)
    np.testing.assert_allclose(heavy, 2.0 * base, rtol=1e-5, atol=1e-7)  # sqrt(136 / 34)
    light = play(0.5, 8.5)
    assert rms(light) / rms(base) == pytest.approx(0.5, rel=1e-4)
    fast, slow = play(1.0, 34.0), play(0.25, 34.0)
    assert rms(fast) / rms(slow) == pytest.approx(2.0, rel=0.1)  # sqrt(1.0 / 0.25)
    assert rms(fast) / rms(base) == pytest.approx(np.sqrt(2.0), rel=0.1)
    assert not np.any(play(0.099, 34.0))  # below 0.1 m/s: silent
    assert not np.any(play(0.5, 34.0, terrain=-1))  # off the course
    assert not np.any(play(0.5, 0.0))  # no contact force
    assert np.any(play(0.1, 34.0))


def test_benchmark_helper_runs() -> None:
    factor = benchmark_realtime_factor(seconds=0.2)
    assert np.isfinite(factor) and factor > 0


# From a bank user's review (helper-82, 0.27.0).


@pytest.mark.parametrize("fmt", ["WAV", "RF64", "W64"])
def test_a_truncated_wav_of_any_variant_is_refused(tmp_path, fmt):
    x = (0.1 * np.random.default_rng(0).standard_normal(44100)).astype(np.float32)
    whole = tmp_path / "whole.wav"
    sf.write(whole, x, 44100, format=fmt, subtype="PCM_16")
    assert read_audio(whole).size == 44100  # the whole file reads
    data = whole.read_bytes()
    (tmp_path / "bank" / "cobble").mkdir(parents=True)
    cut = tmp_path / "bank" / "cobble" / "cut.wav"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="the file is truncated: its header declares 88,200 bytes"):
        read_audio(cut)
    with pytest.raises(ValueError, match="cut.wav: the file is truncated"):
        SampleBank.load(tmp_path / "bank")


def _normalised(rate: int) -> np.ndarray:
    """Noise below 15 kHz (a wheel's band), normalised to 0 dBFS as an editor's "normalise" does."""
    sos = butter(4, [200, 15000], btype="band", fs=rate, output="sos")
    x = sosfilt(sos, np.random.default_rng(0).standard_normal(3 * rate))
    return x / np.abs(x).max() * 0.99999


@pytest.mark.parametrize("subtype", ["PCM_16", "PCM_24", "FLOAT"])
def test_a_48k_recording_at_full_scale_is_not_beyond_it(tmp_path, subtype):
    (tmp_path / "cobble").mkdir()
    sf.write(tmp_path / "cobble" / "normalised.wav", _normalised(48000), 48000, subtype=subtype)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning fails
        bank = SampleBank.load(tmp_path)
    assert bank.terrains == ("cobble",)


def test_a_48k_float_recording_beyond_full_scale_is_still_said(tmp_path):
    (tmp_path / "cobble").mkdir()
    sf.write(tmp_path / "cobble" / "loud.wav", 2 * _normalised(48000), 48000, subtype="FLOAT")
    with pytest.warns(UserWarning, match=r"1 of 1 recordings go beyond full scale \(the loudest: cobble/loud.wav, "
                                         r"peak \+6\.0 dBFS\)"):
        SampleBank.load(tmp_path)


def _one_file_bank(tmp_path):
    (tmp_path / "cobble").mkdir()
    sf.write(tmp_path / "cobble" / "a.wav", (0.1 * np.random.default_rng(0).standard_normal(44100)).astype(np.float32),
             44100)
    return tmp_path


@pytest.mark.parametrize("name", ["Bank.json", "bank.JSON", "banks.json"])
def test_a_misnamed_bank_json_is_said(tmp_path, name):
    (_one_file_bank(tmp_path) / name).write_text(json.dumps({"default_speed_mps": 0.2}))
    if name != "banks.json" and (tmp_path / "bank.json").exists():
        pytest.skip("a case-insensitive disk (macOS, Windows) reads it as bank.json, rightly")
    with pytest.warns(UserWarning, match=rf"{name} at its top level is not read: only bank.json gives the "
                                         r"recordings' speeds and forces \(else 0.5 m/s, 34 N\); rename it to bank.json"):
        bank = SampleBank.load(tmp_path)
    assert bank.recordings("cobble")[0].speed_mps == 0.5


def test_a_bank_json_folder_is_named_as_such(tmp_path):
    (_one_file_bank(tmp_path) / "bank.json").mkdir()
    with pytest.raises(ValueError, match=r"bank.json: is a folder; the bank's metadata is a JSON file"):
        SampleBank.load(tmp_path)


def test_a_folder_mistaken_for_a_bank_is_named_for_what_it_is(tmp_path):
    """A dataset's folder as the bank drew "rename manifest.json to bank.json" and "rename
    'episodes' to a terrain"; the folder above a bank "rename 'my_bank' to a terrain"; one
    terrain's folder, or its WAV files straight in the folder, "create terrain subfolders"."""
    (tmp_path / "outer" / "my_bank").mkdir(parents=True)
    bank = _one_file_bank(tmp_path / "outer" / "my_bank")
    with pytest.raises(ValueError, match=r"has no terrain subfolders, but '.*my_bank' has: give that folder as the bank"):
        SampleBank.load(tmp_path / "outer")
    with pytest.raises(ValueError, match=r"cobble' is one terrain's folder \(cobble/\*\.wav\); give the bank folder "
                                         r"that holds it, '.*my_bank'"):
        SampleBank.load(bank / "cobble")
    flat = tmp_path / "flat"
    flat.mkdir()
    write(flat / "a.wav", band_noise(0.1, 100, 5000))
    with pytest.raises(ValueError, match=r"its WAV files must lie in a subfolder named after their terrain"):
        SampleBank.load(flat)
    data = tmp_path / "data"
    (data / "shards").mkdir(parents=True)
    (data / "episodes").mkdir()
    (data / "manifest.json").write_text("{}")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "manifest.json ... rename it to bank.json" first
        with pytest.raises(ValueError, match=r"is a generated dataset \(manifest.json, shards/\), not a sample bank"):
            SampleBank.load(data)
    assert SampleBank.load(bank).terrains == ("cobble",)  # a bank is read as before


def test_a_files_entry_at_the_top_of_bank_json_is_shown_where_it_goes(tmp_path):
    (_one_file_bank(tmp_path) / "bank.json").write_text(json.dumps({"cobble/a.wav": {"speed_mps": 0.3}}))
    with pytest.raises(ValueError, match=r"unknown keys \['cobble/a.wav'\]; allowed: files, default_speed_mps, "
                                         r"default_normal_force_n; a file's entry goes under 'files': "
                                         r"\{\"files\": \{\"cobble/a.wav\": \{\"speed_mps\""):
        SampleBank.load(tmp_path)
