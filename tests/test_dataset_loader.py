"""Streaming loader over dataset shards: coverage, shapes, seeding, streaming, errors, weights."""

from __future__ import annotations

import ast
import json
import os
import re
import socket
import weakref
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from terrain_gym.dataset import loader as loader_mod
from terrain_gym.dataset.loader import ClipShardDataset, class_weights, make_loader
from terrain_gym.dataset.shards import FORMAT, SHARD_FIELDS, DatasetError, sha256_of, write_npz
from terrain_gym.fileio import LOCK_NAME
from terrain_gym.terrains import TERRAIN_NAMES

CLIP_SAMPLES = 8820  # 200 ms at 44.1 kHz
SPLIT_INDEX = {"train": 0, "val": 1, "test": 2}


def clip_id(episode: int, clip: int) -> int:
    return episode * 1000 + clip


def make_dataset(root: Path, episodes: list[dict[str, Any]], seed: int = 0) -> Path:
    """Write shards and a manifest; each episode dict has split, terrain (list), pure (list)
    and optionally speed (list, m/s; else drawn in [0.1, 1)).

    Each clip's ``location`` is a unique id (``clip_id``) so tests can track clips.
    """
    rng = np.random.default_rng(seed)
    manifest_eps, files = [], {}
    for ep, spec in enumerate(episodes):
        terrain = np.asarray(spec["terrain"], dtype=np.int16)
        n = len(terrain)
        pure = np.asarray(spec.get("pure", [True] * n), dtype=bool)
        audio = rng.integers(-32768, 32768, size=(n, CLIP_SAMPLES), dtype=np.int16)
        if n:
            audio[0, :2] = (-32768, 32767)
        speed = rng.uniform(0.1, 1.0, n)  # drawn either way: the other fields stay as they were
        if "speed" in spec:
            speed = np.asarray(spec["speed"], dtype=np.float64)
        arrays = {
            "audio": audio,
            "terrain": terrain,
            "pure": pure,
            "speed_mps": speed,
            "force_n": rng.uniform(40, 50, n),
            "noise": np.full(n, -1),
            "snr_db": np.full(n, np.inf),
            "location": [clip_id(ep, i) for i in range(n)],
            "episode": np.full(n, ep),
            "split": np.full(n, SPLIT_INDEX[spec["split"]]),
            "start_s": np.arange(n) * 0.2,
        }
        rel = f"shards/episode_{ep:05d}.npz"
        write_npz(root / rel, arrays, SHARD_FIELDS)
        files[rel] = {"sha256": sha256_of(root / rel), "bytes": (root / rel).stat().st_size}
        manifest_eps.append({"id": ep, "shard": rel, "split": spec["split"], "n_clips": n})
    manifest = {
        "format": FORMAT,
        "parameters": {"clip_ms": 200, "sample_rate": 44100},
        "classes": list(TERRAIN_NAMES),
        "episodes": manifest_eps,
        "files": files,
    }
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


# train: 6 episodes, 5 clips each, with impure clips in some; val: 1 episode; test: none.
TRAIN_PURE = [
    [True] * 5,
    [True, False, True, True, False],
    [True] * 5,
    [False, True, True, True, True],
    [True] * 5,
    [True, True, False, True, True],
]


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ds")
    episodes = [{"split": "train", "terrain": [(ep + i) % 9 for i in range(5)], "pure": pure}
                for ep, pure in enumerate(TRAIN_PURE)]
    episodes.insert(2, {"split": "val", "terrain": [0, 1, 2]})
    return make_dataset(root, episodes)


def expected_ids(root: Path, split: str, pure_only: bool) -> list[int]:
    manifest = json.loads((root / "manifest.json").read_text())
    ids = []
    for ep_index, ep in enumerate(manifest["episodes"]):
        if ep["split"] != split:
            continue
        with np.load(root / ep["shard"]) as data:
            for loc, pure in zip(data["location"], data["pure"]):
                if pure or not pure_only:
                    ids.append(int(loc))
    return ids


def ids_of(dataset: Any) -> list[int]:
    return [int(s["location"]) for s in dataset]


def loader_ids(loader: Any) -> list[int]:
    """The clip ids of one pass over a loader, in batch order."""
    return torch.cat([b["location"] for b in loader]).tolist()


# -- coverage -------------------------------------------------------------------------------


@pytest.mark.parametrize("shuffle", [False, True])
def test_every_pure_clip_exactly_once(dataset_root: Path, shuffle: bool) -> None:
    ds = ClipShardDataset(dataset_root, "train", shuffle=shuffle, shuffle_buffer_shards=2)
    want = expected_ids(dataset_root, "train", pure_only=True)
    got = ids_of(ds)
    assert sorted(got) == sorted(want) and len(got) == len(set(got)) == 26
    assert ds.count() == len(want)
    if not shuffle:
        assert got == want  # episode order, then clip order
    ds.set_epoch(3)
    assert sorted(ids_of(ds)) == sorted(want)


def test_windows_end_at_every_pure_clip_once_and_hold_their_episodes_clips(dataset_root: Path) -> None:
    clips = {(int(s["episode"]), float(s["start_s"])): s["audio"] for s in ClipShardDataset(dataset_root, "train",
                                                                                            pure_only=False, shuffle=False)}
    ds = ClipShardDataset(dataset_root, "train", shuffle=True, window=3, shuffle_buffer_shards=2)
    got = ids_of(ds)
    assert sorted(got) == sorted(expected_ids(dataset_root, "train", pure_only=True))  # one window per pure clip
    for sample in ds:
        episode, end = int(sample["episode"]), float(sample["start_s"])
        starts = sorted(t for e, t in clips if e == episode and t <= end)[-3:]
        starts = [starts[0]] * (3 - len(starts)) + starts  # an episode's first clips repeat its first
        assert sample["audio"].shape == (3, sample["audio"].shape[1])
        assert all(torch.equal(sample["audio"][k], clips[(episode, t)]) for k, t in enumerate(starts))


def test_pure_only_false_keeps_impure_clips(dataset_root: Path) -> None:
    ds = ClipShardDataset(dataset_root, "train", pure_only=False, shuffle=True)
    got = ids_of(ds)
    assert sorted(got) == sorted(expected_ids(dataset_root, "train", pure_only=False))
    assert len(got) == ds.count() == 30
    assert sum(1 for s in ClipShardDataset(dataset_root, "train", pure_only=False, shuffle=False)
               if not bool(s["pure"])) == 4


def test_two_workers_see_disjoint_shards_once(dataset_root: Path) -> None:
    loader = make_loader(dataset_root, "train", batch_size=4, num_workers=2, seed=5)
    got = torch.cat([b["location"] for b in loader]).tolist()
    assert sorted(got) == sorted(expected_ids(dataset_root, "train", pure_only=True))
    assert len(got) == len(set(got))


def test_worker_shard_partition_is_disjoint_and_complete(dataset_root: Path) -> None:
    ds = ClipShardDataset(dataset_root, "train")
    parts = [ds.worker_shards(w, 4) for w in range(4)]
    flat = [p for part in parts for p in part]
    assert sorted(flat) == sorted(ds.shards) and len(flat) == len(set(flat))


# -- batches --------------------------------------------------------------------------------


def test_batches_shapes_dtypes_and_exact_audio(dataset_root: Path) -> None:
    loader = make_loader(dataset_root, "train", batch_size=8, shuffle=True, pure_only=False)
    batches = list(loader)
    assert [len(b["terrain"]) for b in batches] == [8, 8, 8, 6]  # drop_last=False
    b = batches[0]
    assert b["audio"].shape == (8, CLIP_SAMPLES) and b["audio"].dtype == torch.float32
    assert b["terrain"].shape == (8,) and b["terrain"].dtype == torch.int64
    for name, dtype in [("speed_mps", torch.float32), ("force_n", torch.float32),
                        ("noise", torch.int64), ("snr_db", torch.float32),
                        ("location", torch.int64), ("episode", torch.int64)]:
        assert b[name].shape == (8,) and b[name].dtype == dtype, name
    # Audio equals the stored int16 / 32768 exactly, row by row (looked up by clip id).
    stored: dict[int, tuple[np.ndarray, int]] = {}
    for rel in sorted((dataset_root / "shards").glob("*.npz")):
        with np.load(rel) as data:
            for i, loc in enumerate(data["location"]):
                stored[int(loc)] = (data["audio"][i], int(data["terrain"][i]))
    lo, hi = 1.0, -1.0
    for batch in batches:
        for audio, loc, terrain in zip(batch["audio"], batch["location"], batch["terrain"]):
            raw, label = stored[int(loc)]
            np.testing.assert_array_equal(audio.numpy(), raw.astype(np.float64) / 32768.0)
            assert int(terrain) == label
            lo, hi = min(lo, float(audio.min())), max(hi, float(audio.max()))
    assert lo == -1.0 and hi == 32767 / 32768  # the full int16 range maps into [-1, 1)


def test_transform_is_applied(dataset_root: Path) -> None:
    ds = ClipShardDataset(dataset_root, "val", transform=lambda s: {"rms": s["audio"].pow(2).mean()})
    out = list(ds)
    assert len(out) == 3 and set(out[0]) == {"rms"}


def test_make_loader_passes_dataloader_arguments(dataset_root: Path) -> None:
    loader = make_loader(dataset_root, "train", batch_size=8, pure_only=False, drop_last=True,
                         pin_memory=False, timeout=0, persistent_workers=False)
    assert [len(b["terrain"]) for b in loader] == [8, 8, 8]  # 30 clips, the last 6 dropped
    assert loader.drop_last and not loader.dataset.pure_only
    # shuffle is the dataset's: False gives the manifest order (DataLoader's would refuse True)
    loader = make_loader(dataset_root, "train", batch_size=8, shuffle=False,
                         collate_fn=lambda samples: [int(s["location"]) for s in samples])
    assert [i for batch in loader for i in batch] == expected_ids(dataset_root, "train", True)
    assert make_loader(dataset_root, "train", shuffle=True).dataset.shuffle
    loader = make_loader(dataset_root, "train", batch_size=4, num_workers=2, prefetch_factor=3,
                         seed=1)
    assert loader.prefetch_factor == 3
    assert sorted(loader_ids(loader)) == sorted(expected_ids(dataset_root, "train", True))


def test_make_loader_refuses_clashing_or_unknown_arguments(dataset_root: Path) -> None:
    for name, value in (("sampler", [0, 1]), ("batch_sampler", [[0, 1]])):
        with pytest.raises(ValueError, match=rf"{name}= does not apply.*shuffle=, seed="):
            make_loader(dataset_root, "train", **{name: value})
    with pytest.raises(TypeError, match=r"unexpected keyword argument 'pin_memroy'; did you mean "
                                        r"'pin_memory'\?.*min_speed_mps.*drop_last"):
        make_loader(dataset_root, "train", pin_memroy=True)
    with pytest.raises(TypeError, match=r"unexpected keyword argument 'dataset'"):
        make_loader(dataset_root, "train", dataset=None)
    with pytest.raises(TypeError, match="ClipLoader takes a ClipShardDataset"):
        loader_mod.ClipLoader([1, 2, 3])  # type: ignore[arg-type]


def test_len_of_loader_points_to_count(dataset_root: Path) -> None:
    loader = make_loader(dataset_root, "train", batch_size=4)
    with pytest.raises(TypeError, match=r"len\(\) of a ClipLoader is not defined.*"
                                        r"loader\.dataset\.count\(\)"):
        len(loader)
    assert loader.dataset.count() == len(loader_ids(loader)) == 26


# -- seeding --------------------------------------------------------------------------------


def test_shuffle_is_seeded_per_epoch(dataset_root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    a = ClipShardDataset(dataset_root, "train", seed=7)
    b = ClipShardDataset(dataset_root, "train", seed=7)
    first = ids_of(a)
    np.random.seed(123)  # global RNG must not matter
    torch.manual_seed(123)
    assert ids_of(b) == first
    assert ids_of(a) == first  # same epoch again -> same order
    a.set_epoch(1)
    second = ids_of(a)
    assert second != first and sorted(second) == sorted(first)
    b.set_epoch(1)
    assert ids_of(b) == second
    assert ids_of(ClipShardDataset(dataset_root, "train", seed=8)) != first
    assert first != expected_ids(dataset_root, "train", pure_only=True)  # actually shuffled


@pytest.mark.parametrize("num_workers", [0, 2])
def test_loader_advances_epoch_each_iteration(dataset_root: Path, num_workers: int) -> None:
    """``for epoch in range(n): for batch in loader:`` without set_epoch: a new order each time."""
    loader = make_loader(dataset_root, "train", batch_size=4, num_workers=num_workers, seed=3)
    first, second = loader_ids(loader), loader_ids(loader)
    assert loader.dataset.epoch == 1
    assert first != second and sorted(first) == sorted(second)
    assert sorted(first) == sorted(expected_ids(dataset_root, "train", pure_only=True))
    # A fresh loader told epoch 1 (workers copy the dataset at each start) gives that second pass.
    fresh = make_loader(dataset_root, "train", batch_size=4, num_workers=num_workers, seed=3)
    fresh.dataset.set_epoch(1)
    assert loader_ids(fresh) == second
    if num_workers == 0:  # one stream: the batches are the bare dataset's epochs, in order
        bare = ClipShardDataset(dataset_root, "train", seed=3)
        assert first == ids_of(bare)
        bare.set_epoch(1)
        assert second == ids_of(bare)


def test_persistent_workers_follow_the_epoch(dataset_root: Path) -> None:
    # Persistent workers keep their copy of the dataset between epochs; the epoch lives in shared
    # memory, so they still see it (a plain DataLoader repeated epoch 0's order before 0.23.0).
    plain = make_loader(dataset_root, "train", batch_size=4, num_workers=2, seed=3)
    persistent = make_loader(dataset_root, "train", batch_size=4, num_workers=2, seed=3,
                             persistent_workers=True)
    orders = [loader_ids(plain) for _ in range(3)]
    assert len({tuple(o) for o in orders}) == 3
    assert [loader_ids(persistent) for _ in range(3)] == orders
    bare = ClipShardDataset(dataset_root, "train", seed=3)
    torch_loader = torch.utils.data.DataLoader(bare, batch_size=4, num_workers=2, persistent_workers=True)
    for epoch in (2, 0, 1):
        bare.set_epoch(epoch)
        assert loader_ids(torch_loader) == orders[epoch]
    # A deepcopy gets an epoch of its own, shared too: it was a plain tensor, and its persistent
    # workers were refused as if the system had no shared memory.
    import copy

    twin = copy.deepcopy(bare)
    assert twin._shared_epoch.is_shared() and twin.epoch == bare.epoch
    twin.set_epoch(0)
    assert bare.epoch == 1 and loader_ids(loader_mod.ClipLoader(twin, batch_size=4, num_workers=2,
                                                                persistent_workers=True)) == orders[0]


def test_without_shared_memory_persistent_workers_are_refused(dataset_root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(self):
        raise RuntimeError("unable to open shared memory object")

    monkeypatch.setattr(torch.Tensor, "share_memory_", refuse)
    assert loader_ids(make_loader(dataset_root, "train", batch_size=4, seed=3))  # the rest works
    with pytest.raises(ValueError, match=r"persistent_workers=True needs the dataset.s epoch in shared memory.*leave it out"):
        make_loader(dataset_root, "train", num_workers=2, persistent_workers=True)


def test_loader_uses_the_epoch_the_user_set(dataset_root: Path) -> None:
    bare = ClipShardDataset(dataset_root, "train", seed=3)
    order = {}
    for epoch in (0, 3, 4, 5):
        bare.set_epoch(epoch)
        order[epoch] = ids_of(bare)
    assert len({tuple(o) for o in order.values()}) == 4
    loader = make_loader(dataset_root, "train", batch_size=5, seed=3)
    loader.dataset.set_epoch(3)  # before the first iteration: it starts there
    assert loader_ids(loader) == order[3]
    assert loader_ids(loader) == order[4]  # then advances
    loader.dataset.set_epoch(3)  # set since the previous iteration: used as given
    assert loader_ids(loader) == order[3]
    assert loader_ids(loader) == order[4]
    assert loader_ids(loader) == order[5]
    for _ in range(2):  # set_epoch before every epoch, as before: the same epoch repeats
        loader.dataset.set_epoch(0)
        assert loader_ids(loader) == order[0]
    # Iterating the bare dataset never advances its epoch.
    assert ids_of(loader.dataset) == ids_of(loader.dataset) == order[0]


def test_set_epoch_takes_whole_numbers_only(dataset_root: Path) -> None:
    ds = ClipShardDataset(dataset_root, "train")
    for bad in (1.7, 2.0, True, -1, "2", None):
        with pytest.raises(ValueError, match=r"epoch must be a whole number >= 0, got"):
            ds.set_epoch(bad)  # type: ignore[arg-type]
    assert ds.epoch == 0  # a refused epoch changes nothing
    ds.set_epoch(np.int64(2))
    assert ds.epoch == 2 and type(ds.epoch) is int
    ds.set_epoch(0)
    assert ds.epoch == 0


def test_shuffle_mixes_clips_across_buffered_shards(dataset_root: Path) -> None:
    def switches(buffer: int) -> tuple[int, int]:
        """Episode changes along the stream, and the number of shards streamed."""
        ds = ClipShardDataset(dataset_root, "train", shuffle_buffer_shards=buffer, pure_only=False)
        episodes = [int(s["episode"]) for s in ds]
        return sum(a != b for a, b in zip(episodes, episodes[1:])), len(set(episodes))

    # One shard at a time: shuffled within each shard only, so the episode changes once per
    # shard boundary. Three buffered shards interleave their clips: it changes more often.
    changes, shards = switches(1)
    assert shards >= 3 and changes == shards - 1
    changes, _ = switches(3)
    assert changes > shards - 1


# -- streaming ------------------------------------------------------------------------------


@pytest.mark.parametrize("shuffle,buffer", [(True, 2), (True, 3), (False, 4)])
def test_at_most_buffer_shards_held(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                    shuffle: bool, buffer: int) -> None:
    """Count live shards by weak references to their audio arrays, and by clips consumed."""
    root = make_dataset(tmp_path, [{"split": "train", "terrain": [ep % 9] * 3} for ep in range(8)])
    live: set[int] = set()
    peak = [0]
    loads: list[int] = []
    consumed: dict[int, int] = {}
    real = loader_mod.read_shard

    def counting_read_shard(path: Any, expected: Any = None) -> dict[str, np.ndarray]:
        arrays = real(path, expected)
        key = len(loads)
        # finished shards = episodes all of whose 3 clips the consumer has already taken
        finished = sum(1 for n in consumed.values() if n == 3)
        assert len(loads) - finished <= buffer - 1, "a shard was read before one was released"
        loads.append(key)
        live.add(key)
        weakref.finalize(arrays["audio"], live.discard, key)
        peak[0] = max(peak[0], len(live))
        return arrays

    monkeypatch.setattr(loader_mod, "read_shard", counting_read_shard)
    ds = ClipShardDataset(root, "train", shuffle=shuffle, shuffle_buffer_shards=buffer)
    for sample in ds:
        ep = int(sample["episode"])
        consumed[ep] = consumed.get(ep, 0) + 1
    assert len(loads) == 8 and sum(consumed.values()) == 24
    assert peak[0] <= (buffer if shuffle else 1)
    if shuffle:
        assert peak[0] == buffer  # the buffer is actually used


# -- errors ---------------------------------------------------------------------------------


def test_corrupted_shard_raises_naming_it(tmp_path: Path) -> None:
    root = make_dataset(tmp_path, [{"split": "train", "terrain": [1, 2, 3]} for _ in range(3)])
    bad = root / "shards" / "episode_00001.npz"
    raw = bytearray(bad.read_bytes())
    raw[len(raw) // 2] ^= 0xFF  # inside the audio array: the npz still parses
    bad.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match=r"episode_00001\.npz.*checksum"):
        list(ClipShardDataset(root, "train", shuffle=False))
    # Without verification the zip CRC still catches it, also as a DatasetError naming it.
    with pytest.raises(DatasetError, match=r"episode_00001\.npz.*not a readable shard"):
        list(ClipShardDataset(root, "train", shuffle=False, verify_checksums=False))


def test_unknown_split(dataset_root: Path) -> None:
    with pytest.raises(ValueError, match=r"unknown split 'tran'.*train, val, test"):
        ClipShardDataset(dataset_root, "tran")
    for kwargs, message in ((dict(pure_only="no"), "pure_only must be True or False"),  # bool("no") is True
                            (dict(shuffle="False"), "shuffle must be True or False"),
                            (dict(shuffle_buffer_shards=1.7), "shuffle_buffer_shards must be a whole number >= 1"),
                            (dict(seed=1.5), "seed must be a whole number >= 0")):
        with pytest.raises(ValueError, match=message):
            ClipShardDataset(dataset_root, **kwargs)
    with pytest.raises(DatasetError, match="give the dataset's folder, .* not its manifest"):
        ClipShardDataset(dataset_root / "manifest.json")


def test_empty_split(dataset_root: Path) -> None:
    with pytest.raises(DatasetError, match=r"split 'test' has no episodes.*train: 6, val: 1"):
        ClipShardDataset(dataset_root, "test")
    with pytest.raises(DatasetError, match="no episodes"):
        class_weights(dataset_root, "test")


def test_not_a_dataset(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"manifest\.json does not exist.*terrain-gym generate"):
        ClipShardDataset(tmp_path)
    with pytest.raises(DatasetError, match=r"no such folder.*terrain-gym generate"):
        make_loader(tmp_path / "nowhere")
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(DatasetError, match="format"):
        ClipShardDataset(tmp_path)


def test_a_manifest_lacking_an_entry_is_named(dataset_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import shutil

    from terrain_gym.cli import main

    for name, edit, said in (("files", lambda m: m.pop("files"), "lacks 'files' (a JSON object)"),
                             ("clip_ms", lambda m: m["parameters"].pop("clip_ms"), "lacks parameters 'clip_ms'"),
                             ("clip_ms_text", lambda m: m["parameters"].update(clip_ms="200"),
                              "has a malformed parameters 'clip_ms' (a whole number)"),
                             ("episode", lambda m: m["episodes"][0].pop("shard"), "lacks episodes[0] 'id', 'split' and 'shard'")):
        copy = tmp_path / name
        shutil.copytree(dataset_root, copy)
        manifest = json.loads((copy / "manifest.json").read_text())
        edit(manifest)
        (copy / "manifest.json").write_text(json.dumps(manifest))
        with pytest.raises(DatasetError, match=re.escape(said) + r".*damaged or was edited; rerun"):
            ClipShardDataset(copy)
        # The commands say so too (a KeyError was printed as the bare key, "error: 'files'").
        assert main(["baselines", "--data", str(copy)]) == 2
        assert said in capsys.readouterr().err


def test_a_whole_float_clip_length_and_an_episode_in_two_splits(dataset_root: Path, tmp_path: Path) -> None:
    import shutil

    from terrain_gym.dataset.generator import GenerateParams

    assert GenerateParams(hours=0.1, clip_ms=200.0).clip_ms == 200 and isinstance(GenerateParams(hours=0.1, clip_ms=200.0).clip_ms, int)
    with pytest.raises(ValueError, match="--clip-ms must be a whole number of ms"):
        GenerateParams(hours=0.1, clip_ms=200.5)
    copy = tmp_path / "copy"
    shutil.copytree(dataset_root, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["parameters"]["clip_ms"] = 200.0  # read back as a number (it had been refused as missing)
    manifest["splits"] = {"train": [0, 1], "val": [1], "test": []}
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match=r"lists episode 1 under 'train' and 'val'"):
        ClipShardDataset(copy)
    manifest.pop("splits")
    (copy / "manifest.json").write_text(json.dumps(manifest))
    assert ClipShardDataset(copy).count() > 0


def test_the_classifier_commands_take_a_hand_made_manifest(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # A manifest with only what read_manifest requires (no splits table, no clip_samples): what a
    # user converting their own recordings writes. evaluate-classifier read the splits table.
    from terrain_gym.cli import main

    root = make_dataset(tmp_path / "own", [{"split": "test", "terrain": [4] * 6, "speed": [0.5] * 6}])
    assert main(["evaluate-classifier", "--data", str(root)]) == 0
    assert "on 6 windows (test;" in capsys.readouterr().out


def test_file_as_root_named(dataset_root: Path, tmp_path: Path) -> None:
    shard = dataset_root / "shards" / "episode_00000.npz"
    with pytest.raises(DatasetError, match=rf"episode_00000\.npz: is a file, not a dataset folder; "
                                           rf"give the dataset's folder, '{re.escape(str(dataset_root))}', the one "
                                           r"holding manifest\.json"):
        make_loader(shard)
    other = tmp_path / "notes.txt"
    other.write_text("x")
    with pytest.raises(DatasetError, match=r"notes\.txt: is a file, not a dataset folder; give "
                                           r"the dataset's folder, the one holding manifest\.json"):
        ClipShardDataset(other)


def test_missing_shard_named(tmp_path: Path) -> None:
    root = make_dataset(tmp_path, [{"split": "train", "terrain": [1]} for _ in range(2)])
    (root / "shards" / "episode_00000.npz").unlink()
    with pytest.raises(DatasetError, match=r"episode_00000\.npz: listed in the manifest but missing; rerun the "
                                           r"command that made the dataset to restore it"):
        ClipShardDataset(root)
    # Read directly (train-classifier, evaluate-classifier, baselines): a bare "[Errno 2]" before.
    from terrain_gym.dataset.shards import read_shard

    with pytest.raises(DatasetError, match=r"episode_00000\.npz: listed in the manifest but missing"):
        read_shard(root / "shards" / "episode_00000.npz", "0" * 64)


def test_wrong_clip_length_named(tmp_path: Path) -> None:
    root = make_dataset(tmp_path, [{"split": "train", "terrain": [1, 2]}])
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["parameters"]["clip_ms"] = 300
    (root / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match=r"episode_00000\.npz.*13230"):
        list(ClipShardDataset(root))


# -- minimum speed --------------------------------------------------------------------------


@pytest.fixture
def speed_root(tmp_path: Path) -> Path:
    """Known speeds: with min_speed_mps=0.1, the pure clips kept are (0, 2), (0, 3), (1, 0)
    and (1, 3) (0.1 itself is kept, as in train-classifier), terrains 1, 1, 1, 4; the impure
    fast clip (1, 1) of terrain 2 comes back with pure_only=False."""
    return make_dataset(tmp_path, [
        {"split": "train", "terrain": [0, 0, 1, 1, 2], "speed": [0.0, 0.05, 0.1, 0.5, 0.09]},
        {"split": "train", "terrain": [1, 2, 3, 4], "pure": [True, False, True, True],
         "speed": [0.2, 0.5, 0.0, 0.1]},
        {"split": "val", "terrain": [5, 6], "speed": [0.0, 0.3]},
    ])


def test_a_stopped_clip_counts_as_rolling_in_a_window_at_min_speed_0(tmp_path: Path) -> None:
    # A stopped robot's mean speed can be a hair below zero: at 0 every clip is kept, in windows too.
    root = make_dataset(tmp_path, [{"split": "train", "terrain": [1, 1], "speed": [-1e-9, 0.5]}])
    within = {m: [bool(s["within_terrain"]) for s in ClipShardDataset(root, "train", window=2, min_speed_mps=m)]
              for m in (0.0, 0.1)}
    assert within == {0.0: [True, True], 0.1: [False]}  # the window ending at clip 1 holds the stopped clip 0


def test_min_speed_skips_slow_clips(speed_root: Path) -> None:
    kept = [clip_id(0, 2), clip_id(0, 3), clip_id(1, 0), clip_id(1, 3)]
    for shuffle in (False, True):
        ds = ClipShardDataset(speed_root, "train", shuffle=shuffle, min_speed_mps=0.1)
        got = ids_of(ds)
        assert (got if not shuffle else sorted(got)) == kept
        assert all(float(s["speed_mps"]) >= 0.1 for s in ds)
    ds = ClipShardDataset(speed_root, "train", min_speed_mps=0.1)
    assert ds.count() == 4
    np.testing.assert_array_equal(ds.class_counts(), [0, 3, 0, 0, 1, 0, 0, 0, 0])
    ds = ClipShardDataset(speed_root, "train", min_speed_mps=0.1, pure_only=False)
    assert sorted(ids_of(ds)) == sorted(kept + [clip_id(1, 1)]) and ds.count() == 5
    np.testing.assert_array_equal(ds.class_counts(), [0, 3, 1, 0, 1, 0, 0, 0, 0])
    assert ClipShardDataset(speed_root, "train").count() == 8  # 0 (the default) keeps all
    assert ClipShardDataset(speed_root, "val", min_speed_mps=0.25).count() == 1
    loader = make_loader(speed_root, "train", batch_size=3, min_speed_mps=0.1, shuffle=False)
    assert loader_ids(loader) == kept
    w = class_weights(speed_root, "train", min_speed_mps=0.1)
    np.testing.assert_allclose(w.numpy()[[1, 4]], [4 / (2 * 3), 4 / (2 * 1)], rtol=1e-6)
    assert float(w.sum()) == pytest.approx(4 / 6 + 2)
    assert float(class_weights(speed_root, "train")[0]) > 0  # the slow class-0 clips count at 0


def test_min_speed_reads_speed_only_when_needed(speed_root: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    read: list[tuple[str, ...]] = []
    real = loader_mod.read_columns

    def recording(path: Path, names: Any) -> dict[str, np.ndarray]:
        read.append(tuple(names))
        return real(path, names)

    monkeypatch.setattr(loader_mod, "read_columns", recording)
    assert ClipShardDataset(speed_root, "train").count() == 8
    assert ClipShardDataset(speed_root, "train", min_speed_mps=0.1).count() == 4
    assert read == [("pure", "terrain", "split")] * 2 + [("pure", "terrain", "split", "speed_mps")] * 2


def test_min_speed_checked(speed_root: Path) -> None:
    for bad in (-0.1, float("nan"), float("inf"), True, "0.1", None):
        with pytest.raises(ValueError, match=r"min_speed_mps must be a finite number >= 0, got"):
            ClipShardDataset(speed_root, min_speed_mps=bad)
    with pytest.raises(ValueError, match="min_speed_mps must be"):
        make_loader(speed_root, min_speed_mps=-1)
    # A selection of no clip: said when the loader is made (every epoch yielded no batch, silently).
    with pytest.raises(DatasetError, match=r"no clip of split 'val' .* is selected \(pure_only=True, "
                                           r"min_speed_mps=5\): lower min_speed_mps"):
        make_loader(speed_root, "val", min_speed_mps=5.0)
    with pytest.raises(ValueError, match="min_speed_mps must be"):
        class_weights(speed_root, min_speed_mps=float("nan"))
    assert ClipShardDataset(speed_root, min_speed_mps=1).count() == 0  # an int is a speed too
    from terrain_gym.dataset.shards import moving_clips

    speeds = np.array([-1e-9, 0.05, 0.1, 0.2])  # a stopped robot's mean speed can be a hair below zero
    assert moving_clips(speeds, 0.0).all() and moving_clips(speeds, 0.1).tolist() == [False, False, True, True]


# -- class weights --------------------------------------------------------------------------


def test_class_weights_inverse_frequency(tmp_path: Path) -> None:
    # pure clips: class 0 x6, class 1 x3, class 3 x1; impure clips of class 5 are ignored.
    root = make_dataset(tmp_path, [
        {"split": "train", "terrain": [0, 0, 0, 0, 1, 5], "pure": [True] * 5 + [False]},
        {"split": "train", "terrain": [0, 0, 1, 1, 3, 5], "pure": [True] * 5 + [False]},
        {"split": "val", "terrain": [8, 8]},
    ])
    w = class_weights(root, "train")
    assert w.shape == (9,) and w.dtype == torch.float32
    expected = np.zeros(9)
    expected[[0, 1, 3]] = [10 / (3 * 6), 10 / (3 * 3), 10 / (3 * 1)]
    np.testing.assert_allclose(w.numpy(), expected, rtol=1e-6)
    # mean weight over the clips is 1
    assert float(6 * w[0] + 3 * w[1] + w[3]) == pytest.approx(10.0)
    w_all = class_weights(root, "train", pure_only=False)
    assert float(w_all[5]) == pytest.approx(12 / (4 * 2))
    np.testing.assert_array_equal(ClipShardDataset(root, "train").class_counts(),
                                  [6, 3, 0, 1, 0, 0, 0, 0, 0])


# -- layering -------------------------------------------------------------------------------


def test_loader_imports_no_upper_layers() -> None:
    tree = ast.parse(Path(loader_mod.__file__).read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [m for m in names if m.split(".")[0] in {"classifiers", "agents"}]


# Messages a dataset user meets (helper-83's review, 0.27.0): damaged shards, sub-folders, typos,
# a run writing the folder.
RERUN = r"rerun `terrain-gym generate --out "


def _dataset_with_its_command(root: Path, n_episodes: int = 3) -> Path:
    """``make_dataset`` with a run's parameters.json, so that its messages can name the rerun command."""
    make_dataset(root, [{"split": "train", "terrain": [ep % 9] * 4} for ep in range(n_episodes)])
    params = {"hours": 0.06, "clip_ms": 200, "seed": 3, "mic": "shotgun", "noise": "none", "snr_db": None,
              "snr_std_db": 10.0, "seconds_per_class": 6.0, "bank": None, "demand": None, "sources": "all",
              "sample_rate": 44100}
    (root / "parameters.json").write_text(json.dumps(params))
    return root


def truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def test_a_truncated_shard_names_the_command_that_restores_it(tmp_path: Path) -> None:
    # make_loader counts the clips (labels only, no checksum) first: it said "...; regenerate it".
    root = _dataset_with_its_command(tmp_path)
    truncate(root / "shards" / "episode_00001.npz")
    for call in (lambda: make_loader(root), lambda: class_weights(root),
                 lambda: list(ClipShardDataset(root, verify_checksums=False))):
        with pytest.raises(DatasetError, match=r"episode_00001\.npz: not a readable shard .*" + RERUN):
            call()


def test_baselines_name_a_missing_or_truncated_shard(tmp_path: Path) -> None:
    from classifiers.baselines import _split_labels

    root = _dataset_with_its_command(tmp_path)
    (root / "shards" / "episode_00000.npz").unlink()  # a bare "[Errno 2] No such file or directory"
    with pytest.raises(DatasetError, match=r"episode_00000\.npz: listed in the manifest but missing; " + RERUN):
        _split_labels(root, "train")
    truncate(root / "shards" / "episode_00002.npz")
    (root / "shards" / "episode_00000.npz").write_bytes((root / "shards" / "episode_00001.npz").read_bytes())
    with pytest.raises(DatasetError, match=r"episode_00002\.npz: not a readable shard .*" + RERUN):
        _split_labels(root, "train")  # a traceback ending in zipfile.BadZipFile


def test_a_folder_inside_a_dataset_names_the_dataset(tmp_path: Path) -> None:
    root = _dataset_with_its_command(tmp_path)
    with pytest.raises(DatasetError, match=rf"give the dataset's folder, '{root}'"):
        make_loader(root / "shards")


def test_a_typo_in_make_loader_suggests_its_own_arguments(tmp_path: Path) -> None:
    root = _dataset_with_its_command(tmp_path)
    with pytest.raises(TypeError, match=r"'batchsize'; did you mean 'batch_size'\?"):
        make_loader(root, batchsize=8)  # suggested 'batch_sampler', which make_loader refuses
    with pytest.raises(TypeError, match=r"'num_worker'; did you mean 'num_workers'\?"):
        make_loader(root, num_worker=2)  # suggested 'in_order'


def test_a_run_repairing_the_dataset_is_named_not_rerun(tmp_path: Path) -> None:
    # A rerun of generate repairing the folder holds its lock with the old manifest in place: the
    # reader was told to rerun the command, which the lock then refuses. (Not our own pid: a run
    # verifying its own output at its end must not be told to wait for itself.)
    root = _dataset_with_its_command(tmp_path)
    (root / "shards" / "episode_00001.npz").unlink()
    (root / LOCK_NAME).write_text(json.dumps({"pid": os.getppid(), "host": socket.gethostname(),  # a live process
                                              "started": "now", "command": "terrain-gym generate"}))
    with pytest.raises(DatasetError, match=r"episode_00001\.npz: listed in the manifest but missing; .*being "
                                           r"written by a run now.*wait for it to finish"):
        make_loader(root)
