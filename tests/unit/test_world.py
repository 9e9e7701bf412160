import numpy as np
import pytest

from infogather_env.world import Partition, evolve_truth, sample_truth


def test_hexagonal_indoor_strip():
    p = Partition.hexagonal(5, 2, 2.0)
    assert p.n_cells == 10
    np.testing.assert_allclose(p.areas, np.sqrt(3) / 2 * 2.0**2)  # hexagon of width w
    (x0, y0), (x1, y1) = p.bounds
    assert 10.0 <= x1 - x0 <= 11.0 + 1e-9  # "the 10 m long environment"
    np.testing.assert_array_equal(p.locate(p.centers), np.arange(10))
    # neighbouring centres are one width apart
    d = np.linalg.norm(p.centers[:, None] - p.centers[None], axis=-1)
    assert np.sort(d, axis=1)[:, 1].min() == pytest.approx(2.0)


def test_voronoi_bounded_partition():
    box = ((0.0, 0.0), (150.0, 150.0))
    p = Partition.voronoi(58, box, seed=3)
    assert p.n_cells == 58
    assert p.areas.sum() == pytest.approx(150.0 * 150.0, rel=1e-9)
    assert np.all(p.areas > 0)
    np.testing.assert_array_equal(p.locate(p.centers), np.arange(58))
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 150, size=(2000, 2))
    assert np.all(p.locate(pts) >= 0)  # the cells cover the box
    assert np.all(p.locate(np.array([[-1.0, 5.0], [151.0, 5.0]])) == -1)
    assert Partition.voronoi(58, box, seed=3) == p


def test_from_polygons_and_errors():
    sq = [np.array([[0, 0], [1, 0], [1, 1], [0, 1]]), np.array([[1, 0], [3, 0], [3, 1], [1, 1]])]
    p = Partition.from_polygons(sq)
    np.testing.assert_allclose(p.centers, [[0.5, 0.5], [2.0, 0.5]])
    np.testing.assert_allclose(p.areas, [1.0, 2.0])
    with pytest.raises(ValueError, match="polygons"):
        Partition.from_polygons([np.array([[0, 0], [1, 1]])])
    with pytest.raises(ValueError, match="n_cells"):
        Partition.voronoi(1, ((0, 0), (1, 1)))
    with pytest.raises(ValueError, match="bounds"):
        Partition.voronoi(5, ((0, 0), (0, 1)))


def test_truth_static_and_markov():
    rng = np.random.default_rng(0)
    t = sample_truth(10_000, 3, rng)
    assert set(np.unique(t)) == {0, 1, 2}
    assert np.array_equal(evolve_truth(t, 0.0, 3, rng), t)
    t2 = evolve_truth(t, 0.2, 3, rng)
    assert (t2 != t).mean() == pytest.approx(0.2, abs=0.02)
