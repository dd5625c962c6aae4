"""What a reader of the CLI's figures needs: keys that say what colours mean and stay apart for
colour-blind readers, axes that span the data, and no text cut off at the figure's edge."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.colors import same_color, to_rgb
from matplotlib.text import Text

from terrain_gym.courses import make_course
from terrain_gym.envs.rollout import EpisodeLog
from terrain_gym.terrains import TERRAIN_NAMES

# Machado, Oliveira and Fernandes (2009), severity 1, on linear RGB.
CVD = {"deuteranopia": np.array([[0.367322, 0.860646, -0.227968], [0.280085, 0.672501, 0.047413],
                                 [-0.011820, 0.042940, 0.968881]]),
       "protanopia": np.array([[0.152286, 1.052583, -0.204868], [0.114503, 0.786281, 0.099216],
                               [-0.003882, -0.048116, 1.051998]])}


def _lab(colour, cvd: str) -> np.ndarray:
    """CIELAB (D65) of ``colour`` as a reader with ``cvd`` sees it."""
    c = np.asarray(to_rgb(colour))
    linear = np.clip(CVD[cvd] @ np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4), 0, 1)
    xyz = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]]) @ linear
    f = np.cbrt(np.maximum(xyz / np.array([0.9505, 1.0, 1.089]), (6 / 29) ** 3))
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def test_the_colour_blind_check_finds_matplotlibs_red_and_green_alike():
    # The check itself: matplotlib's red and green (the belief map's before) are near-alike to a deuteranope.
    assert np.linalg.norm(_lab("#d62728", "deuteranopia") - _lab("#2ca02c", "deuteranopia")) < 15


def _texts_outside(fig) -> list[str]:
    """The visible texts of ``fig``, laid out as :func:`~terrain_gym.plots.save_figure` does, that
    reach past its edge (cut off in the file)."""
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    width, height = fig.bbox.width, fig.bbox.height
    ticks, drawn_ticks = set(), set()  # matplotlib keeps tick labels past the axis's ends, and draws none of them
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            lo, hi = sorted(axis.get_view_interval())
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                labels = {id(tick.label1), id(tick.label2)}
                ticks |= labels
                if lo - 1e-9 * (hi - lo) <= tick.get_loc() <= hi + 1e-9 * (hi - lo):
                    drawn_ticks |= labels
    outside = []
    for text in fig.findobj(Text):
        if not text.get_visible() or not text.get_text().strip() or (id(text) in ticks and id(text) not in drawn_ticks):
            continue
        box = text.get_window_extent(renderer)
        if box.x0 < -1 or box.y0 < -1 or box.x1 > width + 1 or box.y1 > height + 1:
            outside.append(text.get_text())
    return outside


@pytest.fixture
def kept(monkeypatch):
    """The figures the plot functions save, kept open for inspection (and still written)."""
    import terrain_gym.envs.figures as episode_figures
    from terrain_gym import plots

    figures = []
    save = plots.save_figure

    def keep(fig, path):
        figures.append(fig)
        assert _texts_outside(fig) == [], path
        save(fig, path)

    monkeypatch.setattr(plots, "save_figure", keep)
    monkeypatch.setattr(episode_figures, "save_figure", keep)
    return figures


def _episode(n: int = 200, wrong_every: int = 9, off_course_steps: int = 0) -> EpisodeLog:
    """A drive along ``all_terrains`` at its wood, linoleum and carpet zones' 0.5 m/s, its belief
    wrong on every ``wrong_every``-th step, its last ``off_course_steps`` past the course's end."""
    course = make_course("all_terrains")
    x = np.linspace(0.3, 26.8, n)
    x[n - off_course_steps:] += 5.0
    xy = np.column_stack([x, np.zeros(n)])
    terrain = course.terrain_at(xy)
    belief = np.zeros((n, len(TERRAIN_NAMES)))
    believed = np.where(np.arange(n) % wrong_every == 0, (terrain + 1) % len(TERRAIN_NAMES), np.maximum(terrain, 0))
    belief[np.arange(n), believed] = 1.0
    zones = {TERRAIN_NAMES.index(name) for name in ("wood", "linoleum", "carpet")}
    limit = np.array([0.5 if k in zones else np.inf for k in terrain])
    zeros = np.zeros(n)
    return EpisodeLog(course=course, position_m=xy, speed_mps=np.full(n, 0.5), command_mps=np.full(n, 0.5),
                      terrain_index=terrain, belief=belief, reward=zeros, reward_terms={}, vibration_mps2=zeros,
                      vibration_over_limit=zeros, over_speed_limit=zeros, slip_mps=zeros,
                      time_s=0.2 * np.arange(1, n + 1), finished=True, stuck=False, off_course=False,
                      truncated=False, speed_limit_mps=limit)


def test_the_belief_map_says_what_its_colours_mean_in_colours_colour_blind_readers_tell_apart(kept, tmp_path):
    from terrain_gym.envs.figures import BELIEF_CORRECT_COLOURS, trajectory_map

    log = _episode()
    trajectory_map(log, tmp_path / "t.png")
    fig = kept[-1]
    speed_ax, belief_ax = fig.axes[:2]
    key = next(ax for ax in fig.axes if ax.get_legend() is not None)
    legend = key.get_legend()
    named = {t.get_text(): tuple(h.get_facecolor()[:3]) for t, h in zip(legend.get_texts(), legend.legend_handles)}
    assert named == {n: to_rgb(c) for n, c in BELIEF_CORRECT_COLOURS.items()}
    # The path is drawn in the key's colours: wrong steps in "wrong"'s, the others in "correct"'s.
    (lc,) = belief_ax.collections
    drawn = {tuple(np.round(c[:3], 3)) for c in lc.to_rgba(lc.get_array())}
    assert drawn == {tuple(np.round(to_rgb(c), 3)) for c in BELIEF_CORRECT_COLOURS.values()}
    for cvd in CVD:
        wrong, right = (_lab(BELIEF_CORRECT_COLOURS[n], cvd) for n in ("wrong", "correct"))
        assert np.linalg.norm(wrong - right) > 40, cvd  # red and green, before: 7 for a deuteranope
    assert "green" not in belief_ax.get_title() and "%" in belief_ax.get_title()
    assert speed_ax.get_xlabel() == "x (m)" and speed_ax.get_ylabel() == "y (m)"
    assert any(ax.get_xlabel() == "speed (m/s)" for ax in fig.axes)  # the colour bar, labelled with its unit


def test_the_belief_timeline_spans_the_episode_and_shows_a_zone_limit_driven_at(kept, tmp_path):
    from terrain_gym.envs.figures import belief_timeline

    log = _episode(off_course_steps=5)
    belief_timeline(log, tmp_path / "b.png")
    belief_ax, truth_ax, speed_ax = kept[-1].axes
    # The episode's time, from its start: a margin's white read as no belief, and in "true" as off the course.
    assert belief_ax.get_xlim() == pytest.approx((0.0, log.time_s[-1]))
    assert truth_ax.get_ylabel() == "true\n(white: off)"  # the white of the steps off every patch, said
    # The robot drives at the zone's limit: the limit lies beneath the speeds, wider than they are.
    lines = {line.get_label(): line for line in speed_ax.get_lines()}
    zone, measured = lines["speed zone limit"], lines["measured"]
    assert zone.get_zorder() < measured.get_zorder() and zone.get_linewidth() > 2 * measured.get_linewidth()
    assert [t.get_text() for t in speed_ax.get_legend().get_texts()] == ["measured", "commanded", "speed zone limit"]
    belief_timeline(_episode(), tmp_path / "b.png")
    assert kept[-1].axes[1].get_ylabel() == "true"


def _classifier_result(snr_grid: bool = True) -> dict:
    """An evaluation result as :func:`classifiers.evaluate.evaluate_checkpoint` makes it: paving has
    no window (its recall None), the others are mostly right."""
    from classifiers.evaluate import SNR_GRID_DB
    from classifiers.metrics import metrics_from_confusion

    k = len(TERRAIN_NAMES)
    confusion = 20 * np.eye(k, dtype=int) + np.roll(np.eye(k, dtype=int), 1, axis=1)
    confusion[TERRAIN_NAMES.index("paving")] = 0
    result = {"checkpoint": "clean", "data": "/tmp/ds", "split": "test", **metrics_from_confusion(confusion)}
    if snr_grid:
        noisy = {f"{s:g}": 0.9 - 0.2 * i for i, s in enumerate(SNR_GRID_DB)}
        result["snr_grid"] = {cat: {"clean": result["accuracy"], **noisy} for cat in ("street", "white")}  # JSON's order
        result["snr_mean"] = noisy
    return result


def test_the_classifier_figures_state_their_normalisation_and_set_clean_apart(kept, tmp_path):
    from classifiers.evaluate import write_figures

    paths = write_figures(_classifier_result(), tmp_path)
    assert [p.name for p in paths] == ["confusion_matrix.png", "per_class_recall.png", "snr_curves.png"]
    confusion, recall, snr = kept[-3:]
    assert confusion.axes[1].get_ylabel() == "% of the true class's windows"  # row-normalised, said
    assert "paving (0)" in [t.get_text() for t in confusion.axes[0].get_yticklabels()]
    assert "n/a" in [t.get_text() for t in recall.axes[0].texts]  # no window: no recall, not a 0 % bar
    (ax,) = snr.axes
    assert [t.get_text() for t in ax.get_xticklabels()][:2] == ["clean", "30 dB"]
    assert ax.get_ylabel() == "accuracy (%, all windows)"
    # A category's colour and marker are its own, as in the robustness figure, whatever the result's order.
    lines = {line.get_label(): line for line in ax.get_lines()}
    assert same_color(lines["white"].get_color(), "C0") and same_color(lines["street"].get_color(), "C5")
    assert lines["white"].get_marker() != lines["street"].get_marker()
    assert [t.get_text() for t in ax.get_legend().get_texts()][:2] == ["white", "street"]
    # "clean" is no SNR: a separator between it and the SNR axis.
    assert any(tuple(line.get_xdata()) == (0.5, 0.5) for line in ax.get_lines())


def test_the_robustness_figure_gives_belief_accuracy_in_percent_and_sets_clean_and_phone_apart(kept, tmp_path):
    from agents.evaluate import robustness_figure

    row = {"return": 1.0, "belief_accuracy": 0.9}
    conditions = {f"clean/{what}": row for what in ("clean", "street@0dB", "street@-10dB", "clean/phone")}
    robustness_figure({"policy": "ppo", "episodes": 1, "conditions": conditions}, tmp_path / "r.png")
    ret, belief = kept[-1].axes
    assert belief.get_ylabel() == "belief accuracy (% of steps)"
    assert {y for line in belief.get_lines() if line.get_color() != "grey" for y in line.get_ydata()} == {90.0}
    assert {y for line in ret.get_lines() if line.get_color() != "grey" for y in line.get_ydata()} == {1.0}
    separators = sorted(line.get_xdata()[0] for line in belief.get_lines() if line.get_color() == "grey")
    assert separators == [0.5, 4.5]  # after "clean", before "phone mic"


def test_a_one_step_episode_is_drawn_not_left_blank(kept, tmp_path):
    # A line through one point draws nothing: its maps showed no path, its timeline no belief or speed.
    from matplotlib.collections import PathCollection

    from terrain_gym.envs.figures import BELIEF_CORRECT_COLOURS, belief_timeline, trajectory_map

    log = _episode(n=1, wrong_every=1)
    trajectory_map(log, tmp_path / "t.png")
    speed_ax, belief_ax = kept[-1].axes[:2]
    for ax in (speed_ax, belief_ax):
        (dot,) = [c for c in ax.collections if isinstance(c, PathCollection)]
        assert np.allclose(dot.get_offsets(), log.position_m)
    assert same_color(belief_ax.collections[-1].get_facecolor()[0], BELIEF_CORRECT_COLOURS["wrong"])
    belief_timeline(log, tmp_path / "b.png")
    belief_ax, _, speed_ax = kept[-1].axes
    filled = [c for c in belief_ax.collections if c.get_paths() and np.ptp(c.get_paths()[0].vertices[:, 0]) > 0]
    assert len(filled) == len(TERRAIN_NAMES)  # each class's band spans the step's 0.2 s
    assert all(np.ptp(line.get_xdata()) == pytest.approx(0.2) for line in speed_ax.get_lines())
