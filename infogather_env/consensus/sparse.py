"""The sparse consensus form: weights per connected component (module ``consensus``, ``"sparse"``).

The adjacency is a ``scipy.sparse`` CSR matrix; ``psi[i, v]`` is zero unless ``i`` and ``v`` are
in one connected component, so each component's weights are one dense block (batched with the
components of similar size), or a CSR matrix for components above :data:`DENSE_BLOCK_MAX`
robots. :class:`SparseWeights` holds them for any number of beliefs over the same graph.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .dense import _check_rule_rounds, _flatten, floodmax, metropolis_weights
from .graphs import validate_adjacency

__all__ = ["DENSE_BLOCK_MAX", "SparseWeights", "sparse_weights", "apply_sparse_weights"]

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
