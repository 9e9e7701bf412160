"""Approximate mutual information ``U[i]`` (eq. 11) and its gradient (eq. 12), batched over robots.

For robot ``i`` with weighted samples ``(x[i, j], w[i, j])``, its observation samples ``y[i, l]``
and its consensus approximation ``p̌[i]`` of the sampled joint measurement probabilities
(eq. 20), the utility as a function of its own configuration ``c`` is::

    U[i](c) = sum_{j, l} P̌_i(y[i,l] | x[i,j]; c) / P̌_i(y[i,l] | x[i,j]; c_k)
                         * w[j] p̌[j, l] * log(p̌[j, l] / sum_j' w[j'] p̌[j', l])     (eq. 11)

where ``P̌_i(. | x; c) = P(Y[i] = y[i,l] | x; c) / sum_l' P(Y[i] = y[i,l'] | x; c)`` are the
robot's own *sampled* measurement probabilities (Sec. III-B), normalized over ``l``. Everything
but the first factor is held fixed at the step's values; at ``c = c_k`` the ratio is 1 and
``U[i]`` is the mutual information between ``X`` (weights ``w``) and the sample index ``l``
(likelihoods ``p̌``). Its derivative (eq. 12) is exact for the function implemented here.

Speed (DESIGN.md): with one-hot states ``H[i]`` (n_x, n_w V) the log belief is
``log pi[i] = H[i] @ log_belief[i]``. The robot's own sampled probabilities only involve cells in
its footprint (the others give factors constant in ``l`` that cancel in the normalization), so
they are computed on that subset. Writing ``G = log P(y | x; c)`` and ``F = E - P̌(c) sum_l E``
with ``E = ratio * B`` (rows of ``F`` sum to zero), the gradient collapses to::

    dU/dc = sum_m dq_m/dc / (q_m (1 - q_m)) * sum_{j,l} F[j, l] [x[j, m] == y[l, m]]

one ``(n_x x n_y) @ (n_y x n_w V)`` reduction over footprint cells. Work is done in chunks of a
few robots so the ``(n_x, n_y)`` temporaries stay in cache.

Utilities are returned in nats (the paper's natural log); ``LOG2E`` converts to bits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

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


def _chunks(n: int, nx: int, ny: int):
    size = max(1, _CHUNK_ELEMENTS // max(1, nx * ny))
    for start in range(0, n, size):
        yield slice(start, min(n, start + size))


def sampled_log_probabilities(
    onehot: np.ndarray, log_belief: np.ndarray, beta: np.ndarray
) -> np.ndarray:
    """``log p̌[i]`` (eq. 20): the consensus belief raised to ``beta``, normalized over ``l``.

    Parameters
    ----------
    onehot : (n, n_x, n_w V)
    log_belief : (n, n_w V, n_y)
        Compressed log belief matrices ``log pi̯`` after consensus (Sec. V-A).
    beta : (n,)

    Returns
    -------
    (n, n_x, n_y) float64
    """
    log_pi = onehot @ log_belief  # log pi[i]_{jl} = sum_{m in M(x_j)} log pi̯[i]_{ml}
    x = beta[:, None, None] * log_pi
    return x - logsumexp(x, axis=2, keepdims=True)


@dataclass(frozen=True)
class UtilityField:
    """Everything robot ``i`` holds fixed for ``U[i](c)`` during one step, stacked over robots.

    Attributes
    ----------
    states : (n_robots, n_x, n_w) int8
    obs_samples : (n_robots, n_y, n_w) int8
        Each robot's own observation samples ``y[i, l]``.
    coeff : (n_robots, n_x, n_y) float64
        ``w p̌ log(p̌ / m) / P̌_i(c_k)``: the factor multiplying ``P̌_i(c)`` in eq. (11).
    sensors : SensorArray
    n_values : int
    """

    states: np.ndarray
    obs_samples: np.ndarray
    coeff: np.ndarray
    sensors: SensorArray
    n_values: int


_MAX_PATTERN_BITS = 16  # binary footprints up to this many cells use the pattern tables


class _Own:
    """Robot-own sampled measurement probabilities ``P̌_i(y[l] | x[j]; c)`` on footprint cells.

    ``prob`` (n, n_x, n_y) is normalized over ``l``; ``match(f)`` returns
    ``sum_{j,l} f[j, l] [x[j, m] == y[l, m]]`` (n, K) for the gathered cells ``order`` (n, K).
    """

    def __init__(self, states, obs_samples, q, reach, n_values, fast=True):
        n = len(states)
        k = max(1, int(reach.sum(axis=1).max()))
        # footprint cells first (stable); padding cells are masked out
        self.order = np.argsort(~reach, axis=1, kind="stable")[:, :k]
        valid = np.take_along_axis(reach, self.order, axis=1)  # (n, K)
        xs = np.take_along_axis(states, self.order[:, None, :], axis=2)  # (n, nx, K)
        ys = np.take_along_axis(obs_samples, self.order[:, None, :], axis=2)  # (n, ny, K)
        qk = np.where(valid, np.take_along_axis(q, self.order, axis=1), 1.0 / n_values)
        self.n_values = n_values
        if fast and n_values == 2 and k <= _MAX_PATTERN_BITS:
            # Binary cells: exp(G[j, l]) depends only on which footprint cells of x_j and y_l
            # differ, so it is a lookup T[a_j XOR b_l] into a 2**K table of products of
            # q (match) and 1 - q (mismatch) (eq. 22), no matmul or exp over (n_x, n_y).
            bits = (valid * (1 << np.arange(k))).astype(np.int32)  # padding cells: bit 0
            a = (xs.astype(np.int32) * bits[:, None, :]).sum(axis=2)  # (n, nx)
            b = (ys.astype(np.int32) * bits[:, None, :]).sum(axis=2)  # (n, ny)
            table = np.ones((n, 1))
            for m in range(k):
                table = np.concatenate([table * qk[:, m : m + 1], table * (1 - qk[:, m : m + 1])], 1)
            code = a[:, :, None] ^ b[:, None, :]
            prob = np.empty(code.shape)
            for r in range(n):  # a plain take per table is much faster than take_along_axis
                np.take(table[r], code[r], out=prob[r])
            self._xs, self._ys = xs * valid[:, None, :], ys * valid[:, None, :]
            self._binary = True
        else:
            # general V: G = H_x @ log-likelihood table on the footprint cells
            hx = one_hot(xs, n_values)  # (n, nx, K V)
            lam = observation_log_likelihood(ys, qk, n_values)  # (n, K V, ny)
            g = hx @ lam
            g -= g.max(axis=2, keepdims=True)
            prob = np.exp(g, out=g)
            self._hx = hx * valid.repeat(n_values, axis=1)[:, None, :]
            self._hy = one_hot(ys, n_values)
            self._binary = False
        prob /= prob.sum(axis=2, keepdims=True)  # normalized over l (Sec. III-B)
        self.prob = prob

    def match(self, f: np.ndarray) -> np.ndarray:
        """``sum_{j,l} f[j,l] [x_jm == y_lm]`` per gathered cell, for ``f`` with zero row sums."""
        if self._binary:
            # [x == y] = 1 - x - y + 2 x y; rows of f sum to zero, so the x term vanishes
            y = self._ys.astype(np.float64)
            fy = f @ y  # (n, nx, K)
            return 2.0 * (self._xs * fy).sum(axis=1) - (f.sum(axis=1)[:, None, :] @ y)[:, 0, :]
        n, nx, kv = self._hx.shape
        t = (f @ self._hy) * self._hx  # [x_jm = v] (F @ [y_.m = v])_jm
        return t.sum(axis=1).reshape(n, kv // self.n_values, self.n_values).sum(axis=2)

    def gradient(self, f: np.ndarray, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """``sum_m dq_m/dc / (q_m (1 - q_m)) * match_m``: (n, 2)."""
        qk = np.take_along_axis(q, self.order, axis=1)
        dqk = np.take_along_axis(dq, self.order[:, :, None], axis=1)  # (n, K, 2)
        scale = self.match(f) / (qk * (1.0 - qk))
        return (scale[:, :, None] * dqk).sum(axis=1)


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
    reach = sensors.in_reach(positions)
    coeff = np.empty((nr, nx, ny))
    utility = np.empty(nr)
    grad = np.empty((nr, 2))
    for sl in _chunks(nr, nx, ny):
        h = one_hot(states[sl], n_values)
        # eq. (20): log p̌ = beta log pi - log sum_l pi^beta, with log pi = H @ log pi̯
        x = h @ (beta[sl, None, None] * log_belief[sl])
        x -= x.max(axis=2, keepdims=True)
        p = np.exp(x)
        s = p.sum(axis=2, keepdims=True)
        x -= np.log(s)  # log p̌
        p /= s  # p̌
        w = np.exp(log_weights[sl])
        # m_l = sum_j' w_j' p̌_j'l: the sampled joint observation's predictive probability
        m = w[:, None, :] @ p  # (n, 1, ny)
        x -= np.log(m)  # log(p̌ / m)
        p *= w[:, :, None]
        b = p
        b *= x  # B = w p̌ log(p̌ / m): eq. (11) at c = c_k, ratio 1
        own = _Own(states[sl], obs_samples[sl], q[sl], reach[sl], n_values, fast)
        coeff[sl] = b / own.prob
        row = b.sum(axis=2)
        utility[sl] = row.sum(axis=1)
        f = np.subtract(b, own.prob * row[:, :, None], out=x)  # eq. (12): F = B - P̌ sum_l B
        grad[sl] = own.gradient(f, q[sl], dq[sl])
    field = UtilityField(states, obs_samples, coeff, sensors, n_values)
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
        Which robots (default all). Only each robot's own data is used.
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
    q, dq = field.sensors.accuracy_and_gradient(positions, idx)
    reach = field.sensors.in_reach(positions, idx)
    nx, ny = field.coeff.shape[1:]
    utility = np.empty(len(idx))
    grad = np.empty((len(idx), 2)) if gradient else None
    for sl in _chunks(len(idx), nx, ny):
        rob = idx[sl]
        own = _Own(field.states[rob], field.obs_samples[rob], q[sl], reach[sl], field.n_values, fast)
        e = own.prob * field.coeff[rob]  # P̌(c) / P̌(c_k) * B, eq. (11)
        row = e.sum(axis=2)
        utility[sl] = row.sum(axis=1)
        if gradient:
            f = np.subtract(e, own.prob * row[:, :, None], out=e)  # eq. (12)
            grad[sl] = own.gradient(f, q[sl], dq[sl])
    return utility, grad
