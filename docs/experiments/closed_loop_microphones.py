"""How often the environment's belief is right, per microphone and belief source (closed loop;
one-off measurement, README "Adapting to another microphone without labels").

Drives three random courses (seeds 0-2) at a constant 0.5 m/s in ``TerrainGym/SpeedAdapt-v1`` and
prints each episode's ``belief_accuracy`` (the share of steps whose most likely class is the
terrain under the robot) for every ``MICROPHONE=BELIEF_SOURCE`` given:

    python docs/experiments/closed_loop_microphones.py shotgun=clean phone=clean \
        phone=clean_phone.pt phone=mic-robust

Session 35 (``clean_phone.pt`` from ``adapt-classifier --checkpoint clean --reference clean-4h
--target phone-4h``): shotgun with the clean model 97.9 %; the phone with the clean model 44.9 %,
adapted 65.0 %, the stem-fine-tuned model adapted 85.5 %, the mic-robust model 92.4 %.
"""

from __future__ import annotations

import argparse

import gymnasium as gym

import terrain_gym  # noqa: F401  (registers the environment)
from terrain_gym.envs import SPEED_ADAPT_ENV_ID
from terrain_gym.envs.rollout import constant_speed, run_episode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("pairs", nargs="+", metavar="MICROPHONE=BELIEF_SOURCE",
                        help="a microphone (shotgun, phone, random) and a belief source (a shipped name or a .pt)")
    pairs = [arg.split("=", 1) for arg in parser.parse_args().pairs]
    if any(len(p) != 2 for p in pairs):
        parser.error("give each as MICROPHONE=BELIEF_SOURCE, e.g. phone=clean")
    for microphone, source in pairs:
        accuracies = []
        for seed in (0, 1, 2):
            env = gym.make(SPEED_ADAPT_ENV_ID, course="random", microphone=microphone, belief_source=source)
            try:
                accuracies.append(run_episode(env, constant_speed(0.5), seed=seed).metrics()["belief_accuracy"])
            finally:
                env.close()
        print(f"{microphone:8s} {source:32s} " + " ".join(f"{100 * a:5.1f}" for a in accuracies)
              + f"  mean {100 * sum(accuracies) / len(accuracies):.1f} %", flush=True)


if __name__ == "__main__":
    main()
