"""The agents' subcommands: ``train-agent``, ``evaluate-agent`` and ``demo``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from terrain_gym.arguments import seed_arg


def _cmd_train_agent(args: argparse.Namespace) -> int:
    from agents.train import AgentConfig, train_agent

    try:
        env_kwargs = json.loads(args.env_kwargs) if args.env_kwargs else {}
    except json.JSONDecodeError as err:
        raise ValueError(f"--env-kwargs is not valid JSON ({err}); give an object, e.g. "
                         '\'{"noise": "street", "snr_db": 0}\'') from None
    cfg = AgentConfig(algo=args.algo, obs_mode=args.obs_mode, timesteps=args.timesteps, n_envs=args.envs,
                      seed=args.seed, out=args.out, env_kwargs=env_kwargs, eval_every=args.eval_every,
                      checkpoint_every=args.checkpoint_every, gamma=args.gamma)
    path = train_agent(cfg, resume=args.resume, progress=not args.quiet)
    print(f"wrote {path} and {path.with_suffix('.json')}; TensorBoard logs in {Path(args.out) / 'tb'}")
    return 0


def _cmd_evaluate_agent(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from agents.evaluate import evaluate_agent, format_table, select_conditions, write_agent_figures
    from terrain_gym.fileio import check_writable_file, check_writable_folder, write_json

    if args.json:
        check_writable_file(args.json, "--json")
    if args.figures:
        check_writable_folder(args.figures, "--figures")
    names = [n.strip() for n in args.conditions.split(",") if n.strip()] if args.conditions else None
    total = len(select_conditions(args.grid, names)) * args.episodes
    with tqdm(total=total, desc="evaluating", unit="episode", disable=args.quiet) as bar:
        result, logs = evaluate_agent(args.policy, episodes=args.episodes, seed=args.seed, grid=args.grid,
                                      course=args.course, on_episode=lambda: bar.update(1), conditions=names,
                                      demand=args.demand)
    print(format_table(result))
    if args.json:
        write_json(args.json, result)
        print(f"wrote {args.json}")
    if args.figures:
        for p in write_agent_figures(result, logs, args.figures):
            print(f"wrote {p}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from agents.demo import format_summary, run_demo

    summary = run_demo(args.out, policy=args.policy, classifier=args.classifier, seed=args.seed,
                       progress=not args.quiet)
    print(format_summary(summary))
    print(f"wrote {', '.join(str(Path(args.out) / f) for f in summary['files'])}")
    return 0


def add_agent_commands(sub) -> None:
    from terrain_gym.cli import DEMAND_HELP  # the parser's module: loaded by the time it calls this

    tr = sub.add_parser("train-agent", help="train a PPO or SAC speed policy (stable-baselines3)")
    tr.add_argument("--algo", default="ppo", help="ppo or sac")
    tr.add_argument("--obs-mode", default="belief", help="belief, oracle, blind or audio")
    tr.add_argument("--timesteps", type=int, default=50_000,
                    help="environment steps in total, rounded up (PPO: to whole rollouts of 256 x --envs steps; "
                    "SAC: to a multiple of --envs); model.json records the steps done")
    tr.add_argument("--envs", type=int, default=2, help="environments in parallel (subprocesses)")
    tr.add_argument("--seed", type=seed_arg, default=0, help="seed of the policy and the training courses")
    tr.add_argument("--out", default="runs/agent", help="folder for model.zip, checkpoints, TensorBoard logs")
    tr.add_argument("--env-kwargs", default=None, help='JSON of environment arguments, e.g. \'{"belief_source": "oracle"}\'')
    tr.add_argument("--gamma", type=float, default=0.95, help="discount factor")
    tr.add_argument("--eval-every", type=int, default=5_000, help="steps between evaluations")
    tr.add_argument("--checkpoint-every", type=int, default=5_000, help="steps between checkpoints")
    tr.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in --out")
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.set_defaults(func=_cmd_train_agent)

    ev = sub.add_parser("evaluate-agent", help="closed-loop evaluation of a policy over noise, mic and classifier")
    ev.add_argument("--policy", required=True,
                    help="slow, fast, oracle_rule, belief_rule, blind_rule, ppo (shipped) or a model .zip")
    ev.add_argument("--episodes", type=int, default=5, help="episodes per condition")
    ev.add_argument("--seed", type=seed_arg, default=100_000, help="seed of the first evaluation course")
    ev.add_argument("--grid", default="full", help="full, quick or clean")
    ev.add_argument("--course", default="random", help="'random' (held-out random courses) or a named course")
    ev.add_argument("--conditions", default=None,
                    help="comma-separated condition names of the grid to keep, e.g. 'noise-aware/clean,noise-aware/street@0dB'")
    ev.add_argument("--demand", default=None, metavar="FOLDER", help=DEMAND_HELP)
    ev.add_argument("--json", default=None, help="write the table here")
    ev.add_argument("--figures", default=None, help="folder for the trajectory map, belief timeline, robustness curves")
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    ev.set_defaults(func=_cmd_evaluate_agent)

    demo = sub.add_parser("demo", help="closed-loop demo on the campus course with the shipped classifier and policy")
    demo.add_argument("--out", default="runs/demo", help="output folder")
    demo.add_argument("--policy", default="ppo", help="ppo (shipped), a baseline name or a model .zip")
    demo.add_argument("--classifier", default="clean", help="clean, noise-aware, mic-robust, oracle or a checkpoint path")
    demo.add_argument("--seed", type=seed_arg, default=0, help="episode seed")
    demo.add_argument("--quiet", action="store_true", help="no progress bar")
    demo.set_defaults(func=_cmd_demo)
