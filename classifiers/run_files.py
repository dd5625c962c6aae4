"""The files of a ``train-classifier`` run, named without importing torch (the CLI's Ctrl-C
handler names them while the command may still be importing it)."""

from __future__ import annotations

import os
from pathlib import Path


def last_checkpoint_path(out: str | os.PathLike[str]) -> Path:
    """The file an interrupted run of ``--out out`` resumes from: ``NAME.last.pt`` for
    ``NAME.pt``, else ``out`` + ``.last.pt`` (``m_lr0.01`` and ``m_lr0.05`` had shared
    ``m_lr0.last.pt``)."""
    out = Path(out)
    return out.with_name(out.name.removesuffix(".pt") + ".last.pt")
