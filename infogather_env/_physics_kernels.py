"""Compiled parts of :mod:`infogather_env.physics` (numba): projection, contact test, integration.

Imported (and compiled, once per process, cached on disk) on first use by the physics. The
projection and the contact test work on one world at a time; their parallel forms
(:func:`finish_substeps`, :func:`contact_worlds`) run the worlds in ``numba.prange``, every
output element written by the iteration of its world with a fixed order of operations, so the
results do not depend on the number of threads. Inputs are checked and outputs allocated by
the callers; scratch is allocated per world.

Pairs within a world closer than a threshold ``t`` are found in bins along ``x`` at least ``t``
wide (at most one more bin than robots): each robot is compared with the later robots of its bin
and with those of the next bin, ``O(n + pairs)`` for a spread-out world. The pairs found are
then put in the order ``(i, j)``, ``i < j`` lexicographic (a counting sort by ``i``, then by ``j``
within each ``i``), so every sum over pairs runs in the order of the numpy oracle.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["TOLERANCE", "PUSH_MARGIN", "SWEEPS", "OVER_RELAXATION", "CANDIDATE_LISTS",
           "GOLDEN_ANGLE", "CONTACT_MARGIN", "project_world", "finish_substep",
           "finish_substeps", "contact_worlds", "integrate"]

GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))
TOLERANCE = 1e-10  # a pair closer than radius - TOLERANCE is a violation
PUSH_MARGIN = 1e-7  # relative: pairs are pushed to radius * (1 + PUSH_MARGIN)
SWEEPS = 20  # projection sweeps per candidate list
OVER_RELAXATION = 1.7  # after the first sweep: clusters converge in a few sweeps
CANDIDATE_LISTS = 2  # candidate pair lists rebuilt before reverting
CONTACT_MARGIN = 1e-6  # relative: a pair that may come this close to the radius uses pymunk

_serial = numba.njit(cache=True, nogil=True)
_parallel = numba.njit(cache=True, nogil=True, parallel=True)


@_serial
def _append(first, second, count, lo, hi):
    """Store pair ``(lo, hi)`` at ``count``, doubling the buffers when full; return them."""
    if count == len(first):
        grown_first = np.empty(2 * len(first), dtype=np.int64)
        grown_second = np.empty(2 * len(first), dtype=np.int64)
        for p in range(count):  # loops, not slices: much less to compile
            grown_first[p] = first[p]
            grown_second[p] = second[p]
        first, second = grown_first, grown_second
    first[count] = lo
    second[count] = hi
    return first, second


@_serial
def _x_bins(points, idx, width):
    """Member robots ``idx`` in bins of ``x`` at least ``width`` wide: ``(start, robots)``.

    Robots of bin ``b`` are ``robots[start[b]:start[b + 1]]``, in index order; at most
    ``len(idx) + 1`` bins.
    """
    x0, x1 = points[idx[0], 0], points[idx[0], 0]
    for i in idx:
        x0, x1 = min(x0, points[i, 0]), max(x1, points[i, 0])
    width = max(width, (x1 - x0) / len(idx))
    n_bins = int((x1 - x0) / width) + 1
    start = np.zeros(n_bins + 1, dtype=np.int64)
    for i in idx:
        start[min(int((points[i, 0] - x0) / width), n_bins - 1) + 1] += 1
    fill = np.empty(n_bins, dtype=np.int64)
    for b in range(n_bins):
        fill[b] = start[b]
        start[b + 1] += start[b]
    robots = np.empty(len(idx), dtype=np.int64)
    for i in idx:
        b = min(int((points[i, 0] - x0) / width), n_bins - 1)
        robots[fill[b]] = i
        fill[b] += 1
    return start, robots


@_serial
def _pairs_below(points, member, threshold):
    """Member pairs of one world closer than ``threshold``, in ``(i, j)`` order, ``i < j``.

    Parameters
    ----------
    points : (n, 2) float64
    member : (n,) bool
    threshold : float

    Returns
    -------
    first, second : (n_pairs,) int64
        ``first[p] < second[p]``, sorted by ``(first, second)``.
    """
    n = len(points)
    idx = np.flatnonzero(member)
    first = np.empty(max(16, 4 * len(idx)), dtype=np.int64)
    second = np.empty(len(first), dtype=np.int64)
    count = 0
    if len(idx) >= 2 and threshold > 0.0:
        # a pair closer than threshold lies in one bin or in two neighbouring ones
        start, robots = _x_bins(points, idx, threshold * (1.0 + 1e-6))
        limit2 = threshold * threshold
        for b in range(len(start) - 1):
            stop = start[b + 2] if b + 2 < len(start) else start[b + 1]
            for a in range(start[b], start[b + 1]):
                i = robots[a]
                for c in range(a + 1, stop):
                    j = robots[c]
                    lo, hi = min(i, j), max(i, j)
                    dx = points[lo, 0] - points[hi, 0]
                    dy = points[lo, 1] - points[hi, 1]
                    if dx * dx + dy * dy < limit2:
                        first, second = _append(first, second, count, lo, hi)
                        count += 1
    # (i, j) order: bucket by i (counting sort), then j ascending within each bucket
    begin = np.zeros(n + 1, dtype=np.int64)
    for p in range(count):
        begin[first[p] + 1] += 1
    fill = np.empty(n, dtype=np.int64)
    for i in range(n):
        fill[i] = begin[i]
        begin[i + 1] += begin[i]
    out_first = np.empty(count, dtype=np.int64)
    out_second = np.empty(count, dtype=np.int64)
    for p in range(count):
        out_first[fill[first[p]]] = first[p]
        out_second[fill[first[p]]] = second[p]
        fill[first[p]] += 1
    for i in range(n):  # insertion sort of each bucket: a robot has few close neighbours
        for a in range(begin[i] + 1, begin[i + 1]):
            j, c = out_second[a], a
            while c > begin[i] and out_second[c - 1] > j:
                out_second[c] = out_second[c - 1]
                c -= 1
            out_second[c] = j
    return out_first, out_second


@_serial
def _sweep(points, first, second, factor, push_to, limit, arena, plus, minus):
    """One Jacobi sweep over the candidate pairs; return whether any pair was in violation.

    Each robot of a pair closer than ``limit`` takes ``factor`` times the gap to ``push_to``
    along the line between them (coincident robots: a direction from their indices); the
    pushes of all pairs are summed per robot (``plus`` for the first of a pair, ``minus`` for
    the second, scratch ``(n, 2)``) and applied at once, then every robot is clamped to the arena.
    """
    n = len(points)
    for r in range(n):
        for k in range(2):
            plus[r, k] = 0.0
            minus[r, k] = 0.0
    hit = False
    for p in range(len(first)):
        i, j = first[p], second[p]
        d0 = points[i, 0] - points[j, 0]
        d1 = points[i, 1] - points[j, 1]
        dist = np.sqrt(d0 * d0 + d1 * d1)
        if dist < limit:
            hit = True
            if dist <= 1e-300:  # coincident: antisymmetric direction from the indices
                angle = GOLDEN_ANGLE * (i * n + j)
                u0, u1 = np.cos(angle), np.sin(angle)
            else:
                u0, u1 = d0 / dist, d1 / dist
            size = factor * (push_to - dist)
            plus[i, 0] += u0 * size
            plus[i, 1] += u1 * size
            minus[j, 0] += u0 * size
            minus[j, 1] += u1 * size
    if hit:
        for r in range(n):
            for k in range(2):
                moved = points[r, k] + (plus[r, k] - minus[r, k])
                points[r, k] = min(max(moved, arena[0, k]), arena[1, k])
    return hit


@_serial
def project_world(points, previous, member, radius, arena):
    """Project one world in place so that no two members are closer than ``radius``.

    Jacobi sweeps over the pairs that may come into contact (module docstring of
    :mod:`infogather_env.physics`), each robot of a violating pair taking half the overlap
    (first sweep exactly, then over-relaxed), every sweep followed by the arena clamp; after
    :data:`CANDIDATE_LISTS` lists of :data:`SWEEPS` sweeps the robots still in a violating pair
    that was feasible at the start go back to ``previous``.

    Parameters
    ----------
    points : (n, 2) float64
        Positions after the pymunk substep, already clamped to the arena; overwritten.
    previous : (n, 2) float64
        Positions at the start of the substep.
    member : (n,) bool
        Robots taking part; the others neither move nor block.
    radius : float
        Safety radius, ``> 0``.
    arena : (2, 2) float64
        ``[[x_min, y_min], [x_max, y_max]]``.
    """
    n = len(points)
    limit = radius - TOLERANCE
    push_to = radius * (1.0 + PUSH_MARGIN)
    plus = np.empty((n, 2))
    minus = np.empty((n, 2))
    for _ in range(CANDIDATE_LISTS):
        if len(_pairs_below(points, member, limit)[0]) == 0:
            return
        # candidate pairs: every pair this projection may bring into contact
        first, second = _pairs_below(points, member, 2.0 * radius)
        for sweep in range(SWEEPS):
            factor = 0.5 if sweep == 0 else 0.5 * OVER_RELAXATION
            if not _sweep(points, first, second, factor, push_to, limit, arena, plus, minus):
                break
    # fallback: robots still in a violating pair that was feasible go back
    limit2 = limit * limit
    back = np.empty(n, dtype=np.bool_)
    while True:
        first, second = _pairs_below(points, member, limit)
        for r in range(n):
            back[r] = False
        anyone = False
        for p in range(len(first)):
            i, j = first[p], second[p]
            d0 = previous[i, 0] - previous[j, 0]
            d1 = previous[i, 1] - previous[j, 1]
            if not d0 * d0 + d1 * d1 < limit2:
                back[i] = True
                back[j] = True
                anyone = True
        if not anyone:
            return
        for r in range(n):
            if back[r]:
                points[r, 0] = previous[r, 0]
                points[r, 1] = previous[r, 1]


@_serial
def finish_substep(raw, order, moved, previous, member, radius, arena, records):
    """The end of one pymunk substep of one world: clamp, project, next records.

    Parameters
    ----------
    raw : (n, 2) float64
        Positions read from the space, in its native body order (first ``m`` rows).
    order : (n,) int64
        Robot index of each native body record, ``-1`` after the last of the ``m`` bodies.
    moved : (n, 2) float64
        Positions at the start of the substep; overwritten with the new ones: the bodies'
        positions clamped to the arena, then (``radius > 0``) :func:`project_world`.
    previous : (n, 2) float64
        Positions at the start of the substep (the fallback of the projection).
    member : (n,) bool
        Robots in the space.
    radius : float
        Safety radius, ``>= 0``.
    arena : (2, 2) float64
    records : (n, 4) float64
        The space's batched records (position, velocity); their positions are overwritten with
        the new positions, native order.
    """
    for r in range(len(order)):
        i = order[r]
        if i < 0:
            break
        for k in range(2):
            moved[i, k] = min(max(raw[r, k], arena[0, k]), arena[1, k])
    if radius > 0.0:
        project_world(moved, previous, member, radius, arena)
    for r in range(len(order)):
        i = order[r]
        if i < 0:
            break
        records[r, 0] = moved[i, 0]
        records[r, 1] = moved[i, 1]


@_parallel
def finish_substeps(raw, order, moved, previous, member, radius, arena, records):
    """:func:`finish_substep` for every world, in parallel (arrays with a leading world axis ``W``)."""
    for w in numba.prange(moved.shape[0]):
        finish_substep(raw[w], order[w], moved[w], previous[w], member[w], radius, arena, records[w])


@_serial
def _world_has_contact(pos, vel, duration, act, arena, radius):
    """Whether two active robots of one world may come within ``radius`` (see contact_worlds)."""
    n = len(pos)
    limit = radius * (1.0 + CONTACT_MARGIN)
    reach = np.empty(n)
    free = np.empty(n, dtype=np.bool_)
    for i in range(n):
        reach[i] = np.sqrt(vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1]) * duration
        inside = True
        for k in range(2):
            end = pos[i, k] + vel[i, k] * duration
            inside = inside and arena[0, k] <= end <= arena[1, k]
        free[i] = inside
    for i in range(n):
        if not act[i]:
            continue
        for j in range(i + 1, n):
            if not act[j]:
                continue
            d0, d1 = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1]
            start = np.sqrt(d0 * d0 + d1 * d1)
            if free[i] and free[j]:  # straight relative path: its closest approach
                r0, r1 = vel[i, 0] - vel[j, 0], vel[i, 1] - vel[j, 1]
                vv = r0 * r0 + r1 * r1
                t = 0.0
                if vv > 0.0:
                    t = min(max(-(d0 * r0 + d1 * r1) / vv, 0.0), duration)
                c0, c1 = d0 + r0 * t, d1 + r1 * t
                approach = np.sqrt(c0 * c0 + c1 * c1)
            else:  # a wall may stop one of them: each moves at most its reach
                approach = min(start - reach[i] - reach[j], start - reach[j] - reach[i])
            if approach < limit:
                return True
    return False


@_parallel
def contact_worlds(pos, vel, duration, act, arena, radius, out):
    """Worlds in which two active robots may come within the safety radius during a step.

    A pair clear of the walls moves on a straight relative path ``d0 + t (u[i] - u[j])``,
    ``0 <= t <= T``, whose closest approach to the origin is taken; a robot whose straight end
    ``c + u T`` leaves the arena is clamped by a wall and moves less than ``|u| T``, which bounds
    the approach of its pairs by ``|d0| - |u[i]| T - |u[j]| T``. A world is flagged when some
    approach is below ``radius (1 + CONTACT_MARGIN)``.

    Parameters
    ----------
    pos, vel : (W, n, 2) float64
        Positions at the start of the step and velocity commands.
    duration : float
    act : (W, n) bool
        Robots taking part.
    arena : (2, 2) float64
    radius : float
    out : (W,) bool, output
    """
    for w in numba.prange(pos.shape[0]):
        out[w] = _world_has_contact(pos[w], vel[w], duration, act[w], arena, radius)


@_serial
def integrate(positions, velocities, dt, substeps, arena):
    """Contact-free motion in place: ``c += u dt`` per substep, clamped to the arena (eq. 8).

    Parameters
    ----------
    positions : (m, 2) float64
        Overwritten.
    velocities : (m, 2) float64
    dt : float
        Substep length.
    substeps : int
    arena : (2, 2) float64
    """
    for i in range(len(positions)):
        for k in range(2):
            step = velocities[i, k] * dt
            c = positions[i, k]
            for _ in range(substeps):
                c = min(max(c + step, arena[0, k]), arena[1, k])
            positions[i, k] = c
