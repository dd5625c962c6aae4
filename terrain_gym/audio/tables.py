"""Counter-based random numbers for chunk-exact audio: values addressed by absolute sample index."""

from __future__ import annotations

import numpy as np

NOISE_TABLE_LEN = 1 << 17
NOISE_BLOCK = 4096


class NoiseTable:
    """Seeded random numbers addressed by absolute sample index (counter-based).

    ``values(stream, n0, n)`` returns the numbers of samples ``n0 .. n0 + n - 1`` of a stream;
    each 4096-sample block starts at a hashed offset into a fixed table, so any sample's
    value depends only on the seed, the stream and its index.
    """

    def __init__(self, seed: int) -> None:
        rng = np.random.default_rng([seed, 0x5EED])
        self.gaussian = rng.standard_normal(NOISE_TABLE_LEN).astype(np.float32)
        self.uniform = rng.random(NOISE_TABLE_LEN).astype(np.float32)
        self._key = int(rng.integers(1, 2**31))

    def _indices(self, stream: int, n0: int, n: int) -> np.ndarray:
        idx = np.arange(n0, n0 + n, dtype=np.int64)
        block = idx // NOISE_BLOCK
        mixed = (block * 0x9E3779B1 + stream * 0x85EBCA77 + self._key) % 2_147_483_647
        offset = (mixed * 48271) % NOISE_TABLE_LEN
        return (offset + idx % NOISE_BLOCK) % NOISE_TABLE_LEN

    def normal(self, stream: int, n0: int, n: int) -> np.ndarray:
        return self.gaussian[self._indices(stream, n0, n)]

    def uniform01(self, stream: int, n0: int, n: int) -> np.ndarray:
        return self.uniform[self._indices(stream, n0, n)]
