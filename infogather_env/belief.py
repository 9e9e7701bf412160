"""Batched weighted environment-state sample sets (Sec. III-B, III-D, Algorithm 2).

Robot ``i`` holds ``n_state_samples`` joint state samples ``x[i, j]`` (one value per cell) with
normalized log weights. Every function works on all robots at once.

Resampling: systematic, applied per robot when its effective sample size
``1 / sum(w**2)`` falls below ``threshold * n_state_samples`` (``threshold = 1`` resamples every
step, ``0`` never).
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from .sensors import sample_observations

__all__ = [
    "init_samples",
    "one_hot",
    "observed_log_likelihood",
    "draw_indices",
    "draw_observation_samples",
    "systematic_resample",
    "effective_sample_size",
    "propagate",
    "sir_update",
    "marginals",
    "entropy_bits",
]


def init_samples(
    n_robots: int, n_state_samples: int, n_cells: int, n_values: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Uniform prior: independent uniform cells, equal weights.

    Each cell's values are stratified: the sample set holds every value equally often (up to
    one when ``V`` does not divide ``n_state_samples``), in an independent random order per robot
    and cell, so every marginal starts at ``1 / V`` and the entropy at ``n_cells log2 V`` bits.

    Returns
    -------
    states : (n_robots, n_state_samples, n_cells) int8
    log_weights : (n_robots, n_state_samples) float64
    """
    offsets = rng.integers(0, n_values, size=(n_robots, 1, n_cells))
    balanced = (np.arange(n_state_samples)[None, :, None] + offsets) % n_values
    states = rng.permuted(balanced, axis=1).astype(np.int8)
    log_weights = np.full((n_robots, n_state_samples), -np.log(n_state_samples))
    return states, log_weights


def one_hot(states: np.ndarray, n_values: int, dtype=np.float64) -> np.ndarray:
    """One-hot encoding ``H`` with column ``m * V + v`` set when cell ``m`` has value ``v``.

    Parameters
    ----------
    states : (..., n_cells) int

    Returns
    -------
    (..., n_cells * V) dtype
    """
    out = (states[..., None] == np.arange(n_values, dtype=states.dtype)).astype(dtype)
    return out.reshape(*states.shape[:-1], -1)


def observed_log_likelihood(
    states: np.ndarray, log_pi: np.ndarray, beta: np.ndarray, n_values: int
) -> np.ndarray:
    """Log joint measurement probabilities of the state samples after consensus (eq. 21).

    ``log p[i]_j = beta[i] * sum_m log pi[i][m * V + x[i, j, m]] = beta[i] * (H[i] log pi[i])_j``:
    each robot's consensus belief vector, read at every sample's cell values and raised to the
    consensus exponent, approximates the product over all robots of ``P(y[v] | x[i, j])``.

    Parameters
    ----------
    states : (n_robots, n_state_samples, n_cells) int8
        The state samples ``x[i, j]``.
    log_pi : (n_robots, n_cells * V) float64
        Log consensus belief vectors (observed) in the compressed layout of
        ``sensors.observation_log_likelihood``: entry ``m * V + v`` for cell ``m``, value ``v``.
    beta : (n_robots,) float64
        Consensus exponents ``beta[i]``.
    n_values : int
        ``V``.

    Returns
    -------
    (n_robots, n_state_samples) float64
        ``log p[i]_j``, the input of ``sir_update``.
    """
    # eq. (21): beta H log pi, with H reduced to [x_m = v] for v >= 1 (the v = 0 terms are
    # sum_m log pi[m V] - sum_{v >= 1} [x_m = v] log pi[m V]): n_w (V - 1) products per sample
    nr, nx, nw = states.shape
    lp = log_pi.reshape(nr, nw, n_values)
    diff = (lp[:, :, 1:] - lp[:, :, :1]).reshape(nr, -1, 1)  # (n_r, n_w (V - 1), 1)
    if n_values == 2:
        h = states.astype(np.float64)
    else:
        h = (states[..., None] == np.arange(1, n_values, dtype=states.dtype)).reshape(nr, nx, -1)
        h = h.astype(np.float64)
    return beta[:, None] * (np.matmul(h, diff)[:, :, 0] + lp[:, :, 0].sum(axis=1)[:, None])


def draw_indices(
    log_weights: np.ndarray, n: int, rng: np.random.Generator, common: bool = False
) -> np.ndarray:
    """Draw ``n`` sample indices per robot with probabilities ``w`` (inverse CDF).

    Parameters
    ----------
    log_weights : (n_robots, n_state_samples)
    n : int
    common : bool
        Common random numbers: every robot uses the same uniform for its ``l``-th draw, so robots
        with (nearly) the same belief draw (nearly) the same state for index ``l`` (docs/ARCHITECTURE.md,
        "Common random numbers").

    Returns
    -------
    (n_robots, n) int64
    """
    nr, nx = log_weights.shape
    cdf = np.cumsum(np.exp(log_weights), axis=1)
    cdf /= cdf[:, -1:]
    u = rng.random((1, n) if common else (nr, n))
    u = np.broadcast_to(u, (nr, n))
    return _batched_searchsorted(cdf, u)


def draw_observation_samples(
    states: np.ndarray,
    log_weights: np.ndarray,
    q: np.ndarray,
    n_obs_samples: int,
    n_values: int,
    rng: np.random.Generator,
    common: bool = False,
) -> np.ndarray:
    """Observation samples ``y[i, l]`` (Fig. 6).

    Each robot draws ``n_obs_samples`` states from its weighted set, then one observation of each
    through its own sensor model.

    Parameters
    ----------
    states : (n_robots, n_state_samples, n_cells) int8
    log_weights : (n_robots, n_state_samples)
    q : (n_robots, n_cells)
        Cell measurement probabilities at the robots' current configurations.

    Returns
    -------
    (n_robots, n_obs_samples, n_cells) int8
    """
    idx = draw_indices(log_weights, n_obs_samples, rng, common)
    drawn = np.take_along_axis(states, idx[:, :, None], axis=1)
    return sample_observations(drawn, q, n_values, rng)


def _batched_searchsorted(cdf: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Row-wise ``searchsorted(cdf[i], u[i], side="right")`` in one call.

    Each row of ``cdf`` (ending at exactly 1) is shifted by its row index so the rows form one
    sorted array; ``u`` in [0, 1) is shifted the same way.
    """
    nrow, n = cdf.shape
    offset = np.arange(nrow, dtype=np.float64)[:, None]
    flat = (cdf + offset).ravel()
    idx = np.searchsorted(flat, (u + offset).ravel(), side="right").reshape(u.shape)
    return np.minimum(idx - np.arange(nrow)[:, None] * n, n - 1)


def effective_sample_size(log_weights: np.ndarray) -> np.ndarray:
    """``1 / sum_j w_j**2`` per robot: ``(n_robots,)``."""
    return np.exp(-logsumexp(2.0 * log_weights, axis=1))


def systematic_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling indices, one uniform offset per row.

    Parameters
    ----------
    weights : (n_rows, n) float, rows summing to 1

    Returns
    -------
    (n_rows, n) int64
        Offspring indices; the count of index ``j`` is ``floor(n w_j)`` or ``ceil(n w_j)``.
    """
    nrow, n = weights.shape
    cdf = np.cumsum(weights, axis=1)
    cdf /= cdf[:, -1:]
    u = (rng.random((nrow, 1)) + np.arange(n)) / n
    return _batched_searchsorted(cdf, u)


def propagate(
    states: np.ndarray, stay_probability: float, n_values: int, rng: np.random.Generator
) -> np.ndarray:
    """Draw ``x_{k+1} ~ P(X_{k+1} | X_k = x_k)`` for every sample (Algorithm 2, line 3).

    Each cell keeps its value with ``stay_probability``, else takes one of the other values
    uniformly (Sec. V-A, Tables II-III). Returns a fresh int8 array of the same shape.
    """
    if stay_probability >= 1.0:
        return states.copy()
    change = rng.random(states.shape) >= stay_probability
    if n_values == 2:
        return np.where(change, 1 - states, states).astype(np.int8)
    shift = rng.integers(1, n_values, size=states.shape)
    return np.where(change, (states + shift) % n_values, states).astype(np.int8)


def sir_update(
    states: np.ndarray,
    log_weights: np.ndarray,
    log_p: np.ndarray,
    stay_probability: float,
    n_values: int,
    rng: np.random.Generator,
    threshold: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sequential importance resampling (Algorithm 2) for every robot.

    Parameters
    ----------
    states : (n_robots, n_state_samples, n_cells) int8
    log_weights : (n_robots, n_state_samples)
    log_p : (n_robots, n_state_samples)
        ``log p[i]_j``, the approximated joint measurement probabilities (eq. 21).
    threshold : float
        Resample robots whose ESS is below ``threshold * n_state_samples``.

    Returns
    -------
    states, log_weights : fresh arrays of the input shapes
    resampled : (n_robots,) bool
    """
    # Algorithm 2 line 4 / eq. (14): w_{k+1} = w_k p_j / sum_j' w_k p_j'
    lw = log_weights + log_p
    lw = lw - logsumexp(lw, axis=1, keepdims=True)
    # line 3: propagate every sample through the transition model
    new_states = propagate(states, stay_probability, n_values, rng)
    # line 7: systematic resampling when the effective sample size is low
    nx = lw.shape[1]
    resampled = effective_sample_size(lw) < threshold * nx
    if resampled.any():
        rows = np.flatnonzero(resampled)
        # a row-aware stream (engine.WorldStreams) draws the resampled rows from their worlds
        row_rng = rng.subset(rows) if hasattr(rng, "subset") else rng
        idx = systematic_resample(np.exp(lw[rows]), row_rng)
        new_states[rows] = np.take_along_axis(new_states[rows], idx[:, :, None], axis=1)
        lw[rows] = -np.log(nx)
    return new_states, lw, resampled


def marginals(states: np.ndarray, log_weights: np.ndarray, n_values: int) -> np.ndarray:
    """Per-cell marginals of the weighted sample sets.

    Parameters
    ----------
    states : (n_robots, n_state_samples, n_cells) int8
    log_weights : (n_robots, n_state_samples)

    Returns
    -------
    (n_robots, n_cells, V) float64
        ``P[i](X[m] = v) = sum_j w[i, j] [x[i, j, m] == v]``.
    """
    w = np.exp(log_weights)
    nr, nx, nw = states.shape
    out = np.empty((nr, nw, n_values))
    for v in range(n_values):
        out[:, :, v] = np.einsum("rj,rjm->rm", w, (states == v).astype(np.float64))
    return out


def entropy_bits(marg: np.ndarray) -> np.ndarray:
    """Sum over cells of the marginal entropies in bits (Fig. 10, 13).

    Parameters
    ----------
    marg : (..., n_cells, V)

    Returns
    -------
    (...,) float64
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -np.where(marg > 0, marg * np.log2(marg), 0.0)
    return h.sum(axis=(-2, -1))
