"""``terrain-gym calibrate`` and ``terrain-gym record``: the environment's subcommands."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from terrain_gym.arguments import DEMAND_HELP, seed_arg
from terrain_gym.courses import COURSE_WIDTH_M
from terrain_gym.fileio import (
    check_writable_file,
    check_writable_folder,
    interrupts_deferred,
    no_empty_folders_left,
)


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from terrain_gym.envs.costs import calibrate

    try:
        speeds = [float(v) for v in args.speeds.split(",")]
    except ValueError:
        raise ValueError(f"--speeds must be comma-separated numbers of m/s, e.g. 0.3,0.6,0.9; got {args.speeds!r}") from None
    check_writable_file(args.out, "--out")
    with tqdm(total=1, desc="calibrating", unit="run", disable=args.quiet) as bar:
        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        table = calibrate(speeds, seeds=range(args.seeds), length_m=args.length, on_progress=progress)
    print(f"{'terrain':18s} safe m/s  vibration at " + " ".join(f"{v:5.2f}" for v in table.speeds_mps))
    for k, name in enumerate(table.classes):
        print(f"{name:18s} {table.safe_speed_mps[k]:8.2f}  {'':13s}"
              + " ".join(f"{v:5.2f}" for v in table.vibration_mps2[k])
              + ("  stuck at " + ", ".join(f"{v:.1f}" for v, s in zip(table.speeds_mps, table.stuck_rate[k]) if s > 0)
                 if table.stuck_rate[k].any() else ""))
    table.save(args.out)
    print(f"wrote {args.out}")
    return 0


def _cmd_record(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from terrain_gym.audio.noise import NOISE_CATEGORIES, NoiseBank, check_demand_covers
    from terrain_gym.audio.wavio import write_wav
    from terrain_gym.envs.figures import belief_timeline, trajectory_map
    from terrain_gym.envs.rollout import constant_speed, run_episode
    import gymnasium as gym

    from terrain_gym.envs import SPEED_ADAPT_ENV_ID
    from terrain_gym.fileio import atomic_path, write_json

    if args.frame_every < 0:
        raise ValueError(f"--frame-every must be a number of steps >= 0 (0: no camera frames), got {args.frame_every}")
    from terrain_gym.simulator import check_arriving_speed

    check_arriving_speed(args.speed, "an episode")  # before the environment is made (at 0: 300 s of WAV standing still)
    if args.demand is not None and args.noise in NOISE_CATEGORIES:
        # A folder without the category, refused as audio and generate refuse it, in the CLI's words
        # (--demand; the environment's say demand=); the folder is read once, the environment's bank reuses it.
        check_demand_covers(args.demand, args.noise,
                            bank=NoiseBank.create(np.random.default_rng(0), 1.0, args.demand, cache=True))
    env = gym.make(SPEED_ADAPT_ENV_ID, course=args.course, course_seed=args.course_seed,
                   course_width_m=args.course_width, belief_source=args.belief_source,
                        noise=args.noise, snr_db=args.snr, microphone=args.mic, bank=args.bank, demand=args.demand,
                        return_audio=True,
                        render_mode="rgb_array" if args.frame_every > 0 else None)
    with no_empty_folders_left(args.out):  # Ctrl-C, a failed episode or figure: no empty --out folder left behind
        try:
            check_writable_folder(args.out, "--out")  # after the arguments' checks, before the episode
            with tqdm(desc="recording", unit="step", disable=args.quiet, leave=False) as bar:
                log = run_episode(env, constant_speed(args.speed, env.get_wrapper_attr("max_speed_mps")), seed=args.seed,
                                  keep_audio=True, frame_every=args.frame_every, on_step=lambda n: bar.update(1))
            drawn = env.get_wrapper_attr("episode_microphone")  # with --mic random, the one drawn
        finally:
            env.close()
        out = Path(args.out)
        with interrupts_deferred():  # all of this episode's files, or Ctrl-C left a mix with the last run's
            write_wav(out / "episode.wav", np.concatenate(log.audio))
            what = (f"{args.speed:g} m/s constant, {Path(args.belief_source).name} beliefs, {args.mic} microphone"
                    + ("" if args.noise == "none" else f", {args.noise} noise" + ("" if args.snr is None else f" at {args.snr:g} dB")))
            trajectory_map(log, out / "trajectory.png", title=f"{log.course.name}: speed ({what})")
            belief_timeline(log, out / "belief_timeline.png", title=f"belief against the true terrain ({what})")
            if log.frames:
                import matplotlib.image

                (out / "frames").mkdir(parents=True, exist_ok=True)
                for i, frame in enumerate(log.frames):
                    with atomic_path(out / "frames" / f"frame_{i:04d}.png", suffix=".png") as tmp:
                        matplotlib.image.imsave(tmp, frame, format="png")
            # A previous, longer recording's frames into the same --out would mix two episodes.
            for stale in sorted((out / "frames").glob("frame_*.png"))[len(log.frames):]:
                stale.unlink()
            write_json(out / "episode.json", {"course": log.course.name, "course_width_m": log.course.width_m,
                                              "speed_mps": args.speed, "seed": args.seed, "course_seed": args.course_seed,
                                              "belief_source": args.belief_source, "microphone": args.mic,
                                              "microphone_drawn": None if drawn is None else drawn.summary(),
                                              "noise": args.noise, "snr_db": args.snr, "bank": args.bank, "demand": args.demand,
                                              "steps": log.n_steps, **log.metrics()})  # what made the recording, with it
    print(f"{log.n_steps} steps, return {log.reward.sum():.2f}, belief accuracy {100 * log.metrics()['belief_accuracy']:.1f} %")
    print(f"wrote {out / 'episode.wav'}, trajectory.png, belief_timeline.png, episode.json"
          + (f" and {len(log.frames)} frames" if log.frames else ""))
    return 0


def add_env_commands(sub) -> None:
    """Add ``calibrate`` and ``record`` to the CLI's subparsers."""
    cal = sub.add_parser("calibrate", help="measure each terrain's vibration, slip and safe speed (the cost table)")
    cal.add_argument("--out", default="cost_table.json", help="cost table to write (JSON)")
    cal.add_argument("--speeds", default="0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9,1.0,1.1,1.2", help="comma-separated m/s")
    cal.add_argument("--seeds", type=int, default=3, help="patches per terrain and speed")
    cal.add_argument("--length", type=float, default=5.0, help="metres of each patch")
    cal.add_argument("--quiet", action="store_true", help="no progress bar")
    cal.set_defaults(func=_cmd_calibrate)

    rec = sub.add_parser("record", help="drive one environment episode at a constant speed; write WAV and frames")
    rec.add_argument("--course", default="campus", help="named course, 'random' or a JSON file")
    rec.add_argument("--course-seed", type=seed_arg, default=0, help="seed of the course's patches")
    rec.add_argument("--course-width", type=float, default=COURSE_WIDTH_M, metavar="M",
                     help="patch width across the path, m (0.8 to 20)")
    rec.add_argument("--speed", type=float, default=0.6, help="target speed, m/s (0.05 to 1.2)")
    rec.add_argument("--seed", type=seed_arg, default=0, help="episode seed")
    rec.add_argument("--belief-source", default="clean", help="clean, noise-aware, mic-robust, oracle or a checkpoint path")
    rec.add_argument("--noise", default="none", help="none, aware or a noise category")
    rec.add_argument("--snr", type=float, default=None, help="SNR in dB for a noise category")
    rec.add_argument("--mic", default="shotgun", help="microphone: shotgun, phone or random (drawn from the seed)")
    rec.add_argument("--bank", default=None, help="play the wheels from this sample-bank folder (\"default\": the "
                     "shipped bank) instead of the procedural model")
    rec.add_argument("--demand", default=None, metavar="FOLDER",
                     help=DEMAND_HELP + " (needs --noise)")
    rec.add_argument("--frame-every", type=int, default=5, help="keep a camera frame every N steps (0: none)")
    rec.add_argument("--out", default="runs/record", help="output folder")
    rec.add_argument("--quiet", action="store_true", help="no progress bar")
    rec.set_defaults(func=_cmd_record)

