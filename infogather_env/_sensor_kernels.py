"""Compiled kernel of the cell measurement probabilities and their gradient (Sec. V-A).

:func:`accuracy_kernel` is ``sensors.accuracy_and_gradient``'s arithmetic, one robot per
``numba.prange`` iteration: iteration ``i`` writes row ``i`` of the outputs only, so the results
do not depend on the number of threads. The row's arithmetic (:func:`_accuracy_row`) is compiled
on first use (``cache=True``, one set of argument types: ``float64`` arrays, ``bool`` switches)
into two kernels: parallel, and serial (:func:`accuracy_kernel_serial`) for the small calls of
one world, where waking the other threads would cost more than the arithmetic (two functions,
not one compiled twice: numba's disk cache would hand either the other's code). The caller
allocates the outputs; without the gradient ``dq`` is a ``(0, 0, 0)`` placeholder that is never
touched.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["PARALLEL_MIN_CELLS", "accuracy_kernel", "accuracy_kernel_serial"]

#: calls over fewer robot-cell pairs than this run the serial kernel
PARALLEL_MIN_CELLS = 4096


@numba.njit(cache=True, nogil=True)
def _accuracy_row(i, positions, centers, radii, max_accuracy, min_accuracy, smooth_edge, gradient, q, dq):
    """Row ``i`` of :func:`accuracy_kernel`'s outputs."""
    r = radii[i]
    amp = max_accuracy[i] - min_accuracy
    for m in range(q.shape[1]):
        ox = positions[i, 0] - centers[m, 0]
        oy = positions[i, 1] - centers[m, 1]
        dist = np.sqrt(ox * ox + oy * oy)
        s = dist / r
        inside = s < 1.0
        if not inside:
            q[i, m] = min_accuracy
        elif smooth_edge:
            q[i, m] = min_accuracy + amp * ((1.0 - s) * (1.0 - s))
        else:
            q[i, m] = min_accuracy + amp * (1.0 - s * s)
        if not gradient:
            continue
        if not inside or dist == 0.0:  # d = 0: g'(0) times the zero vector (sensors.py)
            dq[i, m, 0] = 0.0
            dq[i, m, 1] = 0.0
            continue
        dg = -2.0 * (1.0 - s) if smooth_edge else -2.0 * s
        # d q / d c = amp g'(s) (1 / r) (c - center) / d
        slope = amp * dg / r
        dq[i, m, 0] = slope * (ox / dist)
        dq[i, m, 1] = slope * (oy / dist)


@numba.njit(cache=True, nogil=True, parallel=True)
def accuracy_kernel(positions, centers, radii, max_accuracy, min_accuracy, smooth_edge, gradient, q, dq):
    """``q[i, m]`` and, with ``gradient``, ``dq[i, m] = d q[i, m] / d c[i]`` (module ``sensors``).

    Parameters
    ----------
    positions : (n, 2) float64
    centers : (n_w, 2) float64
    radii, max_accuracy : (n,) float64
    min_accuracy : float
    smooth_edge : bool
        The ``"smooth_edge"`` fall-off ``g(s) = (1 - s)**2``, else ``"quadratic"`` ``1 - s**2``.
    gradient : bool
    q : (n, n_w) float64, written
    dq : (n, n_w, 2) float64, written with ``gradient`` (zero outside the footprint)
    """
    for i in numba.prange(q.shape[0]):
        _accuracy_row(i, positions, centers, radii, max_accuracy, min_accuracy, smooth_edge, gradient, q, dq)


@numba.njit(cache=True, nogil=True)
def accuracy_kernel_serial(positions, centers, radii, max_accuracy, min_accuracy, smooth_edge, gradient, q,
                           dq):
    """:func:`accuracy_kernel` on the calling thread (the small calls of one world)."""
    for i in range(q.shape[0]):
        _accuracy_row(i, positions, centers, radii, max_accuracy, min_accuracy, smooth_edge, gradient, q, dq)
