"""``terrain-gym evaluate-agent``: closed-loop evaluation over noise, microphone and classifier."""

from __future__ import annotations

import dataclasses
import functools
import inspect
import json
import math
import os
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from classifiers.shipped import SHIPPED
from terrain_gym.audio.noise import (
    DEMAND_CATEGORIES,
    NOISE_CATEGORIES,
    NoiseBank,
    demand_checksums,
)
from terrain_gym.envs.rollout import EpisodeLog, run_episode
from terrain_gym.fileio import write_json

SNRS_DB = (20.0, 10.0, 0.0, -10.0)
CLASSIFIERS = tuple(SHIPPED)  # clean, noise-aware, mic-robust
EVAL_SEED = 100_000  # evaluation courses come from seeds no training run draws (held-out courses)
SHIPPED_STYLES = (("-", "o"), ("--", "s"), (":", "^"))  # the robustness figure's line and marker of CLASSIFIERS
OTHER_STYLES = (("-.", "D"), ("-", "v"), ("--", "P"), (":", "X"), ("-.", "*"), ("-", "h"), ("--", "<"), (":", ">"))
"""The robustness figure's line styles and markers of other classifiers, taken in turn (cycling
past the end); the shipped classifiers keep theirs, so a classifier looks the same in every figure."""


def check_classifier_name(name: object) -> str:
    """Return ``name`` after checking it can name a classifier's conditions (``mine/street@0dB``).

    Raises
    ------
    ValueError
        For a non-string, an empty name, one with surrounding spaces (``--conditions`` strips
        them), or one holding ``/`` or ``,`` (they separate the parts of a condition's name and
        the names of ``--conditions``).
    """
    if not isinstance(name, str) or not name or name != name.strip() or "/" in name or "," in name:
        raise ValueError(f"classifier name {name!r} cannot name conditions (they are called like "
                         "'mine/street@0dB'); use a non-empty string without '/', ',' or surrounding spaces, "
                         "e.g. 'mine'")
    return name


def names_a_model(spec: str) -> bool:
    """Whether the string ``spec`` is a classifier as it stands: a shipped model's name,
    ``oracle``, or an existing (checkpoint) file."""
    return spec in SHIPPED or spec == "oracle" or Path(spec).is_file()


def check_classifier_names(names: Sequence[str] | Mapping[str, Any]) -> tuple[str, ...]:
    """Return the classifier names (a sequence, or a mapping's keys) as a tuple after checking
    each with :func:`check_classifier_name`, that there is one at least and none twice."""
    if isinstance(names, str):  # its characters would be taken for names
        raise ValueError(  # noqa: TRY004 - bad input is a ValueError (the CLI's exit 2)
            f"classifiers is the string {names!r}; give a list of names or a mapping of names "
            "to classifiers, e.g. {'clean': 'clean', 'mine': make_my_source}")
    out = tuple(check_classifier_name(n) for n in names)
    if not out:
        raise ValueError("classifiers is empty; give one at least, e.g. {'clean': 'clean', 'mine': make_my_source}, "
                         "or None for the shipped three")
    twice = sorted({n for n in out if out.count(n) > 1})
    if twice:
        raise ValueError(f"classifier name(s) {', '.join(map(repr, twice))} given twice; give each classifier "
                         "its own name")
    return out


@dataclass(frozen=True)
class Condition:
    """One closed-loop condition: ambient noise, microphone and classifier."""

    classifier: str = "clean"
    noise: str = "none"
    snr_db: float | None = None
    microphone: str = "shotgun"

    def __post_init__(self) -> None:
        check_classifier_name(self.classifier)
        if self.noise != "none" and not (isinstance(self.snr_db, (int, float)) and math.isfinite(self.snr_db)):
            raise ValueError(f"Condition(noise={self.noise!r}) needs a finite snr_db in dB, got {self.snr_db!r}")

    @property
    def name(self) -> str:
        what = "clean" if self.noise == "none" else f"{self.noise}@{self.snr_db:g}dB"
        mic = "" if self.microphone == "shotgun" else f"/{self.microphone}"
        return f"{self.classifier}/{what}{mic}"


def condition_grid(grid: str = "full", classifiers: Sequence[str] | Mapping[str, Any] | None = None
                   ) -> list[Condition]:
    """The conditions of a grid, classifier by classifier.

    Parameters
    ----------
    grid : str
        ``full``: clean, 7 categories x 20/10/0/-10 dB and the phone mic, for each classifier;
        ``quick``: clean, street at 0 dB and the phone mic for each; ``clean``: the clean
        condition of each named classifier, or (``classifiers=None``) of the shipped clean model alone.
    classifiers : sequence of str or mapping, optional
        The classifiers' names (a mapping: its keys), in this order; None: the shipped three
        (:data:`CLASSIFIERS`).
    """
    if grid not in ("full", "quick", "clean"):
        raise ValueError(f"unknown --grid {grid!r}; choose full, quick or clean")
    if classifiers is None and grid == "clean":
        return [Condition()]
    conds = []
    for clf in CLASSIFIERS if classifiers is None else check_classifier_names(classifiers):
        conds.append(Condition(clf))
        if grid == "clean":
            continue
        if grid == "full":
            conds += [Condition(clf, cat, snr) for cat in NOISE_CATEGORIES for snr in SNRS_DB]
        else:
            conds.append(Condition(clf, "street", 0.0))
        conds.append(Condition(clf, microphone="phone"))
    return conds


def select_conditions(grid: str, names: Sequence[str] | None = None,
                      classifiers: Sequence[str] | Mapping[str, Any] | None = None) -> list[Condition]:
    """The grid's conditions (of ``classifiers``, as :func:`condition_grid` takes them), or only
    those named (in the grid's order)."""
    conds = condition_grid(grid, classifiers)
    if isinstance(names, str):  # one string: comma-separated names, as --conditions takes them
        names = [n.strip() for n in names.split(",") if n.strip()]
    if not names:
        return conds
    wanted = set(names)
    unknown = sorted(wanted - {c.name for c in conds})
    if unknown:
        raise ValueError(f"unknown condition(s) {', '.join(unknown)} in --grid {grid}; choose from: "
                         f"{', '.join(c.name for c in conds)}")
    return [c for c in conds if c.name in wanted]


def _mean(values: list[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _qualified_name(obj: Any) -> str:
    """``module:qualname`` of a function or class; of its type for another callable (an instance)."""
    if not hasattr(obj, "__qualname__"):
        obj = type(obj)
    return f"{getattr(obj, '__module__', '?')}:{obj.__qualname__}"


def describe_classifiers(classifiers: Mapping[str, Any]) -> dict[str, str]:
    """What each classifier is, for the JSON: its shipped name (or ``oracle``), its checkpoint
    path, or its factory's qualified name (``module:qualname``), after checking every one.

    Raises
    ------
    ValueError
        For a value that is neither a string, a path nor a callable, or bad names.
    FileNotFoundError
        For a string that is no shipped name and no file: refused before any episode is run.
    """
    if not isinstance(classifiers, Mapping):
        raise ValueError(  # noqa: TRY004 - bad input is a ValueError (the CLI's exit 2)
            f"classifiers must map names to classifiers, e.g. {{'clean': 'clean', 'mine': "
            f"make_my_source}}, got {type(classifiers).__name__}")
    check_classifier_names(classifiers)
    out = {}
    for name, value in classifiers.items():
        if isinstance(value, (str, os.PathLike)):
            spec = os.fspath(value)
            if not names_a_model(spec):
                raise FileNotFoundError(
                    f"classifier {name!r} is {spec!r}: no shipped classifier ({', '.join(SHIPPED)}, or 'oracle') "
                    "and no checkpoint file; give one of those, the path of a `terrain-gym train-classifier` "
                    "checkpoint, or a zero-argument factory of a belief source (on the command line: "
                    "module:attribute)")
            out[name] = spec
        elif callable(value):
            out[name] = _qualified_name(value)
        else:
            raise ValueError(  # noqa: TRY004 - bad input is a ValueError (the CLI's exit 2)
                f"classifier {name!r} is {type(value).__name__} {value!r}; give a shipped name "
                f"({', '.join(SHIPPED)}), a checkpoint path, or a zero-argument factory returning a belief source")
    return out


def _new_belief_source(name: str, factory: Callable[[], Any], what: str) -> Any:
    """A fresh belief source from a classifier's factory, checked as the environment will check it."""
    from terrain_gym.envs.speed_adapt import make_belief_source

    try:
        source = factory()
    except TypeError as err:  # a belief source itself, which wants a clip, or a class that wants arguments
        if inspect.isclass(factory):
            raise ValueError(f"classifier {name!r}: the class {what} was called with no arguments, as a factory, and "
                             f"raised TypeError: {err}; give a zero-argument factory, e.g. a function returning "
                             f"{factory.__name__}(...) with its arguments") from err
        given = what if inspect.isroutine(factory) or isinstance(factory, functools.partial) else f"an instance of {what}"
        raise ValueError(f"classifier {name!r}: {given} was called with no arguments, as a factory, and raised "
                         f"TypeError: {err}; give a zero-argument factory of the belief source (its class, or "
                         "lambda: MySource(...)), not a belief source itself") from err
    if isinstance(source, (str, os.PathLike)) or not callable(source):
        raise ValueError(  # noqa: TRY004 - bad input is a ValueError (the CLI's exit 2)
            f"classifier {name!r}: its factory {what} returned {type(source).__name__} "
            f"{str(source)[:60]!r}, not a belief source; it must return a callable taking one clip "
            "(float32, (8820,) at 44.1 kHz) and returning nine probabilities (terrain_gym.beliefs.BeliefSource)")
    try:
        return make_belief_source(source)  # its classes and reset(): the environment's checks, made here
    except ValueError as err:
        raise ValueError(f"classifier {name!r} (from {what}): {err}") from None


def evaluate_agent(
    policy_spec: str,
    episodes: int = 5,
    seed: int = EVAL_SEED,
    grid: str = "full",
    course: str | Path | Sequence[Any] = "random",
    on_episode: Callable[[], None] | None = None,
    conditions: Sequence[str] | None = None,
    demand: str | Path | None = None,
    classifiers: Mapping[str, Any] | None = None,
    progress: str | Path | None = None,
    first_logs: bool = True,
) -> tuple[dict[str, Any], dict[str, EpisodeLog]]:
    """Evaluate a policy over the condition grid.

    Parameters
    ----------
    policy_spec : str
        A baseline's name, ``ppo`` (shipped) or a model .zip.
    episodes, seed, grid, course
        Episodes per condition, the seed of the first, the grid (:func:`condition_grid`), the course.
    on_episode : callable, optional
        Called after each episode (a progress bar).
    conditions : sequence of str, optional
        Keep only the grid's conditions of these names (e.g. ``noise-aware/street@0dB``).
    demand : path, optional
        A DEMAND folder: the noisy conditions mix its recordings instead of the synthetic stand-ins,
        those of a category it lacks (white always) their stand-in; ``noise_sources`` in the
        result says which (as in ``evaluate-classifier``'s). Its recordings are decoded before
        the first episode, so that a bad one fails then.
    classifiers : mapping, optional
        The grid's classifiers by name, in this order (they name the conditions: ``mine/street@0dB``);
        None: the shipped three. A value is what the environment's ``belief_source`` takes as a
        string or path (a shipped name, ``oracle``, a checkpoint path), or a zero-argument factory
        returning a belief source (:class:`terrain_gym.beliefs.BeliefSource`), e.g.
        ``{"clean": "clean", "mine": MySource}``. Any callable value is taken for a factory and
        called once per condition: each condition's environment gets a fresh source, because a
        stateful one must not carry state (or a clip history) from one condition into the next;
        a belief source itself is refused (pass its class, or ``lambda: source``).
    progress : path, optional
        A JSON file that keeps each finished condition's row (written atomically after each):
        a rerun with the same evaluation (policy, checkpoint and noise files by content, episodes,
        seed, grid, course, the grid's classifiers, code version, machine and library versions;
        a factory by its name, so a change to its code is not seen) skips the conditions it
        holds, so an interrupted evaluation goes on where it stopped and gives the same table.
        A condition's row depends on nothing but the condition, so runs of other
        ``conditions`` add to one file. A file of another evaluation is refused.
    first_logs : bool, default True
        Return the first episode's log of each condition run now (the figures draw them). False
        (``evaluate-agent`` without ``--figures``): ``logs`` is empty, and a resumed evaluation
        does not drive the headline condition's first episode again.

    Returns
    -------
    result : dict
        The JSON-ready table: ``conditions`` (a row per condition, with its ``classifier``),
        ``classifiers``, what each evaluated classifier was (its shipped name, checkpoint path,
        or factory's ``module:qualname``), and with noisy conditions ``noise_sources``, where each
        of their categories' noise came from (``demand`` or ``synthetic``).
    logs : dict
        Per condition run now, the log of its first episode (for the figures; with ``progress``,
        the first selected condition's first episode is driven again when the file held it);
        empty with ``first_logs=False``.
    """
    from agents.policies import load_policy

    if not isinstance(course, (str, os.PathLike)):  # segments: every condition's environment reads them
        course = list(course)
    if episodes < 1:
        raise ValueError("--episodes must be at least 1")
    if demand is not None and not Path(demand).is_dir():
        raise ValueError(f"--demand {str(demand)!r} is not a folder; point it at a DEMAND folder, or leave it out "
                         "for the synthetic stand-ins")
    what = {} if classifiers is None else describe_classifiers(classifiers)  # refused before any episode
    selected = select_conditions(grid, conditions, classifiers)
    noises = [c for c in NOISE_CATEGORIES if any(cond.noise == c for cond in selected)]
    # The categories the folder holds: the environment refuses a folder without its category (it would
    # be the stand-in silently), and a grid of them all takes the stand-ins of those it lacks, saying so.
    # The environments' own read-once bank: the folder is decoded here once, not again by them.
    held = (set(NoiseBank.create(np.random.default_rng(0), 1.0, demand, cache=True).real_categories)
            if demand is not None and noises else set())
    lacking = [c for c in noises if DEMAND_CATEGORIES[c] and c not in held] if demand is not None else []
    if demand is not None and not noises:  # --grid clean, or --conditions of clean ones: it went unused silently
        warnings.warn(f"--demand {demand} is not used: no condition selected mixes noise (grid {grid}"
                      f"{', --conditions' if conditions else ''}); select noisy conditions, or drop --demand",
                      stacklevel=2)
    if lacking:  # said before the first episode, not only in the JSON's noise_sources
        warnings.warn(f"DEMAND folder {demand} holds no recording of {', '.join(lacking)}: the conditions of "
                      f"{'it' if len(lacking) == 1 else 'them'} mix the synthetic stand-in (noise_sources in the "
                      "result says so); add the recordings, or leave those conditions out (--conditions)",
                      stacklevel=2)
    policy, obs_mode = load_policy(policy_spec)
    obs_kwargs = getattr(policy, "obs_kwargs", {})  # a saved model's n_audio_clips (its card's); the rules have none
    used = list(dict.fromkeys(c.classifier for c in selected))
    # Any callable is a factory (describe_classifiers refused the rest): one source shared by the conditions
    # would carry its state from one into the next, and a source given by mistake fails at its call with no clip.
    factories = {} if classifiers is None else {
        clf: classifiers[clf] for clf in used if not isinstance(classifiers[clf], (str, os.PathLike))}
    # Each factory's first source is made now: a broken factory fails before any episode, not hours in.
    ready = {clf: _new_belief_source(clf, f, what[clf]) for clf, f in factories.items()}
    table: dict[str, Any] = {}
    first: dict[str, EpisodeLog] = {}
    key: dict[str, Any] | None = None
    done: dict[str, Any] = {}
    if progress is not None:
        # The grid's classifiers, not only those of the conditions selected: runs over parts add to one file.
        key = _progress_key(policy_spec, obs_mode, episodes, seed, grid, course, demand,
                            {clf: what.get(clf, clf) for clf in (CLASSIFIERS if classifiers is None else classifiers)},
                            classifiers)
        done = read_progress(progress, key)
    for cond in selected:
        clf = cond.classifier
        if cond.name in done:  # finished by an earlier run of this evaluation
            table[cond.name] = done[cond.name]
            for _ in range(episodes if on_episode is not None else 0):
                on_episode()  # type: ignore[misc]
            continue
        source = ready.pop(clf) if clf in ready else None
        env = _condition_env(cond, classifiers, factories, what, course, obs_mode, obs_kwargs,
                             demand if cond.noise in held else None, source)
        try:
            metrics = []
            for e in range(episodes):
                try:
                    log = run_episode(env, policy, seed=seed + e)
                except (ValueError, RuntimeError) as err:  # a user's classifier's bad belief, say: where it happened
                    raise _episode_error(err, f"condition {cond.name} (classifier {clf}), episode {e + 1} of "
                                              f"{episodes} (course seed {seed + e})") from err
                metrics.append(log.metrics())
                if first_logs:
                    first.setdefault(cond.name, log)
                if on_episode is not None:
                    on_episode()
        finally:
            env.close()
        row: dict[str, Any] = {name: _mean([m[name] for m in metrics]) for name in metrics[0]}
        row.update(classifier=cond.classifier, noise=cond.noise, snr_db=cond.snr_db, microphone=cond.microphone,
                   returns=[m["return"] for m in metrics])
        table[cond.name] = row
        if progress is not None:
            done[cond.name] = row
            write_json(progress, {"format": PROGRESS_FORMAT, "evaluation": key, "conditions": done})
    headline = selected[0].name
    if first_logs and progress is not None and headline not in first:  # the figures draw its first episode: drive it again
        first[headline] = _first_episode(selected[0], classifiers, factories, what, course, obs_mode, obs_kwargs,
                                         demand if selected[0].noise in held else None,
                                         policy, seed)  # the grid's clean condition, unless --conditions left it out
    result = {"policy": policy_spec, "obs_mode": obs_mode, "episodes": episodes, "seed": seed, "grid": grid,
              "course": course, "demand": None if demand is None else str(demand),
              "classifiers": {clf: what.get(clf, clf) for clf in used},  # the shipped three: by name
              "mean_return": table[headline]["return"], "mean_return_condition": headline, "conditions": table,
              "machine": _machine()}
    if noises:
        result["noise_sources"] = {c: "demand" if c in held else "synthetic" for c in noises}
    return result, first


def _condition_env(cond: Condition, classifiers: Mapping[str, Any] | None, factories: Mapping[str, Any],
                   what: Mapping[str, str], course: Any, obs_mode: str, obs_kwargs: Mapping[str, Any],
                   demand: str | Path | None, source: Any = None) -> Any:
    """The environment of one condition, with a fresh belief source from a factory (or ``source``);
    ``demand``: the DEMAND folder of its noise (None: the stand-in)."""
    import gymnasium as gym

    from terrain_gym.envs import SPEED_ADAPT_ENV_ID

    clf = cond.classifier
    if clf in factories:
        belief_source = source if source is not None else _new_belief_source(clf, factories[clf], what[clf])
    else:
        belief_source = clf if classifiers is None else classifiers[clf]
    return gym.make(SPEED_ADAPT_ENV_ID, course=course, obs_mode=obs_mode, belief_source=belief_source,
                    noise=cond.noise, snr_db=cond.snr_db, microphone=cond.microphone,
                    demand=demand, **obs_kwargs)


def _first_episode(cond: Condition, classifiers: Mapping[str, Any] | None, factories: Mapping[str, Any],
                   what: Mapping[str, str], course: Any, obs_mode: str, obs_kwargs: Mapping[str, Any],
                   demand: str | Path | None, policy: Any, seed: int) -> EpisodeLog:
    env = _condition_env(cond, classifiers, factories, what, course, obs_mode, obs_kwargs, demand)
    try:
        return run_episode(env, policy, seed=seed)
    except (ValueError, RuntimeError) as err:  # a source that went bad since the run that finished the condition
        raise _episode_error(err, f"the figures' replay of condition {cond.name} (classifier {cond.classifier}), "
                                  f"episode 1 (course seed {seed})") from err
    finally:
        env.close()


def _episode_error(err: ValueError | RuntimeError, where: str) -> ValueError | RuntimeError:
    """``err`` of an episode the evaluation drives, of the same type, its message prefixed by ``where``
    and without the environment's "call reset()": the evaluation stops there and closes the environment."""
    # (imported already, by the environment)
    from terrain_gym.envs.speed_adapt import RESET_ADVICE, RESET_AGAIN_ADVICE

    message = f"{where}: {str(err).removesuffix(RESET_ADVICE).removesuffix(RESET_AGAIN_ADVICE)}"
    try:
        return type(err)(message)
    except Exception:  # noqa: BLE001 - a type wanting more than a message (UnicodeDecodeError)
        return (ValueError if isinstance(err, ValueError) else RuntimeError)(message)


PROGRESS_FORMAT = "terrain-gym-evaluate-agent-progress/1"


def _file_sha256(spec: Any) -> str | None:
    """The SHA-256 of ``spec`` when it names a file (a model, a checkpoint, a course), else None."""
    from terrain_gym.fileio import sha256_of

    if isinstance(spec, (str, os.PathLike)) and Path(spec).is_file():
        return sha256_of(Path(spec))
    return None


def _progress_key(policy_spec: str, obs_mode: str, episodes: int, seed: int, grid: str, course: Any,
                  demand: str | Path | None, classifiers: Mapping[str, str], given: Mapping[str, Any] | None
                  ) -> dict[str, Any]:
    """What an evaluation's rows depend on: files by content (a model retrained at the same
    path is another evaluation; a DEMAND folder's recordings too), the rest by value, and the
    machine and library versions (the same seeds give the same returns only on one machine and
    torch build: rows of two would mix in one table)."""
    from terrain_gym import __version__

    course_json = os.fspath(course) if isinstance(course, (str, os.PathLike)) else [_plain_segment(s) for s in course]
    return {
        "policy": policy_spec, "policy_sha256": _file_sha256(policy_spec), "obs_mode": obs_mode,
        "episodes": episodes, "seed": seed, "grid": grid, "course": course_json, "course_sha256": _file_sha256(course),
        "demand": None if demand is None else os.fspath(demand),
        "demand_sha256": None if demand is None else demand_checksums(demand), "classifiers": dict(classifiers),
        "classifier_sha256": {name: digest for name, value in (given or {}).items()
                              if (digest := _file_sha256(value)) is not None},
        "code_version": __version__,
        "machine": {k: v for k, v in _machine().items() if k != "cpu_count"},  # the cores do not move a return
    }


def _plain_segment(segment: Any) -> Any:
    """A course segment (a ``Segment``, a list or tuple of its parts) as JSON takes it."""
    if dataclasses.is_dataclass(segment) and not isinstance(segment, type):
        return list(dataclasses.astuple(segment))
    return [v if isinstance(v, (str, int, float)) else str(v) for v in segment] if isinstance(segment, (list, tuple)) \
        else str(segment)


def read_progress(path: str | Path, key: Mapping[str, Any]) -> dict[str, Any]:
    """The rows an earlier run of the evaluation ``key`` kept in ``path`` (none if it does not
    exist), or ``ValueError`` when it holds another evaluation's, naming what differs."""
    p = Path(path)
    if not p.exists():
        return {}
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
        if data.get("format") != PROGRESS_FORMAT:
            raise ValueError("not an evaluate-agent progress file")
        theirs, rows = data["evaluation"], data["conditions"]
        if not isinstance(rows, dict):
            raise ValueError("its conditions are not a table")  # noqa: TRY004 - caught just below
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
        raise ValueError(f"{p} is not a readable evaluate-agent progress file ({err}); delete it to start the "
                         "evaluation afresh") from None
    differ = [k for k in sorted(set(key) | set(theirs)) if key.get(k) != theirs.get(k)]
    if differ:
        raise ValueError(f"{p} holds the progress of another evaluation ({', '.join(differ)} differ); rerun with "
                         "its settings, or delete it (or give another --json) to start this one afresh")
    return {name: _nan_restored(row) for name, row in rows.items()}


def _nan_restored(row: Any) -> Any:
    """A progress row as it was before JSON: write_json writes a NaN (an unfinished episode's
    completion time, say) as null, and the table and means need the NaN back."""
    if not isinstance(row, dict):
        return row
    return {k: math.nan if v is None and k not in ROW_LABELS else v for k, v in row.items()}


ROW_LABELS = ("classifier", "noise", "snr_db", "microphone")
"""A result row's keys that name its condition (None is a value there: the clean condition's SNR)."""


def _machine() -> dict[str, Any]:
    """Where the figures were measured: the same seeds give the same returns on one machine and
    torch build, not across them (torch's float results differ by CPU; the closed loop grows them)."""
    import torch

    from terrain_gym import __version__
    from terrain_gym.bench import machine_info

    return {**machine_info(), "torch": torch.__version__, "terrain_gym": __version__}


TABLE_COLUMNS = (  # result key, heading (with its unit), scale, decimals; the JSON keeps fractions
    ("return", "return", 1.0, 3), ("completion_time_s", "time (s)", 1.0, 1), ("mean_speed_mps", "speed (m/s)", 1.0, 3),
    ("vibration_over_limit", "vib. over %", 100.0, 1), ("over_speed_limit", "zone over %", 100.0, 1),
    ("mean_slip_mps", "slip (m/s)", 1.0, 3), ("stuck", "stuck %", 100.0, 1), ("belief_accuracy", "belief %", 100.0, 1),
)


def format_table(result: dict[str, Any]) -> str:
    """The conditions' table as ``evaluate-agent`` prints it: shares as percentages (of the
    steps; ``stuck``: of the episodes), headings with their units (names were cut at 14)."""
    head = f"{'condition':34s}" + "".join(f"{heading:>13s}" for _, heading, _, _ in TABLE_COLUMNS)
    lines = [head, "-" * len(head)]
    for name, row in result["conditions"].items():
        lines.append(f"{name:34s}" + "".join(f"{scale * row[key]:13.{digits}f}" for key, _, scale, digits in TABLE_COLUMNS))
    return "\n".join(lines)


def classifier_styles(classifiers: Sequence[str]) -> dict[str, tuple[str, str]]:
    """Line style and marker of each classifier in the robustness figure: the shipped ones'
    (:data:`SHIPPED_STYLES`), the others' from :data:`OTHER_STYLES` in turn, cycling."""
    others = [c for c in classifiers if c not in CLASSIFIERS]
    return {c: SHIPPED_STYLES[CLASSIFIERS.index(c)] if c in CLASSIFIERS
            else OTHER_STYLES[others.index(c) % len(OTHER_STYLES)] for c in classifiers}


def robustness_figure(result: dict[str, Any], path: str | Path) -> dict[str, int]:
    """Return and belief accuracy per condition: the SNRs on a categorical axis after "clean",
    one line per noise category (colour) and classifier (line style and marker), and the phone
    microphone as unconnected points at the right; returns the curves and phone points drawn
    per panel.

    Every classifier of ``result["conditions"]`` is drawn (each row's ``classifier``, else the
    part of its name before ``/``), in the order of first appearance, with the styles of
    :func:`classifier_styles`; the legend names each one drawn."""
    from matplotlib.lines import Line2D

    from terrain_gym.plots import pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6), dpi=120)
    rows = result["conditions"]
    order = list(dict.fromkeys(row.get("classifier", name.split("/")[0]) for name, row in rows.items()))
    styles = classifier_styles(order)
    # Phone points side by side (two classifiers' can coincide): the shipped in their slots 0-2, the others after.
    others = [c for c in order if c not in CLASSIFIERS]
    slots = {c: CLASSIFIERS.index(c) if c in CLASSIFIERS else len(CLASSIFIERS) + others.index(c) for c in order}
    n_slots = len(CLASSIFIERS) + len(others)
    step = min(0.15, 0.75 / n_slots)  # all within the phone column (+-0.4)
    labels = ["clean", *(f"{snr:g} dB" for snr in SNRS_DB), "phone mic"]
    phone_x = len(labels) - 1
    drawn = {"curves": 0, "phone": 0}
    scale = {"return": 1.0, "belief_accuracy": 100.0}  # belief accuracy in % of the steps, as the table prints it
    used_classifiers, used_categories = set(), set()
    for clf, (style, marker) in styles.items():
        clean = rows.get(f"{clf}/clean")
        for k, cat in enumerate(NOISE_CATEGORIES):
            pts = [(1 + i, rows[f"{clf}/{cat}@{snr:g}dB"]) for i, snr in enumerate(SNRS_DB)
                   if f"{clf}/{cat}@{snr:g}dB" in rows]
            if not pts:
                continue
            for ax, key in zip(axes, ("return", "belief_accuracy")):
                ax.plot([x for x, _ in pts], [scale[key] * r[key] for _, r in pts], marker=marker, color=f"C{k}", markersize=4,
                        linestyle="none")
                joined = ([(0, clean)] if clean else []) + pts  # each curve starts at the clean point
                xs, ys = [x for x, _ in joined], [scale[key] * r[key] for _, r in joined]
                for i in range(len(xs) - 1):  # lines join neighbouring conditions only: none across an SNR not run
                    if xs[i + 1] - xs[i] == 1:
                        ax.plot(xs[i:i + 2], ys[i:i + 2], style, color=f"C{k}")
            drawn["curves"] += 1
            used_classifiers.add(clf)
            used_categories.add(cat)
        phone = rows.get(f"{clf}/clean/phone")
        if phone:
            for ax, key in zip(axes, ("return", "belief_accuracy")):
                ax.plot([phone_x + step * (slots[clf] - (n_slots - 1) / 2)], [scale[key] * phone[key]], marker=marker,
                        color="black", markersize=6, linestyle="none")
            drawn["phone"] += 1
            used_classifiers.add(clf)
    for clf, (_, marker) in styles.items():  # in black: no noise; every classifier's once anything else is drawn
        clean = rows.get(f"{clf}/clean")  # (a classifier run clean only is the others' reference)
        if clean and used_classifiers:
            for ax, key in zip(axes, ("return", "belief_accuracy")):
                ax.plot([0], [scale[key] * clean[key]], marker=marker, color="black", markersize=6, linestyle="none")
            used_classifiers.add(clf)
    for ax, label in zip(axes, ("mean return (reward summed over the episode)", "belief accuracy (% of steps)")):
        ax.set_xticks(range(len(labels)), labels)
        for x in (0.5, phone_x - 0.5):  # "clean" and the phone are no SNRs: set apart from the SNR axis
            ax.axvline(x, color="grey", lw=0.8)
        ax.set_xlim(-0.4, len(labels) - 0.6)
        ax.set_xlabel("condition (ambient noise at an SNR, or the phone microphone without noise)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    if used_classifiers:
        # Two keys: colour is the noise, line and marker the classifier (drawn black for the phone).
        # "best": where the fewest points lie (a fixed corner hid the clean column's).
        axes[0].legend(handles=[Line2D([], [], color=f"C{NOISE_CATEGORIES.index(c)}", lw=2, label=c)
                                for c in NOISE_CATEGORIES if c in used_categories]
                       + [Line2D([], [], color="black", lw=2, label="none (clean, phone)")],
                       title="noise", fontsize=7, title_fontsize=7, loc="best")
        axes[1].legend(handles=[Line2D([], [], color="black", linestyle=styles[c][0],  # type: ignore[arg-type]  # a named style
                                       marker=styles[c][1],
                                       label=f"{c} classifier") for c in order if c in used_classifiers],
                       handlelength=4, fontsize=7, loc="best")
    else:
        for ax in axes:
            ax.text(0.5, 0.5, "no noisy or phone conditions evaluated\n(use --grid quick or full,\nor name them in "
                    "--conditions)", ha="center", va="center", transform=ax.transAxes)
    episodes = result.get("episodes")
    fig.suptitle(f"closed-loop robustness of {result['policy']}"
                 + (f" (each point: the mean of {episodes} episode{'s' if episodes != 1 else ''})" if episodes else ""))
    save_figure(fig, path)
    return drawn


def write_agent_figures(result: dict[str, Any], logs: dict[str, EpisodeLog], folder: str | Path) -> list[Path]:
    from terrain_gym.envs.figures import belief_timeline, trajectory_map

    out = Path(folder)
    first_name = next(iter(result["conditions"]))
    log = logs[first_name]
    paths = [out / "trajectory.png", out / "belief_timeline.png", out / "robustness.png"]
    trajectory_map(log, paths[0], title=f"{result['policy']} on {log.course.name} ({first_name})")
    belief_timeline(log, paths[1], title=f"{result['policy']}: belief against the true terrain ({first_name})")
    robustness_figure(result, paths[2])
    return paths
