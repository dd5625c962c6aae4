"""Planning one generator episode: a class-balanced random course and its speed profile.

Every episode drives each of the nine classes once, in a seeded random order, for about the
same time: a segment's length is its cruising speed times the per-class time, so slow and
fast segments hold the same number of clips and the classes stay balanced. Speeds are drawn
from 0.1-1.2 m/s per segment (the robot accelerates and brakes between them at the
controller's ramp), and some segments hold a stop in the middle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from terrain_gym.courses import MIN_SEGMENT_M, Segment
from terrain_gym.robot import robot_geometry
from terrain_gym.terrains import TERRAIN_NAMES

SPEED_RANGE_MPS = (0.1, 1.2)
STOP_PROBABILITY = 0.25
"""Share of segments with a stop (the paper's recordings include the robot starting and stopping)."""
STOP_RANGE_S = (0.5, 2.0)


@dataclass(frozen=True)
class EpisodePlan:
    """What one episode drives.

    Attributes
    ----------
    index : episode number in the dataset.
    seed : seed of the course (patch parameters, surfaces) and of the sound.
    segments : the course, one segment per class.
    speeds_mps : cruising speed on each segment.
    stops_s : length of the stop in the middle of each segment (0: no stop).
    """

    index: int
    seed: int
    segments: tuple[Segment, ...]
    speeds_mps: tuple[float, ...]
    stops_s: tuple[float, ...]

    @property
    def nominal_s(self) -> float:
        return float(sum(s.length_m / v for s, v in zip(self.segments, self.speeds_mps)) + sum(self.stops_s))


def spawn_offset_m() -> float:
    """Distance from the course start to the drive axle when the robot spawns (see
    :meth:`TerrainSimulator._spawn_robot`: chassis rear 0.05 m inside the course)."""
    g = robot_geometry()
    return 0.05 + 0.5 * g.length_m + g.axle_ahead_m


def plan_episode(seed: int, index: int, seconds_per_class: float = 6.0) -> EpisodePlan:
    """The plan of episode ``index`` of a dataset generated with ``seed`` (pure function)."""
    rng = np.random.default_rng([seed, index, 0xDA7A])
    order = rng.permutation(len(TERRAIN_NAMES))
    speeds = rng.uniform(*SPEED_RANGE_MPS, size=len(order))
    stops = np.where(rng.random(len(order)) < STOP_PROBABILITY, rng.uniform(*STOP_RANGE_S, size=len(order)), 0.0)
    lengths = [max(MIN_SEGMENT_M, v * seconds_per_class) for v in speeds]
    lengths[0] += spawn_offset_m()  # the robot starts with its axle this far into the course
    segments = tuple(Segment(TERRAIN_NAMES[k], float(round(length, 2))) for k, length in zip(order, lengths))
    return EpisodePlan(
        index=index,
        seed=int(rng.integers(0, 2**31 - 1)),
        segments=segments,
        speeds_mps=tuple(float(v) for v in speeds),
        stops_s=tuple(float(s) for s in stops),
    )


def check_distinct_courses(seed: int, n_episodes: int) -> None:
    """Raise ``ValueError`` if two of the dataset's episodes draw the same course seed.

    An episode's surfaces (every patch's parameters and profile) follow from its 31-bit course
    seed, so two episodes with one seed would drive the same locations, perhaps in two splits.
    Among n episodes that happens with probability about n^2 / 2^32: one in 1,000 for 2,000
    episodes (30 hours at 54 s an episode), one in 100 for 100 hours, one in eleven for 20,000; the generator then refuses the seed.
    """
    first: dict[int, int] = {}
    for index in range(n_episodes):
        course_seed = plan_episode(seed, index).seed
        if course_seed in first:
            share = 1.0 - math.exp(-n_episodes**2 / 2**32)  # of the seeds that collide among this many
            remedy = (f"choose another --seed{f' (about {share:.0%} of seeds collide among {n_episodes} episodes)' if share > 0.05 else ''}"
                      if share <= 0.5 else
                      f"among {n_episodes} episodes about {share:.0%} of seeds collide (31-bit course seeds): a dataset "
                      "keeps its locations distinct up to about 300 hours (20,000 episodes); generate fewer --hours")
            raise ValueError(
                f"episodes {first[course_seed]} and {index} of --seed {seed} draw the same course seed "
                f"({course_seed}), so they would drive the same surfaces (one location in two episodes, "
                f"perhaps in two splits); {remedy}"
            )
        first[course_seed] = index


def assign_splits(n_episodes: int, seed: int, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)) -> list[str]:
    """Split of each episode: a seeded permutation, val and test at least one episode each
    once there are three episodes. Episodes are the split unit, and every episode's patches
    are its own locations, so no location is ever shared between splits (the paper's rule)."""
    if n_episodes < 1:
        raise ValueError("a dataset needs at least one episode")
    order = np.random.default_rng([seed, 0x5B17]).permutation(n_episodes)
    n_test = max(1, int(round(fractions[2] * n_episodes))) if n_episodes >= 3 else 0
    n_val = max(1, int(round(fractions[1] * n_episodes))) if n_episodes >= 3 else 0
    splits = ["train"] * n_episodes
    for rank, episode in enumerate(order):
        if rank < n_test:
            splits[episode] = "test"
        elif rank < n_test + n_val:
            splits[episode] = "val"
    return splits
