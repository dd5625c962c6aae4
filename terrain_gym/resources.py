"""Access to the data files shipped in the ``terrain_gym.assets`` package."""

from __future__ import annotations

import contextlib
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Iterator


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
        # The assets/ folder is mapped in as terrain_gym.assets by the installation; a source
        # checkout's terrain_gym/ imported directly (python -m from the checkout) has no such
        # sub-package.
        import terrain_gym

        raise FileNotFoundError(
            f"terrain_gym was imported from {Path(terrain_gym.__file__).parent}, which has no assets "
            "(the checkout's folder shadows the installed package when Python runs from the checkout's "
            "root); use the terrain-gym command, or run Python from another folder, to load the installed "
            "package (pip install . or pip install -e . installs it)"
        ) from None
    for part in parts:
        node = node.joinpath(part)
    if not node.is_file() and not node.is_dir():
        raise FileNotFoundError(
            f"asset {'/'.join(parts)!r} is not in the installed terrain_gym package; "
            "reinstall terrain-gym (pip install .) so its package data is present"
        )
    return node


@contextlib.contextmanager
def asset_file(*parts: str) -> Iterator[Path]:
    """Context manager giving a real filesystem path for an asset (for PyBullet's loaders)."""
    with resources.as_file(assets_path(*parts)) as path:
        yield Path(path)
