"""Disk graph, FloodMax and belief consensus in networks of unknown topology (Sec. IV).

Every robot runs, in parallel and for ``n_rounds`` communication rounds (Algorithm 3):

* FloodMax (eq. 15): ``delta[i] <- max(delta[i], max_{v in N[i]} delta[v])``, started at
  ``|N[i]| + 1``; after ``diam(G)`` rounds it is the maximum degree plus one (Lemma 1);
* consensus (eq. 17) on ``psi[i]`` (started at ``e_i``) and its exponential form (eq. 18) on the
  belief ``pi[i]``, here in log form::

      log pi[i] <- a log pi0[i] + b log pi[i] + c sum_{v in N[i]} log pi[v]
      a = (delta' - delta) / delta',  b = (delta - |N[i]|) / delta',  c = 1 / delta'

  with ``delta`` before and ``delta'`` after this round's FloodMax (Remark 8).

Afterwards ``beta[i] = 1 / max_v psi[i, v]``. Since ``log pi[i] = sum_v psi[i, v] log pi0[v]``
(both recursions are the same linear map), ``beta[i] * psi[i, v] <= 1``: no robot's observation
is counted more than once, however early consensus stops, and ``beta[i] <= n_robots``.

Note: Algorithm 3 in the paper swaps the two initialisations by a typo; here ``delta0 = |N| + 1``
and ``psi0 = e_i`` as the text of Sec. IV-B/D says.

No robot's result depends on knowing ``n_robots`` or the graph: robot ``i`` only ever combines its
own state with its neighbours' (the ``(n_robots, n_robots)`` ``psi`` is the simulator's storage of
every robot's growing indexed vector). Metropolis-Hastings weights (Xiao et al. 2007) are offered
as an alternative rule; they need only the neighbours' degrees.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = [
    "RULES",
    "disk_graph",
    "validate_adjacency",
    "floodmax",
    "metropolis_weights",
    "belief_consensus",
    "consensus_with_weights",
    "consensus_weights",
]

RULES = ("floodmax", "metropolis")


def disk_graph(positions: np.ndarray, radius: float, active: np.ndarray | None = None) -> np.ndarray:
    """Ideal disk communication graph.

    Parameters
    ----------
    positions : (n_robots, 2) float64
    radius : float
        Robots closer than ``radius`` (inclusive) are linked.
    active : (n_robots,) bool, optional
        Inactive (failed) robots have no links.

    Returns
    -------
    (n_robots, n_robots) int8
        Symmetric 0/1 adjacency without self loops.
    """
    diff = positions[:, None, :] - positions[None, :, :]
    d2 = (diff * diff).sum(axis=-1)
    adj = d2 <= radius * radius
    np.fill_diagonal(adj, False)
    if active is not None:
        active = np.asarray(active, dtype=bool)
        adj &= active[:, None] & active[None, :]
    return adj.astype(np.int8)


def validate_adjacency(adjacency: np.ndarray, n_robots: int | None = None) -> np.ndarray:
    """Check an adjacency matrix and return it as float64.

    Raises
    ------
    ValueError
        If it is not square, not 0/1, not symmetric, has self loops, or has the wrong size.
    """
    a = np.asarray(adjacency)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"adjacency: must be a square (n_robots, n_robots) matrix, got {a.shape}")
    if n_robots is not None and a.shape[0] != n_robots:
        raise ValueError(f"adjacency: expected shape ({n_robots}, {n_robots}), got {a.shape}")
    if not np.all((a == 0) | (a == 1)):
        raise ValueError("adjacency: entries must be 0 or 1")
    if not np.array_equal(a, a.T):
        raise ValueError("adjacency: must be symmetric (undirected graph)")
    if np.any(np.diag(a) != 0):
        raise ValueError("adjacency: must have no self loops (zero diagonal)")
    return a.astype(np.float64)


def floodmax(adjacency: np.ndarray, n_rounds: int) -> np.ndarray:
    """FloodMax (eq. 15) from ``delta0 = |N[i]| + 1``.

    Returns
    -------
    (n_rounds + 1, n_robots) float64
        ``delta`` after each round, row 0 the initial values.
    """
    a = validate_adjacency(adjacency)
    mask = a > 0
    delta = a.sum(axis=1) + 1.0
    out = [delta]
    for _ in range(int(n_rounds)):
        neigh = np.where(mask, delta[None, :], -np.inf).max(axis=1, initial=-np.inf)
        delta = np.maximum(delta, neigh)
        out.append(delta)
    return np.array(out)


def metropolis_weights(adjacency: np.ndarray) -> np.ndarray:
    """Metropolis-Hastings consensus weights ``W[i, v] = 1 / (1 + max(|N[i]|, |N[v]|))``.

    Returns
    -------
    (n_robots, n_robots) float64
        Symmetric, doubly stochastic, diagonal ``1 - sum`` of the row's off-diagonal entries.
    """
    a = validate_adjacency(adjacency)
    deg = a.sum(axis=1)
    w = a / (1.0 + np.maximum(deg[:, None], deg[None, :]))
    np.fill_diagonal(w, 1.0 - w.sum(axis=1))
    return w


def _flatten(x: np.ndarray) -> tuple[np.ndarray, tuple[int, ...]]:
    x = np.asarray(x, dtype=np.float64)
    return x.reshape(x.shape[0], -1), x.shape


def belief_consensus(
    log_pi0: np.ndarray, adjacency: np.ndarray, n_rounds: int, rule: str = "floodmax"
) -> tuple[np.ndarray, np.ndarray]:
    """Belief consensus (Algorithm 3) in log form.

    Parameters
    ----------
    log_pi0 : (n_robots, ...) float64
        Each robot's log belief: the compressed sampled matrix ``(n_cells * V, n_obs_samples)``
        or the observed vector ``(n_cells * V,)``, or any trailing shape.
    adjacency : (n_robots, n_robots)
        Symmetric 0/1 without self loops.
    n_rounds : int
        ``n_pi``; 0 returns the inputs with ``beta = 1``.
    rule : str
        ``"floodmax"`` (eq. 15, 17, 18; the paper's) or ``"metropolis"``.

    Returns
    -------
    log_pi : (n_robots, ...) float64
        Log consensus states after ``n_rounds`` (a fresh array).
    beta : (n_robots,) float64
        ``1 / ||psi[i]||_inf``; ``beta[i] * log_pi[i]`` estimates ``sum_v log_pi0[v]``.
    """
    log_pi, psi = consensus_with_weights(log_pi0, adjacency, n_rounds, rule)
    return log_pi, 1.0 / psi.max(axis=1)


def consensus_weights(adjacency: np.ndarray, n_rounds: int, rule: str = "floodmax") -> np.ndarray:
    """Every robot's consensus weights ``psi`` after ``n_rounds`` (eq. 15 then eq. 17 each round).

    Parameters
    ----------
    adjacency : (n_robots, n_robots)
        Validated 0/1 adjacency (float).
    n_rounds : int
    rule : str

    Returns
    -------
    (n_robots, n_robots) float64
        Row ``i`` is robot ``i``'s indexed vector ``psi[i]`` (started at ``e_i``).
    """
    a = np.asarray(adjacency, dtype=np.float64)
    nr = len(a)
    psi0 = np.eye(nr)
    psi = psi0.copy()
    if rule == "metropolis":
        w = metropolis_weights(a)
        for _ in range(int(n_rounds)):
            psi = w @ psi
        return psi
    deg = a.sum(axis=1)
    # eq. (15) runs first in every round (Remark 8): delta before and after round k
    deltas = floodmax(a, n_rounds)
    for delta, delta_new in zip(deltas[:-1], deltas[1:]):
        # eq. (17): psi <- a psi0 + b psi + c sum_N psi_v
        ca = ((delta_new - delta) / delta_new)[:, None]
        cb = ((delta - deg) / delta_new)[:, None]
        cc = (1.0 / delta_new)[:, None]
        psi = ca * psi0 + cb * psi + cc * (a @ psi)
    return psi


def consensus_with_weights(
    log_pi0: np.ndarray, adjacency: np.ndarray, n_rounds: int, rule: str = "floodmax"
) -> tuple[np.ndarray, np.ndarray]:
    """As :func:`belief_consensus`, returning ``psi`` ``(n_robots, n_robots)`` instead of beta."""
    if rule not in RULES:
        raise ValueError(f"rule: must be one of {RULES}, got {rule!r}")
    if int(n_rounds) != n_rounds or n_rounds < 0:
        raise ValueError(f"n_rounds: must be an integer >= 0, got {n_rounds}")
    l0, shape = _flatten(log_pi0)
    nr = l0.shape[0]
    a = validate_adjacency(adjacency, nr)
    if not np.all(np.isfinite(l0)):
        raise ValueError("log_pi0: must be finite")
    psi = consensus_weights(a, n_rounds, rule)
    # Eq. (18) in log form is the same linear recursion as eq. (17) on psi, started at each
    # robot's own log pi_0 instead of e_i, so after n_rounds log pi[i] = sum_v psi[i, v] log pi_0[v]
    # exactly: one product with the final weights replaces n_rounds products over the beliefs.
    # psi[i, v] is zero for robots more than n_rounds hops away, so each robot's result still
    # depends on its n_rounds-hop neighbourhood only.
    psi_op = psi if np.count_nonzero(psi) > 0.25 * nr * nr else sp.csr_matrix(psi)
    lpi = np.asarray(psi_op @ l0)
    return lpi.reshape(shape), psi
