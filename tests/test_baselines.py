"""The hand-crafted baselines (classifiers/baselines.py): features, classifiers, errors."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("librosa")
pytest.importorskip("sklearn")

from classifiers.baselines import (
    CLASSIFIERS,
    FEATURE_DIMS,
    FEATURE_SETS,
    FRAME_LENGTH,
    HOP_LENGTH,
    PAPER_TABLE1,
    BaselineTable,
    extract_features,
    lpc_autocorrelation,
    lpc_to_lpcc,
    lpc_to_lsf,
    run_baselines,
)
from terrain_gym.dataset.generator import GenerateParams, generate
from terrain_gym.dataset.shards import SHARD_FIELDS, read_manifest, read_shard, sha256_of, write_npz

SR = 44100
N = 8820  # 200 ms
T = np.arange(N) / SR


def tone(f: float, amplitude: float = 0.5) -> np.ndarray:
    return (amplitude * np.sin(2 * np.pi * f * T)).astype(np.float32)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three episodes (train, val, test), about 70 pure 200 ms clips each; ~4 s to generate."""
    root = tmp_path_factory.mktemp("baselines") / "ds"
    generate(root, GenerateParams(hours=0.011, seed=7, seconds_per_class=1.5))
    return root


def derived_dataset(src: Path, dst: Path, keep_split: dict[str, str | None], one_class: int | None = None) -> Path:
    """A copy of ``src`` whose episodes get new splits (None drops one); ``one_class`` keeps
    only that class's clips in every shard."""
    manifest = copy.deepcopy(read_manifest(src))
    (dst / "shards").mkdir(parents=True)
    episodes = []
    for ep in manifest["episodes"]:
        new = keep_split.get(ep["split"], ep["split"])
        if new is None:
            continue
        arrays = read_shard(src / ep["shard"])
        if one_class is not None:
            rows = arrays["terrain"] == one_class
            arrays = {k: v[rows] for k, v in arrays.items()}
        write_npz(dst / ep["shard"], arrays, SHARD_FIELDS)
        manifest["files"][ep["shard"]] = {"sha256": sha256_of(dst / ep["shard"])}
        episodes.append({**ep, "split": new})
    manifest["episodes"] = episodes
    (dst / "manifest.json").write_text(json.dumps(manifest))
    return dst


# -- features on known signals ---------------------------------------------------------------------
def test_baselines_help_names_the_feature_sets_and_classifiers(capsys: pytest.CaptureFixture[str]) -> None:
    # --help said "feature sets (default: all)" and "classifiers (default: all)", and the README
    # names no classifier: linear_svm, rbf_svm and knn were found only by a refused guess.
    from terrain_gym import cli

    assert cli.BASELINE_FEATURES == tuple(FEATURE_SETS) and cli.BASELINE_CLASSIFIERS == tuple(CLASSIFIERS)
    with pytest.raises(SystemExit):
        cli.main(["baselines", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "feature sets, of: " + ", ".join(FEATURE_SETS) in text
    assert "classifiers, of: " + ", ".join(CLASSIFIERS) in text


def test_every_feature_set_has_its_dimension_and_is_finite() -> None:
    rng = np.random.default_rng(0)
    audio = np.stack([tone(1000), 0.1 * rng.standard_normal(N), np.zeros(N), tone(440, 0.99),
                      np.clip(rng.standard_normal(N), -1, 1)]).astype(np.float32)
    expected = {"ginna": 5, "shape": 4, "ginna_shape": 8, "mfcc_chroma": 24, "timbral": 19, "cepstral": 35}
    assert set(FEATURE_SETS) == set(expected) and dict(FEATURE_DIMS) == expected
    for name, fn in FEATURE_SETS.items():
        X = fn(audio, SR)
        assert X.shape == (5, expected[name]) and X.dtype == np.float64, name
        assert np.all(np.isfinite(X)), f"{name}: non-finite features (the silent clip?)"
        # a clip's features do not depend on the other clips of its batch
        np.testing.assert_allclose(fn(audio[1:2], SR)[0], X[1], rtol=1e-5, atol=1e-6, err_msg=name)


def test_tone_zcr_centroid_rolloff() -> None:
    f = 1000.0
    zcr, ste, centroid, rolloff, flux = FEATURE_SETS["ginna"](tone(f)[None], SR)[0]
    assert zcr == pytest.approx(2 * f / SR, rel=0.02)
    assert ste == pytest.approx(0.5 ** 2 / 2 * np.mean(np.hamming(FRAME_LENGTH) ** 2), rel=0.02)
    assert centroid == pytest.approx(f, rel=0.03)
    assert f - SR / FRAME_LENGTH <= rolloff <= f + 2 * SR / FRAME_LENGTH
    assert flux < 0.05  # a steady tone hardly changes from frame to frame
    timbral = FEATURE_SETS["timbral"](tone(f)[None], SR)[0]
    assert timbral[6] == pytest.approx(2 * f / SR, rel=0.02) and timbral[7] < 1e-6  # ZCR mean, variance


def test_white_noise_spectral_shape() -> None:
    noise = (0.1 * np.random.default_rng(1).standard_normal((3, N))).astype(np.float32)
    centroid, spread, skew, kurt = FEATURE_SETS["shape"](noise, SR).mean(axis=0)
    # a flat spectrum on [0, fs/2] is a uniform distribution: mean fs/4, sd fs/(4 sqrt 3), skew 0, excess -1.2
    assert centroid == pytest.approx(SR / 4, rel=0.03)
    assert spread == pytest.approx(SR / (4 * np.sqrt(3)), rel=0.03)
    assert abs(skew) < 0.05 and kurt == pytest.approx(-1.2, abs=0.05)
    tonal = FEATURE_SETS["shape"](tone(2000)[None], SR)[0]
    assert tonal[1] < spread / 20 and tonal[2] > 1  # a tone: narrow, skewed to the right


def test_shape_moments_agree_with_librosa() -> None:
    import librosa
    audio = np.stack([tone(700) + tone(5000, 0.2), 0.05 * np.random.default_rng(2).standard_normal(N)]).astype(np.float32)
    S = np.abs(librosa.stft(audio, n_fft=FRAME_LENGTH, hop_length=HOP_LENGTH, window="hamming", center=False)) ** 2
    ours = FEATURE_SETS["shape"](audio, SR)
    np.testing.assert_allclose(ours[:, 0], librosa.feature.spectral_centroid(S=S, sr=SR)[:, 0].mean(-1), rtol=1e-4)
    np.testing.assert_allclose(ours[:, 1], librosa.feature.spectral_bandwidth(S=S, sr=SR)[:, 0].mean(-1), rtol=1e-4)


def test_mfcc_chroma_counts_and_pitch_class() -> None:
    import librosa
    audio = tone(440)[None]  # A4
    X = FEATURE_SETS["mfcc_chroma"](audio, SR)[0]
    mfcc, chroma = X[:12], X[12:]
    assert len(mfcc) == 12 and len(chroma) == 12
    assert int(np.argmax(chroma)) == 9  # C C# D D# E F F# G G# A: A is index 9
    S = np.abs(librosa.stft(audio, n_fft=FRAME_LENGTH, hop_length=HOP_LENGTH, window="hamming", center=False)) ** 2
    mel = librosa.feature.melspectrogram(S=S, sr=SR, n_mels=40)
    reference = librosa.feature.mfcc(S=librosa.power_to_db(mel, top_db=None), n_mfcc=13)[0].mean(-1)
    np.testing.assert_allclose(mfcc, reference[:12], rtol=1e-4, atol=1e-3)
    cep = FEATURE_SETS["cepstral"](audio, SR)[0]
    np.testing.assert_allclose(cep[:13], reference, rtol=1e-4, atol=1e-3)  # cepstral: 13 MFCCs first


def test_timbral_low_energy_fraction() -> None:
    burst = np.zeros(N, dtype=np.float32)
    burst[: N // 4] = tone(800)[: N // 4]
    low_energy = FEATURE_SETS["timbral"](burst[None], SR)[0, 8]
    n_frames = 1 + (N - FRAME_LENGTH) // HOP_LENGTH
    loud = np.ceil((N // 4) / HOP_LENGTH)  # frames that overlap the burst, at most
    assert (n_frames - loud - 1) / n_frames <= low_energy <= 0.85


def test_lpc_recovers_an_ar2_process() -> None:
    rng = np.random.default_rng(3)
    e = rng.standard_normal(40000)
    x = np.zeros_like(e)
    for n in range(2, len(x)):
        x[n] = 1.5 * x[n - 1] - 0.8 * x[n - 2] + e[n]
    a, err = lpc_autocorrelation(x[None, 1000:], order=2)
    np.testing.assert_allclose(a[0], [1.0, -1.5, 0.8], atol=0.02)
    assert err[0] / len(x[1000:]) == pytest.approx(1.0, rel=0.05)  # unit innovation variance
    silent, _ = lpc_autocorrelation(np.zeros((2, 1024)), order=10)
    np.testing.assert_array_equal(silent, np.eye(1, 11).repeat(2, axis=0))


def test_lpcc_is_the_cepstrum_of_the_all_pole_model() -> None:
    rng = np.random.default_rng(4)
    a, _ = lpc_autocorrelation(rng.standard_normal((1, 2048)).cumsum(axis=1) * np.hamming(2048), order=10)
    c = lpc_to_lpcc(a, 12)[0]
    # min-phase 1/A: complex cepstrum c_n = 2 * real cepstrum for n >= 1
    spectrum = np.fft.fft(a[0], 8192)
    real_cepstrum = np.fft.ifft(-np.log(np.abs(spectrum))).real
    np.testing.assert_allclose(c, 2 * real_cepstrum[1:13], atol=1e-6)


def test_lsf_interlace_and_bracket_the_resonance() -> None:
    r, w0 = 0.95, 0.6
    a2 = np.array([[1.0, -2 * r * np.cos(w0), r * r]])
    lsf2 = lpc_to_lsf(a2)[0]
    assert lsf2[0] < w0 < lsf2[1]
    rng = np.random.default_rng(5)
    a, _ = lpc_autocorrelation(rng.standard_normal((20, 1024)) * np.hamming(1024), order=10)
    lsf = lpc_to_lsf(a)
    assert lsf.shape == (20, 10) and np.all(lsf > 0) and np.all(lsf < np.pi) and np.all(np.diff(lsf, axis=1) > 0)
    for row, poly in zip(lsf, a):  # against numpy's roots, one polynomial at a time
        ext = np.append(poly, 0.0)
        angles = np.concatenate([np.angle(np.roots(ext + ext[::-1])), np.angle(np.roots(ext - ext[::-1]))])
        reference = np.sort(angles[(angles > 1e-6) & (angles < np.pi - 1e-6)])
        np.testing.assert_allclose(row, reference, atol=1e-7)
    with pytest.raises(ValueError, match="even"):
        lpc_to_lsf(np.ones((1, 4)))


def test_bad_audio_is_refused() -> None:
    with pytest.raises(ValueError, match="too short"):
        FEATURE_SETS["ginna"](np.zeros((2, 1000), np.float32), SR)
    with pytest.raises(ValueError, match="n_clips, n_samples"):
        FEATURE_SETS["ginna"](np.zeros((2, 2, N), np.float32), SR)
    with pytest.raises(ValueError, match=r"floating point in \[-1, 1\], got int16 samples; .* x / 32768"):
        FEATURE_SETS["ginna"](np.zeros((2, N), np.int16), SR)  # energies would come out 32768^2 too large
    with pytest.raises(ValueError, match="sample_rate must be a whole number of Hz"):
        FEATURE_SETS["ginna"](np.zeros((2, N), np.float32), 44.1)


# -- on a generated dataset ------------------------------------------------------------------------
def test_extract_features_streams_a_balanced_subset(dataset: Path) -> None:
    X, y = extract_features(dataset, "train", "timbral")
    assert X.shape == (len(y), 19) and np.all(np.isfinite(X))
    assert set(np.unique(y)) <= set(range(9)) and len(np.unique(y)) >= 5
    Xs, ys = extract_features(dataset, "train", "cepstral", max_clips=27, seed=1)
    assert Xs.shape == (27, 35)
    counts = np.bincount(ys, minlength=9)
    full = np.bincount(y, minlength=9)
    assert counts.max() - counts[full >= 3].min() <= 1  # round-robin over the classes


def test_every_combination_runs_and_the_best_beats_chance(dataset: Path) -> None:
    table = run_baselines(dataset, max_clips_per_split=60, seed=0, progress=False)
    assert isinstance(table, BaselineTable)
    assert len(table.results) == len(FEATURE_SETS) * len(CLASSIFIERS)
    for r in table.results:
        assert 0.0 <= r.accuracy <= 1.0 and 0.0 <= r.precision_macro <= 1.0 and 0.0 <= r.recall_macro <= 1.0
        assert r.fit_s > 0 and r.n_test == 60
    assert table.best().accuracy > 2.5 / 9, table.format(details=True)
    text = table.format(details=True)
    for label in ("SVM linear", "SVM RBF", "k-NN", "Ginna", "Cepstral", "Timbral", "89.93"):
        assert label in text
    assert table.get("cepstral", "linear_svm").paper_accuracy == PAPER_TABLE1["Cepstral"]["linear_svm"][0] == 89.93
    # The rows also name the macro averages as evaluate-classifier's JSON does (0.28.0).
    row = table.as_rows()[0]
    assert (row["macro_precision"], row["macro_recall"]) == (row["precision_macro"], row["recall_macro"])


def test_clips_slower_than_min_speed_are_left_out_as_dcnn_st_does(dataset: Path, tmp_path: Path) -> None:
    # The clips DCNN-ST trains and is scored on (WindowSet's), not also the slow ones (mostly motor hum).
    from classifiers.train import WindowSet

    everything = extract_features(dataset, "test", "ginna", min_speed_mps=0.0)[1]
    moving = extract_features(dataset, "test", "ginna")[1]
    windows = WindowSet(dataset, "test", 1, 0.1)
    assert len(moving) == len(windows) < len(everything)
    table = run_baselines(dataset, feature_sets=["ginna"], classifiers=["knn"], progress=False)
    slow = sum(int((d["pure"] & (d["speed_mps"] < 0.1)).sum())
               for d in (read_shard(dataset / ep["shard"]) for ep in read_manifest(dataset)["episodes"]))
    assert table.n_test == len(moving) and table.excluded_slow == slow > 0
    assert f"{slow} slower left out" in table.format()
    record = json.loads(json.dumps(table.as_dict()))  # what --json writes: the run's facts and every cell
    assert record["min_speed_mps"] == 0.1 and record["excluded_slow"] == slow and record["n_test"] == len(moving)
    from terrain_gym import __version__
    from terrain_gym.dataset.shards import manifest_id

    assert (record["seed"], record["max_clips_per_split"], record["code_version"]) == (0, None, __version__)
    assert record["data_manifest_id"] == manifest_id(dataset)  # what identifies the run for a rerun
    assert record["results"][0]["accuracy"] == record["best"]["accuracy"] == table.results[0].accuracy
    with pytest.raises(ValueError, match=r"no clip moving at 9 m/s or faster .* lower --min-speed"):
        run_baselines(dataset, feature_sets=["ginna"], classifiers=["knn"], progress=False, min_speed_mps=9)
    with pytest.raises(ValueError, match="--min-speed must be a finite number >= 0"):
        extract_features(dataset, "test", "ginna", min_speed_mps=float("nan"))


def test_a_subset_of_names_and_literal_zero_mean(dataset: Path) -> None:
    import dataclasses

    table = run_baselines(dataset, feature_sets=["ginna"], classifiers="knn", max_clips_per_split=30,
                          progress=False, with_std=False, use_val=False)
    assert [(r.feature_set, r.classifier) for r in table.results] == [("ginna", "knn")]
    assert table.n_train == 30 and not table.with_std and "centred" in table.format()
    # A tie for the best cell is said (only the first in table order was named).
    tied = dataclasses.replace(table, results=[*table.results, dataclasses.replace(table.results[0], classifier="svm_rbf")])
    assert "(tied with ginna + svm_rbf)" in tied.format() and "tied" not in table.format()


def test_bad_names_and_datasets_raise_clear_errors(dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"unknown feature set 'mfcc'.*ginna, shape"):
        run_baselines(dataset, feature_sets=["mfcc"], progress=False)
    with pytest.raises(ValueError, match=r"unknown classifier 'svm'.*linear_svm, rbf_svm, knn"):
        run_baselines(dataset, classifiers=["svm"], progress=False)
    with pytest.raises(ValueError, match="unknown feature set"):
        extract_features(dataset, "train", "nope")
    with pytest.raises(ValueError, match=r"unknown split 'training'.*train, val, test"):
        extract_features(dataset, "training", "ginna")
    no_test = derived_dataset(dataset, tmp_path / "no_test", {"test": None})
    from classifiers import baselines

    def no_extraction(*args, **kwargs):  # told before any features are extracted (the training split's were)
        raise AssertionError("features extracted before the empty test split was told")
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(baselines, "_extract", no_extraction)
        with pytest.raises(ValueError, match="split 'test' .* is empty"):
            run_baselines(no_test, feature_sets=["ginna"], classifiers=["knn"], progress=False)
    one_class = derived_dataset(dataset, tmp_path / "one_class", {}, one_class=4)
    with pytest.raises(ValueError, match="at least 2"):
        run_baselines(one_class, feature_sets=["ginna"], classifiers=["knn"], progress=False)
    with pytest.raises(ValueError, match="not a generated dataset"):
        run_baselines(tmp_path / "missing", progress=False)
    with pytest.raises(ValueError, match=r"needs at least 3 training clips of each class; class \w+ has [12]: raise --max-clips"):
        run_baselines(dataset, feature_sets=["ginna"], classifiers=["knn"], max_clips_per_split=5, progress=False,
                      use_val=False)
    with pytest.raises(ValueError, match="--seed must be a whole number >= 0"):
        extract_features(dataset, "train", "ginna", max_clips=10, seed=-1)
