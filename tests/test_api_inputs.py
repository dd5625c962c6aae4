"""Bad arguments to the audio, file and environment helpers: refused by name, before any state
changes, instead of NaN audio, a crash deep in scipy or soundfile, or a silent wrong result."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import soundfile as sf

from terrain_gym.audio.acoustics import RobotAcoustics
from terrain_gym.audio.clips import record_terrain
from terrain_gym.audio.microphones import MICROPHONES, MicrophoneChain
from terrain_gym.audio.noise import NoiseAwareSampler, NoiseBank, load_demand
from terrain_gym.audio.wavio import quantize_int16, read_audio, write_wav
from terrain_gym.controller import PursuitConfig
from terrain_gym.envs.costs import CostTable
from terrain_gym.envs.rollout import constant_speed, run_episode
from terrain_gym.envs.speed_adapt import SpeedAdaptEnv
from terrain_gym.fileio import copy_file, write_json
from terrain_gym.plots import pyplot, save_figure

SHOTGUN = MICROPHONES["shotgun"]


def test_copying_a_file_onto_its_own_link_leaves_no_temporary_file(tmp_path):
    source = tmp_path / "s.npz"
    source.write_bytes(b"x")
    for _ in range(3):  # a resumed run links its traces again: rename between two links does nothing
        assert copy_file(source, tmp_path / "d.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npz", "s.npz"]


def test_json_takes_numpy_values_and_names_what_it_cannot_write(tmp_path):
    path = tmp_path / "r.json"
    write_json(path, {"acc": np.float32(1.5), "n": np.int64(3), "ok": np.bool_(True), "xs": np.arange(2)})
    assert json.loads(path.read_text()) == {"acc": 1.5, "n": 3, "ok": True, "xs": [0, 1]}
    with pytest.raises(TypeError, match="cannot write a set as JSON"):
        write_json(tmp_path / "s.json", {"s": {1}})
    assert not (tmp_path / "s.json").exists() and len(list(tmp_path.iterdir())) == 1


def test_robot_and_microphone_settings_are_checked():
    for bad, message in ((dict(reference_force_n=0.0), "reference_force_n must be a positive"),  # NaN audio before
                         (dict(reference_speed_mps=-0.5), "reference_speed_mps must be a positive"),
                         (dict(modes_hz=(100.0, 200.0)), "one entry per mode, got lengths \\[2, 4, 4\\]"),
                         (dict(modes_hz=(0.0, 1.0, 2.0, 3.0)), "modes_hz must lie in \\(0, 20000\\) Hz")):
        with pytest.raises(ValueError, match=message):
            RobotAcoustics(**bad)
    for bad, message in ((dict(wheel_distance_m=(0.0, 0.4)), r"wheel_distance_m\[0\] must be a number in \(0, 10\]"),
                         (dict(highpass_hz=25_000.0), r"highpass_hz must be a number in \(0, 22050\]"),
                         (dict(highpass_hz=15_000.0, lowpass_hz=200.0), "lowpass_hz must be a number in \\(15000"),
                         (dict(agc_attack_s=0.0), "agc_attack_s"), (dict(ambient_gain_db=200.0), "ambient_gain_db"),
                         (dict(agc="no"), "agc must be True or False"),  # bool("no") switched it on
                         (dict(highpass_hz=22_050.0), "highpass_hz must be below 22050 Hz"),  # scipy's Wn error
                         (dict(wheel_distance_m=(0.2,)), r"wheel_distance_m must be two numbers"),
                         (dict(wheel_distance_m=0.2), r"wheel_distance_m must be two numbers"),
                         (dict(wheel_distance_m=np.array([0.2, 0.3, 0.4])), r"wheel_distance_m must be two numbers"),
                         # A corner above 0.99 x Nyquist is designed there, under this high-pass: near silence before.
                         (dict(highpass_hz=21_900.0, lowpass_hz=22_000.0),
                          (r"a lowpass_hz at or above 21829.5 Hz \(0.99 x Nyquist\) is designed at 21829.5 Hz, which "
                           r"must lie above highpass_hz, got 21900.0"))):
        with pytest.raises(ValueError, match=f"MicrophoneSpec 'shotgun': {message}"):
            dataclasses.replace(SHOTGUN, **bad)
    # What a parameter sweep makes: numpy pairs and integers, stored as the plain numbers they are.
    swept = dataclasses.replace(SHOTGUN, wheel_distance_m=np.array([0.2, 0.3]), wheel_axis_gain_db=np.zeros(2),
                                lowpass_order=np.int64(4))
    assert swept.wheel_distance_m == (0.2, 0.3) and swept.wheel_axis_gain_db == (0.0, 0.0)
    assert type(swept.lowpass_order) is int and swept.lowpass_order == 4 and hash(swept)
    assert dataclasses.replace(SHOTGUN, lowpass_hz=30_000.0).lowpass_corner_hz == pytest.approx(21_829.5)


def test_the_microphone_chain_refuses_bad_chunks_without_losing_its_state():
    chain, fresh = MicrophoneChain(MICROPHONES["phone"], seed=1), MicrophoneChain(MICROPHONES["phone"], seed=1)
    x = (np.random.default_rng(0).standard_normal(2000) * 0.05).astype(np.float32)
    first = chain.process(x[:1000])
    for bad, message in ((np.r_[np.nan, np.zeros(99)], "NaN or infinite"),  # would poison every later chunk
                         ((x * 32768).astype(np.int16), "1-D float array .* x / 32768")):
        with pytest.raises(ValueError, match=message):
            chain.process(bad)
    assert chain.process(np.zeros(0, dtype=np.float32)).shape == (0,)
    assert np.array_equal(np.concatenate([first, chain.process(x[1000:])]), fresh.process(x))
    with pytest.raises(ValueError, match="the microphone chain's seed must be a whole number >= 0"):
        MicrophoneChain(SHOTGUN, seed=-1)


def test_noise_settings_and_wav_helpers_refuse_nonsense(tmp_path, street_hum_demand):
    with pytest.raises(ValueError, match=r"mean in \[-40, 60\] dB and its spread in \[0, 40\] dB, got N\(1e\+06, 10\)"):
        NoiseAwareSampler(snr_mean_db=1e6)
    with pytest.raises(ValueError, match="max_seconds must be a positive number of seconds"):
        load_demand(street_hum_demand, max_seconds=0)  # kept one sample a recording: constant "noise"
    with pytest.raises(ValueError, match="seed must be a whole number >= 0"):
        NoiseBank.evaluation(-1)
    with pytest.raises(ValueError, match="write_wav expects float audio .* write_wav_int16"):
        write_wav(tmp_path / "a.wav", np.zeros(100, dtype=np.int16))  # clipped to a full-scale square wave before
    with pytest.raises(ValueError, match=r"sample_rate must be a whole number of Hz in \[1000, 768000\], got 0"):
        write_wav(tmp_path / "a.wav", np.zeros(100, dtype=np.float32), 0)
    with pytest.raises(ValueError, match="no samples"):
        write_wav(tmp_path / "a.wav", np.zeros(0, dtype=np.float32))
    with pytest.raises(ValueError, match="quantize_int16 expects float audio"):
        quantize_int16(np.array([1000], dtype=np.int16))
    write_wav(tmp_path / "ok.wav", np.full(100, 0.1, dtype=np.float32))
    with pytest.raises(ValueError, match="sample_rate must be a whole number of Hz"):
        read_audio(tmp_path / "ok.wav", sample_rate=0)
    # A header at 1 kHz (or 1 Hz: a 4 KB file became 800 MB) is refused before it is read and resampled.
    sf.write(str(tmp_path / "low.wav"), np.full(4000, 0.1), 1000, subtype="PCM_16")
    with pytest.raises(ValueError, match=r"low.wav: recorded at 1000 Hz, below the 8,000 Hz that this package reads"):
        read_audio(tmp_path / "low.wav")
    assert read_audio(tmp_path / "low.wav", sample_rate=1000).size == 4000  # asked for its own rate: read
    with pytest.raises(ValueError, match=r"recorded at 1000 Hz, below the 2,000 Hz"):
        read_audio(tmp_path / "low.wav", sample_rate=2000)
    (tmp_path / "low.wav").unlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ok.wav"]  # nothing half-written
    # write_wav stores what quantize_int16 gives, as the dataset generator's recordings do
    # (libsndfile's own conversion floored 32768 x: one step apart on half of random samples)
    audio = np.random.default_rng(0).uniform(-1.2, 1.2, 1000).astype(np.float32)
    write_wav(tmp_path / "ok.wav", audio)
    stored, _ = sf.read(str(tmp_path / "ok.wav"), dtype="int16")
    np.testing.assert_array_equal(stored, quantize_int16(audio))
    assert stored.max() == 32767 and stored.min() == -32768  # clipped beyond full scale
    for kwargs, message in ((dict(seconds=0.001), r"seconds must be in \[0.01, 600\]"),
                            (dict(seed=-1), "seed must be a whole number >= 0")):
        with pytest.raises(ValueError, match=message):
            record_terrain("wood", 0.5, **{"seconds": 1.0, **kwargs})


def test_cost_tables_are_checked_on_loading(tmp_path):
    with pytest.raises(ValueError, match="is not a JSON file \\(IsADirectoryError\\)"):
        CostTable.load(tmp_path)
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="list.json is not a valid cost table"):
        CostTable.load(tmp_path / "list.json")
    data = CostTable.load().to_json()
    data["terrains"]["cobble"]["vibration_mps2"][0] = math.nan
    (tmp_path / "nan.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="vibration_mps2 must hold finite values >= 0"):
        CostTable.load(tmp_path / "nan.json")
    with pytest.raises(ValueError, match="speed_mps must be a finite speed"):
        CostTable.load().expected(float("nan"))


def test_sim_config_and_v0_weights_given_in_part_keep_the_rest():
    import gymnasium as gym

    from terrain_gym.envs.costs import PHYSICS_ONLY_WEIGHTS
    from terrain_gym.envs.speed_adapt import ENV_SIM_CONFIG

    # A dict of SimConfig fields replaces those of the environment's physics, not of SimConfig()'s.
    env = SpeedAdaptEnv(belief_source="oracle", sim_config={"solver_iterations": 30})
    assert env.sim_config == dataclasses.replace(ENV_SIM_CONFIG, solver_iterations=30)
    assert env.sim_config.slip_sinkage and env.sim_config.max_acceleration_mps2 == 3.0
    # Its pursuit as a dict (JSON's form, a run card's) of PursuitConfig fields replacing the physics' own.
    env = SpeedAdaptEnv(belief_source="oracle", sim_config={"pursuit": {"lookahead_m": 0.5}})
    assert env.sim_config == dataclasses.replace(ENV_SIM_CONFIG, pursuit=PursuitConfig(lookahead_m=0.5))
    # A microphone as a dict of all its MicrophoneSpec fields (lists for its pairs) is that spec.
    mic = dataclasses.replace(MICROPHONES["phone"], name="mine")
    fields = {**dataclasses.asdict(mic), "wheel_distance_m": list(mic.wheel_distance_m)}
    assert SpeedAdaptEnv(belief_source="oracle", microphone=fields).microphone == mic
    # -v0 has no speed zones: None (the signature's default) and a dict of weights kept them back
    # as v1's before 0.20.0.
    for weights in (None, {"slip": 7.0}):
        env = gym.make("TerrainGym/SpeedAdapt-v0", belief_source="oracle", weights=weights)
        assert env.unwrapped.weights.speed_limits_mps == ()
        assert env.unwrapped.weights.slip == (7.0 if weights else PHYSICS_ONLY_WEIGHTS.slip)
        env.close()
    assert gym.make("TerrainGym/SpeedAdapt-v1", belief_source="oracle",
                    weights={"slip": 5.0}).unwrapped.weights.speed_limits_mps  # v1 keeps its zones


def test_environment_arguments_that_would_be_ignored_or_fail_later(tmp_path):
    for kwargs, message in ((dict(snr_db=10.0), r"snr_db= \(record's --snr, \"snr_db\" in --env-kwargs\) sets the SNR of one noise category; noise='none'"),
                            (dict(noise="aware", snr_db=10.0), "noise='aware' takes none"),
                            (dict(course_seed=-1), "course_seed must be a whole number >= 0"),
                            (dict(return_audio="no"), "return_audio must be True or False"),
                            (dict(sim_config=[]), "sim_config must be a terrain_gym.simulator.SimConfig or a dict"),
                            (dict(sim_config={"solver": 20}),
                             r"sim_config: SimConfig has no field 'solver'; it has: .*solver_iterations"),
                            (dict(sim_config={"pursuit": {"look": 1}}),
                             r"sim_config pursuit: PursuitConfig has no field 'look'; it has: lookahead_m"),
                            (dict(microphone={**dataclasses.asdict(MICROPHONES["phone"]), "gain": 1}),
                             r"microphone: MicrophoneSpec has no field 'gain'; it has: "),
                            (dict(microphone={"name": "mine", "highpass_hz": 80.0}),
                             r"microphone: a MicrophoneSpec needs the fields 'wheel_distance_m', .*'lowpass_hz' too; "
                             r"give all of its fields, or a name: shotgun"),
                            (dict(microphone="lapel"), "unknown microphone 'lapel'; choose one of: shotgun"),
                            (dict(noise="street", snr_db="5"), r"snr_db \(record's --snr, \"snr_db\" in --env-kwargs\) must be a number of dB"),
                            (dict(noise="street", snr_db=True), r"must be a number of dB .*got True"),
                            (dict(n_audio_clips=True), "n_audio_clips must be a whole number of clips"),
                            (dict(cost_table={}), "cost_table must be a CostTable or the path of one")):
        with pytest.raises(ValueError, match=message):
            SpeedAdaptEnv(belief_source="oracle", **kwargs)
    class MyBeliefs:  # passed as the class: its reset() failed at the first episode, "missing 'self'"
        def __call__(self, clip):
            return np.full(9, 1 / 9)

        def reset(self):
            pass
    with pytest.raises(ValueError, match=r"belief_source is the class MyBeliefs; pass an instance of it, "
                                         r"belief_source=MyBeliefs\(\)"):
        SpeedAdaptEnv(belief_source=MyBeliefs)
    env = SpeedAdaptEnv(course=[("asphalt", 2.0)], belief_source="oracle")
    with pytest.raises(ValueError, match="keep_audio needs an environment made with return_audio=True"):
        run_episode(env, constant_speed(0.5), seed=0, keep_audio=True)
    with pytest.raises(ValueError, match="frame_every needs an environment made with render_mode='rgb_array'"):
        run_episode(env, constant_speed(0.5), seed=0, frame_every=2)
    with pytest.raises(ValueError, match="max_speed_mps must be positive"):
        constant_speed(0.0, max_speed_mps=0.0)
    env.close()
    # Without keep_audio the log keeps no clip, and the policy still hears each one in its info.
    env = SpeedAdaptEnv(course=[("asphalt", 2.0)], belief_source="oracle", return_audio=True)
    heard = []
    drive = constant_speed(0.5)
    log = run_episode(env, lambda obs, info: heard.append(info.get("audio")) or drive(obs, info), seed=0, max_steps=4)
    assert heard[0] is None and all(clip.shape == (8820,) for clip in heard[1:]) and len(heard) == 4
    assert log.audio == []
    env.close()


def test_figures_are_written_in_the_format_their_suffix_names_and_closed(tmp_path):
    plt = pyplot()
    open_before = len(plt.get_fignums())
    fig, ax = plt.subplots()
    ax.plot([0, 1])
    save_figure(fig, tmp_path / "f.pdf")
    assert (tmp_path / "f.pdf").read_bytes()[:4] == b"%PDF"  # PNG bytes before
    fig, _ = plt.subplots()
    with pytest.raises(ValueError, match=r"cannot write a figure as '.xyz'.*use one of: .*\.png"):
        save_figure(fig, tmp_path / "f.xyz")
    assert len(plt.get_fignums()) == open_before  # both closed, the refused one too
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.pdf"]


def test_banks_players_samplers_and_drives_refuse_what_they_cannot_use(tmp_path):
    from pathlib import Path

    from terrain_gym.audio.samplebank import GranularPlayer, Recording, SampleBank
    from terrain_gym.courses import make_course
    from terrain_gym.drive import drive_course

    audio = (np.random.default_rng(0).standard_normal(4410) * 0.1).astype(np.float32)
    bank = SampleBank({"wood": [Recording(Path(".hidden.wav"), audio, 0.5, 34.0)]})
    bank.save(tmp_path / "bank")
    assert SampleBank.load(tmp_path / "bank").terrains == ("wood",)  # not saved as a hidden file load skips
    with pytest.raises(ValueError, match="overwrite must be True or False"):
        bank.save(tmp_path / "bank", overwrite="no")  # bool("no") would delete the bank there
    with pytest.raises(ValueError, match="the bank is empty"):
        SampleBank({}).save(tmp_path / "empty")
    with pytest.raises(TypeError, match="bank must be a SampleBank .*got str"):
        GranularPlayer(str(tmp_path / "bank"), seed=0)
    for kwargs, message in ((dict(max_rate=1e6), "max_rate <= 64"), (dict(grain_s=1e4), "at most 1 s"),
                            (dict(seed=-1), "seed must be a whole number >= 0")):
        with pytest.raises(ValueError, match=message):
            GranularPlayer(bank, **{"seed": 0, **kwargs})
    with pytest.raises(ValueError, match=r"categories must be a tuple of category names, e.g. \('street',\)"):
        NoiseAwareSampler(categories="street", alpha=(1.0,))
    with pytest.raises(TypeError, match=r"drive_course takes a built Course \(e.g. make_course\('campus'\)\)"):
        drive_course("campus", 0.8)
    with pytest.raises(ValueError, match="max_time_s must be a positive number of seconds"):
        drive_course(make_course([("wood", 2.0)]), 0.8, max_time_s=0)


def test_long_file_names_are_written_or_refused_up_front(tmp_path):
    from terrain_gym.fileio import check_writable_file

    long_name = tmp_path / ("n" * 250 + ".json")  # the temporary name used to overflow 255 bytes
    check_writable_file(long_name, "--json")
    write_json(long_name, {"a": 1})
    assert json.loads(long_name.read_text()) == {"a": 1} and len(list(tmp_path.iterdir())) == 1
    with pytest.raises(OSError, match="--json: the file name .* is 305 bytes long; .* at most 255"):
        check_writable_file(tmp_path / ("n" * 300 + ".json"), "--json")


def test_power_shares_of_silence_and_unmatched_bands_are_refused():
    from terrain_gym.audio.noise import band_power_fractions, band_snr_from_fractions, power_fraction_below

    silence = np.zeros(44100, dtype=np.float32)
    for measure in (lambda: power_fraction_below(silence), lambda: band_power_fractions(silence)):
        with pytest.raises(ValueError, match="x is silent: shares of its power are undefined"):  # NaN before
            measure()
    tone = np.sin(np.arange(44100) * 0.1).astype(np.float32)
    with pytest.raises(ValueError, match="f_cut must be a positive frequency"):
        power_fraction_below(tone, f_cut=float("nan"))
    with pytest.raises(ValueError, match="sample_rate must be a positive number of Hz"):
        power_fraction_below(tone, sample_rate=0)
    with pytest.raises(ValueError, match="need one share per band for both, got 2 .* and 1"):
        band_snr_from_fractions([0.5, 0.5], [1.0])


def test_terrain_gym_imports_neither_classifiers_nor_agents_and_the_cli_not_torch():
    # The layering rule (README, "Layout"): beliefs come in through terrain_gym.beliefs, and the
    # commands import the upper layers when they run; `terrain-gym --help` needs no torch.
    import subprocess
    import sys

    script = (
        "import importlib, pkgutil, sys, terrain_gym\n"
        "import terrain_gym.cli\n"
        "torch = 'torch' in sys.modules\n"
        "for m in pkgutil.walk_packages(terrain_gym.__path__, 'terrain_gym.'):\n"
        "    if not m.name.endswith('__main__'):\n"
        "        importlib.import_module(m.name)\n"
        "print(torch, sorted({k.split('.')[0] for k in sys.modules} & {'classifiers', 'agents'}))\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    assert out.split("\n")[-2] == "False []", out


def test_import_terrain_gym_and_the_cli_help_load_no_scipy_ndimage():
    # `import terrain_gym` (and so `terrain-gym --help`) stays light: scipy.ndimage, 0.3 s of
    # a 0.5 s import, loads when a surface is first generated, not at import.
    import subprocess
    import sys

    script = (
        "import sys, terrain_gym, terrain_gym.cli\n"
        "print('scipy.ndimage' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    assert out.split("\n")[-2] == "False", out


def test_a_cost_table_the_reward_never_reads_is_warned_about():
    from terrain_gym.envs.speed_adapt import SpeedAdaptEnv

    with pytest.warns(UserWarning, match=r"cost_table='nofile\.json' is not used: reward_mode='physics'"):
        SpeedAdaptEnv(belief_source="oracle", cost_table="nofile.json").close()  # accepted silently before
    with pytest.raises((FileNotFoundError, ValueError), match="nofile"):
        SpeedAdaptEnv(belief_source="oracle", reward_mode="belief", cost_table="nofile.json")
