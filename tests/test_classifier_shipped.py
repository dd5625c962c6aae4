"""The shipped DCNN-ST checkpoints (assets/models): found through the installed package, loaded
with all checks, and classifying freshly generated clips of every class at moderate speed."""

from __future__ import annotations

import fnmatch
import tomllib
from pathlib import Path

import numpy as np
import pytest

from classifiers.checkpoint import load_checkpoint
from classifiers.shipped import SHIPPED, shipped_checkpoint
from classifiers.streaming import StreamingClassifier
from terrain_gym.audio.clips import record_terrain
from terrain_gym.terrains import TERRAIN_NAMES

SPEED_MPS = 0.5  # moderate: the middle of the paper's 0.1-1.0 m/s
SEEDS = (1, 2, 3)  # three fresh locations per class (seeds the generated dataset's episodes do not use)
SECONDS = 1.0  # five 200 ms clips: one full LSTM window (W = 5)
ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("kind", sorted(SHIPPED))
def test_shipped_checkpoint_is_in_the_package_and_loads(kind):
    path = shipped_checkpoint(kind)
    assert path.is_file() and path.parent.name == "models" and path.name == SHIPPED[kind]
    assert path.stat().st_size < 8 * 2**20  # small enough to ship
    loaded = load_checkpoint(path)  # checks classes, sample rate and the stored configuration
    cfg = loaded.model.config
    assert (cfg.gsp, cfg.lstm, cfg.window) == (True, True, 5)  # DCNN-ST, W = 5
    assert loaded.frontend.config.clip_samples == 8820  # 200 ms at 44.1 kHz
    assert loaded.meta["data_manifest_id"]
    assert loaded.meta["extra"]["train_config"]["noise_aware"] == (kind == "noise-aware")


def test_the_wheel_ships_every_file_and_folder_under_assets():
    # package-data lists file types: a file of another type was left out of the wheel without a
    # word (an .npz beside the checkpoints), and an unlisted folder drew setuptools warnings.
    setup = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    globs, excluded = setup["package-data"]["terrain_gym.assets"], setup["exclude-package-data"]["terrain_gym.assets"]

    def matches(rel: str, patterns: list[str]) -> bool:
        return any(fnmatch.fnmatch(rel, g) or fnmatch.fnmatch(rel, g.replace("**/", "")) for g in patterns)

    assets = ROOT / "assets"
    files = [p.relative_to(assets).as_posix() for p in assets.rglob("*")
             if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".py"]
    assert any(f.endswith(".pt") for f in files) and any(f.endswith(".wav") for f in files)
    unlisted = [f for f in files if not matches(f, excluded) and not matches(f, globs)]
    assert not unlisted, f"add their types to pyproject.toml package-data (or delete them): {unlisted}"
    folders = {"terrain_gym.assets." + ".".join(Path(f).parts[:k]) for f in files if not matches(f, excluded)
               for k in range(1, len(Path(f).parts))}
    missing = sorted(folders - set(setup["packages"]))
    assert not missing, f"add to pyproject.toml packages: {missing}"


@pytest.fixture(scope="module")
def fresh_clips():
    """Per class, the microphone signal of a few freshly generated single-terrain drives."""
    return {name: [record_terrain(name, SPEED_MPS, SECONDS, seed=s).audio for s in SEEDS] for name in TERRAIN_NAMES}


@pytest.fixture(scope="module")
def streams():
    out = {}
    for kind in SHIPPED:
        loaded = load_checkpoint(shipped_checkpoint(kind))
        out[kind] = StreamingClassifier(loaded.model, loaded.frontend)
    return out


@pytest.mark.parametrize("kind,name", [(k, n) for k in sorted(SHIPPED) for n in TERRAIN_NAMES])
def test_shipped_model_classifies_a_fresh_clip_of_every_class(kind, name, fresh_clips, streams):
    stream = streams[kind]
    n = stream.clip_samples
    votes = []
    for audio in fresh_clips[name]:
        stream.reset()
        for k in range(len(audio) // n):
            belief = stream(audio[k * n : (k + 1) * n])
        votes.append(stream.classes[int(np.argmax(belief))])  # the last clip, with a full window
    # Majority over the fresh locations: one location may sit in a class's overlap with
    # another (the acoustic model's hard pairs); the class must still be recognised.
    assert votes.count(name) * 2 > len(votes), f"{kind}: {name} classified as {votes}"
