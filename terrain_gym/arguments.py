"""Argument checks shared by the subcommands of ``terrain-gym`` and the functions behind them."""

from __future__ import annotations

import argparse
import operator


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
