"""The dataset generator: alignment, determinism, resumption, splits, checksums, re-rendering."""

from __future__ import annotations

import errno
import json
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
import warnings
from dataclasses import replace
from importlib.resources import as_file
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from terrain_gym.audio.bankgen import DEFAULT_BANK_PARTS
from terrain_gym.audio.microphones import seeded_microphone
from terrain_gym.audio.renderer import AcousticRenderer
from terrain_gym.audio.wavio import quantize_int16
from terrain_gym.cli import main
from terrain_gym.courses import Course, Segment
from terrain_gym.dataset.episodes import assign_splits, check_distinct_courses, plan_episode
from terrain_gym.dataset.generator import (
    GenerateParams,
    _execute,
    _load_bank,
    build_manifest,
    generate,
    render_traces,
)
from terrain_gym.dataset.shards import DatasetError, read_manifest, read_shard, verify_dataset
from terrain_gym.fileio import sha256_of, write_json
from terrain_gym.resources import assets_path
from terrain_gym.terrains import TERRAIN_NAMES
from terrain_gym.trace import ContactTrace

# Three short episodes (9 classes x 1.5 s): one each for train, val and test.
PARAMS = GenerateParams(hours=0.011, seed=7, seconds_per_class=1.5)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("ds") / "one_worker"
    generate(root, PARAMS, workers=1)
    return root


def test_layout_and_manifest(dataset):
    manifest = verify_dataset(dataset)
    assert len(manifest["episodes"]) == PARAMS.n_episodes == 3
    assert sorted(manifest["splits"]) == ["test", "train", "val"]
    assert all(len(v) == 1 for v in manifest["splits"].values())
    for episode in manifest["episodes"]:
        for key in ("shard", "recording", "labels", "trace", "heights"):
            assert (dataset / episode[key]).is_file()
    assert manifest["parameters"]["clip_ms"] == 200 and manifest["clip_samples"] == 8820
    assert manifest["generator_version"]


def test_records_give_the_patches_and_the_time_stood_on_each(dataset):
    from terrain_gym.courses import Segment
    from terrain_gym.dataset.episodes import EpisodePlan
    from terrain_gym.dataset.generator import _drive_record, drive_episode, label_track

    for episode in read_manifest(dataset)["episodes"]:
        bounds = np.array(episode["patch_bounds_m"])
        assert bounds[0, 0] == 0.0 and np.allclose(bounds[1:, 0], bounds[:-1, 1])  # patches abut along x
        planned = np.array([s["length_m"] for s in episode["segments"]])
        assert np.all(np.abs(bounds[:, 1] - bounds[:, 0] - planned) <= 0.0101)  # snapped to the 2 cm grid
        stood = np.array(episode["stood_s"])
        assert stood[0] < 0.1 and np.all(stood[1:][np.array(episode["stops_s"][1:]) == 0] == 0)  # only the start
    # A stop with room to brake is held; one on a short slow patch after a fast one is not, and
    # (since 0.27.0) its timer no longer cuts the next stop short (that one was held for 0 s).
    for lengths, speeds, stops, stood in (((3.0, 3.0), (0.5, 0.5), (0.0, 1.0), (1.0,)),
                                          ((3.0, 0.6, 2.0), (1.2, 0.1, 0.5), (0.0, 1.5, 0.0), (0.0, 0.0)),
                                          ((3.0, 0.6, 3.0), (1.2, 0.1, 0.5), (0.0, 1.5, 1.0), (0.0, 1.0))):
        segments = tuple(Segment(t, length) for t, length in zip(("asphalt", "wood", "carpet"), lengths))
        plan = EpisodePlan(index=0, seed=5, segments=segments, speeds_mps=speeds, stops_s=stops)
        course, trace = drive_episode(plan)
        record = _drive_record(course, label_track(trace, 0, int(trace.time_s[-1] * 44100)), 0)
        assert record["stood_s"][1:] == [pytest.approx(t, abs=0.15) if t else 0.0 for t in stood], record


def test_labels_align_with_audio_and_the_course(dataset):
    manifest = read_manifest(dataset)
    episode = manifest["episodes"][0]
    import soundfile as sf

    audio, rate = sf.read(str(dataset / episode["recording"]), dtype="int16")
    assert rate == 44100
    with np.load(dataset / episode["labels"]) as labels:
        t, terrain = labels["time_s"], labels["terrain"]
    trace = ContactTrace.load(dataset / episode["trace"])
    assert len(t) == len(audio) // 441
    # 10 ms frames, each labelled at its centre: frame i covers samples [441 i, 441 (i + 1)).
    np.testing.assert_allclose(t, (np.arange(len(t)) + 0.5) * 0.01, rtol=0, atol=1e-9)
    # The recording is the saved trace rendered from its first sample, not shifted against the
    # trace that the labels come from: render it again here, in one piece.
    assert manifest["parameters"]["noise"] == "none"
    course = Course([Segment(**s) for s in episode["segments"]], np.random.default_rng(episode["seed"]),
                    name=episode["name"])
    mic = seeded_microphone(manifest["parameters"]["mic"], episode["seed"])
    assert np.array_equal(audio, quantize_int16(AcousticRenderer(course, mic, seed=episode["seed"]).render(trace)))
    # The label at time t is the terrain under the wheel at time t (the trace row of t).
    rows = np.searchsorted(trace.time_s, t - 1e-9)
    assert np.array_equal(terrain, trace.terrain_index[rows])
    # ... and that is the class laid at the wheel's position on the course.
    order = [s["terrain"] for s in episode["segments"]]
    contact_x = trace.contact_position_m[rows, 0, 0]
    starts = np.cumsum([0.0] + [round(s["length_m"] / 0.02) * 0.02 for s in episode["segments"]])
    inside = np.abs(contact_x[:, None] - starts[None, :]).min(axis=1) > 0.02
    expected = np.array([TERRAIN_NAMES.index(order[min(k, 8)]) for k in np.searchsorted(starts, contact_x) - 1])
    assert np.mean(terrain[inside, 0] == expected[inside]) > 0.99
    # Shard clips are the recording cut into 200 ms pieces, with the label track's majority.
    shard = read_shard(dataset / episode["shard"])
    assert np.array_equal(shard["audio"].ravel(), audio[: shard["audio"].size])
    frames = terrain[: len(shard["terrain"]) * 20].reshape(-1, 20 * 2)
    pure = np.all(frames == frames[:, :1], axis=1)
    assert np.array_equal(shard["pure"], pure & (frames[:, 0] >= 0))
    assert np.array_equal(shard["terrain"][pure], frames[pure, 0])


def test_same_bytes_with_two_workers(dataset, tmp_path):
    other = tmp_path / "two_workers"
    generate(other, PARAMS, workers=2)
    assert _files(other) == _files(dataset)
    # Workers finish in any order, and with three alike episodes the first usually finishes
    # first: the manifest must not depend on the order the records come in.
    records = [json.loads(p.read_text()) for p in sorted((dataset / "episodes").glob("*.json"))]
    parameters = read_manifest(dataset)["parameters"]
    write_json(tmp_path / "reversed.json", build_manifest(dataset, parameters, records[::-1]))
    assert (tmp_path / "reversed.json").read_bytes() == (dataset / "manifest.json").read_bytes()


def test_noise_and_a_bank_give_the_same_bytes_with_two_workers(dataset, tmp_path):
    # Each worker process keeps its own noise recordings and sample bank (read once per
    # process): the bytes must not depend on which process rendered an episode.
    one = render_traces(dataset, tmp_path / "one", noise="aware", bank="default", workers=1)
    two = render_traces(dataset, tmp_path / "two", noise="aware", bank="default", workers=2)
    assert one == two and _files(tmp_path / "one") == _files(tmp_path / "two")
    noise = np.concatenate([read_shard(tmp_path / "one" / e["shard"])["noise"] for e in one["episodes"]])
    assert len(set(noise.tolist())) > 1  # noise-aware: categories drawn per clip


def test_killed_run_resumes_to_the_same_result(dataset, tmp_path):
    root = tmp_path / "killed"
    cmd = [sys.executable, "-m", "terrain_gym.cli", "generate", "--out", str(root), "--hours", str(PARAMS.hours),
           "--seed", str(PARAMS.seed), "--seconds-per-class", str(PARAMS.seconds_per_class), "--quiet"]
    # From tmp_path, not the checkout: `python -m` puts the working folder first on sys.path, and
    # a checkout's terrain_gym/ lacks the assets that the installed package maps in.
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    first = root / "episodes" / "episode_00000.json"
    deadline = time.monotonic() + 300
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    running = proc.poll() is None
    proc.send_signal(signal.SIGKILL)
    _, err = proc.communicate()
    # The kill must land mid-run: after the first episode, before the manifest.
    assert running, f"the generator ended before it was killed: {err.decode()[-2000:]}"
    assert first.exists(), "no episode finished within 300 s"
    assert not (root / "manifest.json").exists(), "killed before the end: no manifest yet"
    finished = first.stat().st_mtime_ns
    # A temporary that a killed writer left beside a file no rerun rewrites (its episode finished): swept at the end.
    stale = root / "shards" / ".episode_00000.npz.999999999.abcd1234.npz.tmp"
    stale.write_bytes(b"half a shard")
    assert main(["generate", "--out", str(root), "--hours", str(PARAMS.hours), "--seed", str(PARAMS.seed),
                 "--seconds-per-class", str(PARAMS.seconds_per_class), "--quiet"]) == 0
    assert first.stat().st_mtime_ns == finished, "the finished episode was redone, not skipped"
    produced = {k: v for k, v in _files(root).items() if not k.startswith(".")}
    assert produced == _files(dataset) and not stale.exists()


def test_locations_never_cross_splits(dataset):
    manifest = read_manifest(dataset)
    by_split: dict[str, set[int]] = {}
    for episode in manifest["episodes"]:
        shard = read_shard(dataset / episode["shard"])
        locations = set(shard["location"][shard["location"] >= 0].tolist())
        assert locations <= set(episode["locations"])
        by_split.setdefault(episode["split"], set()).update(locations)
    splits = list(by_split.values())
    assert all(not (a & b) for i, a in enumerate(splits) for b in splits[i + 1 :])
    # The ids above are distinct by construction (episode * 1000 + patch); what would leak a
    # location is two episodes drawing the same surfaces, i.e. the same course seed.
    seeds = [episode["seed"] for episode in manifest["episodes"]]
    assert len(set(seeds)) == len(seeds)
    check_distinct_courses(0, 2000)  # the shipped data's seed, 2000 episodes: about 100 hours


def test_two_episodes_with_one_course_seed_are_refused(tmp_path, monkeypatch):
    import terrain_gym.dataset.episodes as episodes

    real = episodes.plan_episode

    def colliding(seed, index, seconds_per_class=6.0):
        plan = real(seed, index, seconds_per_class)
        return replace(plan, seed=real(seed, 0).seed) if index == 2 else plan

    monkeypatch.setattr(episodes, "plan_episode", colliding)
    with pytest.raises(ValueError, match=r"episodes 0 and 2 of --seed 7 draw the same course seed.*choose another --seed"):
        generate(tmp_path / "x", PARAMS)
    assert not (tmp_path / "x" / "episodes").exists()  # refused before any episode ran
    assert assign_splits(50, 0).count("test") == 5 and assign_splits(50, 0).count("val") == 5
    # Among very many episodes another seed would collide too: the message says what limits it.
    with pytest.raises(ValueError, match=r"among 100000 episodes about 90% of seeds collide .* up to about 300 hours"):
        episodes.check_distinct_courses(7, 100_000)  # episodes 0 and 2 collide: stops at once


def test_a_run_that_would_not_fit_on_the_disk_is_noted(tmp_path, monkeypatch, capsys):
    import shutil
    from collections import namedtuple

    from terrain_gym.cli import main

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10**9, 10**9 - 10**6, 10**6))  # 1 MB free
    assert main(["generate", "--out", str(tmp_path / "d"), "--hours", "0.003", "--seconds-per-class", "1"]) == 0
    said = capsys.readouterr()
    assert "generating 2 episodes into" in said.out and "GB" in said.out  # the plan, before it runs
    assert "terrain-gym: note: the 2 episodes to run need about" in said.err and "GB are free" in said.err
    assert "resuming" not in said.out and re.search(r"wrote .*d: [\d.]+ h in 2 episodes \(pure", said.out)
    assert main(["generate", "--out", str(tmp_path / "d"), "--hours", "0.003", "--seconds-per-class", "1"]) == 0
    assert "resuming: 2 of 2 episodes were finished before, verified and kept" in capsys.readouterr().out
    assert main(["generate", "--out", str(tmp_path / "d"), "--hours", "0.003", "--seconds-per-class", "2"]) == 2
    assert "resuming" not in capsys.readouterr().out  # refused (other parameters) before any resume is announced


def test_classes_are_balanced(dataset):
    # By construction: every class once per episode, for the same planned time.
    planned = {name: 0.0 for name in TERRAIN_NAMES}
    for i in range(300):
        plan = plan_episode(0, i)
        for seg, v, stop in zip(plan.segments, plan.speeds_mps, plan.stops_s):
            planned[seg.terrain] += seg.length_m / v + stop
    shares = np.array(list(planned.values())) / np.mean(list(planned.values()))
    assert np.all(np.abs(shares - 1.0) < 0.05), shares  # documented tolerance: 5 % of the mean
    # Realised: every class is in every split of even a three-episode dataset.
    counts = read_manifest(dataset)["class_clips"]
    assert all(counts[s][c] > 0 for s in counts for c in TERRAIN_NAMES)


def test_corrupted_shard_is_detected_and_named(dataset, tmp_path):
    import shutil

    copy = tmp_path / "corrupt"
    shutil.copytree(dataset, copy)
    shard = copy / read_manifest(copy)["episodes"][1]["shard"]
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=shard.name) as error:
        verify_dataset(copy)
    verify_dataset(copy, folders=("traces",))  # the traces are intact
    # The command the error gives reruns the generator, which notices, redoes that episode only,
    # and restores the same bytes.
    command = re.search(r"rerun `(terrain-gym generate [^`]+)` to restore it", str(error.value)).group(1)
    assert f"--out {copy}" in command and "--seed 7" in command and "--seconds-per-class 1.5" in command
    records = {i: copy / "episodes" / f"episode_{i:05d}.json" for i in range(3)}
    before = {i: path.stat().st_mtime_ns for i, path in records.items()}
    assert main([*shlex.split(command)[1:], "--quiet"]) == 0
    assert _files(copy) == _files(dataset)
    assert [records[i].stat().st_mtime_ns == before[i] for i in range(3)] == [True, False, True]
    # render-traces checks the files it reads: a corrupt path-heights file is named.
    heights = copy / read_manifest(copy)["episodes"][0]["heights"]
    heights.write_bytes(heights.read_bytes()[:-8])
    with pytest.raises(DatasetError, match=heights.name):
        render_traces(copy, tmp_path / "out")


def test_an_edited_manifest_is_told_from_a_corrupt_file_and_rebuilt(dataset, tmp_path):
    from terrain_gym.dataset.loader import ClipShardDataset

    def edited(name, edit):
        copy = tmp_path / name
        shutil.copytree(dataset, copy)
        manifest = json.loads((copy / "manifest.json").read_text())
        edit(manifest)
        (copy / "manifest.json").write_text(json.dumps(manifest))
        return copy

    def rebuilt(copy, error):  # the command the error names rebuilds the manifest byte for byte
        command = re.search(r"rerun `(terrain-gym generate [^`]+)` to rebuild the manifest", str(error.value)).group(1)
        assert main([*shlex.split(command)[1:], "--quiet"]) == 0
        assert _files(copy) == _files(dataset)

    shard = read_manifest(dataset)["episodes"][1]["shard"]
    copy = edited("sha", lambda m: m["files"][shard].update(sha256="0" * 64))
    with pytest.raises(DatasetError, match=r"matches its episode record \(episodes/episode_00001\.json\) but "
                                           r"not manifest\.json, so the manifest was edited") as error:
        verify_dataset(copy)
    rebuilt(copy, error)
    # An episode moved to another split in the splits table, or in the episodes list, only.
    first = read_manifest(dataset)["episodes"][0]
    ident, split = first["id"], first["split"]
    other = next(s for s in ("train", "val", "test") if s != split)
    for name, edit in (("table", lambda m: (m["splits"][split].remove(ident), m["splits"][other].append(ident))),
                       ("record", lambda m: m["episodes"][0].update(split=other))):
        copy = edited(name, edit)
        with pytest.raises(DatasetError, match=rf"episode {ident} is in split .* the splits table lists it "
                                               r"under .*: the manifest was edited") as error:
            ClipShardDataset(copy, other)
        rebuilt(copy, error)
    # Both moved alike: the shard's own split column tells.
    copy = edited("both", lambda m: (m["splits"][split].remove(ident), m["splits"][other].append(ident),
                                     m["episodes"][0].update(split=other)))
    with pytest.raises(DatasetError, match=rf"its clips are of split {split}, but the manifest puts the "
                                           rf"episode in '{other}'") as error:
        ClipShardDataset(copy, other).count()
    rebuilt(copy, error)
    copy = edited("classes", lambda m: m["classes"].pop())
    with pytest.raises(DatasetError, match=r"outside 0\.\.7, the manifest's 8 classes: the shard or the "
                                           r"manifest's 'classes' was altered; rerun `terrain-gym generate"):
        ClipShardDataset(copy, "train").count()


def test_an_unfinished_run_or_a_file_given_as_the_dataset_says_what_to_do(dataset, tmp_path):
    import shutil

    copy = tmp_path / "stopped"
    shutil.copytree(dataset, copy)
    (copy / "manifest.json").unlink()  # as if stopped after its last episode
    with pytest.raises(DatasetError, match="holds an unfinished dataset run; rerun `terrain-gym generate") as error:
        read_manifest(copy)
    assert main([*shlex.split(re.search(r"`([^`]+)`", str(error.value)).group(1))[1:], "--quiet"]) == 0
    assert _files(copy) == _files(dataset)
    # Another file written over the manifest (a checkpoint, say), or a truncated one: named, with the command.
    for damaged, said in ((b"PK\x03\x04\x80\xff binary", "not a text file"), (b'{"format": ', "not valid JSON")):
        (copy / "manifest.json").write_bytes(damaged)
        with pytest.raises(DatasetError, match=rf"manifest.json: {said} .*; rerun `terrain-gym generate") as error:
            read_manifest(copy)
    assert main([*shlex.split(re.search(r"`([^`]+)`", str(error.value)).group(1))[1:], "--quiet"]) == 0
    assert _files(copy) == _files(dataset)
    for path in (dataset / "manifest.json", dataset / read_manifest(dataset)["episodes"][0]["shard"]):
        with pytest.raises(DatasetError, match="is a file: give the dataset's folder"):
            read_manifest(path)
    # A re-rendered dataset's command is render-traces from its source.
    rendered = tmp_path / "phone"
    render_traces(dataset, rendered, mic="phone")
    (rendered / "manifest.json").unlink()
    with pytest.raises(DatasetError, match=rf"rerun `terrain-gym render-traces --data {dataset.resolve()} "
                                           rf"--out {rendered} --mic phone --noise none --bank none --sources all` "
                                           "to finish it"):
        read_manifest(rendered)


def test_render_traces_reproduces_and_changes_only_the_sound(dataset, tmp_path):
    same = tmp_path / "same"
    render_traces(dataset, same)
    assert _files(same).keys() == _files(dataset).keys()
    for rel, content in _files(dataset).items():
        if rel.startswith(("shards", "recordings", "traces", "episodes")):
            assert _files(same)[rel] == content, rel
    # The saved traces and path heights are hard links to the source's, not copies.
    for e in read_manifest(same)["episodes"]:
        for rel in (e["trace"], e["heights"]):
            assert (same / rel).stat().st_ino == (dataset / rel).stat().st_ino, rel
    phone = tmp_path / "phone"
    manifest = render_traces(dataset, phone, mic="phone", noise="street", snr_db=0.0, hard_link=False)
    assert manifest["parameters"]["mic"] == "phone"
    episode = manifest["episodes"][0]
    assert (phone / episode["trace"]).read_bytes() == (dataset / episode["trace"]).read_bytes()
    assert (phone / episode["trace"]).stat().st_ino != (dataset / episode["trace"]).stat().st_ino  # copied
    a, b = read_shard(phone / episode["shard"]), read_shard(dataset / episode["shard"])
    assert np.array_equal(a["terrain"], b["terrain"]) and not np.array_equal(a["audio"], b["audio"])
    assert np.all(a["snr_db"] == 0.0) and np.all(a["noise"] == 5)
    # Back to clean audio: the source's SNR is dropped with its noise, not recorded beside "none";
    # an SNR given with no noise is refused, before any folder is made.
    clean = render_traces(phone, tmp_path / "clean", noise="none")["parameters"]
    assert (clean["noise"], clean["snr_db"]) == ("none", None)
    with pytest.raises(ValueError, match="--noise none mixes in none: drop --snr"):
        render_traces(dataset, tmp_path / "snr_only", snr_db=0.0)
    with pytest.raises(ValueError, match="--snr-std 3 is the noise-aware sampler's spread.*street the SNR is fixed"):
        render_traces(phone, tmp_path / "spread", snr_std_db=3.0)
    assert not (tmp_path / "snr_only").exists() and not (tmp_path / "spread").exists()


def test_render_traces_of_a_dataset_without_path_heights(dataset, tmp_path):
    # terrain-gym 0.5.0 saved no path heights: re-rendering then generates the profiles, gives
    # the same audio, and writes the heights into the new dataset.
    old = tmp_path / "old"
    shutil.copytree(dataset, old)
    records = []
    for path in sorted((old / "episodes").glob("*.json")):
        record = json.loads(path.read_text())
        (old / record.pop("heights")).unlink()
        record["files"] = {k: v for k, v in record["files"].items() if not k.endswith(".heights.npz")}
        path.write_text(json.dumps(record))
        records.append(record)
    manifest = read_manifest(old)
    write_json(old / "manifest.json", build_manifest(old, manifest["parameters"], records))
    verify_dataset(old)
    render_traces(old, tmp_path / "again")
    for rel, content in _files(dataset).items():
        if rel.startswith(("shards", "recordings", "traces")):
            assert (tmp_path / "again" / rel).read_bytes() == content, rel


def test_clipped_audio_is_counted_and_said(dataset, tmp_path):
    import soundfile

    from terrain_gym.cli import CLIPPED_NOTE_SHARE, _summarise_dataset

    # The procedural model's loudest impacts reach full scale now and then: counted, too rare to note.
    counts = [e["clipped_samples"] for e in read_manifest(dataset)["episodes"]]
    assert all(isinstance(n, int) and n >= 0 for n in counts)
    assert sum(counts) < CLIPPED_NOTE_SHARE * 44100 * read_manifest(dataset)["duration_s"]["total"]
    assert "clipped" not in _summarise_dataset(read_manifest(dataset))
    with as_file(assets_path(*DEFAULT_BANK_PARTS)) as bank:  # the shipped bank 30 dB too loud, as float WAVs
        for wav in Path(bank).glob("*/*.wav"):
            (tmp_path / "loud" / wav.parent.name).mkdir(parents=True, exist_ok=True)
            audio, rate = soundfile.read(wav, dtype="float32")
            soundfile.write(tmp_path / "loud" / wav.parent.name / wav.name, audio * 31.6, rate, subtype="FLOAT")
    with pytest.warns(UserWarning, match="beyond full scale"):
        manifest = generate(tmp_path / "ds", replace(PARAMS, hours=0.004, bank=str(tmp_path / "loud")))
    clipped = sum(e["clipped_samples"] for e in manifest["episodes"])
    assert clipped > 0
    said = _summarise_dataset(manifest)
    assert f"note: {clipped} samples (" in said and "lower the sample bank's level" in said
    assert ("--snr" in said) == (manifest["parameters"]["noise"] != "none")  # no noise to lower in a clean dataset


def test_sample_bank_datasets_save_the_same_path_heights(dataset, tmp_path, monkeypatch):
    # Sample-bank wheels read no profile, so the generator looks the heights up itself.
    from terrain_gym.audio import bankgen
    from terrain_gym.dataset import generator

    with as_file(assets_path(*DEFAULT_BANK_PARTS)) as bank:
        shutil.copytree(bank, tmp_path / "mybank")
    monkeypatch.chdir(tmp_path)
    loads = []
    monkeypatch.setattr(bankgen, "load_bank", lambda folder: loads.append(folder) or bankgen.SampleBank.load(folder))
    monkeypatch.setattr(generator, "_BANKS", {})
    manifest = generate(tmp_path / "bank", replace(PARAMS, bank="mybank"))  # a relative folder
    assert len(manifest["episodes"]) > 1 and len(loads) == 1  # loaded once (one process), not per episode
    for episode in manifest["episodes"]:
        assert (tmp_path / "bank" / episode["heights"]).read_bytes() == (dataset / episode["heights"]).read_bytes()
        assert (tmp_path / "bank" / episode["shard"]).read_bytes() != (dataset / episode["shard"]).read_bytes()
    # The bank is stored as an absolute path (as typed, it named no folder from elsewhere) with
    # the checksums of its files: a bank edited before a resume is refused, not mixed in.
    parameters = manifest["parameters"]
    assert parameters["bank"] == str(tmp_path / "mybank")
    assert "cobble/location0.wav" in parameters["bank_sha256"] and "bank.json" in parameters["bank_sha256"]
    shutil.copyfile(tmp_path / "mybank" / "cobble" / "location1.wav", tmp_path / "mybank" / "cobble" / "location0.wav")
    with pytest.raises(ValueError, match=r"other parameters \(bank_sha256: changed cobble/location0.wav since the "
                                         r"dataset began\)"):
        generate(tmp_path / "bank", replace(PARAMS, bank="mybank"))
    # Edited while a run renders: the episodes mix two banks, so no manifest is written, and the error says why.
    def edit_after_the_first(*args, _real=generator.generate_episode):
        record = _real(*args)
        if record["id"] == 0:
            shutil.copyfile(tmp_path / "mybank" / "wood" / "location1.wav", tmp_path / "mybank" / "wood" / "location0.wav")
        return record
    monkeypatch.setattr(generator, "generate_episode", edit_after_the_first)
    with pytest.raises(DatasetError, match=r"mybank changed while .*mixed was rendered \(changed wood/location0.wav\)"
                                           r".*no manifest was written: delete the folder and run again"):
        generate(tmp_path / "mixed", replace(PARAMS, bank="mybank"))
    assert not (tmp_path / "mixed" / "manifest.json").exists() and len(loads) == 3  # reloaded after the edit
    # A bank folder moved since: render-traces says where the path came from and what to give.
    shutil.move(tmp_path / "mybank", tmp_path / "moved")
    with pytest.raises(ValueError, match=r"bank was rendered with the sample bank .*mybank, which is not there any "
                                         r"more: give it with --bank FOLDER \(where it is now\), or --bank none"):
        render_traces(tmp_path / "bank", tmp_path / "phone", mic="phone")
    # render-traces --bank none goes back to the procedural model: the procedural dataset's bytes.
    again = render_traces(tmp_path / "bank", tmp_path / "procedural", bank="none")
    assert again["parameters"]["bank"] is None and "bank_sha256" not in again["parameters"]
    # Its rerun command names --bank none: without it, render-traces would take the source's bank and refuse.
    from terrain_gym.cli import main
    from terrain_gym.dataset.shards import rerun_command

    (tmp_path / "procedural" / "manifest.json").unlink()
    command = rerun_command(tmp_path / "procedural")
    assert "--bank none" in command
    assert main([*shlex.split(command)[1:], "--quiet"]) == 0 and read_manifest(tmp_path / "procedural") == again
    for episode in again["episodes"]:
        assert (tmp_path / "procedural" / episode["shard"]).read_bytes() == (dataset / episode["shard"]).read_bytes()


def test_the_rerun_command_carries_every_generate_parameter(tmp_path):
    import dataclasses

    from terrain_gym.cli import build_parser, generate_params
    from terrain_gym.dataset.shards import rerun_command

    # Every field away from its default: a field added to GenerateParams without a flag in the
    # rerun command would make the rerun a run with other parameters (refused, or worse).
    cases = [GenerateParams(hours=0.5, clip_ms=300, seed=9, mic="phone", noise="aware", snr_db=5.0, snr_std_db=3.0,
                            seconds_per_class=4.0, bank=str(tmp_path / "bank"), demand=str(tmp_path / "demand")),
             GenerateParams(hours=0.5, sources="motors")]  # a stem mixes no noise
    defaults = {f.name: f.default for f in dataclasses.fields(GenerateParams) if f.default is not dataclasses.MISSING}
    assert all(any(getattr(p, name) != value for p in cases) for name, value in defaults.items())
    for params in cases:
        write_json(tmp_path / "parameters.json", dataclasses.asdict(params))
        assert generate_params(build_parser().parse_args(shlex.split(rerun_command(tmp_path))[1:])) == params


def test_random_microphone_per_episode_is_recorded_and_reproduced(dataset, tmp_path):
    # Re-rendering a random-microphone dataset with --mic random draws the same microphones
    # (they come from the episode seeds) and so the same bytes; episodes differ in microphone.
    first = render_traces(dataset, tmp_path / "random", mic="random")
    again = render_traces(tmp_path / "random", tmp_path / "again", mic="random")
    mics = [e["microphone"] for e in first["episodes"]]
    assert [e["microphone"] for e in again["episodes"]] == mics
    assert len({m["motor_distance_m"] for m in mics}) == len(mics)
    for episode in first["episodes"]:
        assert (tmp_path / "random" / episode["shard"]).read_bytes() == (tmp_path / "again" / episode["shard"]).read_bytes()
        shotgun = read_shard(dataset / episode["shard"])["audio"]
        assert not np.array_equal(read_shard(tmp_path / "random" / episode["shard"])["audio"], shotgun)
    assert "microphone" not in read_manifest(dataset)["episodes"][0]  # named microphones: in the parameters
    with pytest.raises(ValueError, match="unknown --mic 'lapel'; choose one of: shotgun, phone, random"):
        GenerateParams(hours=1, mic="lapel")
    # --bank none is the procedural model, as in render-traces; an empty one (the working folder) is refused.
    assert GenerateParams(hours=1, bank="none").bank is None
    for name in ("bank", "demand"):
        with pytest.raises(ValueError, match=f"--{name} is empty: give a folder"):
            GenerateParams(hours=1, noise="aware", **{name: " "})


def test_noise_aware_generation_labels_every_clip(tmp_path):
    root = tmp_path / "aware"
    generate(root, GenerateParams(hours=0.004, seed=3, seconds_per_class=1.5, noise="aware", snr_db=5.0))
    shard = read_shard(root / read_manifest(root)["episodes"][0]["shard"])
    assert np.all(shard["noise"] >= 0) and len(set(shard["noise"].tolist())) > 2
    assert 0.0 < np.mean(shard["snr_db"]) < 12.0 and np.std(shard["snr_db"]) > 4.0


def test_bad_requests_fail_clearly(dataset, tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="other parameters"):
        generate(dataset, GenerateParams(hours=0.011, seed=8, seconds_per_class=1.5))
    with pytest.raises(ValueError, match="--noise street needs a finite --snr"):
        GenerateParams(hours=1, noise="street")
    with pytest.raises(ValueError, match="multiple of 10"):
        GenerateParams(hours=1, clip_ms=205)
    with pytest.raises(ValueError, match=r"--clip-ms 20000 is longer than each patch is driven \(--seconds-per-class "
                                         r"6 s\), so no clip would lie on one terrain"):
        GenerateParams(hours=1, clip_ms=20000)  # was made, with no pure clip, and training said "generate more"
    for damage in ('{"seed": ', "[1, 2]"):  # a truncated record of the run's parameters, and a foreign one
        damaged = tmp_path / "damaged"
        damaged.mkdir(exist_ok=True)
        (damaged / "parameters.json").write_text(damage)
        with pytest.raises(DatasetError, match=r"damaged.*parameters.json is damaged: not .*restore it"):
            generate(damaged, PARAMS)
    with as_file(assets_path(*DEFAULT_BANK_PARTS)) as bank:  # a bank without two terrains
        partial = tmp_path / "partial_bank"
        shutil.copytree(bank, partial)
    meta = json.loads((partial / "bank.json").read_text())
    for gone in ("linoleum", "wood"):
        shutil.rmtree(partial / gone)
        meta["files"] = {k: v for k, v in meta["files"].items() if not k.startswith(gone + "/")}
    (partial / "bank.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"--bank .*partial_bank: the sample bank has no recordings of wood, linoleum, which every episode"):
        generate(tmp_path / "banked", replace(PARAMS, bank=str(partial)))
    assert not (tmp_path / "banked").exists()  # refused before the folder was touched
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OSError, match="cannot write to output folder"):
        generate(blocker / "sub", PARAMS)
    import terrain_gym.dataset.generator as gen

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(gen, "write_npz", full)
    with pytest.raises(OSError, match="disk full.*rerun the same command"):
        generate(tmp_path / "full", PARAMS)
    with pytest.raises(DatasetError, match="not a generated dataset"):
        render_traces(tmp_path, tmp_path / "x")


def test_a_bad_input_leaves_no_folder_behind_and_no_file_is_overwritten(dataset, tmp_path, street_hum_demand):
    # Every input is checked before the output folder is made: after the mistake, the corrected
    # command runs (a parameters.json of the failed run would lock the folder to the bad values).
    out = tmp_path / "out"
    for bad, message in (
        (dict(noise="white", snr_db=1e6), r"--snr must be a number of dB in \[-40, 60\]"),
        (dict(noise="aware", snr_std_db=-3.0), r"--snr-std must be"),
        (dict(seed=-1), r"--seed must be a whole number >= 0"),
        (dict(noise="none", snr_db=float("nan")), r"--snr must be"),
        (dict(noise="none", snr_db=0.0), r"--snr 0 sets the level of the noise, but --noise none mixes in none"),
        (dict(noise="white", snr_db=0.0, snr_std_db=3.0), r"--snr-std 3 .* with --noise white the SNR is fixed"),
    ):
        with pytest.raises(ValueError, match=message):
            generate(out, replace(PARAMS, **bad))
    with pytest.raises(ValueError, match="holds no domestic recording .*synthetic stand-in"):
        generate(out, replace(PARAMS, noise="domestic", snr_db=0.0, demand=str(street_hum_demand)))
    with pytest.raises(ValueError, match="--workers must be at least 1"):
        generate(out, PARAMS, workers=0)
    with pytest.raises(ValueError, match="--workers must be at least 1"):
        render_traces(dataset, out, mic="phone", workers=0)
    assert not out.exists()
    # A folder of the user's is not written into; a finished dataset names the way out.
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "manifest.json").write_text("my notes")
    with pytest.raises(ValueError, match=r"is not empty \(manifest.json\) and holds no dataset run"):
        generate(mine, PARAMS)
    assert (mine / "manifest.json").read_text() == "my notes" and sorted(p.name for p in mine.iterdir()) == ["manifest.json"]
    with pytest.raises(ValueError, match=r"other parameters \(seed: the dataset's 7, this run's 8\).*delete the folder "
                                         r"to start afresh"):
        generate(dataset, replace(PARAMS, seed=8))
    # A dataset begun by another version: the refusal and the repair hint name it (their advice,
    # "the same parameters", could not be followed with this version).
    from terrain_gym.dataset.shards import _rerun_hint

    text = (dataset / "parameters.json").read_text()
    (dataset / "parameters.json").write_text(json.dumps({**json.loads(text), "generator_version": "0.19.0"}))
    try:
        with pytest.raises(ValueError, match=r"generator_version: the dataset's '0.19.0', this run's '0\.\d+\.\d+'\); "
                                             r"terrain-gym 0.19.0 began it and only that version resumes or repairs "
                                             r"it \(pip install terrain-gym==0.19.0\)"):
            generate(dataset, PARAMS)
        assert _rerun_hint(dataset, "restore it").startswith("with terrain-gym 0.19.0 installed (the version that made")
    finally:
        (dataset / "parameters.json").write_text(text)  # the module's dataset, as it was


def test_a_refused_generate_says_one_line(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    assert main(["generate", "--out", str(mine), "--hours", "0.01"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds no dataset run" in err and "generating" not in err  # no empty bar before it


def test_a_folder_named_ray_is_not_taken_for_ray(monkeypatch, tmp_path):
    # Ray's session folder /tmp/ray imports as an empty namespace package from /tmp: without
    # Ray installed, generate --backend ray failed on "module 'ray' has no attribute 'is_initialized'".
    import types

    from terrain_gym.dataset.ray_backend import import_ray

    (tmp_path / "ray").mkdir()
    folder = types.ModuleType("ray")
    folder.__path__ = [str(tmp_path / "ray")]
    monkeypatch.setitem(sys.modules, "ray", folder)
    with pytest.raises(RuntimeError, match=r"found the folder .*ray, not the Ray package.*run from another folder"):
        import_ray("--backend ray")
    monkeypatch.setitem(sys.modules, "ray", None)  # not installed
    with pytest.raises(RuntimeError, match=r"--backend ray needs Ray: pip install 'terrain-gym\[ray\]'"):
        import_ray("--backend ray")


def test_ray_backend_gives_the_same_bytes(dataset, tmp_path, monkeypatch, ray_instance_to_itself):
    ray = pytest.importorskip("ray", reason="the ray extra is not installed (CI installs it)")
    if not hasattr(ray, "init"):  # a folder named ray (Ray's /tmp/ray, from /tmp) imported as a namespace
        pytest.skip("the ray extra is not installed ('ray' is a folder on sys.path)")
    # Ray puts the driver's working directory on its workers' sys.path; from a source checkout
    # with a non-editable install that would shadow the installed package (README, Ray).
    monkeypatch.chdir(tmp_path)
    root = tmp_path / "ray"
    generate(root, PARAMS, workers=2, backend="ray")
    assert _files(root) == _files(dataset)
    # A task's own error comes back as it was raised (a full disk's errno too), not as Ray's wrapper of it.
    import errno
    import shutil

    from terrain_gym.dataset.ray_backend import run_on_ray

    with pytest.raises(OSError) as raised:
        list(run_on_ray(shutil.rmtree, [(str(tmp_path / "missing"),)], 1))
    assert type(raised.value) is FileNotFoundError and raised.value.errno == errno.ENOENT
    # Each task starts as a local worker process does: the bank's warnings, printed once by the
    # parent, are not printed again by every Ray worker (0.28.0).
    from terrain_gym.dataset.generator import _quiet_bank_warnings

    probe = "[f[0] for f in __import__('warnings').filters if f[1] is not None and f[1].pattern == 'sample bank ']"
    assert list(run_on_ray(eval, [(probe,)], 1, initializer=_quiet_bank_warnings)) == [["ignore"]]


def _hum_fraction(wav: Path) -> float:
    """Share of a recording's power within 10 Hz of 300 Hz (the street_hum_demand fixture)."""
    import soundfile as sf

    x, fs = sf.read(str(wav))
    power = np.abs(np.fft.rfft(x)) ** 2
    f = np.fft.rfftfreq(len(x), 1 / fs)
    return float(power[np.abs(f - 300.0) < 10.0].sum() / power.sum())


def test_demand_noise_in_generated_and_re_rendered_datasets(dataset, tmp_path, street_hum_demand):
    params = replace(PARAMS, noise="street", snr_db=0.0, demand=str(street_hum_demand))
    manifest = generate(tmp_path / "demand", params)
    checksum = {"STRAFFIC": sha256_of(street_hum_demand / "STRAFFIC" / "ch01.wav")}
    assert manifest["parameters"]["demand_sha256"] == checksum
    synthetic = render_traces(dataset, tmp_path / "synthetic", noise="street", snr_db=0.0)
    assert "demand_sha256" not in synthetic["parameters"]
    episode = manifest["episodes"][0]
    shard = read_shard(tmp_path / "demand" / episode["shard"])
    assert np.all(shard["noise"] == 5) and np.all(shard["snr_db"] == 0.0)
    # At 0 dB the hum matches the wheels at the capsule; the shotgun rejects 10 dB of ambient
    # noise, so about a tenth of the recording is hum. The synthetic street holds no such line.
    assert _hum_fraction(tmp_path / "demand" / episode["recording"]) > 0.06
    assert _hum_fraction(tmp_path / "synthetic" / episode["recording"]) < 0.01
    # Re-rendering the clean dataset's traces with the folder gives the same bytes as generating.
    assert main(["render-traces", "--data", str(dataset), "--out", str(tmp_path / "again"), "--noise", "street",
                 "--snr", "0", "--demand", str(street_hum_demand), "--copy-traces", "--quiet"]) == 0
    assert read_manifest(tmp_path / "again")["parameters"]["demand_sha256"] == checksum
    trace = episode["trace"]
    assert (tmp_path / "again" / trace).stat().st_ino != (dataset / trace).stat().st_ino  # --copy-traces
    for e in manifest["episodes"]:
        assert (tmp_path / "again" / e["shard"]).read_bytes() == (tmp_path / "demand" / e["shard"]).read_bytes()
    # --noise none drops the source's folder and gives back the clean audio.
    clean = render_traces(tmp_path / "demand", tmp_path / "clean", noise="none")
    assert clean["parameters"]["demand"] is None
    assert (tmp_path / "clean" / episode["shard"]).read_bytes() == (dataset / episode["shard"]).read_bytes()


def test_demand_mistakes_fail_clearly(tmp_path, street_hum_demand):
    with pytest.raises(ValueError, match="--demand needs --noise aware or a category"):
        GenerateParams(hours=1, demand=str(street_hum_demand))
    with pytest.raises(ValueError, match="no DEMAND recordings in"):
        generate(tmp_path / "out", replace(PARAMS, noise="aware", demand=str(tmp_path)))
    # Other recordings in the folder than the interrupted run used: refused on resume.
    folder = tmp_path / "demand"
    shutil.copytree(street_hum_demand, folder)
    params = replace(PARAMS, hours=0.004, noise="street", snr_db=0.0, demand=str(folder))
    generate(tmp_path / "ds", params)
    import soundfile as sf

    recording = folder / "STRAFFIC" / "ch01.wav"
    audio, rate = sf.read(recording)
    sf.write(recording, audio[:-1000] * 0.5, rate)  # another recording, whole (a cut one is refused as truncated)
    with pytest.raises(ValueError, match=r"\(demand_sha256: changed STRAFFIC since the dataset began\)"):
        generate(tmp_path / "ds", params)


def test_realised_drive_figures_add_up_to_the_manifest(dataset, capsys):
    from terrain_gym.benchmarks.dataset_realised import main, measure

    m = measure(dataset)
    manifest = read_manifest(dataset)
    clip_s = manifest["clip_samples"] / 44_100
    counts = {c: sum(e["class_clips"].get(c, 0) for e in manifest["episodes"]) for c in m["pure_s_per_class"]}
    for c, seconds in m["pure_s_per_class"].items():
        assert seconds == pytest.approx(counts[c] * clip_s, abs=0.06), c  # rounded to 0.1 s
    assert m["segments"] == 9 * len(manifest["episodes"]) and 0 <= m["segments_off_plan"] <= m["segments"]
    assert 0.0 <= m["full_scale_fraction"] < 1e-3
    assert main([str(dataset)]) == 0 and "class segments" in capsys.readouterr().out


def _mark_then_sleep(folder: str, index: int, seconds: float) -> None:
    """A job for the worker-pool test: leaves a mark that it started, then sleeps (a negative
    time fails at once, as time.sleep does)."""
    Path(folder, str(index)).touch()
    time.sleep(seconds)


def test_a_failed_episode_stops_the_worker_pool_without_running_the_queued_ones(tmp_path):
    # One job fails at once (time.sleep(-1): ValueError); leaving the pool used to wait for all
    # the others (hours of episodes before a full disk was told). Queued jobs are now cancelled:
    # counted by the marks the jobs leave, not timed, so that a slow machine passes too.
    from terrain_gym.dataset.generator import _execute

    jobs = [(str(tmp_path), 0, -1.0)] + [(str(tmp_path), i, 1.0) for i in range(1, 61)]
    with pytest.raises(ValueError, match="non-negative"):
        list(_execute(_mark_then_sleep, jobs, workers=2, backend="local"))
    started = len(list(tmp_path.iterdir()))
    assert 1 <= started <= 10, f"{started} of 61 jobs ran after the first failed"  # the pool's queue holds a few


@pytest.mark.parametrize("edit", ["name", "heights", "files"])
def test_a_manifest_naming_files_outside_its_folder_is_refused_before_anything_is_written(dataset, tmp_path, edit):
    # render-traces writes by the episodes' names and links the files their paths name: a crafted
    # dataset had it overwrite a user's escape.json beside the output and link a private file in.
    evil = tmp_path / "evil"
    shutil.copytree(dataset, evil)
    manifest = json.loads((evil / "manifest.json").read_text())
    episode = manifest["episodes"][0]
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "escape.json").write_text("mine")
    if edit == "name":
        episode["name"] = "../../victim/escape"
    elif edit == "heights":
        episode["heights"] = str(victim / "private.heights.npz")
    else:
        manifest["files"]["../victim/escape.json"] = {"sha256": "0" * 64, "bytes": 4}
    (evil / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match=r"manifest.json: its (episodes\[0\] '(name|heights)'|files entry '\.\./victim"
                                           r"/escape.json') names .*, outside the dataset folder .*do not use it"):
        render_traces(evil, tmp_path / "out" / "rendered", mic="phone")
    assert not (tmp_path / "out").exists() and sorted(p.name for p in victim.iterdir()) == ["escape.json"]
    assert (victim / "escape.json").read_text() == "mine"


def test_the_windows_rerun_command_quotes_cmd_exe_operators():
    # cmd.exe splits a line at an unquoted &, | or >: "D:\R&D\data" (a legal folder name) ran
    # "terrain-gym generate --out D:\R" and then a command "D\data".
    from terrain_gym.dataset.shards import cmd_exe_words

    assert cmd_exe_words(["generate", "--out", r"D:\R&D\data", "--mic", "phone"]) == \
        r'generate --out "D:\R&D\data" --mic phone'
    assert cmd_exe_words([r"D:\R&D\\", "a b", "x|y", "(1)", ""]) == r'"D:\R&D\\\\" "a b" "x|y" "(1)" ""'


def test_spawned_workers_do_not_repeat_the_banks_warnings(tmp_path, capfd):
    bank = tmp_path / "bank"
    (bank / "cobble").mkdir(parents=True)
    x = (0.1 * np.random.default_rng(0).standard_normal(22050)).astype(np.float32)
    sf.write(bank / "cobble" / "a.wav", x, 16000)  # below 44.1 kHz: a warning
    banks = list(_execute(_load_bank, [(str(bank),), (str(bank),)], 2, "local"))
    assert [b.terrains for b in banks] == [("cobble",), ("cobble",)]
    assert "sample bank" not in capfd.readouterr().err


def test_render_traces_notes_a_bank_changed_since_the_source(tmp_path):
    with as_file(assets_path(*DEFAULT_BANK_PARTS)) as shipped:
        shutil.copytree(shipped, tmp_path / "bank")
    params = GenerateParams(hours=0.004, seed=7, seconds_per_class=1.5, bank=str(tmp_path / "bank"))
    generate(tmp_path / "ds", params)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # unchanged: no word
        render_traces(tmp_path / "ds", tmp_path / "same")
    wav = tmp_path / "bank" / "cobble" / "location0.wav"
    audio, rate = sf.read(wav, dtype="float32")
    sf.write(wav, 0.5 * audio, rate, subtype="PCM_16")
    with pytest.warns(UserWarning, match=r"the sample bank .*bank changed since .*ds was rendered with it "
                                         r"\(changed cobble/location0.wav\)"):
        render_traces(tmp_path / "ds", tmp_path / "new")
