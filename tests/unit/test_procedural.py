"""Tests of ``Scenario.random_partition`` (procedural.py): new Voronoi cells at every reset.

The seeding oracle (world k of a vector env equals the single env reset with seed s + k, and the
single env equals tests/reference_env.py) runs with the option in tests/test_vector_env.py.
"""

import numpy as np
import pytest

from infogather_env import infogather_v0, procedural, scenarios, sensors
from infogather_env.world import Partition
from tests.configs import TINY

PROCEDURAL = {"scenario": "outdoor", "random_partition": True, **TINY}
BOX = ((0.0, 0.0), (150.0, 150.0))


def cell_offsets(obs, layout):
    """``(..., n_w, 2)`` cell offsets of observations ``(..., obs_dim)``."""
    return obs[..., layout["cell_offsets"]].reshape(*obs.shape[:-1], -1, 2)


def test_a_drawn_partition_is_the_voronoi_construction_of_the_generators_sites():
    """One (n_w, 2) uniform draw, then one Lloyd move: Partition.voronoi with that generator."""
    template = scenarios.get("outdoor").partition
    drawn = procedural.draw_partition(template, np.random.default_rng(77))
    assert drawn == Partition.voronoi(58, BOX, seed=77, lloyd_iterations=1)
    assert drawn.n_cells == template.n_cells and drawn.bounds == template.bounds
    np.testing.assert_allclose(drawn.areas.sum(), 150.0 * 150.0, rtol=1e-12)
    assert drawn != template


def test_the_preset_partition_is_unchanged_by_the_shared_construction():
    """Partition.voronoi(seed) draws through world.draw_voronoi: the outdoor cells of before."""
    rng = np.random.default_rng(2012)
    sites = rng.uniform([0.0, 0.0], [150.0, 150.0], size=(58, 2))
    from infogather_env.world import _bounded_voronoi

    for _ in range(2):
        part = Partition(_bounded_voronoi(sites, (0.0, 0.0, 150.0, 150.0)))
        sites = part.centers.copy()
    assert scenarios.get("outdoor").partition == part


def test_geometry_is_new_at_every_reset_and_in_every_world():
    venv = infogather_v0.vector_env(3, max_cycles=4, **PROCEDURAL)
    obs, _ = venv.reset(seed=11)
    state = venv._state
    first = state.cell_centers.copy()
    assert first.shape == (3, 58, 2)
    for k in range(3):
        np.testing.assert_array_equal(first[k], state.partitions[k].centers)
        assert not any(np.allclose(first[k], first[j]) for j in range(3) if j != k)
    # what the robots see: centre - position, per world (the observation's float32)
    expected = first[:, None] - state.positions[:, :, None]
    np.testing.assert_array_equal(cell_offsets(obs, venv.layout), expected.astype(np.float32))
    for _ in range(4):  # the autoreset of every world draws new cells
        venv.step(np.zeros((3, 5, 2)))
    assert not np.allclose(state.cell_centers, first)
    venv.reset(seed=11)
    np.testing.assert_array_equal(venv._state.cell_centers, first)  # same seed, same cells


def test_same_seed_same_cells_and_trajectory_other_seed_other_cells():
    runs = []
    for seed in (5, 5, 6):
        env = infogather_v0.parallel_env(max_cycles=8, **PROCEDURAL)
        obs, _ = env.reset(seed=seed)
        trace = [np.stack(list(obs.values()))]
        for t in range(6):
            out = env.step({a: np.full(2, 0.5 * np.cos(t + i)) for i, a in enumerate(env.agents)})
            trace.append(np.stack(list(out[0].values())))
        runs.append((env._state.cell_centers[0].copy(), np.stack(trace), env.truth.copy()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert not np.allclose(runs[0][0], runs[2][0])


def test_the_sensors_measure_distance_to_their_worlds_own_centres():
    """Per-row centres (W n_r, n_w, 2) give each robot's q of its own world's cells, eq. (22)."""
    venv = infogather_v0.vector_env(2, **PROCEDURAL)
    venv.reset(seed=3)
    st, sc = venv._state, venv.scenario
    pos = st.positions.reshape(-1, 2)
    q, dq = st.sensors.accuracy_and_gradient(pos)
    for k in range(2):
        rows = slice(k * 5, (k + 1) * 5)
        q_k, dq_k = sensors.accuracy_and_gradient(
            pos[rows], st.partitions[k].centers, st.sensors.radii[rows],
            st.sensors.max_accuracy[rows], sc.min_accuracy, sc.sensor_profile)
        np.testing.assert_array_equal(q[rows], q_k)
        np.testing.assert_array_equal(dq[rows], dq_k)
    # a robot on a cell centre, exactly: q = p_max there (quadratic profile, g(0) = 1)
    sub = st.sensors.subset(np.array([7]))
    at_centre = st.partitions[1].centers[4][None]
    assert sub.accuracy(at_centre)[0, 4] == st.sensors.max_accuracy[7]
    assert sub.in_reach(at_centre)[0, 4]


def test_observations_stay_inside_the_observation_space_over_episodes():
    venv = infogather_v0.vector_env(4, max_cycles=15, **PROCEDURAL)
    env = infogather_v0.parallel_env(max_cycles=15, **PROCEDURAL)
    box = env.observation_space(env.possible_agents[0])
    lay = venv.layout
    off_low = cell_offsets(box.low, lay)
    np.testing.assert_array_equal(off_low, np.tile(np.subtract(BOX[0], venv.scenario.bounds[1]), (58, 1)))
    obs, _ = venv.reset(seed=0)
    rng = np.random.default_rng(1)
    seen = [obs]
    for _ in range(30):  # two episodes each (autoreset)
        obs = venv.step(rng.uniform(-1, 1, (4, 5, 2)))[0]
        seen.append(obs)
    seen = np.concatenate(seen).reshape(-1, box.shape[0])
    assert np.all(seen >= box.low) and np.all(seen <= box.high)


@pytest.mark.parametrize(
    "overrides, words",
    [({"scenario": "indoor"}, "tile their bounding box"),
     ({"scenario": "outdoor", "start": "point"}, "'point'"),
     ({"scenario": "swarm100_spread"}, "tile their bounding box")],
    ids=["hexagons", "point-start", "swarm-hexagons"],
)
def test_a_partition_or_start_it_cannot_redraw_is_refused_naming_the_field(overrides, words):
    name = overrides.pop("scenario")
    with pytest.raises(ValueError, match="random_partition") as err:
        scenarios.get(name, random_partition=True, **overrides)
    assert words in str(err.value)
    with pytest.raises(ValueError, match="random_partition"):
        infogather_v0.parallel_env(scenario=name, random_partition=True, **overrides)


def test_rendering_draws_the_episodes_cells():
    pytest.importorskip("pygame")
    env = infogather_v0.parallel_env(render_mode="rgb_array", **PROCEDURAL)
    env.reset(seed=0)
    first = env.render()
    np.testing.assert_array_equal(env._renderer.polygons[3], env._state.partitions[0].polygons[3])
    env.reset(seed=1)
    second = env.render()
    np.testing.assert_array_equal(env._renderer.polygons[3], env._state.partitions[0].polygons[3])
    assert first.shape == second.shape and np.any(first != second)
    env.close()


def test_the_option_survives_the_canonical_serialisation():
    """The template is judged by its geometry (cells tiling the box), so a scenario written as
    polygons (EnvSpec, policy files, sweep keys) reads back with the option."""
    from infogather_env import serialize

    sc = scenarios.get("outdoor", random_partition=True)
    back = serialize.scenario_from_dict(serialize.scenario_to_dict(sc))
    assert back == sc and back.random_partition
