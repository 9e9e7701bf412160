"""Batched weighted environment-state sample sets (Sec. III-B, III-D, Algorithm 2).

Robot ``i`` holds ``n_state_samples`` joint state samples ``x[i, j]`` (one value per cell) with
normalized log weights. Every function works on all robots at once.

Resampling: systematic, applied per robot when its effective sample size
``ESS = 1 / sum(w**2)`` is below ``threshold * n_state_samples`` (strictly). The ESS is computed
from the weights scaled by the largest, ``(sum e)**2 / sum e**2`` with ``e = w / max w``, so equal
weights give exactly ``n_state_samples`` for every ``n_state_samples``: ``threshold = 0`` never
resamples, ``threshold = 1`` resamples every robot whose weights differ (``ESS = n_x / (1 + cv**2)``
with ``cv`` the weights' relative spread; a spread below about 1e-7 rounds to ``n_x``), and a set
of equal weights, which resampling would return unchanged, is left as it is and draws nothing.

The work is done by compiled kernels (``_belief_kernels``), one pass per robot; the functions here
draw the random numbers from the generator first, in the order and shapes documented on each, and
allocate the outputs.
"""

from __future__ import annotations

import numpy as np

from . import _belief_kernels as _k
from . import sensors

__all__ = [
    "init_samples",
    "one_hot",
    "observed_log_likelihood",
    "draw_indices",
    "observation_samples",
    "draw_observation_samples",
    "systematic_resample",
    "effective_sample_size",
    "propagate",
    "sir_update",
    "observed_sir_update",
    "marginals",
    "marginals_and_entropy",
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
    states = np.ascontiguousarray(states, dtype=np.int8)
    out = np.empty(states.shape[:2])
    _k.observed_log_likelihood_kernel(
        states, _f64(log_pi), _f64(beta), n_values, out
    )
    return out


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
        Row ``i``, entry ``l``: the first ``j`` whose cumulative weight exceeds the uniform.
    """
    log_weights = _f64(log_weights)
    nr = log_weights.shape[0]
    u = rng.random((1, n) if common else (nr, n))
    index = np.empty((nr, n), dtype=np.int64)
    _k.draw_kernel(log_weights, _uniform_rows(nr, common), u, index)
    return index


def observation_samples(
    states: np.ndarray,
    log_weights: np.ndarray,
    q: np.ndarray,
    n_values: int,
    u_index: np.ndarray,
    u_obs: np.ndarray,
    shifts: np.ndarray,
    source: np.ndarray | None = None,
    u_row: np.ndarray | None = None,
    log_belief: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Observation samples (Fig. 6) and their log belief (eq. 19), from drawn random numbers.

    Robot ``i`` draws its ``l``-th state from robot ``source[i]``'s weighted set (inverse CDF at
    ``u_index[u_row[i], l]``) and reads it through its own sensor (``u_obs``, ``shifts``, as
    ``sensors.read``); one compiled pass per robot.

    Parameters
    ----------
    states : (n_s, n_state_samples, n_cells) int8
    log_weights : (n_s, n_state_samples) float64
    q : (n, n_cells) float64
        The observing robots' cell measurement probabilities.
    u_index : (n_u, n_obs_samples) float64
        Uniforms of the index draws.
    u_obs, shifts : (n, n_obs_samples, n_cells)
        From ``sensors.draw_reading_numbers``.
    source : (n,) int, optional
        Whose sample set robot ``i`` draws from (default ``i``; ``n_s = n``).
    u_row : (n,) int, optional
        Robot ``i``'s row of ``u_index`` (default ``i``; one shared row: common random numbers).
    log_belief : bool
        Also compute the log belief matrix.

    Returns
    -------
    index : (n, n_obs_samples) int64
        The drawn sample indices (into ``states[source[i]]``).
    y : (n, n_obs_samples, n_cells) int8
        The observation samples ``y[i, l]``.
    log_belief : (n, n_cells * V, n_obs_samples) float64 or None
        ``log pi_0`` of the sampled consensus (``sensors.observation_log_likelihood(y, q, V)``).
    """
    n, ny = len(q), u_index.shape[1]
    nw = states.shape[2]
    source = np.arange(n) if source is None else np.asarray(source, dtype=np.int64)
    u_row = np.arange(n) if u_row is None else np.asarray(u_row, dtype=np.int64)
    q = _f64(q)
    log_hit, log_miss = sensors.log_likelihood_tables(q, n_values) if log_belief else (q, q)
    index = np.empty((n, ny), dtype=np.int64)
    y = np.empty((n, ny, nw), dtype=np.int8)
    lb = np.empty((n, nw * n_values, ny)) if log_belief else _k.skipped()
    sh = _k.skipped(np.int64) if n_values == 2 else shifts
    _k.sample_kernel(
        np.ascontiguousarray(states, dtype=np.int8), _f64(log_weights), source, u_row,
        _f64(u_index), _f64(u_obs), sh, q, log_hit, log_miss, n_values, index, y, lb,
    )
    return index, y, (lb if log_belief else None)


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
    through its own sensor model: the index uniforms first, then the readings' random numbers
    (:func:`observation_samples` with them).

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
    nr, nw = states.shape[0], states.shape[2]
    u_index = rng.random((1, n_obs_samples) if common else (nr, n_obs_samples))
    u_obs, shifts = sensors.draw_reading_numbers((nr, n_obs_samples, nw), n_values, rng)
    return observation_samples(
        states, log_weights, q, n_values, u_index, u_obs, shifts,
        u_row=_uniform_rows(nr, common), log_belief=False,
    )[1]


def effective_sample_size(log_weights: np.ndarray) -> np.ndarray:
    """``1 / sum_j w_j**2`` per robot: ``(n_robots,)``.

    Computed as ``(sum_j e_j)**2 / sum_j e_j**2`` with ``e_j = w_j / max w``, so equal weights
    give exactly ``n_state_samples`` whatever it is (the resampling rule in the module docstring).
    """
    log_weights = _f64(log_weights)
    out = np.empty(log_weights.shape[0])
    _k.ess_kernel(log_weights, out)
    return out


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
    weights = _f64(weights)
    u = rng.random((weights.shape[0], 1))
    index = np.empty(weights.shape, dtype=np.int64)
    _k.systematic_kernel(weights, u, index)
    return index


def propagate(
    states: np.ndarray, stay_probability: float, n_values: int, rng: np.random.Generator
) -> np.ndarray:
    """Draw ``x_{k+1} ~ P(X_{k+1} | X_k = x_k)`` for every sample (Algorithm 2, line 3).

    Each cell keeps its value with ``stay_probability``, else takes one of the other values
    uniformly (Sec. V-A, Tables II-III). Returns a fresh int8 array of the same shape.
    """
    states = np.ascontiguousarray(states, dtype=np.int8)
    if stay_probability >= 1.0:
        return states.copy()
    uniforms, shifts = sensors.draw_reading_numbers(states.shape, n_values, rng)
    out = np.empty_like(states)
    _k.propagate_kernel(states, uniforms, shifts, float(stay_probability), n_values, out)
    return out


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
        Resample robots whose ESS is below ``threshold * n_state_samples`` (module docstring).

    Returns
    -------
    states, log_weights : fresh arrays of the input shapes
    resampled : (n_robots,) bool
    """
    new_states = np.array(states, dtype=np.int8, order="C")
    new_lw = np.array(log_weights, dtype=np.float64, order="C")
    resampled = _sir(
        new_states, new_lw, np.arange(len(new_states)), np.zeros((0, 0)), np.zeros(0), _f64(log_p),
        stay_probability, n_values, rng, threshold,
    )
    return new_states, new_lw, resampled


def observed_sir_update(
    states: np.ndarray,
    log_weights: np.ndarray,
    rows: np.ndarray,
    log_pi: np.ndarray,
    beta: np.ndarray,
    stay_probability: float,
    n_values: int,
    rng,
    threshold: float = 0.5,
) -> np.ndarray:
    """Eq. (21) and SIR (Algorithm 2) for robots ``rows``, in place, fused per robot.

    ``observed_log_likelihood`` then ``sir_update`` (same draws, same results), written into
    ``states[rows]`` and ``log_weights[rows]``.

    Parameters
    ----------
    states : (n_s, n_state_samples, n_cells) int8, C-contiguous
        Updated in place at ``rows``.
    log_weights : (n_s, n_state_samples) float64, C-contiguous
        Updated in place at ``rows``.
    rows : (n,) int
    log_pi : (n, n_cells * V) float64
        The observed consensus's log belief vectors of robots ``rows``.
    beta : (n,) float64
    rng : numpy.random.Generator or engine.WorldStreams
        Over the ``n`` robots.

    Returns
    -------
    (n,) bool
        The robots resampled.
    """
    for name, arr, dtype in (("states", states, np.int8), ("log_weights", log_weights, np.float64)):
        if arr.dtype != dtype or not arr.flags.c_contiguous or not arr.flags.writeable:
            raise ValueError(f"{name}: must be a writeable C-contiguous {np.dtype(dtype)} array "
                             "(it is updated in place)")
    return _sir(
        states, log_weights, np.asarray(rows, dtype=np.int64), _f64(log_pi), _f64(beta),
        np.zeros((0, 0)), stay_probability, n_values, rng, threshold,
    )


def _sir(states, log_weights, rows, log_pi, beta, log_p, stay, n_values, rng, threshold):
    """The one SIR path: weights, ESS and prediction in one kernel, then the resampled rows'."""
    n, nx, nw = len(rows), states.shape[1], states.shape[2]
    if stay < 1.0:  # Algorithm 2, line 3: the prediction's random numbers
        u_move, shifts = sensors.draw_reading_numbers((n, nx, nw), n_values, rng)
    else:
        u_move, shifts = _k.skipped(), _k.skipped(np.int64)
    resampled = np.empty(n, dtype=bool)
    _k.sir_kernel(
        states, log_weights, rows, log_pi, beta, log_p, u_move, shifts, float(stay), n_values,
        float(threshold), resampled,
    )
    if resampled.any():  # line 7: systematic resampling, drawn for the resampled rows only
        picked = np.flatnonzero(resampled)
        # a row-aware stream (engine.WorldStreams) draws the resampled rows from their worlds
        row_rng = rng.subset(picked) if hasattr(rng, "subset") else rng
        u = row_rng.random((len(picked), 1))
        _k.resample_kernel(states, log_weights, rows[picked], u, -np.log(nx))
    return resampled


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
    return marginals_and_entropy(states, log_weights, n_values, entropy=False)[0]


def marginals_and_entropy(
    states: np.ndarray, log_weights: np.ndarray, n_values: int, entropy: bool = True
) -> tuple[np.ndarray, np.ndarray | None]:
    """:func:`marginals` and their :func:`entropy_bits` in one compiled pass per robot.

    Returns
    -------
    marginals : (n_robots, n_cells, V) float64
    entropy : (n_robots,) float64 (bits) or None
    """
    states = np.ascontiguousarray(states, dtype=np.int8)
    nr, _, nw = states.shape
    marg = np.empty((nr, nw, n_values))
    ent = np.empty(nr) if entropy else np.empty(0)
    _k.marginals_kernel(states, _f64(log_weights), marg, ent)
    return marg, (ent if entropy else None)


def entropy_bits(marg: np.ndarray) -> np.ndarray:
    """Sum over cells of the marginal entropies in bits (Fig. 10, 13).

    Parameters
    ----------
    marg : (..., n_cells, V)

    Returns
    -------
    (...,) float64
    """
    marg = _f64(marg)
    flat = marg.reshape(-1, *marg.shape[-2:])
    out = np.empty(len(flat))
    _k.entropy_kernel(flat, out)
    return out.reshape(marg.shape[:-2])


def _f64(a) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (no copy when it already is one)."""
    return np.ascontiguousarray(a, dtype=np.float64)


def _uniform_rows(n: int, common: bool) -> np.ndarray:
    """Each robot's row of the index uniforms: all row 0 (common random numbers) or its own."""
    return np.zeros(n, dtype=np.int64) if common else np.arange(n)
