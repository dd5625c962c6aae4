"""What a generated dataset's drives realised against their plan, and how often it clips.

``python -m terrain_gym.benchmarks.dataset_realised DIR`` prints, from the shards' per-clip
labels: each class's pure-clip time and its share of the mean, the pure time per class segment,
the segments whose median pure-clip speed is far from the planned one (the robot brakes only
once it is on a slower segment, so a short slow segment after a fast one is crossed partly at
the faster speed), and the full-scale samples of the 16-bit recordings. Not one of the
``bench_*`` speed benchmarks: a measurement of the data, run by hand.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import soundfile as sf

from terrain_gym.dataset.shards import read_manifest, read_shard
from terrain_gym.terrains import TERRAIN_NAMES

FAR_OFF = (0.5, 0.05)  # a segment is "off its plan" beyond 50 % of its planned speed plus 0.05 m/s


def measure(root: str | Path) -> dict[str, Any]:
    """The realised figures of the dataset in ``root`` (see the module docstring)."""
    root = Path(root)
    manifest = read_manifest(root)
    clip_s = int(manifest["clip_samples"]) / 44_100
    per_class: dict[str, list[float]] = {t: [] for t in TERRAIN_NAMES}
    off_plan = segments = clipped = samples = clipped_episodes = 0
    for episode in manifest["episodes"]:
        shard = read_shard(root / episode["shard"])
        for segment, planned in zip(episode["segments"], episode["speeds_mps"]):
            mine = shard["pure"] & (shard["terrain"] == TERRAIN_NAMES.index(segment["terrain"]))
            per_class[segment["terrain"]].append(float(mine.sum()) * clip_s)
            segments += 1
            if mine.any() and abs(np.median(shard["speed_mps"][mine]) - planned) > FAR_OFF[0] * planned + FAR_OFF[1]:
                off_plan += 1
        audio, _ = sf.read(root / episode["recording"], dtype="int16")
        full = int(np.sum((audio == 32767) | (audio == -32768)))
        clipped, samples, clipped_episodes = clipped + full, samples + audio.size, clipped_episodes + (full > 0)
    totals = np.array([sum(v) for v in per_class.values()])
    each = np.concatenate([np.array(v) for v in per_class.values()])
    return {
        "episodes": len(manifest["episodes"]), "segments": segments,
        "pure_s_per_class": dict(zip(TERRAIN_NAMES, totals.round(1).tolist())),
        "class_share_of_mean": [round(float(totals.min() / totals.mean()), 3), round(float(totals.max() / totals.mean()), 3)],
        "pure_s_per_segment": {"min": round(float(each.min()), 1), "median": round(float(np.median(each)), 1),
                               "max": round(float(each.max()), 1), "under_3_s": round(float(np.mean(each < 3.0)), 3)},
        "segments_off_plan": off_plan,
        "full_scale_fraction": clipped / max(samples, 1), "episodes_with_full_scale": clipped_episodes,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", help="a folder written by terrain-gym generate or render-traces")
    m = measure(parser.parse_args(argv).data)
    print(f"{m['episodes']} episodes, {m['segments']} class segments")
    print("pure-clip seconds per class: " + ", ".join(f"{k} {v}" for k, v in m["pure_s_per_class"].items()))
    print(f"class share of the mean: {m['class_share_of_mean'][0]} to {m['class_share_of_mean'][1]}")
    s = m["pure_s_per_segment"]
    print(f"pure seconds per segment: min {s['min']}, median {s['median']}, max {s['max']}; "
          f"under 3 s: {100 * s['under_3_s']:.1f} %")
    print(f"segments whose median pure-clip speed is off the plan (> 50 % + 0.05 m/s): {m['segments_off_plan']} "
          f"of {m['segments']}")
    print(f"full-scale samples: {m['full_scale_fraction']:.2e} of all; episodes with any: "
          f"{m['episodes_with_full_scale']} of {m['episodes']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
