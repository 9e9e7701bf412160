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
_CHUNK_ELEMENTS = 1_000_000  # (robots in a chunk) * n_x * n_y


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


def _own_log_sampled(
    states: np.ndarray,
    obs_samples: np.ndarray,
    q: np.ndarray,
    reach: np.ndarray,
    n_values: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Own sampled log measurement probabilities over footprint cells.

    Returns ``log P̌ (n, n_x, n_y)`` normalized over ``l``, the gathered cell indices ``(n, K)``,
    the one-hot states on them ``(n, n_x, K V)`` and the one-hot samples ``(n, n_y, K V)``.
    """
    n = len(states)
    k = max(1, int(reach.sum(axis=1).max()))
    # footprint cells first (stable), padding cells masked out below
    order = np.argsort(~reach, axis=1, kind="stable")[:, :k]
    valid = np.take_along_axis(reach, order, axis=1)  # (n, K)
    xs = np.take_along_axis(states, order[:, None, :], axis=2)  # (n, nx, K)
    ys = np.take_along_axis(obs_samples, order[:, None, :], axis=2)  # (n, ny, K)
    qk = np.take_along_axis(q, order, axis=1)
    # padding cells get q = 1/V: an uninformative, l-constant row
    qk = np.where(valid, qk, 1.0 / n_values)
    hx = one_hot(xs, n_values)  # (n, nx, K V)
    lam = observation_log_likelihood(ys, qk, n_values)  # (n, K V, ny)
    g = hx @ lam  # G[j, l] = sum_{m in reach} log P(y[l, m] | x[j, m])
    log_own = g - logsumexp(g, axis=2, keepdims=True)
    return log_own, order, hx * valid.repeat(n_values, axis=1)[:, None, :], one_hot(ys, n_values)


def _gradient(
    f: np.ndarray,
    hx: np.ndarray,
    hy: np.ndarray,
    order: np.ndarray,
    q: np.ndarray,
    dq: np.ndarray,
    n_values: int,
) -> np.ndarray:
    """``sum_m dq_m/dc / (q_m (1 - q_m)) sum_{j,l} F[j,l] [x_jm == y_lm]`` for a chunk."""
    n, nx, kv = hx.shape
    t = (f @ hy) * hx  # (n, nx, K V): [x_jm = v] (F @ [y_.m = v])_jm
    match = t.sum(axis=1).reshape(n, kv // n_values, n_values).sum(axis=2)  # (n, K)
    qk = np.take_along_axis(q, order, axis=1)
    dqk = np.take_along_axis(dq, order[:, :, None], axis=1)  # (n, K, 2)
    scale = match / (qk * (1.0 - qk))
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
        log_p = sampled_log_probabilities(h, log_belief[sl], beta[sl])  # eq. (20)
        p = np.exp(log_p)
        w = np.exp(log_weights[sl])
        # m_l = sum_j' w_j' p̌_j'l, the sampled joint observation's predictive probability
        log_m = np.log(np.einsum("rj,rjl->rl", w, p))
        b = w[:, :, None] * p * (log_p - log_m[:, None, :])  # eq. (11) at c = c_k
        log_own, order, hx, hy = _own_log_sampled(
            states[sl], obs_samples[sl], q[sl], reach[sl], n_values
        )
        own = np.exp(log_own)
        coeff[sl] = b / own
        utility[sl] = b.sum(axis=(1, 2))
        f = b - own * b.sum(axis=2, keepdims=True)
        grad[sl] = _gradient(f, hx, hy, order, q[sl], dq[sl], n_values)
    field = UtilityField(states, obs_samples, coeff, sensors, n_values)
    return field, utility, grad


def evaluate(
    field: UtilityField,
    positions: np.ndarray,
    robots: np.ndarray | None = None,
    gradient: bool = True,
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
        log_own, order, hx, hy = _own_log_sampled(
            field.states[rob], field.obs_samples[rob], q[sl], reach[sl], field.n_values
        )
        own = np.exp(log_own)
        e = own * field.coeff[rob]  # ratio * B
        utility[sl] = e.sum(axis=(1, 2))
        if gradient:
            f = e - own * e.sum(axis=2, keepdims=True)
            grad[sl] = _gradient(f, hx, hy, order, q[sl], dq[sl], field.n_values)
    return utility, grad
