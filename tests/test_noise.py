"""Ambient noise: stand-in character, DEMAND loading, looping segments, SNR mixing, the sampler."""

from __future__ import annotations

import dataclasses
import math
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from scipy import signal as sps

from terrain_gym.audio import SAMPLE_RATE
from terrain_gym.audio.clips import record_terrain
from terrain_gym.audio.noise import (
    DEMAND_CATEGORIES,
    DEMAND_RECORDINGS,
    NOISE_CATEGORIES,
    SPECTRAL_CHECKS,
    NoiseAwareSampler,
    NoiseBank,
    NoiseDraw,
    NOISE_BANDS_HZ,
    SpectralCheck,
    band_snr_db,
    check_demand_covers,
    demand_checksums,
    load_demand,
    measure_snr_db,
    mix_at_snr,
    modulation_index,
    power_fraction_below,
    spectral_centroid_hz,
    spectral_slope_db_per_octave,
    synthesize,
)
from terrain_gym.cli import main
from terrain_gym.fileio import sha256_of

FS = SAMPLE_RATE
CHECK_SECONDS = 4.0  # SPECTRAL_CHECKS are documented for clips of >= 4 s
SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def stand_ins() -> dict[tuple[str, int], np.ndarray]:
    """Every category's stand-in for three seeds, rendered once for the module."""
    return {(c, s): synthesize(c, int(CHECK_SECONDS * FS), np.random.default_rng(s))
            for c in NOISE_CATEGORIES for s in SEEDS}


def wheel_like(n: int, rng: np.random.Generator) -> np.ndarray:
    """A stand-in for a wheel-terrain clip: band-passed noise plus a motor tone."""
    sos = sps.butter(2, [300.0, 3000.0], btype="bandpass", fs=FS, output="sos")
    t = np.arange(n) / FS
    x = sps.sosfilt(sos, rng.standard_normal(n)) + 0.3 * np.sin(2 * np.pi * 180.0 * t)
    return (0.05 * x / np.sqrt(np.mean(x ** 2))).astype(np.float32)


def power_law_noise(n: int, exponent: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian noise with PSD proportional to f^-exponent (independent of the module)."""
    f = np.fft.rfftfreq(n, 1.0 / FS)
    amp = np.zeros_like(f)
    amp[1:] = f[1:] ** (-exponent / 2.0)
    spec = (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size)) * amp
    return np.fft.irfft(spec, n)


# ------------------------------------------------------------------------------------------
# Constants
# ------------------------------------------------------------------------------------------

def test_categories_and_demand_map() -> None:
    assert NOISE_CATEGORIES == ("white", "domestic", "nature", "office", "public", "street",
                                "transportation")
    assert set(DEMAND_CATEGORIES) == set(NOISE_CATEGORIES)
    assert DEMAND_CATEGORIES["white"] == ()
    assert DEMAND_CATEGORIES["public"] == ("PCAFETER", "PRESTO", "PSTATION")
    assert DEMAND_CATEGORIES["transportation"] == ("TBUS", "TCAR", "TMETRO")
    assert len(DEMAND_RECORDINGS) == len(set(DEMAND_RECORDINGS)) == 18
    for cat, names in DEMAND_CATEGORIES.items():  # DEMAND names start with the category letter
        assert all(n[0] == cat[0].upper() for n in names)
    assert set(SPECTRAL_CHECKS) == set(NOISE_CATEGORIES)
    with pytest.raises(dataclasses.FrozenInstanceError):
        SPECTRAL_CHECKS["white"].centroid_hz = (0.0, 1.0)  # type: ignore[misc]


# ------------------------------------------------------------------------------------------
# Measures
# ------------------------------------------------------------------------------------------

def test_measures_on_known_spectra() -> None:
    rng = np.random.default_rng(3)
    n = 4 * FS
    for exponent, slope in ((0.0, 0.0), (1.0, -3.01), (2.0, -6.02)):
        measured = spectral_slope_db_per_octave(power_law_noise(n, exponent, rng), FS)
        assert measured == pytest.approx(slope, abs=0.3), (exponent, measured)
    tone = np.sin(2 * np.pi * 1000.0 * np.arange(n) / FS)
    assert spectral_centroid_hz(tone, FS) == pytest.approx(1000.0, rel=0.02)
    assert spectral_centroid_hz(rng.standard_normal(n), FS) == pytest.approx(FS / 4, rel=0.02)
    assert power_fraction_below(tone, FS, 1500.0) > 0.99
    with pytest.raises(ValueError, match="f_lo"):
        spectral_slope_db_per_octave(tone, FS, f_lo=100.0, f_hi=30_000.0)
    with pytest.raises(ValueError, match="256 samples"):
        spectral_centroid_hz(np.ones(10), FS)


# ------------------------------------------------------------------------------------------
# Synthetic stand-ins
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("category", NOISE_CATEGORIES)
def test_stand_in_meets_its_spectral_check(category: str, stand_ins) -> None:
    check = SPECTRAL_CHECKS[category]
    assert isinstance(check, SpectralCheck) and check.reason
    for seed in SEEDS:
        x = stand_ins[(category, seed)]
        assert x.dtype == np.float32 and x.shape == (int(CHECK_SECONDS * FS),)
        assert np.all(np.isfinite(x))
        assert float(np.sqrt(np.mean(x.astype(np.float64) ** 2))) == pytest.approx(0.1, rel=1e-4)
        assert check.violations(x, FS) == [], (category, seed)


def test_spectral_checks_separate_the_categories(stand_ins) -> None:
    """The ranges mean something: each white-noise clip fails every coloured check, every
    other category fails the nature check, and wind and engine are told apart by their slope."""
    white = stand_ins[("white", 0)]
    for cat in NOISE_CATEGORIES[1:]:
        assert SPECTRAL_CHECKS[cat].violations(white, FS), cat
    for cat in NOISE_CATEGORIES:
        if cat != "nature":
            assert SPECTRAL_CHECKS["nature"].violations(stand_ins[(cat, 0)], FS), cat
    assert SPECTRAL_CHECKS["transportation"].violations(stand_ins[("public", 0)], FS)
    assert SPECTRAL_CHECKS["transportation"].violations(stand_ins[("nature", 0)], FS)


@pytest.mark.parametrize("category", ["street", "transportation"])
def test_rumble_categories_are_mostly_below_1khz(category: str, stand_ins) -> None:
    for seed in SEEDS:
        assert power_fraction_below(stand_ins[(category, seed)], FS, 1000.0) > 0.7


def test_nature_power_is_wind_with_quiet_water_and_birds_above_it(stand_ins) -> None:
    """The paper's least damaging category lies mostly in the low frequencies (section 5.4);
    the stream and the birds are still there, 20-35 dB down, in the wheels' band."""
    for seed in SEEDS:
        x = stand_ins[("nature", seed)]
        assert power_fraction_below(x, FS, 500.0) > 0.99
        above_1k = 1.0 - power_fraction_below(x, FS, 1000.0)
        assert 10 ** -3.5 < above_1k < 10 ** -2.0, above_1k


def test_public_babble_is_modulated_at_syllable_rate(stand_ins) -> None:
    for seed in SEEDS:
        public = stand_ins[("public", seed)]
        white = stand_ins[("white", seed)]
        m_public = modulation_index(public, FS, (3.0, 6.0))
        m_white = modulation_index(white, FS, (3.0, 6.0))
        assert m_white < 0.03
        assert m_public > 0.15 and m_public > 10 * m_white
        # the modulation peaks at the syllable rate, not at faster rates
        assert m_public > 2 * modulation_index(public, FS, (15.0, 30.0))


def test_nature_wind_gusts_and_transportation_engine_lines(stand_ins) -> None:
    """Temporal/structural character beyond the averages: nature's low band swells slowly
    (gusts), transportation shows harmonic lines in 30-400 Hz."""
    sos = sps.butter(4, 300.0, fs=FS, output="sos")
    for seed in SEEDS:
        wind = sps.sosfilt(sos, stand_ins[("nature", seed)].astype(np.float64))
        assert modulation_index(wind, FS, (0.25, 1.0), frame_s=0.05) > 0.2
        # 0.5 s periodogram (the engine speed is nearly steady over it): a firing harmonic
        # stands far above the local (median-filtered) rumble continuum; Gaussian noise gives
        # a peak-to-median ratio of about 7 (chi-square with 2 degrees of freedom, ~120 bins)
        f, p = sps.periodogram(stand_ins[("transportation", seed)][: FS // 2], FS, window="hann")
        band = (f > 40) & (f < 300)
        assert np.max(p[band] / sps.medfilt(p, 31)[band]) > 18


def test_same_seed_same_samples_other_seed_differs() -> None:
    for cat in NOISE_CATEGORIES:
        a = synthesize(cat, FS // 2, np.random.default_rng(11))
        b = synthesize(cat, FS // 2, np.random.default_rng(11))
        c = synthesize(cat, FS // 2, np.random.default_rng(12))
        np.testing.assert_array_equal(a, b)
        assert not np.allclose(a, c)




def test_synthesize_odd_lengths_rates_and_bad_inputs() -> None:
    rng = np.random.default_rng(0)
    for n in (1, 100, 3001):
        x = synthesize("public", n, rng)
        assert x.shape == (n,) and x.dtype == np.float32
    x = synthesize("nature", 16_000, rng, sample_rate=16_000)
    assert float(np.sqrt(np.mean(x.astype(np.float64) ** 2))) == pytest.approx(0.1, rel=1e-4)
    with pytest.raises(ValueError, match="allowed: white, domestic"):
        synthesize("jungle", 100, rng)
    with pytest.raises(ValueError, match="positive integer"):
        synthesize("white", 0, rng)
    with pytest.raises(ValueError, match=r"numpy\.random\.Generator"):
        synthesize("white", 100, 42)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="sample_rate"):
        synthesize("white", 100, rng, sample_rate=4000)


# ------------------------------------------------------------------------------------------
# SNR mixing
# ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def short_bank() -> NoiseBank:
    return NoiseBank.synthetic(np.random.default_rng(5), seconds=1.0)


@pytest.mark.parametrize("category", NOISE_CATEGORIES)
def test_mix_at_snr_is_exact(category: str, short_bank: NoiseBank) -> None:
    rng = np.random.default_rng(NOISE_CATEGORIES.index(category))
    n = int(0.2 * FS)
    clip = wheel_like(n, rng)
    for snr in (-10.0, -5.0, 0.0, 10.0, 20.0, 30.0):
        noise = short_bank.segment(category, n, rng)
        mixture, scaled = mix_at_snr(clip, noise, snr)
        assert mixture.dtype == np.float32 and scaled.dtype == np.float32
        assert mixture.shape == scaled.shape == (n,)
        assert abs(measure_snr_db(clip, scaled) - snr) < 0.1
        # what was actually added, after the float32 cast, is at the SNR too
        residual = mixture.astype(np.float64) - clip.astype(np.float64)
        assert abs(measure_snr_db(clip, residual) - snr) < 0.1
        # the scaled noise is the given noise times a positive constant
        k = float(np.dot(scaled, noise) / np.dot(noise, noise))
        np.testing.assert_allclose(scaled, k * noise, rtol=1e-5, atol=1e-7)


def test_band_snr_is_the_snr_measured_in_each_band_after_mixing(short_bank: NoiseBank) -> None:
    rng = np.random.default_rng(3)
    n = 2 * FS
    clip = wheel_like(n, rng)
    for category in ("white", "street", "transportation"):
        noise = short_bank.segment(category, n, rng)
        for snr in (0.0, -10.0):
            got = band_snr_db(clip, noise, snr)
            _, scaled = mix_at_snr(clip, noise, snr)
            # Measured directly: the power of the clip and of the noise as added, band-passed.
            for (lo, hi), value in zip(NOISE_BANDS_HZ, got):
                sos = sps.butter(8, [lo, min(hi, 0.499 * FS)], btype="bandpass", fs=FS, output="sos")
                measured = measure_snr_db(sps.sosfilt(sos, clip), sps.sosfilt(sos, scaled.astype(np.float64)))
                assert abs(value - measured) < 1.5, (category, snr, lo, hi, value, measured)
        # The whole-spectrum SNR shifts every band alike.
        np.testing.assert_allclose(band_snr_db(clip, noise, -10.0), np.array(band_snr_db(clip, noise, 0.0)) - 10.0)
    # White noise against white noise: 0 dB in every band; low-passed noise spares the top bands.
    white = rng.standard_normal(n)
    assert np.allclose(band_snr_db(white, rng.standard_normal(n)), 0.0, atol=0.5)
    low = sps.sosfilt(sps.butter(8, 400.0, fs=FS, output="sos"), rng.standard_normal(n))
    snrs = band_snr_db(white, low)
    assert snrs[0] < -10.0 and min(snrs[2:]) > 40.0
    with pytest.raises(ValueError, match="a band must be"):
        band_snr_db(white, low, bands=[(500.0, 100.0)])


def test_mix_clean_and_measure_edge_cases() -> None:
    rng = np.random.default_rng(0)
    clip = wheel_like(1000, rng)
    noise = rng.standard_normal(1000)
    for clean in (None, math.inf):
        mixture, scaled = mix_at_snr(clip, noise, clean)
        np.testing.assert_array_equal(mixture, clip)
        assert not np.any(scaled)
    assert measure_snr_db(clip, np.zeros(1000)) == math.inf
    assert measure_snr_db(np.zeros(1000), noise) == -math.inf
    assert measure_snr_db(np.ones(10), 0.1 * np.ones(10)) == pytest.approx(20.0)


@pytest.mark.parametrize(("signal", "noise", "snr", "message"), [
    (np.ones(100), np.ones(99), 0.0, "same shape"),
    (np.ones(100), np.ones(100), float("nan"), "finite number"),
    (np.ones(100), np.ones(100), -math.inf, "finite number"),
    (np.ones(100), np.ones(100), "10", "finite number"),
    (np.zeros(100), np.ones(100), 0.0, "signal is silent"),
    (np.ones(100), np.zeros(100), 0.0, "noise is silent.*snr_db=None"),
    (np.full(100, np.nan), np.ones(100), 0.0, "NaN"),
    (np.ones(0), np.ones(0), 0.0, "empty"),
    (np.ones(100), np.ones(100), 1e6, r"beyond \+-200 dB"),  # it overflowed
    (np.ones(100), np.ones(100), -500.0, r"beyond \+-200 dB"),  # a mix of pure noise, 10^25 times louder
])
def test_mix_at_snr_rejects_bad_inputs(signal, noise, snr, message) -> None:
    with pytest.raises(ValueError, match=message):
        mix_at_snr(signal, noise, snr)


# ------------------------------------------------------------------------------------------
# Noise bank
# ------------------------------------------------------------------------------------------

def test_segment_loops_a_short_recording() -> None:
    rec = (np.sin(np.arange(100) * 0.37) + np.arange(100) / 100.0).astype(np.float32)  # distinct
    bank = NoiseBank({"office": [rec]})
    rng = np.random.default_rng(0)
    starts = set()
    for _ in range(20):
        seg = bank.segment("office", 350, rng)
        assert seg.shape == (350,) and seg.dtype == np.float32
        start = int(np.flatnonzero(rec == seg[0])[0])
        starts.add(start)
        np.testing.assert_array_equal(seg, rec[(start + np.arange(350)) % 100])
        np.testing.assert_array_equal(seg[100:200], seg[:100])  # the recording repeats
    assert len(starts) > 5  # random start points differ between draws


def test_segment_of_a_long_recording_is_a_contiguous_slice() -> None:
    rec = np.linspace(-1.0, 1.0, 1000, dtype=np.float32)
    other = np.linspace(2.0, 3.0, 500, dtype=np.float32)
    bank = NoiseBank({"street": [rec, other]})
    rng = np.random.default_rng(1)
    used = set()
    for _ in range(30):
        seg = bank.segment("street", 300, rng)
        src = rec if seg[0] < 1.5 else other
        used.add(src.size)
        start = int(np.argmin(np.abs(src - seg[0])))
        assert start + 300 <= src.size  # no wrap-around when the recording is long enough
        np.testing.assert_array_equal(seg, src[start:start + 300])
    assert used == {1000, 500}  # both recordings get chosen


def test_bank_errors_and_laziness() -> None:
    bank = NoiseBank({"office": [np.ones(10)]})
    with pytest.raises(ValueError, match="allowed: white, domestic, nature"):
        bank.segment("forest", 10, np.random.default_rng(0))
    with pytest.raises(ValueError, match="holds no 'street' noise; it holds: office"):
        bank.segment("street", 10, np.random.default_rng(0))
    with pytest.raises(ValueError, match="holds no 'street' noise; it holds: nothing .*NoiseBank.synthetic"):
        NoiseBank({}).segment("street", 10, np.random.default_rng(0))
    with pytest.raises(ValueError, match="allowed"):
        NoiseBank({"forest": [np.ones(10)]})
    a = NoiseBank.synthetic(np.random.default_rng(9), seconds=0.5)
    b = NoiseBank.synthetic(np.random.default_rng(9), seconds=0.5)
    assert a.categories == NOISE_CATEGORIES
    assert set(a.sources.values()) == {"synthetic"}
    assert a._pending  # nothing synthesised before first use
    sa = a.recordings("street")[0]
    b.recordings("office")
    sb = b.recordings("street")[0]  # order of first use does not change the content
    np.testing.assert_array_equal(sa, sb)
    assert sa.shape == (FS // 2,)


# ------------------------------------------------------------------------------------------
# DEMAND loading
# ------------------------------------------------------------------------------------------

def write(path: Path, seconds: float, rate: int, channels: int, amp: float,
          freq: float = 440.0) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    t = np.arange(int(seconds * rate)) / rate
    x = amp * np.sin(2 * np.pi * freq * t)
    data = np.stack([x] * channels, axis=1) if channels > 1 else x
    sf.write(str(path), data, rate, subtype="PCM_16")


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x.astype(np.float64) ** 2)))


def test_load_demand_all_layouts(tmp_path: Path) -> None:
    d = tmp_path / "demand"
    n_out = int(0.25 * FS)
    # per-recording folders (one file per channel), 16 kHz mono; ch01 is wanted, not ch02
    write(d / "DKITCHEN" / "ch01.wav", 0.25, 16_000, 1, 0.5)
    write(d / "DKITCHEN" / "ch02.wav", 0.25, 16_000, 1, 0.1)
    # no ch01 in the folder: first *.wav, 48 kHz stereo
    write(d / "DLIVING" / "ch05.wav", 0.25, 48_000, 2, 0.3)
    write(d / "DLIVING" / "ch07.wav", 0.25, 48_000, 2, 0.1)
    # zip-style nesting, 48 kHz
    write(d / "NRIVER_48k" / "NRIVER" / "ch01.wav", 0.25, 48_000, 1, 0.4)
    # flat files: NAME.wav (16 kHz stereo) and NAME_ch01.wav (48 kHz mono) beside NAME_ch02.wav
    write(d / "TBUS.wav", 0.25, 16_000, 2, 0.2)
    write(d / "TCAR_ch01.wav", 0.25, 48_000, 1, 0.6)
    write(d / "TCAR_ch02.wav", 0.25, 48_000, 1, 0.05)
    (d / "README.txt").write_text("not audio")
    got = load_demand(d)
    assert list(got) == ["domestic", "nature", "transportation"]
    assert [len(got[c]) for c in got] == [2, 1, 2]
    for recs in got.values():
        for r in recs:
            assert r.dtype == np.float32 and r.ndim == 1
            assert abs(r.size - n_out) <= 1  # resampled to 44.1 kHz
    amp_rms = [rms(r) * math.sqrt(2) for c in got for r in got[c]]
    np.testing.assert_allclose(amp_rms, [0.5, 0.3, 0.4, 0.2, 0.6], rtol=0.05)
    # another channel, and trimming
    ch02 = load_demand(d, channel="ch02", max_seconds=0.1)
    assert rms(ch02["domestic"][0]) * math.sqrt(2) == pytest.approx(0.1, rel=0.05)
    assert ch02["domestic"][0].size == int(0.1 * FS)
    whole = load_demand(d, channel="ch02")["domestic"][0]  # only the kept part is resampled, to the same samples
    np.testing.assert_array_equal(ch02["domestic"][0], whole[: int(0.1 * FS)])
    # another output rate
    assert abs(load_demand(d, sample_rate=16_000)["nature"][0].size - 4000) <= 1


def test_load_demand_errors(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match=r"empty.*DKITCHEN.*TMETRO"):
        load_demand(empty)
    other = tmp_path / "other"
    write(other / "birds.wav", 0.1, 16_000, 1, 0.5)
    write(other / "KITCHEN" / "ch01.wav", 0.1, 16_000, 1, 0.5)
    with pytest.raises(ValueError, match=r"other.*expected.*DKITCHEN.*; named after none: "
                                         r"KITCHEN/ \(did you mean DKITCHEN\?\), birds\.wav$"):
        load_demand(other)
    with pytest.raises(ValueError, match=r"missing.*does not exist.*DKITCHEN"):
        load_demand(tmp_path / "missing")
    tiny = tmp_path / "tiny"  # ten samples, looped, would be a 4.4 kHz tone
    write(tiny / "STRAFFIC" / "ch01.wav", 10 / 48_000, 48_000, 1, 0.5)
    with pytest.raises(ValueError, match=r"STRAFFIC.ch01\.wav: 0.000 s is too short for a DEMAND recording"):
        load_demand(tiny)
    with pytest.raises(ValueError, match=r"too short for a DEMAND recording"):
        load_demand(tiny, max_seconds=0.05)  # the whole file's length, not the part kept
    late = tmp_path / "late"  # NaN after the first 50 ms: the checks read the whole file, not the part kept
    samples = 0.5 * np.sin(np.arange(24_000) * 0.3)
    samples[12_000] = np.nan
    (late / "STRAFFIC").mkdir(parents=True)
    sf.write(str(late / "STRAFFIC" / "ch01.wav"), samples, 48_000, subtype="FLOAT")
    with pytest.raises(ValueError, match=r"STRAFFIC.ch01\.wav: the file contains NaN"):
        load_demand(late, max_seconds=0.05)
    corrupt = tmp_path / "corrupt"
    (corrupt / "PCAFETER").mkdir(parents=True)
    (corrupt / "PCAFETER" / "ch01.wav").write_bytes(b"RIFF\x00\x00garbage" * 10)
    with pytest.raises(ValueError, match=r"PCAFETER.ch01\.wav"):
        load_demand(corrupt)


def test_demand_files_named_after_no_recording_are_warned_about(tmp_path: Path) -> None:
    """A misspelt name was passed over without a word (only demand_sha256 showed it): each file or
    folder of WAVs that no DEMAND name matches is named, with the nearest DEMAND name."""
    d = tmp_path / "d"
    write(d / "STRAFFIC" / "ch01.wav", 0.3, 16_000, 1, 0.5)
    write(d / "STRAFFIC" / "ch02.wav", 0.3, 16_000, 1, 0.5)  # another channel: not named
    write(d / "DKITCHEN_16k" / "DKITCHEN" / "ch01.wav", 0.3, 16_000, 1, 0.5)  # nested: found
    write(d / "DLIVNG.wav", 0.3, 16_000, 1, 0.5)
    write(d / "OFICE" / "ch01.wav", 0.3, 16_000, 1, 0.5)
    write(d / "flat" / "TBUS.wav", 0.3, 16_000, 1, 0.5)
    write(d / "flat" / "TCR_ch01.wav", 0.3, 16_000, 1, 0.5)
    write(d / "DEMAND_16k" / "NRIVR" / "ch01.wav", 0.3, 16_000, 1, 0.5)
    write(d / "._TMETRO.wav", 0.3, 16_000, 1, 0.5)  # macOS's resource fork: hidden, not named
    write(d / "zzz.wav", 0.3, 16_000, 1, 0.5)
    with pytest.warns(UserWarning, match=r"DEMAND folder .*d: (.*) are named after no DEMAND recording, so not "
                                         r"read; rename each to a DEMAND name \(DKITCHEN, .*TMETRO\)") as caught:
        got = load_demand(d)
    assert sorted(got) == ["domestic", "street", "transportation"]
    listed = str(caught[0].message).split(": ", 1)[1].split(" are named")[0]
    assert listed == ("DLIVNG.wav (did you mean DLIVING?), DEMAND_16k/NRIVR/ (did you mean NRIVER?), "
                      "flat/TCR_ch01.wav (did you mean TCAR?), OFICE/ (did you mean OOFFICE?), zzz.wav")
    for name in ("DLIVNG.wav", "flat/TCR_ch01.wav", "zzz.wav"):
        (d / name).unlink()
    for name in ("OFICE", "DEMAND_16k"):
        shutil.rmtree(d / name)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a folder of DEMAND's names alone: no warning
        assert sorted(load_demand(d)) == ["domestic", "street", "transportation"]


def test_demand_sound_files_that_are_not_wav_are_named(tmp_path: Path) -> None:
    # Only WAVs are read; a DKITCHEN.flac was passed over without a word (0.28.0).
    import soundfile as sf

    d = tmp_path / "d"
    write(d / "STRAFFIC" / "ch01.wav", 0.3, 16_000, 1, 0.5)
    d.joinpath("DKITCHEN").mkdir()
    sf.write(str(d / "DKITCHEN" / "ch01.flac"), np.zeros(4_800, dtype=np.float32), 16_000)
    with pytest.warns(UserWarning, match=r"DEMAND folder .*d: DKITCHEN/ch01\.flac is not WAV, so not read \(only "
                                         r"\.wav files are\); convert to WAV to use it"):
        assert sorted(load_demand(d)) == ["street"]
    # A copy of a recording read from its WAV loses nothing: no warning.
    sf.write(str(d / "STRAFFIC" / "ch02.flac"), np.zeros(4_800, dtype=np.float32), 16_000)
    with pytest.warns(UserWarning) as caught:
        load_demand(d)
    assert [str(w.message) for w in caught if "STRAFFIC" in str(w.message)] == []
    shutil.rmtree(d / "STRAFFIC")
    with pytest.raises(ValueError, match=r"no DEMAND recordings in .*; not WAV files, which alone are read: "
                                         r"DKITCHEN/ch01\.flac"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        load_demand(d)


def test_a_demand_folder_without_the_category_is_refused_by_the_option_that_named_it(tmp_path: Path) -> None:
    write(tmp_path / "d" / "STRAFFIC" / "ch01.wav", 0.3, 16_000, 1, 0.5)
    check_demand_covers(tmp_path / "d", "street")
    check_demand_covers(tmp_path / "d", "white")  # DEMAND has no white: the stand-in is the only one
    with pytest.raises(ValueError, match=r"^--demand .*d holds no office recording \(OOFFICE, OHALLWAY, OMEETING\), "
                                         "so its noise would be the synthetic stand-in; add one, or drop --demand"):
        check_demand_covers(tmp_path / "d", "office")
    bank = NoiseBank.create(np.random.default_rng(0), 0.5, tmp_path / "d")
    check_demand_covers(tmp_path / "d", "street", bank=bank)  # the bank's sources answer
    with pytest.raises(ValueError, match=r"^demand=.*d holds no office recording .*; add one, or drop demand= to"):
        check_demand_covers(tmp_path / "d", "office", option="demand=", bank=bank)


def test_bank_from_demand_falls_back_to_synthetic(tmp_path: Path) -> None:
    write(tmp_path / "d" / "OOFFICE" / "ch01.wav", 0.3, 16_000, 1, 0.5)
    write(tmp_path / "d" / "OMEETING.wav", 0.3, 48_000, 2, 0.2)
    bank = NoiseBank.from_demand(tmp_path / "d", np.random.default_rng(0), synthetic_seconds=0.5)
    assert bank.categories == NOISE_CATEGORIES
    assert bank.sources["office"] == "demand"
    assert bank.recording_names["office"] == ("OOFFICE", "OMEETING")
    assert all(bank.sources[c] == "synthetic" for c in NOISE_CATEGORIES if c != "office")
    seg = bank.segment("office", FS, np.random.default_rng(1))  # longer than 0.3 s: loops
    assert seg.shape == (FS,)
    assert bank.segment("white", 100, np.random.default_rng(1)).shape == (100,)


def test_bank_create_is_synthetic_or_demand_and_says_which(tmp_path: Path) -> None:
    plain = NoiseBank.create(np.random.default_rng(0), 0.5)
    assert plain.describe() == ", ".join(f"{c} synthetic" for c in NOISE_CATEGORIES)
    write(tmp_path / "d" / "OOFFICE" / "ch01.wav", 0.3, 16_000, 1, 0.5)
    write(tmp_path / "d" / "OMEETING.wav", 0.3, 48_000, 2, 0.2)
    bank = NoiseBank.create(np.random.default_rng(0), 0.5, tmp_path / "d")
    assert bank.sources["office"] == "demand" and bank.sources["white"] == "synthetic"
    assert "office demand (OOFFICE, OMEETING)" in bank.describe()
    assert "white synthetic" in bank.describe()
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no DEMAND recordings"):
        NoiseBank.create(np.random.default_rng(0), 0.5, tmp_path / "empty")


def test_cached_demand_banks_share_read_only_recordings(tmp_path: Path) -> None:
    write(tmp_path / "d" / "OOFFICE" / "ch01.wav", 0.3, 16_000, 1, 0.5)
    first, second = (NoiseBank.create(np.random.default_rng(k), 0.5, tmp_path / "d", cache=True) for k in (0, 1))
    plain = NoiseBank.create(np.random.default_rng(0), 0.5, tmp_path / "d")
    assert first.recordings("office")[0] is second.recordings("office")[0]  # read once
    assert np.array_equal(first.recordings("office")[0], plain.recordings("office")[0])
    assert not first.recordings("office")[0].flags.writeable
    assert np.array_equal(first.segment("white", 64, np.random.default_rng(2)),
                          plain.segment("white", 64, np.random.default_rng(2)))  # same fallbacks
    assert demand_checksums(tmp_path / "d") == {"OOFFICE": sha256_of(tmp_path / "d" / "OOFFICE" / "ch01.wav")}


# ------------------------------------------------------------------------------------------
# Noise-aware sampler
# ------------------------------------------------------------------------------------------

def test_sampler_frequencies_and_snr_statistics() -> None:
    alpha = (0.5, 1.0, 2.0, 3.0, 4.0, 1.5, 0.25)
    sampler = NoiseAwareSampler(alpha=alpha, snr_mean_db=-5.0, snr_std_db=7.0)
    n = 20_000
    cats, snr = sampler.sample_many(n, np.random.default_rng(0))
    assert cats.shape == snr.shape == (n,)
    p = np.asarray(alpha) / sum(alpha)
    freq = np.array([np.mean(cats == c) for c in NOISE_CATEGORIES])
    np.testing.assert_array_less(np.abs(freq - p), 4 * np.sqrt(p * (1 - p) / n))
    assert abs(snr.mean() + 5.0) < 4 * 7.0 / math.sqrt(n)
    assert abs(snr.std() - 7.0) < 4 * 7.0 / math.sqrt(2 * n)
    # single draws follow the same distribution
    rng = np.random.default_rng(1)
    draws = [sampler.sample(rng) for _ in range(4000)]
    assert all(isinstance(d, NoiseDraw) for d in draws)
    freq1 = np.array([np.mean([d.category == c for d in draws]) for c in NOISE_CATEGORIES])
    np.testing.assert_array_less(np.abs(freq1 - p), 4 * np.sqrt(p * (1 - p) / 4000))
    assert abs(np.mean([d.snr_db for d in draws]) + 5.0) < 4 * 7.0 / math.sqrt(4000)


def test_sampler_defaults_subset_and_corrupt(short_bank: NoiseBank) -> None:
    default = NoiseAwareSampler()
    assert default.alpha == (1.0,) * 7
    assert default.snr_mean_db == 10.0 and default.snr_std_db == 10.0
    sub = NoiseAwareSampler(alpha=(1.0, 3.0), categories=("street", "nature"), snr_std_db=0.0)
    cats, snr = sub.sample_many(2000, np.random.default_rng(2))
    assert set(cats) == {"street", "nature"}
    assert np.mean(cats == "nature") == pytest.approx(0.75, abs=0.04)
    np.testing.assert_array_equal(snr, 10.0)
    rng = np.random.default_rng(3)
    clip = wheel_like(int(0.2 * FS), rng)
    for _ in range(10):
        mixture, draw = default.corrupt(clip, short_bank, rng)
        assert mixture.shape == clip.shape and mixture.dtype == np.float32
        residual = mixture.astype(np.float64) - clip
        assert abs(measure_snr_db(clip, residual) - draw.snr_db) < 0.1
    with pytest.raises(ValueError, match=r"lacks categories.*white"):
        default.corrupt(clip, NoiseBank({"street": [np.ones(100)]}), rng)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"alpha": (1.0, 1.0, 1.0)}, "alpha has 3 entries but there are 7 categories"),
    ({"alpha": (1.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0)}, "positive"),
    ({"alpha": (1.0, -2.0, 1.0, 1.0, 1.0, 1.0, 1.0)}, "positive"),
    ({"alpha": "abc"}, "alpha"),
    ({"snr_std_db": -1.0}, "snr_std_db must be >= 0"),
    ({"snr_mean_db": float("nan")}, "snr_mean_db must be a finite"),
    ({"alpha": (1.0,), "categories": ("forest",)}, "allowed"),
    ({"alpha": (1.0, 1.0), "categories": ("street", "street")}, "duplicates"),
    ({"alpha": (), "categories": ()}, "empty"),
])
def test_sampler_rejects_bad_parameters(kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        NoiseAwareSampler(**kwargs)


def test_sampler_rejects_bad_calls() -> None:
    sampler = NoiseAwareSampler()
    with pytest.raises(ValueError, match="positive integer"):
        sampler.sample_many(0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="Generator"):
        sampler.sample(0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="NoiseBank"):
        sampler.corrupt(np.ones(10), "bank", np.random.default_rng(0))  # type: ignore[arg-type]


# An empty DEMAND folder name and a non-numeric SNR (helper-90's review, 0.27.0).
@pytest.fixture
def cwd_demand(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The working folder holds a DEMAND recording, so "" would find it."""
    (tmp_path / "STRAFFIC").mkdir()
    rng = np.random.default_rng(0)
    sf.write(str(tmp_path / "STRAFFIC" / "ch01.wav"), 0.1 * rng.standard_normal(16_000), 16_000, subtype="PCM_16")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_an_empty_demand_folder_is_refused_not_read_from_the_working_folder(cwd_demand: Path) -> None:
    for folder in ("", "  "):
        with pytest.raises(ValueError, match=r"DEMAND folder .* is empty: give a folder"):
            load_demand(folder)
        with pytest.raises(ValueError, match=r"is empty: give a folder"):
            NoiseBank.create(np.random.default_rng(0), 1.0, demand=folder)


def test_audio_refuses_an_empty_demand(cwd_demand: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = cwd_demand / "x.wav"
    rc = main(["audio", "--terrain", "cobble", "--seconds", "0.2", "--noise", "street", "--snr", "0",
               "--demand", "", "--out", str(out)])
    assert rc != 0 and not out.exists()
    assert "is empty: give a folder" in capsys.readouterr().err


@pytest.mark.parametrize("snr", ["5", [0.0]])
def test_record_terrain_names_a_non_numeric_snr(snr: object) -> None:
    with pytest.raises(ValueError, match=r"--snr must be a number of dB in \[-40, 60\], got"):
        record_terrain("cobble", 0.6, 0.2, noise="street", snr_db=snr)
