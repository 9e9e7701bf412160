"""The numpy oracle of the compiled physics kernels (``infogather_env._physics_kernels``).

``enforce_radius`` is the exact projection pass over all worlds at once in plain numpy (dense
``(W, n, n)`` distances, pairs from ``np.nonzero``, pushes summed with ``np.bincount``), and
``contact_worlds`` the dense contact test; the kernels must agree with them.
"""

import numpy as np

from infogather_env._physics_kernels import (
    CANDIDATE_LISTS,
    CONTACT_MARGIN,
    GOLDEN_ANGLE,
    OVER_RELAXATION,
    PUSH_MARGIN,
    SWEEPS,
    TOLERANCE,
)


def pair_directions(delta, dist, i, j, n):
    """Return unit vectors from robot j to robot i: (n_pairs, 2) float64.

    Coincident robots get a deterministic direction from their indices in their world
    (antisymmetric in i and j, so the two pushes stay opposite).
    """
    tiny = dist <= 1e-300
    safe = np.where(tiny, 1.0, dist)
    unit = delta / safe[:, None]
    if np.any(tiny):
        lo, hi = np.minimum(i[tiny], j[tiny]), np.maximum(i[tiny], j[tiny])
        angle = GOLDEN_ANGLE * (lo * n + hi)
        sign = np.where(i[tiny] < j[tiny], 1.0, -1.0)
        unit[tiny] = sign[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return unit


def square_distances(points, pair):
    """Squared distances within each world, ``inf`` off ``pair``: (n_worlds, n, n) float64."""
    dx = points[:, :, None, 0] - points[:, None, :, 0]
    dy = points[:, :, None, 1] - points[:, None, :, 1]
    dx *= dx
    dy *= dy
    dx += dy
    dx[~pair] = np.inf
    return dx


def pairs_below(square_distances, threshold):
    """Return the pairs ``i < j`` of a world closer than ``threshold``: three (n_pairs,) intp."""
    w, i, j = np.nonzero(square_distances < threshold * threshold)
    upper = i < j
    return w[upper], i[upper], j[upper]


def enforce_radius(points, previous, member, radius, arena):
    """Project ``points`` so that no two members of a world are closer than ``radius``.

    Every world is projected on its own (pairs never cross worlds); a world's result does not
    depend on the others': a world without violations is left as it is by every pass.

    Parameters
    ----------
    points : (n_worlds, n, 2) float64
        Positions after the pymunk substep, already clamped to the arena.
    previous : (n_worlds, n, 2) float64
        Positions at the start of the substep (feasible by induction); robots
        the projection cannot place return there.
    member : (n_worlds, n) bool
        Robots taking part (in the space); the others neither move nor block.
    radius : float
        Safety radius, ``> 0``.
    arena : (2, 2) float64

    Returns
    -------
    points : (n_worlds, n, 2) float64
        A new array.
    """
    n_worlds, n, _ = points.shape
    points = points.copy()
    if n < 2:
        return points
    pair = member[:, :, None] & member[:, None, :] & ~np.eye(n, dtype=bool)
    limit = radius - TOLERANCE  # closer than this is a violation
    push_to = radius * (1.0 + PUSH_MARGIN)
    for _ in range(CANDIDATE_LISTS):
        square = square_distances(points, pair)
        if square.min() >= limit * limit:
            return points
        # candidate pairs: every pair this projection may bring into contact
        cw, ci, cj = pairs_below(square, 2.0 * radius)
        for sweep in range(SWEEPS):
            delta = points[cw, ci] - points[cw, cj]
            dist = np.sqrt(np.einsum("pk,pk->p", delta, delta))
            hit = dist < limit
            if not np.any(hit):
                break
            hi, hj = ci[hit], cj[hit]
            unit = pair_directions(delta[hit], dist[hit], hi, hj, n)
            # each robot takes half the overlap (first sweep: exactly, so an
            # isolated pair ends at the radius), then over-relaxed
            factor = 0.5 if sweep == 0 else 0.5 * OVER_RELAXATION
            push = unit * (factor * (push_to - dist[hit]))[:, None]
            fi, fj = cw[hit] * n + hi, cw[hit] * n + hj
            shift = np.empty((n_worlds * n, 2))
            for k in range(2):
                shift[:, k] = np.bincount(fi, push[:, k], n_worlds * n) - np.bincount(
                    fj, push[:, k], n_worlds * n
                )
            np.clip(points + shift.reshape(n_worlds, n, 2), arena[0], arena[1], out=points)
    # fallback: robots still in a violating pair that was feasible go back
    was_close = square_distances(previous, pair) < limit * limit
    while True:
        bw, bi, bj = pairs_below(square_distances(points, pair), limit)
        keep = ~was_close[bw, bi, bj]
        if not np.any(keep):
            return points
        back = np.zeros((n_worlds, n), dtype=bool)
        back[bw[keep], bi[keep]] = True
        back[bw[keep], bj[keep]] = True
        points[back] = previous[back]


def contact_worlds(positions, velocities, duration, act, radius, arena) -> np.ndarray:
    """``(n_worlds,) bool``: worlds where two active robots may come within the radius.

    Without contacts a robot that stays clear of the arena's walls moves on a straight
    segment, so a pair's closest approach is the distance from the origin to the segment
    ``d0 + t (u[i] - u[j])``, ``0 <= t <= T``; a robot clamped by a wall moves less than
    ``|u| T``, which bounds the approach of its pairs.
    """
    n_worlds, n_robots = act.shape
    if radius == 0.0 or n_robots < 2:
        return np.zeros(n_worlds, dtype=bool)
    pos = positions
    end = pos + velocities * duration
    free = np.all((end >= arena[0]) & (end <= arena[1]), axis=-1)  # (W, n)
    d0 = pos[:, :, None, :] - pos[:, None, :, :]
    rel = velocities[:, :, None, :] - velocities[:, None, :, :]
    vv = np.einsum("wijk,wijk->wij", rel, rel)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.clip(-np.einsum("wijk,wijk->wij", d0, rel) / vv, 0.0, duration)
    t = np.where(vv > 0, t, 0.0)
    closest = d0 + rel * t[..., None]
    segment = np.sqrt(np.einsum("wijk,wijk->wij", closest, closest))
    reach = np.sqrt(np.einsum("wik,wik->wi", velocities, velocities)) * duration
    bound = np.sqrt(np.einsum("wijk,wijk->wij", d0, d0)) - reach[:, :, None] - reach[:, None, :]
    approach = np.where(free[:, :, None] & free[:, None, :], segment, bound)
    pair = act[:, :, None] & act[:, None, :] & ~np.eye(n_robots, dtype=bool)
    close = approach < radius * (1.0 + CONTACT_MARGIN)
    return np.any(close & pair, axis=(1, 2))


def oracle_step(physics, velocities, duration):
    """``physics.step(velocities, duration)`` for a RobotPhysics stepping with contacts (its space
    live, membership synced), written out body by body: per substep every body in the space takes
    its command, the space steps, the positions are read, clamped to the arena and projected by
    :func:`enforce_radius`, and written back into the bodies.

    Returns
    -------
    positions : (n_robots, 2) float64
    """
    arena, member = physics.arena, physics._in_space.copy()
    robots = np.flatnonzero(member)
    dt = duration / physics.substeps
    current = physics._positions.copy()
    for _ in range(physics.substeps):
        for i in robots:
            physics.bodies[i].velocity = (float(velocities[i, 0]), float(velocities[i, 1]))
        physics.space.step(dt)
        moved = current.copy()
        moved[robots] = np.clip([tuple(physics.bodies[i].position) for i in robots], arena[0], arena[1])
        if physics.safety_radius > 0.0:
            moved = enforce_radius(moved[None], current[None], member[None], physics.safety_radius,
                                   arena)[0]
        for i in robots:
            physics.bodies[i].position = (float(moved[i, 0]), float(moved[i, 1]))
        current = moved
    physics._positions = current
    return current.copy()
