"""Argument types shared by the subcommands of ``terrain-gym`` (argparse ``type=`` callables)."""

from __future__ import annotations

import argparse


def seed_arg(text: str) -> int:
    """argparse type of every ``--seed``: a whole number >= 0 (numpy's generators take no other)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {value}")
    return value
