"""Approximate mutual information ``U[i]`` (eq. 11) and its gradient (eq. 12), batched over robots.

For robot ``i`` with weighted samples ``(x[i, j], w[i, j])``, its observation samples ``y[i, l]``
and its consensus approximation ``p̌[i]`` of the sampled joint measurement probabilities
(eq. 20), the utility as a function of its own configuration ``c`` is::

    U[i](c) = sum_{j, l} P̌_i(y[i,l] | x[i,j]; c) / P̌_i(y[i,l] | x[i,j]; c_k) * B[j, l]      (eq. 11)
    B[j, l] = w[j] p̌[j, l] log(p̌[j, l] / m[l]),    m[l] = sum_j' w[j'] p̌[j', l]

where ``P̌_i(. | x; c) = P(Y[i] = y[i,l] | x; c) / sum_l' P(Y[i] = y[i,l'] | x; c)`` are the
robot's own *sampled* measurement probabilities (Sec. III-B), normalized over ``l``. ``B`` is
held fixed at the step's values; at ``c = c_k`` the ratio is 1 and ``U[i]`` is the mutual
information between ``X`` (weights ``w``) and the sample index ``l`` (likelihoods ``p̌``). The
gradient (eq. 12) is the exact derivative of this function; with ``E = ratio * B`` and
``F = E - P̌(c) sum_l E`` (rows of ``F`` sum to zero) it collapses to::

    dU/dc = sum_m dq_m/dc / (q_m (1 - q_m)) * sum_{j,l} F[j, l] [x[j, m] == y[l, m]]

Cost (DESIGN.md): with one-hot states ``H[i]`` (n_x, n_w V), ``log pi[i] = H[i] @ log_belief[i]``
is the one dense product; everything else is a few passes over ``(n_x, n_y)``. Only cells whose
measurement probability differs from ``1 / V`` enter ``P̌_i`` (the others give factors constant
in ``l`` that cancel in the normalization), i.e. the cells in the robot's footprint when
``p_min = 1 / V``. For binary cells the robot's own likelihood ``exp G[j, l]`` depends only on
*which* footprint cells of ``x_j`` and ``y_l`` differ: it is ``T[a_j XOR b_l]`` for bit codes
``a, b`` and a table ``T`` of ``2**K`` products of ``q`` and ``1 - q`` (eq. 22). Normalizers and
the terms ``P̌ @ Y`` and ``s @ P̌`` of the gradient are then computed between the *distinct*
codes only, so ``P̌_i`` is never formed at ``c_k``. Other alphabets (or footprints of more than
``_MAX_PATTERN_BITS`` cells) use a one-hot product on the footprint cells. Work is done one
chunk of robots at a time so the ``(n_x, n_y)`` temporaries stay in cache.

Utilities are returned in nats (the paper's natural log); ``LOG2E`` converts to bits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .belief import one_hot
from .sensors import SensorArray, observation_log_likelihood

__all__ = [
    "LOG2E",
    "UtilityField",
    "sampled_log_probabilities",
    "prepare",
    "evaluate",
]

LOG2E = 1.0 / np.log(2.0)
_CHUNK_ELEMENTS = 262_144  # robots per chunk * n_x * n_y: (n_x, n_y) temporaries stay in cache
_MAX_PATTERN_BITS = 16  # binary footprints up to this many cells use the pattern tables
_LOG_FLOOR = -600.0  # exp() of anything lower is < 1e-260 of the row's maximum: set to that


def _chunks(n: int, nx: int, ny: int):
    size = max(1, _CHUNK_ELEMENTS // max(1, nx * ny))
    for start in range(0, n, size):
        yield slice(start, min(n, start + size))


def sampled_log_probabilities(
    states: np.ndarray, log_belief: np.ndarray, beta: np.ndarray, n_values: int
) -> np.ndarray:
    """``log p̌[i]`` (eq. 20): the consensus belief raised to ``beta``, normalized over ``l``.

    ``prepare`` computes the same quantity fused with the rest of eq. (11).

    Parameters
    ----------
    states : (n, n_x, n_w) int8
    log_belief : (n, n_w V, n_y)
        Compressed log belief matrices ``log pi̯`` after consensus (Sec. V-A).
    beta : (n,)
    n_values : int

    Returns
    -------
    (n, n_x, n_y) float64
    """
    x = _log_pi(states, beta[:, None, None] * log_belief, n_values)  # beta log pi[i]_{jl}
    x -= x.max(axis=2, keepdims=True)
    return x - np.log(np.exp(x).sum(axis=2, keepdims=True))


def _log_pi(states: np.ndarray, log_belief: np.ndarray, n_values: int) -> np.ndarray:
    """``H @ log_belief`` (n, n_x, n_y) through a reduced one-hot encoding.

    ``sum_m L[(m, x_m)] = sum_m L[(m, 0)] + sum_m sum_{v >= 1} [x_m = v] (L[(m, v)] - L[(m, 0)])``:
    the inner dimension is ``n_w (V - 1) + 1`` instead of ``n_w V``.
    """
    n, nx, nw = states.shape
    ny = log_belief.shape[2]
    lb = log_belief.reshape(n, nw, n_values, ny)
    d = np.empty((n, nw * (n_values - 1) + 1, ny))
    d[:, :-1] = (lb[:, :, 1:] - lb[:, :, :1]).reshape(n, -1, ny)
    d[:, -1] = lb[:, :, 0].sum(axis=1)
    h = np.empty((n, nx, nw * (n_values - 1) + 1))
    if n_values == 2:
        h[:, :, :-1] = states
    else:
        h[:, :, :-1] = one_hot(states, n_values).reshape(n, nx, nw, n_values)[..., 1:].reshape(n, nx, -1)
    h[:, :, -1] = 1.0
    if n == 1:  # a plain 2-D product is faster than numpy's batched one
        return (h[0] @ d[0])[None]
    return h @ d


@dataclass(frozen=True)
class UtilityField:
    """Everything robot ``i`` holds fixed for ``U[i](c)`` during one step, stacked over robots.

    Attributes
    ----------
    states : (n_robots, n_x, n_w) int8
    obs_samples : (n_robots, n_y, n_w) int8
        Each robot's own observation samples ``y[i, l]``.
    b : (n_robots, n_x, n_y) float64
        ``B = w p̌ log(p̌ / m)`` of eq. (11).
    positions : (n_robots, 2)
        ``c_k``, where the samples were drawn.
    sensors : SensorArray
        The robots' sensors (rows match the robots here).
    n_values : int
    """

    states: np.ndarray
    obs_samples: np.ndarray
    b: np.ndarray
    positions: np.ndarray
    sensors: SensorArray
    n_values: int


# --------------------------------------------------------------------------- binary patterns
def _table(q: np.ndarray) -> np.ndarray:
    """``T[d] = prod_m (q_m if bit m of d is 0 else 1 - q_m)``: ``(2**K,)`` for ``q (K,)``."""
    t = np.ones(1)
    for qm in q:
        t = np.concatenate([t * qm, t * (1.0 - qm)])  # new highest bit: mismatch on this cell
    return t


def _codes(bits: np.ndarray) -> np.ndarray:
    """Bit codes ``(n,) int64`` of binary rows ``(n, K)``."""
    return bits.astype(np.int64) @ (1 << np.arange(bits.shape[1], dtype=np.int64))


_MAX_GROUPS = 64  # distinct observation codes up to which columns are summed by code first


class _Patterns:
    """Distinct codes of one robot's state and observation samples on a cell subset.

    Columns ``l`` with the same observation code ``b_l`` are interchangeable in every formula
    of this module, so an ``(n_x, n_y)`` matrix ``E`` enters only through its column sums per
    distinct code, ``E @ onehot(b)`` (``group``): one small product instead of several passes.
    With many distinct codes the columns are kept as they are.
    """

    def __init__(self, xs: np.ndarray, ys: np.ndarray):
        self.k = xs.shape[1]
        self.ua, self.inv_a = np.unique(_codes(xs), return_inverse=True)
        b = _codes(ys)
        ub, inv_b, cnt = np.unique(b, return_inverse=True, return_counts=True)
        if len(ub) <= _MAX_GROUPS:
            self.ub, self.cnt = ub, cnt.astype(np.float64)
            self._onehot = (inv_b[:, None] == np.arange(len(ub))).astype(np.float64)  # (n_y, G)
        else:
            self.ub, self.cnt, self._onehot = b, np.ones(len(b)), None
        self.bits_ub = ((self.ub[:, None] >> np.arange(self.k)) & 1).astype(np.float64)
        self.xor = self.ua[:, None] ^ self.ub[None, :]  # (n_a distinct, G)

    def group(self, e: np.ndarray) -> np.ndarray:
        """``(n_x, G)`` column sums of ``e (n_x, n_y)`` per distinct observation code."""
        return e if self._onehot is None else e @ self._onehot

    def normalizer(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``M[u, v] = T[ua_u ^ ub_v]`` and ``Z_u = sum_l T[ua_u ^ b_l]``."""
        m = t[self.xor]
        return m, m @ self.cnt


def _pattern_gradient(
    pat: _Patterns,
    m: np.ndarray,
    z_u: np.ndarray,
    eg: np.ndarray,
    xs: np.ndarray,
    q: np.ndarray,
    dq: np.ndarray,
) -> np.ndarray:
    """Eq. (12) for one robot from ``E`` grouped by code (``eg``), without forming ``P̌``.

    ``F = E - P̌ * rowsum(E)``; ``F @ Y = E @ Y - rowsum(E) * (P̌ @ Y)`` and
    ``1 @ F = 1 @ E - rowsum(E) @ P̌``, with ``P̌`` known per distinct code pair.
    """
    row_e = eg.sum(axis=1)
    own_y = (m @ (pat.cnt[:, None] * pat.bits_ub)) / z_u[:, None]  # P̌ @ Y per distinct a
    fy = eg @ pat.bits_ub - row_e[:, None] * own_y[pat.inv_a]
    s_u = np.bincount(pat.inv_a, weights=row_e / z_u[pat.inv_a], minlength=len(pat.ua))
    col_f = eg.sum(axis=0) - pat.cnt * (s_u @ m)  # column sums of F per code
    # [x == y] = 1 - x - y + 2 x y; rows of F sum to zero, so the x term vanishes
    match = 2.0 * (xs * fy).sum(axis=0) - col_f @ pat.bits_ub
    return (match / (q * (1.0 - q))) @ dq


def _general_own(xs, ys, q, n_values):
    """``P̌`` (n_x, n_y) on a cell subset through a one-hot product (any alphabet)."""
    hx = one_hot(xs, n_values)
    lam = observation_log_likelihood(ys[None], q[None], n_values)[0]  # (K V, n_y)
    g = hx @ lam
    g -= g.max(axis=1, keepdims=True)
    p = np.exp(g, out=g)
    p /= p.sum(axis=1, keepdims=True)
    return p, hx, one_hot(ys, n_values)


def _general_gradient(f, hx, hy, q, dq, n_values):
    kv = hx.shape[1]
    t = (f @ hy) * hx  # [x_jm = v] (F @ [y_.m = v])_jm
    match = t.sum(axis=0).reshape(kv // n_values, n_values).sum(axis=1)
    return (match / (q * (1.0 - q))) @ dq


def _robot_terms(b, xs, ys, q, dq, n_values, fast, gradient, q_k=None):
    """One robot's ``U(c)`` (eq. 11) and ``dU/dc`` (eq. 12) on its informative cells.

    Parameters
    ----------
    b : (n_x, n_y)
        ``B`` of eq. (11).
    xs, ys : (n_x, K), (n_y, K) int
        State and observation samples on the ``K`` cells informative at ``c`` or ``c_k``.
    q, dq : (K,), (K, 2)
        Measurement probabilities at ``c`` and their gradient.
    q_k : (K,), optional
        Measurement probabilities at ``c_k``; ``None`` when ``c = c_k`` (the ratio is 1).

    Returns
    -------
    utility : float
    grad : (2,) float64 or None
    """
    if len(q) == 0:
        return b.sum(), np.zeros(2)
    if fast and n_values == 2 and len(q) <= _MAX_PATTERN_BITS:
        pat = _Patterns(xs, ys)
        m_c, z_c = pat.normalizer(_table(q))
        eg = pat.group(b)
        if q_k is not None:
            m_k, z_k = pat.normalizer(_table(q_k))
            # ratio P̌(c) / P̌(c_k) = (Z_k / Z_c)_j * (T_c / T_k)[a_j ^ b_l], per code pair
            eg = eg * ((m_c / m_k) * (z_k / z_c)[:, None])[pat.inv_a]
        utility = eg.sum()  # grouping keeps the total
        return utility, _pattern_gradient(pat, m_c, z_c, eg, xs, q, dq) if gradient else None
    own, hx, hy = _general_own(xs, ys, q, n_values)
    e = b if q_k is None else own / _general_own(xs, ys, q_k, n_values)[0] * b
    row = e.sum(axis=1)
    if not gradient:
        return row.sum(), None
    f = e - own * row[:, None]  # eq. (12): F = E - P̌ sum_l E
    return row.sum(), _general_gradient(f, hx, hy, q, dq, n_values)


# --------------------------------------------------------------------------- public
def prepare(
    states: np.ndarray,
    log_weights: np.ndarray,
    obs_samples: np.ndarray,
    log_belief: np.ndarray,
    beta: np.ndarray,
    positions: np.ndarray,
    sensors: SensorArray,
    n_values: int,
    fast: bool = True,
    out: np.ndarray | None = None,
) -> tuple[UtilityField, np.ndarray, np.ndarray]:
    """Build the step's utility field and evaluate ``U`` and ``dU/dc`` at ``c_k``.

    Parameters
    ----------
    states : (n_robots, n_x, n_w) int8
    log_weights : (n_robots, n_x)
    obs_samples : (n_robots, n_y, n_w) int8
    log_belief : (n_robots, n_w V, n_y)
        Sampled belief consensus result (Algorithm 3, sampled).
    beta : (n_robots,)
    positions : (n_robots, 2)
        ``c_k``, where the observation samples were drawn.
    sensors : SensorArray
    fast : bool
        Use the binary pattern tables where they apply (same numbers; tests compare both).
    out : (>= n_robots, n_x, n_y) float64, optional
        Buffer for ``B`` (reused across steps to spare page faults on a large array).

    Returns
    -------
    field : UtilityField
    utility : (n_robots,) float64
        ``U[i](c_k)`` in nats.
    gradient : (n_robots, 2) float64
        ``dU[i]/dc[i]`` at ``c_k`` in nats per metre (eq. 12).
    """
    nr, nx, _ = states.shape
    ny = obs_samples.shape[1]
    q, dq = sensors.accuracy_and_gradient(positions)
    informative = q != 1.0 / n_values
    if out is None or out.shape[1:] != (nx, ny) or len(out) < nr:
        out = np.empty((nr, nx, ny))
    b_all = out[:nr]
    utility = np.empty(nr)
    grad = np.empty((nr, 2))
    for sl in _chunks(nr, nx, ny):
        # eq. (20): log p̌ = beta log pi - log sum_l pi^beta, with log pi = H @ log pi̯
        lb = beta[sl, None, None] * log_belief[sl]
        x = _log_pi(states[sl], lb, n_values)
        x -= x.max(axis=2, keepdims=True)
        # rows spanning more than |_LOG_FLOOR| would give subnormal numbers downstream: the span
        # of a row is at most the sum over cells of the spans of log pi̯ over l
        span = np.ptp(lb, axis=2).reshape(len(lb), -1, n_values).max(axis=2).sum(axis=1)
        if span.max() > -_LOG_FLOOR:
            np.maximum(x, _LOG_FLOOR, out=x)
        e = np.exp(x)  # pi^beta up to a row factor
        s = e.sum(axis=2)  # p̌ = e / s
        w = np.exp(log_weights[sl])
        # m_l = sum_j' w_j' p̌_j'l: the sampled joint observation's predictive probability
        m = (w / s)[:, None, :] @ e  # (n, 1, ny)
        x -= np.log(m)
        x -= np.log(s)[:, :, None]  # log(p̌ / m)
        b = b_all[sl]
        np.multiply(e, x, out=b)
        b *= (w / s)[:, :, None]  # B = w p̌ log(p̌ / m): eq. (11) at c = c_k, ratio 1
        for r, i in enumerate(range(sl.start, sl.stop)):
            cells = np.flatnonzero(informative[i])
            utility[i], grad[i] = _robot_terms(
                b[r], states[i][:, cells], obs_samples[i][:, cells], q[i, cells], dq[i, cells],
                n_values, fast, gradient=True,
            )
    field = UtilityField(states, obs_samples, b_all, positions.copy(), sensors, n_values)
    return field, utility, grad


def evaluate(
    field: UtilityField,
    positions: np.ndarray,
    robots: np.ndarray | None = None,
    gradient: bool = True,
    fast: bool = True,
) -> tuple[np.ndarray, np.ndarray | None]:
    """``U[i](c)`` (eq. 11) and ``dU[i]/dc`` (eq. 12) at new configurations.

    Parameters
    ----------
    field : UtilityField
    positions : (n, 2)
        Configurations ``c`` for the selected robots.
    robots : (n,) int, optional
        Which robots (rows of the field; default all). Only each robot's own data is used.
    gradient : bool
        Also return the gradient.
    fast : bool
        Use the binary pattern tables where they apply.

    Returns
    -------
    utility : (n,) float64, nats
    grad : (n, 2) float64 or None, nats per metre
    """
    idx = np.arange(len(field.states)) if robots is None else np.asarray(robots, dtype=np.int64)
    positions = np.asarray(positions, dtype=np.float64).reshape(len(idx), 2)
    v = field.n_values
    q, dq = field.sensors.accuracy_and_gradient(positions, idx)
    q_k = field.sensors.accuracy(field.positions[idx], idx)
    utility = np.empty(len(idx))
    grad = np.zeros((len(idx), 2)) if gradient else None
    for r, i in enumerate(idx):
        # cells informative at c or at c_k: the others cancel in both normalizations
        cells = np.flatnonzero((q[r] != 1.0 / v) | (q_k[r] != 1.0 / v))
        u, g = _robot_terms(
            field.b[i], field.states[i][:, cells], field.obs_samples[i][:, cells], q[r, cells],
            dq[r, cells], v, fast, gradient, q_k=q_k[r, cells],
        )
        utility[r] = u
        if gradient:
            grad[r] = g
    return utility, grad
