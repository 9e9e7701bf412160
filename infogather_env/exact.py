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

__all__ = ["ExactFilter", "FactoredFilter", "MAX_EXACT_CELLS"]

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
