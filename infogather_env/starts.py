"""Start configurations of a Scenario's robots: the named deployments and explicit positions.

:func:`start_positions` turns ``Scenario.start`` (a name in :data:`NAMED_STARTS` or one
``(x, y)`` per robot) into the ``(n_robots, 2)`` configurations every world starts from (Sec. V:
the indoor robots "from the bottom of the environment", the outdoor ones from below its bottom
edge, the swarm from a single point). Re-exported by :mod:`infogather_env.scenarios`.
"""

from __future__ import annotations

import numpy as np

from .world import Partition

__all__ = ["NAMED_STARTS", "start_positions"]

NAMED_STARTS = ("bottom_edge", "bottom_boundary", "point", "spread", "center")


def start_positions(sc) -> np.ndarray:
    """Start configurations ``(n_robots, 2)`` float64 for the scenario's ``start``.

    ``"bottom_edge"``: spread evenly along the partition's bottom edge, a quarter of the mean
    sensor radius below it (rows further down if the safety radius needs them).
    ``"bottom_boundary"``: the paper's indoor deployment (Sec. V-B): the same x positions, robot 0
    a quarter of the mean sensor radius below the environment's boundary (outside), robot 1 on
    the boundary, the others a quarter of the mean radius above it (inside the bottom cells);
    robots that do not fit in one row (safety radius) go in rows below, as for ``"bottom_edge"``.
    ``"spread"``: the same x positions on the partition's bottom edge (its lowest ``y``).
    ``"point"``: a single location outside the environment, below the middle of the bottom edge,
    that sees exactly the nearest cell (robots packed around it when the safety radius is > 0).
    ``"center"``: packed around the centre of the environment.

    Parameters
    ----------
    sc : Scenario
        Read: ``start``, ``n_robots``, ``partition``, ``sensor_radii``, ``safety_radius``.

    Returns
    -------
    (n_robots, 2) float64
    """
    if not isinstance(sc.start, str):
        return np.array(sc.start, dtype=np.float64)
    n = sc.n_robots
    (x0, y0), (x1, y1) = sc.partition.bounds
    radii = np.asarray(sc.sensor_radii)
    if sc.start in ("bottom_edge", "spread", "bottom_boundary"):
        below = 0.25 * radii.mean() if sc.start != "spread" else 0.0
        width = x1 - x0
        per_row = n
        if sc.safety_radius > 0:
            per_row = max(1, min(n, int(np.floor(width / sc.safety_radius))))
        rows = int(np.ceil(n / per_row))
        pts = []
        for r in range(rows):
            k = min(per_row, n - r * per_row)
            xs = x0 + (np.arange(k) + 0.5) * width / k
            y = y0 - below - r * sc.safety_radius
            pts.extend((x, y) for x in xs)
        pts = np.array(pts[:n], dtype=np.float64)
        if sc.start == "bottom_boundary":
            first = pts[: min(n, per_row)]  # row 0; other rows stay below the lowest boundary
            edge = _lower_boundary(sc.partition, first[:, 0])
            first[:, 1] = edge + below
            first[0, 1] = edge[0] - below  # outside
            if len(first) > 1:
                first[1, 1] = edge[1]  # on the boundary
        return pts
    centers = sc.partition.centers
    if sc.start == "point":
        # nearest cell to the middle of the bottom edge; stand below it at 0.8 of the
        # smallest radius from its centre: only that cell is in reach
        target = np.array([0.5 * (x0 + x1), y0])
        m = np.argmin(np.linalg.norm(centers - target, axis=1))
        anchor = centers[m] - [0.0, 0.8 * radii.min()]
    else:
        anchor = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)])
    return anchor + _packing(n, sc.safety_radius)


def _lower_boundary(partition: Partition, xs: np.ndarray) -> np.ndarray:
    """Lowest ``y`` of the environment on each vertical line ``x = xs``: ``(len(xs),)``."""
    out = np.full(len(xs), np.inf)
    for poly in partition.polygons:
        a, b = poly, np.roll(poly, -1, axis=0)  # edges a -> b
        lo, hi = np.minimum(a[:, 0], b[:, 0]), np.maximum(a[:, 0], b[:, 0])
        for k, x in enumerate(xs):
            hit = (lo <= x) & (x <= hi) & (hi > lo)
            if hit.any():
                t = (x - a[hit, 0]) / (b[hit, 0] - a[hit, 0])
                out[k] = min(out[k], (a[hit, 1] + t * (b[hit, 1] - a[hit, 1])).min())
    y0 = partition.bounds[0][1]
    return np.where(np.isfinite(out), out, y0)


def _packing(n: int, spacing: float) -> np.ndarray:
    """``n`` offsets in a hexagonal packing of the given spacing around the origin."""
    if spacing <= 0 or n == 1:
        return np.zeros((n, 2))
    pts = [(0.0, 0.0)]
    ring = 1
    while len(pts) < n:
        for k in range(6 * ring):
            ang = 2 * np.pi * k / (6 * ring)
            pts.append((ring * spacing * 1.01 * np.cos(ang), ring * spacing * 1.01 * np.sin(ang)))
        ring += 1
    return np.array(pts[:n])
