"""The two floors every timing of ``infogather bench`` is divided by.

* **dense floor**: the dense kernels any implementation of the dense formulation must run for
  these shapes, per robot, each written into a preallocated output (no allocation is timed): the
  ``(n_x x (n_w (V - 1) + 1)) @ ((n_w (V - 1) + 1) x n_y)`` product giving ``log pi`` (eq. 20,
  reduced one-hot), one in-place ``exp`` over ``n_x x n_y``, and the
  ``(n_x x n_y) @ (n_y x (K (V - 1) + 1))`` reduction onto the observations of the ``K``
  footprint cells (``K`` the largest footprint at the timed step) that the gradient (eq. 12)
  needs. It is the faster of a loop over robots on one reused buffer and chunks of robots in
  batched products, in the scenario's compute dtype;
* **compiled floor**: the eq. (20)/(11) arithmetic per robot in the factored form that
  ``information.prepare`` runs first -- group code tables and the ``B'`` rows written out into
  preallocated buffers (:func:`infogather_env.information.factored_chain`) -- over the given
  robots' state samples and weights, with a log belief drawn uniformly in ``[log 0.05, 0]``.
"""

from __future__ import annotations

import numpy as np

from .. import information
from .._blas import single_threaded
from .timing import median_thread_time

__all__ = ["floor_arrays", "floor_kernels", "floor_time", "compiled_floor_time", "reduction_width"]

CHUNK_ELEMENTS = 262_144  # robots per batched chunk * n_x * n_y: the chunk stays in cache


def floor_arrays(n_robots: int, nx: int, ny: int, n_cells: int, n_values: int, n_reduce: int,
                 rng, dtype=np.float64) -> dict:
    """The dense floor's inputs and preallocated outputs (module docstring).

    Parameters
    ----------
    n_reduce : int
        The reduction width ``K (V - 1) + 1``.
    rng : numpy.random.Generator

    Returns
    -------
    dict
        ``h`` ``(n_robots, n_x, n_w (V - 1) + 1)`` (reduced one-hot states and a column of
        ones), ``d`` ``(n_robots, n_w (V - 1) + 1, n_y)``, ``y`` ``(n_robots, n_y, n_reduce)``,
        and the outputs ``buffer`` ``(n_robots, n_x, n_y)`` and ``reduced``
        ``(n_robots, n_x, n_reduce)``, all in ``dtype``.
    """
    inner = n_cells * (n_values - 1) + 1
    states = rng.integers(0, n_values, size=(n_robots, nx, n_cells))
    h = np.empty((n_robots, nx, inner), dtype=dtype)
    hot = states[..., None] == np.arange(1, n_values)
    h[:, :, :-1] = hot.reshape(n_robots, nx, -1)
    h[:, :, -1] = 1.0
    d = -rng.random((n_robots, inner, ny)).astype(dtype)
    y = rng.integers(0, 2, size=(n_robots, ny, n_reduce)).astype(dtype)
    return {
        "h": h, "d": d, "y": y,
        "buffer": np.empty((n_robots, nx, ny), dtype=dtype),
        "reduced": np.empty((n_robots, nx, n_reduce), dtype=dtype),
    }


def floor_kernels(arrays: dict, batch: int | None = None) -> None:
    """Run the floor's kernels once: per robot (``batch=None``) or in chunks of ``batch`` robots."""
    h, d, y, buf, red = (arrays[k] for k in ("h", "d", "y", "buffer", "reduced"))
    n = len(h)
    if batch is None:
        x, r = buf[0], red[0]  # one reused buffer: the cache-friendliest form
        for i in range(n):
            np.matmul(h[i], d[i], out=x)  # eq. (20): log pi, reduced one-hot
            np.exp(x, out=x)
            np.matmul(x, y[i], out=r)  # eq. (12): onto the footprint's observations
        return
    for s in range(0, n, batch):
        sl = slice(s, min(n, s + batch))
        x = buf[sl]
        np.matmul(h[sl], d[sl], out=x)
        np.exp(x, out=x)
        np.matmul(x, y[sl], out=red[sl])


def floor_time(n_robots: int, nx: int, ny: int, n_cells: int, n_values: int, repeats: int, rng,
               n_reduce: int | None = None, dtype=np.float64) -> float:
    """Median seconds of the dense per-robot kernels (module docstring): the faster form."""
    n_reduce = n_cells * (n_values - 1) + 1 if n_reduce is None else n_reduce
    arrays = floor_arrays(n_robots, nx, ny, n_cells, n_values, n_reduce, rng, dtype)
    chunk = min(n_robots, max(1, CHUNK_ELEMENTS // max(1, nx * ny)))
    best = np.inf
    with single_threaded():
        for batch in (None, chunk) if chunk > 1 else (None,):
            floor_kernels(arrays, batch)
            best = min(best, median_thread_time(lambda b=batch: floor_kernels(arrays, b), repeats))
    return float(best)


def compiled_floor_time(states: np.ndarray, log_weights: np.ndarray, n_values: int, ny: int,
                        repeats: int, rng, dtype=np.float64) -> float:
    """Median seconds of :func:`information.factored_chain` over these robots (the compiled floor).

    Parameters
    ----------
    states : (n_robots, n_x, n_w) int8
        The robots' state samples.
    log_weights : (n_robots, n_x)
    ny : int
        ``n_y``.
    rng : numpy.random.Generator
        Draws the log belief ``(n_robots, n_w V, n_y)``, uniform in ``[log 0.05, 0]``.
    """
    n, nx, nw = states.shape
    log_belief = np.log(rng.uniform(0.05, 1.0, size=(n, nw * n_values, ny)))
    beta = np.ones(n)
    out = np.empty((n, nx, ny), dtype=dtype)
    row_scale = np.empty((n, nx))

    def chain():
        # eq. (20) and eq. (11)'s B = r B' at c_k, group tables written out
        information.factored_chain(states, log_weights, log_belief, beta, n_values, out, row_scale)

    chain()  # compiled (or loaded from the cache) before timing
    return median_thread_time(chain, repeats)


def reduction_width(positions: np.ndarray, rows: np.ndarray, sensors, n_values: int) -> int:
    """``K (V - 1) + 1`` for the largest footprint ``K`` among these robots.

    Parameters
    ----------
    positions : (n, 2) float64
        The robots' configurations.
    rows : (n,) int64
        Their rows in ``sensors``.
    sensors : sensors.SensorArray
    n_values : int
        ``V``.
    """
    q = sensors.accuracy(positions, rows)  # (n, n_w): 1/V outside the footprint
    k = int((q != 1.0 / n_values).sum(axis=1).max()) if len(rows) else 0
    return k * (n_values - 1) + 1
