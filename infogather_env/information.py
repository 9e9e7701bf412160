"""Approximate mutual information ``U[i]`` (eq. 11) and its gradient (eq. 12), batched over robots.

For robot ``i`` with weighted samples ``(x[i, j], w[i, j])``, its observation samples ``y[i, l]``
and its consensus approximation ``p̌[i]`` of the sampled joint measurement probabilities
(eq. 20), the utility as a function of its own configuration ``c`` is::

    U[i](c) = sum_{j, l} P̌_i(y[i,l] | x[i,j]; c) / P̌_i(y[i,l] | x[i,j]; c_k) * B[j, l]      (eq. 11)
    B[j, l] = w[j] p̌[j, l] log(p̌[j, l] / m[l]),    m[l] = sum_j' w[j'] p̌[j', l]

where ``P̌_i(. | x; c) = P(Y[i] = y[i,l] | x; c) / sum_l' P(Y[i] = y[i,l'] | x; c)`` are the
robot's own *sampled* measurement probabilities (Sec. III-B), normalized over ``l``. ``B`` is
held fixed at the step's values; at ``c = c_k`` the ratio is 1 and ``U[i]`` is the mutual
information between ``X`` (weights ``w``) and the sample index ``l`` (likelihoods ``p̌``). The
gradient (eq. 12) is the exact derivative of this function; with ``E = ratio * B`` and
``F = E - P̌(c) sum_l E`` (rows of ``F`` sum to zero) it collapses to::

    dU/dc = sum_m dq_m/dc / (q_m (1 - q_m)) * sum_{j,l} F[j, l] [x[j, m] == y[l, m]]

``B`` is stored as ``B'`` with a row factor ``r = w / s`` (``B = r[:, :, None] * B'``, ``s`` the
row normalizer of ``p̌``). Both functions are one compiled pass per robot over all robots (of one
world or of many worlds stacked on the robot axis; :mod:`infogather_env.utility_kernels`):
``prepare`` builds ``B'`` from code tables of cell groups (``exp(beta log pi)`` as a product of
per-group tables, no ``exp`` over ``(n_x, n_y)``), then ``U`` and its gradient at ``c_k`` on the
robot's footprint -- the cells whose measurement probability differs from ``1 / V`` (the others
give factors constant in ``l`` that cancel in the normalization) -- where state and observation
samples are grouped by their values on the footprint and ``P̌`` is a small table over those
pattern pairs; ``evaluate`` does the second part at new configurations. A robot whose rows of
``beta log pi`` may span more than the dtype's safe exponent range (``_SPAN_LIMIT``) has them
formed with their true maxima subtracted instead; its own likelihood is always formed that way.
:func:`factored_chain` is the first part alone (the benchmark's compiled floor).

Compute dtype (``dtype=``, the Scenario field ``dtype``): the ``B'`` buffer (``n_robots n_x n_y``
elements per world: 8 bytes each in float64, 4 in float32) is float64 or float32; the arithmetic
and every returned value are float64. Rows of ``B'`` are kept ``exp(-80)`` above float32's
underflow.

A field whose buffer a later ``prepare(out=..., workspace=...)`` call with the same
:class:`UtilityWorkspace` reused is stale: ``evaluate`` raises ``StaleFieldError`` (a
``ValueError``) instead of silently reading the new step's numbers.

Utilities are returned in nats (the paper's natural log); ``LOG2E`` converts to bits.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from dataclasses import field as dc_field

import numpy as np

from . import utility_kernels
from .belief import one_hot
from .sensors import SensorArray

__all__ = [
    "LOG2E",
    "StaleFieldError",
    "UtilityField",
    "UtilityWorkspace",
    "sampled_log_probabilities",
    "prepare",
    "evaluate",
    "factored_chain",
]

LOG2E = 1.0 / np.log(2.0)
# exp(-limit) stays a normal number of the dtype, with margin: float64 ~1e-261, float32 ~1.8e-35
_SPAN_LIMIT = {np.dtype(np.float64): 600.0, np.dtype(np.float32): 80.0}
_MAX_TABLE_ROWS = 64  # V**k up to which k cells share one table of the chain


def sampled_log_probabilities(
    states: np.ndarray, log_belief: np.ndarray, beta: np.ndarray, n_values: int
) -> np.ndarray:
    """``log p̌[i]`` (eq. 20): the consensus belief raised to ``beta``, normalized over ``l``.

    ``prepare`` computes the same quantity fused with the rest of eq. (11).

    Parameters
    ----------
    states : (n, n_x, n_w) int8
    log_belief : (n, n_w V, n_y)
        Compressed log belief matrices ``log pi̯`` after consensus (Sec. V-A).
    beta : (n,)
    n_values : int

    Returns
    -------
    (n, n_x, n_y) float64
    """
    x = _log_pi(states, beta[:, None, None] * log_belief, n_values)  # beta log pi[i]_{jl}
    x -= x.max(axis=2, keepdims=True)
    return x - np.log(np.exp(x).sum(axis=2, keepdims=True))


def _log_pi(states: np.ndarray, log_belief: np.ndarray, n_values: int) -> np.ndarray:
    """``H @ log_belief`` (n, n_x, n_y) through a reduced one-hot encoding.

    ``sum_m L[(m, x_m)] = sum_m L[(m, 0)] + sum_m sum_{v >= 1} [x_m = v] (L[(m, v)] - L[(m, 0)])``:
    the inner dimension is ``n_w (V - 1) + 1`` instead of ``n_w V``.
    """
    n, nx, nw = states.shape
    ny = log_belief.shape[2]
    lb = log_belief.reshape(n, nw, n_values, ny)
    d = np.empty((n, nw * (n_values - 1) + 1, ny))
    d[:, :-1] = (lb[:, :, 1:] - lb[:, :, :1]).reshape(n, -1, ny)
    d[:, -1] = lb[:, :, 0].sum(axis=1)
    h = np.empty((n, nx, nw * (n_values - 1) + 1))
    if n_values == 2:
        h[:, :, :-1] = states
    else:
        h[:, :, :-1] = one_hot(states, n_values).reshape(n, nx, nw, n_values)[..., 1:].reshape(n, nx, -1)
    h[:, :, -1] = 1.0
    if n == 1:  # a plain 2-D product is faster than numpy's batched one
        return (h[0] @ d[0])[None]
    return h @ d


class StaleFieldError(ValueError):
    """A ``UtilityField`` whose buffer was overwritten by a later ``prepare`` call."""


class UtilityWorkspace:
    """What successive :func:`prepare` calls share: the generations of the ``out`` buffers.

    Each ``prepare(out=buf, workspace=ws)`` advances ``buf``'s generation in ``ws``; a field built
    on ``buf`` earlier keeps the older generation and is stale from then on. A field holds its
    workspace (``UtilityField.workspace``), so a caller can pass the previous field's on. A
    copied or unpickled workspace starts empty (a copied field has its own arrays).
    """

    def __init__(self):
        # id(buffer) -> (weak reference, [generation]); an entry goes with its buffer
        self._tokens: dict[int, tuple[weakref.ref, list]] = {}

    def next_generation(self, buf: np.ndarray) -> tuple[list, int]:
        """Advance ``buf``'s generation: ``(token, generation)`` for a field built on it."""
        key = id(buf)
        entry = self._tokens.get(key)
        if entry is not None and entry[0]() is buf:
            entry[1][0] += 1
            return entry[1], entry[1][0]
        token = [0]
        tokens = self._tokens
        self._tokens[key] = (weakref.ref(buf, lambda _r: tokens.pop(key, None)), token)
        return token, 0

    def __reduce__(self):
        return (UtilityWorkspace, ())  # copies and unpickled workspaces start empty


@dataclass(frozen=True)
class UtilityField:
    """Everything robot ``i`` holds fixed for ``U[i](c)`` during one step, stacked over robots.

    ``B`` (eq. 11) is held as ``b_unscaled`` and ``row_scale`` (``B = row_scale[:, :, None] *
    b_unscaled``), usually a view of a buffer that the next ``prepare`` call reuses: a field
    kept past that call is *stale* and ``evaluate`` (and ``b``) raise ``StaleFieldError``.

    Attributes
    ----------
    states : (n_robots, n_x, n_w) int8
    obs_samples : (n_robots, n_y, n_w) int8
        Each robot's own observation samples ``y[i, l]``.
    b_unscaled : (n_robots, n_x, n_y) float64 or float32
        ``B' = p̌ s log(p̌ / m)`` (``s`` the row normalizer of ``p̌``).
    row_scale : (n_robots, n_x) float64
        ``r = w / s``.
    positions : (n_robots, 2)
        ``c_k``, where the samples were drawn.
    sensors : SensorArray
        The robots' sensors (rows match the robots here).
    n_values : int
    workspace : UtilityWorkspace
        The workspace of the ``prepare`` call that built the field.
    accuracy_k : (n_robots, n_w) float64 or None
        ``q`` at ``c_k`` (Sec. V-A), kept for :func:`evaluate`'s ratio; ``None``: recomputed.
    """

    states: np.ndarray
    obs_samples: np.ndarray
    b_unscaled: np.ndarray
    row_scale: np.ndarray
    positions: np.ndarray
    sensors: SensorArray
    n_values: int
    workspace: UtilityWorkspace | None = dc_field(default=None, repr=False, compare=False)
    accuracy_k: np.ndarray | None = dc_field(default=None, repr=False, compare=False)
    _token: list = dc_field(default_factory=lambda: [0], repr=False, compare=False)
    _generation: int = dc_field(default=0, repr=False, compare=False)

    def check_fresh(self) -> None:
        """Raise ``StaleFieldError`` if a later ``prepare`` overwrote this field's buffer."""
        if self._token[0] != self._generation:
            raise StaleFieldError(
                "UtilityField is stale: a later prepare() reused its buffer (out=...); use the "
                "newest field, or copy what you need before the next step"
            )

    @property
    def b(self) -> np.ndarray:
        """``B = w p̌ log(p̌ / m)`` of eq. (11): a fresh ``(n_robots, n_x, n_y)`` float64 array."""
        self.check_fresh()
        return self.row_scale[:, :, None] * self.b_unscaled


# --------------------------------------------------------------------------- helpers
def _compute_dtype(dtype) -> np.dtype:
    dt = np.dtype(np.float64 if dtype is None else dtype)
    if dt not in _SPAN_LIMIT:
        raise ValueError(f"dtype: must be float64 or float32, got {dtype!r}")
    return dt


def _given_accuracy(accuracy, shape: tuple, gradient: bool):
    """A caller's ``q (n, n_w)`` (and ``dq (n, n_w, 2)`` with ``gradient``), checked, contiguous."""
    q, dq = accuracy if gradient else (accuracy, None)
    q = np.ascontiguousarray(q, dtype=np.float64)
    if q.shape != shape:
        raise ValueError(f"accuracy: q of shape {shape} expected, got {q.shape}")
    if gradient:
        dq = np.ascontiguousarray(dq, dtype=np.float64)
        if dq.shape != (*shape, 2):
            raise ValueError(f"accuracy: dq of shape {(*shape, 2)} expected, got {dq.shape}")
    return q, dq


def _chain_groups(n_cells: int, n_values: int, n_x: int) -> np.ndarray:
    """Boundaries ``(G + 1,)`` of the consecutive cell groups of the chain's code tables.

    A group of ``k`` cells costs a table of ``V**k`` rows to build and one product per element
    of ``(n_x, n_y)``: ``k`` minimizes ``(n_x + V**k) / k`` per cell, with ``V**k`` at most
    ``max(V, _MAX_TABLE_ROWS)`` (tables stay in cache); the groups are as even as possible.
    """
    k_max = 1
    while k_max < n_cells and n_values ** (k_max + 1) <= max(n_values, _MAX_TABLE_ROWS):
        k_max += 1
    k = min(range(1, k_max + 1), key=lambda c: ((n_x + n_values**c) / c, -c))
    n_groups = -(-n_cells // k)
    size = -(-n_cells // n_groups)
    sizes = [min(size, n_cells - start) for start in range(0, n_cells, size)]
    return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)


def _chain_inputs(states, log_weights, log_belief, beta, n_values):
    """Contiguous kernel inputs of the chain and its group boundaries."""
    states = np.ascontiguousarray(states, dtype=np.int8)
    nw = states.shape[2]
    if log_belief.shape[1] != nw * n_values:
        raise ValueError(f"log_belief: expected {nw * n_values} rows (n_w V), got {log_belief.shape[1]}")
    return (
        states,
        np.ascontiguousarray(log_weights, dtype=np.float64),
        np.ascontiguousarray(log_belief, dtype=np.float64),
        np.ascontiguousarray(beta, dtype=np.float64).reshape(-1),
        _chain_groups(nw, n_values, states.shape[1]),
    )


# --------------------------------------------------------------------------- public
def factored_chain(
    states: np.ndarray,
    log_weights: np.ndarray,
    log_belief: np.ndarray,
    beta: np.ndarray,
    n_values: int,
    out: np.ndarray,
    row_scale: np.ndarray,
    dtype=None,
) -> None:
    """Eq. (20) and eq. (11)'s ``B = r B'`` at ``c_k`` in the factored form, into preallocated buffers.

    The first part of :func:`prepare` alone (group code tables, the ``B'`` rows written out): the
    benchmark's compiled floor.

    Parameters
    ----------
    states : (n_robots, n_x, n_w) int8
    log_weights : (n_robots, n_x)
    log_belief : (n_robots, n_w V, n_y)
    beta : (n_robots,)
    n_values : int
    out : (n_robots, n_x, n_y) float64 or float32, C-contiguous
        Written: ``B'``.
    row_scale : (n_robots, n_x) float64, C-contiguous
        Written: ``r = w / s``.
    dtype : {"float64", "float32"}, optional
        Must match ``out`` (default: ``out``'s).
    """
    dt = _compute_dtype(out.dtype if dtype is None else dtype)
    n, nx, _ = states.shape
    ny = log_belief.shape[2]
    if out.dtype != dt or out.shape != (n, nx, ny) or not out.flags.c_contiguous:
        raise ValueError(f"out: expected a C-contiguous {(n, nx, ny)} {dt} array, "
                         f"got {out.shape} {out.dtype}")
    if row_scale.dtype != np.float64 or row_scale.shape != (n, nx) or not row_scale.flags.c_contiguous:
        raise ValueError(f"row_scale: expected a C-contiguous {(n, nx)} float64 array")
    st, lw, lb, bt, bounds = _chain_inputs(states, log_weights, log_belief, beta, n_values)
    utility_kernels.chain_kernel(st, lw, lb, bt, bounds, n_values, _SPAN_LIMIT[dt], out, row_scale)


def prepare(
    states: np.ndarray,
    log_weights: np.ndarray,
    obs_samples: np.ndarray,
    log_belief: np.ndarray,
    beta: np.ndarray,
    positions: np.ndarray,
    sensors: SensorArray,
    n_values: int,
    out: np.ndarray | None = None,
    dtype=None,
    workspace: UtilityWorkspace | None = None,
    accuracy: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[UtilityField, np.ndarray, np.ndarray]:
    """Build the step's utility field and evaluate ``U`` and ``dU/dc`` at ``c_k``.

    The robot axis may hold the robots of several independent worlds stacked together: every
    robot's result uses only its own rows.

    Parameters
    ----------
    states : (n_robots, n_x, n_w) int8
    log_weights : (n_robots, n_x)
    obs_samples : (n_robots, n_y, n_w) int8
    log_belief : (n_robots, n_w V, n_y)
        Sampled belief consensus result (Algorithm 3, sampled).
    beta : (n_robots,)
    positions : (n_robots, 2)
        ``c_k``, where the observation samples were drawn.
    sensors : SensorArray
    out : (>= n_robots, n_x, n_y) float64 or float32, C-contiguous, optional
        Buffer for ``B'``, reused across steps to spare page faults on a large array. A field
        built on it earlier with the same ``workspace`` becomes stale (``StaleFieldError``).
    dtype : {"float64", "float32"}, optional
        Dtype of ``B'`` (default: ``out``'s, else float64).
    workspace : UtilityWorkspace, optional
        Shared by the calls that reuse ``out`` (default: a fresh one).
    accuracy : ((n_robots, n_w), (n_robots, n_w, 2)) float64, optional
        ``sensors.accuracy_and_gradient(positions)`` when the caller has it already (the
        engine's step computes it once for the step's positions); default: computed here.

    Returns
    -------
    field : UtilityField
    utility : (n_robots,) float64
        ``U[i](c_k)`` in nats.
    gradient : (n_robots, 2) float64
        ``dU[i]/dc[i]`` at ``c_k`` in nats per metre (eq. 12).
    """
    nr, nx, _ = states.shape
    ny = obs_samples.shape[1]
    dt = _compute_dtype(dtype if dtype is not None else (None if out is None else out.dtype))
    if out is not None and out.dtype != dt:
        raise ValueError(f"out: dtype {out.dtype} does not match dtype={dt}")
    if out is not None and not out.flags.c_contiguous:
        raise ValueError("out: must be C-contiguous")
    st, lw, lb, bt, bounds = _chain_inputs(states, log_weights, log_belief, beta, n_values)
    obs = np.ascontiguousarray(obs_samples, dtype=np.int8)
    workspace = UtilityWorkspace() if workspace is None else workspace
    if out is None or out.shape[1:] != (nx, ny) or len(out) < nr:
        out = np.empty((nr, nx, ny), dtype=dt)
        token, generation = [0], 0  # a private buffer: nothing else writes into it
    else:
        token, generation = workspace.next_generation(out)
    b_all = out[:nr]
    row_scale = np.empty((nr, nx))
    utility = np.empty(nr)
    grad = np.empty((nr, 2))
    q, dq = sensors.accuracy_and_gradient(positions) if accuracy is None else _given_accuracy(
        accuracy, (nr, sensors.centers.shape[-2]), True)
    utility_kernels.prepare_kernel(st, lw, obs, lb, bt, q, dq, bounds, n_values, _SPAN_LIMIT[dt],
                                   b_all, row_scale, utility, grad)
    field = UtilityField(
        st, obs, b_all, row_scale, np.array(positions, dtype=np.float64), sensors, n_values,
        workspace=workspace, _token=token, _generation=generation, accuracy_k=q,
    )
    return field, utility, grad


def evaluate(
    field: UtilityField,
    positions: np.ndarray,
    robots: np.ndarray | None = None,
    gradient: bool = True,
    accuracy: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """``U[i](c)`` (eq. 11) and ``dU[i]/dc`` (eq. 12) at new configurations.

    Parameters
    ----------
    field : UtilityField
        The newest field (a stale one raises ``StaleFieldError``).
    positions : (n, 2)
        Configurations ``c`` for the selected robots.
    robots : (n,) int, optional
        Which robots (rows of the field; default all). Only each robot's own data is used.
    gradient : bool
        Also return the gradient.
    accuracy : (n, n_w) float64, optional
        ``q`` of the selected robots at ``positions`` when the caller has it already (only
        without ``gradient``; default: computed here).

    Returns
    -------
    utility : (n,) float64, nats
    grad : (n, 2) float64 or None, nats per metre
    """
    field.check_fresh()
    n_rows = len(field.states)
    idx = np.arange(n_rows) if robots is None else np.asarray(robots, dtype=np.int64).reshape(-1)
    if len(idx) and (idx.min() < 0 or idx.max() >= n_rows):
        raise ValueError(f"robots: rows of the field are 0 .. {n_rows - 1}, got {idx.min()} .. {idx.max()}")
    positions = np.asarray(positions, dtype=np.float64)
    if positions.size != 2 * len(idx):
        raise ValueError(f"positions: expected {len(idx)} configurations (x, y), got shape {positions.shape}")
    positions = positions.reshape(len(idx), 2)
    n_cells = field.sensors.centers.shape[-2]
    if accuracy is not None and gradient:
        raise ValueError("accuracy: only without gradient (the gradient needs dq)")
    if accuracy is None:
        q, dq = field.sensors.accuracy_and_gradient(positions, idx) if gradient else (
            field.sensors.accuracy(positions, idx), None)
    else:
        q, dq = _given_accuracy(accuracy, (len(idx), n_cells), False)
    if dq is None:  # eq. (12) skipped: the kernel never reads dq
        dq = np.zeros((len(idx), 0, 2))
    if field.accuracy_k is None:
        q_k = field.sensors.accuracy(field.positions[idx], idx)
    else:  # q at c_k, as prepare computed it
        q_k = np.ascontiguousarray(field.accuracy_k[idx])
    utility = np.empty(len(idx))
    grad = np.zeros((len(idx), 2))
    b = field.b_unscaled
    if not b.flags.c_contiguous:  # a field assembled from pieces
        b = np.ascontiguousarray(b)
    utility_kernels.evaluate_kernel(
        b, np.ascontiguousarray(field.row_scale), np.ascontiguousarray(field.states, dtype=np.int8),
        np.ascontiguousarray(field.obs_samples, dtype=np.int8), idx, q, dq, q_k, field.n_values,
        bool(gradient), utility, grad,
    )
    return utility, grad if gradient else None
