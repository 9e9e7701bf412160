"""Per-world random streams seen as one generator over a world-major row axis.

The engine's kernels draw every random number before they run, with ``rng.random(size)`` /
``rng.integers(low, high, size)`` where ``size[0]`` is the number of rows (robots of all worlds,
or worlds). :class:`WorldStreams` draws each world's rows from that world's own
``numpy.random.Generator``, in world order, with the shapes the single environment draws, so
world ``k`` seeded with ``s`` follows the single environment reset with seed ``s``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["WorldStreams"]


class WorldStreams:
    """One generator per world, seen as a generator over a world-major robot axis.

    The kernels draw with ``rng.random(size)`` / ``rng.integers(low, high, size)`` where
    ``size[0]`` is the number of rows (robots, or worlds); this object draws each world's rows
    from that world's generator, in world order, with the shape the single environment would
    draw for that world, and stacks them.

    Parameters
    ----------
    rngs : sequence of numpy.random.Generator
        One per world.
    row_world : (n_rows,) int
        The world of each row, non-decreasing.
    shared : bool
        Common random numbers: each world draws one row and every row of that world gets it
        (the single environment's ``rng.random((1, n))`` broadcast over its robots).
    """

    def __init__(self, rngs, row_world: np.ndarray, shared: bool = False):
        self._rngs = rngs
        self.row_world = np.asarray(row_world, dtype=np.intp)
        counts = np.bincount(self.row_world, minlength=len(rngs))
        worlds = np.flatnonzero(counts)
        ends = np.cumsum(counts[worlds])
        # (world, first row, end row) of each world with rows, in world order
        self._blocks = list(zip(worlds.tolist(), (ends - counts[worlds]).tolist(), ends.tolist()))
        self._shared = shared

    def _size(self, size) -> tuple:
        size = (size,) if np.isscalar(size) else tuple(size)
        if size[0] != len(self.row_world):
            raise ValueError(f"size: {len(self.row_world)} rows expected, got {size}")
        return size

    def random(self, size) -> np.ndarray:
        """Uniforms in [0, 1): ``(n_rows, ...)`` float64.

        One ``Generator.random(out=...)`` per world, straight into place (with ``shared``, into
        the world's first row, then copied to its other rows).
        """
        size = self._size(size)
        out = np.empty(size)
        for k, start, stop in self._blocks:
            if self._shared:
                self._rngs[k].random(out=out[start:start + 1])
                out[start + 1:stop] = out[start]
            else:
                self._rngs[k].random(out=out[start:stop])
        return out

    def integers(self, low, high=None, size=None) -> np.ndarray:
        """Integers in [low, high): ``(n_rows, ...)`` int64."""
        size = self._size(size)
        out = np.empty(size, dtype=np.int64)
        for k, start, stop in self._blocks:
            shape = (1 if self._shared else stop - start, *size[1:])
            out[start:stop] = self._rngs[k].integers(low, high, size=shape)
        return out

    def subset(self, rows) -> WorldStreams:
        """The streams of ``rows`` (ascending indices into this object's rows)."""
        return WorldStreams(self._rngs, self.row_world[rows], self._shared)

    def shared(self) -> WorldStreams:
        """The same rows with common random numbers per world (see ``shared``)."""
        return WorldStreams(self._rngs, self.row_world, True)
