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

Two implementations give the same results to float rounding:

``"dense"``
    ``psi`` as one ``(n_robots, n_robots)`` array, ``O(n_pi n_r^3 + n_r^2 F)`` for ``F`` numbers
    per belief. The reference (the tests' oracle). Many small networks at once (the worlds of a
    world-batched simulation) run compiled and parallel over the worlds: :func:`disk_graphs`,
    :func:`world_weights` and :func:`apply_world_weights` (:func:`world_consensus` is both), over
    the live robots' rows only, with absent robots as rows without links.
``"sparse"``
    The adjacency as a ``scipy.sparse`` CSR matrix. ``psi[i, v]`` is zero unless ``i`` and ``v``
    are in the same connected component, so the robots are grouped by component (size ``s``) and
    each component's weights are one dense ``(s, s)`` block; components of similar size (within a
    factor 2) are stacked and padded to the largest, so one batched product serves them all
    (components of at most ``_SMALL_BLOCK`` robots apply their weights as one CSR product). Cost
    ``O(n_pi nnz(A) s + sum s^2 F)``: linear in the number of components, e.g. the worlds of a
    world-batched simulation whose robots are flattened into one axis with a block-diagonal
    adjacency. Components larger than ``DENSE_BLOCK_MAX`` robots keep ``psi`` as a CSR matrix
    whose fill is each robot's ``n_pi``-hop neighbourhood: ``O(n_pi nnz(A) b + nnz(psi) F)`` for
    neighbourhoods of ``b`` robots, linear in ``n_r`` at bounded degree and ``n_pi``. (Once
    ``n_pi`` reaches a component's diameter every weight in it is nonzero, and any exact
    consensus costs ``s^2 F`` for that component.)

``method="auto"`` picks ``"sparse"`` for a ``scipy.sparse`` adjacency or ``n_robots >=
AUTO_SPARSE_MIN``.

``psi`` depends on the graph only. :func:`world_weights` and :func:`sparse_weights` return it as
an object to apply to several beliefs (:func:`apply_world_weights`, :func:`apply_sparse_weights`)
and, given the previous weights, compute it only for graphs that changed: a step's observed and
next sampled consensus run over the same graph unless a robot failed or was released between
them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

__all__ = [
    "RULES",
    "METHODS",
    "disk_graph",
    "block_disk_graph",
    "validate_adjacency",
    "floodmax",
    "metropolis_weights",
    "belief_consensus",
    "world_consensus",
    "consensus_with_weights",
    "consensus_weights",
    "disk_graphs",
    "block_adjacency",
    "WorldWeights",
    "world_weights",
    "apply_world_weights",
    "SparseWeights",
    "sparse_weights",
    "apply_sparse_weights",
]

RULES = ("floodmax", "metropolis")
METHODS = ("auto", "dense", "sparse")
#: ``method="auto"`` uses the sparse form from this many robots on (or for a sparse adjacency)
AUTO_SPARSE_MIN = 256
#: components larger than this keep their weights ``psi`` as a CSR matrix, not a dense block
DENSE_BLOCK_MAX = 2048
#: bytes of padded beliefs gathered per batched product in the sparse form
_CHUNK_BYTES = 64 * 2**20
#: components up to this size take ``log pi = psi @ log pi0`` as one CSR product (BLAS gains
#: little on tiny blocks and the padded gather would cost more than the product)
_SMALL_BLOCK = 32
#: fill of the padded blocks of ``psi`` from which their dense batched product gives ``log pi``
#: (below it the CSR product over the nonzeros: BLAS runs ~4x more multiply-adds a second)
_DENSE_PRODUCT_FILL = 0.25


def disk_graph(
    positions: np.ndarray, radius: float, active: np.ndarray | None = None, sparse: bool = False
):
    """Ideal disk communication graph.

    Parameters
    ----------
    positions : (n_robots, 2) float64
    radius : float
        Robots closer than ``radius`` (inclusive) are linked.
    active : (n_robots,) bool, optional
        Inactive (failed) robots have no links.
    sparse : bool
        Return a ``scipy.sparse`` CSR matrix, found with a k-d tree in ``O(n_r log n_r + edges)``
        instead of all ``n_r^2`` distances; the same links.

    Returns
    -------
    (n_robots, n_robots) int8 array, or CSR int8 matrix if ``sparse``
        Symmetric 0/1 adjacency without self loops.
    """
    positions = np.asarray(positions, dtype=np.float64)
    n = len(positions)
    keep = np.ones(n, bool) if active is None else np.asarray(active, dtype=bool)
    if sparse:
        from scipy.spatial import cKDTree

        if n == 0 or not np.isfinite(radius):
            i, j = np.nonzero(~np.eye(n, dtype=bool))
        else:
            # candidates from the tree, then the same squared-distance test as the dense form
            pairs = cKDTree(positions).query_pairs(radius * (1.0 + 1e-9) + 1e-300, output_type="ndarray")
            i, j = pairs[:, 0], pairs[:, 1]
        diff = positions[i] - positions[j]
        ok = ((diff * diff).sum(axis=-1) <= radius * radius) & keep[i] & keep[j] & (i != j)
        i, j = i[ok], j[ok]
        rows, cols = np.concatenate([i, j]), np.concatenate([j, i])
        adj = sp.csr_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n, n))
        adj.sum_duplicates()
        adj.data[:] = 1
        return adj
    # per axis: the (n, n, 2) difference array and its sum over a length-2 axis cost 3x more
    dx = positions[:, None, 0] - positions[None, :, 0]
    d2 = np.multiply(dx, dx, out=dx)
    dy = positions[:, None, 1] - positions[None, :, 1]
    d2 += np.multiply(dy, dy, out=dy)
    adj = d2 <= radius * radius
    np.fill_diagonal(adj, False)
    adj &= keep[:, None] & keep[None, :]
    return adj.astype(np.int8)


def block_disk_graph(positions: np.ndarray, radius: float, active: np.ndarray | None = None):
    """Disk graphs of several independent worlds as one block-diagonal CSR adjacency.

    Robot ``i`` of world ``w`` is row ``w * n_robots + i``; no link crosses worlds.

    Parameters
    ----------
    positions : (n_worlds, n_robots, 2) float64
    radius : float
        As :func:`disk_graph` (inclusive).
    active : (n_worlds, n_robots) bool, optional
        Inactive robots have no links.

    Returns
    -------
    (n_worlds * n_robots, n_worlds * n_robots) CSR int8
        Block ``w`` equals ``disk_graph(positions[w], radius, active[w])``.
    """
    positions = np.asarray(positions, dtype=np.float64)
    nw, n = positions.shape[:2]
    diff = positions[:, :, None, :] - positions[:, None, :, :]
    link = (diff * diff).sum(axis=-1) <= radius * radius  # (n_worlds, n, n)
    link[:, np.arange(n), np.arange(n)] = False
    if active is not None:
        act = np.asarray(active, dtype=bool).reshape(nw, n)
        link &= act[:, :, None] & act[:, None, :]
    w, i, j = np.nonzero(link)
    rows, cols = w * n + i, w * n + j
    return sp.csr_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(nw * n, nw * n))


def validate_adjacency(adjacency, n_robots: int | None = None):
    """Check an adjacency matrix and return it as float64.

    Parameters
    ----------
    adjacency : (n_robots, n_robots) array or scipy.sparse matrix
    n_robots : int, optional
        The expected size.

    Returns
    -------
    (n_robots, n_robots) float64 array, or a canonical CSR float64 matrix for a sparse input

    Raises
    ------
    ValueError
        If it is not square, not 0/1, not symmetric, has self loops, or has the wrong size.
    """
    if sp.issparse(adjacency):
        a = sp.csr_matrix(adjacency, dtype=np.float64, copy=True)
        a.sum_duplicates()
        a.eliminate_zeros()
        shape = a.shape
    else:
        a = np.asarray(adjacency)
        shape = a.shape
    if len(shape) != 2 or shape[0] != shape[1]:
        raise ValueError(f"adjacency: must be a square (n_robots, n_robots) matrix, got {shape}")
    if n_robots is not None and shape[0] != n_robots:
        raise ValueError(f"adjacency: expected shape ({n_robots}, {n_robots}), got {shape}")
    if sp.issparse(a):
        if not np.all(a.data == 1):
            raise ValueError("adjacency: entries must be 0 or 1")
        if (a != a.T).nnz:
            raise ValueError("adjacency: must be symmetric (undirected graph)")
        if np.any(a.diagonal() != 0):
            raise ValueError("adjacency: must have no self loops (zero diagonal)")
        a.sort_indices()
        return a
    if not np.all((a == 0) | (a == 1)):
        raise ValueError("adjacency: entries must be 0 or 1")
    if not np.array_equal(a, a.T):
        raise ValueError("adjacency: must be symmetric (undirected graph)")
    if np.any(np.diag(a) != 0):
        raise ValueError("adjacency: must have no self loops (zero diagonal)")
    return a.astype(np.float64)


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


def belief_consensus(
    log_pi0: np.ndarray, adjacency, n_rounds: int, rule: str = "floodmax", method: str = "auto"
) -> tuple[np.ndarray, np.ndarray]:
    """Belief consensus (Algorithm 3) in log form.

    Parameters
    ----------
    log_pi0 : (n_robots, ...) float64
        Each robot's log belief: the compressed sampled matrix ``(n_cells * V, n_obs_samples)``
        or the observed vector ``(n_cells * V,)``, or any trailing shape.
    adjacency : (n_robots, n_robots) array or scipy.sparse matrix
        Symmetric 0/1 without self loops. Several independent networks (worlds) flattened into one
        robot axis are one block-diagonal adjacency; no robot's result depends on another block.
    n_rounds : int
        ``n_pi``; 0 returns the inputs with ``beta = 1``.
    rule : str
        ``"floodmax"`` (eq. 15, 17, 18; the paper's) or ``"metropolis"``.
    method : str
        ``"dense"``, ``"sparse"`` or ``"auto"`` (module docstring); the same results to rounding.

    Returns
    -------
    log_pi : (n_robots, ...) float64
        Log consensus states after ``n_rounds`` (a fresh array).
    beta : (n_robots,) float64
        ``1 / ||psi[i]||_inf``; ``beta[i] * log_pi[i]`` estimates ``sum_v log_pi0[v]``.
    """
    log_pi, psi = consensus_with_weights(log_pi0, adjacency, n_rounds, rule, method)
    if sp.issparse(psi):
        return log_pi, 1.0 / psi.max(axis=1).toarray().ravel()
    return log_pi, 1.0 / psi.max(axis=1)


def _kernels():
    """The compiled kernels (:mod:`infogather_env._consensus_kernels`), imported on first use."""
    from . import _consensus_kernels

    return _consensus_kernels


def _check_rule_rounds(rule: str, n_rounds) -> int:
    if rule not in RULES:
        raise ValueError(f"rule: must be one of {RULES}, got {rule!r}")
    if isinstance(n_rounds, bool) or int(n_rounds) != n_rounds or n_rounds < 0:
        raise ValueError(f"n_rounds: must be an integer >= 0, got {n_rounds}")
    return int(n_rounds)


def _check_world_adjacency(adjacency, shape: tuple | None = None) -> np.ndarray:
    """Validate ``(n_worlds, n_robots, n_robots)`` 0/1 graphs; return them as C int8."""
    a = np.asarray(adjacency)
    if a.ndim != 3 or a.shape[1] != a.shape[2] or (shape is not None and a.shape != shape):
        want = "(n_worlds, n_robots, n_robots)" if shape is None else str(shape)
        raise ValueError(f"adjacency: expected shape {want}, got {a.shape}")
    if not np.all((a == 0) | (a == 1)):
        raise ValueError("adjacency: entries must be 0 or 1")
    if not np.array_equal(a, a.transpose(0, 2, 1)):
        raise ValueError("adjacency: must be symmetric (undirected graph)")
    nr = a.shape[1]
    if np.any(a[:, np.arange(nr), np.arange(nr)] != 0):
        raise ValueError("adjacency: must have no self loops (zero diagonal)")
    return np.ascontiguousarray(a, dtype=np.int8)


def disk_graphs(positions: np.ndarray, member: np.ndarray, radius: float):
    """Ideal disk graphs of several independent worlds (compiled, parallel over robots).

    World ``w``'s graph is ``disk_graph(positions[w], radius, member[w])``: robots closer than
    ``radius`` (inclusive: exactly ``radius`` apart are linked), both members, are neighbours.

    Parameters
    ----------
    positions : (n_worlds, n_robots, 2) float64
    member : (n_worlds, n_robots) bool
        Robots taking part in each world's network; the others have no links.
    radius : float

    Returns
    -------
    adjacency : (n_worlds, n_robots, n_robots) int8
        Symmetric 0/1 without self loops.
    degree : (n_worlds, n_robots) int64
        Neighbour counts ``|N[i]|``.
    """
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    member = np.ascontiguousarray(member, dtype=bool)
    if pos.ndim != 3 or pos.shape[2] != 2 or member.shape != pos.shape[:2]:
        raise ValueError(f"positions, member: expected (n_worlds, n_robots, 2) and (n_worlds, "
                         f"n_robots), got {pos.shape} and {member.shape}")
    nw, nr = member.shape
    adjacency = np.empty((nw, nr, nr), dtype=np.int8)
    degree = np.empty((nw, nr), dtype=np.int64)
    k = _kernels()
    k.run(k.disk_graphs, nw * nr * nr, pos, member, float(radius) * float(radius), adjacency, degree)
    return adjacency, degree


def block_adjacency(adjacency: np.ndarray, degree: np.ndarray, flat: np.ndarray) -> sp.csr_matrix:
    """The block-diagonal adjacency ``(n, n)`` of the robots ``flat`` of every world, as CSR.

    Parameters
    ----------
    adjacency : (n_worlds, n_robots, n_robots) int8
        From :func:`disk_graphs`, zero for robots not in ``flat``.
    degree : (n_worlds, n_robots) int64
        Its row sums.
    flat : (n,) int
        Flat world-major indices ``w * n_robots + i`` of the robots, ascending.

    Returns
    -------
    (n, n) canonical CSR int8
        Row ``r`` is robot ``flat[r]``; no link crosses worlds.
    """
    a = np.ascontiguousarray(adjacency, dtype=np.int8)
    flat = np.ascontiguousarray(flat, dtype=np.int64)
    n = len(flat)
    compact = np.full(a.shape[0] * a.shape[1], -1, dtype=np.int64)
    compact[flat] = np.arange(n)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.asarray(degree).ravel()[flat], out=indptr[1:])
    indices = np.empty(int(indptr[-1]), dtype=np.int64)
    k = _kernels()
    k.run(k.block_csr, n * a.shape[1], a, flat, compact, indptr, indices)
    return sp.csr_matrix((np.ones(len(indices), dtype=np.int8), indices, indptr), shape=(n, n))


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
    return _apply_world_weights(weights, l0, flat, row_of)


def _apply_world_weights(weights: WorldWeights, l0: np.ndarray, flat: np.ndarray, row_of=None):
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


def consensus_with_weights(
    log_pi0: np.ndarray, adjacency, n_rounds: int, rule: str = "floodmax", method: str = "auto"
):
    """As :func:`belief_consensus`, returning ``psi`` ``(n_robots, n_robots)`` instead of beta.

    ``psi`` is a dense array from the dense form and a CSR matrix from the sparse form.
    """
    if rule not in RULES:
        raise ValueError(f"rule: must be one of {RULES}, got {rule!r}")
    if method not in METHODS:
        raise ValueError(f"method: must be one of {METHODS}, got {method!r}")
    if int(n_rounds) != n_rounds or n_rounds < 0:
        raise ValueError(f"n_rounds: must be an integer >= 0, got {n_rounds}")
    l0, shape = _flatten(log_pi0)
    nr = l0.shape[0]
    a = validate_adjacency(adjacency, nr)
    if not np.all(np.isfinite(l0)):
        raise ValueError("log_pi0: must be finite")
    if method == "auto":
        method = "sparse" if sp.issparse(a) or nr >= AUTO_SPARSE_MIN else "dense"
    if method == "sparse":
        lpi, psi = _sparse_consensus(l0, sp.csr_matrix(a), int(n_rounds), rule)
        return lpi.reshape(shape), psi
    psi = consensus_weights(a, n_rounds, rule)
    # Eq. (18) in log form is the same linear recursion as eq. (17) on psi, started at each
    # robot's own log pi_0 instead of e_i, so after n_rounds log pi[i] = sum_v psi[i, v] log pi_0[v]
    # exactly: one product with the final weights replaces n_rounds products over the beliefs.
    # psi[i, v] is zero for robots more than n_rounds hops away, so each robot's result still
    # depends on its n_rounds-hop neighbourhood only.
    psi_op = psi if np.count_nonzero(psi) > 0.25 * nr * nr else sp.csr_matrix(psi)
    lpi = np.asarray(psi_op @ l0)
    return lpi.reshape(shape), psi


# --------------------------------------------------------------------- sparse form
def _round_coefficients(a: sp.csr_matrix, n_rounds: int, rule: str):
    """Per-round row coefficients of ``psi <- ca e_i + cb psi + cc (A' psi)`` (eq. 17).

    For FloodMax ``A' = A``; for Metropolis ``A'`` holds the off-diagonal weights and ``cb`` the
    diagonal, ``ca = 0``. Returns the operator and a list of ``(ca, cb, cc)`` arrays ``(n_r,)``.
    """
    nr = a.shape[0]
    if rule == "metropolis":
        w = metropolis_weights(a)
        diag = w.diagonal()
        off = (w - sp.diags(diag)).tocsr()
        off.eliminate_zeros()
        zero, one = np.zeros(nr), np.ones(nr)
        return off, [(zero, diag, one)] * n_rounds
    deg = np.diff(a.indptr).astype(np.float64)
    deltas = floodmax(a, n_rounds)
    coef = [
        ((dn - d) / dn, (d - deg) / dn, 1.0 / dn) for d, dn in zip(deltas[:-1], deltas[1:])
    ]
    return a, coef


@dataclass(frozen=True)
class SparseWeights:
    """Consensus weights of one network in the sparse form, to apply to any number of beliefs.

    Attributes
    ----------
    adjacency : (n_r, n_r) canonical CSR float64
        The graph they belong to (several worlds: block diagonal).
    n_rounds : int
    rule : str
    psi : (n_r, n_r) CSR float64
    beta : (n_r,) float64
        ``1 / max_v psi[i, v]``.
    blocks : tuple of (robots, valid, p)
        Size classes of components whose ``log pi`` is a batched dense product: ``robots``
        ``(n_blocks, s)`` int (``-1`` padding), ``valid`` ``(n_blocks, s)`` bool, ``p``
        ``(n_blocks, s, s)`` float64 the padded blocks of ``psi``.
    batched : (n_r,) bool
        The robots covered by ``blocks``; the others take one CSR product.
    """

    adjacency: sp.csr_matrix
    n_rounds: int
    rule: str
    psi: sp.csr_matrix
    beta: np.ndarray
    blocks: tuple
    batched: np.ndarray

    def same_graph(self, adjacency: sp.csr_matrix, n_rounds: int, rule: str) -> bool:
        """Whether these are the weights of ``adjacency`` (canonical CSR), ``n_rounds``, ``rule``."""
        a = self.adjacency
        return (a.shape == adjacency.shape and self.n_rounds == n_rounds and self.rule == rule
                and np.array_equal(a.indptr, adjacency.indptr)
                and np.array_equal(a.indices, adjacency.indices))


def sparse_weights(adjacency, n_rounds: int, rule: str = "floodmax", previous=None) -> SparseWeights:
    """The sparse form's weights (module docstring, ``"sparse"``) of one network.

    Parameters
    ----------
    adjacency : (n_robots, n_robots) array or scipy.sparse matrix
        Symmetric 0/1 without self loops (a block-diagonal one for several worlds).
    n_rounds : int
    rule : str
    previous : SparseWeights, optional
        Returned as it is when it belongs to the same graph, ``n_rounds`` and ``rule``: the
        observed and the next sampled consensus of a step over one graph compute ``psi`` once.

    Returns
    -------
    SparseWeights
    """
    n_rounds = _check_rule_rounds(rule, n_rounds)
    a = sp.csr_matrix(validate_adjacency(adjacency))
    if isinstance(previous, SparseWeights) and previous.same_graph(a, n_rounds, rule):
        return previous
    return _sparse_weights(a, n_rounds, rule)


def apply_sparse_weights(weights: SparseWeights, log_pi0: np.ndarray):
    """``log pi[i] = sum_v psi[i, v] log pi_0[v]`` (eq. 18 in log form) with sparse-form weights.

    Parameters
    ----------
    weights : SparseWeights
    log_pi0 : (n_robots, ...) float64

    Returns
    -------
    log_pi : (n_robots, ...) float64
        A fresh array.
    beta : (n_robots,) float64
    """
    l0, shape = _flatten(log_pi0)
    if l0.shape[0] != weights.psi.shape[0]:
        raise ValueError(f"log_pi0: expected {weights.psi.shape[0]} rows, got {shape}")
    if not np.all(np.isfinite(l0)):
        raise ValueError("log_pi0: must be finite")
    return _apply_sparse(weights, l0).reshape(shape), weights.beta


def _sparse_consensus(l0: np.ndarray, a: sp.csr_matrix, n_rounds: int, rule: str):
    """Consensus over the connected components of ``a`` (module docstring, ``"sparse"``).

    Parameters
    ----------
    l0 : (n_r, F) float64
    a : (n_r, n_r) canonical CSR float64

    Returns
    -------
    lpi : (n_r, F) float64
    psi : (n_r, n_r) CSR float64
    """
    weights = _sparse_weights(a, n_rounds, rule)
    return _apply_sparse(weights, l0), weights.psi


def _sparse_weights(a: sp.csr_matrix, n_rounds: int, rule: str) -> SparseWeights:
    """:class:`SparseWeights` of a canonical CSR float64 adjacency."""
    nr = a.shape[0]
    op, coef = _round_coefficients(a, n_rounds, rule)
    n_comp, label = connected_components(a, directed=False)
    size = np.bincount(label, minlength=n_comp)
    # robots sorted by (size class, component): each component contiguous, similar sizes adjacent
    klass = np.ceil(np.log2(size)).astype(np.int64)
    order = np.lexsort((np.arange(nr), label, klass[label]))
    comp_sorted = label[order]
    first = np.r_[0, np.flatnonzero(np.diff(comp_sorted)) + 1]  # start of each component in order
    comp_of_block = comp_sorted[first]
    batched = np.zeros(nr, dtype=bool)  # rows of log pi given by a batched dense product
    blocks = []
    psi_rows, psi_cols, psi_vals = [], [], []
    for k in np.unique(klass):
        members = np.flatnonzero(klass[comp_of_block] == k)  # components of this size class
        starts = first[members]
        sizes = size[comp_of_block[members]]
        s = int(sizes.max())
        # padded slots: robot order[starts[c] + r] sits at row c * s + r, r < sizes[c]
        local = np.arange(s)
        valid = local[None, :] < sizes[:, None]  # (n_blocks, s)
        robots = np.full((len(members), s), -1)
        robots[valid] = order[(starts[:, None] + local[None, :])[valid]]
        if s > DENSE_BLOCK_MAX:
            r, c, v = _csr_weights(op, coef, robots[valid])
        else:
            r, c, v, p = _block_weights(op, coef, robots, valid)
            # log pi = psi @ log pi0 as batched products, unless the blocks are small or so
            # sparse that the CSR product over psi's nonzeros is faster
            if s > _SMALL_BLOCK and len(v) > _DENSE_PRODUCT_FILL * p.size:
                blocks.append((robots, valid, p))
                batched[robots[valid]] = True
        psi_rows.append(r)
        psi_cols.append(c)
        psi_vals.append(v)
    psi = sp.csr_matrix(
        (np.concatenate(psi_vals), (np.concatenate(psi_rows), np.concatenate(psi_cols))),
        shape=(nr, nr),
    )
    beta = 1.0 / psi.max(axis=1).toarray().ravel()
    return SparseWeights(a, n_rounds, rule, psi, beta, tuple(blocks), batched)


def _apply_sparse(weights: SparseWeights, l0: np.ndarray) -> np.ndarray:
    """``psi @ l0`` ``(n_r, F)``: batched dense products for ``weights.blocks``, CSR for the rest."""
    nf = l0.shape[1]
    lpi = np.empty(l0.shape)  # C order: the contiguous fast path writes through reshaped views
    for robots, valid, p in weights.blocks:
        nb, s = robots.shape
        lo = int(robots[0, 0])
        if valid.all() and np.array_equal(robots.ravel(), np.arange(lo, lo + nb * s)):
            # contiguous equal components (e.g. connected worlds flattened in order): views
            span = slice(lo, lo + nb * s)
            np.matmul(p, l0[span].reshape(nb, s, nf), out=lpi[span].reshape(nb, s, nf))
            continue
        step = max(1, int(_CHUNK_BYTES // max(1, s * nf * 8)))
        for c0 in range(0, nb, step):
            rb = robots[c0 : c0 + step]
            rv = valid[c0 : c0 + step]
            lb = np.zeros((len(rb), s, nf))
            lb[rv] = l0[rb[rv]]
            out = np.matmul(p[c0 : c0 + step], lb)
            lpi[rb[rv]] = out[rv]
    # the rows not written by a batched dense product: one CSR product
    rest = np.flatnonzero(~weights.batched)
    psi = weights.psi
    if len(rest) == len(l0):
        lpi[:] = psi @ l0
    elif len(rest):
        lpi[rest] = psi[rest] @ l0
    return lpi


def _block_weights(op, coef, robots, valid):
    """Dense per-component weights for equally padded components.

    ``robots`` ``(n_blocks, s)`` lists each component's robots (``-1`` padding). The weights are
    kept as ``P[c, r, t] = psi[robots[c, r], robots[c, t]]``; a neighbour of a robot is in its
    component, so ``A psi`` only needs the adjacency restricted to the padded slots: dense blocks
    ``(n_blocks, s, s)`` in a batched product when they are not too sparse, else one CSR matrix.
    Returns ``psi``'s nonzeros as ``(rows, cols, values)`` and ``P``.
    """
    nb, s = robots.shape
    flat = robots.ravel()
    real = flat >= 0
    slot = np.flatnonzero(real)
    idx = flat[real]
    sub = op[idx][:, idx].tocoo()  # block diagonal: one block per component

    def dense_a():  # the blocks of A as (n_blocks, s, s): also A e, the first round's product
        blk = np.zeros((nb * s, s))
        blk[slot[sub.row], slot[sub.col] % s] = sub.data
        return blk.reshape(nb, s, s)

    if sub.nnz * 16 >= nb * s * s:  # dense blocks: batched BLAS beats CSR from ~6 % fill on
        a_blk = dense_a()

        def times_a(x):
            return np.matmul(a_blk, x)
    else:
        a_pad = sp.csr_matrix((sub.data, (slot[sub.row], slot[sub.col])), shape=(nb * s, nb * s))

        def times_a(x):
            return (a_pad @ x.reshape(nb * s, s)).reshape(nb, s, s)

    # per-round coefficients on the padded slots (zero on padding: those rows stay zero)
    ca, cb, cc = (np.zeros((len(coef), nb * s, 1)) for _ in range(3))
    if coef:
        stacked = np.array(coef)  # (n_rounds, 3, n_r)
        ca[:, slot, 0], cb[:, slot, 0], cc[:, slot, 0] = (stacked[:, j][:, idx] for j in range(3))
    shape3 = (len(coef), nb, s, 1)
    ca, cb, cc = ca.reshape(shape3), cb.reshape(shape3), cc.reshape(shape3)
    e = np.zeros((nb * s, s))
    e[slot, slot % s] = 1.0  # psi0 = e_i in the component's local columns
    e = e.reshape(nb, s, s)
    p = e.copy()
    for k in range(len(coef)):
        # eq. (17): psi <- a psi0 + b psi + c sum_N psi_v; psi starts at e, so A psi is A at first
        ap = dense_a() if k == 0 else times_a(p)
        ap *= cc[k]
        p *= cb[k]
        p += ap
        p += ca[k] * e
    nz = p != 0
    rows = np.broadcast_to(robots[:, :, None], p.shape)[nz]
    cols = np.broadcast_to(robots[:, None, :], p.shape)[nz]
    return rows, cols, p[nz], p


def _csr_weights(op, coef, members):
    """Weights of one or more large components as a CSR matrix (fill: ``n_pi``-hop balls).

    Returns ``psi[members]``'s nonzeros as ``(rows, cols, values)`` in global robot indices.
    """
    m = len(members)
    eye = sp.identity(m, format="csr")
    # the pattern of b + c A once; every round only refills its values
    pattern = (op[members][:, members] + eye).tocsr()
    pattern.sort_indices()
    row = np.repeat(np.arange(m), np.diff(pattern.indptr))
    on_diag = pattern.indices == row
    p = eye
    for ca, cb, cc in coef:
        # eq. (17): psi <- a psi0 + (b + c A) psi, psi0 = I
        step = pattern.copy()
        step.data = np.where(on_diag, cb[members][row], cc[members][row] * pattern.data)
        p = step @ p
        if np.any(ca[members]):
            p = p + sp.csr_matrix((ca[members], np.arange(m), np.arange(m + 1)), shape=(m, m))
    p = p.tocoo()
    return members[p.row], members[p.col], p.data
