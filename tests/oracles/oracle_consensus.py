"""Plain numpy forms of the compiled consensus kernels: the oracles of tests/unit/test_consensus_kernels.py.

``disk_graphs`` is the engine's per-world disk graph and ``world_consensus`` the batched dense
consensus as the package computed them before the kernels (``infogather_env._consensus_kernels``).
"""

import numpy as np


def disk_graphs(positions, active, radius):
    """Per-world ideal disk graphs among active robots: ``(W, n_r, n_r)`` int8 (inclusive radius).

    Parameters
    ----------
    positions : (W, n_r, 2) float64
    active : (W, n_r) bool
    radius : float
    """
    diff = positions[:, :, None, :] - positions[:, None, :, :]
    d2 = (diff * diff).sum(axis=-1)
    adj = d2 <= radius * radius
    adj &= ~np.eye(positions.shape[1], dtype=bool)
    adj &= active[:, :, None] & active[:, None, :]
    return adj.astype(np.int8)


def world_weights(adjacency, n_rounds, rule="floodmax"):
    """Every world's ``psi`` ``(W, n_r, n_r)`` after ``n_rounds`` (eq. 15 then eq. 17 each round)."""
    a = np.asarray(adjacency).astype(np.float64)
    nw, nr, _ = a.shape
    psi0 = np.broadcast_to(np.eye(nr), (nw, nr, nr))
    psi = psi0.copy()
    deg = a.sum(axis=2)
    if rule == "metropolis":
        w = a / (1.0 + np.maximum(deg[:, :, None], deg[:, None, :]))
        w[:, np.arange(nr), np.arange(nr)] = 1.0 - w.sum(axis=2)
        for _ in range(int(n_rounds)):
            psi = w @ psi
        return psi
    mask = a > 0
    delta = deg + 1.0
    for _ in range(int(n_rounds)):
        # eq. (15) first in every round (Remark 8), then eq. (17) with delta before/after
        neigh = np.where(mask, delta[:, None, :], -np.inf).max(axis=2, initial=-np.inf)
        new = np.maximum(delta, neigh)
        ca = ((new - delta) / new)[:, :, None]
        cb = ((delta - deg) / new)[:, :, None]
        cc = (1.0 / new)[:, :, None]
        psi = ca * psi0 + cb * psi + cc * (a @ psi)
        delta = new
    return psi


def world_consensus(log_pi0, adjacency, n_rounds, rule="floodmax"):
    """``(log_pi, beta)`` of every world: ``(W, n_r, ...)`` and ``(W, n_r)``."""
    l0 = np.asarray(log_pi0, dtype=np.float64)
    nw, nr = l0.shape[:2]
    psi = world_weights(adjacency, n_rounds, rule)
    # eq. (18) in log form: log pi[i] = sum_v psi[i, v] log pi_0[v]
    lpi = np.matmul(psi, l0.reshape(nw, nr, -1)).reshape(l0.shape)
    return lpi, 1.0 / psi.max(axis=2)
