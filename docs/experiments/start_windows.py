"""How should an episode's first clips be classified, before W clips have been heard?
(one-off measurement, README "Streaming beliefs")

Training pads a window that would start before its episode with the episode's first clip; the
streaming classifier (and ``batch_beliefs``) uses the shorter window it has. This drives random
courses at a constant speed, keeps each episode's first clips and prints, per clip position,
how often the clean model's belief is right each way.

    python docs/experiments/start_windows.py --episodes 60 --speed 0.6
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch

import terrain_gym  # noqa: F401  (registers the environments)
from classifiers.checkpoint import load_checkpoint
from classifiers.streaming import batch_beliefs
from terrain_gym.dataset.shards import window_clips
from terrain_gym.envs import SPEED_ADAPT_ENV_ID


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=60)
    parser.add_argument("--speed", type=float, default=0.6, help="constant speed, m/s")
    parser.add_argument("--clips", type=int, default=8, help="first clips of each episode")
    parser.add_argument("--checkpoint", default="clean")
    args = parser.parse_args()

    loaded = load_checkpoint(args.checkpoint)
    model, frontend = loaded.model.eval(), loaded.frontend.eval()
    window = model.config.window if model.config.lstm else 1
    env = gym.make(SPEED_ADAPT_ENV_ID, belief_source="oracle", return_audio=True)
    action = np.array([2.0 * args.speed / env.unwrapped.max_speed_mps - 1.0], dtype=np.float32)
    shorter, padded = np.zeros(args.clips), np.zeros(args.clips)
    for episode in range(args.episodes):
        env.reset(seed=100 + episode)
        clips, truth = [], []
        for _ in range(args.clips):
            info = env.step(action)[4]
            clips.append(info["audio"])
            truth.append(info["terrain_index"])
        clips_array = np.stack(clips)
        shorter += batch_beliefs(model, frontend, clips_array).argmax(1) == truth
        with torch.inference_mode():
            features = model.clip_features(frontend(torch.as_tensor(clips_array)))
            logits = model.head(features[window_clips(np.arange(args.clips), window)])
        padded += logits.argmax(1).numpy() == truth
    env.close()
    print(f"{args.episodes} episodes at {args.speed} m/s; share of right beliefs at clip 1, 2, ...")
    print("shorter windows (streaming):     ", " ".join(f"{x:.3f}" for x in shorter / args.episodes))
    print("first clip repeated (training's):", " ".join(f"{x:.3f}" for x in padded / args.episodes))


if __name__ == "__main__":
    main()
