"""What the engine's state shows the outside: observations, global state, the exact reference.

Re-exported by :mod:`infogather_env.engine`; see :class:`~infogather_env.engine.EngineState`
for the arrays read here.
"""

from __future__ import annotations

import numpy as np

__all__ = ["observation_layout", "observations", "global_state", "centralized_entropy_bits"]


def observation_layout(n_cells: int, n_values: int = 2) -> dict[str, slice]:
    """Named slices of an agent's observation vector (the environment's docstring table).

    Returns
    -------
    dict of str -> slice
        In order; the last slice's stop is the observation size.
    """
    sizes = [
        ("position", 2),
        ("sensor_radius", 1),
        ("max_accuracy", 1),
        ("marginals", n_cells * (n_values - 1)),
        ("cell_offsets", 2 * n_cells),
        ("n_neighbors", 1),
        ("beta", 1),
        ("utility", 1),
        ("utility_gradient", 2),
        ("time", 1),
    ]
    out, start = {}, 0
    for name, size in sizes:
        out[name] = slice(start, start + size)
        start += size
    return out


def observations(config, state) -> np.ndarray:
    """Every robot's observation, the single environment's layout: ``(W, n_r, obs_dim)`` float32.

    Failed robots' rows are computed as for the others (callers mask them). Robots not yet
    released have no links, ``beta = 0``, utility and gradient 0 (the single environment's).
    """
    sc = config.scenario
    lay = config.layout
    w, nr = config.n_worlds, sc.n_robots
    obs = np.zeros((w, nr, config.obs_dim), dtype=np.float32)
    obs[..., lay["position"]] = state.positions
    obs[..., lay["sensor_radius"]] = state.sensors.radii.reshape(w, nr, 1)
    obs[..., lay["max_accuracy"]] = state.sensors.max_accuracy.reshape(w, nr, 1)
    obs[..., lay["marginals"]] = state.marginals[..., 1:].reshape(w, nr, -1)
    offsets = state.cell_centers[:, None] - state.positions[:, :, None]
    obs[..., lay["cell_offsets"]] = offsets.reshape(w, nr, -1)
    obs[..., lay["n_neighbors"]] = state.adjacency.sum(axis=2, keepdims=True)
    obs[..., lay["beta"]] = state.beta[..., None]
    obs[..., lay["utility"]] = state.utility_k[..., None]
    obs[..., lay["utility_gradient"]] = state.gradient_k
    obs[..., lay["time"]] = np.minimum(1.0, state.num_steps / config.max_cycles)[:, None, None]
    return obs


def global_state(config, state) -> np.ndarray:
    """Each world's global state for centralized critics: ``(W, state_dim)`` float32.

    Positions ``(n_r, 2)``, alive flags ``(n_r,)``, ``beta`` ``(n_r,)``, every robot's marginals
    ``(n_r, n_w (V - 1))``, the ground truth ``(n_w,)`` and ``k / max_cycles``, per world.
    """
    w = config.n_worlds
    parts = [
        state.positions.reshape(w, -1),
        state.active.astype(np.float64),
        state.beta,
        state.marginals[..., 1:].reshape(w, -1),
        state.truth.astype(np.float64),
        np.minimum(1.0, state.num_steps / config.max_cycles)[:, None],
    ]
    return np.concatenate(parts, axis=1).astype(np.float32)


def centralized_entropy_bits(state) -> np.ndarray:
    """``(W,)`` cell-marginal entropy of the exact centralized posterior (NaN without it)."""
    if state.reference is None:
        return np.full(len(state.rngs), np.nan)
    return np.array([ref.marginal_entropy_bits() for ref in state.reference])
