"""Alternatives to the paper's sampled estimator of eq. (11)-(12), and a dense reference for it.

The paper (Sec. III-B) lets every robot draw its own ``n_y`` state samples and one observation
sample of each; the ``l``-th samples of all robots form the ``l``-th joint observation sample.
That tuple is a draw from the joint predictive only if every robot's ``l``-th observation comes
from the *same* state. With independent draws it does not: at a fused start (all robots at one
point, complete graph, ``beta = n_r`` after one round, Lemma 2) consensus turns each joint
sample into a vote of ``n_r`` independent, uninformative draws, and eq. (12) rewards a robot for
raising its accuracy only as far as its own sample agrees with that vote more often than its
accuracy ``q`` predicts, which it does not: the gradient points away from the cell for most
robots (docs/REPRODUCTION.md, "Fig. 13 and the fused start: the mechanism").

``ESTIMATORS`` (the Scenario field ``sampled_estimator``):

``"paper"``
    Sec. III-B and IV-D as written (default).
``"shared_draws"``
    Beyond the paper: in every connected component of the communication graph, every robot
    draws its observation samples from the *same* ``n_y`` states, those drawn by the
    component's lowest-indexed robot from its own weighted sample set (which would have to be
    flooded through the component, ``n_y n_w`` values a step). Each robot still observes them
    through its own sensor, so the ``l``-th joint sample is a draw from the joint predictive
    of that robot's belief.
``"tempered"``
    Beyond the paper: ``beta = 1`` in eq. (20) for the sampled consensus only: ``p̌`` is the
    normalized geometric mean of the neighbours' sampled likelihoods instead of their
    ``beta``-th power; the observed update (eq. 21) keeps ``beta``.

``sampled_utility`` / ``sampled_utility_gradient`` are a dense, one-robot transcription of
eq. (11)-(12) (the oracle ``information`` is tested against) with the option of leaving out the
normalization of the robot's sampled measurement probabilities over ``l`` (Sec. III-B).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import connected_components

from .belief import draw_indices

__all__ = [
    "ESTIMATORS",
    "shared_state_draws",
    "sampled_beta",
    "sampled_utility",
    "sampled_utility_gradient",
]

ESTIMATORS = ("paper", "shared_draws", "tempered")


def shared_state_draws(
    states: np.ndarray,
    log_weights: np.ndarray,
    adjacency: np.ndarray,
    n_obs_samples: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """The states every robot observes for its samples under ``"shared_draws"``.

    Parameters
    ----------
    states : (n_robots, n_x, n_w) int8
    log_weights : (n_robots, n_x)
    adjacency : (n_robots, n_robots)
        Communication graph of these robots.
    n_obs_samples : int
    rng : numpy.random.Generator

    Returns
    -------
    (n_robots, n_y, n_w) int8
        Row ``i``: the ``n_y`` states drawn (with probabilities ``w``) by the lowest-indexed
        robot of ``i``'s connected component from its own sample set.
    """
    _, label = connected_components(np.asarray(adjacency) != 0, directed=False)
    leader = np.array([np.flatnonzero(label == g)[0] for g in range(label.max() + 1)])
    idx = draw_indices(log_weights[leader], n_obs_samples, rng)  # (n_groups, n_y)
    drawn = np.take_along_axis(states[leader], idx[:, :, None], axis=1)
    return drawn[label]


def sampled_beta(beta: np.ndarray, estimator: str) -> np.ndarray:
    """The exponent used in eq. (20) for the sampled consensus: ``(n,)``."""
    return np.ones_like(beta) if estimator == "tempered" else beta


def _own_log_likelihood(xs, ys, q, n_values):
    """``log P(Y[i] = y_l | x_j)`` (n_x, n_y) and the match indicator (n_x, n_y, n_w)."""
    match = xs[:, None, :] == ys[None, :, :]
    log_hit, log_miss = np.log(q), np.log1p(-q) - np.log(n_values - 1)
    return np.where(match, log_hit, log_miss).sum(axis=2), match


def _log_own(xs, ys, q, n_values, normalize):
    g, match = _own_log_likelihood(xs, ys, q, n_values)
    if normalize:
        g = g - np.logaddexp.reduce(g, axis=1, keepdims=True)  # P̌ = P / sum_l P (Sec. III-B)
    return g, match


def _b(log_weights, log_p_check):
    """``B = w p̌ log(p̌ / m)`` of eq. (11): (n_x, n_y)."""
    p = np.exp(log_p_check)
    w = np.exp(log_weights)
    m = w @ p
    return w[:, None] * p * (log_p_check - np.log(m)[None])


def sampled_utility(
    states, log_weights, obs_samples, log_p_check, q, q_k, n_values=2, normalize=True
) -> float:
    """One robot's ``U[i](c)`` (eq. 11) in nats, densely.

    Parameters
    ----------
    states : (n_x, n_w) int
    log_weights : (n_x,)
    obs_samples : (n_y, n_w) int
        The robot's own observation samples.
    log_p_check : (n_x, n_y)
        ``log p̌`` (eq. 20), e.g. from ``information.sampled_log_probabilities``.
    q, q_k : (n_w,)
        The robot's cell measurement probabilities at ``c`` and at ``c_k``.
    normalize : bool
        Normalize the robot's sampled measurement probabilities over ``l`` (the paper's).
    """
    g_c, _ = _log_own(states, obs_samples, q, n_values, normalize)
    g_k, _ = _log_own(states, obs_samples, q_k, n_values, normalize)
    return float((np.exp(g_c - g_k) * _b(log_weights, log_p_check)).sum())


def sampled_utility_gradient(
    states, log_weights, obs_samples, log_p_check, q, dq, n_values=2, normalize=True
) -> np.ndarray:
    """``dU[i]/dc`` (eq. 12) at ``c = c_k`` in nats per metre, densely: ``(2,)``.

    ``dq : (n_w, 2)`` is the gradient of ``q`` at ``c_k``; other arguments as in
    :func:`sampled_utility` (with ``q`` at ``c_k``).
    """
    g, match = _log_own(states, obs_samples, q, n_values, normalize)
    # d log P(y_l | x_j) / dc = sum_m ([match] / q_m - [miss] / (1 - q_m)) dq_m
    coeff = np.where(match, 1.0 / q, -1.0 / (1.0 - q))  # (n_x, n_y, n_w)
    dlog = coeff @ dq  # (n_x, n_y, 2)
    if normalize:
        p_own = np.exp(g)
        dlog = dlog - (p_own[:, :, None] * dlog).sum(axis=1, keepdims=True)
    b = _b(log_weights, log_p_check)
    return (b[:, :, None] * dlog).sum(axis=(0, 1))
