"""Figures written by the CLI (matplotlib, headless Agg backend)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from terrain_gym.courses import Course
from terrain_gym.fileio import atomic_path
from terrain_gym.terrains import TERRAIN_COLOURS
from terrain_gym.trace import ContactTrace


def _pyplot():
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
        fig.tight_layout()
        with atomic_path(path, suffix=suffix or ".png") as tmp:
            fig.savefig(tmp, format=fmt)
    finally:
        _pyplot().close(fig)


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
        ax.text(cx, cy + 0.32 * h, p.terrain.replace("_", " "), ha="center", va="center", fontsize=6,
                rotation=90 if h > w else 0)
    ax.plot(course.path_xy[:, 0], course.path_xy[:, 1], "--", color="white", linewidth=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def trajectory_figure(course: Course, trace: ContactTrace, path: str | os.PathLike[str], title: str = "") -> None:
    """Write a PNG: course map with the trajectory coloured by measured speed."""
    plt = _pyplot()
    from matplotlib.collections import LineCollection

    fig, ax = plt.subplots(figsize=(10, 4.5), dpi=130)
    draw_course(ax, course)
    xy = trace.base_position_m[:, :2]
    speed = np.linalg.norm(trace.base_linear_velocity_mps[:, :2], axis=1)
    # Colour by speed averaged over ~0.1 s: the per-step velocity carries contact jitter.
    k = max(1, min(len(speed), 24))
    speed = np.convolve(speed, np.ones(k) / k, mode="same")
    if len(xy) > 1:
        segs = np.stack([xy[:-1], xy[1:]], axis=1)
        lc = LineCollection(segs, cmap="viridis", linewidth=2.5)
        lc.set_array(speed[1:])
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label="speed (m/s)", shrink=0.8)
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

    plt = _pyplot()
    names = list(clips)
    cols = 3
    rows = int(np.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.8 * rows), dpi=110, squeeze=False)
    for ax, name in zip(axes.ravel(), names):
        f, t, z = stft(clips[name], fs=sample_rate, window="hamming", nperseg=2048, noverlap=1024,
                       boundary=None, padded=False)
        db = 20 * np.log10(np.abs(z[:512]) + 1e-9)
        ax.pcolormesh(t, f[:512] / 1000, db, shading="auto", cmap="magma", vmin=db.max() - 80, vmax=db.max())
        ax.set_title(name.replace("_", " "), fontsize=9)
        ax.set_xlabel("time (s)", fontsize=8)
        ax.set_ylabel("frequency (kHz)", fontsize=8)
        ax.tick_params(labelsize=7)
    _save_grid(fig, axes, len(names), title, path)


def noise_spectra_figure(freq_hz: np.ndarray, robot_db: np.ndarray, noise_db: dict[str, np.ndarray],
                         band_snr: dict[str, list[float]], bands: tuple[tuple[float, float], ...],
                         path: str | os.PathLike[str], title: str = "") -> None:
    """Write a PNG with one panel per noise: its spectrum against the robot's, both scaled to
    unit power (so drawn at 0 dB SNR), the band SNRs written over their bands and the front
    end's 11 kHz limit dashed."""
    plt = _pyplot()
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
            ax.text(np.sqrt(max(lo, 20.0) * hi), 0.97, f"{snr:+.0f}", transform=ax.get_xaxis_transform(),
                    ha="center", va="top", fontsize=7)
        ax.axvline(11025.0, color="grey", lw=0.8, ls="--")  # the front end keeps the bins below
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("frequency (Hz)", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0, 0].set_ylabel("power (dB of the total)", fontsize=8)
    axes[0, 0].legend(fontsize=6, loc="lower left")
    _save_grid(fig, axes, len(names), title, path)
