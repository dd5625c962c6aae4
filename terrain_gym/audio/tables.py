"""Counter-based random numbers for chunk-exact audio: values addressed by absolute sample index."""

from __future__ import annotations

import numpy as np

NOISE_TABLE_LEN = 1 << 17
NOISE_BLOCK = 4096


class NoiseTable:
    """Seeded random numbers addressed by absolute sample index (counter-based).

    ``normal(stream, n0, n)`` and ``uniform01(...)`` return the numbers of samples
    ``n0 .. n0 + n - 1`` of a stream. Each 4096-sample block of a stream is a slice of a fixed
    seeded table starting at an offset hashed from (stream, block), so a sample's value
    depends only on the seed, the stream and its index, never on how a signal was chunked.
    """

    def __init__(self, seed: int) -> None:
        rng = np.random.default_rng([seed, 0x5EED])
        gaussian = rng.standard_normal(NOISE_TABLE_LEN).astype(np.float32)
        uniform = rng.random(NOISE_TABLE_LEN).astype(np.float32)
        # Padded by one block so that a block's slice never wraps.
        self._gaussian = np.concatenate([gaussian, gaussian[:NOISE_BLOCK]])
        self._uniform = np.concatenate([uniform, uniform[:NOISE_BLOCK]])
        self._key = int(rng.integers(1, 2**31))

    def _offset(self, stream: int, block):  # block: an int or an int64 array
        mixed = (block * 0x9E3779B1 + stream * 0x85EBCA77 + self._key) % 2_147_483_647
        return (mixed * 48271) % NOISE_TABLE_LEN

    def _read(self, table: np.ndarray, stream: int, n0: int, n: int) -> np.ndarray:
        if n0 < 0 or n < 0:
            raise ValueError(f"sample range must be non-negative, got start {n0}, length {n}")
        pieces = []
        pos, end = n0, n0 + n
        while pos < end:
            block, inside = divmod(pos, NOISE_BLOCK)
            take = min(NOISE_BLOCK - inside, end - pos)
            start = self._offset(stream, block) + inside
            pieces.append(table[start : start + take])
            pos += take
        return np.concatenate(pieces) if pieces else np.zeros(0, dtype=np.float32)

    def uniform01_at(self, stream: int, samples: np.ndarray) -> np.ndarray:
        """The uniform [0, 1) values of ``stream`` at the given absolute sample indices (the
        same numbers :meth:`uniform01` returns for them, without reading the samples between)."""
        samples = np.asarray(samples, dtype=np.int64)
        if samples.size and samples.min() < 0:
            raise ValueError("sample indices must be non-negative")
        block, inside = np.divmod(samples, NOISE_BLOCK)
        return self._uniform[self._offset(stream, block) + inside]  # int64 is exact below 2**31 blocks (years)

    def normal(self, stream: int, n0: int, n: int) -> np.ndarray:
        """Standard-normal float32 values of samples ``n0 .. n0 + n - 1`` of ``stream``."""
        return self._read(self._gaussian, stream, n0, n)

    def uniform01(self, stream: int, n0: int, n: int) -> np.ndarray:
        """Uniform [0, 1) float32 values of samples ``n0 .. n0 + n - 1`` of ``stream``."""
        return self._read(self._uniform, stream, n0, n)
