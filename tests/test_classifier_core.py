"""DCNN-ST core: the paper's front end, the four variants, streaming beliefs, checkpoints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from classifiers.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from classifiers.dcnn import DCNN, VARIANTS, DCNNConfig
from classifiers.frontend import (PEAK_DB_SCALE, FrontEnd, FrontEndConfig, log_spectrogram, normalise_by_max,
                                 normalise_to_peak_db)
from classifiers.streaming import StreamingClassifier, batch_beliefs
from terrain_gym.beliefs import BeliefSource, check_belief
from terrain_gym.terrains import TERRAIN_NAMES


def _numpy_spectrogram(x: np.ndarray) -> np.ndarray:
    """The paper's formula, written directly: Hamming M = 2048, hop 1024, 20 log10 |X|, 512 bins."""
    m = 2048
    n = np.arange(m)
    w = 0.54 - 0.46 * np.cos(2 * np.pi * n / (m - 1))
    frames = [x[s : s + m] * w for s in range(0, len(x) - m + 1, m // 2)]
    k = np.arange(512)
    dft = np.exp(-2j * np.pi * np.outer(k, n) / m)  # X(k) = sum_n x[n] w[n] e^{-2 pi i k n / N}
    return np.stack([20 * np.log10(np.abs(dft @ f) + 1e-10) for f in frames], axis=1)


def test_front_end_matches_the_paper_formula():
    rng = np.random.default_rng(0)
    x = (0.1 * rng.standard_normal(8820) + 0.3 * np.sin(np.arange(8820) * 0.07)).astype(np.float64)
    ours = log_spectrogram(torch.from_numpy(x)).numpy()
    assert ours.shape == (512, 7)
    assert np.allclose(ours, _numpy_spectrogram(x), atol=1e-6)
    norm = normalise_by_max(torch.from_numpy(ours)).numpy()
    assert np.allclose(norm, ours / ours.max())
    # The default reading: |X| / max |X| before the logarithm, in units of PEAK_DB_SCALE dB.
    peak = normalise_to_peak_db(torch.from_numpy(ours)).numpy()
    assert np.allclose(peak * PEAK_DB_SCALE, ours - ours.max())
    fe = FrontEnd()
    assert fe.config.normalisation == "peak_db"
    x32 = torch.from_numpy(x.astype(np.float32))
    assert torch.allclose(fe(x32), fe(4.0 * x32), atol=1e-4)  # independent of the recording level
    assert torch.allclose(FrontEnd(FrontEndConfig(normalisation="ratio"))(x32), normalise_by_max(log_spectrogram(x32)))
    with pytest.raises(ValueError, match="normalisation"):
        FrontEndConfig(normalisation="other")


def test_front_end_batch_equals_single_and_subtracts_the_mean():
    fe = FrontEnd()
    audio = torch.randn(6, 8820) * 0.1
    fe.fit_mean([audio[:3], audio[3:]])
    assert fe.mean_spectrum.abs().sum() > 0
    batch = fe(audio)
    single = torch.stack([fe(a) for a in audio])
    assert torch.allclose(batch, single, atol=1e-5)
    centred = fe(audio).double().mean(dim=(0, 2))
    assert torch.allclose(centred, torch.zeros(512, dtype=torch.float64), atol=1e-4)
    with pytest.raises(ValueError, match="8820 samples"):
        fe(torch.zeros(2, 4410))
    assert FrontEndConfig(clip_samples=13230).n_frames == 11


@pytest.mark.parametrize("name", list(VARIANTS))
def test_variants_share_one_implementation(name):
    cfg = DCNNConfig.variant(name)
    model = DCNN(cfg)
    assert cfg.name == name
    assert hasattr(model, "gsp_combine") == cfg.gsp and hasattr(model, "lstm") == cfg.lstm
    out = model(torch.randn(3, 5, 512, 7))
    assert out.logits.shape == (3, 9) and out.features.shape == (3, 5, 256)
    conv = model.convolutions[0]
    bound = 2**0.5 * (3.0 / (512 * 3)) ** 0.5  # the paper's Xavier filler with the ReLU gain
    assert conv.weight.abs().max() <= bound and conv.weight.abs().max() > 0.9 * bound
    with pytest.raises(ValueError, match="unknown model 'm5'"):
        DCNNConfig.variant("m5")


def test_lstm_variants_use_the_window_and_m2_does_not():
    torch.manual_seed(0)
    spec = torch.randn(2, 5, 512, 7)
    m4 = DCNN(DCNNConfig.variant("m4")).eval()
    m2 = DCNN(DCNNConfig.variant("m2")).eval()
    changed = spec.clone()
    changed[:, 0] += 1.0  # only the oldest clip of the window differs
    assert not torch.allclose(m4(spec).logits, m4(changed).logits)
    assert torch.allclose(m2(spec).logits, m2(changed).logits)


def _fitted_frontend(config: FrontEndConfig = FrontEndConfig()) -> FrontEnd:
    torch.manual_seed(1)
    fe = FrontEnd(config)
    fe.fit_mean([torch.randn(4, 8820) * 0.1])
    return fe


@pytest.fixture
def model_and_frontend():
    fe = _fitted_frontend()
    return DCNN(DCNNConfig.variant("m4")), fe


@pytest.mark.parametrize("variant,normalisation", [("m4", "peak_db"), ("m2", "peak_db"), ("m4", "ratio")])
def test_streaming_agrees_with_batch_and_resets(variant, normalisation):
    fe = _fitted_frontend(FrontEndConfig(normalisation=normalisation))
    model = DCNN(DCNNConfig.variant(variant)).eval()
    clips = (np.random.default_rng(2).standard_normal((11, 8820)) * 0.05).astype(np.float32)
    batch = batch_beliefs(model, fe, clips)
    stream = StreamingClassifier(model, fe)
    assert isinstance(stream, BeliefSource)
    streamed = np.stack([check_belief(stream(c)) for c in clips])
    assert np.abs(batch - streamed).max() < 1e-5
    # After reset the LSTM window starts again: the first belief equals the first of a fresh run.
    stream.reset()
    assert np.abs(stream(clips[5]) - batch_beliefs(model, fe, clips[5:6])[0]).max() < 1e-5
    with pytest.raises(ValueError, match="shape"):
        stream(np.zeros(100, dtype=np.float32))
    with pytest.raises(ValueError, match="NaN"):
        stream(np.full(8820, np.nan, dtype=np.float32))


def test_beliefs_leave_the_model_in_the_mode_it_came_in(model_and_frontend):
    """batch_beliefs and StreamingClassifier set a model in training to eval mode and left it so:
    a validation call inside a training loop went on training without dropout."""
    model, fe = model_and_frontend
    clips = (np.random.default_rng(3).standard_normal((6, 8820)) * 0.05).astype(np.float32)
    model.eval()
    reference = batch_beliefs(model, fe, clips)
    model.train()
    model.fc[2].eval()  # a part the user froze stays frozen, the rest keeps training
    fe.train()
    assert np.array_equal(batch_beliefs(model, fe, clips), reference)  # classified in eval mode (no dropout)
    assert model.training and fe.training and not model.fc[2].training and model.fc[5].training
    stream = StreamingClassifier(model, fe)
    assert model.training and fe.training and not model.fc[2].training
    assert np.abs(np.stack([stream(c) for c in clips]) - reference).max() < 1e-5  # no dropout there either


@pytest.mark.parametrize("shape", [(2, 5, 8820), (8820,)])
def test_the_mean_spectrum_fits_on_windows_and_on_one_clip(shape):
    """fit_mean of the loader's window= batches (B, W, samples), or of one clip, failed on a size
    mismatch: each batch's bins were summed as if it were (B, bins, frames)."""
    audio = torch.randn(*shape) * 0.1
    clips = audio.reshape(-1, 8820)
    want = FrontEnd().fit_mean([clips])
    fe = FrontEnd()
    assert torch.allclose(fe.fit_mean([audio]), want, atol=1e-6)
    moments = fe.feature_moments([audio])
    assert moments.clips == len(clips) and moments.frames == 7 * len(clips)
    assert torch.allclose(fe.fit_mean(clips), want, atol=1e-6)  # a tensor of clips: one clip at a time
    with pytest.raises(TypeError, match="32768"):  # as the front end refuses integer samples
        fe.fit_mean([(clips * 32768).to(torch.int16)])


def test_checkpoint_round_trip_is_exact(model_and_frontend, tmp_path):
    model, fe = model_and_frontend
    path = tmp_path / "m.pt"
    save_checkpoint(path, model, fe, data_manifest_id="abc", extra={"epoch": 3})
    loaded = load_checkpoint(path)
    for a, b in zip(model.state_dict().values(), loaded.model.state_dict().values()):
        assert torch.equal(a, b)
    assert torch.equal(loaded.frontend.mean_spectrum, fe.mean_spectrum)
    assert loaded.meta["data_manifest_id"] == "abc" and loaded.meta["extra"]["epoch"] == 3
    clips = np.random.default_rng(3).standard_normal((3, 8820)).astype(np.float32) * 0.1
    assert np.array_equal(batch_beliefs(model, fe, clips), batch_beliefs(loaded.model, loaded.frontend, clips))


def test_a_full_disk_while_saving_a_checkpoint_says_so_and_keeps_the_old_file(model_and_frontend, tmp_path, monkeypatch):
    import errno
    from pathlib import Path

    model, fe = model_and_frontend
    path = tmp_path / "m.pt"
    save_checkpoint(path, model, fe, extra={"epoch": 1})

    def full(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_bytes", full)
    with pytest.raises(OSError, match=r"disk full while writing checkpoint .*m.pt': free some space"):
        save_checkpoint(path, model, fe, extra={"epoch": 2})
    monkeypatch.undo()
    assert load_checkpoint(path).meta["extra"]["epoch"] == 1 and [p.name for p in tmp_path.iterdir()] == ["m.pt"]


def test_checkpoint_mismatches_are_refused(model_and_frontend, tmp_path):
    model, fe = model_and_frontend
    path = tmp_path / "m.pt"
    save_checkpoint(path, model, fe)
    with pytest.raises(CheckpointError, match=r"for classes .*the same names in another order: load it with "
                       r"classes=None and reorder its probabilities, p\[\.\.\., \[8, 7, 6, 5, 4, 3, 2, 1, 0\]\]"):
        load_checkpoint(path, classes=tuple(reversed(TERRAIN_NAMES)))
    # Other names: which are missing and which unknown (0.28.0; the message listed both lists only).
    with pytest.raises(CheckpointError, match=r"expected; it lacks 'tarmac' and has 'asphalt' besides: use a checkpoint"):
        load_checkpoint(path, classes=("tarmac", *TERRAIN_NAMES[1:]))
    assert tuple(load_checkpoint(path, classes=None).meta["classes"]) == TERRAIN_NAMES  # the fix given loads it
    with pytest.raises(CheckpointError, match="44100 Hz audio, not 16000 Hz"):
        load_checkpoint(path, sample_rate=16000)
    truncated = tmp_path / "cut.pt"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CheckpointError, match=r"not a readable checkpoint, truncated, corrupt .*\); retrain"):
        load_checkpoint(truncated)
    damaged = tmp_path / "flipped.pt"  # bytes changed inside the weights: torch.load read them without a word
    data = bytearray(path.read_bytes())
    data[len(data) // 2: len(data) // 2 + 64] = bytes(64)
    damaged.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"flipped.pt: a damaged checkpoint: its record .* fails its CRC check"):
        load_checkpoint(damaged)
    import zipfile

    squeezed = tmp_path / "deflated.pt"  # a zip torch did not write (compressed), damaged: still a CheckpointError
    with zipfile.ZipFile(squeezed, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("m/data.pkl", bytes(range(256)) * 64)
    data = bytearray(squeezed.read_bytes())
    data[100:140] = bytes(40)
    squeezed.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="deflated.pt"):
        load_checkpoint(squeezed)
    text = tmp_path / "notes.pt"
    text.write_text("hello")
    with pytest.raises(CheckpointError, match="not a readable checkpoint") as caught:
        load_checkpoint(text)
    assert "weights_only" not in str(caught.value)  # torch's advice would mislead here
    # The right format tag, damaged content: refused by name, not a TypeError from deep inside.
    payload = torch.load(path, weights_only=True)
    for key, value in (("frontend_config", None), ("model_state", "x"), ("code_version", None), ("extra", [1])):
        torch.save({**payload, key: value}, tmp_path / "damaged.pt")
        with pytest.raises(CheckpointError, match=f"a damaged checkpoint: {key} missing"):
            load_checkpoint(tmp_path / "damaged.pt")
    for bad in ({"bogus": 1}, {"hop": 0}, {"sample_rate": "44100"}):  # a hop of 0 divided by zero
        torch.save({**payload, "frontend_config": {**payload["frontend_config"], **bad}}, tmp_path / "damaged.pt")
        with pytest.raises(CheckpointError, match="its front-end settings do not load"):
            load_checkpoint(tmp_path / "damaged.pt")
    # A configuration declaring a huge model is refused by its weights' shapes, before the model is built
    # (15,000 channels: gigabytes of weights allocated, then refused; peak memory rose with channels squared).
    huge = {**payload, "model_config": {**payload["model_config"], "channels": 15_000}}
    torch.save(huge, tmp_path / "huge.pt")
    with pytest.raises(CheckpointError, match=r"the weights do not fit the stored configuration \(\d+ weights differ "
                                              r"from the configuration's, first .*where \(15000,.*is configured\)"):
        load_checkpoint(tmp_path / "huge.pt")
    torch.save({**payload, "model_state": {k: v for k, v in payload["model_state"].items() if "lstm" not in k}},
               tmp_path / "short.pt")
    with pytest.raises(CheckpointError, match=r"weights differ from the configuration's, first '.*lstm.*': missing"):
        load_checkpoint(tmp_path / "short.pt")
    # ... and so is one declaring a huge front-end window (not a weight: 2**32 samples allocated 16 GB)
    wide = {**payload, "frontend_config": {**payload["frontend_config"], "n_fft": 2**20, "clip_samples": 2**20}}
    torch.save(wide, tmp_path / "wide.pt")
    with pytest.raises(CheckpointError, match=r"its front end's n_fft of 1,048,576 is beyond 65,536"):
        load_checkpoint(tmp_path / "wide.pt")
    with pytest.raises(CheckpointError, match="is a folder; give the .pt file"):
        load_checkpoint(tmp_path)
    foreign = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="not a terrain-gym DCNN checkpoint"):
        load_checkpoint(foreign)
    with pytest.raises(CheckpointError, match="does not exist; give the path of a .pt file .* or a shipped "
                                              "model's name: clean, noise-aware or mic-robust"):
        load_checkpoint(tmp_path / "missing.pt")


def test_shipped_model_names_resolve_to_their_files_and_other_values_to_paths():
    from classifiers.shipped import SHIPPED, resolve_checkpoint, shipped_checkpoint

    for name in SHIPPED:
        assert resolve_checkpoint(name) == shipped_checkpoint(name) and resolve_checkpoint(name).is_file()
    assert resolve_checkpoint("./clean") == Path("clean")  # a file of that name, spelt as a path
    assert resolve_checkpoint(Path("x/m.pt")) == Path("x/m.pt")
    assert load_checkpoint("clean").model.config.lstm  # load_checkpoint takes the names too


def test_a_shipped_checkpoint_is_known_by_its_content_however_it_is_named(model_and_frontend, tmp_path):
    import shutil

    from classifiers.shipped import is_shipped, shipped_checkpoint

    copy = tmp_path / "mine.pt"
    shutil.copy(shipped_checkpoint("noise-aware"), copy)
    assert is_shipped(shipped_checkpoint("clean")) and is_shipped(copy)
    model, fe = model_and_frontend
    save_checkpoint(tmp_path / "own.pt", model, fe)
    assert not is_shipped(tmp_path / "own.pt") and not is_shipped(tmp_path / "missing.pt")


def test_batch_inference_and_the_mean_refuse_bad_audio(model_and_frontend):
    model, fe = model_and_frontend
    n = fe.config.clip_samples
    for clips, message in ((np.zeros((0, n)), r"shape \(n >= 1"), (np.zeros(n), r"shape \(n >= 1"),
                           (np.zeros((2, n + 1)), r"shape \(n >= 1"), (np.full((3, n), np.nan), "NaN or infinite")):
        with pytest.raises(ValueError, match=message):
            batch_beliefs(model, fe, clips)
    before = fe.mean_spectrum.clone()
    with pytest.raises(ValueError, match="fit_mean: the clips contain NaN"):
        fe.fit_mean([torch.full((2, n), float("nan"))])
    assert torch.equal(fe.mean_spectrum, before)  # the saved mean is untouched
    for audio, kind in ((torch.zeros((2, n), dtype=torch.int16), "a torch.int16 tensor"),
                        (np.zeros((2, n), dtype=np.float32), "numpy.ndarray")):
        for call in (fe, lambda x: log_spectrogram(x, fe.config)):  # log_spectrogram too (a torch error)
            with pytest.raises(TypeError, match=f"front end takes a floating-point torch.Tensor .*got {kind}; .*from_numpy"):
                call(audio)
    assert fe(torch.zeros((0, n))).shape == (0, 512, 7)  # an empty batch (torch's FFT fails on one)


def test_beliefs_of_audio_that_is_not_a_clip_say_what_to_do(model_and_frontend):
    model, fe = model_and_frontend
    n = fe.config.clip_samples
    stream = StreamingClassifier(model, fe)
    for audio, hint in ((np.zeros(3 * n, np.float32), r"reshape\(-1, 8820\); one at any other rate is given whole to .*recording_beliefs"),
                        (np.zeros((0, n), np.float32), r"a clip is 8820 samples .*shorter audio makes none"),
                        (np.zeros((3, n, 2), np.float32), r"mix the channels to mono first")):
        with pytest.raises(ValueError, match=hint):
            batch_beliefs(model, fe, audio)
    with pytest.raises(ValueError, match=r"mix the channels to mono first"):
        stream(np.zeros((n, 2), np.float32))
    for call in (lambda a: batch_beliefs(model, fe, a[None]), stream):  # 16-bit samples were taken as they came
        with pytest.raises(ValueError, match=r"integer samples: give floats in \[-1, 1\] \(divide 16-bit samples by 32768"):
            call(np.zeros(n, np.int16))
    with pytest.warns(UserWarning, match=r"2 of 3 clips are digitally silent"):  # they read as a confident class
        batch_beliefs(model, fe, np.concatenate([np.zeros((2, n), np.float32), np.full((1, n), 0.01, np.float32)]))


def test_recording_beliefs_take_a_file_or_an_array_at_its_own_rate(tmp_path):
    import scipy.signal as sps
    import soundfile as sf

    from classifiers.streaming import recording_beliefs
    from terrain_gym.audio.clips import record_terrain

    audio = record_terrain("cobble", 0.6, 1.0, seed=1).audio  # 5 clips at 44.1 kHz
    sf.write(tmp_path / "c.wav", audio, 44100, subtype="FLOAT")
    clips = audio[: 5 * 8820].reshape(5, 8820)
    from classifiers.checkpoint import load_checkpoint
    from classifiers.shipped import shipped_checkpoint

    loaded = load_checkpoint(shipped_checkpoint("clean"))
    np.testing.assert_allclose(recording_beliefs(tmp_path / "c.wav"), batch_beliefs(loaded.model, loaded.frontend, clips),
                               atol=1e-6)
    stereo48 = np.repeat(sps.resample_poly(audio, 160, 147).astype(np.float32)[:, None], 2, axis=1)
    beliefs = recording_beliefs(stereo48, 48_000)
    assert beliefs.shape == (5, 9) and np.all(beliefs.argmax(1) == TERRAIN_NAMES.index("cobble"))
    for args, message in (((audio,), r"give the array's sample_rate \(the model takes 44100 Hz"),
                          ((audio[:4000], 44100), r"91 ms long, shorter than one 200 ms clip"),
                          (((audio * 32768).astype(np.int16), 44100), "integer samples"),
                          # a file at 4 kHz is refused, and so is an array (it was classified)
                          ((audio[:40000], 4000), r"the array: recorded at 4000 Hz, below the 8,000 Hz")):
        with pytest.raises(ValueError, match=message):
            recording_beliefs(*args)


def test_recording_beliefs_resample_to_a_checkpoint_of_another_rate(tmp_path):
    """recording_beliefs resamples to the checkpoint's rate, but loaded it as if it had to be
    44.1 kHz: a model of one's own at 16 kHz was refused ("expects 16000 Hz audio, not 44100 Hz")."""
    import soundfile as sf

    from classifiers.streaming import recording_beliefs

    config = FrontEndConfig(sample_rate=16_000, clip_samples=3_200, n_fft=1_024, hop=512, n_bins=256)
    fe = FrontEnd(config)
    torch.manual_seed(0)
    model = DCNN(DCNNConfig.variant("m4", n_bins=256, n_frames=config.n_frames)).eval()
    save_checkpoint(tmp_path / "m16k.pt", model, fe, data_manifest_id="x")
    audio = (np.random.default_rng(4).standard_normal(16_000) * 0.05).astype(np.float32)  # 1 s: 5 clips of 200 ms
    want = batch_beliefs(model, fe, audio.reshape(5, 3_200))
    np.testing.assert_allclose(recording_beliefs(audio, 16_000, checkpoint=tmp_path / "m16k.pt"), want, atol=1e-6)
    sf.write(tmp_path / "a.wav", audio, 16_000, subtype="FLOAT")
    np.testing.assert_allclose(recording_beliefs(tmp_path / "a.wav", checkpoint=tmp_path / "m16k.pt"), want, atol=1e-6)
    assert recording_beliefs(np.repeat(audio, 3), 48_000, checkpoint=tmp_path / "m16k.pt").shape == (5, 9)


def test_checkpoint_extras_of_other_types_are_stored_readably_or_refused(model_and_frontend, tmp_path):
    from pathlib import Path

    model, fe = model_and_frontend
    path = tmp_path / "m.pt"
    # A Path or a numpy number used to make a file that its own load then called corrupt.
    save_checkpoint(path, model, fe, extra={"data": Path("/d"), "acc": np.float64(0.9), "n": np.int64(3),
                                            "curve": np.arange(3.0), "pairs": (1, [np.float32(2.0)])})
    extra = load_checkpoint(path).meta["extra"]
    assert extra["data"] == "/d" and type(extra["acc"]) is float and extra["acc"] == 0.9 and extra["n"] == 3
    assert torch.equal(extra["curve"], torch.arange(3.0, dtype=torch.float64)) and extra["pairs"] == (1, [2.0])
    # A str subclass (torch.__version__ is one) pickled as itself, which a weights-only load refused.
    save_checkpoint(path, model, fe, extra={"torch": torch.__version__})
    assert type(load_checkpoint(path).meta["extra"]["torch"]) is str
    import enum  # a subclass is stored as its value, whatever its own str() or int() says

    class Mode(str, enum.Enum):
        CLEAN = "clean"

    class Level(enum.IntEnum):
        LOW = 3

        def __int__(self) -> int:
            return 99

    save_checkpoint(path, model, fe, extra={"mode": Mode.CLEAN, "level": Level.LOW})
    assert load_checkpoint(path).meta["extra"] == {"mode": "clean", "level": 3}
    with pytest.raises(TypeError, match=r"checkpoint extra\['f'\]: a builtin_function_or_method cannot be stored"):
        save_checkpoint(tmp_path / "f.pt", model, fe, extra={"f": len})
    with pytest.raises(TypeError, match="takes a DCNN and a FrontEnd, got FrontEnd and DCNN"):
        save_checkpoint(tmp_path / "s.pt", fe, model)
    with pytest.raises(ValueError, match="classes must be 9 names"):
        save_checkpoint(tmp_path / "c.pt", model, fe, classes="asphalt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.pt"]  # nothing written for the refused ones


def test_nan_weights_and_a_front_end_of_another_size_are_refused(model_and_frontend, tmp_path):
    model, fe = model_and_frontend
    short = FrontEnd(FrontEndConfig(clip_samples=4410))  # 3 frames, the model takes 7
    for make in (lambda: StreamingClassifier(model, short), lambda: batch_beliefs(model, short, np.zeros((1, 4410))),
                 lambda: save_checkpoint(tmp_path / "x.pt", model, short)):
        with pytest.raises(ValueError, match=r"front end makes 512 x 3 spectrograms .* model takes 512 x 7"):
            make()
    path = tmp_path / "nan.pt"
    save_checkpoint(path, model, fe)
    payload = torch.load(path, weights_only=True)
    kept = fe.mean_spectrum[3].item()
    fe.mean_spectrum[3] = float("nan")  # e.g. a diverged run's
    try:  # saving refuses what loading would refuse, and leaves the file there as it was
        with pytest.raises(ValueError, match="front-end weights 'mean_spectrum' hold NaN.*not saved"):
            save_checkpoint(path, model, fe)
    finally:
        fe.mean_spectrum[3] = kept
    assert torch.equal(load_checkpoint(path).frontend.mean_spectrum, fe.mean_spectrum)
    payload["frontend_state"]["mean_spectrum"][3] = float("nan")  # a file damaged some other way
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match="front-end weights 'mean_spectrum' hold NaN"):
        load_checkpoint(path)


def test_model_settings_are_checked():
    for bad, message in ((dict(window=0), "window must be a whole number >= 1"),
                         (dict(channels=0), "channels must be a whole number >= 1"),
                         (dict(channels=8.5), "channels must be a whole number"),
                         (dict(n_classes=1), "n_classes must be a whole number >= 2"),
                         (dict(gsp="no"), "gsp must be True or False"),
                         (dict(dropout=1.0), r"dropout must be a probability in \[0, 1\)")):
        with pytest.raises(ValueError, match=message):
            DCNNConfig(**bad)
    with pytest.raises(ValueError, match="model 'm1' sets gsp=False and lstm=False; choose the model"):
        DCNNConfig.variant("m1", gsp=True)


def test_metrics_follow_their_definitions():
    from sklearn.metrics import precision_score, recall_score

    from classifiers.metrics import confusion_of, metrics_from_confusion

    # 3 classes present; class 2 is never predicted (precision 0), class 5 only predicted (not averaged).
    truth = np.array([0, 0, 0, 1, 1, 2, 2, 2, 2, 0])
    predicted = np.array([0, 0, 1, 1, 1, 0, 5, 1, 0, 5])
    m = metrics_from_confusion(confusion_of(truth, predicted))
    present = np.unique(truth)
    assert m["n"] == 10 and m["accuracy"] == pytest.approx(0.4)  # a fraction, not %
    assert m["macro_precision"] == pytest.approx(precision_score(truth, predicted, labels=present, average="macro",
                                                                 zero_division=0))
    assert m["macro_recall"] == pytest.approx(recall_score(truth, predicted, labels=present, average="macro"))
    assert m["per_class_recall"][TERRAIN_NAMES[0]] == pytest.approx(0.5)
    assert m["per_class_recall"][TERRAIN_NAMES[2]] == 0.0 and m["per_class_recall"][TERRAIN_NAMES[5]] is None
    assert m["confusion"][2][5] == 1 and m["confusion"][0][1] == 1  # rows true, columns predicted


def test_metrics_over_no_window_are_none_not_zero_and_say_so(recwarn):
    """A model whose window is longer than every patch has no window within one terrain: that was
    reported as "accuracy 0.00 % on the 0 windows" after two notes "Mean of empty slice"."""
    from classifiers.evaluate import SNR_GRID_DB, format_report, snr_table_markdown
    from classifiers.metrics import metrics_from_confusion

    empty = metrics_from_confusion(np.zeros((9, 9), dtype=np.int64))
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]
    assert empty["n"] == 0 and empty["accuracy"] is None
    assert empty["macro_precision"] is None and empty["macro_recall"] is None
    every = metrics_from_confusion(np.diag(np.full(9, 2)))
    noisy = {f"{s:g}": 0.5 for s in SNR_GRID_DB}
    result = {**every, "split": "test", "excluded_slow": 0, "min_speed_mps": 0.1, "episodes_seen_in_training": [],
              "splits_evaluated": ["test"], "within_terrain": empty, "by_speed": {}, "by_trailing_clips": {},
              "snr_grid": {"white": {"clean": 1.0, **noisy}}, "snr_mean": noisy,
              "snr_grid_within_terrain": {"white": {"clean": None, **{k: None for k in noisy}}},
              "snr_mean_within_terrain": {k: None for k in noisy}}
    report = format_report(result, "data")
    assert "on the 0 windows" not in report and "no window lies within one terrain" in report
    assert "| white | - | - | - | - | - | - | - |" in snr_table_markdown(result, within_terrain=True)
    assert "| white | 100.0 | 50.0 | 50.0 | 50.0 | 50.0 | 50.0 | 50.0 |" in snr_table_markdown(result)
