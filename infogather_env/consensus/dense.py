"""The dense consensus form: FloodMax (eq. 15), consensus (eq. 17) and its log form (eq. 18).

``psi`` is one ``(n_robots, n_robots)`` array (:func:`consensus_weights`, the reference and the
tests' oracle of the other forms), or one per world for many small networks at once, compiled
and parallel over the worlds (:class:`WorldWeights`: :func:`world_weights`, then
:func:`apply_world_weights`; :func:`world_consensus` is both). :func:`floodmax` and
:func:`metropolis_weights` serve the sparse form too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .graphs import _check_world_adjacency, _kernels, validate_adjacency

__all__ = [
    "RULES",
    "floodmax",
    "metropolis_weights",
    "consensus_weights",
    "WorldWeights",
    "world_weights",
    "apply_world_weights",
    "world_consensus",
]

RULES = ("floodmax", "metropolis")


def _neighbour_max(a: sp.csr_matrix, x: np.ndarray) -> np.ndarray:
    """``max_{v in N[i]} x[v]`` per row of a canonical CSR adjacency (``-inf`` without neighbours)."""
    out = np.full(a.shape[0], -np.inf)
    starts = a.indptr[:-1]
    has = a.indptr[1:] > starts
    if has.any():
        # rows without neighbours are skipped, so consecutive starts bound each row's entries
        out[has] = np.maximum.reduceat(x[a.indices], starts[has])
    return out


def floodmax(adjacency, n_rounds: int) -> np.ndarray:
    """FloodMax (eq. 15) from ``delta0 = |N[i]| + 1``.

    Parameters
    ----------
    adjacency : (n_robots, n_robots) array or scipy.sparse matrix
    n_rounds : int

    Returns
    -------
    (n_rounds + 1, n_robots) float64
        ``delta`` after each round, row 0 the initial values.
    """
    a = validate_adjacency(adjacency)
    if sp.issparse(a):
        delta = np.diff(a.indptr).astype(np.float64) + 1.0
        out = [delta]
        for _ in range(int(n_rounds)):
            delta = np.maximum(delta, _neighbour_max(a, delta))
            out.append(delta)
        return np.array(out)
    mask = a > 0
    delta = a.sum(axis=1) + 1.0
    out = [delta]
    for _ in range(int(n_rounds)):
        neigh = np.where(mask, delta[None, :], -np.inf).max(axis=1, initial=-np.inf)
        delta = np.maximum(delta, neigh)
        out.append(delta)
    return np.array(out)


def metropolis_weights(adjacency):
    """Metropolis-Hastings consensus weights ``W[i, v] = 1 / (1 + max(|N[i]|, |N[v]|))``.

    Parameters
    ----------
    adjacency : (n_robots, n_robots) array or scipy.sparse matrix

    Returns
    -------
    (n_robots, n_robots) float64 array (CSR matrix for a sparse adjacency)
        Symmetric, doubly stochastic, diagonal ``1 - sum`` of the row's off-diagonal entries.
    """
    a = validate_adjacency(adjacency)
    if sp.issparse(a):
        deg = np.diff(a.indptr).astype(np.float64)
        rows = np.repeat(np.arange(a.shape[0]), np.diff(a.indptr))
        off = sp.csr_matrix(
            (1.0 / (1.0 + np.maximum(deg[rows], deg[a.indices])), a.indices, a.indptr), shape=a.shape
        )
        diag = 1.0 - np.asarray(off.sum(axis=1)).ravel()
        return (off + sp.diags(diag)).tocsr()
    deg = a.sum(axis=1)
    w = a / (1.0 + np.maximum(deg[:, None], deg[None, :]))
    np.fill_diagonal(w, 1.0 - w.sum(axis=1))
    return w


def _flatten(x: np.ndarray) -> tuple[np.ndarray, tuple[int, ...]]:
    x = np.asarray(x, dtype=np.float64)
    return x.reshape(x.shape[0], -1), x.shape


def _check_rule_rounds(rule: str, n_rounds) -> int:
    if rule not in RULES:
        raise ValueError(f"rule: must be one of {RULES}, got {rule!r}")
    if isinstance(n_rounds, bool) or int(n_rounds) != n_rounds or n_rounds < 0:
        raise ValueError(f"n_rounds: must be an integer >= 0, got {n_rounds}")
    return int(n_rounds)


def consensus_weights(adjacency, n_rounds: int, rule: str = "floodmax") -> np.ndarray:
    """Every robot's consensus weights ``psi`` after ``n_rounds`` (eq. 15 then eq. 17 each round).

    The dense reference form.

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
    a = adjacency.toarray() if sp.issparse(adjacency) else adjacency
    a = np.asarray(a, dtype=np.float64)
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


@dataclass(frozen=True)
class WorldWeights:
    """Every world's consensus weights, to apply to any number of beliefs over the same graphs.

    Attributes
    ----------
    adjacency : (n_worlds, n_robots, n_robots) int8
        The graphs they belong to.
    n_rounds : int
    rule : str
    psi : (n_worlds, n_robots, n_robots) float64
        ``psi[w, i]`` is robot ``i``'s indexed vector after ``n_rounds`` (eq. 15, 17).
    beta : (n_worlds, n_robots) float64
        ``1 / max_v psi[w, i, v]``.
    """

    adjacency: np.ndarray
    n_rounds: int
    rule: str
    psi: np.ndarray
    beta: np.ndarray


def world_weights(adjacency, n_rounds: int, rule: str = "floodmax", previous=None) -> WorldWeights:
    """Consensus weights ``psi`` of several independent small networks (compiled, parallel).

    ``psi`` depends on the graph only, so the worlds whose graph equals ``previous``'s (the same
    ``n_rounds`` and ``rule``) keep its weights and only the others are computed: the observed
    and the next sampled consensus of a step over one graph compute ``psi`` once.

    Parameters
    ----------
    adjacency : (n_worlds, n_robots, n_robots)
        Each world's symmetric 0/1 adjacency without self loops; robots absent from a world
        are rows without links (their ``psi`` row stays ``e_i``).
    n_rounds : int
        ``n_pi``.
    rule : str
        ``"floodmax"`` or ``"metropolis"``.
    previous : WorldWeights, optional

    Returns
    -------
    WorldWeights
        ``previous`` itself when every graph equals its graphs.
    """
    n_rounds = _check_rule_rounds(rule, n_rounds)
    a = np.asarray(adjacency)
    if (isinstance(previous, WorldWeights) and a.dtype == np.int8 and previous.n_rounds == n_rounds
            and previous.rule == rule and np.array_equal(previous.adjacency, a)):
        return previous  # the graphs it was checked and computed on: nothing to check or compute
    return _world_weights(_check_world_adjacency(a), n_rounds, rule, previous)


def _world_weights(a: np.ndarray, n_rounds: int, rule: str, previous) -> WorldWeights:
    """:func:`world_weights` of a validated C int8 adjacency."""
    nw, nr, _ = a.shape
    recompute = np.ones(nw, dtype=bool)
    if (isinstance(previous, WorldWeights) and previous.adjacency.shape == a.shape
            and previous.n_rounds == n_rounds and previous.rule == rule):
        recompute = (previous.adjacency != a).any(axis=(1, 2))
        if not recompute.any():
            return previous
        psi, beta = previous.psi.copy(), previous.beta.copy()
    else:
        psi, beta = np.empty((nw, nr, nr)), np.empty((nw, nr))
    a = a.copy()  # the graphs they belong to, whatever the caller does with its array
    k = _kernels()
    code = k.METROPOLIS if rule == "metropolis" else k.FLOODMAX
    degree = a.sum(axis=2, dtype=np.int64)
    # work: n_pi rounds of |N[i]| rows of n_r weights for every robot of the recomputed worlds
    work = n_rounds * int(degree[recompute].sum()) * nr + nw * nr * nr
    k.run(k.world_weights, work, a, degree, n_rounds, code, recompute, psi, beta)
    return WorldWeights(a, n_rounds, rule, psi, beta)


def apply_world_weights(weights: WorldWeights, log_pi0: np.ndarray, flat=None):
    """``log pi[i] = sum_v psi[i, v] log pi_0[v]`` (eq. 18 in log form) for robots of every world.

    Parameters
    ----------
    weights : WorldWeights
    log_pi0 : (n, ...) float64
        The log beliefs of the robots ``flat``, one row each (any trailing shape).
    flat : (n,) int, optional
        Flat world-major indices ``w * n_robots + i`` of the rows, each robot linked only to
        robots among them; default every robot of every world, in order.

    Returns
    -------
    log_pi : (n, ...) float64
        A fresh array.
    beta : (n,) float64
    """
    nw, nr, _ = weights.psi.shape
    l0 = np.asarray(log_pi0, dtype=np.float64)
    flat = np.arange(nw * nr) if flat is None else np.asarray(flat, dtype=np.int64)
    if flat.ndim != 1 or l0.shape[:1] != flat.shape:
        raise ValueError(f"log_pi0: expected {len(flat)} rows (one per robot of flat), got {l0.shape}")
    if len(flat) and (flat.min() < 0 or flat.max() >= nw * nr):
        raise ValueError(f"flat: indices must lie in [0, {nw * nr}), got {flat.min()}..{flat.max()}")
    if not np.all(np.isfinite(l0)):
        raise ValueError("log_pi0: must be finite")
    row_of = np.full(nw * nr, -1, dtype=np.int64)
    row_of[flat] = np.arange(len(flat))
    if len(flat) < nw * nr and weights.adjacency.reshape(nw * nr, nr)[row_of < 0].any():
        raise ValueError("flat: every robot linked in the graphs of weights must be among the rows")
    return apply_world_weights_unchecked(weights, l0, flat, row_of)


def apply_world_weights_unchecked(weights: WorldWeights, l0: np.ndarray, flat: np.ndarray,
                                  row_of=None):
    """:func:`apply_world_weights` of checked inputs: finite float64 ``l0``, int64 ``flat``.

    ``row_of`` : (n_worlds n_robots,) int64, the row of each robot in ``flat`` (-1 for none).
    """
    nw, nr, _ = weights.psi.shape
    if row_of is None:
        row_of = np.full(nw * nr, -1, dtype=np.int64)
        row_of[flat] = np.arange(len(flat))
    rows = np.ascontiguousarray(l0.reshape(len(flat), -1))
    lpi = np.empty(rows.shape)
    k = _kernels()
    work = len(flat) * nr * rows.shape[1]  # at most n_r terms of F numbers per row
    k.run(k.apply_world_weights, work, weights.psi, rows, flat, row_of, lpi)
    return lpi.reshape(l0.shape), weights.beta.reshape(-1)[flat]


def world_consensus(
    log_pi0: np.ndarray, adjacency: np.ndarray, n_rounds: int, rule: str = "floodmax"
) -> tuple[np.ndarray, np.ndarray]:
    """Belief consensus (Algorithm 3) in each of several independent networks at once.

    The dense form of :func:`belief_consensus` with a leading world axis: world ``w``'s result
    is ``belief_consensus(log_pi0[w], adjacency[w], n_rounds, rule, method="dense")`` (to
    rounding), compiled and parallel over the worlds (:func:`world_weights`, then
    :func:`apply_world_weights`) for ``O(n_worlds n_r^2 (n_pi d + F))`` work at degree ``d``.
    Meant for many small networks (the worlds of a world-batched simulation); robots absent
    from a world are rows without links (their result is their own ``log_pi0`` with
    ``beta = 1``).

    Parameters
    ----------
    log_pi0 : (n_worlds, n_robots, ...) float64
    adjacency : (n_worlds, n_robots, n_robots)
        Each world's symmetric 0/1 adjacency without self loops.
    n_rounds : int
    rule : str

    Returns
    -------
    log_pi : (n_worlds, n_robots, ...) float64
    beta : (n_worlds, n_robots) float64
    """
    n_rounds = _check_rule_rounds(rule, n_rounds)
    l0 = np.asarray(log_pi0, dtype=np.float64)
    nw, nr = l0.shape[:2]
    a = _check_world_adjacency(adjacency, (nw, nr, nr))
    if not np.all(np.isfinite(l0)):
        raise ValueError("log_pi0: must be finite")
    weights = _world_weights(a, n_rounds, rule, None)
    lpi, beta = apply_world_weights(weights, l0.reshape(nw * nr, *l0.shape[2:]))
    return lpi.reshape(l0.shape), beta.reshape(nw, nr)
