"""Training and evaluating DCNN-ST on a small generated dataset (fast enough for CI)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from dataclasses import asdict

import numpy as np
import pytest
import torch

from classifiers.checkpoint import load_checkpoint
from classifiers.evaluate import accuracy_by_speed, evaluate_checkpoint
from classifiers.train import (TrainConfig, WindowSet, _corrupt, _run_scenes, epoch_order, poly_lr, settings_differ,
                               train)
from classifiers.shipped import shipped_checkpoint
from terrain_gym.cli import main
from terrain_gym.audio.noise import NOISE_CATEGORIES, NoiseAwareSampler, NoiseBank, measure_snr_db, mix_at_snr
from terrain_gym.dataset.generator import GenerateParams, generate
from terrain_gym.terrains import TERRAIN_NAMES

SMALL = dict(channels=32, fc_units=64, lstm_units=32)  # narrow layers: seconds on two CPU cores


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("cls") / "data"
    # 14 episodes, 12 for training; two workers, since the bytes are the same (tested) and it is the suite's longest set-up
    generate(root, GenerateParams(hours=0.05, seed=11, seconds_per_class=1.5), workers=2)
    return root


def test_poly_learning_rate():
    assert poly_lr(0.01, 0, 100, 0.9) == 0.01
    assert poly_lr(0.01, 100, 100, 0.9) == 0.0
    assert poly_lr(0.01, 50, 100, 1.0) == pytest.approx(0.005)


@pytest.fixture(scope="module")
def trained(small_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("model") / "m2.pt"
    # M2 at the paper's learning rate; small batches give enough SGD steps in seconds (20 epochs: val 0.70,
    # test 0.51 in session 23, 40 gave 0.74 / 0.60 in twice the time; chance is 0.11).
    cfg = TrainConfig(data=str(small_dataset), out=str(out), model="m2", epochs=20, patience=20, batch_size=32,
                      lr=0.01, augment=False, seed=0)
    return out, train(cfg, progress=False, log=lambda s: None)


def test_tiny_training_run_learns_well_above_chance(trained, small_dataset):
    out, result = trained
    assert result["best_val_accuracy"] > 0.3  # chance: 1/9 = 0.11
    test = evaluate_checkpoint(out, small_dataset)
    assert test["split"] == "test" and test["accuracy"] > 0.3
    assert test["episodes_seen_in_training"] == []  # its own data's test split: held out
    # The report says what it evaluated by content: the checkpoint's SHA-256 and the data's manifest id.
    from terrain_gym.dataset.shards import manifest_id
    from terrain_gym.fileio import sha256_of

    assert test["checkpoint_sha256"] == sha256_of(out) and test["seed"] == 0
    assert test["data_manifest_id"] == manifest_id(small_dataset) == load_checkpoint(out).meta["data_manifest_id"]
    assert np.array(test["confusion"]).sum() == test["n"]
    # Rows are the true classes, in the order of "classes": row sums count each class's windows.
    assert test["classes"] == list(TERRAIN_NAMES) and test["confusion_axes"].startswith("rows: true class")
    for k, name in enumerate(test["classes"]):
        row = np.array(test["confusion"][k])
        if row.sum():
            assert test["per_class_recall"][name] == pytest.approx(row[k] / row.sum())
    assert result["best_epoch"] == max(result["history"], key=lambda e: e["val_accuracy"])["epoch"]
    inside = test["within_terrain"]
    assert 0 < inside["n"] <= test["n"] and np.array(inside["confusion"]).sum() == inside["n"]
    # The speed groups partition the windows, and their hits add up to the overall accuracy.
    groups = test["by_speed"].values()
    for prefix, whole in (("", test), ("within_terrain_", inside)):
        assert sum(g[prefix + "n"] for g in groups) == whole["n"]
        hits = sum(g[prefix + "n"] * g[prefix + "accuracy"] for g in groups if g[prefix + "n"])
        assert hits == pytest.approx(whole["accuracy"] * whole["n"])
    assert test["by_speed"]["0-0.1"]["within_terrain_n"] == 0  # a clip under 0.1 m/s is not "within"
    # So do the groups by clips on the label's terrain at the window's end (an M2: window 1).
    trailing = test["by_trailing_clips"]
    assert list(trailing) == ["1"] and trailing["1"]["n"] == test["n"]
    assert trailing["1"]["accuracy"] == pytest.approx(test["accuracy"])
    meta = load_checkpoint(out).meta
    assert meta["data_manifest_id"] and meta["extra"]["train_config"]["model"] == "m2"


def test_speed_groups_hold_a_stopped_robots_slightly_negative_speeds():
    from types import SimpleNamespace
    data = SimpleNamespace(slowest_mps=np.array([-0.0003, 0.0, 0.1, 0.12, 0.15, 0.3, 1.2]),
                           window_labels=np.zeros(7, dtype=np.int64), within_terrain=np.ones(7, dtype=bool))
    groups = accuracy_by_speed(data, np.zeros(7, dtype=np.int64))
    assert {k: g["n"] for k, g in groups.items()} == {"0-0.1": 2, "0.1-0.15": 2, "0.15-0.3": 1, "0.3-inf": 2}


def test_windows_within_one_terrain_are_those_of_pure_moving_clips_of_one_class(small_dataset):
    from terrain_gym.dataset.shards import read_shard, shard_paths

    data = WindowSet(small_dataset, "test", 5, 0.1)
    shard = read_shard(shard_paths(small_dataset, "test")[0][0])
    ok = shard["pure"] & (shard["speed_mps"] >= 0.1)
    for r in np.flatnonzero(data.index[:, 0] == 0):
        i = data.index[r, 1]
        clips = range(max(i - 4, 0), i + 1)
        expected = all(ok[c] and shard["terrain"][c] == shard["terrain"][i] for c in clips)
        assert data.within_terrain[r] == expected
        assert data.slowest_mps[r] == shard["speed_mps"][list(clips)].min()
        # The run of clips of the window's class at its end (a window at the episode's start
        # repeats its first clip).
        same = [bool(shard["pure"][c] and shard["terrain"][c] == shard["terrain"][i])
                for c in [max(c, 0) for c in range(i - 4, i + 1)][::-1]]
        assert data.trailing_clips[r] == (same.index(False) if False in same else 5)
    assert data.within_terrain.any() and not data.within_terrain.all()  # the course has boundaries
    # Windows just past a boundary exist, and every window ends in a clip of its class.
    assert set(np.unique(data.trailing_clips)) <= {1, 2, 3, 4, 5} and (data.trailing_clips < 5).any()


def test_the_loader_streams_the_windows_train_classifier_trains_on(small_dataset):
    from terrain_gym.dataset.loader import make_loader

    windows = WindowSet(small_dataset, "val", 5, 0.1)
    audio, labels = windows.batch(np.arange(len(windows)))
    loader = make_loader(small_dataset, "val", batch_size=10_000, window=5, shuffle=False, min_speed_mps=0.1)
    batch = next(iter(loader))
    assert batch["audio"].shape == audio.shape  # (windows, 5, clip samples), in episode and clip order
    assert torch.equal(batch["audio"], audio) and torch.equal(batch["terrain"], labels)
    assert torch.equal(batch["within_terrain"], torch.from_numpy(windows.within_terrain))
    with pytest.raises(ValueError, match="window must be a whole number >= 1"):
        make_loader(small_dataset, "val", window=0)


def test_runs_of_windows_share_clip_features_exactly(small_dataset):
    import torch

    from classifiers.dcnn import DCNN, DCNNConfig
    from classifiers.frontend import FrontEnd, FrontEndConfig

    order = epoch_order(100, 8, np.random.default_rng(0))
    assert sorted(order) == list(range(100)) and all(np.diff(order[:8]) == 1) and order[0] % 8 == 0
    data = WindowSet(small_dataset, "train", 5, 0.1)
    frontend = FrontEnd(FrontEndConfig())
    data.cache_log_spectrograms(frontend.config)
    model = DCNN(DCNNConfig.variant("m4", window=5, **SMALL)).eval()
    rows = epoch_order(len(data), 16, np.random.default_rng(1))[:64]
    keys, shared, labels = data.shared_clips(rows)
    assert len(keys) < 2 * len(rows)  # runs of 16 windows need 20 clips, not 80
    with torch.no_grad():
        specs, expected_labels = data.batch_log_spectrograms(rows)
        expected = model(frontend.from_log_spectrogram(specs)).logits
        got = model.head(model.clip_features(frontend.from_log_spectrogram(data.clip_log_spectrograms(keys)))[shared])
    assert torch.equal(labels, expected_labels) and torch.allclose(got, expected, atol=1e-5)
    with pytest.raises(ValueError, match="--run-length must be in"):
        TrainConfig(data="d", out="x.pt", run_length=0)


def test_boundary_weight_weighs_the_windows_outside_one_terrain(small_dataset, tmp_path):
    from classifiers.train import window_loss

    logits = torch.tensor([[2.0, 0.0], [0.0, 2.0], [0.0, 2.0]])
    labels = torch.tensor([0, 0, 1])
    per_window = torch.nn.functional.cross_entropy(logits, labels, reduction="none")
    assert torch.allclose(window_loss(logits, labels), per_window.mean())
    assert torch.allclose(window_loss(logits, labels, torch.ones(3)), per_window.mean())
    # Weight 3 on the misclassified second window: (l0 + 3 l1 + l2) / 5.
    weighted = window_loss(logits, labels, torch.tensor([1.0, 3.0, 1.0]))
    assert torch.allclose(weighted, (per_window[0] + 3 * per_window[1] + per_window[2]) / 5)
    assert weighted > per_window.mean()
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="--boundary-weight must be a positive number"):
            TrainConfig(data="d", out="x.pt", boundary_weight=bad)
    # A short run with the weight trains, and its checkpoint records the setting.
    out = tmp_path / "bw.pt"
    cfg = TrainConfig(data=str(small_dataset), out=str(out), model="m4", epochs=1, patience=1, batch_size=32,
                      run_length=8, seed=0, boundary_weight=3.0, max_windows=64, **SMALL)
    train(cfg, progress=False, log=lambda s: None)
    assert load_checkpoint(out).meta["extra"]["train_config"]["boundary_weight"] == 3.0


def test_training_on_runs_learns_and_fine_tunes_with_noise(trained, small_dataset, tmp_path):
    base = dict(data=str(small_dataset), model="m4", batch_size=32, run_length=8, seed=0, **SMALL)
    result = train(TrainConfig(out=str(tmp_path / "runs.pt"), epochs=25, patience=25, augment=False, **base),
                   progress=False, log=lambda s: None)
    assert result["best_val_accuracy"] > 0.3  # chance: 1/9
    aware = train(TrainConfig(out=str(tmp_path / "aware.pt"), noise_aware=True, init=str(tmp_path / "runs.pt"),
                              epochs=1, max_windows=64, **base), progress=False, log=lambda s: None)
    assert aware["epochs"] == 1


def test_each_out_name_has_its_own_resume_file():
    from classifiers.train import last_checkpoint_path

    assert last_checkpoint_path("runs/m.pt") == Path("runs/m.last.pt")
    # Names with a dot and no .pt: with_suffix gave both m_lr0.last.pt, and one run's resume state was lost.
    assert last_checkpoint_path("lr/m_lr0.01") == Path("lr/m_lr0.01.last.pt")
    assert last_checkpoint_path("lr/m_lr0.05") == Path("lr/m_lr0.05.last.pt")


def test_resume_continues_and_refuses_other_settings(small_dataset, tmp_path):
    out = tmp_path / "m.pt"
    base = dict(data=str(small_dataset), out=str(out), model="m4", batch_size=64, seed=1, max_windows=128, **SMALL)
    with pytest.raises(FileNotFoundError, match=r"--resume: no .*m\.last\.pt to resume from; start without --resume"):
        train(TrainConfig(epochs=2, **base), resume=True, progress=False, log=lambda s: None)

    def interrupted(line: str) -> None:
        if line.startswith("epoch 2:"):  # epoch 1 is saved, epoch 2 is not
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(TrainConfig(epochs=2, **base), progress=False, log=interrupted)
    saved = load_checkpoint(out.with_suffix(".last.pt")).meta["extra"]["state"]["history"]
    assert [entry["epoch"] for entry in saved] == [1]
    lines: list[str] = []
    resumed = train(TrainConfig(epochs=2, **base), resume=True, progress=False, log=lines.append)
    assert lines[0].startswith("resuming after epoch 1")
    assert [line.split(":")[0] for line in lines if line.startswith("epoch")] == ["epoch 2"]  # epoch 1 not redone
    assert resumed["epochs"] == 2 and resumed["history"][0] == saved[0]
    # ... and goes on as the uninterrupted run does (since 0.20.0 .last.pt keeps the random streams).
    whole = train(TrainConfig(epochs=2, **{**base, "out": str(tmp_path / "whole.pt")}), progress=False,
                  log=lambda s: None)
    assert [(e["loss"], e["val_accuracy"]) for e in whole["history"]] == \
        [(e["loss"], e["val_accuracy"]) for e in resumed["history"]]
    theirs, ours = load_checkpoint(tmp_path / "whole.last.pt").model, load_checkpoint(out.with_suffix(".last.pt")).model
    assert all(torch.equal(a, b) for a, b in zip(theirs.state_dict().values(), ours.state_dict().values()))
    # A finished run resumed with the same settings is a no-op...
    lines.clear()
    assert train(TrainConfig(epochs=2, **base), resume=True, progress=False, log=lines.append)["epochs"] == 2
    assert not [line for line in lines if line.startswith("epoch")]
    with pytest.raises(ValueError, match=r"other settings \(epochs: that run 2, this one 3\)"):
        train(TrainConfig(epochs=3, **base), resume=True, progress=False, log=lambda s: None)
    # The thread count in force is recorded (--threads 0 is the machine's cores: another machine's
    # would round otherwise), with the libraries; resuming on another count is refused.
    payload = torch.load(out.with_suffix(".last.pt"), weights_only=True)
    assert payload["extra"]["torch_threads"] == torch.get_num_threads()
    assert payload["extra"]["versions"]["torch"] == str(torch.__version__) and "init" not in payload["extra"]
    from terrain_gym.bench import cpu_model

    assert payload["extra"]["versions"]["cpu_model"] == cpu_model()  # the machine, as bench records it (0.28.0)
    payload["extra"]["torch_threads"] = torch.get_num_threads() + 6
    payload["extra"]["state"]["epoch"] = 1  # an epoch left to train (a finished run resumes as done on any count)
    torch.save(payload, tmp_path / "moved.last.pt")
    with pytest.raises(ValueError, match=rf"moved.last.pt was trained on {torch.get_num_threads() + 6} torch threads, "
                                         rf"this run has {torch.get_num_threads()} \(--threads 0: this machine's cores\); "
                                         rf"resume with --threads {torch.get_num_threads() + 6}"):
        train(TrainConfig(epochs=2, **{**base, "out": str(tmp_path / "moved.pt")}), resume=True, progress=False,
              log=lambda s: None)
    # The same data spelled otherwise, or moved: one dataset (0.22.0; compared as text before, refused).
    import os

    other = tmp_path / "other"
    shutil.copytree(small_dataset, other)
    for spelled in (str(other) + "/", os.path.relpath(other)):
        assert train(TrainConfig(epochs=2, **{**base, "data": spelled}), resume=True, progress=False,
                     log=lambda s: None)["epochs"] == 2
    # Other data at the same --data path: the checkpoint's manifest id tells.
    # A new run into a run's --out is refused (before 0.20.0 it overwrote the interrupted run's state).
    with pytest.raises(ValueError, match=r"--out .*m.pt holds a run already \(m.last.pt\): add --resume to continue "
                                         r"it .* or delete .*m.last.pt .* to train afresh"):
        train(TrainConfig(epochs=1, **{**base, "data": str(other)}), progress=False, log=lambda s: None)
    out.with_suffix(".last.pt").unlink()  # as the message says
    train(TrainConfig(epochs=1, **{**base, "data": str(other)}), progress=False, log=lambda s: None)
    (other / "manifest.json").write_text((other / "manifest.json").read_text() + "\n")  # as if regenerated
    with pytest.raises(ValueError, match=r"m.last.pt was trained on another dataset \(manifest id \w+\) than the one now in"):
        train(TrainConfig(epochs=1, **{**base, "data": str(other)}), resume=True, progress=False, log=lambda s: None)
    # --out is checked before the data are read (a bad one failed after the first epoch).
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match=r"--out .*file is a file and not a checkpoint, which training would overwrite"):
        train(TrainConfig(epochs=1, **{**base, "out": str(tmp_path / "file")}), progress=False, log=lambda s: None)
    assert (tmp_path / "file").read_text() == "x"  # kept (0.21.0 overwrote it, a dataset's manifest.json too)
    with pytest.raises(OSError, match="--out"):
        train(TrainConfig(epochs=1, **{**base, "data": str(tmp_path / "missing"), "out": str(tmp_path / "file" / "m.pt")}),
              progress=False, log=lambda s: None)
    # A run saved before a setting existed resumes: the new setting counts at its default.
    saved = asdict(TrainConfig(epochs=1, **base))
    del saved["run_length"]
    assert settings_differ(saved, TrainConfig(epochs=1, **base)) == []
    assert settings_differ(saved, TrainConfig(epochs=1, run_length=4, **base)) == ["run_length: that run 1, this one 4"]
    # Patience decides only when to stop: a run that early stopping ended may resume with more.
    assert settings_differ(saved, TrainConfig(epochs=1, patience=50, **base)) == []


def test_a_finished_run_resumes_as_done_on_any_thread_count():
    from types import SimpleNamespace

    from classifiers.train import _check_threads

    run = TrainConfig(data="d", out="m.pt", epochs=2, patience=5)
    for state in ({"epoch": 2, "stale": 0}, {"epoch": 1, "stale": 5}):  # all epochs done, or stopped early
        previous = SimpleNamespace(meta={"extra": {"torch_threads": 8, "state": state}})
        _check_threads(previous, run, Path("m.last.pt"), 4)
    previous = SimpleNamespace(meta={"extra": {"torch_threads": 8, "state": {"epoch": 1, "stale": 0}}})
    with pytest.raises(ValueError, match="trained on 8 torch threads, this run has 4"):
        _check_threads(previous, run, Path("m.last.pt"), 4)


def test_noise_aware_fine_tuning_needs_clean_weights(trained, small_dataset, tmp_path):
    with pytest.raises(ValueError, match="--init"):
        TrainConfig(data=str(small_dataset), out="x.pt", noise_aware=True)
    out = tmp_path / "aware.pt"
    clean, _ = trained
    import classifiers.train as train_module

    banks = {}

    def spying(name, position):
        real = getattr(train_module, name)

        def spy(*args):
            banks[name] = args[position]
            return real(*args)
        return spy
    with pytest.MonkeyPatch.context() as mp:  # which noise training and validation hear
        for name, position in (("_training_logits", 7), ("_noisy_validation", 4)):
            mp.setattr(train_module, name, spying(name, position))
        result = train(TrainConfig(data=str(small_dataset), out=str(out), model="m2", noise_aware=True, init=str(clean),
                                   epochs=1, batch_size=64, max_windows=64), progress=False, log=lambda s: None)
    assert result["epochs"] == 1 and result["val_noisy"] and result["lr0"] == pytest.approx(0.001)  # lr / 10
    heard = {name: bank.recordings("street")[0] for name, bank in banks.items()}
    assert not np.array_equal(heard["_training_logits"], heard["_noisy_validation"])  # validation: noise of its own
    extra = load_checkpoint(out).meta["extra"]
    assert extra["train_config"]["noise_aware"] is True and extra["lr0"] == pytest.approx(0.001)
    # The --init file is recorded by its content, not only its path (a later release replaces the file).
    from terrain_gym.fileio import sha256_of

    assert extra["init"] == {"sha256": sha256_of(clean), "code_version": load_checkpoint(clean).meta["code_version"]}
    # The flags must ask for the checkpoint's architecture: it would be trained and recorded as another.
    for kwargs, message in ((dict(model="m4"), r"--model m4 \(the checkpoint: m2\); --window 5 \(the checkpoint: 1\)"),
                            (SMALL, r"channels=32 \(the checkpoint: 128\); fc_units=64 .*lstm_units=32")):
        with pytest.raises(ValueError, match=r"--init .*m2.pt is another architecture than asked: " + message):
            train(TrainConfig(**{"data": str(small_dataset), "out": str(tmp_path / "new.pt"), "model": "m2",
                                 "init": str(clean),
                                 "epochs": 1, **kwargs}), progress=False, log=lambda s: None)
    # m2 from the shipped m4: the models differ; a --window the user never gave is not named.
    with pytest.raises(ValueError, match=r"another architecture than asked: --model m2 \(the checkpoint: m4\); pass"):
        train(TrainConfig(data=str(small_dataset), out=str(tmp_path / "new.pt"), model="m2", init="clean", epochs=1),
              progress=False, log=lambda s: None)


def test_noise_aware_fine_tuning_on_a_demand_folder(trained, small_dataset, street_hum_demand, tmp_path):
    with pytest.raises(ValueError, match="--demand sets the noise of noise-aware training: add --noise-aware"):
        TrainConfig(data=str(small_dataset), out="x.pt", demand=str(street_hum_demand))
    out, lines = tmp_path / "aware.pt", []
    clean, _ = trained
    train(TrainConfig(data=str(small_dataset), out=str(out), model="m2", noise_aware=True, init=str(clean),
                      demand=str(street_hum_demand), epochs=1, batch_size=64, max_windows=64),
          progress=False, log=lines.append)
    assert any("street demand (STRAFFIC)" in line and "nature synthetic" in line for line in lines), lines
    assert load_checkpoint(out).meta["extra"]["train_config"]["demand"] == str(street_hum_demand)


def test_cli_evaluate_on_a_demand_folder(trained, small_dataset, street_hum_demand, tmp_path, capsys):
    out, _ = trained
    args = ["evaluate-classifier", "--checkpoint", str(out), "--data", str(small_dataset), "--demand", str(street_hum_demand)]
    assert main(args) == 2
    assert "add --snr-grid" in capsys.readouterr().err
    report = tmp_path / "eval.json"
    assert main([*args, "--snr-grid", "--json", str(report)]) == 0
    sources = json.loads(report.read_text())["noise_sources"]
    assert sources["street"] == "demand" and sources["white"] == sources["nature"] == "synthetic"


def test_noise_aware_snr_distribution_is_checked_before_training(small_dataset, capsys):
    with pytest.raises(ValueError, match="snr_std_db must be >= 0"):
        TrainConfig(data=str(small_dataset), out="x.pt", noise_aware=True, init="clean.pt", snr_std_db=-1.0)
    with pytest.raises(ValueError, match="snr_mean_db must be a finite number"):
        TrainConfig(data=str(small_dataset), out="x.pt", noise_aware=True, init="clean.pt", snr_mean_db=float("nan"))
    # The CLI passes --snr-mean / --snr-std through to the sampler's settings.
    assert main(["train-classifier", "--data", str(small_dataset), "--out", "x.pt", "--noise-aware", "--init", "clean.pt",
                 "--snr-mean", "0", "--snr-std", "-3"]) == 2
    assert "snr_std_db must be >= 0 dB, got -3.0 (snr_mean_db, snr_std_db and alpha: the CLI's --snr-mean, --snr-std " \
        "and --noise-alpha)" in capsys.readouterr().err
    # The Dirichlet concentrations (SPEC's alpha): one per category, used by the sampler, noise-aware only.
    from classifiers.train import _sampler

    weighted = TrainConfig(data="d", out="x.pt", noise_aware=True, init="clean.pt", noise_alpha=(2, 1, 1, 1, 1, 1, 1))
    assert _sampler(weighted).alpha == (2, 1, 1, 1, 1, 1, 1)
    categories, _ = _sampler(weighted).sample_many(4000, np.random.default_rng(0))
    assert 0.22 < float(np.mean(categories == "white")) < 0.28  # 2 / 8 of the draws, against 1 / 7 at alpha 1
    with pytest.raises(ValueError, match="alpha has 2 entries but there are 7 categories.*--noise-alpha"):
        TrainConfig(data="d", out="x.pt", noise_aware=True, init="clean.pt", noise_alpha=(1, 2))
    with pytest.raises(ValueError, match="--noise-alpha sets the noise of noise-aware training: add --noise-aware"):
        TrainConfig(data="d", out="x.pt", noise_alpha=(1,) * 7)
    assert main(["train-classifier", "--data", str(small_dataset), "--out", "x.pt", "--noise-aware", "--init",
                 "clean.pt", "--noise-alpha", "1", "1", "1", "1", "1", "1", "0"]) == 2
    assert "alpha entries must be positive" in capsys.readouterr().err


def test_cli_evaluate_writes_json_figures_and_snr_grid(trained, small_dataset, tmp_path, capsys):
    out, _ = trained
    report = tmp_path / "eval.json"
    assert main(["evaluate-classifier", "--checkpoint", str(out), "--data", str(small_dataset), "--json", str(report),
                 "--figures", str(tmp_path / "fig"), "--snr-grid"]) == 0
    result = json.loads(report.read_text())
    assert 0 <= result["accuracy"] <= 1 and set(result["snr_grid"]) == {
        "white", "domestic", "nature", "office", "public", "street", "transportation"}
    assert set(result["snr_grid"]["street"]) == {"clean", "30", "20", "10", "0", "-10"}
    assert result["snr_grid_within_terrain"]["street"]["clean"] == result["within_terrain"]["accuracy"]
    assert set(result["snr_mean_within_terrain"]) == {"30", "20", "10", "0", "-10"}
    street = result["snr_grid"]["street"]  # the paper's last column: the mean over the noisy SNRs
    noisy_mean = np.mean([street[k] for k in ("30", "20", "10", "0", "-10")])
    assert result["snr_mean_by_category"]["street"] == pytest.approx(noisy_mean)
    assert set(result["noise_sources"].values()) == {"synthetic"}
    for name in ("confusion_matrix.png", "per_class_recall.png", "snr_curves.png"):
        assert (tmp_path / "fig" / name).read_bytes()[:4] == b"\x89PNG"
    said = capsys.readouterr().out
    assert "accuracy" in said and f"on {result['n']} windows" in said
    assert "| -10 dB | mean |" in said and f"| {100 * noisy_mean:.1f} |\n" in said  # the street row's end
    assert "window's end" not in said  # an M2's windows are one clip: no delay after a boundary to tell
    # Again into the same folder without the grid: the first run's curves do not stay behind.
    assert main(["evaluate-classifier", "--checkpoint", str(out), "--data", str(small_dataset),
                 "--figures", str(tmp_path / "fig")]) == 0
    assert sorted(p.name for p in (tmp_path / "fig").iterdir()) == ["confusion_matrix.png", "per_class_recall.png"]


def test_cli_train_rejects_a_clip_length_mismatch(small_dataset, tmp_path, capsys):
    assert main(["train-classifier", "--data", str(small_dataset), "--clip-ms", "300", "--out",
                 str(tmp_path / "m.pt")]) == 2
    assert "does not match the dataset's 200 ms clips: drop --clip-ms" in capsys.readouterr().err
    # --window with a model without an LSTM: noted (0.21.0 ignored it without a word), first.
    assert main(["train-classifier", "--data", str(small_dataset), "--model", "m2", "--window", "3", "--clip-ms", "300",
                 "--out", str(tmp_path / "m.pt")]) == 2
    said = capsys.readouterr().err
    assert said.startswith("terrain-gym: note: --window 3 is not used by m2, which has no LSTM") and "--clip-ms 300" in said


def test_a_split_without_episodes_says_how_many_the_splits_need(small_dataset, tmp_path):
    copy = tmp_path / "train_only"
    shutil.copytree(small_dataset, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    for episode in manifest["episodes"]:
        episode["split"] = "train"  # as a two-episode dataset has it
    manifest["splits"] = {"train": [e["id"] for e in manifest["episodes"]], "val": [], "test": []}
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"split 'val' has no episodes \(the dataset has \d+; val and test get one "
                                         r"each from three episodes on\): generate more data, a larger --hours"):
        WindowSet(copy, "val", 5, 0.1)


def test_evaluating_a_checkpoint_of_another_clip_length_says_the_lengths_in_ms(small_dataset, tmp_path):
    from classifiers.checkpoint import save_checkpoint
    from classifiers.dcnn import DCNN, DCNNConfig
    from classifiers.frontend import FrontEnd, FrontEndConfig

    frontend = FrontEnd(FrontEndConfig(clip_samples=13_230))
    frontend.fit_mean([torch.zeros(1, 13_230)])
    path = tmp_path / "m300.pt"
    save_checkpoint(path, DCNN(DCNNConfig.variant("m4", n_frames=frontend.config.n_frames)), frontend, data_manifest_id="x")
    with pytest.raises(ValueError, match=r"classifies 300 ms clips \(13230 samples\); .* holds 200 ms clips "
                                         r"\(8820 samples\): evaluate it on data generated with --clip-ms 300"):
        evaluate_checkpoint(path, small_dataset)
    # The environment refuses it when it is made (it failed at the first step); so it does a folder.
    from terrain_gym.envs.speed_adapt import SpeedAdaptEnv

    with pytest.raises(ValueError, match=r"m300.pt' classifies 300 ms clips \(13230 samples\), but the environment "
                                         r"gives it one 200 ms clip \(8820 samples at 44100 Hz\) per step"):
        SpeedAdaptEnv(belief_source=str(path))
    with pytest.raises(ValueError, match=r"is a folder; give the checkpoint file in it"):
        SpeedAdaptEnv(belief_source=str(tmp_path))
    # --init of another clip length: the fixes too (0.27.0; it named only the lengths).
    from classifiers.train import TrainConfig, train

    with pytest.raises(ValueError, match=r"--init .*m300.pt was trained on 300 ms clips, the data has 200 ms; give an "
                                         r"--init of 200 ms clips, train without --init, .*--clip-ms 300"):
        train(TrainConfig(data=str(small_dataset), out=str(tmp_path / "x.pt"), init=str(path), epochs=1),
              progress=False, log=lambda s: None)


def test_a_normalisation_other_than_the_init_checkpoints_is_refused(small_dataset, tmp_path):
    # Fine-tuning keeps the --init front end: --normalisation went unused, and train_config recorded it as used.
    from classifiers.checkpoint import save_checkpoint
    from classifiers.dcnn import DCNN, DCNNConfig
    from classifiers.frontend import FrontEnd, FrontEndConfig
    from classifiers.train import TrainConfig, train

    frontend = FrontEnd(FrontEndConfig())  # peak_db, 200 ms
    frontend.fit_mean([torch.zeros(1, 8_820)])
    path = tmp_path / "peak.pt"
    save_checkpoint(path, DCNN(DCNNConfig.variant("m4", n_frames=frontend.config.n_frames)), frontend, data_manifest_id="x")
    with pytest.raises(ValueError, match=r"--init .*peak.pt normalises by the maximum as 'peak_db', not --normalisation "
                                         r"ratio: .* pass --normalisation peak_db, or train from scratch without --init"):
        train(TrainConfig(data=str(small_dataset), out=str(tmp_path / "x.pt"), init=str(path), epochs=1,
                          normalisation="ratio"), progress=False, log=lambda s: None)
    assert not (tmp_path / "x.pt").exists()


NOISY = dict(data="d", out="x.pt", noise_aware=True, init="clean.pt", snr_mean_db=0.0, snr_std_db=10.0)


@pytest.fixture(scope="module")
def one_second_bank() -> NoiseBank:
    return NoiseBank.synthetic(np.random.default_rng(3), seconds=1.0)


def test_a_noise_scene_shares_one_draw_and_one_contiguous_segment():
    n = 441
    ramp = np.arange(1.0, 40 * n + 1.0, dtype=np.float32)  # sample i of every "recording" is i + 1
    bank = NoiseBank({c: [ramp] for c in NOISE_CATEGORIES})
    clips = np.random.default_rng(0).normal(0.0, 0.1, (3, 4, n)).astype(np.float32)  # 3 windows of 4 clips
    clips[2, 1] = 0.0  # a silent clip stays silent
    scenes = np.repeat(np.arange(3), 4)
    mixed = _corrupt(torch.from_numpy(clips), np.random.default_rng(1), TrainConfig(**NOISY), bank, scenes)
    assert mixed.shape == clips.shape and not mixed[2, 1].any()
    noise = mixed.numpy().astype(np.float64) - clips
    snr = np.array([[measure_snr_db(c, z) if c.any() else np.nan for c, z in zip(cw, zw)] for cw, zw in zip(clips, noise)])
    assert np.nanmax(np.ptp(snr[:2], axis=1)) < 0.01  # one SNR per scene, every clip mixed at it ...
    assert np.ptp(np.nanmean(snr, axis=1)) > 0.1  # ... and a new draw for the next scene
    # Each clip's noise is g * (start + j) for its own gain g: the scene's clips follow each other.
    fits = [np.polyfit(np.arange(n), z, 1) for z in noise[:2].reshape(-1, n)]  # slope g, intercept g * start
    start = np.array([b / a for a, b in fits]).reshape(2, 4)
    assert np.allclose(np.diff(start, axis=1), n, atol=1.0)


def test_noise_scene_clip_draws_per_clip_as_0_7_0_did(one_second_bank):
    clips = np.random.default_rng(0).normal(0.0, 0.1, (2, 3, 441)).astype(np.float32)
    per_clip = TrainConfig(**{**NOISY, "noise_scene": "clip"})  # --noise-scene clip ignores the windows
    mixed = _corrupt(torch.from_numpy(clips), np.random.default_rng(1), per_clip, one_second_bank, np.repeat([0, 1], 3))
    # 0.7.0's procedure, written out: a draw and a noise segment for every clip in turn.
    rng, sampler = np.random.default_rng(1), NoiseAwareSampler(snr_mean_db=0.0, snr_std_db=10.0)
    expected = []
    for clip in clips.reshape(-1, 441):
        draw = sampler.sample(rng)
        expected.append(mix_at_snr(clip, one_second_bank.segment(draw.category, 441, rng), draw.snr_db)[0])
    assert np.array_equal(mixed.numpy().reshape(-1, 441), np.stack(expected))


def test_runs_of_consecutive_clips_are_one_scene_each():
    keys = np.array([[0, 3], [0, 4], [0, 5], [0, 9], [0, 10], [1, 0], [1, 1], [2, 7]])
    assert _run_scenes(keys).tolist() == [0, 0, 0, 1, 1, 2, 2, 3]


def test_noise_scene_is_checked_and_older_runs_resume_with_per_clip_draws():
    with pytest.raises(ValueError, match="--noise-scene must be one of window, clip, got 'episode'"):
        TrainConfig(**{**NOISY, "noise_scene": "episode"})
    saved = asdict(TrainConfig(**NOISY))
    del saved["noise_scene"]  # a run of 0.7.0 or earlier drew noise per clip
    assert settings_differ(saved, TrainConfig(**{**NOISY, "noise_scene": "clip"})) == []
    assert settings_differ(saved, TrainConfig(**NOISY)) == ["noise_scene: that run 'clip', this one 'window'"]


def test_offsets_shift_the_spectrogram_with_its_edges_repeated_not_wrapped():
    from classifiers.augment import AugmentConfig, augment_log_spectrogram

    spec = torch.full((256, 512, 7), -60.0)
    spec[:, 511, :] = 0.0  # a spike in the top bin (11 kHz)
    spec[:, 100, 6] = 10.0  # and one in the last frame
    only_shifts = AugmentConfig(gain_db=0.0, eq_db=0.0, stretch=0.0)
    out = augment_log_spectrogram(spec, torch.Generator().manual_seed(3), only_shifts)
    assert torch.equal(out[:, :500, :], torch.where(out[:, :500, :] == 10.0, 10.0, -60.0))  # 11 kHz never near DC
    top = (out[:, 505:, 0] == 0.0).sum(dim=1)  # a shift down repeats the top bin into the gap
    assert (top == 1).any() and (top > 1).any() and (top == 0).any()  # (a shift up moves it out)
    last = out[:, 96:105, :].amax(dim=1)  # the spike's bin after a frequency offset of at most 4
    assert (last[:, :5] < 10.0).all()  # the last frame never moves to the first (nor earlier than one back)
    assert ((last[:, 5] == 10.0) & (last[:, 6] == 10.0)).any()  # a shift back: the last frame repeated
    assert (last[:, 6] < 10.0).any() and ((last[:, 5] < 10.0) & (last[:, 6] == 10.0)).any()  # on; none


def test_treble_rolloff_is_a_butterworth_gain_drawn_after_the_papers_augmentations():
    from classifiers.augment import AugmentConfig, augment_log_spectrogram, treble_rolloff_db

    spec = torch.randn(64, 512, 8, generator=torch.Generator().manual_seed(0)) * 10 - 40
    plain = augment_log_spectrogram(spec, torch.Generator().manual_seed(5))
    off = augment_log_spectrogram(spec, torch.Generator().manual_seed(5), AugmentConfig(rolloff_probability=0.0))
    assert torch.equal(plain, off)
    on = augment_log_spectrogram(spec, torch.Generator().manual_seed(5), AugmentConfig(rolloff_probability=1.0))
    curve = on - plain  # the paper's draws come first, so only the roll-off differs
    assert torch.allclose(curve, curve[:, :, :1].expand_as(curve), atol=1e-4)  # one curve per clip
    curve = curve[:, :, 0]
    assert curve[:, 0].abs().max() < 1e-4 and (curve <= 1e-4).all()  # 0 dB at DC, a cut elsewhere
    assert (curve.diff(dim=1) <= 1e-4).all()  # falling with frequency
    hz = torch.arange(512) * 44100 / 2048
    above = (curve > -3.0103).sum(dim=1)  # bins above the -3 dB point of each clip's low-pass
    first_cut = hz[above[above < 512]]  # the first bin past each corner below the top bin
    assert 4000 <= first_cut.min() < 4500 and 0 < int((above == 512).sum()) < 32  # corners 4-16 kHz, log-uniform
    rows = treble_rolloff_db(4000, 512, torch.Generator().manual_seed(1), AugmentConfig(rolloff_probability=0.3))
    assert 0.27 < float((rows.min(dim=1).values < 0).float().mean()) < 0.33
    with pytest.raises(ValueError, match=r"--treble-rolloff is a share of the clips, in \[0, 1\]"):
        TrainConfig(data="d", out="x.pt", treble_rolloff=1.5)


def test_stem_mixes_put_the_motors_or_a_wheel_back_in_and_refuse_other_stems(small_dataset, tmp_path, capsys):
    from classifiers.stem_mix import STEM_MIX_PROBABILITY, StemMix
    from terrain_gym.dataset.generator import render_traces
    from terrain_gym.dataset.shards import DatasetError

    stem = tmp_path / "motors"
    assert render_traces(small_dataset, stem, sources="motors")["parameters"]["sources"] == "motors"
    with pytest.raises(ValueError, match="--sources motors renders a stem for re-mixing"):
        GenerateParams(hours=0.01, sources="motors", noise="aware")
    # Doubling the motors' amplitude (+6.02 dB) adds the stem once, on a share of the clips.
    ego = StemMix(small_dataset, stem, "train", (20 * np.log10(2.0),) * 2)
    train_set = WindowSet(small_dataset, "train", 5)
    keys = np.array([(e, c) for e in range(len(train_set.audio)) for c in range(0, 40, 4)])
    audio = train_set.clip_audio(keys)
    mixed = ego.mix(audio, keys, torch.Generator().manual_seed(0))
    stems = torch.from_numpy(np.stack([ego.audio[e][c] for e, c in keys]) / np.float32(32768.0))
    doubled = torch.isclose(mixed, audio + stems, atol=1e-6).all(dim=1)
    assert torch.equal(doubled, ~torch.isclose(mixed, audio).all(dim=1) | (stems == 0).all(dim=1))
    assert abs(float(doubled.float().mean()) - STEM_MIX_PROBABILITY) < 0.15
    # The dataset itself, a stem of other drives and a backwards range are refused.
    with pytest.raises(DatasetError, match="is not a motors stem"):
        StemMix(small_dataset, small_dataset, "train", (-6.0, 16.0))
    other = tmp_path / "other"
    other.mkdir()
    manifest = json.loads((stem / "manifest.json").read_text())
    manifest["episodes"] = manifest["episodes"][1:]
    (other / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match="holds other drives than"):
        StemMix(small_dataset, other, "train", (-6.0, 16.0))
    phone_data, phone_stem = tmp_path / "phone_data", tmp_path / "phone_stem"
    for folder, source in ((phone_data, small_dataset), (phone_stem, stem)):
        folder.mkdir()
        manifest = json.loads((source / "manifest.json").read_text())
        manifest["parameters"]["mic"] = "phone"
        (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match="phone microphone, whose chain may level or clip its input"):
        StemMix(phone_data, phone_stem, "train", (-6.0, 16.0))
    with pytest.raises(ValueError, match="--ego-noise-db must be two finite numbers LO <= HI"):
        StemMix(small_dataset, stem, "train", (6.0, -6.0))
    # --wheel-balance takes a one-wheel stem, and refuses the motors one (and --ego-noise a wheel's).
    wheel = tmp_path / "right"
    render_traces(small_dataset, wheel, sources="right-wheel")
    with pytest.raises(DatasetError, match="is not a left-wheel or right-wheel stem .* which --wheel-balance takes"):
        StemMix(small_dataset, stem, "train", (-6.0, 16.0), "--wheel-balance")
    with pytest.raises(DatasetError, match="is not a motors stem"):
        StemMix(small_dataset, wheel, "train", (-6.0, 16.0), "--ego-noise")
    # A folder that is no dataset: the advice is the command that makes a stem, not `generate`.
    with pytest.raises(DatasetError, match="--ego-noise .*nostem: not a rendered dataset .*render-traces --data .* --sources motors"):
        StemMix(small_dataset, tmp_path / "nostem", "train", (-6.0, 16.0))
    with pytest.raises(ValueError, match="--wheel-balance-db must be two finite numbers LO <= HI"):
        StemMix(small_dataset, wheel, "train", (6.0, -6.0), "--wheel-balance")
    balance = StemMix(small_dataset, wheel, "train", (20 * np.log10(2.0),) * 2, "--wheel-balance")
    right = torch.from_numpy(np.stack([balance.audio[e][c] for e, c in keys]) / np.float32(32768.0))
    assert (right != stems).any()  # another source than the motors
    doubled = torch.isclose(balance.mix(audio, keys, torch.Generator().manual_seed(0)), audio + right, atol=1e-6).all(dim=1)
    assert 0.5 < float(doubled.float().mean()) < 1.0
    for share in (0.0, 1.0):  # --stem-share: none of the clips, every one
        every = StemMix(small_dataset, wheel, "train", (20 * np.log10(2.0),) * 2, "--wheel-balance", share)
        mixed = every.mix(audio, keys, torch.Generator().manual_seed(0))
        assert torch.allclose(mixed, audio + share * right, atol=1e-6)
    with pytest.raises(ValueError, match=r"--stem-share is a share of the clips, in \[0, 1\], got 1.5"):
        TrainConfig(data="d", out="x.pt", stem_share=1.5)
    # Training mixes them in on both paths (runs of windows, independent windows) with the roll-off.
    for run_length in (8, 1):
        out = tmp_path / f"ego{run_length}.pt"
        train(TrainConfig(data=str(small_dataset), out=str(out), model="m4", epochs=1, patience=1, batch_size=32,
                          run_length=run_length, max_windows=64, seed=0, ego_noise=str(stem), treble_rolloff=0.5,
                          wheel_balance=str(wheel) if run_length == 8 else None, **SMALL),
              progress=False, log=lambda s: None)
        saved = load_checkpoint(out).meta["extra"]["train_config"]
        assert saved["ego_noise"] == str(stem) and saved["treble_rolloff"] == 0.5
        assert saved["wheel_balance"] == (str(wheel) if run_length == 8 else None)
    assert main(["train-classifier", "--data", str(small_dataset), "--out", str(tmp_path / "m.pt"),
                 "--ego-noise", str(small_dataset)]) == 2
    assert "is not a motors stem" in capsys.readouterr().err
    assert main(["train-classifier", "--data", str(small_dataset), "--out", str(tmp_path / "m.pt"),
                 "--wheel-balance", str(stem)]) == 2
    assert "is not a left-wheel or right-wheel stem" in capsys.readouterr().err


def test_bad_numbers_and_a_dataset_without_test_split_are_told(small_dataset, tmp_path, capsys):
    for bad, message in ((dict(lr=float("nan")), "--lr must be a positive"), (dict(lr=0.0), "--lr must be"),
                         (dict(patience=-1), "--patience must be at least 1"),
                         (dict(max_windows=0), "--max-windows must be at least 1"),
                         (dict(warmup_iters=-1), "--warmup must be a number of iterations >= 0"),
                         (dict(threads=-1), "--threads must be a number of torch threads >= 0"),
                         (dict(clip_grad_norm=-1.0), "--clip-grad-norm must be a positive norm"),  # reversed gradients
                         (dict(clip_grad_norm=0.0), "--clip-grad-norm must be a positive norm"),
                         (dict(poly_power=-2.0), "poly_power must be a finite number >= 0"),  # a growing rate
                         (dict(momentum=float("nan")), r"momentum must be in \[0, 1\)"),
                         (dict(weight_decay=-1.0), "weight_decay must be a finite number >= 0"),
                         (dict(min_speed_mps=float("nan")), "--min-speed must be a finite number >= 0"),
                         (dict(seed=-1), "--seed must be a whole number >= 0")):
        with pytest.raises(ValueError, match=message):
            TrainConfig(data=str(small_dataset), out=str(tmp_path / "m.pt"), **bad)
    with pytest.raises(ValueError, match="--min-speed must be a finite number >= 0"):
        evaluate_checkpoint(shipped_checkpoint("clean"), small_dataset, min_speed_mps=float("nan"))
    # One episode: all train. The generator says the splits are empty; evaluating says it scored training clips.
    one = tmp_path / "one"
    assert main(["generate", "--out", str(one), "--hours", "0.003", "--seconds-per-class", "1", "--quiet"]) == 0
    assert "no validation or test episode" in capsys.readouterr().out
    assert main(["evaluate-classifier", "--data", str(one)]) == 0
    said = capsys.readouterr().out
    assert "has no test split, so all its clips were evaluated, those of its train split too" in said
    assert re.search(r"^  1 of 5 +\d+ windows", said, re.MULTILINE)  # the shipped W = 5 model's delay after a boundary


def test_paths_in_the_settings_and_windows_that_cannot_be_made(small_dataset, tmp_path):
    from pathlib import Path

    # Paths in the settings used to make both checkpoints unreadable after a full run.
    cfg = dict(data=Path(small_dataset), out=tmp_path / "p.pt", model="m4", epochs=1, patience=1, batch_size=32,
               max_windows=32, seed=0, **SMALL)
    result = train(TrainConfig(**cfg), progress=False, log=lambda s: None)
    assert result["epochs"] == 1 and load_checkpoint(tmp_path / "p.pt").meta["extra"]["train_config"]["data"] == str(small_dataset)
    lines: list[str] = []
    train(TrainConfig(**cfg), resume=True, progress=False, log=lines.append)  # the same settings: nothing to redo
    assert not [line for line in lines if line.startswith("epoch")]
    with pytest.raises(ValueError, match="window must be a whole number of clips >= 1, got 0"):
        WindowSet(small_dataset, "train", 0)
    with pytest.raises(ValueError, match=r"--window 1000 is longer than the longest episode of split 'train' \(\d+ clips\)"):
        WindowSet(small_dataset, "train", 1000)
    with pytest.raises(ValueError, match=r"all its \d+ pure clips are slower than the minimum speed 100 m/s \(--min-speed\)"):
        WindowSet(small_dataset, "train", 5, min_speed_mps=100)


def test_evaluation_checks_its_noise_categories_and_seed(small_dataset):
    checkpoint = shipped_checkpoint("clean")
    for kwargs, message in ((dict(snr_grid=True, categories=("stret",)), "categories must be a non-empty tuple of noise"),
                            (dict(snr_grid=True, categories="street"), "categories must be a non-empty tuple"),
                            (dict(categories=("street",)), "categories choose the noises of the SNR grid"),
                            (dict(seed=-1), "--seed must be a whole number >= 0")):
        with pytest.raises(ValueError, match=message):
            evaluate_checkpoint(checkpoint, small_dataset, **kwargs)


def test_evaluation_names_test_episodes_that_the_model_trained_on():
    # The same seed makes the same episodes; their split depends on the episode count. The
    # shipped models trained on 294 episodes of seed 0, where episode 0 is a training episode;
    # a 6-episode dataset of seed 0 puts it in test.
    from classifiers.evaluate import _episodes_seen_in_training
    from terrain_gym.dataset.episodes import assign_splits

    def manifest(n, seed):
        splits = assign_splits(n, seed)
        return {"parameters": {"seed": seed}, "episodes": [{"id": i, "split": s} for i, s in enumerate(splits)],
                "splits": {s: [i for i, x in enumerate(splits) if x == s] for s in ("train", "val", "test")}}

    assert assign_splits(294, 0)[0] == "train" and assign_splits(6, 0)[0] == "test"
    assert _episodes_seen_in_training({}, True, manifest(6, 0), "test") == [0]
    assert _episodes_seen_in_training({}, True, manifest(6, 1), "test") == []  # another seed: new episodes
    assert _episodes_seen_in_training({}, False, manifest(6, 0), "test") == []  # nothing known of its data
    own = {"data_seed": 0, "data_episodes": 6}
    assert _episodes_seen_in_training(own, False, manifest(6, 0), "test") == []  # its own test split
    assert _episodes_seen_in_training(own, False, manifest(6, 0), None) == [1, 2, 3, 4, 5]  # all of it


def test_train_classifier_defaults_are_train_configs():
    # The parser writes out TrainConfig's defaults (it cannot import it: torch would slow --help);
    # a default changed on one side only would make the CLI train otherwise than the API.
    from terrain_gym.cli import build_parser, train_config

    args = build_parser().parse_args(["train-classifier", "--data", "d", "--out", "m.pt"])
    assert train_config(args) == TrainConfig(data="d", out="m.pt")


def test_train_classifier_says_when_it_stopped_early(small_dataset, tmp_path, capsys, monkeypatch):
    import classifiers.train as train_module

    def stopped(cfg, resume=False, progress=True):  # the CLI's report of a run that early stopping ended
        return {"train_windows": 100, "epochs": 3, "val_noisy": False, "best_val_accuracy": 0.9, "best_epoch": 1,
                "lr0": 0.01}

    monkeypatch.setattr(train_module, "train", stopped)
    assert main(["train-classifier", "--data", str(small_dataset), "--out", str(tmp_path / "m.pt"), "--epochs", "20",
                 "--patience", "2"]) == 0
    said = capsys.readouterr().out
    assert "at epoch 1 of 3 epochs" in said
    assert ("stopped early after epoch 3 of 20: validation accuracy did not rise for --patience 2 epochs; the same "
            "command with --resume and a larger --patience trains on") in said


def test_resume_on_another_machine_follows_the_thread_advice():
    # A run of --threads 0 on 8 cores, resumed with --threads 0 on 4: refused, and told to pass
    # --threads 8. That advice must be taken (the flag's 0 differed from 8: "other settings").
    from types import SimpleNamespace

    from classifiers.train import _check_resumable, _check_threads

    run = TrainConfig(data="d", out="m.pt", epochs=2)
    state = {"epoch": 1, "stale": 0}
    previous = SimpleNamespace(meta={"data_manifest_id": "x", "extra": {"train_config": asdict(run),
                                                                        "torch_threads": 8, "state": state}})
    with pytest.raises(ValueError, match=r"trained on 8 torch threads, this run has 4 .*resume with --threads 8"):
        _check_threads(previous, run, Path("m.last.pt"), 4)
    advised = TrainConfig(data="d", out="m.pt", epochs=2, threads=8)
    _check_resumable(previous, advised, Path("m.last.pt"), "x")
    _check_threads(previous, advised, Path("m.last.pt"), 8)
    with pytest.raises(ValueError, match=r"other settings \(epochs: that run 2, this one 3\)"):  # still compared
        _check_resumable(previous, TrainConfig(data="d", out="m.pt", epochs=3, threads=8), Path("m.last.pt"), "x")
