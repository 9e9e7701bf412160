"""Compiled consensus of many small networks (numba): disk graphs, weights ``psi``, ``log pi``.

The kernels of :mod:`infogather_env.consensus` for the worlds of a world-batched simulation,
imported (and compiled, once per process, cached on disk) on first use. Every kernel is
parallel over an independent axis (the robots of all worlds, or the worlds) and each output
element is written by one iteration with a fixed order of summation, so the results do not
depend on the number of threads. Inputs are checked and outputs allocated by the callers.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["FLOODMAX", "METROPOLIS", "PARALLEL_MIN_WORK", "run", "disk_graphs", "block_csr",
           "world_weights", "apply_world_weights"]

#: rule codes of :func:`world_weights` (``consensus.RULES`` in order)
FLOODMAX, METROPOLIS = 0, 1
#: kernels with less work than this (pair tests or multiply-adds) run on the calling thread:
#: waking the other threads would cost more than the kernel itself
PARALLEL_MIN_WORK = 200_000

_parallel = numba.njit(cache=True, nogil=True, parallel=True)
_serial = numba.njit(cache=True, nogil=True)


def run(kernel, work: float, *args) -> None:
    """``kernel(*args)`` on the caller's numba threads, or on one thread below ``PARALLEL_MIN_WORK``.

    The results are the same either way (each output element is written by one iteration).
    """
    before = numba.get_num_threads() if work < PARALLEL_MIN_WORK else None
    if before is None or before == 1:  # parallel work, or a caller already on one thread
        kernel(*args)
        return
    numba.set_num_threads(1)
    try:
        kernel(*args)
    finally:
        numba.set_num_threads(before)


@_parallel
def disk_graphs(positions, member, radius2, adjacency, degree):
    """Every world's ideal disk graph among its member robots, and the neighbour counts.

    Parameters
    ----------
    positions : (W, n_r, 2) float64
    member : (W, n_r) bool
        Robots taking part; the others have no links.
    radius2 : float
        ``comm_radius ** 2``; robots exactly ``comm_radius`` apart are linked (inclusive).
    adjacency : (W, n_r, n_r) int8, output
        Symmetric 0/1 without self loops.
    degree : (W, n_r) int64, output
        ``|N[i]|``.
    """
    nw, nr = member.shape
    for row in numba.prange(nw * nr):
        w, i = row // nr, row % nr
        count = 0
        for j in range(nr):
            link = 0
            if member[w, i] and member[w, j] and i != j:
                dx = positions[w, i, 0] - positions[w, j, 0]
                dy = positions[w, i, 1] - positions[w, j, 1]
                if dx * dx + dy * dy <= radius2:
                    link = 1
            adjacency[w, i, j] = link
            count += link
        degree[w, i] = count


@_parallel
def block_csr(adjacency, flat, compact, indptr, indices):
    """Column indices of the block-diagonal CSR adjacency of the robots ``flat``.

    Parameters
    ----------
    adjacency : (W, n_r, n_r) int8
        Zero for robots not in ``flat``.
    flat : (n,) int64
        Flat world-major indices of the robots, ascending.
    compact : (W n_r,) int64
        Row of each flat index (``compact[flat] = arange(n)``).
    indptr : (n + 1,) int64
        Row starts (the cumulated neighbour counts).
    indices : (indptr[-1],) int32 or int64, output
        Neighbours in rows, ascending within each row (canonical CSR).
    """
    nr = adjacency.shape[1]
    for r in numba.prange(len(flat)):
        w, i = flat[r] // nr, flat[r] % nr
        k = indptr[r]
        for j in range(nr):
            if adjacency[w, i, j]:
                indices[k] = compact[w * nr + j]
                k += 1


@_serial
def _copy(src, dst):
    """``dst[...] = src`` for ``(n, n)`` arrays, as plain loops (array expressions compile slowly)."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[i, j] = src[i, j]


@_serial
def _neighbours(a):
    """Each robot's neighbours, ascending, as ``(start (n_r + 1,), index (sum |N|,))``."""
    nr = a.shape[0]
    start = np.zeros(nr + 1, dtype=np.int64)
    for i in range(nr):
        start[i + 1] = start[i]
        for v in range(nr):
            start[i + 1] += a[i, v] != 0
    index = np.empty(start[nr], dtype=np.int64)
    for i in range(nr):
        k = start[i]
        for v in range(nr):
            if a[i, v]:
                index[k] = v
                k += 1
    return start, index


@_serial
def _floodmax_psi(a, deg, n_rounds, psi, old):
    """One network's ``psi`` after ``n_rounds`` of eq. (15) then eq. (17); ``psi`` holds ``e_i``."""
    nr = len(deg)
    start, index = _neighbours(a)
    delta = np.empty(nr)
    for i in range(nr):
        delta[i] = deg[i] + 1.0  # delta_0 = |N[i]| + 1 (Algorithm 3's typo corrected)
    new = np.empty(nr)
    total = np.empty(nr)
    for _ in range(n_rounds):
        _copy(psi, old)
        for i in range(nr):
            # eq. (15): FloodMax first in every round (Remark 8)
            top = delta[i]
            for k in range(start[i], start[i + 1]):
                top = max(top, delta[index[k]])
            new[i] = top
        for i in range(nr):
            # eq. (17): psi <- a psi0 + b psi + c sum_N psi_v
            ca = (new[i] - delta[i]) / new[i]
            cb = (delta[i] - deg[i]) / new[i]
            cc = 1.0 / new[i]
            for col in range(nr):
                total[col] = 0.0
            for k in range(start[i], start[i + 1]):  # neighbours ascending: a fixed order
                v = index[k]
                for col in range(nr):
                    total[col] += old[v, col]
            for col in range(nr):
                psi[i, col] = (ca * (1.0 if col == i else 0.0) + cb * old[i, col]) + cc * total[col]
        for i in range(nr):
            delta[i] = new[i]


@_serial
def _metropolis_psi(a, deg, n_rounds, psi, old):
    """One network's ``psi`` after ``n_rounds`` Metropolis-Hastings rounds; ``psi`` holds ``e_i``."""
    nr = len(deg)
    start, index = _neighbours(a)
    weight = np.empty(len(index))  # W[i, v] = 1 / (1 + max(|N[i]|, |N[v]|)) for v in N[i]
    own = np.empty(nr)  # W[i, i] = 1 - sum_v W[i, v]
    for i in range(nr):
        off = 0.0
        for k in range(start[i], start[i + 1]):
            weight[k] = 1.0 / (1.0 + max(deg[i], deg[index[k]]))
            off += weight[k]
        own[i] = 1.0 - off
    for _ in range(n_rounds):
        _copy(psi, old)
        for i in range(nr):
            # psi <- W psi: the own term, then the neighbours ascending (a fixed order)
            for col in range(nr):
                psi[i, col] = own[i] * old[i, col]
            for k in range(start[i], start[i + 1]):
                v = index[k]
                for col in range(nr):
                    psi[i, col] += weight[k] * old[v, col]


@_parallel
def world_weights(adjacency, degree, n_rounds, rule, recompute, psi, beta):
    """Every world's consensus weights ``psi`` and exponents ``beta = 1 / max_v psi[i, v]``.

    Parameters
    ----------
    adjacency : (W, n_r, n_r) int8
        Each world's disk graph (robots absent from a world are rows without links).
    degree : (W, n_r) int64
        Row sums of ``adjacency``.
    n_rounds : int
        ``n_pi``.
    rule : int
        :data:`FLOODMAX` or :data:`METROPOLIS`.
    recompute : (W,) bool
        Worlds whose ``psi`` and ``beta`` are computed; the others keep what they hold.
    psi : (W, n_r, n_r) float64, output
        ``psi[w, i]`` is robot ``i``'s indexed vector ``psi[i]`` (started at ``e_i``).
    beta : (W, n_r) float64, output
    """
    for w in numba.prange(len(recompute)):
        if recompute[w]:
            _one_world(adjacency[w], degree[w], n_rounds, rule, psi[w], beta[w])


@_serial
def _one_world(a, degree, n_rounds, rule, psi, beta):
    """:func:`world_weights` of one world (its own scratch)."""
    nr = len(degree)
    deg = np.empty(nr)
    for i in range(nr):
        deg[i] = degree[i]
        for v in range(nr):
            psi[i, v] = 1.0 if v == i else 0.0  # psi_0 = e_i
    old = np.empty((nr, nr))
    if rule == METROPOLIS:
        _metropolis_psi(a, deg, n_rounds, psi, old)
    else:
        _floodmax_psi(a, deg, n_rounds, psi, old)
    for i in range(nr):
        top = 0.0
        for v in range(nr):
            top = max(top, psi[i, v])
        beta[i] = 1.0 / top  # beta[i] = 1 / ||psi[i]||_inf


@_parallel
def apply_world_weights(psi, log_pi0, flat, row_of, log_pi):
    """``log pi[i] = sum_v psi[i, v] log pi_0[v]`` (eq. 18 in log form) for the robots ``flat``.

    Parameters
    ----------
    psi : (W, n_r, n_r) float64
        From :func:`world_weights`; zero between robots of different components.
    log_pi0 : (n, F) float64
        The log beliefs of the robots ``flat``, one row each.
    flat : (n,) int64
        Flat world-major indices of the robots.
    row_of : (W n_r,) int64
        Row of ``log_pi0`` of each flat index (only read where ``psi`` is nonzero).
    log_pi : (n, F) float64, output
    """
    nr = psi.shape[1]
    for r in numba.prange(len(flat)):
        w, i = flat[r] // nr, flat[r] % nr
        coef = np.empty(nr)
        source = np.empty(nr, dtype=np.int64)
        m = 0
        for v in range(nr):  # v ascending: one order of summation whatever the threads
            if psi[w, i, v] != 0.0:  # psi[i, i] > 0: m >= 1
                coef[m], source[m] = psi[w, i, v], row_of[w * nr + v]
                m += 1
        _weighted_rows(coef, source, m, log_pi0, log_pi[r])


@_serial
def _weighted_rows(coef, source, m, rows, out):
    """``out = sum_{k < m} coef[k] rows[source[k]]``, two terms per pass over ``out``."""
    if m == 0:
        for f in range(len(out)):
            out[f] = 0.0
    elif m % 2:
        a, ca = rows[source[0]], coef[0]
        for f in range(len(out)):
            out[f] = ca * a[f]
    else:
        a, b, ca, cb = rows[source[0]], rows[source[1]], coef[0], coef[1]
        for f in range(len(out)):
            out[f] = ca * a[f] + cb * b[f]
    for k in range(2 - m % 2, m, 2):
        a, b, ca, cb = rows[source[k]], rows[source[k + 1]], coef[k], coef[k + 1]
        for f in range(len(out)):
            out[f] += ca * a[f] + cb * b[f]
