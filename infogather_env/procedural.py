"""Procedurally generated partitions: new Voronoi cells at every reset (``Scenario.random_partition``).

With ``random_partition=True`` the scenario's partition is a template: it fixes the number of
cells ``n_w`` and the rectangle they tile (its bounding box), so the observation layout, the
spaces and the arena stay those of the template. At every reset each world draws its own cells
from its own generator, before anything else of the reset (the engine's seeding, ``engine.py``)::

    sites ~ U(box)^(n_w)            one rng.uniform(lo, hi, size=(n_w, 2))
    W = Voronoi(sites) clipped to the box, then LLOYD_ITERATIONS moves of the sites to the
        cells' centroids (world.draw_voronoi, the outdoor preset's construction, Sec. V-C)

so the cell centres (what the sensors measure distance to, eq. 22's factors, and what the
observation's cell offsets are taken from), the areas and the neighbours are new in every episode
while the ground truth and the sensors are then drawn as without the option.

Only partitions whose cells tile their bounding box can be regenerated this way (the Voronoi
partitions of :meth:`world.Partition.voronoi`); :func:`check_template` refuses the others.
"""

from __future__ import annotations

import numpy as np

from .world import Partition, draw_voronoi

__all__ = ["LLOYD_ITERATIONS", "check_template", "draw_partition", "row_centers", "offset_bounds"]

#: centroid moves after the Voronoi construction (the outdoor preset's ``lloyd_iterations=1``)
LLOYD_ITERATIONS = 1
#: relative tolerance of "the cells' areas sum to the box's area"
_AREA_RTOL = 1e-9


def check_template(partition: Partition) -> None:
    """Raise ``ValueError`` naming ``random_partition`` unless the cells tile their bounding box.

    Parameters
    ----------
    partition : world.Partition
        The scenario's partition (at least two cells; their areas must sum to the box's area).
    """
    (x0, y0), (x1, y1) = partition.bounds
    box = (x1 - x0) * (y1 - y0)
    covered = float(partition.areas.sum())
    if partition.n_cells < 2 or not np.isclose(covered, box, rtol=_AREA_RTOL, atol=0.0):
        raise ValueError(
            f"random_partition: needs a partition of >= 2 cells that tile their bounding box "
            f"(a world.Partition.voronoi partition) to draw new Voronoi cells over it; this one has "
            f"{partition.n_cells} cells covering {covered:.6g} of the box's {box:.6g} m^2"
        )


def draw_partition(template: Partition, rng: np.random.Generator) -> Partition:
    """New Voronoi cells over the template's box, as many as the template's (module docstring).

    Parameters
    ----------
    template : world.Partition
        Passed by :func:`check_template`.
    rng : numpy.random.Generator
        The world's generator; one ``(n_w, 2)`` uniform draw.

    Returns
    -------
    world.Partition
        ``n_w`` cells tiling ``template.bounds``.
    """
    return draw_voronoi(template.n_cells, template.bounds, rng, LLOYD_ITERATIONS)


def row_centers(cell_centers: np.ndarray, n_robots: int) -> np.ndarray:
    """Each robot's cell centres, world-major, as ``sensors.SensorArray`` takes them per row.

    Parameters
    ----------
    cell_centers : (W, n_w, 2) float64
        Every world's cell centres.

    Returns
    -------
    (W n_r, n_w, 2) float64
        Row ``k n_r + i`` holds world ``k``'s centres.
    """
    return np.repeat(cell_centers, n_robots, axis=0)


def offset_bounds(template: Partition, arena) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of every cell offset ``centre - c`` for any cells tiling the template's box.

    Every centroid of a cell inside the box lies in the box, and ``c`` in the arena.

    Parameters
    ----------
    template : world.Partition
    arena : ((x_min, y_min), (x_max, y_max))
        The configuration space.

    Returns
    -------
    low, high : (n_w, 2) float64 each
    """
    box_lo, box_hi = (np.asarray(b, dtype=np.float64) for b in template.bounds)
    lo_xy, hi_xy = (np.asarray(b, dtype=np.float64) for b in arena)
    n = template.n_cells
    return np.tile(box_lo - hi_xy, (n, 1)), np.tile(box_hi - lo_xy, (n, 1))
