"""Plain user mistakes with the classifier: each refused, naming the problem and the fix."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from classifiers.checkpoint import save_checkpoint
from classifiers.dcnn import DCNN, DCNNConfig
from classifiers.frontend import FrontEnd, FrontEndConfig
from classifiers.streaming import StreamingClassifier, batch_beliefs
from classifiers.train import TrainConfig, train


def _model(clip_samples: int = 8820) -> tuple[DCNN, FrontEnd]:
    frontend = FrontEnd(FrontEndConfig(clip_samples=clip_samples))
    frontend.fit_mean([torch.zeros(1, clip_samples)])
    return DCNN(DCNNConfig.variant("m4", n_frames=frontend.config.n_frames)), frontend


def test_a_clip_of_the_wrong_length_is_told_in_the_models_own_clip_length():
    # A 300 ms model given one 200 ms clip: the hint said "13230 samples (200 ms at 44.1 kHz)".
    model, frontend = _model(13_230)
    with pytest.raises(ValueError, match=r"a clip is 13230 samples \(300 ms at 44.1 kHz\)"):
        StreamingClassifier(model, frontend)(np.zeros(8820, np.float32))
    with pytest.raises(ValueError, match=r"a clip is 13230 samples \(300 ms at 44.1 kHz\)"):
        batch_beliefs(model, frontend, np.zeros((0, 13_230), np.float32))


def test_init_and_out_the_same_file_is_refused_before_the_init_checkpoint_is_overwritten(tmp_path):
    model, frontend = _model()
    path = tmp_path / "clean.pt"
    save_checkpoint(path, model, frontend, data_manifest_id="x")
    before = path.read_bytes()
    for spelled in (str(path), str(tmp_path / "." / "clean.pt")):
        with pytest.raises(ValueError, match=r"--out .*clean.pt is the --init checkpoint, which training would "
                                             r"overwrite; give another --out"):
            train(TrainConfig(data=str(tmp_path / "no-data"), out=str(path), init=spelled, noise_aware=True),
                  progress=False, log=lambda s: None)
    assert path.read_bytes() == before


def test_an_interrupt_before_the_first_epoch_ended_does_not_advise_resume(tmp_path, monkeypatch, capsys):
    # Ctrl-C while the data load or epoch 1 ran said "rerun the same command with --resume", which
    # is then refused: "--resume: no OUT.last.pt to resume from".
    import classifiers.train
    import terrain_gym.dataset.shards
    from terrain_gym import cli

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(terrain_gym.dataset.shards, "read_manifest", lambda data: {"parameters": {"clip_ms": 200}})
    monkeypatch.setattr(classifiers.train, "train", interrupted)
    out = tmp_path / "m.pt"
    argv = ["train-classifier", "--data", str(tmp_path), "--out", str(out), "--quiet"]
    assert cli.main(argv) == 130
    err = capsys.readouterr().err
    assert "nothing to resume: rerun the same command without --resume" in err and "with --resume" not in err
    (tmp_path / "m.last.pt").write_bytes(b"")  # an epoch was saved: resuming is right
    assert cli.main(argv) == 130
    assert "rerun the same command with --resume to continue from the last finished epoch" in capsys.readouterr().err


def test_evaluate_classifier_refusing_its_checkpoint_leaves_no_empty_output_folders(tmp_path, capsys):
    # It left the --json folder and the --figures folder it had made, empty (drive, record,
    # audio and figures clean up since 0.27.0).
    from terrain_gym import cli

    assert cli.main(["evaluate-classifier", "--checkpoint", str(tmp_path / "nope.pt"), "--data", str(tmp_path),
                     "--json", str(tmp_path / "a" / "b" / "e.json"), "--figures", str(tmp_path / "f" / "g")]) == 2
    assert "nope.pt' does not exist" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "f").exists()
