"""The environment's partition into cells and its ground-truth field.

The environment ``Q`` is split into ``n_cells`` closed cells ``W[m]`` (paper Sec. V-A, footnote 5):
hexagons indoor (Sec. V-B), Voronoi cells outdoor (Sec. V-C), or any polygons. Each cell has an
unknown state ``X[m]`` in ``0 .. n_values - 1``; the ground truth is static or flips with a
first-order Markov model.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import Voronoi

__all__ = ["Partition", "draw_voronoi", "sample_truth", "evolve_truth"]


def _polygon_area_centroid(poly: np.ndarray) -> tuple[float, np.ndarray]:
    """Signed-area-free area and centroid of a simple polygon (shoelace formula)."""
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum()
    if abs(area) < 1e-15:
        raise ValueError("polygons: a polygon has zero area")
    cx = ((x + xn) * cross).sum() / (6.0 * area)
    cy = ((y + yn) * cross).sum() / (6.0 * area)
    return abs(area), np.array([cx, cy])


class Partition:
    """A partition of the environment into polygonal cells.

    Parameters
    ----------
    polygons : sequence of (k_m, 2) float arrays
        The cells' vertices, in order (either orientation).

    Attributes
    ----------
    polygons : list of (k_m, 2) float64 arrays
    centers : (n_cells, 2) float64
        The cells' centroids (the sensor model measures distance to these).
    areas : (n_cells,) float64
    bounds : ((x_min, y_min), (x_max, y_max))
        The bounding box of all cells.
    """

    def __init__(self, polygons: Sequence[np.ndarray]):
        polys = [np.asarray(p, dtype=np.float64) for p in polygons]
        if len(polys) == 0:
            raise ValueError("polygons: need at least one cell")
        for p in polys:
            if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3:
                raise ValueError("polygons: each polygon must be a (k >= 3, 2) array of vertices")
            if not np.all(np.isfinite(p)):
                raise ValueError("polygons: vertices must be finite")
        areas, centers = zip(*(_polygon_area_centroid(p) for p in polys))
        self.polygons = polys
        for p in self.polygons:
            p.setflags(write=False)
        self.areas = np.array(areas)
        self.centers = np.array(centers)
        self.areas.setflags(write=False)
        self.centers.setflags(write=False)
        allv = np.concatenate(polys)
        self.bounds = (tuple(allv.min(axis=0).tolist()), tuple(allv.max(axis=0).tolist()))

    @property
    def n_cells(self) -> int:
        """Number of cells ``n_w``."""
        return len(self.polygons)

    def __repr__(self) -> str:
        return f"Partition(n_cells={self.n_cells}, bounds={self.bounds})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Partition) or other.n_cells != self.n_cells:
            return False
        return all(
            a.shape == b.shape and np.array_equal(a, b)
            for a, b in zip(self.polygons, other.polygons)
        )

    def __hash__(self) -> int:
        return hash((self.n_cells, self.centers.round(9).tobytes()))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_polygons(cls, polygons: Sequence[np.ndarray]) -> Partition:
        """Build a partition from explicit polygons (one (k, 2) vertex array per cell)."""
        return cls(polygons)

    @classmethod
    def hexagonal(
        cls,
        n_cols: int = 5,
        n_rows: int = 2,
        width: float = 2.0,
        origin: tuple[float, float] = (0.0, 0.0),
    ) -> Partition:
        """Pointy-top hexagons ``width`` metres across the flats, in offset rows.

        The indoor environment of Sec. V-B (10 cells 2 m wide, a strip about 10 m long) is
        ``hexagonal(5, 2, 2.0)``. Odd rows are shifted right by half a width.
        """
        if int(n_cols) < 1 or int(n_rows) < 1:
            raise ValueError("n_cols, n_rows: must be >= 1")
        if not width > 0:
            raise ValueError(f"width: must be > 0, got {width}")
        r = width / np.sqrt(3.0)  # circumradius
        angles = np.deg2rad(90.0 + 60.0 * np.arange(6))
        unit = np.stack([np.cos(angles), np.sin(angles)], axis=1) * r
        polys = []
        for row in range(int(n_rows)):
            for col in range(int(n_cols)):
                cx = origin[0] + width / 2 + col * width + (width / 2 if row % 2 else 0.0)
                cy = origin[1] + r + row * 1.5 * r
                polys.append(unit + [cx, cy])
        return cls(polys)

    @classmethod
    def voronoi(
        cls,
        n_cells: int,
        bounds: tuple[tuple[float, float], tuple[float, float]],
        seed: int = 0,
        lloyd_iterations: int = 0,
    ) -> Partition:
        """Bounded Voronoi cells of ``n_cells`` uniform random sites inside ``bounds``.

        The sites are mirrored across the four sides of the box, so every original site's Voronoi
        region is bounded and exactly clipped to the box. ``lloyd_iterations`` > 0 moves sites
        to their cells' centroids that many times (more regular cells).
        """
        if int(n_cells) < 2:
            raise ValueError(f"n_cells: must be >= 2, got {n_cells}")
        (x0, y0), (x1, y1) = bounds
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"bounds: need x_max > x_min and y_max > y_min, got {bounds}")
        return draw_voronoi(int(n_cells), bounds, np.random.default_rng(seed), int(lloyd_iterations))

    # ------------------------------------------------------------------ queries
    def locate(self, points: np.ndarray) -> np.ndarray:
        """Index of the cell containing each point, or -1 outside every cell.

        Parameters
        ----------
        points : (n, 2) float

        Returns
        -------
        (n,) int64
        """
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        out = np.full(len(pts), -1, dtype=np.int64)
        for m, poly in enumerate(self.polygons):
            inside = _points_in_polygon(pts, poly) & (out < 0)
            out[inside] = m
        return out


def _points_in_polygon(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd ray casting, vectorised over points and edges."""
    x, y = pts[:, 0:1], pts[:, 1:2]
    x1, y1 = poly[:, 0], poly[:, 1]
    x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
    straddle = (y1 > y) != (y2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xcross = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
    return (straddle & (x < xcross)).sum(axis=1) % 2 == 1


def _bounded_voronoi(sites: np.ndarray, box: tuple[float, float, float, float]) -> list:
    x0, y0, x1, y1 = box
    mirrored = [
        sites,
        np.column_stack([2 * x0 - sites[:, 0], sites[:, 1]]),
        np.column_stack([2 * x1 - sites[:, 0], sites[:, 1]]),
        np.column_stack([sites[:, 0], 2 * y0 - sites[:, 1]]),
        np.column_stack([sites[:, 0], 2 * y1 - sites[:, 1]]),
    ]
    vor = Voronoi(np.concatenate(mirrored))
    polys = []
    for k in range(len(sites)):
        region = vor.regions[vor.point_region[k]]
        verts = vor.vertices[region]
        verts = np.clip(verts, [x0, y0], [x1, y1])
        c = verts.mean(axis=0)
        order = np.argsort(np.arctan2(verts[:, 1] - c[1], verts[:, 0] - c[0]))
        polys.append(verts[order])
    return polys


def draw_voronoi(
    n_cells: int,
    bounds: tuple[tuple[float, float], tuple[float, float]],
    rng: np.random.Generator,
    lloyd_iterations: int = 0,
) -> Partition:
    """Bounded Voronoi cells of ``n_cells`` sites drawn uniformly in ``bounds`` from ``rng``.

    The one draw is ``rng.uniform((x_min, y_min), (x_max, y_max), size=(n_cells, 2))``; then
    ``lloyd_iterations`` moves of the sites to their cells' centroids (:meth:`Partition.voronoi`
    with ``rng = numpy.random.default_rng(seed)``). The cells tile the box exactly.
    """
    (x0, y0), (x1, y1) = bounds
    sites = rng.uniform([x0, y0], [x1, y1], size=(n_cells, 2))
    for _ in range(lloyd_iterations + 1):
        polys = _bounded_voronoi(sites, (x0, y0, x1, y1))
        part = Partition(polys)
        sites = part.centers.copy()
    return part


def sample_truth(n_cells: int, n_values: int, rng: np.random.Generator) -> np.ndarray:
    """Draw a ground truth uniformly: ``(n_cells,) int8`` values in ``0 .. n_values - 1``."""
    return rng.integers(0, n_values, size=n_cells).astype(np.int8)


def evolve_truth(
    truth: np.ndarray, flip_probability: float, n_values: int, rng: np.random.Generator
) -> np.ndarray:
    """One Markov step of the ground truth: each cell changes with ``flip_probability``.

    A changing cell takes one of the other ``n_values - 1`` values uniformly (the same form as the
    robots' transition model, Sec. V-A). Returns a fresh ``(n_cells,) int8`` array.
    """
    if flip_probability <= 0.0:
        return truth.copy()
    flip = rng.random(truth.shape) < flip_probability
    shift = rng.integers(1, n_values, size=truth.shape)
    return np.where(flip, (truth + shift) % n_values, truth).astype(np.int8)
