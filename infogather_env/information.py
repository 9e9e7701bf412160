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

Cost (docs/ARCHITECTURE.md): with reduced one-hot states ``H[i]`` (n_x, n_w (V - 1) + 1),
``log pi[i] = H[i] @ D[i]`` is the one dense product; the rest of ``B`` costs an in-place
``exp`` and a handful of passes over ``(n_x, n_y)``, done into preallocated buffers one chunk of
robots at a time (so the temporaries stay in cache). The row shift that keeps ``exp`` in range
is an upper bound on each row's maximum folded into the product as an extra column, so no
separate max/subtract pass is needed.
``B`` is stored as ``B'`` with a row factor ``r = w / s`` (``B = r[:, :, None] * B'``).
With few cells (up to three groups of cells whose value codes number at most ``n_x`` in all,
e.g. 10 binary cells as two groups of 32 codes) and numba installed (the ``[fast]`` extra),
``exp(beta log pi)`` is a product of per-group code tables built from ``n_w V n_y`` exponentials
and ``B'`` is written in one compiled pass (``_factored_chain_loops``); the dense chain is the
path without numba and the tests' oracle for it.

Only cells whose measurement probability differs from ``1 / V`` enter ``P̌_i`` (the others give
factors constant in ``l`` that cancel in the normalization), i.e. the robot's footprint. All
robots (of one world or of many worlds stacked on the robot axis) are handled together, their
footprints padded to the largest one ``K``; padded cells are uninformative and cancel. The
gradient needs ``B @ Y`` with ``Y`` the reduced one-hot observations on the footprint -- the
``(n_x, n_y) @ (n_y, K (V - 1) + 1)`` reduction -- and ``P̌ @ Y``. The robot's own likelihood
``P(y_l | x_j)`` depends only on the footprint codes ``a_j`` and ``b_l`` (base ``V``): when
``V**K`` is small, ``P̌ @ Y`` comes from a ``(V**K, V**K)`` table of eq. (22) products and a
histogram of the codes (``P̌`` is never formed); otherwise ``P̌`` is formed densely by one more
product and ``exp``. Robots whose likelihood spans more than the dtype's safe exponent range fall
back to the per-robot reference ``_robot_terms`` (also the tests' oracle, ``fast=False``).

Compute dtype (``dtype=``, the Scenario field ``dtype``): the ``(n_x, n_y)`` arrays -- the
``B'`` buffer (``n_robots n_x n_y`` elements per world: 8 bytes each in float64, 4 in float32)
and chunk-sized scratch -- are float64 or float32; everything of size ``n_x`` or smaller, and
every returned value, stays float64. Rows are kept ``exp(-80)`` above float32's underflow.

A field whose buffer a later ``prepare(out=...)`` call reused is stale: ``evaluate`` raises
``StaleFieldError`` (a ``ValueError``) instead of silently reading the new step's numbers.

Utilities are returned in nats (the paper's natural log); ``LOG2E`` converts to bits.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from dataclasses import field as dc_field

import numpy as np

from .belief import one_hot
from .sensors import SensorArray, observation_log_likelihood

__all__ = [
    "LOG2E",
    "StaleFieldError",
    "UtilityField",
    "sampled_log_probabilities",
    "prepare",
    "evaluate",
]

LOG2E = 1.0 / np.log(2.0)
_CHUNK_ELEMENTS = 262_144  # robots per chunk * n_x * n_y: (n_x, n_y) temporaries stay in cache
_MAX_PATTERN_BITS = 16  # binary footprints up to this many cells use the pattern tables
_LOG_FLOOR = -600.0  # exp() of anything lower is < 1e-260 of the row's maximum: set to that


def _chunks(n: int, nx: int, ny: int):
    size = max(1, _CHUNK_ELEMENTS // max(1, nx * ny))
    for start in range(0, n, size):
        yield slice(start, min(n, start + size))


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


# generation counters of reused ``out`` buffers: id(buffer) -> (weak reference, [generation]).
# A field keeps the one-element list (its "token"): a copy of a field (deepcopy, pickle) gets
# its own token along with its own copy of the arrays, and so never goes stale.
_GENERATIONS: dict[int, tuple[weakref.ref, list]] = {}


def _next_generation(buf: np.ndarray) -> tuple[list, int]:
    key = id(buf)
    entry = _GENERATIONS.get(key)
    if entry is not None and entry[0]() is buf:
        entry[1][0] += 1
        return entry[1], entry[1][0]
    token = [0]
    _GENERATIONS[key] = (weakref.ref(buf, lambda _r, k=key: _GENERATIONS.pop(k, None)), token)
    return token, 0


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
    """

    states: np.ndarray
    obs_samples: np.ndarray
    b_unscaled: np.ndarray
    row_scale: np.ndarray
    positions: np.ndarray
    sensors: SensorArray
    n_values: int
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


# --------------------------------------------------------------------------- binary patterns
def _table(q: np.ndarray) -> np.ndarray:
    """``T[d] = prod_m (q_m if bit m of d is 0 else 1 - q_m)``: ``(2**K,)`` for ``q (K,)``."""
    t = np.ones(1)
    for qm in q:
        t = np.concatenate([t * qm, t * (1.0 - qm)])  # new highest bit: mismatch on this cell
    return t


def _codes(bits: np.ndarray) -> np.ndarray:
    """Bit codes ``(n,) int64`` of binary rows ``(n, K)``."""
    return bits.astype(np.int64) @ (1 << np.arange(bits.shape[1], dtype=np.int64))


_MAX_GROUPS = 64  # distinct observation codes up to which columns are summed by code first


class _Patterns:
    """Distinct codes of one robot's state and observation samples on a cell subset.

    Columns ``l`` with the same observation code ``b_l`` are interchangeable in every formula
    of this module, so an ``(n_x, n_y)`` matrix ``E`` enters only through its column sums per
    distinct code, ``E @ onehot(b)`` (``group``): one small product instead of several passes.
    With many distinct codes the columns are kept as they are.
    """

    def __init__(self, xs: np.ndarray, ys: np.ndarray):
        self.k = xs.shape[1]
        self.ua, self.inv_a = np.unique(_codes(xs), return_inverse=True)
        b = _codes(ys)
        ub, inv_b, cnt = np.unique(b, return_inverse=True, return_counts=True)
        if len(ub) <= _MAX_GROUPS:
            self.ub, self.cnt = ub, cnt.astype(np.float64)
            self._onehot = (inv_b[:, None] == np.arange(len(ub))).astype(np.float64)  # (n_y, G)
        else:
            self.ub, self.cnt, self._onehot = b, np.ones(len(b)), None
        self.bits_ub = ((self.ub[:, None] >> np.arange(self.k)) & 1).astype(np.float64)
        self.xor = self.ua[:, None] ^ self.ub[None, :]  # (n_a distinct, G)

    def group(self, e: np.ndarray) -> np.ndarray:
        """``(n_x, G)`` column sums of ``e (n_x, n_y)`` per distinct observation code."""
        return e if self._onehot is None else e @ self._onehot

    def normalizer(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``M[u, v] = T[ua_u ^ ub_v]`` and ``Z_u = sum_l T[ua_u ^ b_l]``."""
        m = t[self.xor]
        return m, m @ self.cnt


def _pattern_gradient(
    pat: _Patterns,
    m: np.ndarray,
    z_u: np.ndarray,
    eg: np.ndarray,
    xs: np.ndarray,
    q: np.ndarray,
    dq: np.ndarray,
) -> np.ndarray:
    """Eq. (12) for one robot from ``E`` grouped by code (``eg``), without forming ``P̌``.

    ``F = E - P̌ * rowsum(E)``; ``F @ Y = E @ Y - rowsum(E) * (P̌ @ Y)`` and
    ``1 @ F = 1 @ E - rowsum(E) @ P̌``, with ``P̌`` known per distinct code pair.
    """
    row_e = eg.sum(axis=1)
    own_y = (m @ (pat.cnt[:, None] * pat.bits_ub)) / z_u[:, None]  # P̌ @ Y per distinct a
    fy = eg @ pat.bits_ub - row_e[:, None] * own_y[pat.inv_a]
    s_u = np.bincount(pat.inv_a, weights=row_e / z_u[pat.inv_a], minlength=len(pat.ua))
    col_f = eg.sum(axis=0) - pat.cnt * (s_u @ m)  # column sums of F per code
    # [x == y] = 1 - x - y + 2 x y; rows of F sum to zero, so the x term vanishes
    match = 2.0 * (xs * fy).sum(axis=0) - col_f @ pat.bits_ub
    return (match / (q * (1.0 - q))) @ dq


def _general_own(xs, ys, q, n_values):
    """``P̌`` (n_x, n_y) on a cell subset through a one-hot product (any alphabet)."""
    hx = one_hot(xs, n_values)
    lam = observation_log_likelihood(ys[None], q[None], n_values)[0]  # (K V, n_y)
    g = hx @ lam
    g -= g.max(axis=1, keepdims=True)
    p = np.exp(g, out=g)
    p /= p.sum(axis=1, keepdims=True)
    return p, hx, one_hot(ys, n_values)


def _general_gradient(f, hx, hy, q, dq, n_values):
    kv = hx.shape[1]
    t = (f @ hy) * hx  # [x_jm = v] (F @ [y_.m = v])_jm
    match = t.sum(axis=0).reshape(kv // n_values, n_values).sum(axis=1)
    return (match / (q * (1.0 - q))) @ dq


def _robot_terms(b, xs, ys, q, dq, n_values, fast, gradient, q_k=None):
    """One robot's ``U(c)`` (eq. 11) and ``dU/dc`` (eq. 12) on its informative cells.

    Parameters
    ----------
    b : (n_x, n_y)
        ``B`` of eq. (11).
    xs, ys : (n_x, K), (n_y, K) int
        State and observation samples on the ``K`` cells informative at ``c`` or ``c_k``.
    q, dq : (K,), (K, 2)
        Measurement probabilities at ``c`` and their gradient.
    q_k : (K,), optional
        Measurement probabilities at ``c_k``; ``None`` when ``c = c_k`` (the ratio is 1).

    Returns
    -------
    utility : float
    grad : (2,) float64 or None
    """
    if len(q) == 0:
        return b.sum(), np.zeros(2)
    if fast and n_values == 2 and len(q) <= _MAX_PATTERN_BITS:
        pat = _Patterns(xs, ys)
        m_c, z_c = pat.normalizer(_table(q))
        eg = pat.group(b)
        if q_k is not None:
            m_k, z_k = pat.normalizer(_table(q_k))
            # ratio P̌(c) / P̌(c_k) = (Z_k / Z_c)_j * (T_c / T_k)[a_j ^ b_l], per code pair
            eg = eg * ((m_c / m_k) * (z_k / z_c)[:, None])[pat.inv_a]
        utility = eg.sum()  # grouping keeps the total
        return utility, _pattern_gradient(pat, m_c, z_c, eg, xs, q, dq) if gradient else None
    own, hx, hy = _general_own(xs, ys, q, n_values)
    e = b if q_k is None else own / _general_own(xs, ys, q_k, n_values)[0] * b
    row = e.sum(axis=1)
    if not gradient:
        return row.sum(), None
    f = e - own * row[:, None]  # eq. (12): F = E - P̌ sum_l E
    return row.sum(), _general_gradient(f, hx, hy, q, dq, n_values)


# --------------------------------------------------------------------------- batched kernels
# exp(-limit) stays a normal number of the dtype, with margin: float64 ~1e-261, float32 ~1.8e-35
_SPAN_LIMIT = {np.dtype(np.float64): 600.0, np.dtype(np.float32): 80.0}
_OWN_SPAN_LIMIT = dict(_SPAN_LIMIT)  # the same bound for a robot's own likelihood (eq. 22)
_MAX_TABLE_CODES = 128  # V**K up to which the code tables replace the dense P̌ at c_k
_MAX_GROUP_CODES = 64  # V**K up to which evaluate sums B's columns by observation code
#: robots in one batch from which ``_terms`` splits it by footprint size (a 1000-robot swarm's
#: step: ~0.5x the time of the padded batch; a 100-robot one: ~1.4x, the split's fixed cost)
_GROUP_MIN_ROBOTS = 256


def _compute_dtype(dtype) -> np.dtype:
    dt = np.dtype(np.float64 if dtype is None else dtype)
    if dt not in _SPAN_LIMIT:
        raise ValueError(f"dtype: must be float64 or float32, got {dtype!r}")
    return dt


_SCRATCH: dict[tuple, np.ndarray] = {}


def _scratch(slot: int, n: int, nx: int, ny: int, dtype: np.dtype) -> np.ndarray:
    """A reused ``(n, nx, ny)`` work array (one per slot and dtype; grown, never shrunk)."""
    key = (slot, dtype.str)
    buf = _SCRATCH.get(key)
    if buf is None or buf.size < n * nx * ny:
        buf = np.empty(n * nx * ny, dtype=dtype)
        _SCRATCH[key] = buf
    return buf[: n * nx * ny].reshape(n, nx, ny)


def _footprint(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Informative cells first: ``cells (n, K)`` int64 and ``valid (n, K)`` bool, ``K`` the max."""
    count = mask.sum(axis=1)
    k = int(count.max()) if len(count) else 0
    cells = np.argsort(~mask, axis=1, kind="stable")[:, :k]
    return cells, np.arange(k) < count[:, None]


def _on_cells(samples: np.ndarray, cells: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``samples[i][:, cells[i]]`` with padded cells set to value 0: ``(n, n_s, K)`` int8."""
    picked = samples[np.arange(len(samples))[:, None], :, cells]  # (n, K, n_s): one gather per cell
    return picked.transpose(0, 2, 1) * valid[:, None, :]


def _reduced_one_hot(values: np.ndarray, n_values: int, dtype) -> np.ndarray:
    """``[v_k = u]`` for ``u = 1 .. V-1`` (cell-major) and a last column of ones: ``(.., K (V-1) + 1)``."""
    *lead, k = values.shape
    out = np.empty((*lead, k * (n_values - 1) + 1), dtype=dtype)
    if n_values == 2:
        out[..., :-1] = values
    else:
        hot = values[..., None] == np.arange(1, n_values, dtype=values.dtype)
        out[..., :-1] = hot.reshape(*lead, -1)
    out[..., -1] = 1.0
    return out


def _log_ratio(q: np.ndarray, valid: np.ndarray, n_values: int) -> np.ndarray:
    """``lr = log P(hit) - log P(miss)`` per footprint cell (0 on padded cells): ``(n, K)``."""
    qs = np.where(valid, q, 0.5)
    lr = np.log(qs) - (np.log1p(-qs) - np.log(n_values - 1))
    return np.where(valid, lr, 0.0)


def _own_rows(ys: np.ndarray, lr: np.ndarray, n_values: int, dtype) -> np.ndarray:
    """``D`` with ``(H_x @ D)[j, l] = sum_k lr_k [x_jk == y_lk] - sum_k max(lr_k, 0)``: ``(n, C, n_y)``.

    ``[x == y] = [y = 0] + sum_{v >= 1} [x = v] ([y = v] - [y = 0])`` for the reduced one-hot
    ``H_x``; the shift makes every entry ``<= 0`` (eq. 22 up to a row factor that cancels).
    """
    n, ny, k = ys.shape
    v1 = n_values - 1
    d = np.empty((n, k * v1 + 1, ny), dtype=dtype)
    zero = ys == 0  # (n, ny, K)
    if n_values == 2:
        d[:, :-1] = (lr[:, None, :] * (ys - zero)).transpose(0, 2, 1)
    else:
        hot = ys[..., None] == np.arange(1, n_values, dtype=ys.dtype)  # (n, ny, K, V-1)
        diff = lr[:, None, :, None] * (hot.astype(np.int8) - zero[..., None])
        d[:, :-1] = diff.reshape(n, ny, -1).transpose(0, 2, 1)
    d[:, -1] = (zero * lr[:, None, :]).sum(axis=2) - np.maximum(lr, 0.0).sum(axis=1)[:, None]
    return d


_CODE_CONSTANTS: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}


def _code_tables(lr: np.ndarray, k: int, n_values: int):
    """Footprint codes ``a = sum_k x_k V**k``: the table ``T[a, b] = exp(sum_k lr_k [a_k == b_k] - ub)``.

    Returns ``T (n, V**K, V**K)`` float64 and the reduced one-hot ``(V**K, C)`` of every code.
    """
    ncode = n_values**k
    const = _CODE_CONSTANTS.get((n_values, k))
    if const is None:
        digits = (np.arange(ncode)[:, None] // n_values ** np.arange(k)) % n_values  # (ncode, K)
        match = (digits[:, None, :] == digits[None, :, :]).astype(np.float64).reshape(ncode * ncode, k)
        const = _CODE_CONSTANTS[(n_values, k)] = (match, _reduced_one_hot(digits, n_values, np.float64))
    match, code_y = const
    log_t = (lr @ match.T).reshape(len(lr), ncode, ncode)  # (n, ncode, ncode)
    log_t -= np.maximum(lr, 0.0).sum(axis=1)[:, None, None]
    return np.exp(log_t, out=log_t), code_y


def _codes_of(values: np.ndarray, n_values: int) -> np.ndarray:
    k = values.shape[-1]
    return values.astype(np.int64) @ (n_values ** np.arange(k, dtype=np.int64))


def _histogram(codes: np.ndarray, ncode: int) -> np.ndarray:
    """Counts of each code per row: ``(n, ncode)`` float64 for ``codes (n, n_s)``."""
    n = len(codes)
    flat = (codes + ncode * np.arange(n)[:, None]).ravel()
    return np.bincount(flat, minlength=n * ncode).reshape(n, ncode).astype(np.float64)


def _gradient_from_reductions(ey, re, own_y, xs, q, dq, valid, n_values):
    """Eq. (12) from ``E @ Y`` (``ey``), ``rowsum(E)`` (``re``) and ``P̌ @ Y`` (``own_y``).

    ``F = E - P̌ rowsum(E)`` (rows sum to zero); ``G = F @ Y`` on the reduced one-hot ``Y`` gives
    ``F @ [y = 0] = -sum_v G_v`` and so ``sum_{j,l} F [x_jk == y_lk] = sum_j (-sum_v G_jkv +
    sum_v [x_jk = v] (G_jkv + sum_u G_jku))``.
    """
    n, nx, k = xs.shape
    v1 = n_values - 1
    g = (ey - re[:, :, None] * own_y).reshape(n, nx, k, v1)
    gs = g.sum(axis=3)
    if n_values == 2:
        match = (xs * (g[..., 0] + gs)).sum(axis=1) - gs.sum(axis=1)
    else:
        hot = xs[..., None] == np.arange(1, n_values, dtype=xs.dtype)
        match = (hot * (g + gs[..., None])).sum(axis=(1, 3)) - gs.sum(axis=1)
    qq = np.where(valid, q * (1.0 - q), 1.0)
    return np.einsum("nk,nkd->nd", match / qq, dq)


def _spans(lr: np.ndarray) -> np.ndarray:
    return np.abs(lr).sum(axis=1)


_MAX_FACTOR_GROUPS = 3  # cell groups up to which the factored chain replaces the dense one


def _factor_groups(n_cells: int, n_values: int, n_x: int) -> np.ndarray | None:
    """Boundaries ``(G + 1,)`` of the fewest cell groups with at most ``n_x`` table rows in all.

    Groups are consecutive cells; ``None`` when more than ``_MAX_FACTOR_GROUPS`` are needed.
    """
    for g in range(1, _MAX_FACTOR_GROUPS + 1):
        size = -(-n_cells // g)
        sizes = [min(size, n_cells - start) for start in range(0, n_cells, size)]
        if sum(n_values**k for k in sizes) <= n_x:
            return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    return None


def _factored_chain_loops(shifted, cell_exp, states, bounds, n_values, log_weights, b, r):
    """The chain of :func:`_chain` with ``exp(beta log pi)`` factored over groups of cells.

    ``beta log pi̯[j, l] = sum_m L[m, x_jm, l]``; with each ``L[m, v, :]`` shifted by its maximum
    over ``l`` (``shifted <= 0``, the dense chain's bound ``U``) a group of cells contributes a
    term that depends on the sample only through its code ``a = sum_k x_k V**k`` on the group:
    ``T_g[a, l]`` (a sum) and ``exp(T_g[a, l])`` (a product of ``cell_exp = exp(shifted)``), so
    ``e[j, l] = prod_g exp(T_g)[a_gj, l]`` needs no ``exp`` over ``(n_x, n_y)``. Plain loops,
    compiled by numba when it is installed (:func:`_factored_kernel`); ``B'`` is written into
    ``b`` and ``r = w / s`` into ``r`` as in :func:`_chain`.

    Parameters
    ----------
    shifted : (n, n_w, V, n_y) float64
    cell_exp : (n, n_w, V, n_y)
        ``exp(shifted)`` in the compute dtype.
    states : (n, n_x, n_w) int8
    bounds : (G + 1,) int64
        Group ``g`` holds cells ``bounds[g]`` to ``bounds[g + 1] - 1``.
    log_weights : (n, n_x) float64
    b : (n, n_x, n_y) float64 or float32
    r : (n, n_x) float64
    """
    n, nw, v, ny = shifted.shape
    nx = states.shape[1]
    ng = len(bounds) - 1
    codes = np.empty((nx, ng), np.int64)
    rows = 1
    for g in range(ng):
        rows = max(rows, n_values ** (bounds[g + 1] - bounds[g]))
    dt = b.dtype
    t = np.empty((ng, rows, ny), dt)
    et = np.empty((ng, rows, ny), dt)
    e = np.empty((nx, ny), dt)
    s = np.empty(nx)
    m = np.empty(ny)
    for i in range(n):
        for g in range(ng):  # the group tables T_g and exp(T_g), by doubling over the cells
            size = 1
            for col in range(ny):
                t[g, 0, col] = 0.0
                et[g, 0, col] = 1.0
            for c in range(bounds[g], bounds[g + 1]):
                for a in range(size):  # codes with this cell (the new highest digit) = d
                    for d in range(n_values - 1, -1, -1):  # d = 0 last: it overwrites code a
                        to = a + d * size
                        for col in range(ny):
                            t[g, to, col] = t[g, a, col] + shifted[i, c, d, col]
                            et[g, to, col] = et[g, a, col] * cell_exp[i, c, d, col]
                size *= n_values
        for j in range(nx):  # each sample's code on each group
            for g in range(ng):
                code = 0
                for c in range(bounds[g + 1] - 1, bounds[g] - 1, -1):
                    code = code * n_values + states[i, j, c]
                codes[j, g] = code
        m[:] = 0.0
        for j in range(nx):
            row = et[0, codes[j, 0]]
            for col in range(ny):
                e[j, col] = row[col]
            for g in range(1, ng):
                row = et[g, codes[j, g]]
                for col in range(ny):
                    e[j, col] *= row[col]  # pi^beta up to a row factor
            total = 0.0
            for col in range(ny):
                total += e[j, col]
            s[j] = total  # p̌ = e / s
            ws = np.exp(log_weights[i, j]) / total
            r[i, j] = ws
            for col in range(ny):
                m[col] += ws * e[j, col]  # m_l = sum_j w_j p̌_jl
        for col in range(ny):
            m[col] = np.log(m[col])
        for j in range(nx):
            out = b[i, j]
            log_s = np.log(s[j])
            row = t[0, codes[j, 0]]
            for col in range(ny):
                out[col] = row[col] - m[col] - log_s
            for g in range(1, ng):
                row = t[g, codes[j, g]]
                for col in range(ny):
                    out[col] += row[col]
            for col in range(ny):
                out[col] *= e[j, col]  # B' = e log(p̌ / m)


_KERNELS: dict = {}


def _factored_kernel():
    """:func:`_factored_chain_loops` compiled by numba (the ``[fast]`` extra), or ``None``."""
    if "factored" not in _KERNELS:
        try:
            import numba
        except ImportError:
            _KERNELS["factored"] = None
        else:
            # reassociation only (sums vectorized): no finite-math or approximate-function flags
            jit = numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"}, error_model="numpy")
            _KERNELS["factored"] = jit(_factored_chain_loops)
    return _KERNELS["factored"]


def _factored_inputs(states, lb4, dtype):
    """``shifted``, ``cell_exp`` and ``states`` of :func:`_factored_chain_loops`."""
    shifted = lb4 - lb4.max(axis=3, keepdims=True)
    cell_exp = np.exp(shifted.astype(dtype))
    return shifted, cell_exp, np.ascontiguousarray(states)


def _chain(states, log_weights, log_belief, beta, n_values, b, r, limit, dtype):
    """Eq. (20) and eq. (11)'s ``B`` at ``c_k`` for a chunk, written into ``b`` as ``B'``; ``r = w / s``.

    ``x = beta log pi - U`` with ``U_j = sum_m max_l beta log pi̯[(m, x_jm), l]`` >= the row
    maximum, so ``exp(x) <= 1``; when a row may span more than ``limit`` below ``U`` the true
    row maximum is subtracted and ``x`` clamped at ``-limit`` instead (no subnormal numbers).
    With few cells, no such row and numba installed: the compiled factored form instead
    (:func:`_factored_chain_loops`; this dense form is its oracle).
    """
    n, nx, nw = states.shape
    ny = log_belief.shape[2]
    v = n_values
    lb = beta[:, None, None] * log_belief  # (n, nw V, ny)
    lb4 = lb.reshape(n, nw, v, ny)
    span = np.ptp(lb4, axis=3).max(axis=2).sum(axis=1)  # a row's max - min is at most this
    kernel = _factored_kernel()
    bounds = _factor_groups(nw, v, nx) if kernel is not None else None
    if bounds is not None and span.max() <= limit and b.flags.c_contiguous:
        kernel(*_factored_inputs(states, lb4, dtype), bounds, v, log_weights, b, r)
        return
    ncol = nw * (v - 1) + 2
    d = np.empty((n, ncol, ny), dtype=dtype)
    d[:, :-2] = (lb4[:, :, 1:] - lb4[:, :, :1]).reshape(n, -1, ny)
    d[:, -2] = lb4[:, :, 0].sum(axis=1)
    d[:, -1] = 1.0
    h = np.empty((n, nx, ncol), dtype=dtype)
    h[:, :, :-1] = _reduced_one_hot(states, v, dtype)
    mx = lb4.max(axis=3)  # (n, nw, V)
    upper = h[:, :, :-2] @ (mx[:, :, 1:] - mx[:, :, :1]).reshape(n, -1, 1)
    upper += mx[:, :, 0].sum(axis=1)[:, None, None]
    safe = span.max() > limit
    h[:, :, -1] = 0.0 if safe else -upper[:, :, 0]
    np.matmul(h, d, out=b)  # x = beta log pi (- U)
    if safe:
        b -= b.max(axis=2)[:, :, None]
        np.maximum(b, -limit, out=b)
    e = _scratch(1, n, nx, ny, np.dtype(dtype))
    np.exp(b, out=e)  # pi^beta up to a row factor
    s = e.sum(axis=2)  # p̌ = e / s
    ws = np.exp(log_weights) / s
    m = np.matmul(ws[:, None, :].astype(dtype), e)[:, 0]  # m_l = sum_j w_j p̌_jl
    b -= np.log(m)[:, None, :]
    b -= np.log(s).astype(dtype)[:, :, None]  # log(p̌ / m)
    b *= e  # B' = e log(p̌ / m);  B = (w / s) B'
    r[:] = ws


def _reference_chain(states, log_weights, log_belief, beta, n_values):
    """The plain per-chunk eq. (20) / (11) chain (``fast=False``): full ``B`` in float64."""
    x = _log_pi(states, beta[:, None, None] * log_belief, n_values)
    lb = beta[:, None, None] * log_belief
    x -= x.max(axis=2, keepdims=True)
    span = np.ptp(lb, axis=2).reshape(len(lb), -1, n_values).max(axis=2).sum(axis=1)
    if span.max() > -_LOG_FLOOR:
        np.maximum(x, _LOG_FLOOR, out=x)
    e = np.exp(x)
    s = e.sum(axis=2)
    w = np.exp(log_weights)
    m = (w / s)[:, None, :] @ e
    x -= np.log(m)
    x -= np.log(s)[:, :, None]
    b = e * x
    b *= (w / s)[:, :, None]
    return b


def _rows(arr: np.ndarray, idx: np.ndarray, sl: slice) -> np.ndarray:
    """``arr[idx[sl]]``, as a view when those indices are consecutive."""
    sel = idx[sl]
    if len(sel) and sel[-1] - sel[0] == len(sel) - 1 and np.all(np.diff(sel) == 1):
        return arr[sel[0] : sel[-1] + 1]
    return arr[sel]


def _terms(b_unscaled, row_scale, idx, states, obs, q, dq, n_values, gradient, q_k=None):
    """:func:`_padded_terms` for each group of robots with the same footprint size ``K``.

    One batch pads every robot's footprint to the batch's largest ``K`` (``V**K`` codes), so a
    few robots with many cells in reach would make every robot pay for them, and the largest
    footprint of a swarm grows with its size. A group costs a copy of its rows of ``B'`` and a
    few dozen array calls, so groups are formed only in batches of at least
    ``_GROUP_MIN_ROBOTS`` robots and when they at least halve the codes, ``sum_i V**K_i <= n
    V**K_max / 2``. Same arguments and results as :func:`_padded_terms`.
    """
    n = len(q)
    if n < _GROUP_MIN_ROBOTS:  # the common case: no footprint counts needed
        return _padded_terms(b_unscaled, row_scale, idx, states, obs, q, dq, n_values, gradient, q_k)
    mask = q != 1.0 / n_values
    if q_k is not None:
        mask = mask | (q_k != 1.0 / n_values)
    count = mask.sum(axis=1)
    sizes = np.unique(count)
    codes = float(n_values) ** count
    if len(sizes) <= 1 or 2.0 * codes.sum() > n * codes.max():
        return _padded_terms(b_unscaled, row_scale, idx, states, obs, q, dq, n_values, gradient, q_k)
    utility, oracle = np.empty(n), np.empty(n, dtype=bool)
    grad = np.empty((n, 2)) if gradient else None
    for k in sizes:
        g = np.flatnonzero(count == k)
        u, du, o = _padded_terms(b_unscaled, row_scale[g], idx[g], states[g], obs[g], q[g], dq[g],
                                 n_values, gradient, None if q_k is None else q_k[g])
        utility[g], oracle[g] = u, o
        if gradient:
            grad[g] = du
    return utility, grad, oracle


def _padded_terms(b_unscaled, row_scale, idx, states, obs, q, dq, n_values, gradient, q_k=None):
    """``U`` (eq. 11) and ``dU/dc`` (eq. 12) for robots ``idx`` of ``B'`` at ``q`` (``q_k``: at ``c_k``).

    Parameters
    ----------
    b_unscaled : (N, n_x, n_y)
        ``B'`` of every robot; rows ``idx`` are used.
    row_scale : (n, n_x) float64
        ``r`` of the selected robots.
    idx : (n,) int
    states, obs : (n, n_x, n_w), (n, n_y, n_w) int8
    q, dq : (n, n_w), (n, n_w, 2)
        At the configurations ``c``.
    q_k : (n, n_w), optional
        At ``c_k``; ``None`` when ``c = c_k`` (the ratio is 1).

    Returns
    -------
    utility : (n,) float64
    grad : (n, 2) float64 or None
    oracle : (n,) bool
        Robots left to the per-robot reference (likelihood spans beyond the dtype's range).
    """
    n, nx, _ = states.shape
    ny = obs.shape[1]
    v = n_values
    dtype = b_unscaled.dtype
    limit = _OWN_SPAN_LIMIT[dtype]
    mask = q != 1.0 / v
    if q_k is not None:
        mask |= q_k != 1.0 / v
    cells, valid = _footprint(mask)
    k = cells.shape[1]
    xs = _on_cells(states, cells, valid)
    ys = _on_cells(obs, cells, valid)
    rows = np.arange(n)[:, None]
    qf = q[rows, cells]
    dqf = dq[rows, cells] * valid[:, :, None]
    lr = _log_ratio(qf, valid, v)
    span = _spans(lr)
    if q_k is not None:
        lr_k = _log_ratio(q_k[rows, cells], valid, v)
        span = np.maximum(span, _spans(lr_k))
    oracle = span > limit
    y_red = _reduced_one_hot(ys, v, dtype)  # (n, n_y, C): [y = v >= 1] per footprint cell, ones
    c = y_red.shape[2]
    ncode = v**k
    tables = ncode <= (_MAX_TABLE_CODES if q_k is None else _MAX_GROUP_CODES)
    a_codes = _codes_of(xs, v) if tables else None
    if tables:
        b_codes = _codes_of(ys, v)
        t_c, code_y = _code_tables(lr, k, v)  # code_y (ncode, C)
        cnt = _histogram(b_codes, ncode)
    else:
        hx = _reduced_one_hot(xs, v, dtype)
        d_c = _own_rows(ys, lr, v, dtype)
        if q_k is not None:
            d_k = _own_rows(ys, lr_k, v, dtype)
    ey = np.empty((n, nx, c))  # E @ Y (E = ratio * B, up to the row factor)
    own = np.empty((n, nx, c)) if not tables else None  # P̌(c) @ Y unnormalized (last: Z_c)
    z_k = np.empty((n, nx)) if (not tables and q_k is not None) else None
    if tables and q_k is not None:
        group = np.empty((n, nx, ncode))
        onehot_b = (b_codes[:, :, None] == np.arange(ncode)).astype(dtype)  # (n, n_y, ncode)
    for sl in _chunks(n, nx, ny):
        bp = _rows(b_unscaled, idx, sl)
        if tables:
            if q_k is None:
                ey[sl] = np.matmul(bp, y_red[sl])
            else:
                group[sl] = np.matmul(bp, onehot_b[sl])  # B' summed by observation code
            continue
        m = sl.stop - sl.start
        p_c = _scratch(2, m, nx, ny, dtype)
        np.matmul(hx[sl], d_c[sl], out=p_c)
        np.exp(p_c, out=p_c)  # P(y_l | x_j; c) up to a row factor, eq. (22)
        own[sl] = np.matmul(p_c, y_red[sl])
        if q_k is None:
            ey[sl] = np.matmul(bp, y_red[sl])
            continue
        p_k = _scratch(3, m, nx, ny, dtype)
        np.matmul(hx[sl], d_k[sl], out=p_k)
        np.exp(p_k, out=p_k)
        z_k[sl] = p_k.sum(axis=2)
        np.divide(bp, p_k, out=p_k)
        p_k *= p_c  # B' P(c) / P(c_k): the ratio of eq. (11) up to a row factor
        ey[sl] = np.matmul(p_k, y_red[sl])
    scale = row_scale
    if tables:
        # P̌(c) @ Y per code a: sum_b T[a, b] cnt_b Y_b; its last column is Z_c(a) = sum_b T cnt
        own_a = t_c @ (cnt[:, :, None] * code_y) if gradient else (t_c @ cnt[:, :, None])
        own = own_a[rows, a_codes]  # (n, n_x, C or 1)
        if q_k is not None:
            t_k = _code_tables(lr_k, k, v)[0]
            zk_a = t_k @ cnt[:, :, None]  # (n, ncode, 1)
            ratio = t_c / t_k * (zk_a / own_a[:, :, -1:])  # P̌(c) / P̌(c_k) per code pair
            ey = (group * ratio[rows, a_codes]) @ code_y
    elif q_k is not None:
        scale = row_scale * z_k / own[:, :, -1]
    ey *= scale[:, :, None]
    re = ey[:, :, -1]
    utility = re.sum(axis=1)
    grad = None
    if gradient:
        own_y = own[:, :, :-1] / own[:, :, -1:]
        grad = _gradient_from_reductions(ey[:, :, :-1], re, own_y, xs, qf, dqf, valid, v)
    return utility, grad, oracle


def _oracle_terms(field_b_rows, states, obs, q, dq, n_values, gradient, q_k=None, fast=True):
    """The per-robot reference (``_robot_terms``) for a few robots: ``(utility, grad)``."""
    n = len(states)
    utility = np.empty(n)
    grad = np.zeros((n, 2)) if gradient else None
    for r in range(n):
        inf = q[r] != 1.0 / n_values
        if q_k is not None:
            inf = inf | (q_k[r] != 1.0 / n_values)
        cells = np.flatnonzero(inf)
        u, g = _robot_terms(
            field_b_rows[r], states[r][:, cells], obs[r][:, cells], q[r, cells], dq[r, cells],
            n_values, fast, gradient, q_k=None if q_k is None else q_k[r, cells],
        )
        utility[r] = u
        if gradient:
            grad[r] = g
    return utility, grad


# --------------------------------------------------------------------------- public
def prepare(
    states: np.ndarray,
    log_weights: np.ndarray,
    obs_samples: np.ndarray,
    log_belief: np.ndarray,
    beta: np.ndarray,
    positions: np.ndarray,
    sensors: SensorArray,
    n_values: int,
    fast: bool = True,
    out: np.ndarray | None = None,
    dtype=None,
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
    fast : bool
        ``False``: the per-robot reference implementation (slow; the tests' oracle).
    out : (>= n_robots, n_x, n_y) float64 or float32, optional
        Buffer for ``B'``, reused across steps to spare page faults on a large array. A field
        built on it earlier becomes stale (``StaleFieldError``).
    dtype : {"float64", "float32"}, optional
        Compute dtype of the ``(n_x, n_y)`` arrays (default: ``out``'s, else float64).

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
    if out is None or out.shape[1:] != (nx, ny) or len(out) < nr:
        out = np.empty((nr, nx, ny), dtype=dt)
    token, generation = _next_generation(out)
    b_all = out[:nr]
    row_scale = np.empty((nr, nx))
    q, dq = sensors.accuracy_and_gradient(positions)
    if not fast:
        for sl in _chunks(nr, nx, ny):
            b_all[sl] = _reference_chain(states[sl], log_weights[sl], log_belief[sl], beta[sl], n_values)
        row_scale[:] = 1.0
        utility, grad = _oracle_terms(b_all, states, obs_samples, q, dq, n_values, True, fast=False)
    else:
        limit = _SPAN_LIMIT[dt]
        for sl in _chunks(nr, nx, ny):
            _chain(states[sl], log_weights[sl], log_belief[sl], beta[sl], n_values,
                   b_all[sl], row_scale[sl], limit, dt)
        idx = np.arange(nr)
        utility, grad, oracle = _terms(b_all, row_scale, idx, states, obs_samples, q, dq, n_values, True)
        if oracle.any():
            o = np.flatnonzero(oracle)
            b_rows = row_scale[o, :, None] * b_all[o]
            utility[o], grad[o] = _oracle_terms(
                b_rows, states[o], obs_samples[o], q[o], dq[o], n_values, True
            )
    field = UtilityField(
        states, obs_samples, b_all, row_scale, positions.copy(), sensors, n_values,
        token, generation,
    )
    return field, utility, grad


def evaluate(
    field: UtilityField,
    positions: np.ndarray,
    robots: np.ndarray | None = None,
    gradient: bool = True,
    fast: bool = True,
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
    fast : bool
        ``False``: the per-robot reference implementation.

    Returns
    -------
    utility : (n,) float64, nats
    grad : (n, 2) float64 or None, nats per metre
    """
    field.check_fresh()
    idx = np.arange(len(field.states)) if robots is None else np.asarray(robots, dtype=np.int64).reshape(-1)
    positions = np.asarray(positions, dtype=np.float64).reshape(len(idx), 2)
    v = field.n_values
    q, dq = field.sensors.accuracy_and_gradient(positions, idx)
    q_k = field.sensors.accuracy(field.positions[idx], idx)
    states, obs = field.states[idx], field.obs_samples[idx]
    scale = field.row_scale[idx]
    if not fast:
        b_rows = scale[:, :, None] * field.b_unscaled[idx]
        return _oracle_terms(b_rows, states, obs, q, dq, v, gradient, q_k=q_k, fast=False)
    utility, grad, oracle = _terms(field.b_unscaled, scale, idx, states, obs, q, dq, v, gradient, q_k=q_k)
    if oracle.any():
        o = np.flatnonzero(oracle)
        b_rows = scale[o, :, None] * field.b_unscaled[idx[o]]
        u_o, g_o = _oracle_terms(b_rows, states[o], obs[o], q[o], dq[o], v, gradient, q_k=q_k[o])
        utility[o] = u_o
        if gradient:
            grad[o] = g_o
    return utility, grad
