"""Episode figures: trajectory maps by speed and belief correctness, the belief timeline."""

from __future__ import annotations

import os

import numpy as np

from terrain_gym.envs.rollout import EpisodeLog
from terrain_gym.plots import (
    SPEED_SCALE_MPS,
    course_figure,
    draw_course,
    map_colorbar,
    map_key_axes,
    pyplot,
    save_figure,
)
from terrain_gym.terrains import TERRAIN_COLOURS, TERRAIN_NAMES

BELIEF_CORRECT_COLOURS = {"wrong": "#d55e00", "correct": "#0072b2"}
"""The belief-correctness map's colours: Okabe and Ito's vermilion and blue, which stay apart for
red-green colour-blind readers (matplotlib's red and green, before, were alike to them)."""


def trajectory_map(log: EpisodeLog, path: str | os.PathLike[str], title: str = "") -> None:
    """Course map twice: the path coloured by speed, and by belief correctness (paper fig. 14)."""
    from matplotlib.collections import LineCollection
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    fig, axes = course_figure(log.course, rows=2)
    xy = log.position_m
    segs = np.stack([xy[:-1], xy[1:]], axis=1) if len(xy) > 1 else np.zeros((0, 2, 2))
    wrong_right = (BELIEF_CORRECT_COLOURS["wrong"], BELIEF_CORRECT_COLOURS["correct"])
    for ax, values, cmap, label in (
        (axes[0], log.speed_mps, "viridis", "speed (m/s)"),
        (axes[1], log.belief_correct.astype(float), ListedColormap(wrong_right), "belief correct"),
    ):
        draw_course(ax, log.course)
        lc = LineCollection(segs, cmap=cmap, linewidth=3.0, capstyle="round")  # type: ignore[arg-type]  # the stub wants a sequence; an (n, 2, 2) array is documented
        lc.set_array(values[1:])  # a segment in the colour of the step it ends at
        ax.add_collection(lc)
        if label == "belief correct":  # yes or no: a legend, not a colour scale
            lc.set_clim(0.0, 1.0)
            key = map_key_axes(ax)
            key.axis("off")
            key.legend(handles=[Patch(color=c, label=n) for c, n in zip(wrong_right, ("wrong", "correct"))],
                       loc="center", ncol=2, fontsize=8, frameon=False)
        else:
            lc.set_clim(*SPEED_SCALE_MPS)
            map_colorbar(fig, lc, ax, label)
        if len(xy) == 1:  # no segment, so no path was drawn: the one position, as a dot in its colour
            ax.scatter(xy[:, 0], xy[:, 1], c=values, cmap=lc.get_cmap(), norm=lc.norm, s=30, zorder=3)
        ax.autoscale_view()
    axes[0].set_title(title or f"{log.course.name}: speed")
    acc = log.metrics()["belief_accuracy"]
    axes[1].set_title(f"belief arg-max correct on {100 * acc:.1f} % of steps")
    save_figure(fig, path)


def belief_timeline(log: EpisodeLog, path: str | os.PathLike[str], title: str = "") -> None:
    """Belief over time (stacked probabilities) above the true terrain, with speed."""
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(11, 6), dpi=120, sharex=True,
                             gridspec_kw={"height_ratios": [3, 0.6, 1.5]})
    t = log.time_s
    # One step: its values over the 0.2 s its "true" bar spans (a line through one point draws nothing).
    tt, at = (t[0] + np.array([-0.1, 0.1]), [0, 0]) if t.size == 1 else (t, slice(None))
    axes[0].stackplot(tt, log.belief[at].T, colors=TERRAIN_COLOURS, labels=[n.replace("_", " ") for n in TERRAIN_NAMES])
    axes[0].set_ylabel("belief")
    axes[0].set_ylim(0, 1)
    axes[0].legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7)
    truth_colours = np.array([TERRAIN_COLOURS[i] if i >= 0 else "#ffffff" for i in log.terrain_index])
    axes[1].bar(t, np.ones_like(t), width=np.gradient(t) if t.size > 1 else 0.2, color=truth_colours, align="center")
    axes[1].set_yticks([])
    axes[1].set_ylabel("true\n(white: off)" if (log.terrain_index < 0).any() else "true")  # off every patch
    axes[2].plot(tt, log.speed_mps[at], label="measured")
    axes[2].plot(tt, log.command_mps[at], "--", label="commanded")
    if log.speed_limit_mps is not None and np.isfinite(log.speed_limit_mps).any():  # the zones driven through
        # A wide pale band under the speeds: a dotted line on top was hidden where the robot drives at the limit.
        limit = log.speed_limit_mps[at]
        axes[2].plot(tt, np.where(np.isfinite(limit), limit, np.nan), color="tab:red",
                     lw=5.0, alpha=0.3, solid_capstyle="butt", zorder=1, label="speed zone limit")
    axes[2].set_ylabel("speed (m/s)")
    axes[2].set_xlabel("time (s)")
    axes[2].legend(fontsize=7)
    if t.size > 1:  # the episode's time, from its start: a margin's white read as no belief, and in "true" as off the course
        axes[2].set_xlim(min(0.0, t[0]), t[-1])
    axes[0].set_title(title or "belief timeline against the true terrain")
    save_figure(fig, path)
