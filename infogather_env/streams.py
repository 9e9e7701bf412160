"""Per-world random streams seen as one generator over a world-major row axis.

The engine's kernels draw every random number before they run, with ``rng.random(size)`` /
``rng.integers(low, high, size)`` where ``size[0]`` is the number of rows (robots of all worlds,
or worlds). :class:`WorldStreams` draws each world's rows from that world's own
``numpy.random.Generator``, in world order, with the shapes the single environment draws, so
world ``k`` seeded with ``s`` follows the single environment reset with seed ``s``.

Large draws over many worlds may run on worker threads (:class:`DrawPool`, sized by the
calling thread's numba threads): ``Generator.random(out=...)`` releases the GIL, each world's
generator is used by one thread only and fills its own rows with the same call as without
threads, so the numbers do not depend on the number of threads.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

__all__ = ["DrawPool", "WorldStreams"]

#: draws of fewer numbers than this stay on the calling thread
THREADED_MIN_NUMBERS = 1 << 16


class DrawPool:
    """Worker threads for :meth:`WorldStreams.random`.

    Parameters
    ----------
    workers : int, optional
        Threads; default one per numba thread of the caller (``numba.get_num_threads()``, which
        an env's ``threads`` sets), followed as it changes.

    The threads are started on the first large draw; a copy (``copy.deepcopy``), a pickle or a
    forked child process starts without threads and makes its own.
    """

    def __init__(self, workers: int | None = None):
        if workers is not None and (isinstance(workers, bool) or int(workers) != workers or workers < 1):
            raise ValueError(f"workers: must be None or an integer >= 1, got {workers!r}")
        self._fixed = None if workers is None else int(workers)
        self._executor, self.workers, self._pid = None, 1, os.getpid()

    def executor(self) -> ThreadPoolExecutor | None:
        """The executor of ``workers`` threads, or ``None`` for one thread."""
        if self._fixed is None:
            import numba

            workers = numba.get_num_threads()
        else:
            workers = self._fixed
        if workers != self.workers or self._pid != os.getpid():  # resized, or a forked child
            if self._executor is not None and self._pid == os.getpid():
                self._executor.shutdown(wait=False)
            self._executor = ThreadPoolExecutor(workers) if workers > 1 else None
            self.workers, self._pid = workers, os.getpid()
        return self._executor

    def __deepcopy__(self, memo):
        return DrawPool(self._fixed)

    def __getstate__(self):
        return {"workers": self._fixed}

    def __setstate__(self, state):
        self.__init__(state["workers"])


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
    pool : DrawPool, optional
        Worker threads for large :meth:`random` draws over several worlds.
    """

    def __init__(self, rngs, row_world: np.ndarray, shared: bool = False, pool: DrawPool | None = None):
        self._rngs = rngs
        self.row_world = np.asarray(row_world, dtype=np.intp)
        self._shared = shared
        self._pool = pool
        self._block_list = None

    @property
    def _blocks(self) -> list:
        """``(world, first row, end row)`` of each world with rows, in world order."""
        if self._block_list is None:
            rows = self.row_world
            if len(rows) == 0:
                self._block_list = []
            elif rows[0] == rows[-1]:  # one world (the single environment)
                self._block_list = [(int(rows[0]), 0, len(rows))]
            else:
                starts = np.flatnonzero(np.diff(rows)) + 1
                edges = [0, *starts.tolist(), len(rows)]
                worlds = rows[edges[:-1]].tolist()
                self._block_list = list(zip(worlds, edges[:-1], edges[1:]))
        return self._block_list

    def _size(self, size) -> tuple:
        size = (size,) if np.isscalar(size) else tuple(size)
        if size[0] != len(self.row_world):
            raise ValueError(f"size: {len(self.row_world)} rows expected, got {size}")
        return size

    def random(self, size) -> np.ndarray:
        """Uniforms in [0, 1): ``(n_rows, ...)`` float64.

        One ``Generator.random(out=...)`` per world, straight into place (with ``shared``, into
        the world's first row, then copied to its other rows); a large draw over several worlds
        is split into contiguous runs of worlds, one per worker thread of the pool.
        """
        size = self._size(size)
        out = np.empty(size)
        blocks = self._blocks
        executor = None
        if self._pool is not None and len(blocks) > 1 and out.size >= THREADED_MIN_NUMBERS:
            executor = self._pool.executor()
        if executor is None:
            self._fill(out, blocks)
            return out
        # at most one run per thread, each of at least half the threshold's numbers
        n_runs = min(self._pool.workers, len(blocks), 2 * out.size // THREADED_MIN_NUMBERS)
        runs = np.array_split(np.arange(len(blocks)), n_runs)
        done = [executor.submit(self._fill, out, blocks[r[0]:r[-1] + 1]) for r in runs]
        for future in done:
            future.result()
        return out

    def _fill(self, out: np.ndarray, blocks: list) -> None:
        """Each world of ``blocks`` draws its rows of ``out`` from its own generator."""
        for k, start, stop in blocks:
            if self._shared:
                self._rngs[k].random(out=out[start:start + 1])
                out[start + 1:stop] = out[start]
            else:
                self._rngs[k].random(out=out[start:stop])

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
        return WorldStreams(self._rngs, self.row_world[rows], self._shared, self._pool)

    def shared(self) -> WorldStreams:
        """The same rows with common random numbers per world (see ``shared``)."""
        return WorldStreams(self._rngs, self.row_world, True, self._pool)
