"""``terrain-gym demo``: one closed-loop episode on the campus course, heard, believed, driven."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from terrain_gym.terrains import TERRAIN_NAMES


def per_terrain_summary(log) -> list[dict[str, Any]]:
    rows = []
    for k, name in enumerate(TERRAIN_NAMES):
        on = log.terrain_index == k
        if not on.any():
            continue
        rows.append({
            "terrain": name, "steps": int(on.sum()), "mean_speed_mps": float(log.speed_mps[on].mean()),
            "belief_accuracy": float(log.belief_correct[on].mean()),
            "vibration_mps2": float(log.vibration_mps2[on].mean()), "slip_mps": float(log.slip_mps[on].mean()),
            "over_speed_limit": float(log.over_speed_limit[on].mean()),
        })
    return rows


def run_demo(out: str | Path = "runs/demo", policy: str = "ppo", classifier: str = "clean", seed: int = 0,
             progress: bool = True) -> dict[str, Any]:
    """Run the demo episode and write ``demo.wav``, ``trajectory.png``, ``belief_timeline.png``
    and ``summary.json`` into ``out``; return the summary."""
    import gymnasium as gym
    from tqdm import tqdm

    import terrain_gym  # noqa: F401  (registers the environments)
    from agents.policies import load_policy
    from terrain_gym.audio.wavio import write_wav
    from terrain_gym.envs import CAMPUS_ENV_ID
    from terrain_gym.envs.figures import belief_timeline, trajectory_map
    from terrain_gym.envs.rollout import run_episode
    from terrain_gym.fileio import (
        check_writable_folder,
        interrupts_deferred,
        no_empty_folders_left,
        write_json,
    )

    folder = Path(out)
    with no_empty_folders_left(folder):  # Ctrl-C or a bad --policy: no empty --out folder left behind
        check_writable_folder(folder, "--out")  # now, not after the whole episode
        pol, obs_mode = load_policy(policy)
        env = gym.make(CAMPUS_ENV_ID, obs_mode=obs_mode, belief_source=classifier, return_audio=True,
                       **getattr(pol, "obs_kwargs", {}))  # a saved model's n_audio_clips (its card's)
        try:
            with tqdm(desc="demo", unit="step", disable=not progress, leave=False) as bar:
                log = run_episode(env, pol, seed=seed, keep_audio=True, on_step=lambda n: bar.update(1))
        finally:
            env.close()
    summary = {"policy": policy, "classifier": classifier, "course": log.course.name, "seed": seed,
               "steps": log.n_steps, **log.metrics(), "terrains": per_terrain_summary(log),
               "files": ["demo.wav", "trajectory.png", "belief_timeline.png", "summary.json"]}
    with interrupts_deferred():  # all four of this episode's files, or Ctrl-C left a mix with the last run's
        write_wav(folder / "demo.wav", np.concatenate(log.audio))
        trajectory_map(log, folder / "trajectory.png", title=f"demo: {policy} policy, {classifier} DCNN-ST on campus")
        belief_timeline(log, folder / "belief_timeline.png",
                        title=f"demo: {policy} policy, {classifier} DCNN-ST: belief against the true terrain")
        write_json(folder / "summary.json", summary)
    return summary


def format_summary(summary: dict[str, Any]) -> str:
    from terrain_gym.envs.costs import RewardWeights

    zones = dict(zip(TERRAIN_NAMES, RewardWeights().speed_limit_per_class()))  # the demo's environment's
    lines = [f"{'terrain':18s} {'steps':>6s} {'speed m/s':>10s} {'belief ok':>10s} {'vib m/s2':>9s} {'slip m/s':>9s} "
             f"{'over zone':>10s}"]
    for r in summary["terrains"]:
        over = f"{100 * r['over_speed_limit']:9.1f}%" if np.isfinite(zones[r["terrain"]]) else f"{'-':>10s}"
        lines.append(f"{r['terrain']:18s} {r['steps']:6d} {r['mean_speed_mps']:10.2f} {100 * r['belief_accuracy']:9.1f}% "
                     f"{r['vibration_mps2']:9.2f} {r['slip_mps']:9.3f} {over}")
    limits = sorted({v for v in zones.values() if np.isfinite(v)})
    if limits:  # a share of the steps, by any margin: a mean speed at the limit is over about a third of them
        lines.append(f"over zone: the share of a terrain's steps measured above its speed zone "
                     f"({', '.join(f'{v:g}' for v in limits)} m/s indoors), by any margin; - where it has none")
    done = "finished" if summary["completed"] else ("stuck" if summary["stuck"] else "did not finish")
    lines.append(f"{summary['course']}: {done} in {summary['steps'] * 0.2:.1f} s, return {summary['return']:.2f}, "
                 f"mean speed {summary['mean_speed_mps']:.2f} m/s, belief accuracy {100 * summary['belief_accuracy']:.1f} %")
    return "\n".join(lines)
