"""Carried-state ``sosfilt`` for the renderer's many one-second calls."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.signal import sosfilt


def _scipy_kernel() -> Callable[[np.ndarray, np.ndarray, np.ndarray], None] | None:
    """scipy's compiled kernel behind ``sosfilt``, which filters in place (private: checked
    against ``sosfilt`` once, and not used where it is missing, takes other arguments or differs).

    The check filters as many signals as sections (two), so that a kernel reading its state in
    another axis order stays inside the arrays (it indexes without bounds checks) and differs;
    any exception the private function raises means the public one is used."""
    try:
        from scipy.signal._sosfilt import _sosfilt as kernel

        sos = np.array([[0.2, 0.3, 0.1, 1.0, -0.5, 0.2], [0.7, -0.4, 0.25, 1.0, 0.3, 0.1]])
        x = np.random.default_rng(0).standard_normal((2, 64))
        zi = np.array([[[0.1, -0.2], [0.3, 0.05]], [[-0.15, 0.2], [0.0, 0.4]]])  # (signals, sections, 2)
        want, want_zi = sosfilt(sos, x, axis=-1, zi=zi.transpose(1, 0, 2))  # sosfilt's zi: (sections, signals, 2)
        y, z = x.copy(), zi.copy()
        kernel(sos, y, z)
        ok = np.array_equal(y, want) and np.array_equal(z, want_zi.transpose(1, 0, 2))
    except Exception:  # noqa: BLE001 - whatever the private function raises: the public one is used
        return None
    return kernel if ok else None


_KERNEL = _scipy_kernel()


def sosfilt_carried(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.signal.sosfilt(sos, x, zi=zi)`` for 1-D ``x`` and float64 ``sos`` and ``zi``, bit for
    bit, in float64; ``zi`` is left as it is. The public function spends about 80 us a call
    checking and reshaping its arguments, as long as it takes to filter 4,000 samples, and the
    renderer calls it four times per second of audio. Arguments of other shapes go to the public
    function, which refuses them (the kernel would read and write past the arrays)."""
    sos, zi = np.asarray(sos), np.asarray(zi)
    if _KERNEL is None or np.ndim(x) != 1 or sos.ndim != 2 or sos.shape[1] != 6 or zi.shape != (len(sos), 2):
        return sosfilt(sos, np.asarray(x, dtype=np.float64), zi=zi)
    y = np.array(x, dtype=np.float64)[None]  # copies: the kernel filters in place
    z = np.array(zi, dtype=np.float64)[None]
    _KERNEL(np.ascontiguousarray(sos, dtype=np.float64), y, z)
    return y[0], z[0]
