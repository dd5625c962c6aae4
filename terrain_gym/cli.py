"""The ``terrain-gym`` command line.

Each subcommand is a small function; library errors (``ValueError``, ``OSError``, ...) become
a one-line ``terrain-gym: error: ...`` message and exit code 2 (bad input, a missing input file
included) or 1 (other failure: an unwritable output, a full disk).
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

from terrain_gym.arguments import DEMAND_HELP, SOURCES_HELP, ArgumentParser, seed_arg
from terrain_gym.audio import SOURCES  # a constant of the light package module, not the audio code
from terrain_gym.courses import COURSE_WIDTH_M
from terrain_gym.dataset.shards import DEFAULT_MIN_SPEED_MPS  # numpy and the package's file helpers only
from terrain_gym.fileio import check_writable_file, check_writable_folder, interrupts_deferred, no_empty_folders_left

if TYPE_CHECKING:  # the commands import their modules lazily, so that --help stays fast
    from classifiers.train import TrainConfig
    from terrain_gym.audio.clips import TerrainClip
    from terrain_gym.dataset.generator import GenerateParams



def _cmd_drive(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from terrain_gym.courses import check_course_width, make_course
    from terrain_gym.drive import drive_course, format_stats_table, left_out_terrains, terrain_stats
    from terrain_gym.fileio import write_json
    from terrain_gym.plots import trajectory_figure

    from terrain_gym.simulator import check_arriving_speed, check_drivable

    check_arriving_speed(args.speed, "a drive")
    course = make_course(args.course, seed=args.seed, width_m=check_course_width(args.course_width, "--course-width"))
    check_drivable(course)  # before --out is made
    with no_empty_folders_left(args.out):  # Ctrl-C or a failed drive (--gui without a display): none left behind
        check_writable_folder(args.out, "--out")  # now, not after the drive
        print(f"course {course.name}: {len(course.patches)} patches, {course.path_length_m:.1f} m; "
              f"target speed {args.speed} m/s")
        with tqdm(total=100, desc="driving", unit="%", disable=args.quiet, leave=False) as bar:
            def progress(fraction: float) -> None:
                bar.update(int(100 * fraction) - bar.n)

            trace = drive_course(course, args.speed, gui=args.gui, on_progress=progress)
        stats = terrain_stats(trace)
        print(format_stats_table(stats))
        left_out = left_out_terrains(course, trace, stats)
        for name, why in left_out.items():  # a row missing without a word was taken for a bug
            print(f"not in the table: {name}: {why}")
        # Where the robot stopped along the path, spawn offset included: not the distance driven.
        print(f"simulated {trace.time_s[-1]:.1f} s, stopped {course.progress(trace.base_position_m[-1, :2]):.1f} m "
              f"along the {course.path_length_m:.1f} m path")
        out = Path(args.out)
        with interrupts_deferred():  # all of this drive's files, or Ctrl-C left a mix with the last run's
            trajectory_figure(course, trace, out / "trajectory.png")
            write_json(out / "drive_summary.json", {
                "course": course.name, "course_width_m": course.width_m, "speed_mps": args.speed, "seed": args.seed,
                "terrains": [s.as_dict() for s in stats], "left_out": left_out,
            })
            written = [out / "trajectory.png", out / "drive_summary.json"]
            if args.save_trace:
                trace.save(out / "trace.npz")
                written.append(out / "trace.npz")
            else:  # an earlier drive's trace beside this drive's summary would be taken for this one's
                (out / "trace.npz").unlink(missing_ok=True)
    print(f"wrote {', '.join(map(str, written[:-1]))} and {written[-1]}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from terrain_gym.bench import run_benchmarks, write_results

    if args.json:
        check_writable_file(args.json, "--json")  # now, not after minutes of benchmarks
    results = run_benchmarks(quick=args.quick, only=args.only)
    if args.json:
        write_results(args.json, results)
        print(f"wrote {args.json}")
    return 0


def _cmd_audio(args: argparse.Namespace) -> int:
    from terrain_gym.audio.bankgen import bank_option, load_bank
    from terrain_gym.audio.clips import record_terrain
    from terrain_gym.audio.wavio import write_wav

    with no_empty_folders_left(Path(args.out).parent):  # a bad --terrain or Ctrl-C: no empty folder left behind
        check_writable_file(args.out, "--out")
        if Path(args.out).suffix.lower() != ".wav":
            raise ValueError(f"--out {args.out!r}: audio writes a 16-bit WAV file; give a name ending in .wav")
        spec = bank_option(args.bank)  # None for the procedural wheels ("none"); "" refused
        bank = load_bank(spec) if spec is not None else None
        clip = record_terrain(args.terrain, args.speed, args.seconds, microphone=args.mic, seed=args.seed,
                              bank=bank, noise=None if args.noise == "none" else args.noise, snr_db=args.snr,
                              demand=args.demand)
        peak = float(np.abs(clip.audio).max())
        write_wav(args.out, clip.audio)
    source = f"sample bank {args.bank}" if bank is not None else "procedural model"
    noise = "clean" if args.noise == "none" else f"{args.noise} noise at {args.snr} dB SNR"
    noise += f" (DEMAND folder {args.demand})" if args.demand else ""
    print(f"wrote {args.out}: {len(clip.audio) / 44100:.2f} s of {args.terrain} at {args.speed} m/s, "
          f"{noise}, {source}; peak {20 * np.log10(max(peak, 1e-9)):.1f} dBFS; {clip.microphone.summary()}")
    clipped = int(np.count_nonzero(np.abs(clip.audio) > 1.0))
    if clipped:
        remedies = [*(["a higher --snr"] if args.noise != "none" else []), *(["a quieter sample bank"] if bank else [])]
        print(f"note: {clipped} samples ({100 * clipped / clip.audio.size:.2g} %) were over full scale and are "
              "clipped in the WAV" + (f"; {' or '.join(remedies)} keeps the sound undistorted" if remedies else
                                      " (the procedural model's loudest impacts, rare)"))
    return 0


def _cmd_figures(args: argparse.Namespace) -> int:
    from terrain_gym.audio import SAMPLE_RATE
    from terrain_gym.plots import spectrogram_figure

    out = Path(args.out)
    if args.demand is not None and args.kind != "noise-spectra":  # it would be ignored silently
        raise ValueError(f"--demand gives the noise of figures noise-spectra; {args.kind} draws no noise: drop it")
    bank = None
    if args.kind == "noise-spectra":
        from terrain_gym.audio.noise import NoiseBank

        bank = NoiseBank.evaluation(args.seed, args.demand)  # the grid's (or a DEMAND folder's): fails now
    with no_empty_folders_left(out):  # a bad --speed, --seconds or --mic (found rendering) or Ctrl-C: none left
        check_writable_folder(out, "--out")  # now, not after rendering nine terrains
        # One seed for every terrain: one microphone (also when drawn at random).
        clips = _terrain_clips(args)
        if args.kind == "spectrograms":  # seconds of drawing: a Ctrl-C here left the empty folder too
            path = out / "spectrograms.png"
            microphone = next(iter(clips.values())).microphone
            spectrogram_figure({name: clip.audio for name, clip in clips.items()}, path, SAMPLE_RATE,
                               title=f"{microphone.summary()}; {args.speed} m/s (Hamming 2048, 50 % overlap, lower "
                                     "512 bins)")
            print(f"wrote {path}")
        elif args.kind == "noise-spectra":
            with interrupts_deferred():  # the figure and its table together
                _noise_spectra(args, [clip.audio for clip in clips.values()], out, bank)
    return 0


def _terrain_clips(args: argparse.Namespace) -> dict[str, TerrainClip]:
    """``figures``: each terrain recorded at ``--speed`` for ``--seconds`` with ``--mic`` and ``--seed``."""
    from tqdm import tqdm

    from terrain_gym.audio.clips import record_terrain
    from terrain_gym.terrains import TERRAIN_NAMES

    return {name: record_terrain(name, args.speed, args.seconds, microphone=args.mic, seed=args.seed)
            for name in tqdm(TERRAIN_NAMES, desc="rendering", disable=args.quiet, leave=False)}


def _noise_spectra(args: argparse.Namespace, clips: list[np.ndarray], out: Path, bank: Any) -> None:
    """``figures noise-spectra``: each noise stand-in against the robot's sound (``clips``, one per
    terrain), and the SNR in each band when it is mixed in at 0 dB over the whole spectrum."""
    from terrain_gym.audio.noise import (NOISE_BANDS_HZ, NOISE_CATEGORIES, band_power_fractions,
                                         band_snr_from_fractions, normalised_psd_db)
    from terrain_gym.fileio import write_json
    from terrain_gym.plots import noise_spectra_figure

    rng = np.random.default_rng([args.seed, 0x5EC])
    noises = {cat: bank.segment(cat, len(clips[0]), rng) for cat in NOISE_CATEGORIES}
    spectra = [normalised_psd_db(c) for c in clips]
    freq = spectra[0][0]
    robot_db = 10.0 * np.log10(np.mean([10.0 ** (db / 10.0) for _, db in spectra], axis=0))
    # The mean over the terrains of each terrain's band SNR (dB), as the grid mixes per clip; each
    # clip's and each noise's band shares computed once (the clips are of one length).
    clip_fractions = [band_power_fractions(c) for c in clips]
    band_snr = {cat: [float(v) for v in np.mean([band_snr_from_fractions(c, band_power_fractions(z))
                                                 for c in clip_fractions], axis=0)]
                for cat, z in noises.items()}
    noise_db = {cat: normalised_psd_db(z)[1] for cat, z in noises.items()}
    names = [f"{lo / 1000:.2g}-{hi / 1000:.2g} kHz" for lo, hi in NOISE_BANDS_HZ]  # 0.02-0.5, ..., 11-22 (as the README)
    print(f"SNR (dB) in each band at 0 dB over the whole spectrum ({bank.describe()}):")
    print(f"  {'noise':<16}" + "".join(f"{n:>13}" for n in names))
    for cat, row in band_snr.items():
        print(f"  {cat:<16}" + "".join(f"{v:>13.1f}" for v in row))
    path = out / "noise_spectra.png"
    noise_spectra_figure(freq, robot_db, noise_db, band_snr, NOISE_BANDS_HZ, path,
                         title=f"noise against the robot ({args.mic} microphone, {args.speed} m/s): band SNRs at 0 dB")
    table = out / "noise_band_snr.json"
    write_json(table, {"bands_hz": [list(b) for b in NOISE_BANDS_HZ], "snr_db": 0.0, "band_snr_db": band_snr,
                       "speed_mps": args.speed, "seconds": args.seconds, "microphone": args.mic, "seed": args.seed,
                       "noise": bank.describe()})
    print(f"wrote {path}\nwrote {table}")


def _cmd_make_bank(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from terrain_gym.audio.bankgen import check_bank_request, render_bank
    from terrain_gym.audio.samplebank import check_bank_folder
    from terrain_gym.terrains import TERRAIN_NAMES

    check_bank_request(args.seconds, args.locations, args.seed)
    check_bank_folder(args.out, args.overwrite, "--overwrite")  # before the rendering, not after it
    check_writable_folder(args.out, "--out")
    with tqdm(total=len(TERRAIN_NAMES) * args.locations, desc="rendering", disable=args.quiet, leave=False) as bar:
        bank = render_bank(seconds=args.seconds, locations=args.locations, seed=args.seed, on_progress=bar.update)
    bank.save(args.out, overwrite=args.overwrite)
    print(f"wrote {bank!r} to {args.out}")
    return 0


def _dataset_progress(desc: str, quiet: bool):
    """A context manager and the ``on_progress`` callback of ``generate`` / ``render-traces``: the
    bar starts at the first progress report, after the inputs' checks (a refused command printed
    an empty bar on stderr before its one-line error)."""
    import contextlib

    from tqdm import tqdm

    bars: list = []

    def update(done: int, total: int) -> None:
        if not bars:
            if done and not quiet:  # the first report counts the episodes a rerun found finished and intact
                print(f"resuming: {done} of {total} episodes were finished before, verified and kept", flush=True)
            bars.append(tqdm(desc=desc, unit="episode", disable=quiet, total=total))
        bars[0].total = total
        bars[0].n = done
        bars[0].refresh()

    @contextlib.contextmanager
    def bar():
        try:
            yield
        finally:
            for b in bars:
                b.close()

    return bar(), update


CLIPPED_NOTE_SHARE = 1e-4
"""A dataset whose audio reaches full scale more often than this is noted: the procedural
model's loudest impacts clip about 6 samples in 100,000 at the shotgun (measured, session 27),
as a real recorder set for the usual level does now and then."""


def _summarise_dataset(manifest: dict) -> str:
    counts = manifest["class_clips"]
    lines = [f"{'split':<6} {'episodes':>8} {'hours':>7} " + " ".join(f"{c[:8]:>8}" for c in manifest["classes"])]
    for split in ("train", "val", "test"):
        n_ep = len(manifest["splits"][split])
        hours = manifest["duration_s"][split] / 3600
        lines.append(f"{split:<6} {n_ep:>8} {hours:7.3f} " + " ".join(f"{counts[split][c]:>8}" for c in manifest["classes"]))
    if not (manifest["splits"]["val"] and manifest["splits"]["test"]):
        lines.append("note: no validation or test episode (the splits need three episodes or more): "
                     "train-classifier cannot validate on this data; generate more --hours")
    clipped = sum(e.get("clipped_samples", 0) for e in manifest["episodes"])  # older datasets: not counted
    share = clipped / max(1.0, manifest["duration_s"]["total"] * manifest["parameters"].get("sample_rate", 44100))
    if share > CLIPPED_NOTE_SHARE:
        worst = max(manifest["episodes"], key=lambda e: e.get("clipped_samples", 0))
        lines.append(f"note: {clipped} samples ({100 * share:.3g} % of the audio) reached full scale and were clipped "
                     f"({worst['clipped_samples']} in {worst['name']}): lower the sample bank's level"
                     + (", or the noise (a higher --snr)" if manifest["parameters"].get("noise", "none") != "none" else ""))
    return "\n".join(lines)


def generate_params(args: argparse.Namespace) -> GenerateParams:
    """The :class:`GenerateParams` of a parsed ``generate`` command line."""
    from terrain_gym.dataset.generator import GenerateParams

    spread = {} if args.snr_std is None else {"snr_std_db": args.snr_std}  # unset: the sampler's default
    return GenerateParams(hours=args.hours, clip_ms=args.clip_ms, seed=args.seed, mic=args.mic, noise=args.noise,
                          snr_db=args.snr, seconds_per_class=args.seconds_per_class, bank=args.bank,
                          demand=args.demand, sources=args.sources, **spread)


def _cmd_generate(args: argparse.Namespace) -> int:
    from terrain_gym.dataset.generator import BYTES_PER_AUDIO_SECOND, estimated_audio_seconds, generate

    params = generate_params(args)

    if not args.quiet:
        seconds = estimated_audio_seconds(params.seed, range(params.n_episodes), params.seconds_per_class)
        print(f"generating {params.n_episodes} episode{'s' if params.n_episodes != 1 else ''} into {args.out}: about "
              f"{seconds / 3600:.3g} h of audio, {seconds * BYTES_PER_AUDIO_SECOND / 1e9:.3g} GB", flush=True)
    bar, update = _dataset_progress("generating", args.quiet)
    with bar:
        manifest = generate(args.out, params, workers=args.workers, backend=args.backend, on_progress=update)
    print(_summarise_dataset(manifest))
    n = len(manifest["episodes"])
    print(f"wrote {args.out}: {manifest['duration_s']['total'] / 3600:.3f} h in {n} episode{'s' if n != 1 else ''} "
          f"(pure clips per class and split above); manifest verified")
    return 0


def _cmd_render_traces(args: argparse.Namespace) -> int:
    from terrain_gym.dataset.generator import render_traces

    bar, update = _dataset_progress("rendering", args.quiet)
    with bar:
        manifest = render_traces(args.data, args.out, mic=args.mic, noise=args.noise, snr_db=args.snr,
                                 snr_std_db=args.snr_std, bank=args.bank,
                                 workers=args.workers, backend=args.backend, on_progress=update, demand=args.demand,
                                 hard_link=not args.copy_traces, sources=args.sources)
    print(_summarise_dataset(manifest))
    n = len(manifest["episodes"])
    print(f"wrote {args.out}: re-rendered {n} episode{'s' if n != 1 else ''} from {args.data}; manifest verified")
    return 0


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The :class:`classifiers.train.TrainConfig` of a parsed ``train-classifier`` command line
    (the parser cannot take its defaults from it: importing it imports torch, which slows ``--help``)."""
    from classifiers.train import TrainConfig

    return TrainConfig(data=args.data, out=args.out, model=args.model, epochs=args.epochs,
                       window=TrainConfig.window if args.window is None else args.window,
                       patience=args.patience, noise_aware=args.noise_aware, init=args.init, seed=args.seed,
                       max_windows=args.max_windows, augment=not args.no_augment, batch_size=args.batch_size,
                       lr=args.lr, min_speed_mps=args.min_speed, clip_grad_norm=args.clip_grad_norm,
                       warmup_iters=args.warmup, normalisation=args.normalisation, threads=args.threads,
                       snr_mean_db=args.snr_mean, snr_std_db=args.snr_std, run_length=args.run_length,
                       noise_alpha=None if args.noise_alpha is None else tuple(args.noise_alpha),
                       noise_scene=args.noise_scene, demand=args.demand, boundary_weight=args.boundary_weight,
                       treble_rolloff=args.treble_rolloff, ego_noise=args.ego_noise, ego_noise_db=tuple(args.ego_noise_db),
                       wheel_balance=args.wheel_balance, wheel_balance_db=tuple(args.wheel_balance_db),
                       stem_share=args.stem_share)


def _cmd_train_classifier(args: argparse.Namespace) -> int:
    from classifiers.train import train
    from terrain_gym.dataset.shards import read_manifest

    if args.window is not None and args.window != 1 and args.model in ("m1", "m2"):  # ignored without a word before
        # A note, not a refusal: one command line serves all four models (README), and runs resume with it.
        print(f"terrain-gym: note: --window {args.window} is not used by {args.model}, which has no LSTM and "
              "classifies one clip at a time (m3 and m4 take W clips)", file=sys.stderr)
    manifest = read_manifest(args.data)
    data_ms = int(manifest["parameters"]["clip_ms"])
    if args.clip_ms is not None and args.clip_ms != data_ms:  # unset: the dataset's clip length
        raise ValueError(f"--clip-ms {args.clip_ms} does not match the dataset's {data_ms} ms clips: drop --clip-ms "
                         f"to train on them, or generate data with --clip-ms {args.clip_ms}")
    cfg = train_config(args)
    _note_unusual_data(args.data, manifest["parameters"])
    result = train(cfg, resume=args.resume, progress=not args.quiet)
    used = result["train_windows"]
    sampled = f", {args.max_windows} drawn an epoch" if args.max_windows and args.max_windows < used else ""
    ran = f"{result['epochs']} epoch{'s' if result['epochs'] != 1 else ''}"
    noisy = " (under the noise-aware sampler's noise)" if result["val_noisy"] else ""
    print(f"wrote {args.out}: best validation accuracy {100 * result['best_val_accuracy']:.2f} %{noisy} at epoch "
          f"{result['best_epoch']} of {ran} ({used} training windows{sampled}; learning rate {result['lr0']:g}, poly)")
    if result["epochs"] < cfg.epochs:  # the schedule was cut short: say so, and how to run it out
        print(f"stopped early after epoch {result['epochs']} of {cfg.epochs}: validation accuracy did not rise for "
              f"--patience {cfg.patience} epochs; the same command with --resume and a larger --patience trains on")
    return 0


def _note_unusual_data(data: str, parameters: dict[str, Any], snr_grid: bool = False) -> None:
    """Say so when a dataset is not an ordinary recording: a stem (one sound source alone), or,
    under ``--snr-grid``, audio that holds noise already (its "clean" column is not clean)."""
    sources = parameters.get("sources", "all")
    if sources != "all":
        print(f"note: {data} is a stem, the {sources} alone (generated with --sources {sources}), not a recording "
              "of the robot: it is made to be mixed back in (train-classifier --ego-noise, --wheel-balance)")
    if snr_grid and parameters.get("noise", "none") != "none":
        at = "" if parameters.get("snr_db") is None else f" at {parameters['snr_db']:g} dB"
        print(f"note: {data} holds {parameters['noise']} noise{at} already, so the grid's clean column is that "
              "noise and each SNR is mixed on top of it; for the paper's tables use clean data (--noise none)")


def _cmd_evaluate_classifier(args: argparse.Namespace) -> int:
    from classifiers.evaluate import evaluate_checkpoint, format_report, write_figures
    from terrain_gym.dataset.shards import DatasetError, read_manifest
    from terrain_gym.fileio import interrupts_deferred, no_empty_folders_left, write_json

    outputs = [folder for folder in (args.json and Path(args.json).parent, args.figures) if folder]
    with no_empty_folders_left(*outputs):  # a bad checkpoint or data, or Ctrl-C: no empty output folders left
        if args.json:
            check_writable_file(args.json, "--json")
        if args.figures:
            check_writable_folder(args.figures, "--figures")
        try:
            _note_unusual_data(args.data, read_manifest(args.data).get("parameters", {}), args.snr_grid)
        except DatasetError:  # not a dataset: evaluation names it, after the checkpoint
            pass
        result = evaluate_checkpoint(args.checkpoint, args.data, snr_grid=args.snr_grid, seed=args.seed,
                                     min_speed_mps=args.min_speed, demand=args.demand)
        print(format_report(result, args.data))
        with interrupts_deferred():  # Ctrl-C here left this run's JSON beside the last run's figures
            if args.json:
                write_json(args.json, result)
                print(f"wrote {args.json}")
            if args.figures:
                for path in write_figures(result, args.figures):
                    print(f"wrote {path}")
    return 0


def _cmd_adapt_classifier(args: argparse.Namespace) -> int:
    from classifiers.adapt import adapt_to_microphone

    with no_empty_folders_left(Path(args.out).parent):  # bad data or Ctrl-C: no empty folder left behind
        check_writable_file(args.out, "--out")  # now, not after reading two datasets
        split = None if args.split == "all" else args.split
        record = adapt_to_microphone(args.checkpoint, args.reference, args.target, args.out, split=split,
                                     min_speed_mps=args.min_speed)
    def measured(part: dict) -> str:
        return f"{part['clips']:,} clips" + (f" of split {part['split']}" if "split" in part else " of its recordings")

    ref, tgt = record["reference"], record["target"]
    print(f"matched the front end of {args.checkpoint} to {args.target} ({measured(tgt)}) against {args.reference} "
          f"({measured(ref)}): feature scale {record['min_scale']:.3f}-{record['max_scale']:.3f}")
    use = (f"score it with: terrain-gym evaluate-classifier --checkpoint {args.out} --data {args.target}"
           + (" (its test split was among the clips measured)" if tgt["split"] == "all" else "")
           if "split" in tgt else "use it as the environment's belief_source or recording_beliefs' checkpoint")
    print(f"wrote {args.out}; {use}")
    return 0


BASELINE_FEATURES: tuple[str, ...] = ("ginna", "shape", "ginna_shape", "mfcc_chroma", "timbral", "cepstral")
BASELINE_CLASSIFIERS: tuple[str, ...] = ("linear_svm", "rbf_svm", "knn")
"""The names ``baselines --features`` and ``--classifiers`` take (``classifiers.baselines.FEATURE_SETS``
and ``CLASSIFIERS``, tested equal), for ``--help``, which named neither, without importing librosa."""


def _cmd_baselines(args: argparse.Namespace) -> int:
    from classifiers.baselines import run_baselines
    from terrain_gym.fileio import write_json

    if args.json:
        check_writable_file(args.json, "--json")
    table = run_baselines(args.data, feature_sets=args.features, classifiers=args.classifiers,
                          max_clips_per_split=args.max_clips, seed=args.seed, progress=not args.quiet,
                          min_speed_mps=args.min_speed)
    print(table.format())
    if args.json:
        write_json(args.json, table.as_dict())
        print(f"wrote {args.json}")
    return 0


def _speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"speed must be a number in m/s, got {text!r}") from None
    return value


def _add_worker_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by the dataset commands: parallelism and the progress bar."""
    parser.add_argument("--workers", type=int, default=1, help="worker processes")
    parser.add_argument("--backend", default="local", choices=["local", "ray"], help="local processes or a Ray cluster")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(  # takes --snr -1e1, which argparse before Python 3.14 reads as an option
        prog="terrain-gym",
        description="Acoustic terrain sensing on a simulated Pioneer P3-DX.",
    )
    from terrain_gym import __version__

    parser.add_argument("--version", action="version", version=f"terrain-gym {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    drive = sub.add_parser("drive", help="drive a course at a constant speed; print per-terrain physics")
    drive.add_argument("--course", default="all_terrains",
                       help="named course (all_terrains, campus), 'random', or a .json file of segments")
    drive.add_argument("--speed", type=_speed, default=0.6, help="target speed, m/s (0.05 to 1.2)")
    drive.add_argument("--course-width", type=float, default=COURSE_WIDTH_M, metavar="M",
                       help="patch width across the path, m (0.8 to 20)")
    drive.add_argument("--seed", type=seed_arg, default=0, help="seed of the patch parameters and surfaces")
    drive.add_argument("--out", default="runs/drive", help="folder for the figure and the summary")
    drive.add_argument("--save-trace", action="store_true", help="also write the contact trace (trace.npz)")
    drive.add_argument("--gui", action="store_true", help="open the PyBullet GUI")
    drive.add_argument("--quiet", action="store_true", help="no progress bar")
    drive.set_defaults(func=_cmd_drive)

    audio = sub.add_parser("audio", help="record a clip of one terrain as a WAV file")
    audio.add_argument("--terrain", required=True, help="terrain class, e.g. cobble")
    audio.add_argument("--speed", type=_speed, default=0.6, help="speed, m/s (0 to 1.2)")
    audio.add_argument("--seconds", type=float, default=5.0, help="clip length, s")
    audio.add_argument("--mic", default="shotgun", help="microphone: shotgun, phone or random (drawn from --seed)")
    audio.add_argument("--noise", default="none",
                       help="ambient noise: none, white, domestic, nature, office, public, street, transportation")
    audio.add_argument("--snr", type=float, default=None, help="signal-to-noise ratio in dB (with --noise)")
    audio.add_argument("--bank", default=None,
                       help="render from this sample-bank folder instead of the procedural model; \"default\": the "
                            "shipped bank; \"none\": the procedural model (the default)")
    audio.add_argument("--demand", default=None, metavar="FOLDER", help=DEMAND_HELP + " (needs --noise)")
    audio.add_argument("--seed", type=seed_arg, default=0, help="seed of the location and the sound")
    audio.add_argument("--out", default="clip.wav", help="output WAV (16-bit, 44.1 kHz)")
    audio.set_defaults(func=_cmd_audio)

    figures = sub.add_parser("figures", help="draw figures")
    figures.add_argument("kind", choices=["spectrograms", "noise-spectra"],
                         help="spectrograms: one per terrain (paper fig. 5); noise-spectra: each noise stand-in "
                              "against the robot's sound, and the SNR in each band at 0 dB")
    figures.add_argument("--out", default="runs/figures", help="output folder")
    figures.add_argument("--speed", type=_speed, default=0.6, help="speed, m/s")
    figures.add_argument("--seconds", type=float, default=3.0, help="clip length per terrain, s")
    figures.add_argument("--mic", default="shotgun",
                         help="microphone: shotgun, phone or random (drawn from --seed, the same for every terrain)")
    figures.add_argument("--seed", type=seed_arg, default=0, help="seed")
    figures.add_argument("--demand", default=None, metavar="FOLDER", help=DEMAND_HELP + " (noise-spectra)")
    figures.add_argument("--quiet", action="store_true", help="no progress bar")
    figures.set_defaults(func=_cmd_figures)

    bank = sub.add_parser("make-bank", help="render a sample bank offline with the procedural model")
    bank.add_argument("--out", required=True, help="bank folder to write")
    bank.add_argument("--seconds", type=float, default=1.5, help="length of each recording, s")
    bank.add_argument("--locations", type=int, default=2, help="recordings per terrain")
    bank.add_argument("--seed", type=seed_arg, default=0, help="seed")
    bank.add_argument("--overwrite", action="store_true", help="replace the WAV files of an existing bank")
    bank.add_argument("--quiet", action="store_true", help="no progress bar")
    bank.set_defaults(func=_cmd_make_bank)

    gen = sub.add_parser("generate", help="generate a labelled synthetic terrain-audio dataset")
    gen.add_argument("--out", required=True, help="dataset folder (resumed if it holds an unfinished run)")
    gen.add_argument("--hours", type=float, required=True, help="hours of audio to generate")
    gen.add_argument("--clip-ms", type=int, default=200, help="clip length of the shards, ms")
    gen.add_argument("--seed", type=seed_arg, default=0, help="dataset seed")
    gen.add_argument("--mic", default="shotgun",
                     help="microphone: shotgun, phone, or random (a new placement and chain per episode)")
    gen.add_argument("--noise", default="none", help="none, aware (the paper's noise-aware sampler) or a category")
    gen.add_argument("--snr", type=float, default=None,
                     help="SNR in dB (fixed category), or the sampler's mean (aware; default 10)")
    gen.add_argument("--snr-std", type=float, default=None,
                     help="the sampler's SNR standard deviation, dB (--noise aware only; default 10)")
    gen.add_argument("--seconds-per-class", type=float, default=6.0, help="driving time per class and episode, s")
    gen.add_argument("--bank", default=None,
                     help="render from this sample-bank folder instead of the procedural model; \"default\": the shipped "
                          "bank; \"none\": the procedural model (the default)")
    gen.add_argument("--demand", default=None, metavar="FOLDER", help=DEMAND_HELP + " (needs --noise)")
    gen.add_argument("--sources", default="all", choices=SOURCES, help=SOURCES_HELP)
    _add_worker_options(gen)
    gen.set_defaults(func=_cmd_generate)

    rt = sub.add_parser("render-traces", help="re-render a dataset's saved traces with another mic, noise or bank")
    rt.add_argument("--data", required=True, help="the generated dataset to re-render")
    rt.add_argument("--out", required=True, help="folder of the new dataset")
    rt.add_argument("--mic", default=None, help="microphone: shotgun, phone or random (default: the dataset's)")
    rt.add_argument("--noise", default=None, help="noise: none, aware or a category (default: the dataset's)")
    rt.add_argument("--snr", type=float, default=None,
                    help="SNR in dB (fixed category), or the sampler's mean (aware); default: the dataset's")
    rt.add_argument("--snr-std", type=float, default=None,
                    help="the sampler's SNR standard deviation, dB (--noise aware only; default: the dataset's)")
    rt.add_argument("--bank", default=None, help="sample-bank folder; \"default\": the shipped bank; \"none\": the "
                    "procedural model (default: the dataset's)")
    rt.add_argument("--demand", default=None, metavar="FOLDER", help=DEMAND_HELP + " (default: the dataset's)")
    rt.add_argument("--sources", default=None, choices=SOURCES, help=SOURCES_HELP + " (default: the dataset's)")
    rt.add_argument("--copy-traces", action="store_true",
                    help="copy the saved traces instead of hard-linking them (the default, where the file system "
                         "allows: no space taken; a dataset's files are only ever replaced, never changed in place)")
    _add_worker_options(rt)
    rt.set_defaults(func=_cmd_render_traces)

    tc = sub.add_parser("train-classifier", help="train DCNN-ST (or M1-M3) on a generated dataset")
    tc.add_argument("--data", required=True, help="generated dataset folder")
    tc.add_argument("--model", default="m4", choices=["m1", "m2", "m3", "m4"], help="m4 = DCNN-ST")
    tc.add_argument("--clip-ms", type=int, default=None,
                    help="clip length, ms; default: the dataset's (a value is checked against it)")
    tc.add_argument("--window", type=int, default=None, help="LSTM window W in clips (m3, m4; default 5)")
    tc.add_argument("--out", required=True, help="checkpoint to write (best validation accuracy)")
    tc.add_argument("--epochs", type=int, default=30, help="at most this many epochs")
    tc.add_argument("--patience", type=int, default=5, help="early stopping: epochs without a better val accuracy")
    tc.add_argument("--batch-size", type=int, default=256, help="minibatch size (the paper's 256)")
    tc.add_argument("--lr", type=float, default=0.01, help="initial learning rate (poly policy)")
    tc.add_argument("--noise-aware", action="store_true", help="noise-aware fine-tuning of --init at lr/10")
    tc.add_argument("--init", default=None,
                    help="checkpoint to start from (the clean model for --noise-aware): a .pt path, or clean, "
                         "noise-aware or mic-robust for a shipped model")
    tc.add_argument("--snr-mean", type=float, default=10.0, help="noise-aware sampler: mean SNR, dB")
    tc.add_argument("--snr-std", type=float, default=10.0, help="noise-aware sampler: SNR standard deviation, dB")
    tc.add_argument("--noise-alpha", type=float, nargs=7, default=None, metavar="A",
                    help="noise-aware sampler: Dirichlet concentrations of white, domestic, nature, office, public, "
                         "street, transportation; each category is drawn A / sum(A) of the time (default: 1 each)")
    tc.add_argument("--noise-scene", default="window", choices=["window", "clip"],
                    help="noise-aware sampler: one draw per window or run of windows (default), or per clip (0.7.0)")
    tc.add_argument("--demand", default=None, metavar="FOLDER", help=DEMAND_HELP)
    tc.add_argument("--resume", action="store_true", help="continue an interrupted run from OUT.last.pt")
    tc.add_argument("--max-windows", type=int, default=None, help="training windows per epoch (quick runs)")
    tc.add_argument("--no-augment", action="store_true", help="train without the spectrogram augmentations")
    tc.add_argument("--seed", type=seed_arg, default=0, help="seed")
    tc.add_argument("--min-speed", type=float, default=DEFAULT_MIN_SPEED_MPS,
                    help="leave out clips slower than this, m/s (the acoustic model's rolling threshold: silent)")
    tc.add_argument("--clip-grad-norm", type=float, default=None, help="clip the gradient's L2 norm (stabiliser)")
    tc.add_argument("--warmup", type=int, default=0, help="linear learning-rate warmup, iterations")
    tc.add_argument("--run-length", type=int, default=1,
                    help="batches of runs of this many consecutive windows sharing clip features (1: independent)")
    tc.add_argument("--boundary-weight", type=float, default=1.0,
                    help="loss weight of windows not within one terrain (patch boundaries, slow clips); 1: all alike")
    tc.add_argument("--treble-rolloff", type=float, default=0.0, metavar="SHARE",
                    help="give this share of the training clips a random treble roll-off (a duller microphone; 0: off)")
    tc.add_argument("--ego-noise", default=None, metavar="STEM",
                    help="a motors stem of --data (render-traces --sources motors): mix the motors back in, "
                         "louder or quieter (for other microphone placements)")
    tc.add_argument("--ego-noise-db", type=float, nargs=2, default=(-6.0, 16.0), metavar=("LO", "HI"),
                    help="with --ego-noise: the motors' new level against their recorded one, dB (default -6 16)")
    tc.add_argument("--wheel-balance", default=None, metavar="STEM",
                    help="a left- or right-wheel stem of --data (render-traces --sources right-wheel): mix that wheel "
                         "back in, louder or quieter (for microphones that hear the two wheels in another balance)")
    tc.add_argument("--wheel-balance-db", type=float, nargs=2, default=(-6.0, 16.0), metavar=("LO", "HI"),
                    help="with --wheel-balance: the wheel's new level against its recorded one, dB (default -6 16)")
    tc.add_argument("--stem-share", type=float, default=0.8, metavar="SHARE",
                    help="with --ego-noise or --wheel-balance: the share of the training clips each stem is mixed into "
                         "(default 0.8)")
    tc.add_argument("--normalisation", default="peak_db", choices=["peak_db", "ratio"],
                    help="max normalisation: |X|/max|X| in dB (default) or the literal S_log/max S_log")
    tc.add_argument("--threads", type=int, default=0, help="torch threads; 0: torch's own count (default: 0)")
    tc.add_argument("--quiet", action="store_true", help="no progress bars")
    tc.set_defaults(func=_cmd_train_classifier)

    ec = sub.add_parser("evaluate-classifier", help="evaluate a classifier on a generated dataset's test split")
    ec.add_argument("--checkpoint", default="clean",
                    help="a .pt path, or clean, noise-aware or mic-robust for a shipped model (default: clean)")
    ec.add_argument("--data", required=True, help="generated dataset folder")
    ec.add_argument("--json", default=None, help="write the metrics here")
    ec.add_argument("--figures", default=None, help="write confusion matrix, recall and SNR curves here")
    ec.add_argument("--snr-grid", action="store_true", help="also evaluate 7 noise categories x 30..-10 dB")
    ec.add_argument("--seed", type=seed_arg, default=0, help="seed of the noise")
    ec.add_argument("--demand", default=None, metavar="FOLDER", help=DEMAND_HELP)
    ec.add_argument("--min-speed", type=float, default=DEFAULT_MIN_SPEED_MPS,
                    help="leave out clips slower than this, m/s (silent in the acoustic model; 0: keep all)")
    ec.set_defaults(func=_cmd_evaluate_classifier)

    ad = sub.add_parser("adapt-classifier",
                        help="match a classifier's front end to another microphone from unlabelled drives")
    ad.add_argument("--checkpoint", default="clean",
                    help="a .pt path, or clean, noise-aware or mic-robust for a shipped model (default: clean)")
    ad.add_argument("--reference", required=True, metavar="DIR",
                    help="drives heard through the microphone the model was trained on (e.g. its training data; "
                         "for an adapted checkpoint, the microphone it was adapted to; a dataset or a folder of "
                         "recordings)")
    ad.add_argument("--target", required=True, metavar="DIR",
                    help="drives heard through the new microphone: a generated dataset or a folder of recordings "
                         "(labels are not read)")
    ad.add_argument("--out", required=True, help="the adapted checkpoint to write (.pt)")
    ad.add_argument("--split", choices=("train", "val", "test", "all"), default="train",
                    help="the split of a dataset to measure (default: train, which evaluation does not score; "
                         "a folder of recordings is read whole)")
    ad.add_argument("--min-speed", type=float, default=DEFAULT_MIN_SPEED_MPS,
                    help="measure only clips at least this fast, m/s (the odometry's speed; no label is read)")
    ad.set_defaults(func=_cmd_adapt_classifier)

    bl = sub.add_parser("baselines", help="hand-crafted features + SVM/kNN baselines (the paper's table 1)")
    bl.add_argument("--data", required=True, help="generated dataset folder")
    bl.add_argument("--features", nargs="*", default=None, metavar="NAME",
                    help=f"feature sets, of: {', '.join(BASELINE_FEATURES)} (default: all)")
    bl.add_argument("--classifiers", nargs="*", default=None, metavar="NAME",
                    help=f"classifiers, of: {', '.join(BASELINE_CLASSIFIERS)} (default: all)")
    bl.add_argument("--max-clips", type=int, default=None,
                    help="clips per split, a class-balanced subset (train and val each: pooled, the training set "
                         "holds up to twice as many)")
    bl.add_argument("--min-speed", type=float, default=DEFAULT_MIN_SPEED_MPS,
                    help="leave out clips slower than this, m/s (as train- and evaluate-classifier do; 0: keep all)")
    bl.add_argument("--json", default=None, help="write the table here (what it ran on, and one row per cell)")
    bl.add_argument("--seed", type=seed_arg, default=0, help="seed")
    bl.add_argument("--quiet", action="store_true", help="no progress bars")
    bl.set_defaults(func=_cmd_baselines)

    from terrain_gym.envs.commands import add_env_commands

    add_env_commands(sub)
    from agents.commands import add_agent_commands  # parser only: the handlers import lazily

    add_agent_commands(sub)

    bench = sub.add_parser("bench", help="run the benchmarks under benchmarks/ and report figures")
    bench.add_argument("--json", metavar="PATH", help="write all figures into this JSON file")
    bench.add_argument("--quick", action="store_true", help="short runs (for smoke tests)")
    bench.add_argument("--only", nargs="+", metavar="NAME", help="run only benchmarks whose name contains NAME")
    bench.set_defaults(func=_cmd_bench)
    for command in sub.choices.values():
        command.formatter_class = DefaultsHelpFormatter
    return parser


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """``--help`` with each option's default, where it has one its help does not already give
    (argparse's ``ArgumentDefaultsHelpFormatter`` also prints ``None`` and ``False``)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        # By identity: 0 == False, and a default of 0 (--seed) is a default to show.
        if (action.default is None or action.default is False or action.default == argparse.SUPPRESS
                or "default" in text.lower() or not action.option_strings):
            return text
        shown = " ".join(map(str, action.default)) if isinstance(action.default, (list, tuple)) else str(action.default)
        return f"{text} (default: {shown.replace('%', '%%')})"  # the help is a %-format string


_OUR_PACKAGES = tuple(str(Path(__file__).resolve().parent.parent / name) + os.sep
                      for name in ("terrain_gym", "classifiers", "agents"))


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    with warnings.catch_warnings():  # restores showwarning afterwards (main is called from tests too)
        warnings.showwarning = _warnings_as_notes(warnings.showwarning)
        return _run(func, args)


def _warnings_as_notes(show: Callable[..., None]) -> Callable[..., None]:
    """Our own warnings as one ``note:`` line, as the commands' other notes (not Python's
    "path.py:81: UserWarning:" and a line of source); other libraries' passed on to ``show``."""
    def shown(message: Warning | str, category: type[Warning], filename: str, lineno: int,
              file: Any = None, line: str | None = None) -> None:
        if str(Path(filename).resolve()).startswith(_OUR_PACKAGES):
            print(f"terrain-gym: note: {message}", file=sys.stderr if file is None else file)
        else:
            show(message, category, filename, lineno, file, line)
    return shown


def _run(func: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    try:
        return func(args)
    except (ValueError, FileNotFoundError) as err:  # bad input: a missing file is one too (a KeyError is a bug: its traceback shows)
        print(f"terrain-gym: error: {err}", file=sys.stderr)
        return 2
    except (OSError, RuntimeError) as err:
        # The system's bare "[Errno 28] No space left on device" (the writers that know their file say more).
        if isinstance(err, OSError) and err.errno == errno.ENOSPC and err.strerror == os.strerror(errno.ENOSPC):
            where = f" while writing {err.filename!r}" if err.filename else ""
            err = OSError(f"no space left on the device{where}: free some space and rerun the same command")
        print(f"terrain-gym: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"terrain-gym: interrupted{_interrupted_hint(args)}", file=sys.stderr)
        return 130


def _interrupted_hint(args: argparse.Namespace) -> str:
    """What a rerun of the interrupted command does (:data:`INTERRUPTED_HINTS`)."""
    hint = INTERRUPTED_HINTS.get(args.command, CANNOT_RESUME)
    if args.command == "train-classifier":  # before its first epoch ended there is no .last.pt
        # From classifiers.run_files, not classifiers.train: that imports torch, and a Ctrl-C during
        # the command's own import of it left torch half-imported (importing it again raised
        # RuntimeError or SystemError, or crashed Python).
        from classifiers.run_files import last_checkpoint_path

        try:
            started = last_checkpoint_path(args.out).is_file()
        except (OSError, ValueError):  # --out "." or "/" (no file name), an unreadable folder: the general hint
            return hint
        if not started:
            hint = ("; it stopped before its first epoch ended, so there is nothing to resume: rerun the same "
                    "command without --resume to start again")
    return hint


CANNOT_RESUME = "; it cannot resume: a rerun starts again"
INTERRUPTED_HINTS = {  # what a rerun does, for the commands that go on where they stopped (the others: CANNOT_RESUME)
    "generate": "; rerun the same command to continue (finished episodes are kept)",
    "render-traces": "; rerun the same command to continue (finished episodes are kept)",
    "train-classifier": "; rerun the same command with --resume to continue from the last finished epoch",
    "train-agent": "; rerun the same command with --resume to continue from the newest checkpoint (without "
                   "--resume if it stopped before writing one)",
    "evaluate-agent": "; rerun the same command to continue (with --json or --figures its finished conditions are "
                      "kept, in NAME.progress.json beside --json or progress.json in --figures; without either "
                      "it starts again)",
}


if __name__ == "__main__":
    sys.exit(main())
