"""Compiled kernels of the sensor model and the weighted sample sets (Sec. V-A, eq. 14, 19-21, Algorithm 2).

The public functions of ``sensors`` and ``belief`` (and the engine) draw every random number
from their generators first, allocate the outputs, and call these kernels; nothing here draws
or allocates an output. Each kernel loops over robots with ``numba.prange``: iteration ``k``
reads and writes robot ``k``'s rows only, with its own scratch, so the results do not depend on
the number of threads. All kernels are compiled on first use (``cache=True``) for one set of
argument types: ``int8`` values, ``int64`` indices and shifts, ``float64`` everything else; an
unused optional array is passed as :func:`skipped` (a zero leading dimension).

Shapes: ``n`` robots, ``n_x`` state samples, ``n_y`` observation samples (or ``k`` readings),
``n_w`` cells, ``V`` values per cell.
"""

from __future__ import annotations

import numba
import numpy as np

_JIT = {"cache": True, "nogil": True}


def skipped(dtype=np.float64) -> np.ndarray:
    """The placeholder of an optional 3-d array a kernel skips: ``(0, 0, 0)``."""
    return np.zeros((0, 0, 0), dtype=dtype)


# --------------------------------------------------------------------------- per-row helpers
@numba.njit(**_JIT)
def keep_or_switch(x, u, shift, keep, n_values):
    """``x`` kept when ``u < keep``, else ``x + shift (mod V)``, ``shift`` in 1..V-1 (``1 - x`` for V = 2).

    Both the sensor (Sec. V-A, ``keep = q``) and the transition model (``keep = stay``). Written
    without branches (the comparison is a coin flip the processor cannot predict).
    """
    switch = np.int64(u >= keep)
    if n_values == 2:
        return x ^ switch
    r = x + switch * shift  # < 2 V
    return r - n_values * np.int64(r >= n_values)


@numba.njit(**_JIT)
def weights_cdf(log_weights, cdf):
    """``cdf (n_x,)``: cumulative ``exp(log_weights)``, divided by its last entry."""
    total = 0.0
    for j in range(log_weights.shape[0]):
        total += np.exp(log_weights[j])
        cdf[j] = total
    last = cdf[-1]
    for j in range(cdf.shape[0]):
        cdf[j] /= last


@numba.njit(**_JIT)
def guide_table(cdf, guide):
    """``guide[b]``: the first ``j`` with ``cdf[j] > b / n_b`` (at most ``n_x - 1``), ``n_b = len(guide)``."""
    nx, nb = cdf.shape[0], guide.shape[0]
    j = 0
    for b in range(nb):
        t = b / nb
        while j < nx - 1 and cdf[j] <= t:
            j += 1
        guide[b] = j


@numba.njit(**_JIT)
def search_right(cdf, guide, u):
    """The first ``j`` with ``cdf[j] > u`` (``searchsorted(side="right")``), at most ``n_x - 1``.

    Starts at the guide table's entry for ``u`` and steps to the answer (a step or two on
    average); the backward steps make it exact whatever the rounding of ``u * n_b``.
    """
    nx, nb = cdf.shape[0], guide.shape[0]
    j = guide[min(np.int64(u * nb), nb - 1)]
    while j > 0 and cdf[j - 1] > u:
        j -= 1
    while j < nx - 1 and cdf[j] <= u:
        j += 1
    return j


@numba.njit(**_JIT)
def log_belief_row(y, log_hit, log_miss, n_values, out):
    """Remark 9's compressed log belief of one robot: ``out (n_w V, k)`` from ``y (k, n_w)``.

    ``out[m V + v, ell] = log P(Y[m] = y[ell, m] | X[m] = v)``: ``log_hit[m]`` when ``v = y[ell, m]``,
    else ``log_miss[m]`` (eq. 19, 22).
    """
    k, nw = y.shape
    seen = np.empty(k, dtype=np.int64)
    for m in range(nw):
        hit, miss = log_hit[m], log_miss[m]
        for ell in range(k):
            seen[ell] = y[ell, m]
        for v in range(n_values):
            row = m * n_values + v
            for ell in range(k):
                out[row, ell] = hit if seen[ell] == v else miss


@numba.njit(**_JIT)
def sample_log_likelihood(x, log_pi, beta, n_values):
    """Eq. (21) for one state sample ``x (n_w,)``: ``beta sum_m log_pi[m V + x[m]] = beta (H log pi)_j``."""
    acc = 0.0
    for m in range(x.shape[0]):
        acc += log_pi[m * n_values + x[m]]
    return beta * acc


@numba.njit(**_JIT)
def normalize_log_weights(t, out):
    """``out = t - logsumexp(t)`` (eq. 14); returns the effective sample size ``1 / sum w**2``.

    The ESS is computed from the weights scaled by the largest, ``(sum e)**2 / sum e**2`` with
    ``e = exp(t - max t)``: equal weights give ``e = 1`` and exactly ``n_x``.
    """
    top = t[0]
    for j in range(1, t.shape[0]):
        top = max(top, t[j])
    s1, s2 = 0.0, 0.0
    for j in range(t.shape[0]):
        e = np.exp(t[j] - top)
        s1 += e
        s2 += e * e
    lse = np.log(s1) + top
    for j in range(t.shape[0]):
        out[j] = t[j] - lse
    return s1 * s1 / s2


@numba.njit(**_JIT)
def systematic_row(weights, u, cdf, index):
    """Systematic resampling of one row: ``index[ell]`` for positions ``(u + ell) / n`` on the CDF."""
    n = weights.shape[0]
    total = 0.0
    for j in range(n):
        total += weights[j]
        cdf[j] = total
    last = cdf[-1]
    for j in range(n):
        cdf[j] /= last
    j = 0
    for ell in range(n):
        pos = (u + ell) / n
        while j < n - 1 and cdf[j] <= pos:  # the positions increase: one merge
            j += 1
        index[ell] = j


@numba.njit(**_JIT)
def entropy_row(marginals):
    """``-sum p log2 p`` over the ``(n_w, V)`` marginals of one robot, 0 log 0 = 0."""
    h = 0.0
    for m in range(marginals.shape[0]):
        for v in range(marginals.shape[1]):
            p = marginals[m, v]
            if p > 0.0:
                h -= p * np.log2(p)
    return h


# --------------------------------------------------------------------------- kernels
@numba.njit(parallel=True, **_JIT)
def sample_kernel(states, log_weights, source, u_row, u_index, u_obs, shifts, q, log_hit, log_miss,
                  n_values, index, y, log_belief):
    """Observation samples (Fig. 6) and the sampled log belief matrix (eq. 19, Remark 9) in one pass.

    Robot ``i`` draws its ``l``-th state from robot ``source[i]``'s weighted set by the inverse
    CDF at ``u_index[u_row[i], ell]``, reads it through its own sensor and writes the log belief.

    states : (n_s, n_x, n_w) int8;  log_weights : (n_s, n_x) float64
    source, u_row : (n,) int64
    u_index : (n_u, n_y) float64;  u_obs, shifts : (n, n_y, n_w) float64, int64
    q, log_hit, log_miss : (n, n_w) float64
    index : (n, n_y) int64, y : (n, n_y, n_w) int8, log_belief : (n, n_w V, n_y) float64, written
    (``log_belief`` skipped when ``(0, 0, 0)``)
    """
    n, nx, nw = source.shape[0], states.shape[1], states.shape[2]
    ny = u_index.shape[1]
    for i in numba.prange(n):
        s = source[i]
        cdf = np.empty(nx)
        guide = np.empty(nx, dtype=np.int64)
        weights_cdf(log_weights[s], cdf)
        guide_table(cdf, guide)
        r = u_row[i]
        for ell in range(ny):
            j = search_right(cdf, guide, u_index[r, ell])  # inverse CDF of the weights
            index[i, ell] = j
            for m in range(nw):
                sh = shifts[i, ell, m] if shifts.shape[0] else 0
                y[i, ell, m] = keep_or_switch(states[s, j, m], u_obs[i, ell, m], sh, q[i, m], n_values)
        if log_belief.shape[0]:
            log_belief_row(y[i], log_hit[i], log_miss[i], n_values, log_belief[i])


@numba.njit(parallel=True, **_JIT)
def draw_kernel(log_weights, u_row, uniforms, index):
    """Inverse-CDF index draws: ``index[i, ell]`` at ``uniforms[u_row[i], ell]`` on row ``i``'s weights."""
    n, nx = log_weights.shape
    for i in numba.prange(n):
        cdf = np.empty(nx)
        guide = np.empty(nx, dtype=np.int64)
        weights_cdf(log_weights[i], cdf)
        guide_table(cdf, guide)
        for ell in range(index.shape[1]):
            index[i, ell] = search_right(cdf, guide, uniforms[u_row[i], ell])


@numba.njit(parallel=True, **_JIT)
def sir_kernel(states, log_weights, rows, log_pi, beta, log_p, u_move, shifts, stay, n_values,
               threshold, resample):
    """Eq. (21), the weight update (eq. 14), the ESS and the prediction (Algorithm 2), in place.

    For robot ``k`` (row ``rows[k]`` of ``states``/``log_weights``): ``log p_j = beta[k] *
    sum_m log_pi[k, m V + x_jm]`` (or ``log_p[k, j]`` when ``log_pi`` is ``(0, 0)``), the log
    weights replaced by ``log w + log p`` normalized, every cell of every sample kept with
    ``stay`` or switched (skipped when ``u_move`` is ``(0, 0, 0)``), and ``resample[k]`` set
    when the ESS is below ``threshold * n_x``.

    states : (n_s, n_x, n_w) int8 and log_weights : (n_s, n_x) float64, updated in place
    rows : (n,) int64;  log_pi : (n, n_w V);  beta : (n,);  log_p : (n, n_x) or (0, 0)
    u_move, shifts : (n, n_x, n_w) float64, int64;  resample : (n,) bool, written
    """
    nx, nw = states.shape[1], states.shape[2]
    fused, move = log_pi.shape[0] > 0, u_move.shape[0] > 0
    for k in numba.prange(rows.shape[0]):
        i = rows[k]
        t = np.empty(nx)
        for j in range(nx):
            if fused:  # eq. (21): log p_j = beta H_j log pi
                lp = sample_log_likelihood(states[i, j], log_pi[k], beta[k], n_values)
            else:
                lp = log_p[k, j]
            t[j] = log_weights[i, j] + lp  # eq. (14): w p_j, normalized below
            if move:  # Algorithm 2, line 3: x_{k+1} ~ P(X_{k+1} | x_k), cell by cell
                for m in range(nw):
                    s = shifts[k, j, m] if shifts.shape[0] else 0
                    states[i, j, m] = keep_or_switch(states[i, j, m], u_move[k, j, m], s, stay, n_values)
        resample[k] = normalize_log_weights(t, log_weights[i]) < threshold * nx


@numba.njit(parallel=True, **_JIT)
def observed_log_likelihood_kernel(states, log_pi, beta, n_values, out):
    """Eq. (21) for every sample: ``out (n, n_x)`` from ``states (n, n_x, n_w)``, ``log_pi (n, n_w V)``."""
    n, nx = out.shape
    for i in numba.prange(n):
        for j in range(nx):
            out[i, j] = sample_log_likelihood(states[i, j], log_pi[i], beta[i], n_values)


@numba.njit(parallel=True, **_JIT)
def resample_kernel(states, log_weights, rows, uniforms, log_uniform):
    """Systematic resampling of rows ``rows`` in place (Algorithm 2, line 7); weights set equal.

    uniforms : (n, 1) float64, one offset per row;  log_uniform : ``-log n_x``
    """
    nx, nw = states.shape[1], states.shape[2]
    for k in numba.prange(rows.shape[0]):
        i = rows[k]
        weights = np.empty(nx)
        old = np.empty((nx, nw), dtype=np.int8)
        for j in range(nx):
            weights[j] = np.exp(log_weights[i, j])
            for m in range(nw):
                old[j, m] = states[i, j, m]
        cdf = np.empty(nx)
        index = np.empty(nx, dtype=np.int64)
        systematic_row(weights, uniforms[k, 0], cdf, index)
        for ell in range(nx):
            for m in range(nw):
                states[i, ell, m] = old[index[ell], m]
            log_weights[i, ell] = log_uniform


@numba.njit(parallel=True, **_JIT)
def systematic_kernel(weights, uniforms, index):
    """Systematic resampling indices ``index (n, n_x)`` of weight rows ``(n, n_x)``."""
    n, nx = weights.shape
    for i in numba.prange(n):
        cdf = np.empty(nx)
        systematic_row(weights[i], uniforms[i, 0], cdf, index[i])


@numba.njit(parallel=True, **_JIT)
def propagate_kernel(states, uniforms, shifts, stay, n_values, out):
    """``out = `` every cell of ``states (n, n_x, n_w)`` kept with ``stay`` or switched."""
    n, nx, nw = states.shape
    for i in numba.prange(n):
        for j in range(nx):
            for m in range(nw):
                s = shifts[i, j, m] if shifts.shape[0] else 0
                out[i, j, m] = keep_or_switch(states[i, j, m], uniforms[i, j, m], s, stay, n_values)


@numba.njit(parallel=True, **_JIT)
def ess_kernel(log_weights, out):
    """Effective sample sizes ``out (n,)`` of normalized log weights ``(n, n_x)``."""
    n, nx = log_weights.shape
    for i in numba.prange(n):
        scratch = np.empty(nx)
        out[i] = normalize_log_weights(log_weights[i], scratch)


@numba.njit(parallel=True, **_JIT)
def marginals_kernel(states, log_weights, marginals, entropy):
    """Weighted per-cell marginals ``(n, n_w, V)`` and, unless ``entropy`` is ``(0,)``, their entropy (bits).

    ``marginals[i, m, v] = sum_j w[i, j] [x[i, j, m] = v]`` (Fig. 10, 13).
    """
    n, nx, nw = states.shape
    for i in numba.prange(n):
        for m in range(nw):
            for v in range(marginals.shape[2]):
                marginals[i, m, v] = 0.0
        for j in range(nx):
            w = np.exp(log_weights[i, j])
            for m in range(nw):
                marginals[i, m, states[i, j, m]] += w
        if entropy.shape[0]:
            entropy[i] = entropy_row(marginals[i])


@numba.njit(parallel=True, **_JIT)
def entropy_kernel(marginals, out):
    """``out (n,)``: the summed cell entropies in bits of marginals ``(n, n_w, V)``."""
    for i in numba.prange(marginals.shape[0]):
        out[i] = entropy_row(marginals[i])


@numba.njit(parallel=True, **_JIT)
def log_belief_kernel(y, log_hit, log_miss, n_values, out):
    """The log belief ``out (n, n_w V, k)`` of given readings ``y (n, k, n_w)`` (eq. 19, Remark 9)."""
    for i in numba.prange(y.shape[0]):
        log_belief_row(y[i], log_hit[i], log_miss[i], n_values, out[i])
