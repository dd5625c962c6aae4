"""Argument checks shared by the subcommands of ``terrain-gym`` and the functions behind them."""

from __future__ import annotations

import argparse
import math
import operator
import re
import sys
from collections.abc import Sequence
from decimal import Decimal
from typing import Any, NoReturn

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


def is_real(value: object, *, numpy: bool = False) -> bool:
    """Whether ``value`` is a real number other than a bool (with ``numpy``, numpy's integer and
    float scalars too): ``True`` is no 1 Hz or 1 s here."""
    kinds = (int, float, np.integer, np.floating) if numpy else (int, float)
    return isinstance(value, kinds) and not isinstance(value, (bool, np.bool_))


def check_number(value: object, what: str, low: float = 0.0, high: float = math.inf, *,
                 open_low: bool = False, numpy: bool = False) -> float:
    """Return ``value`` as a float if it is a finite number (not a bool; with ``numpy``, a numpy
    scalar too) in ``[low, high]`` (``(low, high]`` with ``open_low``); else raise ``ValueError``
    naming ``what`` and the range."""
    ok = (is_real(value, numpy=numpy) and math.isfinite(value)  # type: ignore[arg-type]
          and (low < value if open_low else low <= value) and value <= high)  # type: ignore[operator]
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


_PLAIN_NEGATIVE = re.compile(r"-\d+|-\d*\.\d+")
"""The forms of negative number that argparse takes for values before Python 3.14 (-10, -1.5)."""

_MISSING_VALUE = re.compile(r"expected (one|at most one|at least one|\d+) arguments?")
"""argparse's errors for an option short of its values, the error a misread number makes."""


def _negative_number(word: str) -> bool:
    """Whether ``word`` is a negative number as ``float()`` reads it (``-1e1``, ``-1_000``, ``-inf``)."""
    try:
        float(word)
    except ValueError:
        return False
    return word.startswith("-")


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser, taking a negative number in any form ``float()`` reads (``--snr -1e1``;
    ``-inf`` too, for the option's own check to refuse by name) for the value of an option that
    takes one.

    Before Python 3.14 argparse takes only ``-10`` and ``-1.5`` for negative numbers and any other
    word starting with '-' for an option, so ``--snr -1e1`` failed with "expected one argument":
    the value is passed on as ``--snr=-1e1``, argparse's own spelling for it. Where that cannot be
    done (an option of several numbers, an abbreviated option name), the error says how to write
    the number. The subparsers of ``add_subparsers()`` are of this class too (argparse's default)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._words: list[str] = []
        super().__init__(*args, **kwargs)

    def _takes_one(self) -> set[str]:
        """The option strings of the options that take one value (store, append; nargs "?"): from
        the parser's table, which also holds those added through an argument group, a mutually
        exclusive group or ``parents=`` (none of which calls this class's ``add_argument``)."""
        return {name for name, action in self._option_string_actions.items() if action.nargs in (None, "?")}

    def parse_known_args(self, args: Sequence[str] | None = None,  # type: ignore[override]  # one for
                         namespace: Any = None) -> tuple[Any, list[str]]:  # typeshed's three overloads
        words = sys.argv[1:] if args is None else list(args)
        takes_one = self._takes_one()
        joined: list[str] = []
        for word in words:
            if ("--" not in joined and joined and joined[-1] in takes_one
                    and _negative_number(word)):  # after "--", words are positionals
                joined[-1] = f"{joined[-1]}={word}"
            else:
                joined.append(word)
        self._words = joined
        return super().parse_known_args(joined, namespace)

    def error(self, message: str) -> NoReturn:
        # Only where an option lacked its value ("expected one argument", "expected 2 arguments"):
        # after "--" a word is a positional, and an unknown command or argument is another mistake.
        words = self._words[:self._words.index("--")] if "--" in self._words else self._words
        misread = [w for w in words if _negative_number(w) and not _PLAIN_NEGATIVE.fullmatch(w)
                   and sys.version_info < (3, 14)]  # 3.14's argparse takes every form for a number
        if misread and _MISSING_VALUE.search(message):  # an option of several numbers (--ego-noise-db -6e0 16), say
            try:
                number = Decimal(misread[0])
                plain = format(number, "f") if number.is_finite() else ""  # -1e1: -10; -inf has no such form
            except ArithmeticError:  # decimal.InvalidOperation: a form float() reads and Decimal does not
                plain = ""
            message += (f" ({misread[0]} reads as an option here, not as a number"
                        + (f": write it as {plain}" if _PLAIN_NEGATIVE.fullmatch(plain) else "") + ")")
        super().error(message)
