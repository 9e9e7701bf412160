"""The tests' numpy oracles of the compiled sensor and sample-set kernels (not shipped).

The plain array forms of ``sensors.sample_observations`` / ``observation_log_likelihood`` and
of ``belief``'s index draws, eq. (21), SIR (Algorithm 2), marginals and entropy, drawing from
the generator in the same order and shapes as the package. ``tests/unit/test_obs_kernels.py``
compares the kernels with them (float64 within 1e-12 relative, integers exactly) and
``tests/oracles/reference_env.py`` runs the single environment's timeline on them.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from infogather_env.sensors import log_likelihood_tables


def observation_log_likelihood(observations, q, n_values):
    """``(n, n_w V)`` or ``(n, n_w V, k)``: row ``m V + v`` holds ``log P(Y[m] = y[m] | X[m] = v)``."""
    log_hit, log_miss = log_likelihood_tables(q, n_values)
    values = np.arange(n_values)
    if observations.ndim == 2:
        match = observations[:, :, None] == values  # (nr, nw, V)
        table = np.where(match, log_hit[:, :, None], log_miss[:, :, None])
        return table.reshape(len(q), -1)
    nr, ny, nw = observations.shape
    seen = observations.transpose(0, 2, 1)  # (nr, nw, ny)
    table = np.empty((nr, nw, n_values, ny))
    for v in values:
        table[:, :, v] = np.where(seen == v, log_hit[:, :, None], log_miss[:, :, None])
    return table.reshape(nr, -1, ny)


def sample_observations(states, q, n_values, rng):
    """Each value kept with probability ``q``, else one of the other ``V - 1`` uniformly (int8)."""
    extra = states.ndim - 2
    qb = q.reshape(q.shape[0], *([1] * extra), q.shape[1])
    wrong = rng.random(states.shape) >= qb
    if n_values == 2:
        return np.where(wrong, 1 - states, states).astype(np.int8)
    shift = rng.integers(1, n_values, size=states.shape)
    return np.where(wrong, (states + shift) % n_values, states).astype(np.int8)


def observed_log_likelihood(states, log_pi, beta, n_values):
    """Eq. (21): ``beta[i] (H[i] log pi[i])_j`` with the one-hot ``H``: ``(n, n_x)``."""
    nr, nx, nw = states.shape
    h = (states[..., None] == np.arange(n_values)).reshape(nr, nx, -1).astype(np.float64)
    return beta[:, None] * np.einsum("rjc,rc->rj", h, log_pi)


def _searchsorted_rows(cdf, u):
    """Row-wise ``searchsorted(cdf[i], u[i], side="right")``, capped at ``n - 1``."""
    n = cdf.shape[1]
    idx = np.stack([np.searchsorted(c, row, side="right") for c, row in zip(cdf, u)])
    return np.minimum(idx, n - 1)


def draw_indices(log_weights, n, rng, common=False):
    """Inverse-CDF draws ``(n_robots, n)``, one shared uniform row with ``common``."""
    nr = log_weights.shape[0]
    cdf = np.cumsum(np.exp(log_weights), axis=1)
    cdf /= cdf[:, -1:]
    u = rng.random((1, n) if common else (nr, n))
    return _searchsorted_rows(cdf, np.broadcast_to(u, (nr, n)))


def draw_observation_samples(states, log_weights, q, n_obs_samples, n_values, rng, common=False):
    """Fig. 6: indices drawn, states gathered, read through the sensors: ``(n, n_y, n_w)`` int8."""
    idx = draw_indices(log_weights, n_obs_samples, rng, common)
    drawn = np.take_along_axis(states, idx[:, :, None], axis=1)
    return sample_observations(drawn, q, n_values, rng)


def effective_sample_size(log_weights):
    """``(sum e)**2 / sum e**2`` with ``e = w / max w`` (equal weights give exactly ``n_x``)."""
    e = np.exp(log_weights - log_weights.max(axis=1, keepdims=True))
    return e.sum(axis=1) ** 2 / (e * e).sum(axis=1)


def systematic_resample(weights, rng):
    """Offspring indices ``(n_rows, n)`` at positions ``(u + l) / n`` on each row's CDF."""
    nrow, n = weights.shape
    cdf = np.cumsum(weights, axis=1)
    cdf /= cdf[:, -1:]
    u = (rng.random((nrow, 1)) + np.arange(n)) / n
    return _searchsorted_rows(cdf, u)


def propagate(states, stay_probability, n_values, rng):
    """Every cell kept with ``stay_probability``, else one of the other values uniformly."""
    if stay_probability >= 1.0:
        return states.copy()
    change = rng.random(states.shape) >= stay_probability
    if n_values == 2:
        return np.where(change, 1 - states, states).astype(np.int8)
    shift = rng.integers(1, n_values, size=states.shape)
    return np.where(change, (states + shift) % n_values, states).astype(np.int8)


def sir_update(states, log_weights, log_p, stay_probability, n_values, rng, threshold=0.5):
    """Algorithm 2: weights (eq. 14), propagate, systematic resampling of rows with a low ESS."""
    lw = log_weights + log_p
    lw = lw - logsumexp(lw, axis=1, keepdims=True)
    new_states = propagate(states, stay_probability, n_values, rng)
    nx = lw.shape[1]
    resampled = effective_sample_size(lw) < threshold * nx
    if resampled.any():
        rows = np.flatnonzero(resampled)
        row_rng = rng.subset(rows) if hasattr(rng, "subset") else rng
        idx = systematic_resample(np.exp(lw[rows]), row_rng)
        new_states[rows] = np.take_along_axis(new_states[rows], idx[:, :, None], axis=1)
        lw[rows] = -np.log(nx)
    return new_states, lw, resampled


def marginals(states, log_weights, n_values):
    """``(n, n_w, V)``: ``sum_j w[i, j] [x[i, j, m] == v]``."""
    w = np.exp(log_weights)
    nr, nx, nw = states.shape
    out = np.empty((nr, nw, n_values))
    for v in range(n_values):
        out[:, :, v] = np.einsum("rj,rjm->rm", w, (states == v).astype(np.float64))
    return out


def entropy_bits(marg):
    """``(...,)``: sum over cells of the marginal entropies in bits."""
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -np.where(marg > 0, marg * np.log2(marg), 0.0)
    return h.sum(axis=(-2, -1))
