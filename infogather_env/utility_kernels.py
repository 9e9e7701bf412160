"""Compiled kernels of the utility field (eq. 20, 11, 12): one robot per iteration, all robots at once.

The robot axis holds the robots of every world stacked together; each kernel runs
``numba.prange`` over it, and every output element is written by the one iteration of its robot,
so the results do not depend on the number of threads. Inputs are computed before a kernel and
outputs are preallocated by the caller (``information.prepare`` / ``evaluate`` /
``factored_chain``); scratch is per iteration. Everything is float64 except the ``B'`` buffer,
which is float64 or float32 (the compute dtype): each kernel has one specialization per dtype,
compiled on first use and cached on disk.

**The chain** (eq. 20 and eq. 11's ``B`` at ``c_k``, :func:`_chain_robot`). With ``L[m, v, l] =
beta log pi̯[(m, v), l]`` each shifted by its maximum over ``l`` (so ``<= 0``), a group of
consecutive cells contributes to ``beta log pi[j, l] = sum_m L[m, x_jm, l]`` a term that depends
on the sample only through its code ``a = sum_k x_k V**k`` on the group: the group table
``T_g[a, l]`` (a sum over the group's cells) and ``exp(T_g)`` (a product of the cells'
``exp(L)``), both built by doubling over the cells. Then ``e[j, l] = prod_g exp(T_g)[a_gj, l]``
needs no ``exp`` over ``(n_x, n_y)``. The shift is an upper bound of each row's maximum; when a
row may span more than ``limit`` below it (the sum over cells of each cell's widest spread, the
robot's *span*, exceeds ``limit``), the robot's rows are formed as ``x = sum_g T_g``, its true
row maximum subtracted and ``x`` clamped at ``-limit`` before one ``exp`` per element, so that
``B'`` stays a normal number of the dtype.

**The terms** (eq. 11 and 12 on the footprint, :func:`_terms_robot`). Only cells whose
measurement probability differs from ``1 / V`` enter ``P̌`` (the robot's footprint, ``K``
cells, at ``c`` or ``c_k``). State samples with the same values on the footprint are
interchangeable in every formula, and so are observation samples: sorting both by their
footprint values (a radix sort) gives ``n_a <= n_x`` and ``n_b <= n_y`` distinct patterns,
``B`` enters only through its sums ``B_ab`` over pattern pairs (one pass over ``B'``), and
``P̌`` is a table over pattern pairs (eq. 22), formed in log space with each row's true maximum
subtracted, so any likelihood span is safe.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["chain_kernel", "prepare_kernel", "evaluate_kernel"]

# reassociation (sums vectorized) and fused multiply-adds only: no finite-math or approximate
# functions; the error model "numpy" drops the division-by-zero checks (no exceptions raised)
_JIT = {"cache": True, "nogil": True, "error_model": "numpy", "fastmath": {"reassoc", "contract"}}


# --------------------------------------------------------------------------- the chain
@numba.njit(**_JIT)
def _cell_rows(lb, beta, n_values):
    """``L - max_l L`` per cell and value, and the robot's span.

    Parameters
    ----------
    lb : (n_w V, n_y) float64
        ``log pi̯`` of one robot.
    beta : float

    Returns
    -------
    shifted : (n_w, V, n_y) float64
    span : float
        ``sum_m max_v (max_l L[m, v, l] - min_l L[m, v, l])``: a row of ``sum_m L`` lies at
        most this far below the sum of the cells' maxima.
    """
    ny = lb.shape[1]
    nw = lb.shape[0] // n_values
    shifted = np.empty((nw, n_values, ny))
    span = 0.0
    for m in range(nw):
        widest = 0.0
        for d in range(n_values):
            row = lb[m * n_values + d]
            hi = -np.inf
            lo = np.inf
            for col in range(ny):
                x = beta * row[col]
                hi = max(hi, x)
                lo = min(lo, x)
            widest = max(widest, hi - lo)
            for col in range(ny):
                shifted[m, d, col] = beta * row[col] - hi
        span += widest
    return shifted, span


@numba.njit(**_JIT)
def _group_tables(shifted, bounds, n_values, product):
    """The group tables ``T_g (G, rows, n_y)`` and, if ``product``, ``exp(T_g)``, by doubling.

    Code 0 (every cell of the group at value 0) is the sum of the cells' rows; a cell ``c`` at
    value ``d`` adds ``L[c, d] - L[c, 0]`` (and multiplies by its ``exp``: ``n_y`` exponentials
    per group and per cell and nonzero value). With a span of at most the product path's limit
    these factors stay finite.
    """
    ny = shifted.shape[2]
    ng = len(bounds) - 1
    rows = 1
    for g in range(ng):
        rows = max(rows, n_values ** (bounds[g + 1] - bounds[g]))
    t = np.empty((ng, rows, ny))
    et = np.empty((ng, rows if product else 1, ny))
    step = np.empty(ny)
    factor = np.empty(ny)
    for g in range(ng):
        for col in range(ny):
            t[g, 0, col] = 0.0
        for c in range(bounds[g], bounds[g + 1]):
            for col in range(ny):
                t[g, 0, col] += shifted[c, 0, col]
        if product:
            for col in range(ny):
                et[g, 0, col] = np.exp(t[g, 0, col])
        size = 1
        for c in range(bounds[g], bounds[g + 1]):
            for d in range(1, n_values):  # codes with this cell (the new highest digit) = d
                for col in range(ny):
                    step[col] = shifted[c, d, col] - shifted[c, 0, col]
                    if product:
                        factor[col] = np.exp(step[col])
                for a in range(size):
                    to = a + d * size
                    for col in range(ny):
                        t[g, to, col] = t[g, a, col] + step[col]
                    if product:
                        for col in range(ny):
                            et[g, to, col] = et[g, a, col] * factor[col]
            size *= n_values
    return t, et


@numba.njit(**_JIT)
def _log_row(t, code, x):
    """``x[l] = sum_g T_g[code_g, l]``: the shifted ``beta log pi`` of one sample."""
    row = t[0, code[0]]
    for col in range(len(x)):
        x[col] = row[col]
    for g in range(1, t.shape[0]):
        row = t[g, code[g]]
        for col in range(len(x)):
            x[col] += row[col]


@numba.njit(**_JIT)
def _chain_robot(states, log_weights, lb, beta, bounds, n_values, limit, b, r):
    """Eq. (20) and eq. (11)'s ``B`` at ``c_k`` for one robot: ``B'`` into ``b``, ``r = w / s`` into ``r``.

    ``p̌ = e / s`` (``e = exp(beta log pi - shift)``, ``s`` its row sum), ``m_l = sum_j w_j
    p̌_jl``, ``B' = e log(p̌ / m)`` and ``B = r B'`` (module docstring for the shift).

    Parameters
    ----------
    states : (n_x, n_w) int8
    log_weights : (n_x,) float64
    lb : (n_w V, n_y) float64
    beta : float
    bounds : (G + 1,) int64
        Group ``g`` holds cells ``bounds[g]`` to ``bounds[g + 1] - 1``.
    limit : float
        Span up to which the product form is used.
    b : (n_x, n_y) float64 or float32
    r : (n_x,) float64
    """
    nx = states.shape[0]
    ny = lb.shape[1]
    ng = len(bounds) - 1
    shifted, span = _cell_rows(lb, beta, n_values)
    product = span <= limit
    t, et = _group_tables(shifted, bounds, n_values, product)
    codes = np.empty((nx, ng), np.int64)
    e = np.empty((nx, ny))
    shift = np.zeros(nx)
    s = np.empty(nx)
    m = np.zeros(ny)
    x = np.empty(ny)
    for j in range(nx):
        for g in range(ng):  # the sample's code on each group
            code = 0
            for c in range(bounds[g + 1] - 1, bounds[g] - 1, -1):
                code = code * n_values + states[j, c]
            codes[j, g] = code
        ej = e[j]
        if product:
            row = et[0, codes[j, 0]]
            for col in range(ny):
                ej[col] = row[col]
            for g in range(1, ng):
                row = et[g, codes[j, g]]
                for col in range(ny):
                    ej[col] *= row[col]  # pi^beta up to a row factor
        else:
            _log_row(t, codes[j], x)
            hi = x.max()
            shift[j] = hi  # the true row maximum
            for col in range(ny):
                ej[col] = np.exp(max(x[col] - hi, -limit))
        total = 0.0
        for col in range(ny):
            total += ej[col]
        s[j] = total  # eq. (20): p̌ = e / s
        ws = np.exp(log_weights[j]) / total
        r[j] = ws
        for col in range(ny):
            m[col] += ws * ej[col]  # m_l = sum_j w_j p̌_jl
    for col in range(ny):
        m[col] = np.log(m[col])
    for j in range(nx):
        _log_row(t, codes[j], x)  # log e, as e was formed
        if not product:
            for col in range(ny):
                x[col] = max(x[col] - shift[j], -limit)
        log_s = np.log(s[j])
        ej = e[j]
        bj = b[j]
        for col in range(ny):
            bj[col] = ej[col] * (x[col] - m[col] - log_s)  # eq. (11): B' = e log(p̌ / m)


@numba.njit(parallel=True, **_JIT)
def chain_kernel(states, log_weights, log_belief, beta, bounds, n_values, limit, b, r):
    """:func:`_chain_robot` for every robot: ``b (n, n_x, n_y)``, ``r (n, n_x)`` written."""
    for i in numba.prange(states.shape[0]):
        _chain_robot(states[i], log_weights[i], log_belief[i], beta[i], bounds, n_values, limit,
                     b[i], r[i])


# --------------------------------------------------------------------------- the terms
@numba.njit(**_JIT)
def _footprint(q, q_k, n_values):
    """Cells ``(K,)`` int64 whose measurement probability at ``c`` or at ``c_k`` is not ``1 / V``."""
    uninformative = 1.0 / n_values
    count = 0
    for c in range(len(q)):
        if q[c] != uninformative or q_k[c] != uninformative:
            count += 1
    cells = np.empty(count, np.int64)
    k = 0
    for c in range(len(q)):
        if q[c] != uninformative or q_k[c] != uninformative:
            cells[k] = c
            k += 1
    return cells


_MAX_CODES = 1024  # V**K up to which patterns are found through a table of codes


@numba.njit(**_JIT)
def _pattern_table(samples, cells, first, index, n_p):
    """Each pattern's values on the footprint ``(n_p, K)`` int8 and its count ``(n_p,)``."""
    values = np.empty((n_p, len(cells)), np.int8)
    count = np.zeros(n_p)
    for u in range(n_p):
        for kk in range(len(cells)):
            values[u, kk] = samples[first[u], cells[kk]]
    for p in range(len(index)):
        count[index[p]] += 1.0
    return values, count


@numba.njit(**_JIT)
def _patterns(samples, cells, n_values):
    """Distinct rows of ``samples[:, cells]``: a table of codes for few cells, else a radix sort.

    Parameters
    ----------
    samples : (n_s, n_w) int8
    cells : (K,) int64

    Returns
    -------
    index : (n_s,) int64
        Each sample's pattern.
    values : (n_p, K) int8
        Each pattern's values on the cells.
    count : (n_p,) float64
        Samples per pattern.
    """
    n = samples.shape[0]
    k = len(cells)
    if n_values**k <= _MAX_CODES:
        return _coded_patterns(samples, cells, n_values)
    order = np.arange(n)
    spare = np.empty(n, np.int64)
    start = np.empty(n_values + 1, np.int64)
    for kk in range(k - 1, -1, -1):  # stable counting sorts, least significant cell first
        c = cells[kk]
        start[:] = 0
        for p in range(n):
            start[samples[order[p], c] + 1] += 1
        for v in range(n_values):
            start[v + 1] += start[v]
        for p in range(n):
            v = samples[order[p], c]
            spare[start[v]] = order[p]
            start[v] += 1
        order, spare = spare, order
    index = np.empty(n, np.int64)
    first = np.empty(n, np.int64)
    n_p = 0
    for p in range(n):
        new = p == 0
        if not new:
            for kk in range(k):
                if samples[order[p], cells[kk]] != samples[order[p - 1], cells[kk]]:
                    new = True
                    break
        if new:
            first[n_p] = order[p]
            n_p += 1
        index[order[p]] = n_p - 1
    values, count = _pattern_table(samples, cells, first, index, n_p)
    return index, values, count


@numba.njit(**_JIT)
def _coded_patterns(samples, cells, n_values):
    """:func:`_patterns` through the codes ``sum_k x_k V**k`` (patterns in order of appearance)."""
    n = samples.shape[0]
    k = len(cells)
    slot = np.full(n_values**k, -1, np.int64)
    index = np.empty(n, np.int64)
    first = np.empty(n, np.int64)
    n_p = 0
    for p in range(n):
        code = 0
        for kk in range(k - 1, -1, -1):
            code = code * n_values + samples[p, cells[kk]]
        u = slot[code]
        if u < 0:
            u = n_p
            slot[code] = u
            first[u] = p
            n_p += 1
        index[p] = u
    values, count = _pattern_table(samples, cells, first, index, n_p)
    return index, values, count


@numba.njit(**_JIT)
def _log_ratios(q, cells, n_values):
    """``lr = log P(hit) - log P(miss)`` per footprint cell (eq. 22): ``(K,)``."""
    lr = np.empty(len(cells))
    for kk in range(len(cells)):
        qc = q[cells[kk]]
        lr[kk] = np.log(qc) - (np.log1p(-qc) - np.log(n_values - 1))
    return lr


@numba.njit(**_JIT)
def _own_table(xa, yb, lr, count):
    """``log P(y_b | x_a)`` up to a constant, shifted by each row's maximum, and ``log Z_a``.

    ``log_t[a, b] = sum_k lr_k [xa_k == yb_k] - max_b'`` (eq. 22) and ``Z_a = sum_b count_b
    exp(log_t[a, b])``, so ``P̌(y_l | x_j) = exp(log_t[a_j, b_l] - log Z_a)``.
    """
    na, k = xa.shape
    nb = yb.shape[0]
    log_t = np.empty((na, nb))
    log_z = np.empty(na)
    for a in range(na):
        hi = -np.inf
        for bb in range(nb):
            x = 0.0
            for kk in range(k):
                if xa[a, kk] == yb[bb, kk]:
                    x += lr[kk]
            log_t[a, bb] = x
            hi = max(hi, x)
        z = 0.0
        for bb in range(nb):
            log_t[a, bb] -= hi
            z += count[bb] * np.exp(log_t[a, bb])
        log_z[a] = np.log(z)
    return log_t, log_z


@numba.njit(**_JIT)
def _terms_robot(b, r, states, obs, q, dq, q_k, moved, n_values, gradient, grad):
    """``U(c)`` (eq. 11) of one robot, and ``dU/dc`` (eq. 12) into ``grad (2,)`` if ``gradient``.

    With ``E = ratio * B`` summed per pattern pair and ``F = E - P̌(c) rowsum(E)`` (rows of ``F``
    sum to zero), ``dU/dc = sum_k dq_k / (q_k (1 - q_k)) sum_{a,b} F_ab [x_ak == y_bk]``.

    Parameters
    ----------
    b : (n_x, n_y) float64 or float32
        ``B'``; ``B = r B'``.
    r : (n_x,) float64
    states, obs : (n_x, n_w), (n_y, n_w) int8
    q, dq : (n_w,), (n_w, 2) float64
        At ``c``.
    q_k : (n_w,) float64
        At ``c_k``.
    moved : bool
        ``False`` when ``c = c_k`` (the ratio is 1; ``q_k`` is ``q``).
    """
    nx, ny = b.shape
    grad[0] = 0.0
    grad[1] = 0.0
    cells = _footprint(q, q_k, n_values)
    if len(cells) == 0:  # P̌ is uniform at c and c_k: the ratio is 1, the gradient 0
        total = 0.0
        for j in range(nx):
            row = 0.0
            for col in range(ny):
                row += b[j, col]
            total += r[j] * row
        return total
    ia, xa, _ = _patterns(states, cells, n_values)
    ib, yb, count = _patterns(obs, cells, n_values)
    na, nb = len(xa), len(yb)
    rows = np.zeros((na, ny))
    for j in range(nx):  # B summed per pattern pair: over the rows of each state pattern first
        a = ia[j]
        rj = r[j]
        for col in range(ny):
            rows[a, col] += rj * b[j, col]
    e = np.zeros((na, nb))
    for a in range(na):
        for col in range(ny):
            e[a, ib[col]] += rows[a, col]
    lr = _log_ratios(q, cells, n_values)
    log_t, log_z = _own_table(xa, yb, lr, count)
    if moved:  # eq. (11): ratio P̌(c) / P̌(c_k) per pattern pair
        log_tk, log_zk = _own_table(xa, yb, _log_ratios(q_k, cells, n_values), count)
        for a in range(na):
            for bb in range(nb):
                e[a, bb] *= np.exp((log_t[a, bb] - log_z[a]) - (log_tk[a, bb] - log_zk[a]))
    utility = 0.0
    for a in range(na):
        for bb in range(nb):
            utility += e[a, bb]
    if not gradient:
        return utility
    k = len(cells)
    match = np.zeros(k)
    for a in range(na):
        row_e = 0.0
        for bb in range(nb):
            row_e += e[a, bb]
        for bb in range(nb):
            f = e[a, bb] - row_e * count[bb] * np.exp(log_t[a, bb] - log_z[a])  # F = E - P̌ rowsum(E)
            for kk in range(k):
                if xa[a, kk] == yb[bb, kk]:
                    match[kk] += f
    for kk in range(k):
        c = cells[kk]
        scale = match[kk] / (q[c] * (1.0 - q[c]))  # eq. (12): d log P / dq on a match, the rest cancels
        grad[0] += scale * dq[c, 0]
        grad[1] += scale * dq[c, 1]
    return utility


@numba.njit(parallel=True, **_JIT)
def prepare_kernel(states, log_weights, obs, log_belief, beta, q, dq, bounds, n_values, limit,
                   b, r, utility, grad):
    """The chain and the terms at ``c_k`` for every robot (``information.prepare``).

    Parameters
    ----------
    states, obs : (n, n_x, n_w), (n, n_y, n_w) int8
    log_weights : (n, n_x) float64
    log_belief : (n, n_w V, n_y) float64
    beta : (n,) float64
    q, dq : (n, n_w), (n, n_w, 2) float64
        At ``c_k``.
    bounds : (G + 1,) int64
    b : (n, n_x, n_y) float64 or float32
        Written: ``B'``.
    r : (n, n_x) float64
        Written: ``w / s``.
    utility : (n,) float64
    grad : (n, 2) float64
    """
    for i in numba.prange(states.shape[0]):
        _chain_robot(states[i], log_weights[i], log_belief[i], beta[i], bounds, n_values, limit,
                     b[i], r[i])
        utility[i] = _terms_robot(b[i], r[i], states[i], obs[i], q[i], dq[i], q[i], False,
                                  n_values, True, grad[i])


@numba.njit(parallel=True, **_JIT)
def evaluate_kernel(b, r, states, obs, rows, q, dq, q_k, n_values, gradient, utility, grad):
    """The terms at new configurations for the field rows ``rows (n,)`` (``information.evaluate``).

    ``q, dq, q_k`` are ``(n, n_w)``, ``(n, n_w, 2)``, ``(n, n_w)`` for the selected robots;
    ``utility (n,)`` and ``grad (n, 2)`` are written (``grad`` left 0 without ``gradient``).
    """
    for p in numba.prange(len(rows)):
        i = rows[p]
        utility[p] = _terms_robot(b[i], r[i], states[i], obs[i], q[p], dq[p], q_k[p], True,
                                  n_values, gradient, grad[p])
