"""The engine's step phases: the observed update, the sampled consensus and their pieces.

:func:`observed_update` (observation, eq. 21, SIR) and :func:`sampled_consensus` (observation
samples, eq. 17-20, the utility field of eq. 11-12) on the rows of an
:class:`~infogather_env.engine.EngineState`; the release schedule, the leaders' shared draws and
joined utility fields. Used by :func:`infogather_env.engine.step`, which re-exports them.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from . import belief, consensus, estimators, information, sensors
from .streams import WorldStreams

__all__ = ["observed_update", "sampled_consensus", "_released", "_shared_state_draws", "_merge_fields"]


def _released(config, num_steps: np.ndarray) -> np.ndarray:
    """``(W, n_r) bool``: robot ``i`` is released at step ``i * release_interval``."""
    release_step = np.arange(config.scenario.n_robots) * config.scenario.release_interval
    return release_step[None, :] <= num_steps[:, None]


def _shared_state_draws(adjacency, flat, n_obs_samples, streams):
    """``estimators.shared_state_draws`` in every world at once, as inputs of the sampling kernel.

    Each connected component of each world's graph observes the ``n_y`` states drawn by its
    lowest-indexed robot; the leaders draw from their own world's generator, in index order,
    as the single environment's leaders do (one ``(n_groups, n_y)`` draw per world).

    Parameters
    ----------
    adjacency : (W, n_r, n_r) 0/1, zero for robots not in ``flat``
    flat : (n,) int
        Flat (world-major) indices of the robots, ascending.
    streams : WorldStreams
        Over the rows ``flat``.

    Returns
    -------
    source : (n,) int64
        Each robot's leader (a row of ``flat``), whose sample set it draws from.
    u_row : (n,) int64
        Each robot's component: its row of ``u_index``.
    u_index : (n_groups, n_y) float64
        The leaders' index uniforms.
    """
    w, nr, _ = adjacency.shape
    n = len(flat)
    compact = np.full(w * nr, -1, dtype=np.intp)
    compact[flat] = np.arange(n)
    k, i, j = np.nonzero(adjacency)
    graph = sp.csr_matrix(
        (np.ones(len(k), dtype=np.int8), (compact[k * nr + i], compact[k * nr + j])), shape=(n, n)
    )
    # labels in order of each component's lowest row, as the single environment's: world-major
    _, label = connected_components(graph, directed=False)
    _, leader = np.unique(label, return_index=True)  # each component's lowest-indexed robot
    u_index = streams.subset(leader).random((len(leader), n_obs_samples))
    return leader[label].astype(np.int64), label.astype(np.int64), u_index


def _merge_fields(old: information.UtilityField, keep: np.ndarray, new, flat):
    """One field holding ``old``'s rows where ``keep >= 0`` and ``new``'s for robots ``flat``."""
    kept_flat = np.flatnonzero(keep.ravel() >= 0)
    old_rows = keep.ravel()[kept_flat]

    def join(a, b):
        return np.concatenate([a[old_rows], b])

    centers = old.sensors.centers  # shared, or per row (random_partition)
    if centers.ndim == 3:
        centers = join(centers, new.sensors.centers)
    sensors_ = sensors.SensorArray(
        centers, join(old.sensors.radii, new.sensors.radii),
        join(old.sensors.max_accuracy, new.sensors.max_accuracy), old.sensors.min_accuracy,
        old.sensors.profile,
    )
    field = dataclasses.replace(
        old, states=join(old.states, new.states), obs_samples=join(old.obs_samples, new.obs_samples),
        b_unscaled=join(old.b_unscaled, new.b_unscaled), row_scale=join(old.row_scale, new.row_scale),
        positions=join(old.positions, new.positions), sensors=sensors_,
        accuracy_k=None if old.accuracy_k is None or new.accuracy_k is None
        else join(old.accuracy_k, new.accuracy_k),
        _token=[0], _generation=0,  # a joined copy: it aliases no reused buffer
    )
    index_of = np.full(keep.size, -1, dtype=np.int64)
    index_of[kept_flat] = np.arange(len(kept_flat))
    index_of[flat] = len(kept_flat) + np.arange(len(flat))
    return field, index_of.reshape(keep.shape)

def _consensus(config, adjacency: np.ndarray, degree: np.ndarray, l0: np.ndarray,
               flat: np.ndarray, previous=None):
    """Belief consensus of the robots ``flat`` in their own worlds: ``(log_pi, beta)`` per row.

    Small networks run per world in the compiled kernels (``consensus.world_weights``, then
    ``consensus.apply_world_weights`` on the rows ``flat``); from ``consensus.AUTO_SPARSE_MIN``
    robots on, the worlds' block-diagonal adjacency goes to the sparse form. The weights ``psi``
    of ``previous`` are kept for every graph that equals its own.

    Parameters
    ----------
    adjacency : (W, n_r, n_r) int8, zero for robots not in ``flat``
    degree : (W, n_r) int64
        Its row sums.
    l0 : (n, ...) float64
        The log beliefs of the robots ``flat`` (flat world-major indices, ascending).
    previous : consensus.WorldWeights or consensus.SparseWeights, optional
        The weights of the last consensus.

    Returns
    -------
    log_pi : (n, ...) float64
    beta : (n,) float64
    weights : consensus.WorldWeights or consensus.SparseWeights
        For the next consensus.
    """
    sc = config.scenario
    rounds, rule = sc.n_consensus_rounds, sc.consensus_rule
    if sc.n_robots >= consensus.AUTO_SPARSE_MIN:
        adj = consensus.block_adjacency(adjacency, degree, flat)
        weights = consensus.sparse_weights(adj, rounds, rule, previous=previous)
        return (*consensus.apply_sparse_weights(weights, l0), weights)
    weights = consensus.world_weights(adjacency, rounds, rule, previous=previous)
    # l0: the kernels' finite log likelihoods of the robots flat, the graphs' only members
    return (*consensus.apply_world_weights_unchecked(weights, l0, flat), weights)


def observed_update(config, state, flat: np.ndarray) -> None:
    """Observe the ground truth, belief consensus (observed, eq. 21), SIR, centralized reference.

    The part of :func:`step` after the move and the reward, in place on ``state``: the
    observation and its log likelihood (``sensors.read``), then eq. (21) and SIR (Algorithm 2)
    fused per robot on the state arrays (``belief.observed_sir_update``), all compiled. Draws
    from the worlds' generators as :func:`step` does.

    Parameters
    ----------
    flat : (n,) int
        Flat (world-major) indices of the robots that observe, ascending, each active and
        released (``numpy.flatnonzero((state.active & state.released).ravel())`` in a step).
    """
    flat = _checked_rows(config, state, flat)
    _observed_update(config, state, flat)


def sampled_consensus(config, state, worlds: np.ndarray) -> None:
    """Observation samples, belief consensus (sampled, eq. 19-20) and the utility field (eq. 11-12).

    The last part of :func:`step` (and of :func:`reset_worlds`), in place on ``state``, for the
    active and released robots of ``worlds``; the other worlds keep their field rows,
    consensus results and generators untouched.

    Parameters
    ----------
    worlds : (n_worlds,) bool
    """
    worlds = np.asarray(worlds)
    if worlds.shape != (config.n_worlds,) or worlds.dtype != bool:
        raise ValueError(f"worlds: a ({config.n_worlds},) bool array expected, got {worlds.dtype} "
                         f"{worlds.shape}")
    _sampled_consensus(config, state, worlds)


def _checked_rows(config, state, flat) -> np.ndarray:
    """``flat`` as int64 flat indices of active, released robots, ascending; else ValueError."""
    flat = np.asarray(flat)
    if flat.ndim != 1 or (len(flat) and not np.issubdtype(flat.dtype, np.integer)):
        raise ValueError(f"flat: a 1-d array of robot indices expected, got {flat.dtype} {flat.shape}")
    flat = flat.astype(np.int64)
    part = (state.active & state.released).ravel()
    if len(flat) and (flat.min() < 0 or flat.max() >= part.size or np.any(np.diff(flat) <= 0)
                      or not part[flat].all()):
        raise ValueError("flat: ascending flat indices of active, released robots expected")
    return flat


def _observed_update(config, state, flat: np.ndarray, q=None) -> None:
    """:func:`observed_update` of checked rows; ``q (n, n_w)`` at the robots' positions if known."""
    sc = config.scenario
    w, nr = config.n_worlds, sc.n_robots
    if len(flat) == 0:
        return
    rows = flat // nr  # the world of each robot
    streams = WorldStreams(state.rngs, rows, pool=state.draw_pool)
    if q is None:
        q = state.sensors.accuracy(state.positions.reshape(-1, 2)[flat], flat)
    truth = state.truth[rows]
    uniforms, shifts = sensors.draw_reading_numbers(truth.shape, sc.n_values, streams)
    y, l0 = sensors.read(truth, q, sc.n_values, uniforms, shifts)
    # belief consensus (observed) on the belief vectors pi_0[j] = P(y[i] | x_j), eq. (21)
    live = np.zeros(w * nr, dtype=bool)
    live[flat] = True
    adjacency, degree = consensus.disk_graphs(state.positions, live.reshape(w, nr), sc.comm_radius)
    lpi, beta, state.consensus_weights = _consensus(
        config, adjacency, degree, l0, flat, state.consensus_weights
    )
    # eq. (21) and sequential importance resampling (Algorithm 2), in place
    belief.observed_sir_update(
        state.states.reshape(w * nr, sc.n_state_samples, sc.n_cells),
        state.log_weights.reshape(w * nr, sc.n_state_samples), flat, lpi, beta,
        sc.stay_probability, sc.n_values, streams, sc.resample_threshold,
    )
    if state.reference is not None:
        for k in np.unique(rows):  # optional analysis: one small exact filter per world
            state.reference[k].update(y[rows == k], q[rows == k])
            state.reference[k].predict()


def _sampled_consensus(config, state, worlds: np.ndarray,
                       accuracy=None) -> None:
    """:func:`sampled_consensus`; ``accuracy = (rows, q, dq)`` at the current positions if known.

    ``accuracy`` is used when its rows are this call's robots (no failure or release since).
    """
    sc = config.scenario
    w, nr = config.n_worlds, sc.n_robots
    chosen = state.active & state.released & worlds[:, None]
    flat = np.flatnonzero(chosen.ravel())
    adjacency, degree = consensus.disk_graphs(state.positions, chosen, sc.comm_radius)
    state.adjacency = np.where(worlds[:, None, None], adjacency, state.adjacency)
    for name in ("beta", "utility_k"):
        arr = getattr(state, name).copy()
        arr[worlds] = 0.0
        setattr(state, name, arr)
    state.gradient_k = state.gradient_k.copy()
    state.gradient_k[worlds] = 0.0
    keep = state.field_index.copy()
    keep[worlds] = -1
    if len(flat) == 0:
        state.field_index = keep
        if not (keep >= 0).any():
            state.field = None
        return
    rows = flat // nr  # the world of each robot
    streams = WorldStreams(state.rngs, rows, pool=state.draw_pool)
    pos = state.positions.reshape(-1, 2)[flat]
    if accuracy is None or not np.array_equal(accuracy[0], flat):
        accuracy = (flat, *state.sensors.accuracy_and_gradient(pos, flat))
    q = accuracy[1]
    states = state.states.reshape(w * nr, sc.n_state_samples, sc.n_cells)[flat]
    log_weights = state.log_weights.reshape(w * nr, sc.n_state_samples)[flat]
    if sc.sampled_estimator == "shared_draws":
        source, u_row, u_index = _shared_state_draws(adjacency, flat, sc.n_obs_samples, streams)
    elif sc.common_random_numbers:  # one row of index uniforms per world (Fig. 6)
        worlds_drawn, u_row = np.unique(rows, return_inverse=True)
        u_index = WorldStreams(state.rngs, worlds_drawn).random((len(worlds_drawn), sc.n_obs_samples))
        source = None
    else:
        source, u_row, u_index = None, None, streams.random((len(flat), sc.n_obs_samples))
    u_obs, shifts = sensors.draw_reading_numbers(
        (len(flat), sc.n_obs_samples, sc.n_cells), sc.n_values, streams
    )
    # Fig. 6 and eq. (19): index draws, readings and l0 (n, n_w V, n_y) in one compiled pass
    _, y, l0 = belief.observation_samples(
        states, log_weights, q, sc.n_values, u_index, u_obs, shifts, source, u_row
    )
    lpi, beta, state.consensus_weights = _consensus(
        config, adjacency, degree, l0, flat, state.consensus_weights
    )
    everything = bool(worlds.all())
    field, utility, grad = information.prepare(
        states, log_weights, y, lpi, estimators.sampled_beta(beta, sc.sampled_estimator), pos,
        state.sensors.subset(flat), sc.n_values,
        out=state.b_buffer if everything else None, dtype=sc.dtype,
        workspace=None if state.field is None else state.field.workspace, accuracy=accuracy[1:],
    )
    state.beta.ravel()[flat] = beta
    state.utility_k.ravel()[flat] = utility * information.LOG2E
    state.gradient_k.reshape(-1, 2)[flat] = grad * information.LOG2E
    if everything or state.field is None:
        index_of = np.full(w * nr, -1, dtype=np.int64)
        index_of[flat] = np.arange(len(flat))
        state.field, state.field_index = field, index_of.reshape(w, nr)
        if not everything:  # first reset of a subset: rows of other worlds are never read
            state.field_index[~worlds] = -1
        return
    state.field, state.field_index = _merge_fields(state.field, keep, field, flat)
