"""How much of the robot's sound is its motors? (one-off measurement, model card "Limitations")

Drives the nine-terrain course at 0.6 m/s for 60 s, renders the wheels and the motors at the
shotgun's capsule separately, and prints per terrain the motors' share of the power, over the
whole spectrum and below 500 Hz, and the wheels' share of their own power below 500 Hz. A mix
at a given SNR hits the wheels harder by ``10 log10(wheel share)`` dB than the nominal SNR.

    python docs/experiments/motor_share.py
"""

from __future__ import annotations

import argparse

import numpy as np
import scipy.signal as sps

from terrain_gym.audio import SAMPLE_RATE
from terrain_gym.audio.controls import CONTROL_HOP, ControlStream
from terrain_gym.audio.renderer import AcousticRenderer
from terrain_gym.courses import make_course
from terrain_gym.simulator import SimConfig, TerrainSimulator
from terrain_gym.terrains import TERRAIN_NAMES


def main() -> None:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()  # no options: --help says what it does
    course = make_course("all_terrains", seed=0)
    with TerrainSimulator(course) as sim:
        sim.set_target_speed(0.6)
        sim.run_for(60.0)
        trace = sim.drain_trace()
    renderer = AcousticRenderer(course, "shotgun", seed=0)
    block = ControlStream(SimConfig().physics_hz).push(trace)  # the renderer's control points, once
    wheels = sum(renderer.spec.wheel_gain(w) * v.render(block) for w, v in enumerate(renderer.voices))
    motors = renderer.spec.motor_gain * renderer.motors.render(block)
    terrain = np.repeat(block.terrain_index[:-1, 0], CONTROL_HOP)  # the left wheel's, per sample
    for k, name in enumerate(TERRAIN_NAMES):
        here = terrain == k
        if here.sum() < SAMPLE_RATE:
            continue
        f, pw = sps.welch(wheels[here], SAMPLE_RATE, nperseg=4096)
        _, pm = sps.welch(motors[here], SAMPLE_RATE, nperseg=4096)
        low = f < 500.0
        print(f"{name:<18} motors {100 * pm.sum() / (pw.sum() + pm.sum()):5.1f} % of the power, "
              f"{100 * pm[low].sum() / (pw[low].sum() + pm[low].sum()):5.1f} % below 500 Hz; "
              f"wheels' power below 500 Hz {100 * pw[low].sum() / pw.sum():5.1f} %")


if __name__ == "__main__":
    main()
