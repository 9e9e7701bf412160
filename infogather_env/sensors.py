"""Per-cell downward sensor model of Sec. V-A, batched over robots.

Robot ``i`` at distance ``d`` from the centre of cell ``m`` observes the cell's true value with
probability (the cell measurement probability, eq. 22 factors)::

    q[i, m] = p_min + (p_max[i] - p_min) * g(d / r[i])    for d < r[i]
    q[i, m] = p_min                                         beyond

and each of the other ``V - 1`` values with probability ``(1 - q) / (V - 1)``. Remark 6 requires
``q`` in (0, 1).

A sensor outside its footprint carries no information. An observation is uninformative exactly
when every value is equally likely to be reported whatever the truth, ``q = (1 - q) / (V - 1)``,
i.e. ``q = 1 / V``; any other ``p_min`` (above or below) would let robots far from every cell
learn the map. So the model is: the accuracy falls from ``p_max[i]`` at the cell centre to
``p_min = 1 / V`` at the footprint's edge and stays ``1 / V`` beyond, with ``p_max[i]`` in
``(1 / V, 1)``. ``Scenario`` enforces it (``min_accuracy=None`` means ``1 / V``; any other value
is refused); for ``V = 2`` this is the paper's ``p_min = 0.5`` of Table I. The functions here take
``p_min`` as a plain float and do not check it.

The fall-off ``g`` decreases quadratically from 1 at the centre to 0 at the footprint's edge
("decreased quadratically ... to 0.5 at the edge of the robot's field of view", Sec. V-A). Two
quadratics are offered:

``"quadratic"`` (default)
    ``g(s) = 1 - s**2``: smooth at the centre (the gradient vanishes when the robot hovers over
    a cell's centre), full slope at the edge, so a robot feels a cell as soon as it enters the
    footprint. ``dq/dd`` jumps from ``-2 (p_max - p_min) / r`` to 0 across the edge.
``"smooth_edge"``
    ``g(s) = (1 - s)**2``: continuous derivative across the edge (Theorem 2's continuity
    assumption everywhere but the centre, where the gradient's direction is undefined).

Both derivatives below are exact; tests compare them with finite differences.
"""

from __future__ import annotations

import numpy as np

from . import _belief_kernels as _k
from . import _sensor_kernels as _sk

__all__ = [
    "PROFILES",
    "accuracy",
    "accuracy_and_gradient",
    "log_likelihood_tables",
    "observation_log_likelihood",
    "draw_reading_numbers",
    "read",
    "sample_observations",
    "SensorArray",
]

PROFILES = ("quadratic", "smooth_edge")


def _check_profile(profile: str) -> bool:
    """``True`` for ``"smooth_edge"``, ``False`` for ``"quadratic"``; anything else is refused."""
    if profile not in PROFILES:
        raise ValueError(f"sensor_profile: must be one of {PROFILES}, got {profile!r}")
    return profile == "smooth_edge"


def accuracy_and_gradient(
    positions: np.ndarray,
    centers: np.ndarray,
    radii: np.ndarray,
    max_accuracy: np.ndarray,
    min_accuracy: float,
    profile: str = "quadratic",
    gradient: bool = True,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Cell measurement probabilities and their gradient with respect to robot positions.

    One compiled pass over the robots (:mod:`infogather_env._sensor_kernels`, parallel over
    robots for large calls); the plain numpy form is the tests' oracle (``tests/oracle_sensors.py``).

    Parameters
    ----------
    positions : (n_robots, 2) float64
        Robot configurations ``c[i]``.
    centers : (n_cells, 2) float64
        Cell centres.
    radii : (n_robots,) float64
        Sensor footprint radii ``r[i]``.
    max_accuracy : (n_robots,) float64
        ``p_max[i]``.
    min_accuracy : float
        ``p_min``, at and beyond the footprint's edge; ``1 / V`` for an uninformative far sensor
        (module docstring).
    profile : str
        ``"quadratic"`` or ``"smooth_edge"`` (module docstring).
    gradient : bool
        Also compute ``dq`` (else it is returned as ``None``).

    Returns
    -------
    q : (n_robots, n_cells) float64
        Probability of observing the cell's true value.
    dq : (n_robots, n_cells, 2) float64, or None without ``gradient``
        ``dq[i, m] = d q[i, m] / d c[i]``; zero outside the footprint.
    """
    smooth_edge = _check_profile(profile)
    positions = np.ascontiguousarray(positions, dtype=np.float64)
    centers = np.ascontiguousarray(centers, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 2 or centers.ndim != 2 or centers.shape[1] != 2:
        raise ValueError(f"positions, centers: (n, 2) arrays expected, got {positions.shape} and "
                         f"{centers.shape}")
    radii = np.ascontiguousarray(radii, dtype=np.float64)
    max_accuracy = np.ascontiguousarray(max_accuracy, dtype=np.float64)
    if radii.shape != (len(positions),) or max_accuracy.shape != radii.shape:
        raise ValueError(f"radii, max_accuracy: one per position ({len(positions)}) expected, "
                         f"got {radii.shape} and {max_accuracy.shape}")
    q = np.empty((len(positions), len(centers)))
    dq = np.empty((*q.shape, 2)) if gradient else _k.skipped()
    # Sec. V-A: q = p_min + (p_max - p_min) g(d / r) inside the footprint, p_min beyond
    parallel = q.size >= _sk.PARALLEL_MIN_CELLS
    kernel = _sk.accuracy_kernel if parallel else _sk.accuracy_kernel_serial
    kernel(positions, centers, radii, max_accuracy, float(min_accuracy), smooth_edge, bool(gradient), q, dq)
    return q, (dq if gradient else None)


def accuracy(positions, centers, radii, max_accuracy, min_accuracy, profile="quadratic") -> np.ndarray:
    """Cell measurement probabilities ``q``: ``(n_robots, n_cells)`` (see accuracy_and_gradient)."""
    return accuracy_and_gradient(positions, centers, radii, max_accuracy, min_accuracy, profile, False)[0]


def log_likelihood_tables(q: np.ndarray, n_values: int) -> tuple[np.ndarray, np.ndarray]:
    """Log-likelihoods of a matching and of a non-matching observed value.

    Parameters
    ----------
    q : (..., n_cells) float64
    n_values : int
        ``V``.

    Returns
    -------
    log_hit : (..., n_cells)
        ``log P(Y = v | X = v) = log q``.
    log_miss : (..., n_cells)
        ``log P(Y = u | X = v), u != v, = log((1 - q) / (V - 1))``.
    """
    return np.log(q), np.log1p(-q) - np.log(n_values - 1)


def observation_log_likelihood(observations: np.ndarray, q: np.ndarray, n_values: int) -> np.ndarray:
    """Compressed log-likelihood of observations for every cell value (Sec. V-A, Remark 9).

    Row ``m * V + v`` holds ``log P(Y[m] = y[m] | X[m] = v)``.

    Parameters
    ----------
    observations : (n_robots, n_cells) or (n_robots, n_samples, n_cells) int
        Observed (or sampled) values.
    q : (n_robots, n_cells) float64

    Returns
    -------
    (n_robots, n_cells * V) or (n_robots, n_cells * V, n_samples) float64
        The observed belief vector or the sampled belief matrix ``log pi_0`` (Algorithm 3).
    """
    y = np.ascontiguousarray(observations, dtype=np.int8)
    n, nw = y.shape[0], y.shape[-1]
    y3 = y.reshape(n, -1, nw)
    log_hit, log_miss = log_likelihood_tables(np.asarray(q, dtype=np.float64), n_values)
    out = np.empty((n, nw * n_values, y3.shape[1]))
    _k.log_belief_kernel(y3, log_hit, log_miss, n_values, out)
    return out[:, :, 0] if y.ndim == 2 else out


def draw_reading_numbers(shape: tuple, n_values: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """The random numbers of ``shape`` readings, in the order every reading draws them.

    Returns
    -------
    uniforms : shape float64
        A value is kept when its uniform is below ``q``.
    shifts : shape int64 in 1..V-1, or ``(0, 0, 0)`` (not drawn) for ``V = 2``
        A value not kept becomes ``value + shift (mod V)``.
    """
    uniforms = rng.random(shape)
    if n_values == 2:
        return uniforms, _k.skipped(np.int64)
    return uniforms, rng.integers(1, n_values, size=shape)


def read(
    values: np.ndarray,
    q: np.ndarray,
    n_values: int,
    uniforms: np.ndarray,
    shifts: np.ndarray,
    log_belief: bool = True,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Readings of given cell values through the sensors, from drawn random numbers (Sec. V-A).

    Each row of ``values`` is read as a sample set holding that one state: the sampling kernel
    of ``belief.observation_samples`` with every index draw certain, so real and sampled
    observations go through the same compiled code.

    Parameters
    ----------
    values : (n_robots, n_cells) or (n_robots, k, n_cells) int8
        The values observed: the ground truth per robot, or state samples.
    q : (n_robots, n_cells) float64
    uniforms, shifts
        From :func:`draw_reading_numbers` for ``values.shape``.
    log_belief : bool
        Also return the readings' compressed log belief (:func:`observation_log_likelihood`);
        only for 2-d ``values``.

    Returns
    -------
    y : values' shape, int8
        Each value kept when its uniform is below ``q``, else shifted by its shift (mod V).
    log_belief : (n_robots, n_cells * V) float64, or None
    """
    x = np.ascontiguousarray(values, dtype=np.int8)
    n, nw = x.shape[0], x.shape[-1]
    k = x.size // max(n * nw, 1)
    if log_belief and x.ndim != 2:
        raise ValueError(f"values: log_belief needs (n_robots, n_cells) values, got {x.shape}")
    rows = n * k  # one single-state set per reading
    q_rows = np.asarray(q, dtype=np.float64)
    if k != 1:
        q_rows = np.repeat(q_rows, k, axis=0)
    log_hit, log_miss = log_likelihood_tables(q_rows, n_values) if log_belief else (q_rows, q_rows)
    y = np.empty((rows, 1, nw), dtype=np.int8)
    lb = np.empty((rows, nw * n_values, 1)) if log_belief else _k.skipped()
    sh = _k.skipped(np.int64) if n_values == 2 else shifts.reshape(rows, 1, nw)
    index = np.empty((rows, 1), dtype=np.int64)
    everyone = np.arange(rows)
    _k.sample_kernel(
        x.reshape(rows, 1, nw), np.zeros((rows, 1)), everyone, np.zeros(rows, dtype=np.int64),
        np.zeros((1, 1)), uniforms.reshape(rows, 1, nw), sh, q_rows, log_hit, log_miss, n_values,
        index, y, lb,
    )
    return y.reshape(x.shape), (lb[:, :, 0] if log_belief else None)


def sample_observations(
    states: np.ndarray, q: np.ndarray, n_values: int, rng: np.random.Generator
) -> np.ndarray:
    """Draw observations of the given cell values through the sensor model.

    Parameters
    ----------
    states : (n_robots, ..., n_cells) int
        The values observed (the ground truth broadcast per robot, or state samples).
    q : (n_robots, n_cells) float64
    rng : numpy.random.Generator

    Returns
    -------
    (n_robots, ..., n_cells) int8
        Each value kept with probability ``q``, else one of the other ``V - 1`` uniformly.
    """
    uniforms, shifts = draw_reading_numbers(states.shape, n_values, rng)
    return read(states, q, n_values, uniforms, shifts, log_belief=False)[0]


class SensorArray:
    """The robots' sensors over one partition (or one per robot), as stacked arrays.

    Parameters
    ----------
    centers : (n_cells, 2) or (n_robots, n_cells, 2) float64
        The cell centres of every robot, or of each robot (its world's partition,
        ``Scenario.random_partition``): rows with equal centres are evaluated together.
    radii : (n_robots,) float64
    max_accuracy : (n_robots,) float64
    min_accuracy : float
        ``p_min = 1 / V`` (module docstring).
    profile : str
    """

    def __init__(self, centers, radii, max_accuracy, min_accuracy, profile="quadratic"):
        self.centers = np.asarray(centers, dtype=np.float64)
        self.radii = np.asarray(radii, dtype=np.float64)
        self.max_accuracy = np.asarray(max_accuracy, dtype=np.float64)
        self.min_accuracy = float(min_accuracy)
        self.profile = profile

    def subset(self, robots: np.ndarray) -> SensorArray:
        """The sensors of ``robots`` (indices), in that order."""
        return SensorArray(
            self._centers(robots), self.radii[robots], self.max_accuracy[robots],
            self.min_accuracy, self.profile,
        )

    def _centers(self, robots) -> np.ndarray:
        """The cell centres of ``robots`` (an index array or a slice)."""
        return self.centers[robots] if self.centers.ndim == 3 else self.centers

    def accuracy_and_gradient(
        self, positions: np.ndarray, robots: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``q (n, n_cells)`` and ``dq (n, n_cells, 2)`` for ``robots`` (default: all) at ``positions``."""
        return self._accuracy(positions, robots, True)

    def accuracy(self, positions: np.ndarray, robots: np.ndarray | None = None) -> np.ndarray:
        """``q (n, n_cells)`` for ``robots`` (default: all) at ``positions (n, 2)``."""
        return self._accuracy(positions, robots, False)[0]

    def _accuracy(self, positions, robots, gradient):
        sel = slice(None) if robots is None else robots
        radii, p_max = self.radii[sel], self.max_accuracy[sel]
        if self.centers.ndim == 2:
            return accuracy_and_gradient(
                positions, self.centers, radii, p_max, self.min_accuracy, self.profile, gradient,
            )
        # per-row centres: one call per run of consecutive rows with the same cells (a world)
        centers = self.centers[sel]
        positions = np.asarray(positions, dtype=np.float64)
        q = np.empty(centers.shape[:2])
        dq = np.empty(centers.shape) if gradient else None
        for a, b in _equal_runs(centers):
            q[a:b], g = accuracy_and_gradient(
                positions[a:b], centers[a], radii[a:b], p_max[a:b], self.min_accuracy,
                self.profile, gradient,
            )
            if gradient:
                dq[a:b] = g
        return q, dq

    def in_reach(self, positions: np.ndarray, robots: np.ndarray | None = None) -> np.ndarray:
        """``(n, n_cells) bool``: cell centre strictly inside the footprint."""
        sel = slice(None) if robots is None else robots
        centers = self._centers(sel)
        cells = centers if centers.ndim == 3 else centers[None]
        d = np.linalg.norm(positions[:, None, :] - cells, axis=-1)
        return d < self.radii[sel][:, None]


def _equal_runs(centers: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` of each run of consecutive rows of ``centers (n, n_cells, 2)`` that are equal."""
    if len(centers) == 0:
        return []
    same = np.all(centers[1:] == centers[:-1], axis=(1, 2))
    starts = np.flatnonzero(np.concatenate([[True], ~same]))
    stops = np.append(starts[1:], len(centers))
    return list(zip(starts.tolist(), stops.tolist()))
