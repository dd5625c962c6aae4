"""Evaluating a classifier checkpoint on a generated dataset, clean and over the SNR grid.

The test split is used (the whole dataset when it has none); clips are classified from their
windows as in training. ``snr_grid`` corrupts the clips with each noise category at each SNR
of the paper's evaluation grid (tables 5 and 6: clean, 30, 20, 10, 0, -10 dB), mixing
digitally as the paper did.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from classifiers.checkpoint import load_checkpoint
from classifiers.metrics import confusion_of, metrics_from_confusion, predict_windows
from classifiers.shipped import SHIPPED_DATA, is_shipped, resolve_checkpoint
from classifiers.train import WindowSet
from terrain_gym import __version__
from terrain_gym.arguments import check_seed
from terrain_gym.dataset.episodes import assign_splits
from terrain_gym.dataset.shards import (
    DEFAULT_MIN_SPEED_MPS,
    check_min_speed,
    clip_samples_of,
    manifest_id,
    read_manifest,
)
from terrain_gym.fileio import sha256_of
from terrain_gym.terrains import TERRAIN_NAMES

SNR_GRID_DB: tuple[float, ...] = (30.0, 20.0, 10.0, 0.0, -10.0)
"""The paper's SNRs (tables 5 and 6), evaluated beside the clean condition."""


SPEED_BINS_MPS: tuple[float, ...] = (0.0, 0.1, 0.15, 0.3)
"""Lower edges of the ``by_speed`` groups, by the slowest clip of a window (m/s): under the
rolling speed (only windows that are not within one terrain; the first group holds everything
under 0.1 m/s, the stopped robot's slightly negative mean speeds included), where acoustic
model 0.2 faded the wheels in (0.10-0.15 m/s), slow, and the rest."""


def _mean_or_none(values: list[float | None]) -> float | None:
    """The mean of ``values``, or None where one is None (an accuracy over no window)."""
    known = [v for v in values if v is not None]
    return float(np.mean(known)) if len(known) == len(values) else None


def _percent(value: float | None, digits: int = 1) -> str:
    """An accuracy as a percentage, "-" for None (no window)."""
    return "-" if value is None else f"{100 * value:.{digits}f}"


def _confusions(data: WindowSet, predicted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Confusion matrices over all of ``data``'s windows and over its windows within one terrain
    (see :class:`~classifiers.train.WindowSet`)."""
    truth, inside = data.window_labels, data.within_terrain
    return confusion_of(truth, predicted), confusion_of(truth[inside], predicted[inside])


def accuracy_by_speed(data: WindowSet, predicted: np.ndarray) -> dict[str, dict[str, Any]]:
    """Accuracy of the windows grouped by their slowest clip (:data:`SPEED_BINS_MPS`), over all
    windows and over those within one terrain: ``{"0.1-0.15": {"n", "accuracy",
    "within_terrain_n", "within_terrain_accuracy"}, ...}`` (accuracy None for an empty group)."""
    right = data.window_labels == predicted
    edges = (*SPEED_BINS_MPS, np.inf)
    # Group g holds speeds in [edges[g], edges[g + 1]); the first is open below, so the groups
    # partition every window (a stopped robot's clip can average -0.0003 m/s).
    which = np.searchsorted(np.asarray(SPEED_BINS_MPS[1:]), data.slowest_mps, side="right")
    out: dict[str, dict[str, Any]] = {}
    for g, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        group = which == g
        row: dict[str, Any] = {}
        for prefix, mask in (("", group), ("within_terrain_", group & data.within_terrain)):
            row[prefix + "n"] = int(mask.sum())
            row[prefix + "accuracy"] = float(right[mask].mean()) if mask.any() else None
        out[f"{lo:g}-{hi:g}"] = row
    return out


def accuracy_by_trailing_clips(data: WindowSet, predicted: np.ndarray) -> dict[str, dict[str, Any]]:
    """Accuracy of the windows grouped by how many clips at their end are of their label's class
    (``WindowSet.trailing_clips``: ``"1"`` is a window whose last clip alone is on a new
    terrain, ``str(window)`` every window that does not cross a boundary, slow clips included):
    ``{"1": {"n", "accuracy"}, ...}``, the belief's switching delay after a patch boundary."""
    right = data.window_labels == predicted
    out: dict[str, dict[str, Any]] = {}
    for k in range(1, data.window + 1):
        mask = data.trailing_clips == k
        out[str(k)] = {"n": int(mask.sum()), "accuracy": float(right[mask].mean()) if mask.any() else None}
    return out


def snr_grid_corruptor(bank: Any, category: str, snr_db: float, seed: int = 0) -> Callable[[torch.Tensor], torch.Tensor]:
    """The SNR grid's corruption of clips ``(..., samples)``: each mixed at ``snr_db`` with a fresh
    segment of ``category`` from ``bank`` (:meth:`~terrain_gym.audio.noise.NoiseBank.evaluation`),
    the segments drawn from ``seed``, the category and the SNR."""
    from terrain_gym.audio.noise import NOISE_CATEGORIES, mix_at_snr

    rng = np.random.default_rng([seed, NOISE_CATEGORIES.index(category), int(snr_db) + 100])

    def corrupt(audio: torch.Tensor) -> torch.Tensor:
        flat = audio.reshape(-1, audio.shape[-1]).numpy()
        mixed = np.stack([mix_at_snr(c, bank.segment(category, len(c), rng), snr_db)[0] for c in flat])
        return torch.from_numpy(mixed.astype(np.float32)).reshape(audio.shape)

    return corrupt


def _episodes_seen_in_training(extra: dict[str, Any], shipped: bool, manifest: dict[str, Any],
                                split: str | None) -> list[int]:
    """The evaluated episodes that were training or validation episodes of the model's data.

    An episode's courses and locations depend only on the dataset's seed and the episode's
    index, while its split depends on the episode count too: a dataset of another size made with
    the training data's seed puts some of that data's training episodes in its test split."""
    info = SHIPPED_DATA if shipped and "data_seed" not in extra else extra
    seed, count = info.get("data_seed"), info.get("data_episodes")
    data_seed = manifest["parameters"].get("seed")
    if seed is None or count is None or data_seed is None or int(data_seed) != int(seed):
        return []
    held_out = {i for i, s in enumerate(assign_splits(int(count), int(seed))) if s == "test"}
    evaluated = [e["id"] for e in manifest["episodes"] if split is None or e["split"] == split]
    return sorted(int(i) for i in evaluated if int(i) < int(count) and int(i) not in held_out)


def evaluate_checkpoint(checkpoint: str | Path, data: str | Path, snr_grid: bool = False,
                        categories: tuple[str, ...] | None = None, seed: int = 0,
                        min_speed_mps: float = DEFAULT_MIN_SPEED_MPS, demand: str | Path | None = None) -> dict[str, Any]:
    """Metrics of ``checkpoint`` on the test split of ``data`` (all of it if no test split).

    The SNR grid mixes in the synthetic stand-ins, or the recordings of the DEMAND folder
    ``demand`` for the categories it holds (``noise_sources`` in the result says which).

    Clips slower than ``min_speed_mps`` are left out, as in training (faded out in the acoustic
    model, see :class:`~classifiers.train.TrainConfig`); how many is reported.
    """
    if demand is not None and not snr_grid:
        raise ValueError("--demand gives the noise of the SNR grid: add --snr-grid, or drop --demand")
    if categories is not None:
        from terrain_gym.audio.noise import NOISE_CATEGORIES

        if not snr_grid:
            raise ValueError("categories choose the noises of the SNR grid: pass snr_grid=True, or drop them")
        if isinstance(categories, str) or not set(categories) <= set(NOISE_CATEGORIES) or not categories:
            raise ValueError(f"categories must be a non-empty tuple of noise categories from: "
                             f"{', '.join(NOISE_CATEGORIES)}; got {categories!r}")
    check_seed(seed, "--seed")
    check_min_speed(min_speed_mps)
    path = resolve_checkpoint(checkpoint)
    loaded = load_checkpoint(path)
    manifest = read_manifest(data)
    data_clip = clip_samples_of(manifest)
    if data_clip != loaded.frontend.config.clip_samples:
        fe, data_ms = loaded.frontend.config, 1000.0 * data_clip / loaded.frontend.config.sample_rate
        raise ValueError(f"{checkpoint} classifies {fe.clip_ms:g} ms clips ({fe.clip_samples} samples); {data} holds "
                         f"{data_ms:g} ms clips ({data_clip} samples): evaluate it on data generated "
                         f"with --clip-ms {fe.clip_ms:g}, or train a model on these with train-classifier")
    present = sorted({e["split"] for e in manifest["episodes"]})  # the episodes', as the loader reads them
    split = "test" if "test" in present else None
    window = loaded.model.config.window if loaded.model.config.lstm else 1
    test = WindowSet(data, split, window, min_speed_mps)
    predicted = predict_windows(loaded.model, loaded.frontend, test)
    every, inside = _confusions(test, predicted)
    seen = _episodes_seen_in_training(loaded.meta["extra"], is_shipped(path), manifest, split)
    # What identifies this evaluation for a rerun: the checkpoint's and the data's content, the seed, the code.
    result: dict[str, Any] = {"checkpoint": str(checkpoint), "checkpoint_sha256": sha256_of(path),
                              "data": str(data), "data_manifest_id": manifest_id(data), "seed": seed,
                              "code_version": __version__, "split": split or "all",
                              "episodes_seen_in_training": seen,
                              # with no test split, every split's clips are evaluated: which ones
                              "splits_evaluated": ["test"] if split else present,
                              "min_speed_mps": min_speed_mps, "excluded_slow": test.excluded_slow,
                              **metrics_from_confusion(every),
                              # The paper's recordings were each made on one terrain: its windows never
                              # cross a boundary. These are the test windows that do not either.
                              "within_terrain": metrics_from_confusion(inside),
                              "by_speed": accuracy_by_speed(test, predicted),
                              "by_trailing_clips": accuracy_by_trailing_clips(test, predicted)}
    if snr_grid:
        from terrain_gym.audio.noise import NOISE_CATEGORIES, NoiseBank

        cats = categories or NOISE_CATEGORIES
        bank = NoiseBank.evaluation(seed, demand)
        result["noise_sources"] = {c: bank.sources[c] for c in cats}
        grid: dict[str, dict[str, float]] = {}
        grid_within: dict[str, dict[str, float]] = {}
        for cat in cats:
            grid[cat], grid_within[cat] = {}, {}
            for snr in SNR_GRID_DB:
                corrupt = snr_grid_corruptor(bank, cat, snr, seed)
                conf = _confusions(test, predict_windows(loaded.model, loaded.frontend, test, corrupt))
                grid[cat][f"{snr:g}"], grid_within[cat][f"{snr:g}"] = (metrics_from_confusion(c)["accuracy"] for c in conf)
            grid[cat]["clean"] = result["accuracy"]
            grid_within[cat]["clean"] = result["within_terrain"]["accuracy"]
        for suffix, table in (("", grid), ("_within_terrain", grid_within)):
            result["snr_grid" + suffix] = table
            result["snr_mean" + suffix] = {f"{snr:g}": _mean_or_none([table[c][f"{snr:g}"] for c in cats])
                                           for snr in SNR_GRID_DB}
            # The paper's last column (tables 5 and 6): each category's mean over the noisy SNRs, clean left out.
            result["snr_mean_by_category" + suffix] = {c: _mean_or_none([table[c][f"{snr:g}"] for snr in SNR_GRID_DB])
                                                       for c in cats}
    return result


def format_report(result: dict[str, Any], data: str | Path) -> str:
    """The text ``evaluate-classifier`` prints for an :func:`evaluate_checkpoint` result on ``data``:
    the metrics, notes on evaluated episodes that are not held out, per-class recall, accuracy by
    speed and after a boundary, and with the SNR grid the paper's tables."""
    lines: list[str] = []
    lines.append(f"accuracy {100 * result['accuracy']:.2f} %, macro precision {100 * result['macro_precision']:.2f} %, "
                 f"macro recall {100 * result['macro_recall']:.2f} % on {result['n']} windows ({result['split']}; "
                 f"{result['excluded_slow']} slower than {result['min_speed_mps']:g} m/s left out)")
    if result["episodes_seen_in_training"]:
        seen = result["episodes_seen_in_training"]
        were = "was a training or validation episode" if len(seen) == 1 else "were training or validation episodes"
        which = f"episode{'s' if len(seen) > 1 else ''} {', '.join(map(str, seen[:8]))}{', ...' if len(seen) > 8 else ''}"
        lines.append(f"note: {len(seen)} of the evaluated episodes of {data} ({which}) {were} of the model's data: the same "
                     "seed makes the same episodes, and their split depends on the episode count. These figures are not on "
                     "held-out locations; generate with another --seed for those")
    if result["split"] == "all" and set(result["splits_evaluated"]) & {"train", "val"}:
        lines.append(f"note: {data} has no test split, so all its clips were evaluated, those of its "
                     f"{' and '.join(s for s in result['splits_evaluated'] if s != 'test')} split too: not held-out "
                     "locations for a model trained on this data")
    inside = result["within_terrain"]
    if inside["n"]:
        lines.append(f"accuracy {100 * inside['accuracy']:.2f} % on the {inside['n']} windows within one terrain (the "
                     "paper's recordings: no boundary or slow clip inside the window)")
    else:  # it said "accuracy 0.00 % on the 0 windows", after two notes "Mean of empty slice"
        lines.append("no window lies within one terrain (all its clips pure, of one class and at --min-speed or faster), "
                     "so there is no within-terrain accuracy: the model's window is longer than every run of such clips here")
    for name, recall in result["per_class_recall"].items():
        lines.append(f"  {name:<18} recall {'-' if recall is None else f'{100 * recall:.1f} %'}")
    lines.append("by the slowest clip of the window (m/s): all windows / within one terrain")
    for group, row in result["by_speed"].items():
        cells = [f"{row[p + 'n']:>5} windows, "
                 + ("-" if row[p + "accuracy"] is None else f"{100 * row[p + 'accuracy']:.1f} %")
                 for p in ("", "within_terrain_")]
        lines.append(f"  {group:<10} {cells[0]:<24} {cells[1]}")
    trailing = result["by_trailing_clips"]
    if len(trailing) > 1:  # a one-clip model's windows all end "1 of 1": nothing to tell
        lines.append("by the clips at the window's end on its label's terrain (1: a patch boundary just crossed)")
        for k, row in trailing.items():
            lines.append(f"  {k} of {len(trailing)}     {row['n']:>5} windows, "
                         + ("-" if row["accuracy"] is None else f"{100 * row['accuracy']:.1f} %"))
    if "snr_mean" in result:
        lines.append("mean accuracy over categories: " + ", ".join(f"{k} dB {100 * v:.1f} %" for k, v in result["snr_mean"].items()))
        lines.append(snr_table_markdown(result))
        lines.append("windows within one terrain:")
        lines.append(snr_table_markdown(result, within_terrain=True))
    return "\n".join(lines)


def snr_table_markdown(result: dict[str, Any], within_terrain: bool = False) -> str:
    """The SNR grid as a markdown table (accuracy in %, one row per noise category, and the
    mean), over all test windows or (``within_terrain``) those of one terrain. As the paper's
    tables 5 and 6, the last column is a row's mean over the noisy SNRs (clean left out)."""
    suffix = "_within_terrain" if within_terrain else ""
    clean = result["within_terrain"]["accuracy"] if within_terrain else result["accuracy"]
    cols = ["clean"] + [f"{s:g}" for s in SNR_GRID_DB]
    lines = ["| noise | " + " | ".join(c if c == "clean" else f"{c} dB" for c in cols) + " | mean |",
             "|---|" + "---|" * (len(cols) + 1)]
    for cat, row in result["snr_grid" + suffix].items():
        noisy = _mean_or_none([row[c] for c in cols[1:]])
        lines.append(f"| {cat} | " + " | ".join(_percent(row[c]) for c in cols) + f" | {_percent(noisy)} |")
    mean = [clean] + [result["snr_mean" + suffix][c] for c in cols[1:]]
    lines.append("| **mean** | " + " | ".join(_percent(m) for m in mean) + f" | {_percent(_mean_or_none(mean[1:]))} |")
    return "\n".join(lines)


def write_figures(result: dict[str, Any], folder: str | Path) -> list[Path]:
    """Confusion matrix, per-class recall and (with an SNR grid) accuracy-vs-SNR curves as PNGs."""
    from terrain_gym.plots import pyplot, save_figure

    plt = pyplot()

    out = Path(folder)
    written: list[Path] = []

    def save(fig, name: str) -> None:  # noqa: ANN001
        written.append(out / name)
        save_figure(fig, written[-1])
    names = [n.replace("_", " ") for n in TERRAIN_NAMES]
    conf = np.array(result["confusion"], dtype=float)
    rows = conf.sum(axis=1)
    percent = 100 * conf / np.maximum(rows[:, None], 1)
    # Which model on which windows: the three shipped models' figures looked alike.
    what = (f"{Path(str(result.get('checkpoint', 'model'))).name} on {result.get('split', 'all')} windows of "
            f"{Path(str(result.get('data', 'data'))).name} (n = {result['n']:,})")
    fig, ax = plt.subplots(figsize=(7.5, 6.5), dpi=120)
    im = ax.imshow(percent, cmap="Blues", vmin=0, vmax=100)
    for i in range(len(names)):
        for j in range(len(names)):
            if conf[i, j]:  # "<1": a few windows, not none (an empty cell is none)
                cell = f"{percent[i, j]:.0f}" if percent[i, j] >= 0.5 else "<1"
                ax.text(j, i, cell, ha="center", va="center", fontsize=7,
                        color="white" if percent[i, j] > 50 else "black")
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(names)), [f"{n} ({int(r):,})" for n, r in zip(names, rows)], fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true (windows)")
    ax.set_title(f"confusion, accuracy {100 * result['accuracy']:.2f} %\n{what}", fontsize=9)
    fig.colorbar(im, ax=ax, shrink=0.8, label="% of the true class's windows")
    save(fig, "confusion_matrix.png")

    recall = [result["per_class_recall"][n] for n in TERRAIN_NAMES]
    fig, ax = plt.subplots(figsize=(7.5, 3.8), dpi=120)
    bars = ax.bar(names, [100 * (r or 0.0) for r in recall], color="#4477aa")
    for bar, r in zip(bars, recall):  # a class without windows has no recall: "n/a", not a 0 % bar
        ax.text(bar.get_x() + bar.get_width() / 2, 100 * (r or 0.0) + 1, "n/a" if r is None else f"{100 * r:.1f}",
                ha="center", va="bottom", fontsize=7, zorder=3,  # over the mean line, which struck them through
                bbox={"facecolor": "white", "edgecolor": "none", "pad": 0.6})
    known = [r for r in recall if r is not None]
    if known:
        ax.axhline(100 * np.mean(known), color="black", lw=0.8, ls="--", label=f"mean {100 * np.mean(known):.1f} %",
                   zorder=2)
        ax.legend(fontsize=7, loc="lower right", bbox_to_anchor=(1.0, 1.0), frameon=False)  # above the bars and labels
    ax.set_ylabel("recall (%)")
    ax.set_ylim(0, 108)
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right", rotation_mode="anchor", fontsize=8)
    ax.set_title(f"per-class recall\n{what}", fontsize=9, loc="left")
    save(fig, "per_class_recall.png")

    if "snr_grid" in result:
        from terrain_gym.audio.noise import NOISE_CATEGORIES

        fig, ax = plt.subplots(figsize=(7.5, 4.5), dpi=120)
        xs = ["clean"] + [f"{s:g}" for s in SNR_GRID_DB]
        # Colour and marker by the category, in its order: a result read back from JSON has its keys
        # sorted, and a subset of the categories shifted the rest, so a category changed colour
        # between two figures (the robustness figure's colours are the categories' too).
        for cat in sorted(result["snr_grid"], key=NOISE_CATEGORIES.index):
            k = NOISE_CATEGORIES.index(cat)
            ax.plot(range(len(xs)), [100 * result["snr_grid"][cat][x] for x in xs], marker="os^vDP*"[k], markersize=4,
                    color=f"C{k}", label=cat)
        means = [100 * result["accuracy"]] + [100 * result["snr_mean"][x] for x in xs[1:]]
        ax.plot(range(len(xs)), means, color="black", lw=2.0, label="mean of the categories")
        ax.axhline(100 / len(TERRAIN_NAMES), color="grey", lw=0.8, ls=":", label="chance (1 in 9)")
        # "clean" is no SNR (no noise mixed in, the same windows for every category): set apart from the SNR axis.
        ax.axvline(0.5, color="grey", lw=0.8)
        ax.set_xticks(range(len(xs)), [x if x == "clean" else f"{x} dB" for x in xs])
        ax.set_xlabel("signal-to-noise ratio of the mix")
        ax.set_ylabel("accuracy (%, all windows)")
        ax.set_ylim(0, 100)
        ax.legend(fontsize=7, ncol=2)
        ax.set_title(f"accuracy against SNR per noise category\n{what}", fontsize=9)
        save(fig, "snr_curves.png")
    else:  # an earlier run's curves into the same folder would pass for this checkpoint's
        (Path(folder) / "snr_curves.png").unlink(missing_ok=True)
    return written
