"""Communication graphs: ideal disk graphs and their checks (Sec. IV).

Robots closer than the communication radius (inclusive) are linked; failed or absent robots have
no links. There is one computation of the links, compiled and parallel over the robots of all
worlds (:func:`disk_graphs`, the engine's); :func:`disk_graph` (one network, dense or CSR) and
:func:`block_disk_graph` (several worlds as one block-diagonal CSR adjacency) are its other
shapes, and :func:`block_adjacency` turns a world-batched graph into the block-diagonal CSR
adjacency of the robots taking part. The plain numpy form is the tests' oracle
(``tests/oracle_consensus.py``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = [
    "disk_graph",
    "block_disk_graph",
    "disk_graphs",
    "block_adjacency",
    "validate_adjacency",
]


def disk_graph(
    positions: np.ndarray, radius: float, active: np.ndarray | None = None, sparse: bool = False
):
    """Ideal disk communication graph of one network.

    The one-world case of :func:`disk_graphs` (the same links bit for bit).

    Parameters
    ----------
    positions : (n_robots, 2) float64
    radius : float
        Robots closer than ``radius`` (inclusive) are linked.
    active : (n_robots,) bool, optional
        Inactive (failed) robots have no links.
    sparse : bool
        Return a ``scipy.sparse`` CSR matrix (built from the dense graph, so its memory is
        ``n_robots^2`` bytes while it is formed, as in the engine).

    Returns
    -------
    (n_robots, n_robots) int8 array, or canonical CSR int8 matrix if ``sparse``
        Symmetric 0/1 adjacency without self loops.
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"positions: expected shape (n_robots, 2), got {positions.shape}")
    n = len(positions)
    keep = np.ones(n, bool) if active is None else np.asarray(active, dtype=bool)
    if keep.shape != (n,):
        raise ValueError(f"active: expected shape ({n},), got {keep.shape}")
    adjacency, degree = disk_graphs(positions[None], keep[None], radius)
    if sparse:
        return block_adjacency(adjacency, degree, np.arange(n))
    return adjacency[0]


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
    (n_worlds * n_robots, n_worlds * n_robots) canonical CSR int8
        Block ``w`` equals ``disk_graph(positions[w], radius, active[w])``.
    """
    positions = np.asarray(positions, dtype=np.float64)
    member = np.ones(positions.shape[:2], bool) if active is None else np.asarray(active, dtype=bool)
    adjacency, degree = disk_graphs(positions, member, radius)
    return block_adjacency(adjacency, degree, np.arange(adjacency.shape[0] * adjacency.shape[1]))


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


def _kernels():
    """The compiled kernels (:mod:`infogather_env._consensus_kernels`), imported on first use."""
    import infogather_env._consensus_kernels as kernels  # the module itself, not the package

    return kernels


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
