"""``terrain-gym evaluate-agent``: closed-loop evaluation over noise, microphone and classifier."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from classifiers.shipped import SHIPPED
from terrain_gym.audio.noise import NOISE_CATEGORIES
from terrain_gym.envs.rollout import EpisodeLog, run_episode

SNRS_DB = (20.0, 10.0, 0.0, -10.0)
CLASSIFIERS = tuple(SHIPPED)  # clean, noise-aware, mic-robust
EVAL_SEED = 100_000  # evaluation courses come from seeds no training run draws (held-out courses)


@dataclass(frozen=True)
class Condition:
    """One closed-loop condition: ambient noise, microphone and classifier."""

    classifier: str = "clean"
    noise: str = "none"
    snr_db: float | None = None
    microphone: str = "shotgun"

    def __post_init__(self) -> None:
        if self.noise != "none" and not (isinstance(self.snr_db, (int, float)) and math.isfinite(self.snr_db)):
            raise ValueError(f"Condition(noise={self.noise!r}) needs a finite snr_db in dB, got {self.snr_db!r}")

    @property
    def name(self) -> str:
        what = "clean" if self.noise == "none" else f"{self.noise}@{self.snr_db:g}dB"
        mic = "" if self.microphone == "shotgun" else f"/{self.microphone}"
        return f"{self.classifier}/{what}{mic}"


def condition_grid(grid: str = "full") -> list[Condition]:
    """``full``: clean, 7 categories x 20/10/0/-10 dB, the phone mic, for each shipped classifier;
    ``quick``: clean, street at 0 dB and the phone mic for each; ``clean``: the clean condition."""
    if grid == "clean":
        return [Condition()]
    conds = []
    for clf in CLASSIFIERS:
        conds.append(Condition(clf))
        if grid == "full":
            conds += [Condition(clf, cat, snr) for cat in NOISE_CATEGORIES for snr in SNRS_DB]
        elif grid == "quick":
            conds.append(Condition(clf, "street", 0.0))
        else:
            raise ValueError(f"unknown --grid {grid!r}; choose full, quick or clean")
        conds.append(Condition(clf, microphone="phone"))
    return conds


def select_conditions(grid: str, names: Sequence[str] | None = None) -> list[Condition]:
    """The grid's conditions, or only those named (in the grid's order)."""
    conds = condition_grid(grid)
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


def evaluate_agent(
    policy_spec: str,
    episodes: int = 5,
    seed: int = EVAL_SEED,
    grid: str = "full",
    course: str = "random",
    on_episode: Callable[[], None] | None = None,
    conditions: Sequence[str] | None = None,
    demand: str | Path | None = None,
) -> tuple[dict[str, Any], dict[str, EpisodeLog]]:
    """Evaluate a policy over the condition grid; return the JSON-ready table and, per condition,
    the log of its first episode (for the figures). ``conditions`` keeps only the grid's
    conditions of those names (e.g. ``noise-aware/street@0dB``); ``demand``, a DEMAND folder,
    gives the noisy conditions its recordings instead of the synthetic stand-ins."""
    import gymnasium as gym

    from agents.policies import load_policy
    from terrain_gym.envs import SPEED_ADAPT_ENV_ID

    if episodes < 1:
        raise ValueError("--episodes must be at least 1")
    if demand is not None and not Path(demand).is_dir():
        raise ValueError(f"--demand {str(demand)!r} is not a folder; point it at a DEMAND folder, or leave it out "
                         "for the synthetic stand-ins")
    selected = select_conditions(grid, conditions)
    policy, obs_mode = load_policy(policy_spec)
    obs_kwargs = getattr(policy, "obs_kwargs", {})  # a saved model's n_audio_clips (its card's); the rules have none
    table: dict[str, Any] = {}
    first: dict[str, EpisodeLog] = {}
    for cond in selected:
        env = gym.make(SPEED_ADAPT_ENV_ID, course=course, obs_mode=obs_mode, belief_source=cond.classifier, noise=cond.noise,
                       snr_db=cond.snr_db, microphone=cond.microphone,
                       demand=None if cond.noise == "none" else demand, **obs_kwargs)
        try:
            metrics = []
            for e in range(episodes):
                log = run_episode(env, policy, seed=seed + e)
                metrics.append(log.metrics())
                first.setdefault(cond.name, log)
                if on_episode is not None:
                    on_episode()
        finally:
            env.close()
        row = {key: _mean([m[key] for m in metrics]) for key in metrics[0]}
        row.update(classifier=cond.classifier, noise=cond.noise, snr_db=cond.snr_db, microphone=cond.microphone,
                   returns=[m["return"] for m in metrics])
        table[cond.name] = row
    headline = selected[0].name  # the grid's clean condition, unless --conditions left it out
    result = {"policy": policy_spec, "obs_mode": obs_mode, "episodes": episodes, "seed": seed, "grid": grid,
              "course": course, "demand": None if demand is None else str(demand),
              "mean_return": table[headline]["return"], "mean_return_condition": headline, "conditions": table}
    return result, first


def format_table(result: dict[str, Any]) -> str:
    cols = ("return", "completion_time_s", "mean_speed_mps", "vibration_over_limit", "over_speed_limit",
            "mean_slip_mps", "stuck", "belief_accuracy")
    head = f"{'condition':34s}" + "".join(f"{c[:14]:>15s}" for c in cols)
    lines = [head, "-" * len(head)]
    for name, row in result["conditions"].items():
        lines.append(f"{name:34s}" + "".join(f"{row[c]:15.3f}" for c in cols))
    return "\n".join(lines)


def robustness_figure(result: dict[str, Any], path: str | Path) -> dict[str, int]:
    """Return and belief accuracy per condition: the SNRs on a categorical axis after "clean",
    one line per noise category (colour) and classifier (line style and marker), and the phone
    microphone as unconnected points at the right; returns the curves and phone points drawn
    per panel."""
    from matplotlib.lines import Line2D

    from terrain_gym.plots import _pyplot, save_figure

    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6), dpi=120)
    rows = result["conditions"]
    styles = dict(zip(CLASSIFIERS, (("-", "o"), ("--", "s"), (":", "^"))))
    labels = ["clean", *(f"{snr:g} dB" for snr in SNRS_DB), "phone mic"]
    phone_x = len(labels) - 1
    drawn = {"curves": 0, "phone": 0}
    used_classifiers, used_categories = set(), set()
    for j, (clf, (style, marker)) in enumerate(styles.items()):
        clean = rows.get(f"{clf}/clean")
        for k, cat in enumerate(NOISE_CATEGORIES):
            pts = [(1 + i, rows[f"{clf}/{cat}@{snr:g}dB"]) for i, snr in enumerate(SNRS_DB)
                   if f"{clf}/{cat}@{snr:g}dB" in rows]
            if not pts:
                continue
            pts = ([(0, clean)] if clean else []) + pts
            for ax, key in zip(axes, ("return", "belief_accuracy")):
                xs, ys = [x for x, _ in pts], [r[key] for _, r in pts]
                ax.plot(xs, ys, marker=marker, color=f"C{k}", markersize=4, linestyle="none")
                for i in range(len(xs) - 1):  # lines join neighbouring conditions only: none across an SNR not run
                    if xs[i + 1] - xs[i] == 1:
                        ax.plot(xs[i:i + 2], ys[i:i + 2], style, color=f"C{k}")
            drawn["curves"] += 1
            used_classifiers.add(clf)
            used_categories.add(cat)
        phone = rows.get(f"{clf}/clean/phone")
        if phone:
            for ax, key in zip(axes, ("return", "belief_accuracy")):
                ax.plot([phone_x + 0.15 * (j - 1)], [phone[key]], marker=marker, color="black", markersize=6,
                        linestyle="none")  # side by side: two classifiers' phone points can coincide
            drawn["phone"] += 1
            used_classifiers.add(clf)
    for ax, label in zip(axes, ("mean return", "belief accuracy")):
        ax.set_xticks(range(len(labels)), labels)
        ax.set_xlim(-0.4, len(labels) - 0.6)
        ax.set_xlabel("condition (ambient noise at an SNR, or the phone microphone without noise)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    if used_classifiers:
        # Two keys: colour is the noise, line and marker the classifier (drawn black for the phone).
        axes[0].legend(handles=[Line2D([], [], color=f"C{NOISE_CATEGORIES.index(c)}", lw=2, label=c)
                                for c in NOISE_CATEGORIES if c in used_categories], title="noise", fontsize=7, title_fontsize=7,
                       loc="lower left")
        axes[1].legend(handles=[Line2D([], [], color="black", linestyle=styles[c][0], marker=styles[c][1],
                                       label=f"{c} classifier") for c in CLASSIFIERS if c in used_classifiers],
                       handlelength=4, fontsize=7, loc="lower left")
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
