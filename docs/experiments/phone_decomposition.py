"""Which part of the phone microphone breaks a shotgun-trained classifier?
(one-off measurement, model card "Limitations")

Re-renders the test split of a shotgun dataset with the shotgun and phone microphones and with
microphones that take one part of the phone each (its low-pass, its high-pass, its AGC and
clipping, its self-noise, its distance to the motors, its distance to the wheels), and
evaluates a checkpoint on each rendering. Only the test episodes are rendered (their saved
traces, hard-linked into a temporary folder), so one microphone takes about 15 s.

    python docs/experiments/phone_decomposition.py --data /work/data/a04-clean-4h \
        --checkpoint assets/models/dcnn_st_clean.pt

Session 16, acoustic model 0.4, the shipped clean model: shotgun 98.2 %, phone 55.1 %; the
phone's 7 kHz low-pass alone 60.2 %, its motor distance alone 81.6 %, its wheel distances
alone 88.4 %, the rest within 1.1 points of the shotgun.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import tempfile
from pathlib import Path

from classifiers.evaluate import evaluate_checkpoint
from terrain_gym.audio import microphones
from terrain_gym.dataset.generator import render_traces
from terrain_gym.dataset.shards import read_manifest

SHOTGUN, PHONE = microphones.MICROPHONES["shotgun"], microphones.MICROPHONES["phone"]
PLACEMENT = ("wheel_distance_m", "wheel_axis_gain_db", "motor_distance_m", "ambient_gain_db")

VARIANTS: dict[str, microphones.MicrophoneSpec] = {
    "shotgun": SHOTGUN,
    "phone": PHONE,
    "shotgun + phone low-pass (7 kHz, 4th order)": dataclasses.replace(
        SHOTGUN, lowpass_hz=PHONE.lowpass_hz, lowpass_order=PHONE.lowpass_order),
    "shotgun + phone high-pass (100 Hz)": dataclasses.replace(SHOTGUN, highpass_hz=PHONE.highpass_hz),
    "shotgun + phone AGC and clipping": dataclasses.replace(SHOTGUN, agc=True, clip_drive=PHONE.clip_drive),
    "shotgun + phone self-noise (-80 dBFS)": dataclasses.replace(SHOTGUN, self_noise_dbfs=PHONE.self_noise_dbfs),
    "shotgun + phone motor distance (0.15 m)": dataclasses.replace(SHOTGUN, motor_distance_m=PHONE.motor_distance_m),
    "shotgun + phone wheel distances (0.35 m, omni)": dataclasses.replace(
        SHOTGUN, wheel_distance_m=PHONE.wheel_distance_m, wheel_axis_gain_db=PHONE.wheel_axis_gain_db),
    "shotgun, the right wheel as loud as the left": dataclasses.replace(
        SHOTGUN, wheel_distance_m=(SHOTGUN.wheel_distance_m[0],) * 2, wheel_axis_gain_db=(0.0, 0.0)),
    "phone chain, shotgun placement": dataclasses.replace(PHONE, **{k: getattr(SHOTGUN, k) for k in PLACEMENT}),
    "shotgun chain, phone placement": dataclasses.replace(SHOTGUN, **{k: getattr(PHONE, k) for k in PLACEMENT}),
    "phone, full band (15 kHz, 2nd order)": dataclasses.replace(PHONE, lowpass_hz=15_000.0, lowpass_order=2),
    "phone, the shotgun's high-pass (40 Hz)": dataclasses.replace(PHONE, highpass_hz=SHOTGUN.highpass_hz),
    "phone without its soft clipping": dataclasses.replace(PHONE, clip_drive=0.0),
    "phone without its AGC and clipping": dataclasses.replace(PHONE, agc=False, clip_drive=0.0),
    "phone, the shotgun's wheel distances": dataclasses.replace(
        PHONE, wheel_distance_m=SHOTGUN.wheel_distance_m, wheel_axis_gain_db=SHOTGUN.wheel_axis_gain_db),
    "phone, the shotgun's motor distance (0.30 m)": dataclasses.replace(PHONE, motor_distance_m=SHOTGUN.motor_distance_m),
}


def subset_of_test_split(data: Path, folder: Path) -> Path:
    """A dataset folder holding only the test episodes' traces (hard links) and manifest."""
    manifest = read_manifest(data)
    episodes = [e for e in manifest["episodes"] if e["split"] == "test"]
    if not episodes:
        raise SystemExit(f"{data} has no test split")
    keep = {e[k] for e in episodes for k in ("trace", "heights")}
    for rel in keep:
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(data / rel, folder / rel)
        except OSError:
            (folder / rel).write_bytes((data / rel).read_bytes())
    subset = {**manifest, "episodes": episodes, "files": {r: v for r, v in manifest["files"].items() if r in keep}}
    (folder / "manifest.json").write_text(json.dumps(subset))
    return folder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, type=Path, help="a generated shotgun dataset with a test split")
    parser.add_argument("--checkpoint", required=True, help="the checkpoint to evaluate")
    parser.add_argument("--only", nargs="*", help="evaluate only the variants whose names contain one of these")
    args = parser.parse_args()
    chosen = {k: v for k, v in VARIANTS.items() if not args.only or any(o in k for o in args.only)}
    with tempfile.TemporaryDirectory() as tmp:
        source = subset_of_test_split(args.data, Path(tmp) / "source")
        print(f"{'microphone':48s} {'all windows':>12s} {'within one terrain':>19s}")
        for name, spec in chosen.items():
            microphones.MICROPHONES["phone"] = spec  # render-traces' "phone" is this variant, for this run only
            out = Path(tmp) / "rendered"
            render_traces(source, out, mic="phone")
            result = evaluate_checkpoint(args.checkpoint, out)
            within = result["within_terrain"]["accuracy"]  # None: no window within one terrain (0.28.0)
            print(f"{name:48s} {100 * result['accuracy']:11.1f} % "
                  + (f"{'-':>17s}  " if within is None else f"{100 * within:17.1f} %"), flush=True)
            shutil.rmtree(out)  # the next variant renders afresh


if __name__ == "__main__":
    main()
