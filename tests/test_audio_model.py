"""The procedural acoustic model: physics must show in the sound; rendering is exact."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import welch

from terrain_gym.audio import SAMPLE_RATE
from terrain_gym.audio.clips import record_terrain
from terrain_gym.audio.controls import CONTROL_HOP, lerp, path_heights, upsample
from terrain_gym.audio.microphones import seeded_microphone
from terrain_gym.audio.procedural import MotorVoice, WheelVoice, parallel_sos, resonator
from terrain_gym.audio.renderer import AcousticRenderer
from terrain_gym.courses import make_course
from terrain_gym.simulator import TerrainSimulator
from terrain_gym.terrains import TERRAIN_NAMES


def _centroid(x: np.ndarray) -> float:
    f, p = welch(x, fs=SAMPLE_RATE, nperseg=2048)
    return float((f * p).sum() / p.sum())


def _rms_db(x: np.ndarray) -> float:
    return 10 * np.log10(np.mean(np.asarray(x, dtype=np.float64) ** 2) + 1e-20)


@pytest.fixture(scope="module")
def speed_sweep():
    """Clips at three speeds on the rough terrains (seed fixed: same locations)."""
    out = {}
    for terrain in ("paving", "cobble", "offroad", "asphalt"):
        for speed in (0.3, 0.6, 1.0):
            out[terrain, speed] = record_terrain(terrain, speed, 2.0, seed=5)
    return out


def _impact_rate(terrain: str, speed: float) -> float:
    course = make_course([(terrain, speed * 6.5 + 3.0)], seed=5)
    renderer = AcousticRenderer(course, seed=5)
    with TerrainSimulator(course) as sim:
        sim.set_target_speed(speed)
        sim.run_for(speed / sim.config.max_acceleration_mps2 + 1.0)
        renderer.render(sim.drain_trace())
        before = sum(v.impact_count for v in renderer.voices)
        sim.run_for(5.0)
        renderer.render(sim.drain_trace())
    return (sum(v.impact_count for v in renderer.voices) - before) / 5.0


@pytest.mark.parametrize("terrain", ["paving", "cobble"])
def test_impact_rate_grows_in_proportion_to_speed(terrain):
    slow, fast = _impact_rate(terrain, 0.4), _impact_rate(terrain, 0.8)
    assert slow > 2.0, "edges (joints, gaps) must sound as impacts"
    assert fast / slow == pytest.approx(2.0, rel=0.25)


@pytest.mark.parametrize("terrain", ["paving", "cobble", "offroad", "asphalt"])
def test_centroid_and_level_grow_with_speed(speed_sweep, terrain):
    clips = [speed_sweep[terrain, v] for v in (0.3, 0.6, 1.0)]
    wheels = [c.capsule for c in clips]
    levels = [_rms_db(w) for w in wheels]
    centroids = [_centroid(w) for w in wheels]
    assert levels[0] < levels[1] < levels[2]
    assert levels[2] - levels[0] > 3.0
    assert centroids[2] > 1.2 * centroids[0]


def test_rolling_is_silent_below_threshold_but_motors_remain():
    course = make_course([("cobble", 3.0)], seed=2)
    with TerrainSimulator(course) as sim:
        sim.set_target_speed(0.04)  # below RobotAcoustics.rolling_threshold_mps (0.05)
        sim.run_for(2.5)
        trace = sim.drain_trace()
    from terrain_gym.audio.controls import ControlStream

    block = ControlStream().push(trace)
    wheel = WheelVoice(course, 0, seed=1).render(block)
    motor = MotorVoice(seed=1).render(block)
    assert np.all(wheel == 0.0)
    assert np.sqrt(np.mean(motor**2)) > 1e-3
    # ... and at 0.3 m/s the wheel is heard.
    assert np.abs(record_terrain("cobble", 0.3, 1.0, seed=2).capsule).max() > 0.01


def test_rolling_is_at_full_level_from_the_slowest_labelled_speed():
    # Clips count as rolling from 0.1 m/s (min_speed_mps): the fade must be over by then.
    from terrain_gym.audio.acoustics import RobotAcoustics
    from terrain_gym.audio.procedural import rolling_gain

    robot = RobotAcoustics()
    speed = np.array([0.04, 0.05, 0.075, 0.10, 0.4])
    force = np.full(5, robot.reference_force_n)
    law = np.sqrt(speed / robot.reference_speed_mps)
    np.testing.assert_allclose(rolling_gain(speed, force, robot), law * [0.0, 0.0, 0.5, 1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(rolling_gain(-speed, force, robot), rolling_gain(speed, force, robot))


@pytest.fixture(scope="module")
def campus_trace():
    course = make_course("campus", seed=4)
    with TerrainSimulator(course) as sim:
        sim.set_target_speed(1.0)
        sim.run_for(12.0)  # asphalt, paving, cobble and the first turn
        return course, sim.drain_trace()


@pytest.mark.parametrize("microphone", ["shotgun", "phone"])
def test_chunked_rendering_equals_one_piece(campus_trace, microphone):
    course, trace = campus_trace
    whole = AcousticRenderer(course, microphone, seed=3).render(trace)
    renderer = AcousticRenderer(course, microphone, seed=3)
    rng = np.random.default_rng(0)
    parts, i = [], 0
    while i < len(trace):
        k = int(rng.choice([1, 2, 7, 48, 113]))
        parts.append(renderer.render(trace[i : i + k]))
        i += k
    chunked = np.concatenate(parts)
    assert chunked.dtype == np.float32 and len(chunked) == len(whole)
    assert np.array_equal(whole, chunked)
    # The output covers the trace up to its last whole control point.
    assert len(whole) == int(trace.time_s[-1] * SAMPLE_RATE + 1e-6) // CONTROL_HOP * CONTROL_HOP


def test_a_trace_with_nan_is_refused_before_it_reaches_the_audio(campus_trace):
    course, trace = campus_trace
    fields = trace.as_dict()
    fields["normal_force_n"] = fields["normal_force_n"].copy()
    fields["normal_force_n"][40, 1] = np.nan
    bad = type(trace)(**fields)
    renderer = AcousticRenderer(course, seed=3)
    first = renderer.render(trace[:30])
    with pytest.raises(ValueError, match=r"trace field 'normal_force_n' is not finite at row 10 .*must hold finite"):
        renderer.render(bad[30:60])
    # The refused chunk changed nothing: the renderer goes on as if it had never been given.
    rest = renderer.render(trace[30:])
    assert np.array_equal(np.concatenate([first, rest]), AcousticRenderer(course, seed=3).render(trace))


def test_a_trace_of_another_course_is_refused(campus_trace):
    _, trace = campus_trace  # campus starts on asphalt, paving, cobble
    for other in ([("asphalt", 2.0)], [("wood", 5.0), ("paving", 5.0), ("cobble", 5.0)]):  # IndexError; silently
        with pytest.raises(ValueError, match="the trace was not driven on course .*render it with the course"):
            AcousticRenderer(make_course(other, seed=4), seed=3).render(trace)


def test_saved_path_heights_render_the_same_samples_without_profiles(campus_trace):
    course, trace = campus_trace
    heights = path_heights(course, trace)
    assert heights.shape == (len(trace) * SAMPLE_RATE // 240 // CONTROL_HOP + 1, 2)
    keeping = AcousticRenderer(course, seed=3, keep_path_heights=True)
    for i in range(0, len(trace), 100):  # kept while rendering, chunk by chunk: the same values
        keeping.render(trace[i : i + 100])
    assert np.array_equal(keeping.kept_path_heights(), heights)
    keeping.reset()
    assert keeping.kept_path_heights().shape == (0, 2)
    fresh = make_course("campus", seed=4)  # the same course, no profile generated yet
    from_heights = AcousticRenderer(fresh, "phone", seed=3, path_heights=heights).render(trace)
    assert np.array_equal(from_heights, AcousticRenderer(course, "phone", seed=3).render(trace))
    assert not fresh._profiles, "with saved heights the profiles are never generated"
    with pytest.raises(ValueError, match="belong to another trace"):
        AcousticRenderer(fresh, seed=3, path_heights=heights[:100]).render(trace)
    with pytest.raises(ValueError, match=r"shape \(n_points, 2\)"):
        AcousticRenderer(fresh, seed=3, path_heights=heights[:, 0])


def test_the_wheels_and_the_motors_stems_sum_to_the_full_capsule(campus_trace):
    course, trace = campus_trace
    full, wheels, motors = (AcousticRenderer(course, "phone", seed=3, sources=s).render_capsule(trace)
                            for s in ("all", "wheels", "motors"))
    assert np.array_equal(full, wheels + motors)  # the same float32 sums, in the same order
    assert np.sqrt(np.mean(motors**2)) > 0.05 * np.sqrt(np.mean(wheels**2)) > 0  # both heard
    alone = AcousticRenderer(course, seed=3, sources="motors", keep_path_heights=True)
    alone.render(trace)
    assert alone.kept_path_heights() is None  # the wheels were not rendered
    with pytest.raises(ValueError, match="unknown sources 'motor'; choose one of: all, wheels, motors, left-wheel"):
        AcousticRenderer(course, sources="motor")


def test_the_one_wheel_stems_sum_to_the_wheels_stem(campus_trace):
    course, trace = campus_trace
    wheels, left, right = (AcousticRenderer(course, "shotgun", seed=3, sources=s).render_capsule(trace)
                           for s in ("wheels", "left-wheel", "right-wheel"))
    assert np.array_equal(wheels, left + right)
    # The shotgun is aimed at the left wheel from 0.15 m and hears the right one from 0.40 m, off axis.
    assert np.sqrt(np.mean(left**2)) > 3 * np.sqrt(np.mean(right**2)) > 0
    alone = AcousticRenderer(course, seed=3, sources="right-wheel", keep_path_heights=True)
    alone.render(trace)
    assert alone.kept_path_heights() is None  # the left wheel read no heights


def test_same_seed_same_waveform_other_seed_differs(campus_trace):
    course, trace = campus_trace
    a = AcousticRenderer(course, seed=8).render(trace)
    b = AcousticRenderer(course, seed=8).render(trace)
    c = AcousticRenderer(course, seed=9).render(trace)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    renderer = AcousticRenderer(course, seed=8)
    renderer.render(trace[:500])
    renderer.reset()
    assert np.array_equal(renderer.render(trace), a)


def _mean_log_spectrum(terrain: str, seed: int) -> np.ndarray:
    x = record_terrain(terrain, 0.6, 1.5, seed=seed).capsule
    f, p = welch(x, fs=SAMPLE_RATE, nperseg=2048)
    band = (f >= 50) & (f <= 11000)
    spec = 10 * np.log10(p[band] + 1e-20)
    return spec - spec.mean()  # shape only: a gain must not tell the classes apart


@pytest.fixture(scope="module")
def spectra():
    return {t: np.mean([_mean_log_spectrum(t, s) for s in (1, 2)], axis=0) for t in TERRAIN_NAMES}


@pytest.mark.parametrize(
    "a, b", [("paving", "offroad"), ("wood", "linoleum"), ("offroad", "grass_medium_high"), ("cobble", "offroad")]
)
def test_paper_hard_pairs_stay_acoustically_close(spectra, a, b):
    names = list(spectra)
    dist = {(x, y): float(np.sqrt(np.mean((spectra[x] - spectra[y]) ** 2)))
            for i, x in enumerate(names) for y in names[i + 1 :]}
    pair = dist.get((a, b), dist.get((b, a)))
    assert pair < np.median(list(dist.values())), (pair, sorted(dist.values()))


def test_asphalt_texture_is_drawn_clear_of_paving_and_linoleum():
    # Acoustic model 0.4: the 0.3 models' errors sat at patches whose texture lay where these
    # ranges overlapped (model card); the paper's hard pairs keep theirs (test above).
    from terrain_gym.audio.acoustics import ACOUSTIC_RANGES

    asphalt, paving, linoleum = (ACOUSTIC_RANGES[t] for t in ("asphalt", "paving", "linoleum"))
    for key in ("texture_level", "texture_wavenumber_per_m", "texture_bandwidth_octaves"):
        assert paving[key].high < asphalt[key].low, key
    assert linoleum["texture_wavenumber_per_m"].low > asphalt["texture_wavenumber_per_m"].high


def test_no_class_is_identified_by_its_level():
    levels = {t: [_rms_db(record_terrain(t, 0.6, 1.0, seed=s).capsule) for s in (1, 2, 3)]
              for t in ("asphalt", "paving", "cobble", "offroad", "wood", "linoleum")}
    spans = {t: (min(v), max(v)) for t, v in levels.items()}
    for t, (lo, hi) in spans.items():
        overlaps = [u for u, (lo2, hi2) in spans.items() if u != t and lo2 <= hi + 1.0 and lo <= hi2 + 1.0]
        assert overlaps, f"{t}'s level range {lo:.1f}..{hi:.1f} dB overlaps no other class"


def _floor_band_db(clip) -> float:
    """Level (dB) within -20 % / +25 % of the recorded patch's floor-mode frequency."""
    from terrain_gym.audio.acoustics import sample_acoustic_params

    patch = clip.course.patches[0]
    mode_hz = sample_acoustic_params(patch.terrain, patch.profile_seed).floor_mode_hz
    f, p = welch(clip.capsule, fs=SAMPLE_RATE, nperseg=8192)
    return float(10 * np.log10(p[(f >= 0.8 * mode_hz) & (f < 1.25 * mode_hz)].sum()))


def test_suspended_floor_booms_under_rolling(monkeypatch):
    """Wood's floor mode is driven by the rolling load, not only at its seams."""
    import terrain_gym.audio.procedural as procedural

    wood = _floor_band_db(record_terrain("wood", 0.5, 1.5, seed=4))
    monkeypatch.setattr(procedural, "FLOOR_ROLL_DRIVE", 0.0)
    seams_only = _floor_band_db(record_terrain("wood", 0.5, 1.5, seed=4))
    lino_seams_only = _floor_band_db(record_terrain("linoleum", 0.5, 1.5, seed=4))
    monkeypatch.undo()
    lino = _floor_band_db(record_terrain("linoleum", 0.5, 1.5, seed=4))
    # The rolling drive lifts wood's floor band by more than 6 dB, linoleum's (a slab floor
    # that hardly resonates) by much less.
    assert wood - seams_only > 6.0
    assert wood - seams_only > (lino - lino_seams_only) + 3.0


def test_noise_table_reads_by_index_as_by_range():
    from terrain_gym.audio.tables import NOISE_BLOCK, NoiseTable

    table = NoiseTable(12)
    start, n = 3 * NOISE_BLOCK - 100, 2 * NOISE_BLOCK + 300  # spans block boundaries
    picks = np.array([0, 99, 100, 101, n - 1, 5000])
    assert np.array_equal(table.uniform01_at(7, start + picks), table.uniform01(7, start, n)[picks])
    assert not np.array_equal(table.uniform01_at(8, start + picks), table.uniform01_at(7, start + picks))
    with pytest.raises(ValueError, match="non-negative"):
        table.uniform01_at(7, np.array([-1]))


def test_parallel_bank_as_one_cascade_matches_the_sum():
    from scipy.signal import lfilter, sosfilt

    sections = [(*resonator(f, q), g) for f, q, g in ((90, 12, 0.5), (185, 9, 1.0), (980, 18, 0.6), (2350, 22, 0.35))]
    x = np.zeros(20000)
    x[[0, 7000]] = [1.0, -0.5]
    reference = sum(g * lfilter(b, a, x) for b, a, g in sections)
    assert np.abs(sosfilt(parallel_sos(sections), x) - reference).max() < 1e-3 * np.abs(reference).max()


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_upsample_is_bit_for_bit_the_broadcast_interpolation(dtype):
    # upsample builds whole-length arrays instead of broadcasting; the samples must not change.
    points = np.random.default_rng(4).standard_normal(300).astype(dtype)
    frac = np.arange(CONTROL_HOP, dtype=dtype) / dtype(CONTROL_HOP)
    expected = (points[:-1, None] + (points[1:, None] - points[:-1, None]) * frac).ravel()
    for _ in range(2):  # the second call reads the cached fractions
        got = upsample(points)
        assert got.dtype == expected.dtype and np.array_equal(got, expected)
    assert upsample(points[:1]).shape == (0,)


def test_upsample_keeps_integers_and_long_blocks_uncached():
    # Integer points went into float fractions in place (a UFuncTypeError); a block longer than a
    # few seconds is not cached (one render of a whole trace left 50 MB of fractions behind).
    from terrain_gym.audio import controls

    ints = np.arange(300)
    frac = np.arange(CONTROL_HOP) / CONTROL_HOP
    assert np.array_equal(upsample(ints), (ints[:-1, None] + (ints[1:, None] - ints[:-1, None]) * frac).ravel())
    controls._tiled_fractions.cache_clear()
    long = np.random.default_rng(1).standard_normal(controls._CACHED_POINTS + 2)
    expected = (long[:-1, None] + (long[1:, None] - long[:-1, None]) * frac).ravel()
    assert np.array_equal(upsample(long), expected) and controls._tiled_fractions.cache_info().currsize == 0


def test_delay_added_in_place_is_the_delayed_signal_added():
    from terrain_gym.audio.renderer import _Delay

    rng = np.random.default_rng(6)
    for samples in (0, 5, 45):
        joined, added = _Delay(samples), _Delay(samples)
        for n in (3, 5, 44, 45, 46, 200, 1):  # chunks shorter than, as long as and longer than the delay
            x, out = rng.standard_normal(n).astype(np.float32), rng.standard_normal(n).astype(np.float32)
            want = out + np.float32(0.7) * joined.run(x.copy())
            added.add_to(out, 0.7, x)
            assert np.array_equal(out, want)
            assert np.array_equal(added.tail, joined.tail)
    # A numpy float64 gain (a spec of numpy numbers) promotes: the product is rounded once, as before.
    joined, added = _Delay(5), _Delay(5)
    for n in (3, 50, 50):
        x, out = rng.standard_normal(n).astype(np.float32), rng.standard_normal(n).astype(np.float32)
        want = out.copy()
        want += np.float64(0.7) * joined.run(x.copy())
        added.add_to(out, np.float64(0.7), x)
        assert np.array_equal(out, want)


def test_carried_sosfilt_is_scipys_bit_for_bit(monkeypatch):
    from scipy.signal import butter, sosfilt

    from terrain_gym.audio import filters

    sos = np.concatenate([butter(2, 0.01, btype="highpass", output="sos"), butter(4, 0.3, output="sos")])
    x = np.random.default_rng(5).standard_normal(3000).astype(np.float32)
    want, want_zi = sosfilt(sos, x.astype(np.float64), zi=np.full((3, 2), 0.01))
    assert filters._KERNEL is not None  # scipy's kernel found (else the fallback below is all there is)
    for kernel in (filters._KERNEL, None):  # the kernel, and the public function where it is missing
        monkeypatch.setattr(filters, "_KERNEL", kernel)
        zi = np.full((3, 2), 0.01)
        y, z = filters.sosfilt_carried(sos, x, zi)
        assert np.array_equal(y, want) and np.array_equal(z, want_zi)
        assert np.array_equal(zi, np.full((3, 2), 0.01))  # the state passed in is left as it was
    # A state of the wrong shape goes to the public function, which refuses it: the kernel has no
    # bounds checks (three sections with a two-section state segfaulted the process).
    monkeypatch.undo()
    with pytest.raises(ValueError):
        filters.sosfilt_carried(sos, x, np.zeros((2, 2)))


def test_microphones_differ_as_documented():
    shotgun = record_terrain("asphalt", 0.6, 1.5, microphone="shotgun", seed=3)
    phone = record_terrain("asphalt", 0.6, 1.5, microphone="phone", seed=3)
    f, ps = welch(shotgun.audio, fs=SAMPLE_RATE, nperseg=4096)
    _, pp = welch(phone.audio, fs=SAMPLE_RATE, nperseg=4096)
    high, mid = (f > 10000) & (f < 16000), (f > 1000) & (f < 4000)
    # The phone is band-limited to 7 kHz; the shotgun is not (at least 10 dB less treble).
    assert pp[high].sum() / pp[mid].sum() < 0.1 * ps[high].sum() / ps[mid].sum()
    # The phone's AGC brings the level towards -20 dBFS.
    assert abs(_rms_db(phone.audio[SAMPLE_RATE // 2 :]) + 20.0) < 6.0
    # Ambient pickup: the shotgun rejects 10 dB.
    quiet = np.zeros(4410, dtype=np.float32)
    noise = np.random.default_rng(0).standard_normal(4410).astype(np.float32) * 0.01
    r_s = AcousticRenderer(shotgun.course, "shotgun")
    r_p = AcousticRenderer(shotgun.course, "phone")
    assert _rms_db(r_s.microphone(quiet, noise)) < _rms_db(noise) - 8.0
    assert r_p.spec.ambient_gain == 1.0 and r_s.spec.ambient_gain == pytest.approx(10 ** -0.5)


def test_random_microphones_span_both_documented_ones():
    # Every numeric setting of the shotgun and the phone lies inside the range of the draws
    # (within 2 % of its width: an end of a uniform range, such as on axis, is never drawn exactly).
    import dataclasses

    from terrain_gym.audio.microphones import MICROPHONES, random_microphone

    rng = np.random.default_rng(0)
    draws = [random_microphone(rng) for _ in range(400)]
    assert random_microphone(np.random.default_rng(1)) == random_microphone(np.random.default_rng(1))
    for field in dataclasses.fields(draws[0]):
        if field.name == "name":
            continue
        values = np.array([np.ravel(getattr(d, field.name)) for d in draws], dtype=float)
        for spec in MICROPHONES.values():
            documented = np.ravel(getattr(spec, field.name)).astype(float)
            lo, hi = values.min(axis=0), values.max(axis=0)
            margin = 0.02 * (hi - lo)
            assert np.all(lo - margin <= documented) and np.all(documented <= hi + margin), field.name


def test_unknown_microphone_and_bad_clip_requests():
    course = make_course([("wood", 3.0)])
    with pytest.raises(ValueError, match="unknown microphone 'lapel'.*shotgun.*phone"):
        AcousticRenderer(course, "lapel")
    # "random" draws from the renderer's seed, as the dataset generator and the environment draw it.
    assert AcousticRenderer(course, "random", seed=7).spec == seeded_microphone("random", 7)
    assert AcousticRenderer(course, "random", seed=8).spec != AcousticRenderer(course, "random", seed=7).spec
    with pytest.raises(ValueError, match="the renderer's seed must be a whole number >= 0, got -1"):
        AcousticRenderer(course, seed=-1)
    with pytest.raises(ValueError, match="unknown terrain"):
        record_terrain("lava", 0.5, 1.0)
    with pytest.raises(ValueError, match="speed"):
        record_terrain("wood", float("nan"), 1.0)
    with pytest.raises(ValueError, match="snr"):
        record_terrain("wood", 0.5, 1.0, noise="street")


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_lerp_is_bit_for_bit_the_broadcast_interpolation(dtype):
    # The wheel voice interpolates with lerp instead of the broadcast expression that earlier
    # releases used; the datasets they generated must re-render to the same bytes.
    rng = np.random.default_rng(3)
    points = rng.standard_normal(500).astype(dtype)
    for frac in (np.arange(7, dtype=dtype) / dtype(7), np.arange(1, 4) / 3):
        expected = (points[:-1, None] + (points[1:, None] - points[:-1, None]) * frac).ravel()
        got = lerp(points, frac)
        assert got.dtype == expected.dtype and np.array_equal(got, expected)
        assert np.array_equal(lerp(points, frac, dtype=np.float32), expected.astype(np.float32))
