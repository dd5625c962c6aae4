"""Which test locations does a classifier get wrong, and what did the acoustic model draw there?
(one-off measurement, model card "Limitations")

Classifies every test window within one terrain (the paper's protocol), groups the errors by
location (patch) and prints, for each location with an error, what it was heard as and where
each of its drawn acoustic parameters lies in its class's range (0 = the range's low end,
1 = its high end; fixed parameters are left out).

    python docs/experiments/location_errors.py --data DIR --checkpoint M
"""

from __future__ import annotations

import argparse
import collections

import numpy as np

from classifiers.checkpoint import load_checkpoint
from classifiers.metrics import predict_windows
from classifiers.train import WindowSet
from terrain_gym.audio.acoustics import ACOUSTIC_PARAMS, ACOUSTIC_RANGES, AcousticPatchParams, sample_acoustic_params
from terrain_gym.courses import Course, Segment
from terrain_gym.dataset.generator import LOCATIONS_PER_EPISODE
from terrain_gym.dataset.shards import read_manifest, read_shard, shard_paths
from terrain_gym.terrains import TERRAIN_NAMES


def location_params(data: str) -> dict[int, AcousticPatchParams]:
    """Each test location's acoustic parameters, from its episode's course (as re-rendering builds it)."""
    out = {}
    for e in read_manifest(data)["episodes"]:
        if e["split"] == "test":
            course = Course([Segment(**s) for s in e["segments"]], np.random.default_rng(e["seed"]), name=e["name"])
            for p in course.patches:
                out[e["id"] * LOCATIONS_PER_EPISODE + p.index] = sample_acoustic_params(p.terrain, p.profile_seed)
    return out


def positions(p: AcousticPatchParams) -> str:
    """``name=x`` for each drawn parameter, x its position in the class's range."""
    parts = []
    for k in ACOUSTIC_PARAMS:
        r = ACOUSTIC_RANGES[p.terrain][k]
        if r.high > r.low:
            parts.append(f"{k}={(getattr(p, k) - r.low) / (r.high - r.low):.2f}")
    return " ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="generated dataset (its test split)")
    parser.add_argument("--checkpoint", required=True, help="DCNN-ST checkpoint")
    args = parser.parse_args()
    loaded = load_checkpoint(args.checkpoint)
    test = WindowSet(args.data, "test", loaded.model.config.window, 0.1)
    predicted = predict_windows(loaded.model, loaded.frontend, test)
    clip_locations = [read_shard(path, sha)["location"] for path, sha in shard_paths(args.data, "test")]
    locations = np.array([clip_locations[e][i] for e, i in test.index])
    params = location_params(args.data)
    windows: collections.Counter[int] = collections.Counter()
    heard: dict[int, collections.Counter[str]] = collections.defaultdict(collections.Counter)
    for r in np.flatnonzero(test.within_terrain):
        windows[int(locations[r])] += 1
        if predicted[r] != test.window_labels[r]:
            heard[int(locations[r])][TERRAIN_NAMES[predicted[r]]] += 1
    errors = sum(sum(c.values()) for c in heard.values())
    print(f"{int(test.within_terrain.sum())} windows within one terrain at {len(windows)} locations; "
          f"{errors} wrong, at {len(heard)} locations")
    total = 0
    for loc, as_ in sorted(heard.items(), key=lambda kv: -sum(kv[1].values())):
        wrong = sum(as_.values())
        total += wrong
        p = params[loc]
        print(f"location {loc:7d} {p.terrain:18s} {wrong:3d} of {windows[loc]:3d} wrong, heard as {dict(as_)} "
              f"(errors so far {total}); {positions(p)}")


if __name__ == "__main__":
    main()
