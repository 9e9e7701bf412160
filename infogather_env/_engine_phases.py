"""Pieces of the engine's step: the release schedule, the leaders' shared draws, joined fields.

Used by :func:`infogather_env.engine.step` and its sampled consensus.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from . import information, sensors

__all__ = ["_released", "_shared_state_draws", "_merge_fields"]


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

    sensors_ = sensors.SensorArray(
        old.sensors.centers, join(old.sensors.radii, new.sensors.radii),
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
