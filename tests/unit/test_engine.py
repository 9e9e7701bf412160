"""Tests of infogather_env.engine: per-world random streams, the batched step against the single env."""

import numpy as np
import pytest
from gymnasium.utils import seeding

from infogather_env import _engine_phases, belief, engine, infogather_v0
from infogather_env.env import observation_layout
from infogather_env.scenarios import get
from tests.configs import SMALL


# ------------------------------------------------------------------ WorldStreams
def generators(seeds):
    return [seeding.np_random(s)[0] for s in seeds]


def test_world_streams_draw_each_worlds_rows_from_its_own_generator():
    row_world = np.array([0, 0, 0, 2, 2])  # world 1 has no rows: its generator is not touched
    streams = engine.WorldStreams(generators([5, 6, 7]), row_world)
    u = streams.random((5, 4))
    k = streams.integers(1, 3, size=(5, 2, 3))
    ref = generators([5, 6, 7])
    np.testing.assert_array_equal(u[:3], ref[0].random((3, 4)))
    np.testing.assert_array_equal(u[3:], ref[2].random((2, 4)))
    np.testing.assert_array_equal(k[:3], ref[0].integers(1, 3, size=(3, 2, 3)))
    np.testing.assert_array_equal(k[3:], ref[2].integers(1, 3, size=(2, 2, 3)))
    assert streams._rngs[1].random() == ref[1].random()


def test_world_streams_subset_and_shared():
    streams = engine.WorldStreams(generators([1, 2]), np.array([0, 0, 1, 1, 1]))
    ref = generators([1, 2])
    sub = streams.subset(np.array([1, 3, 4]))  # one row of world 0, two of world 1
    expected = np.concatenate([ref[0].random((1, 1)), ref[1].random((2, 1))])
    np.testing.assert_array_equal(sub.random((3, 1)), expected)
    shared = streams.shared().random((5, 6))  # common random numbers: one row per world
    a, b = ref[0].random((1, 6)), ref[1].random((1, 6))
    np.testing.assert_array_equal(shared, np.concatenate([a, a, b, b, b]))
    with pytest.raises(ValueError, match="rows"):
        streams.random((4, 2))


@pytest.mark.parametrize("shared", [False, True])
def test_world_streams_on_worker_threads_draw_the_same_numbers(shared):
    """A large draw split over a DrawPool's threads equals the same draw on the calling thread."""
    import copy

    from infogather_env import streams as streams_module

    row_world = np.repeat(np.arange(7), [3, 0, 5, 1, 4, 4, 2])  # world 1 has no rows
    width = streams_module.THREADED_MIN_NUMBERS // len(row_world) + 1  # large enough for the pool
    pool = streams_module.DrawPool(workers=3)
    threaded = engine.WorldStreams(generators(range(7)), row_world, shared, pool=pool)
    plain = engine.WorldStreams(generators(range(7)), row_world, shared)
    for _ in range(2):  # the generators advance alike
        np.testing.assert_array_equal(threaded.random((len(row_world), width)),
                                      plain.random((len(row_world), width)))
    assert pool.workers == 3 and pool._executor is not None  # the draws went through the pool
    copied = copy.deepcopy(pool)
    assert copied._executor is None and copied.executor() is not None
    with pytest.raises(ValueError, match="workers"):
        streams_module.DrawPool(workers=0)


def test_shared_state_draws_of_all_worlds_are_each_worlds_own():
    """The batched leaders' draws equal estimators.shared_state_draws world by world."""
    from infogather_env import estimators

    rng = np.random.default_rng(0)
    w, nr, nx, nw, ny = 3, 6, 7, 4, 5
    states = rng.integers(0, 2, (w, nr, nx, nw)).astype(np.int8)
    log_weights = np.log(rng.dirichlet(np.ones(nx), (w, nr)))
    # world 0: {0, 4} {1} {2, 3, 5}; world 1: robot 3 out of the network, {0..2} {4, 5}
    adjacency = np.zeros((w, nr, nr), dtype=np.int8)
    for k, i, j in [(0, 0, 4), (0, 2, 3), (0, 3, 5), (1, 0, 1), (1, 1, 2), (1, 4, 5), (2, 0, 5)]:
        adjacency[k, i, j] = adjacency[k, j, i] = 1
    chosen = np.ones((w, nr), dtype=bool)
    chosen[1, 3] = False
    flat = np.flatnonzero(chosen.ravel())
    streams = engine.WorldStreams(generators([3, 4, 5]), flat // nr)
    source, u_row, u_index = _engine_phases._shared_state_draws(adjacency, flat, ny, streams)
    # the sampling kernel's index draws from each robot's leader (its readings left out here)
    sub_states, sub_lw = states.reshape(-1, nx, nw)[flat], log_weights.reshape(-1, nx)[flat]
    n = len(flat)
    index, _, _ = belief.observation_samples(
        sub_states, sub_lw, np.full((n, nw), 0.5), 2, u_index, np.zeros((n, ny, nw)), None,
        source, u_row, log_belief=False,
    )
    got = sub_states[source[:, None], index]
    ref = generators([3, 4, 5])
    want = [
        estimators.shared_state_draws(
            states[k][chosen[k]], log_weights[k][chosen[k]],
            adjacency[k][np.ix_(chosen[k], chosen[k])], ny, ref[k],
        )
        for k in range(w)
    ]
    np.testing.assert_array_equal(got, np.concatenate(want))


def test_observation_layout_is_the_single_envs():
    for nw, v in ((10, 2), (58, 3)):
        assert engine.observation_layout(nw, v) == observation_layout(nw, v)


# ------------------------------------------------------------------ the batched step
def run_singles(seeds, actions, **kw):
    """Single envs seeded ``seeds``, stepped with ``actions[t, k]``: their internals per step."""
    out = []
    for k, seed in enumerate(seeds):
        env = infogather_v0.parallel_env(**kw)
        obs, _ = env.reset(seed=int(seed))
        rewards = {}
        trace = []
        for a in [*actions[:, k], None]:
            inner = (env.truth.copy(), env.states.copy(), env.log_weights.copy(), env.positions.copy())
            trace.append((*inner, obs, rewards))
            if a is not None:
                obs, rewards, *_ = env.step({agent: a[env._index[agent]] for agent in env.agents})
        out.append(trace)
    return out


def make_engine(n_worlds, max_cycles=200, failures=None, **kw):
    sc = get(kw.pop("scenario", "indoor"), **kw)
    fail = np.zeros(sc.n_robots, dtype=np.int64)
    for i, k in (failures or {}).items():
        fail[i] = k
    config = engine.EngineConfig(sc, n_worlds=n_worlds, max_cycles=max_cycles, fail_step=fail)
    return config, engine.make_state(config)


def internals(state, k):
    return state.truth[k], state.states[k], state.log_weights[k], state.positions[k]


def assert_same_world(config, state, k, ref, rewards=None):
    """World ``k`` of the engine equals the single env's step ``ref`` (internals, obs, rewards)."""
    truth, states, lw, pos = internals(state, k)
    np.testing.assert_array_equal(truth, ref[0])
    np.testing.assert_array_equal(states, ref[1])  # every sample drawn alike
    np.testing.assert_allclose(lw, ref[2], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(pos, ref[3], rtol=0, atol=1e-12)
    obs = engine.observations(config, state)[k]
    for agent, o in ref[4].items():
        i = int(agent.split("_")[1])
        np.testing.assert_allclose(obs[i], o, rtol=1e-6, atol=1e-6)  # float32 rounding
        if rewards is not None:
            np.testing.assert_allclose(rewards[k, i], ref[5][agent], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    "kw",
    [
        {"scenario": "indoor"},
        {"scenario": "indoor", "truth_flip_probability": 0.05, "n_values": 3, "min_accuracy": 1 / 3},
        {"scenario": "swarm100", "n_robots": 12, "n_consensus_rounds": 10},
    ],
)
@pytest.mark.parametrize("n_worlds", [1, 3])
def test_each_world_is_the_single_env_with_its_seed(kw, n_worlds):
    steps, seed = 25, 11
    config, state = make_engine(n_worlds, **kw, **SMALL)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, n_worlds, config.scenario.n_robots, 2))
    engine.reset_worlds(config, state, np.ones(n_worlds, dtype=bool), seed + np.arange(n_worlds))
    singles = run_singles(seed + np.arange(n_worlds), actions, **kw, **SMALL)
    rewards = None
    for t in range(steps + 1):
        for k in range(n_worlds):
            assert_same_world(config, state, k, singles[k][t], rewards)
        if t < steps:
            state, out = engine.step(config, state, actions[t])
            rewards = out.rewards


@pytest.mark.parametrize(
    "kw",
    [{}, {"resample_sensors": True, "release_interval": 1, "sampled_estimator": "shared_draws"}],
    ids=["default", "resample-release-shared"],
)
def test_resetting_some_worlds_leaves_the_others_untouched(kw):
    """World 1 restarts (its sensors redrawn, its release schedule from step 0 again) while
    the others keep their sensors, schedules and generators."""
    n_worlds, seed = 3, 4
    kw = {**kw, **SMALL}
    actions = np.random.default_rng(1).uniform(-1, 1, (12, n_worlds, 5, 2))
    config, state = make_engine(n_worlds, **kw)
    _, plain = make_engine(n_worlds, **kw)
    every = np.ones(n_worlds, dtype=bool)
    engine.reset_worlds(config, state, every, seed + np.arange(n_worlds))
    engine.reset_worlds(config, plain, every, seed + np.arange(n_worlds))
    for t in range(5):
        engine.step(config, state, actions[t])
        engine.step(config, plain, actions[t])
    # world 1 starts over with seed 99 while worlds 0 and 2 carry on
    engine.reset_worlds(config, state, np.array([False, True, False]), [99])
    single = run_singles([99], actions[5:, 1:2], **kw)[0]
    rewards = None
    for t in range(5, 12):
        for k in (0, 2):
            for a, b in zip(internals(state, k), internals(plain, k)):
                np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(
                engine.observations(config, state)[k], engine.observations(config, plain)[k]
            )
        assert_same_world(config, state, 1, single[t - 5], rewards)
        np.testing.assert_array_equal(state.num_steps, [t, t - 5, t])
        state, out = engine.step(config, state, actions[t])
        _, ref = engine.step(config, plain, actions[t])
        rewards = out.rewards
        np.testing.assert_array_equal(rewards[[0, 2]], ref.rewards[[0, 2]])


def test_outputs_follow_the_timeline():
    config, state = make_engine(2, max_cycles=4, failures={1: 2}, **SMALL)
    engine.reset_worlds(config, state, np.ones(2, dtype=bool), [0, 1])
    u0 = state.utility_k.copy()
    np.testing.assert_array_equal(state.utility_bits, u0)  # before any move, U at c_0
    for t in range(1, 5):
        state, out = engine.step(config, state, np.zeros((2, 5, 2)))
        assert out.terminated[:, 1].all() == (t == 2)
        assert out.live[:, 1].all() == (t <= 2)
        np.testing.assert_array_equal(out.truncated, [t >= 4] * 2)
        assert np.all(out.rewards[~out.live] == 0.0)
        np.testing.assert_allclose(out.rewards[out.live], state.utility_bits[out.live])
        # the failed robot leaves the network: no links, no beta, no field row
        if t >= 2:
            assert state.adjacency[:, 1].sum() == 0 and state.adjacency[:, :, 1].sum() == 0
            assert np.all(state.beta[:, 1] == 0) and np.all(state.field_index[:, 1] == -1)
    assert state.num_steps.tolist() == [4, 4]
    obs = engine.observations(config, state)
    assert obs.shape == (2, 5, config.obs_dim) and obs.dtype == np.float32
    assert engine.global_state(config, state).shape == (2, config.state_dim)


def test_a_world_without_robots_keeps_stepping():
    config, state = make_engine(2, failures={i: 1 for i in range(5)}, **SMALL)
    engine.reset_worlds(config, state, np.ones(2, dtype=bool), [0, 1])
    state, out = engine.step(config, state, np.ones((2, 5, 2)))
    assert out.terminated.all() and not state.active.any() and state.field is None
    before = state.positions.copy()
    state, out = engine.step(config, state, np.ones((2, 5, 2)))
    assert not out.live.any() and np.all(out.rewards == 0)
    np.testing.assert_array_equal(state.positions, before)


def test_config_validation():
    sc = get("indoor")
    with pytest.raises(ValueError, match="n_worlds"):
        engine.EngineConfig(sc, n_worlds=0)
    with pytest.raises(ValueError, match="reward"):
        engine.EngineConfig(sc, reward="bits")
    with pytest.raises(ValueError, match="fail_step"):
        engine.EngineConfig(sc, fail_step=np.zeros(3))
    config = engine.EngineConfig(sc, n_worlds=2)
    with pytest.raises(ValueError, match="seeds"):
        engine.reset_worlds(config, engine.make_state(config), np.ones(2, dtype=bool), [1])


@pytest.mark.parametrize(
    "kw", [{}, {"sampled_estimator": "shared_draws", "n_values": 3, "min_accuracy": 1 / 3}],
    ids=["default", "shared-draws-V3"],
)
def test_draws_on_worker_threads_give_the_same_worlds(kw):
    """Engines whose large per-world draws run on a DrawPool's threads step bit for bit alike."""
    from infogather_env.streams import THREADED_MIN_NUMBERS, DrawPool

    n_worlds, kw = 20, {**kw, "n_state_samples": 70, "n_obs_samples": 70}
    config, threaded = make_engine(n_worlds, **kw)
    _, plain = make_engine(n_worlds, **kw)
    sc = config.scenario
    assert n_worlds * sc.n_robots * sc.n_obs_samples * sc.n_cells >= THREADED_MIN_NUMBERS
    threaded.draw_pool, plain.draw_pool = DrawPool(workers=2), None
    every = np.ones(n_worlds, dtype=bool)
    for state in (threaded, plain):
        engine.reset_worlds(config, state, every, 5 + np.arange(n_worlds))
    actions = np.random.default_rng(2).uniform(-1, 1, (6, n_worlds, sc.n_robots, 2))
    for a in actions:
        _, out_t = engine.step(config, threaded, a)
        _, out_p = engine.step(config, plain, a)
        np.testing.assert_array_equal(out_t.rewards, out_p.rewards)
        for x, y in zip(internals(threaded, slice(None)), internals(plain, slice(None))):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(threaded.utility_k, plain.utility_k)
    assert threaded.draw_pool._executor is not None  # the draws went through the pool


def test_draws_in_a_forked_child_start_threads_of_their_own():
    """A child forked while the pool's threads run (they do not survive the fork) makes new ones."""
    import multiprocessing
    import queue

    from infogather_env.streams import THREADED_MIN_NUMBERS, DrawPool

    if "fork" not in multiprocessing.get_all_start_methods():
        pytest.skip("needs fork")
    ctx = multiprocessing.get_context("fork")
    rows = np.repeat(np.arange(4), 5)
    shape = (len(rows), THREADED_MIN_NUMBERS // len(rows) + 1)
    pool = DrawPool(workers=2)
    threaded = engine.WorldStreams(generators(range(4)), rows, pool=pool)
    threaded.random(shape)  # the parent's threads are started
    results = ctx.Queue()
    child = ctx.Process(target=lambda: results.put(threaded.random(shape)))
    child.start()
    try:
        got = results.get(timeout=60)
    except queue.Empty:
        got = None
    finally:
        child.join(10)
        if child.is_alive():
            child.terminate()
    plain = engine.WorldStreams(generators(range(4)), rows)
    plain.random(shape)
    assert got is not None, "the child's draw never finished"
    np.testing.assert_array_equal(got, plain.random(shape))


def test_public_phases_check_their_arguments_and_are_the_steps_own():
    """``observed_update`` and ``sampled_consensus`` refuse bad rows before any change, and a
    step's parts run through them give the step's beliefs and field (bit for bit)."""
    import copy

    config, state = make_engine(2, **SMALL)
    engine.reset_worlds(config, state, np.ones(2, dtype=bool), [3, 4])
    flat = np.flatnonzero((state.active & state.released).ravel())
    before = copy.deepcopy(state)
    for bad in (flat[::-1], np.array([0.5]), np.array([-1]), np.array([[0]])):
        with pytest.raises(ValueError, match="flat"):
            engine.observed_update(config, state, bad)
    with pytest.raises(ValueError, match="worlds"):
        engine.sampled_consensus(config, state, np.ones(3, dtype=bool))
    np.testing.assert_array_equal(state.states, before.states)
    assert state.rngs[0].random() == before.rngs[0].random()
    # a step with zero velocities: nothing moves, so its observed update is the public call's
    by_step = copy.deepcopy(before)
    engine.step(config, by_step, np.zeros((2, 5, 2)))
    by_parts = copy.deepcopy(before)
    engine.observed_update(config, by_parts, flat)
    np.testing.assert_array_equal(by_parts.states, by_step.states)
    np.testing.assert_array_equal(by_parts.log_weights, by_step.log_weights)
    # the sampled consensus of world 0 only: world 1's generator, exponents and utility stay
    generator_1 = by_parts.rngs[1].bit_generator.state
    engine.sampled_consensus(config, by_parts, np.array([True, False]))
    assert by_parts.rngs[1].bit_generator.state == generator_1
    np.testing.assert_array_equal(by_parts.utility_k[1], before.utility_k[1])
    np.testing.assert_array_equal(by_parts.beta[1], before.beta[1])
    assert not np.array_equal(by_parts.utility_k[0], before.utility_k[0])
