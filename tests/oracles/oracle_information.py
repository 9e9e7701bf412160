"""The test oracle of ``information``: eq. (20), (11) and (12) in plain numpy, one robot at a time.

``information.prepare`` / ``evaluate`` are compiled kernels (``infogather_env/utility_kernels.py``)
that factor the chain over cell groups and reduce the terms to pattern pairs. This module keeps
the plain forms: ``B`` from the dense one-hot product ``H @ log pi̯`` (eq. 20), and each robot's
``U`` and gradient from its dense ``(n_x, n_y)`` own likelihood ``P̌`` on the cells informative
at ``c`` or ``c_k``, in log space. The tests compare the kernels with it. Not shipped with the
package.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from infogather_env.belief import one_hot
from infogather_env.sensors import SensorArray, observation_log_likelihood

__all__ = ["OracleField", "reference_chain", "robot_terms", "prepare", "evaluate"]

_LOG_FLOOR = -600.0  # exp() of anything lower is < 1e-260 of the row's maximum: set to that


def reference_chain(states, log_weights, log_belief, beta, n_values):
    """Eq. (20) and eq. (11)'s ``B (n, n_x, n_y)`` float64: ``w p̌ log(p̌ / m)``."""
    x = beta[:, None, None] * (one_hot(states, n_values) @ log_belief)  # beta log pi
    x -= x.max(axis=2, keepdims=True)
    np.maximum(x, _LOG_FLOOR, out=x)
    e = np.exp(x)
    s = e.sum(axis=2)
    w = np.exp(log_weights)
    m = (w / s)[:, None, :] @ e  # m_l = sum_j w_j p̌_jl
    x -= np.log(m)
    x -= np.log(s)[:, :, None]  # log(p̌ / m)
    return e * x * (w / s)[:, :, None]


def _log_own(xs, ys, q, n_values):
    """``log P̌`` (n_x, n_y) on a cell subset (eq. 22, normalized over ``l``) and the one-hots."""
    hx = one_hot(xs, n_values)
    lam = observation_log_likelihood(ys[None], q[None], n_values)[0]  # (K V, n_y)
    g = hx @ lam
    g -= g.max(axis=1, keepdims=True)
    g -= np.log(np.exp(g).sum(axis=1, keepdims=True))
    return g, hx, one_hot(ys, n_values)


def robot_terms(b, xs, ys, q, dq, n_values, gradient, q_k=None):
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
        At ``c_k``; ``None`` when ``c = c_k`` (the ratio is 1).

    Returns
    -------
    utility : float
    grad : (2,) float64 or None
    """
    if len(q) == 0:
        return b.sum(), np.zeros(2)
    log_own, hx, hy = _log_own(xs, ys, q, n_values)
    e = b if q_k is None else np.exp(log_own - _log_own(xs, ys, q_k, n_values)[0]) * b
    row = e.sum(axis=1)
    if not gradient:
        return row.sum(), None
    f = e - np.exp(log_own) * row[:, None]  # eq. (12): F = E - P̌ sum_l E
    kv = hx.shape[1]
    t = (f @ hy) * hx  # [x_jm = v] (F @ [y_.m = v])_jm
    match = t.sum(axis=0).reshape(kv // n_values, n_values).sum(axis=1)
    return row.sum(), (match / (q * (1.0 - q))) @ dq


@dataclass(frozen=True)
class OracleField:
    """The oracle's utility field: full ``B`` and what ``evaluate`` needs, stacked over robots."""

    b: np.ndarray
    states: np.ndarray
    obs_samples: np.ndarray
    positions: np.ndarray
    sensors: SensorArray
    n_values: int


def _terms(field, idx, q, dq, gradient, q_k=None):
    n = len(idx)
    utility = np.empty(n)
    grad = np.zeros((n, 2)) if gradient else None
    v = field.n_values
    for p, i in enumerate(idx):
        inf = q[p] != 1.0 / v
        if q_k is not None:
            inf = inf | (q_k[p] != 1.0 / v)
        cells = np.flatnonzero(inf)
        u, g = robot_terms(field.b[i], field.states[i][:, cells], field.obs_samples[i][:, cells],
                           q[p, cells], dq[p, cells], v, gradient,
                           None if q_k is None else q_k[p, cells])
        utility[p] = u
        if gradient:
            grad[p] = g
    return utility, grad


def prepare(states, log_weights, obs_samples, log_belief, beta, positions, sensors, n_values):
    """The oracle of ``information.prepare``: ``(OracleField, utility (n,), grad (n, 2))``."""
    b = reference_chain(states, log_weights, log_belief, np.asarray(beta, float), n_values)
    field = OracleField(b, states, obs_samples, np.array(positions, float), sensors, n_values)
    q, dq = sensors.accuracy_and_gradient(positions)
    u, g = _terms(field, np.arange(len(states)), q, dq, True)
    return field, u, g


def evaluate(field, positions, robots=None, gradient=True):
    """The oracle of ``information.evaluate``."""
    idx = np.arange(len(field.states)) if robots is None else np.asarray(robots, dtype=np.int64)
    positions = np.asarray(positions, float).reshape(len(idx), 2)
    q, dq = field.sensors.accuracy_and_gradient(positions, idx)
    q_k = field.sensors.accuracy(field.positions[idx], idx)
    return _terms(field, idx, q, dq, gradient, q_k)
