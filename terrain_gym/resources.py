"""Access to the data files shipped in the ``terrain_gym.assets`` package."""

from __future__ import annotations

import contextlib
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Iterator


class CheckoutShadowError(FileNotFoundError):
    """A shipped file is missing because a source checkout's folder was imported, not the
    installed package: callers that say "not in this build" for a missing file pass it on."""


def checkout_shadow_error(what: str) -> CheckoutShadowError:
    """The error for a mapped-in sub-package (``terrain_gym.assets``, ``terrain_gym.benchmarks``)
    that is missing because a source checkout's bare ``terrain_gym/`` folder was imported
    (``python -m terrain_gym.cli`` from the checkout's root) instead of the installed package."""
    import terrain_gym

    return CheckoutShadowError(
        f"terrain_gym was imported from {Path(terrain_gym.__file__).parent}, which has no {what} "
        "(the checkout's folder shadows the installed package when Python runs from the checkout's "
        "root); use the terrain-gym command, or run Python from another folder, to load the installed "
        "package (pip install . or pip install -e . installs it)"
    )


def assets_path(*parts: str) -> Traversable:
    """Return a traversable for a file under the shipped ``assets/`` folder.

    Raises
    ------
    FileNotFoundError
        If the file is not part of the installed package, or the package was imported from a
        source checkout without its assets.
    """
    try:
        node = resources.files("terrain_gym.assets")
    except ModuleNotFoundError:
        raise checkout_shadow_error("assets") from None
    for part in parts:
        node = node.joinpath(part)
    if not node.is_file() and not node.is_dir():
        raise FileNotFoundError(
            f"asset {'/'.join(parts)!r} is not in the installed terrain_gym package; "
            "reinstall terrain-gym (pip install .) so its package data is present"
        )
    return node


def on_disk(node: Traversable) -> Path:
    """The filesystem path of a shipped asset (``node`` from :func:`assets_path`), for callers
    that keep the path beyond a context (a checkpoint, a policy file).

    Raises
    ------
    FileNotFoundError
        If the package is imported from somewhere that is not a folder (a zip file), where
        :func:`importlib.resources.as_file` would give a temporary copy, deleted on return.
    """
    if not isinstance(node, Path):
        raise FileNotFoundError(
            f"the shipped file {node.name!r} is inside {node!s}, not on disk (terrain_gym imported from a "
            "zip file?); install terrain-gym into a folder (pip install .) to use the shipped files"
        )
    return node


def shipped_file(*parts: str, missing: str) -> Path:
    """The filesystem path of a shipped file under ``assets/`` (a checkpoint, the policy), kept
    beyond any context; ``missing`` is the message when this build lacks it (a build without the
    trained files). A checkout shadowing the installed package raises its own error, since
    installing does not help there and running elsewhere does."""
    try:
        node = assets_path(*parts)
    except CheckoutShadowError:
        raise
    except FileNotFoundError:
        raise FileNotFoundError(missing) from None
    return on_disk(node)


@contextlib.contextmanager
def asset_file(*parts: str) -> Iterator[Path]:
    """Context manager giving a real filesystem path for an asset (for PyBullet's loaders)."""
    with resources.as_file(assets_path(*parts)) as path:
        yield Path(path)
