"""Adapting a classifier's front end to another microphone (classifiers.adapt, adapt-classifier)."""

from __future__ import annotations

import re

import numpy as np
import pytest
import soundfile as sf
import torch

from classifiers.adapt import MIN_STD, Moments, adapt_to_microphone, feature_moments, match_moments
from classifiers.checkpoint import load_checkpoint, save_checkpoint
from classifiers.dcnn import DCNN, DCNNConfig
from classifiers.frontend import FrontEnd, FrontEndConfig
from classifiers.streaming import StreamingClassifier, batch_beliefs
from terrain_gym.audio.wavio import resample
from terrain_gym.cli import main
from terrain_gym.dataset.generator import GenerateParams, generate, render_traces
from terrain_gym.dataset.shards import read_shard, shard_paths


@pytest.fixture(scope="module")
def shotgun_and_phone(tmp_path_factory):
    root = tmp_path_factory.mktemp("adapt")
    shotgun, phone = root / "shotgun", root / "phone"
    generate(shotgun, GenerateParams(hours=0.02, seed=5, seconds_per_class=1.0))
    render_traces(shotgun, phone, mic="phone")
    return shotgun, phone


@pytest.fixture(scope="module")
def checkpoint(shotgun_and_phone, tmp_path_factory):
    """An untrained M4 whose mean spectrum is the shotgun data's (adapting reads no weights)."""
    frontend = FrontEnd(FrontEndConfig())
    audio = [torch.from_numpy(read_shard(p, sha)["audio"] / np.float32(32768.0)) for p, sha in shard_paths(shotgun_and_phone[0])]
    frontend.fit_mean(audio)
    path = tmp_path_factory.mktemp("ckpt") / "m4.pt"
    torch.manual_seed(0)
    save_checkpoint(path, DCNN(DCNNConfig.variant("m4")), frontend, data_manifest_id="x")
    return path


def test_the_adapted_front_end_gives_the_target_the_references_moments(shotgun_and_phone, checkpoint, tmp_path):
    shotgun, phone = shotgun_and_phone
    out = tmp_path / "adapted.pt"
    record = adapt_to_microphone(checkpoint, shotgun, phone, out)
    before, after = load_checkpoint(checkpoint).frontend, load_checkpoint(out).frontend
    ref, tgt = feature_moments(before, shotgun), feature_moments(before, phone)
    assert record["reference"]["clips"] == ref.clips > 100 and record["target"]["split"] == "train"
    # The phone's band-pass and AGC move its features: the adaptation has something to do.
    assert float((ref.mean - tgt.mean).abs().max()) > 0.5
    # What the model sees: the reference through the old front end, the target through the new one.
    m0, s0, m1, s1 = before.mean_spectrum, before.feature_scale, after.mean_spectrum, after.feature_scale
    moving = (ref.std >= MIN_STD) & (tgt.std >= MIN_STD)
    assert moving.sum() > 400
    assert torch.allclose((tgt.mean - m1) * s1, (ref.mean - m0) * s0, atol=1e-4)
    assert torch.allclose((tgt.std * s1)[moving], (ref.std * s0)[moving], rtol=1e-4)
    assert torch.equal(s0, torch.ones_like(s0)) and not torch.equal(s1, s0)
    # The weights are the model's, the record is kept, and adapting again appends to it.
    for a, b in zip(load_checkpoint(checkpoint).model.state_dict().values(), load_checkpoint(out).model.state_dict().values()):
        assert torch.equal(a, b)
    # Adapted again, against the microphone it now hears right, it is as if adapted once to the new one
    # (a third: the phone's drives through a duller capsule; the phone dataset's own recordings are its
    # drives again, which adapting refuses as the same drives).
    third = tmp_path / "duller"
    third.mkdir()
    for wav in sorted((phone / "recordings").glob("*.wav")):
        audio, rate = sf.read(wav, dtype="float32")
        sf.write(third / wav.name, np.convolve(audio, [0.5, 0.5])[: len(audio)], rate, subtype="FLOAT")
    again, once = tmp_path / "again.pt", tmp_path / "once.pt"
    adapt_to_microphone(out, phone, third, again)
    adapt_to_microphone(checkpoint, shotgun, third, once)
    twice, direct = load_checkpoint(again), load_checkpoint(once)
    assert len(twice.meta["extra"]["adaptations"]) == 2
    assert torch.allclose(twice.frontend.feature_scale, direct.frontend.feature_scale, rtol=1e-5)
    assert torch.allclose(twice.frontend.mean_spectrum, direct.frontend.mean_spectrum, atol=1e-5)


def test_streaming_and_batch_beliefs_agree_on_an_adapted_checkpoint(shotgun_and_phone, checkpoint, tmp_path):
    out = tmp_path / "adapted.pt"
    adapt_to_microphone(checkpoint, *shotgun_and_phone, out)
    loaded = load_checkpoint(out)
    clips = read_shard(*shard_paths(shotgun_and_phone[1])[0])["audio"][:12] / np.float32(32768.0)
    batch = batch_beliefs(loaded.model, loaded.frontend, clips)
    stream = StreamingClassifier(loaded.model, loaded.frontend)
    assert np.abs(batch - np.stack([stream(c) for c in clips])).max() < 1e-5
    # The scale is used: the same clips through the unadapted front end give other beliefs.
    plain = load_checkpoint(checkpoint)
    assert np.abs(batch - batch_beliefs(plain.model, plain.frontend, clips)).max() > 1e-3


def test_a_checkpoint_from_before_the_feature_scale_loads_as_it_was_used(checkpoint, tmp_path):
    payload = torch.load(checkpoint, weights_only=True)
    del payload["frontend_state"]["feature_scale"]  # as 0.28.0 and earlier wrote them
    old = tmp_path / "old.pt"
    torch.save(payload, old)
    loaded, current = load_checkpoint(old), load_checkpoint(checkpoint)
    assert torch.equal(loaded.frontend.feature_scale, torch.ones(512))
    clips = np.random.default_rng(1).standard_normal((3, 8820)).astype(np.float32) * 0.1
    assert np.array_equal(batch_beliefs(loaded.model, loaded.frontend, clips),
                          batch_beliefs(current.model, current.frontend, clips))


def test_a_bin_that_does_not_move_keeps_its_scale():
    frontend = FrontEnd(FrontEndConfig(n_bins=3))
    ones = torch.ones(3)
    ref = Moments(torch.tensor([0.0, 1.0, 2.0]), torch.tensor([1.0, 0.0, 2.0]), 10, 70)
    tgt = Moments(torch.tensor([1.0, 1.0, 1.0]), torch.tensor([2.0, 0.5, 0.0]), 10, 70)
    match_moments(frontend, ref, tgt)
    assert torch.allclose(frontend.feature_scale, torch.tensor([0.5, 1.0, 1.0]))
    assert torch.all(torch.isfinite(frontend.mean_spectrum)) and torch.equal(frontend.feature_scale > 0, ones > 0)


def test_cli_adapt_classifier_writes_the_checkpoint_and_refuses_what_it_cannot_use(shotgun_and_phone, checkpoint,
                                                                                   tmp_path, capsys):
    shotgun, phone = shotgun_and_phone
    out = tmp_path / "cli" / "adapted.pt"
    assert main(["adapt-classifier", "--checkpoint", str(checkpoint), "--reference", str(shotgun),
                 "--target", str(phone), "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "feature scale" in said and f"evaluate-classifier --checkpoint {out}" in said
    assert load_checkpoint(out).meta["extra"]["adaptations"][0]["target"]["data"] == str(phone)
    with pytest.raises(ValueError, match="is the checkpoint being adapted; give another file name"):
        adapt_to_microphone(out, shotgun, phone, out)
    # A file of the user's at --out is not overwritten (train-classifier refuses it too).
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes")
    assert main(["adapt-classifier", "--checkpoint", str(checkpoint), "--reference", str(shotgun),
                 "--target", str(phone), "--out", str(notes)]) == 2
    assert "is a file and not a checkpoint" in capsys.readouterr().err and notes.read_text() == "my notes"
    adapt_to_microphone(checkpoint, shotgun, phone, out)  # a checkpoint there is replaced
    frontend = FrontEnd(FrontEndConfig(clip_samples=13_230))
    with pytest.raises(ValueError, match=r"holds 200 ms clips; the classifier takes 300 ms clips: adapt it with data "
                                         r"generated with --clip-ms 300"):
        feature_moments(frontend, shotgun)
    with pytest.raises(ValueError, match="--min-speed"):
        adapt_to_microphone(checkpoint, shotgun, phone, tmp_path / "x.pt", min_speed_mps=-1.0)
    # A speed no clip reaches: said, with the fix; nothing written.
    with pytest.raises(ValueError, match=r"clip\(s\) moving at 50.0 m/s or faster; adapting needs more"):
        adapt_to_microphone(checkpoint, shotgun, phone, tmp_path / "y.pt", min_speed_mps=50.0)
    assert not (tmp_path / "y.pt").exists()
    # On the command line a bad dataset is one line and exit code 2, and no empty folder is left.
    assert main(["adapt-classifier", "--reference", str(tmp_path), "--target", str(phone),
                 "--out", str(tmp_path / "new" / "a.pt")]) == 2
    assert "manifest.json" in capsys.readouterr().err and not (tmp_path / "new").exists()


def test_a_folder_of_recordings_is_a_target_of_its_own(shotgun_and_phone, checkpoint, tmp_path, capsys):
    shotgun, phone = shotgun_and_phone
    folder = tmp_path / "my drives"
    (folder / "day 1").mkdir(parents=True)
    wavs = sorted((phone / "recordings").glob("*.wav"))
    for i, wav in enumerate(wavs):  # nested folders, and one at 48 kHz stereo, as a user's own recorder writes
        audio, rate = sf.read(wav, dtype="float32")
        if i == 0:
            sf.write(folder / "day 1" / "first.wav", np.stack([resample(audio, rate, 48_000)] * 2, axis=1), 48_000,
                     subtype="FLOAT")  # 16 bits would add their own noise floor where the phone is quiet
        else:
            sf.write(folder / f"drive {i}.WAV", audio, rate, subtype="PCM_16")
    (folder / "notes.txt").write_text("not audio")
    out = tmp_path / "mine.pt"
    assert main(["adapt-classifier", "--checkpoint", str(checkpoint), "--reference", str(shotgun),
                 "--target", str(folder), "--out", str(out), "--split", "all", "--min-speed", "0"]) == 0  # the reference's clips
    said = capsys.readouterr().out
    assert "clips of its recordings" in said and "belief_source" in said
    record = load_checkpoint(out).meta["extra"]["adaptations"][0]["target"]
    assert sorted(record["sha256"]) == sorted(["day 1/first.wav"] + [f"drive {i}.WAV" for i in range(1, len(wavs))])
    # Every whole clip of every recording, silent ones left out (a stop in the acoustic model is silence).
    whole = sum(len(sf.read(p)[0]) * 44_100 // sf.info(p).samplerate // 8820 for p in folder.rglob("*.[wW][aA][vV]"))
    assert 0.5 * whole < record["clips"] <= whole
    # The same audio as the dataset's every clip, stops included (the phone's AGC lifts its noise
    # there: a recording's stops are matched too, so the README says to cut them): the same gains.
    from_dataset = tmp_path / "from_dataset.pt"
    adapt_to_microphone(checkpoint, shotgun, phone, from_dataset, split=None, min_speed_mps=0.0)
    a, b = load_checkpoint(out).frontend.feature_scale, load_checkpoint(from_dataset).frontend.feature_scale
    assert float((a / b - 1).abs().max()) < 0.02
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match=r"holds neither a generated dataset \(manifest.json\) nor recordings"):
        adapt_to_microphone(checkpoint, shotgun, empty, tmp_path / "z.pt")
    with pytest.raises(ValueError, match="is not a folder"):
        adapt_to_microphone(checkpoint, shotgun, folder / "notes.txt", tmp_path / "z.pt")


def test_inputs_that_would_give_a_wrong_checkpoint_are_refused(shotgun_and_phone, checkpoint, tmp_path):
    shotgun, phone = shotgun_and_phone
    out = tmp_path / "a.pt"
    # The folder above both datasets, read as recordings, mixed the two microphones' drives.
    with pytest.raises(ValueError, match=r"is not a dataset but holds 2 generated dataset\(s\).*give one dataset's folder"):
        adapt_to_microphone(checkpoint, shotgun, shotgun.parent, out)
    # One folder as both: the checkpoint unchanged, recorded as adapted.
    with pytest.raises(ValueError, match="are the same drives: adapting would change nothing"):
        adapt_to_microphone(checkpoint, phone, phone, out)
    # A dataset and its own recordings folder: the same drives (and microphone), once as a dataset and once
    # as recordings; it was taken, and matched the front end to the stops the recordings keep.
    for ref, tgt in ((shotgun, shotgun / "recordings"), (shotgun / "recordings", shotgun)):
        with pytest.raises(ValueError, match=rf"^--reference {re.escape(repr(str(ref)))} and --target "
                                             rf"{re.escape(repr(str(tgt)))} are the same drives, a dataset and its own "
                                             "recordings folder, heard through one microphone: there is nothing to adapt"):
            adapt_to_microphone(checkpoint, ref, tgt, out, split=None)
    # Swapped: the shotgun mapped onto the phone's moments.
    with pytest.raises(ValueError, match=r"--reference .* is not audio the checkpoint hears right.*are --reference and "
                                         r"--target swapped\?"):
        adapt_to_microphone(checkpoint, phone, shotgun, out)
    # A folder of a dataset, and a run that never wrote its manifest, are said as such.
    with pytest.raises(ValueError, match="is a folder inside the dataset"):
        adapt_to_microphone(checkpoint, shotgun, phone / "shards", out)
    unfinished = tmp_path / "unfinished"
    (unfinished / "recordings").mkdir(parents=True)
    (unfinished / "parameters.json").write_text((phone / "parameters.json").read_text())
    for wav in (phone / "recordings").glob("*.wav"):
        (unfinished / "recordings" / wav.name).write_bytes(wav.read_bytes())
    with pytest.raises(ValueError, match="holds an unfinished dataset run"):
        adapt_to_microphone(checkpoint, shotgun, unfinished, out)
    assert not out.exists()
    # An adapted checkpoint hears the phone right, not the shotgun: the shotgun is not its reference.
    adapted = tmp_path / "adapted.pt"
    adapt_to_microphone(checkpoint, shotgun, phone, adapted)
    with pytest.raises(ValueError, match=r"it is adapted: --reference takes drives heard through the microphone it was "
                                         r"last adapted to \(.*phone\)"):
        adapt_to_microphone(adapted, shotgun, phone / "recordings", out)
    assert not out.exists()


def test_fine_tuning_an_adapted_checkpoint_keeps_its_front_end_and_its_record(shotgun_and_phone, checkpoint, tmp_path):
    from classifiers.train import TrainConfig, train

    shotgun, phone = shotgun_and_phone
    adapted = tmp_path / "adapted.pt"
    adapt_to_microphone(checkpoint, shotgun, phone, adapted)
    said: list[str] = []
    base = {"model": "m4", "init": str(adapted), "epochs": 1, "patience": 1, "batch_size": 16, "max_windows": 16,
            "threads": 1}
    # On the shotgun drives it was adapted away from, the model would unlearn the adaptation.
    with pytest.raises(ValueError, match=r"is adapted from the microphone of --data .* fine-tune the checkpoint it was "
                                         r"adapted from"):
        train(TrainConfig(data=str(shotgun), out=str(tmp_path / "no.pt"), **base), progress=False, log=said.append)
    # On the phone's own labelled drives: the adapted front end is kept, and so is the record of it.
    out = tmp_path / "tuned.pt"
    train(TrainConfig(data=str(phone), out=str(out), **base), progress=False, log=said.append)
    tuned, start = load_checkpoint(out), load_checkpoint(adapted)
    assert torch.equal(tuned.frontend.feature_scale, start.frontend.feature_scale)
    assert tuned.meta["extra"]["adaptations"] == start.meta["extra"]["adaptations"]
    assert any("training keeps its adapted front end" in line for line in said)
