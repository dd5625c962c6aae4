"""Carried-state ``sosfilt`` for the renderer's many one-second calls."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.signal import sosfilt


def _scipy_kernel() -> Callable[[np.ndarray, np.ndarray, np.ndarray], None] | None:
    """scipy's compiled kernel behind ``sosfilt``, which filters in place (private: checked
    against ``sosfilt`` once, and not used where it is missing, takes other arguments or differs)."""
    try:
        from scipy.signal._sosfilt import _sosfilt as kernel

        sos = np.array([[0.2, 0.3, 0.1, 1.0, -0.5, 0.2]] * 2)
        x, zi = np.linspace(-1.0, 1.0, 16), np.full((2, 2), 0.1)
        want, want_zi = sosfilt(sos, x, zi=zi)
        y, z = x.copy()[None], zi.copy()[None]
        kernel(sos, y, z)
    except (ImportError, TypeError, ValueError):
        return None
    return kernel if np.array_equal(y[0], want) and np.array_equal(z[0], want_zi) else None


_KERNEL = _scipy_kernel()


def sosfilt_carried(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.signal.sosfilt(sos, x, zi=zi)`` for 1-D ``x`` and float64 ``sos`` and ``zi``, bit for
    bit, in float64; ``zi`` is left as it is. The public function spends about 80 us a call
    checking and reshaping its arguments, as long as it takes to filter 4,000 samples, and the
    renderer calls it four times per second of audio."""
    if _KERNEL is None:
        return sosfilt(sos, np.asarray(x, dtype=np.float64), zi=zi)
    y = np.array(x, dtype=np.float64)[None]  # copies: the kernel filters in place
    z = np.array(zi, dtype=np.float64)[None]
    _KERNEL(np.ascontiguousarray(sos, dtype=np.float64), y, z)
    return y[0], z[0]
