"""Argument checks shared by the subcommands of ``terrain-gym`` and the functions behind them."""

from __future__ import annotations

import argparse
import math
import operator

import numpy as np

SOURCES_HELP = ("the sound sources: all, or the wheels, the motors or one wheel alone (a stem of the same drives, clip "
                "for clip; train-classifier --ego-noise takes a motors stem, --wheel-balance a left- or right-wheel one)")
DEMAND_HELP = "a DEMAND folder (any layout): its recordings replace the synthetic stand-ins; white stays synthetic"
"""Help texts of options that several subcommands share (``terrain_gym.cli``, ``agents.commands``)."""


def check_seed(value: object, what: str = "seed") -> int:
    """Return ``value`` as a seed: a whole number >= 0 (an int or a numpy integer, what numpy's
    generators take); else raise ``ValueError`` naming ``what``."""
    try:
        seed = -1 if isinstance(value, bool) else operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        seed = -1
    if seed < 0:
        raise ValueError(f"{what} must be a whole number >= 0, got {value!r}")
    return seed


def seed_arg(text: str) -> int:
    """argparse type of every ``--seed``: :func:`check_seed` of the parsed number."""
    try:
        return check_seed(int(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text!r}") from None


def check_number(value: object, what: str, low: float = 0.0, high: float = math.inf, *,
                 open_low: bool = False) -> float:
    """Return ``value`` as a float if it is a finite number (not a bool) in ``[low, high]``
    (``(low, high]`` with ``open_low``); else raise ``ValueError`` naming ``what`` and the range."""
    ok = (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
          and (low < value if open_low else low <= value) and value <= high)
    if not ok:
        if high == math.inf and low == 0.0:
            allowed = "a positive finite number" if open_low else "a finite number >= 0"
        else:
            allowed = f"a number in {'(' if open_low else '['}{low:g}, {high:g}]"
        raise ValueError(f"{what} must be {allowed}, got {value!r}")
    return float(value)  # type: ignore[arg-type]


def check_whole(value: object, what: str, minimum: int = 1, *, numpy: bool = False) -> int:
    """Return ``value`` if it is a whole number (an int, or with ``numpy`` a numpy integer; not
    a bool) of at least ``minimum``; else raise ``ValueError`` naming ``what``."""
    kinds = (int, np.integer) if numpy else (int,)
    if isinstance(value, bool) or not isinstance(value, kinds) or value < minimum:
        raise ValueError(f"{what} must be a whole number >= {minimum}, got {value!r}")
    return int(value)


def check_bool(value: object, what: str, *, numpy: bool = False) -> bool:
    """Return ``value`` if it is True or False (with ``numpy``, a numpy bool too); else raise
    ``ValueError``: ``bool("no")`` is True, so a string must not be taken for a switch."""
    if not isinstance(value, (bool, np.bool_) if numpy else bool):
        raise ValueError(f"{what} must be True or False, got {value!r}")
    return bool(value)
