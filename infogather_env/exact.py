"""Exact centralized Bayes filter: the reference the particle filters are measured against.

The centralized system (Sec. II-C, Fig. 4) fuses every robot's observation with the joint
measurement probabilities (eq. 6, 7) and predicts with the transition model (eq. 5).

``ExactFilter`` enumerates all ``V**n_w`` joint states (small worlds, ``n_w <= 16``).
``FactoredFilter`` keeps one distribution per cell. With the independent uniform prior, the
cell-wise conditionally independent sensors (eq. 22) and the cell-wise transition model, the
exact joint posterior stays a product of its marginals, so the factored filter is exact too and
scales to any world (tests check the two agree); the environment's centralized reference uses it.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from .sensors import observation_log_likelihood

__all__ = [
    "ExactFilter",
    "FactoredFilter",
    "MAX_EXACT_CELLS",
    "joint_mutual_information",
    "binary_cell_mutual_information",
]

MAX_EXACT_CELLS = 16


def _transition_matrix(stay_probability: float, n_values: int) -> np.ndarray:
    t = np.full((n_values, n_values), (1.0 - stay_probability) / (n_values - 1))
    np.fill_diagonal(t, stay_probability)
    return t  # t[v, u] = P(X_{k+1} = u | X_k = v)


def _cell_log_likelihood(observations: np.ndarray, q: np.ndarray, n_values: int) -> np.ndarray:
    """``(n_w, V)``: ``sum_i log P(y[i, m] | X[m] = v)`` (eq. 6 with eq. 22)."""
    table = observation_log_likelihood(np.asarray(observations), np.asarray(q), n_values)
    return table.sum(axis=0).reshape(-1, n_values)


def _entropy_bits(p: np.ndarray, axis=None) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return -np.where(p > 0, p * np.log2(p), 0.0).sum(axis=axis)


class ExactFilter:
    """Exact joint posterior over all ``V**n_cells`` states.

    Parameters
    ----------
    n_cells : int
        At most ``MAX_EXACT_CELLS``.
    n_values : int
    stay_probability : float
    """

    def __init__(self, n_cells: int, n_values: int, stay_probability: float):
        if n_cells > MAX_EXACT_CELLS:
            raise ValueError(f"n_cells: the exact filter takes at most {MAX_EXACT_CELLS}, got {n_cells}")
        self.n_cells, self.n_values = int(n_cells), int(n_values)
        self.transition = _transition_matrix(stay_probability, n_values)
        self.log_p = np.full((n_values,) * n_cells, -n_cells * np.log(n_values))

    def update(self, observations: np.ndarray, q: np.ndarray) -> None:
        """Bayes correction (eq. 7) with every robot's observation.

        Parameters
        ----------
        observations : (n_robots, n_cells) int
        q : (n_robots, n_cells) float
            Cell measurement probabilities where the observations were taken.
        """
        ll = _cell_log_likelihood(observations, q, self.n_values)
        for m in range(self.n_cells):
            shape = [1] * self.n_cells
            shape[m] = self.n_values
            self.log_p = self.log_p + ll[m].reshape(shape)
        self.log_p -= logsumexp(self.log_p)

    def predict(self) -> None:
        """Prediction with the transition model (eq. 5), applied along every cell's axis."""
        p = np.exp(self.log_p)
        for m in range(self.n_cells):
            p = np.moveaxis(np.tensordot(p, self.transition, axes=([m], [0])), -1, m)
        with np.errstate(divide="ignore"):
            self.log_p = np.log(p)

    @property
    def joint(self) -> np.ndarray:
        """``(V,) * n_cells`` probability tensor."""
        return np.exp(self.log_p)

    def marginals(self) -> np.ndarray:
        """``(n_cells, V)`` cell marginals."""
        p = self.joint
        axes = tuple(range(self.n_cells))
        return np.stack([p.sum(axis=tuple(a for a in axes if a != m)) for m in axes])

    def joint_entropy_bits(self) -> float:
        """Entropy of the joint posterior, bits."""
        return float(_entropy_bits(self.joint))

    def marginal_entropy_bits(self) -> float:
        """Sum over cells of the marginal entropies, bits (what Fig. 10 plots)."""
        return float(_entropy_bits(self.marginals()))


class FactoredFilter:
    """Exact per-cell posterior (see module docstring): ``(n_cells, V)`` marginals."""

    def __init__(self, n_cells: int, n_values: int, stay_probability: float):
        self.n_cells, self.n_values = int(n_cells), int(n_values)
        self.transition = _transition_matrix(stay_probability, n_values)
        self.p = np.full((n_cells, n_values), 1.0 / n_values)

    def update(self, observations: np.ndarray, q: np.ndarray) -> None:
        """Bayes correction with every robot's observation (eq. 7, cell by cell)."""
        with np.errstate(divide="ignore"):  # a value whose probability underflowed to 0: -inf
            lp = np.log(self.p) + _cell_log_likelihood(observations, q, self.n_values)
        self.p = np.exp(lp - logsumexp(lp, axis=1, keepdims=True))

    def predict(self) -> None:
        """Prediction with the cell-wise transition model."""
        self.p = self.p @ self.transition

    def marginals(self) -> np.ndarray:
        """``(n_cells, V)`` cell marginals (a fresh array)."""
        return self.p.copy()

    def joint_entropy_bits(self) -> float:
        """Entropy of the (product) joint posterior, bits."""
        return float(_entropy_bits(self.p))

    marginal_entropy_bits = joint_entropy_bits


# --------------------------------------------------------------------- mutual information
def joint_mutual_information(q: np.ndarray, n_values: int = 2) -> float:
    """Exact ``I(X; Y[1], ..., Y[n_r])`` in nats by enumeration (eq. 2-3 with eq. 22).

    The cells are independent and uniform (the prior at ``k = 0``), every robot observes every
    cell through its cell measurement probability (eq. 22: observation elements conditionally
    independent given the cells), and all ``V**n_w`` states and ``V**(n_r n_w)`` joint
    observations are enumerated: ``I = sum_{x, y} P(x) P(y | x) log(P(y | x) / P(y))``.

    Parameters
    ----------
    q : (n_robots, n_cells) float64
        ``P(Y[i, m] = X[m] | X[m])``; each wrong value has ``(1 - q) / (V - 1)``.
        ``V**(n_cells (n_robots + 1))`` must stay below ``2**22``.
    n_values : int

    Returns
    -------
    float
        Nats.
    """
    q = np.asarray(q, dtype=np.float64)
    nr, nw = q.shape
    size = n_values ** (nw * (nr + 1))
    if size > 2**22:
        raise ValueError(f"q: {nr} robots x {nw} cells need {size} terms, more than 2**22")
    xs = np.indices((n_values,) * nw).reshape(nw, -1).T  # (V**n_w, n_w)
    ys = np.indices((n_values,) * (nr * nw)).reshape(nr * nw, -1).T.reshape(-1, nr, nw)
    hit = ys[None] == xs[:, None, None, :]  # (n_x, n_y, n_r, n_w)
    log_lik = np.where(hit, np.log(q), np.log1p(-q) - np.log(n_values - 1)).sum(axis=(2, 3))
    log_prior = -nw * np.log(n_values)
    log_py = logsumexp(log_lik + log_prior, axis=0)  # (n_y,)
    p_joint = np.exp(log_lik + log_prior)
    return float((p_joint * (log_lik - log_py[None])).sum())


def binary_cell_mutual_information(q: np.ndarray) -> float:
    """Exact ``I(X[m]; Y[1, m], ..., Y[n_r, m])`` in nats for one uniform binary cell.

    Robots with equal measurement probabilities are exchangeable: the joint observation enters
    only through how many robots of each distinct ``q`` saw a 1, so the sum runs over
    ``prod_g (n_g + 1)`` count vectors (binomial weights) instead of ``2**n_r`` observations.
    With independent uniform cells and eq. (22) the joint mutual information of several cells
    is the sum of these per-cell terms (tests check this against ``joint_mutual_information``).

    Parameters
    ----------
    q : (n_robots,) float64
        Each robot's cell measurement probability, in (0, 1).

    Returns
    -------
    float
        Nats.
    """
    from scipy.special import gammaln

    vals, counts = np.unique(np.asarray(q, dtype=np.float64), return_counts=True)
    grids = np.meshgrid(*[np.arange(c + 1) for c in counts], indexing="ij")
    k = np.stack([g.ravel() for g in grids], axis=1).astype(np.float64)  # (n_terms, n_groups)
    n = counts.astype(np.float64)
    log_comb = (gammaln(n + 1) - gammaln(k + 1) - gammaln(n - k + 1)).sum(axis=1)
    # log P(counts | X = 1) and | X = 0 (k robots of a group saw 1), without the binomials
    l1 = k @ np.log(vals) + (n - k) @ np.log1p(-vals)
    l0 = k @ np.log1p(-vals) + (n - k) @ np.log(vals)
    log_py = np.logaddexp(l1, l0) - np.log(2.0)
    terms = 0.5 * np.exp(log_comb + l1) * (l1 - log_py) + 0.5 * np.exp(log_comb + l0) * (l0 - log_py)
    return float(terms.sum())
