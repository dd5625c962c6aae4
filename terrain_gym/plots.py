"""Figures written by the CLI (matplotlib, headless Agg backend)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from terrain_gym.courses import Course
from terrain_gym.fileio import atomic_path
from terrain_gym.terrains import TERRAIN_COLOURS
from terrain_gym.trace import ContactTrace


def pyplot():
    """``matplotlib.pyplot`` on the file-only Agg backend (figures are written, never shown)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | os.PathLike[str]) -> None:
    """Lay ``fig`` out, write it atomically in the format its suffix names (PNG without one; a
    ``.pdf`` gets a PDF, not PNG bytes) and close it, also when writing fails."""
    try:
        suffix = Path(path).suffix.lower()
        fmt = suffix[1:] or "png"
        supported = fig.canvas.get_supported_filetypes()
        if fmt not in supported:
            raise ValueError(f"cannot write a figure as {suffix!r} ({path}); use one of: "
                             f"{', '.join('.' + k for k in sorted(supported))}")
        if fig.get_layout_engine() is None:  # a figure made with layout="constrained" lays itself out
            fig.tight_layout()
        with atomic_path(path, suffix=suffix or ".png") as tmp:
            fig.savefig(tmp, format=fmt)
    finally:
        pyplot().close(fig)


def _save_grid(fig, axes, used: int, title: str, path: str | os.PathLike[str]) -> None:
    """:func:`save_figure` for a grid of panels: the panels after the first ``used`` hidden, ``title`` on top."""
    for ax in axes.ravel()[used:]:
        ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    save_figure(fig, path)


def draw_course(ax, course: Course) -> None:
    """Draw the course's patches as coloured rectangles with their terrain names."""
    from matplotlib.patches import Rectangle

    for p in course.patches:
        w, h = p.size_xy
        ax.add_patch(Rectangle((p.x_min, p.y_min), w, h, facecolor=TERRAIN_COLOURS[p.terrain_index],
                               alpha=0.45, edgecolor="white", linewidth=1.0))
        cx, cy = p.center_xy
        name = p.terrain.replace("_", " ").replace("grass medium high", "grass\nmedium high")
        # Beside the path (which runs along the patch's middle), inside the patch.
        at = (cx + 0.3 * w, cy) if h > w else (cx, cy + 0.3 * h)
        ax.text(*at, name, ha="center", va="center", fontsize=6, rotation=90 if h > w else 0, linespacing=0.9)
    ax.plot(course.path_xy[:, 0], course.path_xy[:, 1], "--", color="white", linewidth=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def course_figure(course: Course, rows: int = 1, dpi: int = 120):
    """A figure of ``rows`` course maps stacked, sized to the course's shape: a straight course
    (30 x 1.6 m) is a wide strip, so a fixed figure left most of it blank. Returns ``fig, axes``."""
    plt = pyplot()
    lo = np.min([[p.x_min, p.y_min] for p in course.patches], axis=0)
    hi = np.max([[p.x_max, p.y_max] for p in course.patches], axis=0)
    dx, dy = np.maximum(hi - lo, 0.1)
    width = 14.0 if dx > 8 * dy else 10.0  # long strips get more inches, so their patches stay legible
    map_in = float(np.clip(0.85 * width * dy / dx, 0.9, 6.0))  # the map's height at equal aspect
    fig, axes = plt.subplots(rows, 1, figsize=(width, rows * (map_in + 1.5)), dpi=dpi, squeeze=False)
    return fig, axes[:, 0]


def map_key_axes(ax):
    """An axes 0.12 inch tall, 0.5 inch below a course map and as wide as it, for its colour bar
    or legend (a colour bar beside a 30 x 1.6 m strip was many times taller than the map)."""
    from mpl_toolkits.axes_grid1 import make_axes_locatable

    return make_axes_locatable(ax).append_axes("bottom", size=0.12, pad=0.5)


SPEED_SCALE_MPS = (0.0, 1.2)
"""The colour scale of every map coloured by speed: standstill to the P3-DX's top speed, so maps
compare by colour (each spanned its own run's speeds: a constant 0.6 m/s drive's dips showed dark)."""


def map_colorbar(fig, mappable, ax, label: str) -> None:
    """A horizontal colour bar under a course map (:func:`map_key_axes`)."""
    fig.colorbar(mappable, cax=map_key_axes(ax), label=label, orientation="horizontal")


def trajectory_figure(course: Course, trace: ContactTrace, path: str | os.PathLike[str], title: str = "") -> None:
    """Write the course map with the trajectory coloured by measured speed, in the format the
    suffix of ``path`` names (PNG without one)."""
    from matplotlib.collections import LineCollection

    if len(trace) == 0:  # numpy's "a cannot be empty", with the figure left open
        raise ValueError("trajectory_figure needs a trace of at least one step; this one is empty (drained "
                         "already, or nothing was stepped since the last drain_trace)")

    fig, (ax,) = course_figure(course, dpi=130)
    draw_course(ax, course)
    xy = trace.base_position_m[:, :2]
    speed = np.linalg.norm(trace.base_linear_velocity_mps[:, :2], axis=1)
    # Colour by speed averaged over ~0.1 s: the per-step velocity carries contact jitter.
    k = max(1, min(len(speed), 24))
    speed = np.convolve(speed, np.ones(k) / k, mode="same")
    if len(xy) > 1:
        segs = np.stack([xy[:-1], xy[1:]], axis=1)
        lc = LineCollection(segs, cmap="viridis", linewidth=2.5, capstyle="round")  # type: ignore[arg-type]  # the stub wants a sequence; an (n, 2, 2) array is documented
        lc.set_array(speed[1:])
        lc.set_clim(*SPEED_SCALE_MPS)
        ax.add_collection(lc)
        map_colorbar(fig, lc, ax, "speed (m/s)")
    ax.autoscale_view()
    ax.set_title(title or f"{course.name}: trajectory coloured by speed")
    save_figure(fig, path)


def spectrogram_figure(clips: dict[str, np.ndarray], path: str | os.PathLike[str], sample_rate: int,
                       title: str = "") -> None:
    """Write a PNG grid of log spectrograms, one panel per named clip (like the paper's fig. 5).

    Front end as in the paper (section 3.1): Hamming window of 2048 samples, 50 % overlap,
    ``20 log10 |X|``, the lower 512 of 1024 bins (0 to 11 kHz at 44.1 kHz).
    """
    from scipy.signal import stft

    plt = pyplot()
    names = list(clips)
    cols = 3
    rows = int(np.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.4 * cols, 2.8 * rows), dpi=110, squeeze=False, sharex=True,
                             sharey=True, layout="constrained")
    spectra = {}
    for name in names:
        f, t, z = stft(clips[name], fs=sample_rate, window="hamming", nperseg=2048, noverlap=1024,
                       boundary=None, padded=False)
        spectra[name] = (t, f[:512] / 1000, 20 * np.log10(np.abs(z[:512]) + 1e-9))
    # One colour scale for all panels, so that their loudness compares (each to its own peak
    # made a quiet floor look as loud as cobble).
    top = max(db.max() for _, _, db in spectra.values())
    image = None
    for k, (ax, name) in enumerate(zip(axes.ravel(), names)):
        t, f_khz, db = spectra[name]
        image = ax.pcolormesh(t, f_khz, db, shading="auto", cmap="magma", vmin=top - 80, vmax=top)
        ax.set_title(name.replace("_", " "), fontsize=9)
        if k + cols >= len(names):  # no panel below it
            ax.set_xlabel("time (s)", fontsize=8)
        if k % cols == 0:
            ax.set_ylabel("frequency (kHz)", fontsize=8)
        ax.tick_params(labelsize=7)
    if image is not None:
        fig.colorbar(image, ax=axes, shrink=0.6, label="|X| (dB, 2048-sample frames; one scale for all panels)")
    _save_grid(fig, axes, len(names), title, path)


def noise_spectra_figure(freq_hz: np.ndarray, robot_db: np.ndarray, noise_db: dict[str, np.ndarray],
                         band_snr: dict[str, list[float]], bands: tuple[tuple[float, float], ...],
                         path: str | os.PathLike[str], title: str = "") -> None:
    """Write a PNG with one panel per noise: its spectrum against the robot's, both scaled to
    unit power (so drawn at 0 dB SNR), the band SNRs written over their bands and the front
    end's 11 kHz limit dashed."""
    plt = pyplot()
    names = list(noise_db)
    cols = 4
    rows = int(np.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.8 * rows), dpi=110, squeeze=False, sharey=True)
    keep = freq_hz >= 20.0
    for ax, name in zip(axes.ravel(), names):
        ax.semilogx(freq_hz[keep], robot_db[keep], color="black", lw=1.0, label="robot (mean of terrains)")
        ax.semilogx(freq_hz[keep], noise_db[name][keep], color="tab:red", lw=1.0, label="noise at 0 dB SNR")
        for (lo, hi), snr in zip(bands, band_snr[name]):
            ax.axvspan(max(lo, 20.0), hi, color="tab:blue" if snr >= 0 else "tab:orange", alpha=0.08)
            # Whole dB, but a tenth within half a dB of 0: -0.45 was printed "+0" on an orange (negative) band.
            said = f"{snr:+.1f}" if abs(snr) < 0.5 else f"{round(snr):+d}"
            ax.text(np.sqrt(max(lo, 20.0) * hi), 0.97, said, transform=ax.get_xaxis_transform(),
                    ha="center", va="top", fontsize=7)
        ax.axvline(11025.0, color="grey", lw=0.8, ls="--")  # the front end keeps the bins below
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("frequency (Hz)", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel("power (dB of the total)", fontsize=8)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = axes[0, 0].get_legend_handles_labels()[0] + [
        Patch(color="tab:blue", alpha=0.25, label="band SNR >= 0 dB (number: the band's SNR, dB)"),
        Patch(color="tab:orange", alpha=0.25, label="band SNR < 0 dB"),
        Line2D([], [], color="grey", lw=0.8, ls="--", label="11 kHz: the classifier's front end keeps below"),
    ]
    axes[0, 0].legend(handles=handles, fontsize=6, loc="lower left")
    _save_grid(fig, axes, len(names), title, path)
