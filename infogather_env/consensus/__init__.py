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

Two implementations give the same results to float rounding (the modules :mod:`.dense` and
:mod:`.sparse`; the graphs and their checks are in :mod:`.graphs`):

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

import numpy as np
import scipy.sparse as sp

from .dense import (
    RULES,
    WorldWeights,
    _check_rule_rounds,
    _flatten,
    apply_world_weights,
    apply_world_weights_unchecked,
    consensus_weights,
    floodmax,
    metropolis_weights,
    world_consensus,
    world_weights,
)
from .graphs import block_adjacency, block_disk_graph, disk_graph, disk_graphs, validate_adjacency
from .sparse import (
    DENSE_BLOCK_MAX,
    SparseWeights,
    _sparse_consensus,
    apply_sparse_weights,
    sparse_weights,
)

__all__ = [
    "RULES",
    "METHODS",
    "AUTO_SPARSE_MIN",
    "DENSE_BLOCK_MAX",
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
    "apply_world_weights_unchecked",
    "SparseWeights",
    "sparse_weights",
    "apply_sparse_weights",
]

METHODS = ("auto", "dense", "sparse")
#: ``method="auto"`` uses the sparse form from this many robots on (or for a sparse adjacency)
AUTO_SPARSE_MIN = 256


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


def consensus_with_weights(
    log_pi0: np.ndarray, adjacency, n_rounds: int, rule: str = "floodmax", method: str = "auto"
):
    """As :func:`belief_consensus`, returning ``psi`` ``(n_robots, n_robots)`` instead of beta.

    ``psi`` is a dense array from the dense form and a CSR matrix from the sparse form.
    """
    n_rounds = _check_rule_rounds(rule, n_rounds)
    if method not in METHODS:
        raise ValueError(f"method: must be one of {METHODS}, got {method!r}")
    l0, shape = _flatten(log_pi0)
    nr = l0.shape[0]
    a = validate_adjacency(adjacency, nr)
    if not np.all(np.isfinite(l0)):
        raise ValueError("log_pi0: must be finite")
    if method == "auto":
        method = "sparse" if sp.issparse(a) or nr >= AUTO_SPARSE_MIN else "dense"
    if method == "sparse":
        lpi, psi = _sparse_consensus(l0, sp.csr_matrix(a), n_rounds, rule)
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
