"""The agents' subcommands: ``train-agent``, ``evaluate-agent`` and ``demo``."""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import re
from pathlib import Path
from typing import Any

from terrain_gym.arguments import DEMAND_HELP, seed_arg


def _cmd_train_agent(args: argparse.Namespace) -> int:
    from agents.train import AgentConfig, train_agent

    try:
        env_kwargs = json.loads(args.env_kwargs) if args.env_kwargs else {}
    except json.JSONDecodeError as err:
        raise ValueError(f"--env-kwargs is not valid JSON ({err}); give an object, e.g. "
                         '\'{"noise": "street", "snr_db": 0}\'') from None
    cfg = AgentConfig(algo=args.algo, obs_mode=args.obs_mode, timesteps=args.timesteps, n_envs=args.envs,
                      seed=args.seed, out=args.out, env_kwargs=env_kwargs, eval_every=args.eval_every,
                      eval_episodes=args.eval_episodes,
                      checkpoint_every=args.checkpoint_every, keep_checkpoints=args.keep_checkpoints, gamma=args.gamma)
    card = Path(args.out) / "model.json"
    before = card.stat().st_mtime_ns if card.is_file() else None
    path = train_agent(cfg, resume=args.resume, progress=not args.quiet)
    if before is None or card.stat().st_mtime_ns != before:  # a finished run resumed writes nothing (it says so)
        print(f"wrote {path} and {path.with_suffix('.json')}; TensorBoard logs in {Path(args.out) / 'tb'}")
    return 0


_FACTORY_SPEC = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")  # module:attribute


def _import_factory(option: str, spec: str) -> Any:
    """The callable that ``module:attribute`` names (``attribute`` may be dotted: ``Class.create``),
    imported from the Python path; ``option`` (``--classifier NAME=SPEC``) names it in the errors."""
    module_name, _, attribute = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        if isinstance(err, ModuleNotFoundError) and err.name and (module_name + ".").startswith(err.name + "."):
            # The module itself is missing (not one that it imports).
            raise ValueError(f"{option}: no module {err.name!r} on the Python path; run from the folder that holds "
                             "it with PYTHONPATH=. (the terrain-gym command does not search the working folder), "
                             "or install it") from None
        raise ValueError(f"{option}: importing {module_name!r} failed ({type(err).__name__}: {err}); fix its "
                         "imports or install what it imports") from err
    obj: Any = module
    for i, part in enumerate(attribute.split(".")):
        if not hasattr(obj, part):
            where = ".".join([module_name, *attribute.split(".")[:i]])
            # Functions and classes defined there (a factory is one of them), not instances or imported names.
            found = sorted(n for n in dir(obj) if not n.startswith("_")
                           and (inspect.isfunction(v := getattr(obj, n)) or inspect.isclass(v))
                           and getattr(v, "__module__", None) == module.__name__)
            raise ValueError(f"{option}: {where!r} has no attribute {part!r}; name a zero-argument factory of a "
                             f"belief source in it" + (f", e.g. one of: {', '.join(found[:10])}" if found else ""))
        obj = getattr(obj, part)
    if not callable(obj):
        raise ValueError(  # noqa: TRY004 - bad input is a ValueError (the CLI's exit 2)
            f"{option}: {spec!r} is {type(obj).__name__} {str(obj)[:60]!r}, not a callable; name a "
            "zero-argument factory of a belief source (a function or class)")
    return obj


def parse_classifiers(items: list[str] | None) -> dict[str, Any] | None:
    """``--classifier NAME=SPEC`` options as ``evaluate_agent``'s ``classifiers`` (None when none given).

    SPEC is a shipped name, ``oracle`` or an existing checkpoint file (kept as the string), else
    ``module:attribute`` (imported: a zero-argument factory of a belief source), else a
    checkpoint path (``evaluate_agent`` says that it does not exist).
    """
    from agents.evaluate import check_classifier_name, names_a_model

    if not items:
        return None
    out: dict[str, Any] = {}
    for item in items:
        name, eq, spec = item.partition("=")
        if not eq or not spec:
            raise ValueError(f"--classifier {item!r} is not NAME=SPEC; e.g. --classifier mine=my_module:make_source "
                             "or --classifier clean=clean")
        option = f"--classifier {item}"
        check_classifier_name(name)
        if name in out:
            raise ValueError(f"{option}: the name {name!r} is given twice; give each --classifier its own NAME")
        # A shipped name or an existing file first: a path like C:x.pt must not be taken for module:attribute.
        if names_a_model(spec) or not _FACTORY_SPEC.fullmatch(spec):
            out[name] = spec
        else:
            out[name] = _import_factory(option, spec)
    return out


def _cmd_evaluate_agent(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from agents.evaluate import evaluate_agent, format_table, select_conditions, write_agent_figures
    from terrain_gym.fileio import (
        check_writable_file,
        check_writable_folder,
        interrupts_deferred,
        write_json,
    )

    if args.json:
        check_writable_file(args.json, "--json")
    if args.figures:
        check_writable_folder(args.figures, "--figures")
    names = [n.strip() for n in args.conditions.split(",") if n.strip()] if args.conditions else None
    classifiers = parse_classifiers(args.classifier)  # imported before the bar: a bad spec fails at once
    total = len(select_conditions(args.grid, names, classifiers)) * args.episodes
    progress = progress_path(args.json, args.figures)
    if progress is not None and progress.exists():
        print(f"continuing the evaluation kept in {progress} (finished conditions are not run again)")
    with tqdm(total=total, desc="evaluating", unit="episode", disable=args.quiet) as bar:
        result, logs = evaluate_agent(args.policy, episodes=args.episodes, seed=args.seed, grid=args.grid,
                                      course=args.course, on_episode=lambda: bar.update(1), conditions=names,
                                      demand=args.demand, classifiers=classifiers, progress=progress,
                                      first_logs=bool(args.figures))  # no figures: no episode driven only for them
    print(format_table(result))
    with interrupts_deferred():  # Ctrl-C here left this run's JSON beside the last run's figures
        if args.json:
            write_json(args.json, result)
            print(f"wrote {args.json}")
        if args.figures:
            for p in write_agent_figures(result, logs, args.figures):
                print(f"wrote {p}")
        if progress is not None:
            progress.unlink(missing_ok=True)  # the outputs hold it all now
    return 0


def progress_path(json_path: str | None, figures: str | None) -> Path | None:
    """Where ``evaluate-agent`` keeps its finished conditions while it runs: beside ``--json``
    (``NAME.progress.json``), else in ``--figures`` (``progress.json``); with neither, nowhere."""
    if json_path:
        path = Path(json_path)
        return path.with_name(f"{path.stem}.progress.json")
    return Path(figures) / "progress.json" if figures else None


def _cmd_demo(args: argparse.Namespace) -> int:
    from agents.demo import format_summary, run_demo

    summary = run_demo(args.out, policy=args.policy, classifier=args.classifier, seed=args.seed,
                       progress=not args.quiet)
    print(format_summary(summary))
    print(f"wrote {', '.join(str(Path(args.out) / f) for f in summary['files'])}")
    return 0


def add_agent_commands(sub) -> None:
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
    tr.add_argument("--eval-episodes", type=int, default=3, metavar="N",
                    help="held-out courses driven at each evaluation (the same N every time)")
    tr.add_argument("--checkpoint-every", type=int, default=5_000, help="steps between checkpoints")
    tr.add_argument("--keep-checkpoints", type=int, default=3, metavar="N",
                    help="how many of the newest checkpoints stay in DIR/checkpoints (0: every one)")
    tr.add_argument("--resume", action="store_true",
                    help="continue the run in --out from its newest checkpoint, or from its finished model.zip when "
                         "that is further on (train on to --timesteps in all)")
    tr.add_argument("--quiet", action="store_true",
                    help="no progress bar and no evaluation lines (DIR/eval/evaluations.npz holds them)")
    tr.set_defaults(func=_cmd_train_agent)

    ev = sub.add_parser("evaluate-agent", help="closed-loop evaluation of a policy over noise, mic and classifier")
    ev.add_argument("--policy", required=True,
                    help="slow, fast, oracle_rule, belief_rule, blind_rule, ppo (shipped) or a model .zip")
    ev.add_argument("--episodes", type=int, default=5, help="episodes per condition")
    ev.add_argument("--seed", type=seed_arg, default=100_000, help="seed of the first evaluation course")
    ev.add_argument("--grid", default="full",
                    help="full, quick or clean (the clean condition of the shipped clean model, or of each "
                    "--classifier)")
    ev.add_argument("--course", default="random",
                    help="'random' (held-out random courses), a named course or a JSON file of segments")
    ev.add_argument("--conditions", default=None,
                    help="comma-separated condition names of the grid to keep, e.g. 'noise-aware/clean,noise-aware/street@0dB'")
    ev.add_argument("--classifier", action="append", default=None, metavar="NAME=SPEC",
                    help="repeatable: the grid's classifiers are exactly these (default: clean, noise-aware, "
                    "mic-robust), named NAME in the conditions (NAME/street@0dB); SPEC: a shipped name, oracle, "
                    "a checkpoint path, or module:attribute naming a zero-argument factory of a belief source, "
                    "importable from the Python path (e.g. PYTHONPATH=.), e.g. mine=my_classifier:make_source")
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
