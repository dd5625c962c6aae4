"""The acoustic terrain model: wheel-terrain audio rendered from contact traces.

Modules: :mod:`~terrain_gym.audio.wavio` (reading and writing WAV files),
:mod:`~terrain_gym.audio.noise` (ambient noise, SNR mixing, the noise-aware sampler),
:mod:`~terrain_gym.audio.samplebank` (sample-based synthesis), :mod:`~terrain_gym.audio.procedural`
(contact-driven procedural synthesis), :mod:`~terrain_gym.audio.microphones` and
:mod:`~terrain_gym.audio.renderer` (the trace-to-clip pipeline shared by the environment and the
dataset generator).
"""

SAMPLE_RATE = 44_100
"""Audio sample rate in Hz (44.1 kHz mono, the paper's recordings)."""

SOURCES: tuple[str, ...] = ("all", "wheels", "motors", "left-wheel", "right-wheel")
"""What a renderer renders: every sound source, or one alone (a stem, for re-mixing augmentations):
both wheels, the motors, or one wheel (its terrain sound, without the other wheel's)."""

WHEEL_SOURCES: dict[str, tuple[int, ...]] = {"all": (0, 1), "wheels": (0, 1), "left-wheel": (0,), "right-wheel": (1,),
                                             "motors": ()}
"""The wheels (0 left, 1 right, as ``robot.WHEEL_JOINTS``) each ``SOURCES`` entry renders."""
