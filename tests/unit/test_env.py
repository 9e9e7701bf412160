"""Tests of infogather_env.env: the step timeline, determinism, input checks, spaces,
observations, physics, failures, rewards and the utility API."""

import copy
import pickle

import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence

from baselines import RandomPolicy
from infogather_env import InfoGatherEnv, infogather_v0, observation_layout, scenarios

F32 = 1e-5  # float32 round-off on O(1) numbers
# explicit, well separated indoor starts (more than comm_radius = 3 m and safety apart)
SPREAD_INDOOR = ((0.5, -1.0), (4.0, -1.0), (7.5, -1.0), (11.0, -1.0), (5.5, 5.5))


def rollout(env, seed, n_steps, policy_seed=0):
    """Reset with ``seed`` and step with a seeded RandomPolicy; everything returned, per step."""
    policy = RandomPolicy(env, seed=policy_seed)
    obs, infos = env.reset(seed=seed)
    record = {"reset": (obs, infos), "steps": [], "positions": [env.unwrapped.positions.copy()],
              "states": [env.state()]}
    for _ in range(n_steps):
        actions = policy.actions(obs)
        out = env.step(actions)
        obs = out[0]
        record["steps"].append((actions, *out))
        record["positions"].append(env.unwrapped.positions.copy())
        record["states"].append(env.state())
        if not env.agents:
            break
    return record


def random_actions(env, rng):
    """Uniform actions for the live agents."""
    return {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}


def assert_same_step(out1, out2):
    """Two ``step`` results are identical (observations, rewards, flags, infos)."""
    for k, (x, y) in enumerate(zip(out1, out2)):
        assert data_equivalence(x, y), f"step output {k} differs"


# ------------------------------------------------------------------ determinism / seeding
def test_same_seed_same_trajectory(make_env):
    env1, env2 = make_env(max_cycles=20), make_env(max_cycles=20)
    run1, run2 = rollout(env1, seed=7, n_steps=15), rollout(env2, seed=7, n_steps=15)
    assert len(run1["steps"]) == len(run2["steps"]) == 15
    assert data_equivalence(run1["reset"], run2["reset"])
    for k, (s1, s2) in enumerate(zip(run1["steps"], run2["steps"])):
        actions1, obs1, rew1, term1, trunc1, info1 = s1
        actions2, obs2, rew2, term2, trunc2, info2 = s2
        assert data_equivalence(actions1, actions2), k
        assert set(obs1) == set(obs2) == set(env1.possible_agents)
        for a in obs1:
            np.testing.assert_array_equal(obs1[a], obs2[a], err_msg=f"step {k} {a}")
            assert rew1[a] == rew2[a], (k, a)
            np.testing.assert_array_equal(info1[a]["position"], info2[a]["position"])
            assert info1[a]["entropy_bits"] == info2[a]["entropy_bits"], (k, a)
            assert info1[a]["utility_bits"] == info2[a]["utility_bits"], (k, a)
        assert term1 == term2 and trunc1 == trunc2
        assert data_equivalence(info1, info2), k
        np.testing.assert_array_equal(run1["positions"][k + 1], run2["positions"][k + 1])
    # the global state (ground truth, every belief) too, from the reset on
    for k, (x1, x2) in enumerate(zip(run1["states"], run2["states"])):
        np.testing.assert_array_equal(x1, x2, err_msg=f"state after step {k}")
    # the whole record, with gymnasium's checker
    assert data_equivalence(run1["steps"], run2["steps"])


def test_different_seed_differs(make_env):
    env1, env2 = make_env(max_cycles=20), make_env(max_cycles=20)
    run1, run2 = rollout(env1, seed=7, n_steps=15), rollout(env2, seed=8, n_steps=15)
    # same policy stream, so the actions match; the world (truth, samples, observations) differs
    assert not data_equivalence(run1["reset"], run2["reset"])
    assert not data_equivalence(run1["steps"], run2["steps"])
    entropies = [
        [s[5][a]["entropy_bits"] for a in s[5]] for s in (run1["steps"][-1], run2["steps"][-1])
    ]
    assert entropies[0] != entropies[1]


def test_reset_seed_reproducible_and_unseeded_reset_continues(make_env):
    env = make_env()
    obs_a, info_a = env.reset(seed=5)
    env.step(random_actions(env, np.random.default_rng(0)))
    obs_b, info_b = env.reset(seed=5)
    assert data_equivalence(obs_a, obs_b) and data_equivalence(info_a, info_b)
    obs_c, _ = env.reset()  # continues the seeded stream: a different episode
    assert not data_equivalence(obs_a, obs_c)
    # ... and the continuation itself is reproducible
    env2 = make_env()
    env2.reset(seed=5)
    obs_d, _ = env2.reset()
    assert data_equivalence(obs_c, obs_d)


def test_unseeded_envs_differ(make_env):
    obs1, _ = make_env().reset()
    obs2, _ = make_env().reset()
    assert not data_equivalence(obs1, obs2)


# ------------------------------------------------------------------ pickling / copying
def test_pickle_round_trip_fresh_env(make_env):
    env = make_env(max_cycles=9, reward="entropy_drop", failures={"robot_1": 3})
    clone = pickle.loads(pickle.dumps(env))
    assert isinstance(clone, InfoGatherEnv)
    assert clone.scenario == env.scenario
    assert clone.max_cycles == 9 and clone.reward_mode == "entropy_drop"
    assert data_equivalence(clone.reset(seed=4), env.reset(seed=4))
    rng1, rng2 = np.random.default_rng(1), np.random.default_rng(1)
    for _ in range(5):
        assert_same_step(env.step(random_actions(env, rng1)), clone.step(random_actions(clone, rng2)))


def test_pickle_after_reset_is_a_fresh_env(make_env):
    """Pickling goes through EzPickle: the constructor arguments are kept, the episode is not.

    A pickled copy made mid-episode is therefore a fresh environment; a later reset(seed) on it
    reproduces the original's reset(seed) exactly. (``copy.deepcopy`` copies the episode itself:
    tests/properties/test_bad_input.py checks that both copies then continue identically.)
    """
    env = make_env(max_cycles=20)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(3):
        env.step(random_actions(env, rng))
    clone = pickle.loads(pickle.dumps(env))
    assert clone.agents == []
    with pytest.raises(RuntimeError):
        clone.state()
    assert data_equivalence(clone.reset(seed=9), env.reset(seed=9))


# ------------------------------------------------------------------ bad actions
GOOD = np.array([0.3, -0.2], dtype=np.float32)

BAD_ACTIONS = [
    # (id, actions, words the message must contain (lower case, any of each tuple))
    ("nan", {"robot_0": GOOD, "robot_1": np.array([np.nan, 0.0])}, ["robot_1", ("finite", "nan")]),
    ("inf", {"robot_0": GOOD, "robot_1": np.array([0.0, np.inf])}, ["robot_1", ("finite", "inf")]),
    ("neg_inf", {"robot_3": [-np.inf, 0.0]}, ["robot_3", ("finite", "inf")]),
    ("shape_3", {"robot_0": GOOD, "robot_2": np.zeros(3)}, ["robot_2", ("shape",)]),
    ("shape_1x2", {"robot_2": np.zeros((1, 2))}, ["robot_2", ("shape",)]),
    ("scalar", {"robot_0": GOOD, "robot_1": 0.5}, ["robot_1", ("shape",)]),
    ("string", {"robot_0": GOOD, "robot_4": "up"}, ["robot_4", ("numeric", "number", "float")]),
    ("none", {"robot_4": None}, ["robot_4"]),
    ("complex", {"robot_1": [1j, 0.0]}, ["robot_1"]),
    ("unknown_agent", {"robot_0": GOOD, "robot_99": GOOD}, ["robot_99", ("unknown",)]),
    ("not_a_dict", [GOOD] * 5, [("dict",)]),
    ("array_not_a_dict", np.zeros((5, 2)), [("dict",)]),
]


def internals(env):
    """Copies of everything a step changes: positions, beliefs, truth, RNG, counters."""
    u = env.unwrapped
    return {
        "positions": u.positions.copy(),
        "states": u.states.copy(),
        "log_weights": u.log_weights.copy(),
        "truth": u.truth.copy(),
        "rng": copy.deepcopy(u.np_random.bit_generator.state),
        "num_steps": u.num_steps,
        "agents": list(u.agents),
        "beta": u.beta.copy(),
        "adjacency": u.adjacency.copy(),
    }


@pytest.mark.parametrize(
    "actions, words", [c[1:] for c in BAD_ACTIONS], ids=[c[0] for c in BAD_ACTIONS]
)
def test_bad_action_raises_before_any_change(make_env, actions, words):
    env, twin = make_env(), make_env()
    env.reset(seed=1)
    twin.reset(seed=1)
    warm = {a: np.full(2, 0.5, np.float32) for a in env.agents}
    env.step(warm)
    twin.step(warm)
    before = internals(env)
    with pytest.raises(ValueError) as excinfo:
        env.step(actions)
    message = str(excinfo.value).lower()
    for word in words:
        alternatives = (word,) if isinstance(word, str) else word
        assert any(w in message for w in alternatives), (alternatives, message)
    assert data_equivalence(internals(env), before)  # nothing changed, the RNG did not advance
    assert data_equivalence(internals(env), internals(twin))
    np.testing.assert_array_equal(env.unwrapped.positions, twin.unwrapped.positions)
    # the next valid step gives exactly what the twin (which never saw the bad call) gives
    valid = {a: np.array([-0.4, 0.7], np.float32) for a in env.agents}
    assert_same_step(env.step(valid), twin.step(valid))


def test_array_actions_take_the_same_step_as_any_other_form():
    """Plain ndarrays (the stacked fast path) and lists / tuples / scalars-in-lists (checked
    one agent at a time) give the same step, in any key order, missing agents standing still."""
    env, twin = InfoGatherEnv(start=SPREAD_INDOOR), InfoGatherEnv(start=SPREAD_INDOOR)
    env.reset(seed=4)
    twin.reset(seed=4)
    rng = np.random.default_rng(1)
    for t in range(4):
        u = rng.uniform(-1.5, 1.5, (5, 2)).astype(np.float32 if t % 2 else np.float64)
        order = rng.permutation(5)[: 5 - t % 2]  # some steps leave one robot out
        arrays = {f"robot_{i}": u[i] for i in order}
        lists = {f"robot_{i}": (float(u[i, 0]), [u[i, 1]][0]) for i in sorted(order)}
        assert_same_step(env.step(arrays), twin.step(lists))


def test_out_of_range_actions_are_clipped(make_env):
    env, twin = make_env(start=SPREAD_INDOOR), make_env(start=SPREAD_INDOOR)
    env.reset(seed=0)
    twin.reset(seed=0)
    start = env.unwrapped.positions.copy()
    big = {a: np.array([5.0, -7.0]) for a in env.agents}
    unit = {a: np.array([1.0, -1.0], np.float32) for a in env.agents}
    out = env.step(big)
    assert_same_step(out, twin.step(unit))
    # the clipped command is full speed on both axes (robots far apart, nothing blocks them)
    step = env.unwrapped.scenario.max_step
    moved = env.unwrapped.positions - start
    np.testing.assert_allclose(moved, np.tile([step, -step], (5, 1)), atol=1e-9)
    # integer and float64 actions are accepted like float32 ones
    out = env.step({a: np.array([2, 0]) for a in env.agents})
    twin_out = twin.step({a: np.array([1.0, 0.0], np.float32) for a in env.agents})
    assert_same_step(out, twin_out)


def test_missing_agent_stands_still(make_env):
    env = make_env(start=SPREAD_INDOOR)
    env.reset(seed=0)
    before = env.unwrapped.positions.copy()
    actions = {a: np.array([1.0, 1.0], np.float32) for a in env.agents if a != "robot_2"}
    env.step(actions)
    after = env.unwrapped.positions
    np.testing.assert_array_equal(after[2], before[2])
    others = [0, 1, 3, 4]
    assert np.all(np.linalg.norm(after[others] - before[others], axis=1) > 0.1)
    # an empty dict: everybody stands still, the episode goes on
    obs, rewards, *_ = env.step({})
    np.testing.assert_array_equal(env.unwrapped.positions, after)
    assert set(obs) == set(rewards) == set(env.possible_agents)


def test_missing_agent_same_as_zero_action(make_env):
    env, twin = make_env(), make_env()
    env.reset(seed=3)
    twin.reset(seed=3)
    act = {a: np.array([0.2, 0.9], np.float32) for a in env.agents}
    zero = dict(act, robot_1=np.zeros(2, np.float32))
    del act["robot_1"]
    assert_same_step(env.step(act), twin.step(zero))


# ------------------------------------------------------------------ bad constructor arguments
BAD_KWARGS = [
    ("max_cycles", {"max_cycles": 0}),
    ("max_cycles", {"max_cycles": -3}),
    ("max_cycles", {"max_cycles": 2.5}),
    ("reward", {"reward": "x"}),
    ("render_mode", {"render_mode": "x"}),
    ("scenario", {"scenario": "nope"}),
    ("scenario", {"scenario": 42}),
    ("failures", {"failures": {"robot_9": 1}}),
    ("failures", {"failures": {"robot_1": 0}}),
    ("failures", {"failures": {"robot_1": 1.5}}),
    ("failures", {"failures": ["robot_1"]}),
    ("n_consensus_rounds", {"n_consensus_rounds": -1}),
    ("max_speed", {"max_speed": 0}),
    ("max_speed", {"max_speed": -1.0}),
    ("sensor_radii", {"sensor_radii": (2.0, 2.1)}),
    ("sensor_radii", {"sensor_radii": (2.0, 2.1, -2.2, 2.3, 2.4)}),
    ("max_accuracy", {"max_accuracy": 1.5}),
    ("max_accuracy", {"max_accuracy": (0.95, 0.9, 0.85, 0.8, 1.5)}),
    ("n_robots", {"n_robots": 0}),
    ("n_state_samples", {"n_state_samples": 0}),
    ("stay_probability", {"stay_probability": 1.5}),
    ("foo", {"foo": 1}),
]


BAD_KWARGS_IDS = [f"{f}={list(k.values())[0]!r}" for f, k in BAD_KWARGS]


@pytest.mark.parametrize("field, kwargs", BAD_KWARGS, ids=BAD_KWARGS_IDS)
def test_bad_constructor_arguments(field, kwargs):
    with pytest.raises(ValueError, match=field):
        InfoGatherEnv(**kwargs)
    with pytest.raises(ValueError, match=field):
        infogather_v0.env(**kwargs)


@pytest.mark.parametrize("field", ["team_reward", "centralized_reference"])
@pytest.mark.parametrize("value", ["no", "False", 2])
def test_boolean_options_reject_non_booleans(field, value):
    # bool("False") is True: a string must not silently switch an option on
    with pytest.raises(ValueError, match=field):
        InfoGatherEnv(**{field: value})


# ------------------------------------------------------------------ spaces and observations
def test_spaces_identity_and_shapes(make_env):
    env = make_env()
    sc = env.unwrapped.scenario
    size = observation_layout(sc.n_cells, sc.n_values)["time"].stop
    for a in env.possible_agents:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)
        assert env.observation_space(a).shape == (size,)
        assert env.observation_space(a).dtype == np.float32
        space = env.action_space(a)
        assert space.shape == (2,) and space.dtype == np.float32
        np.testing.assert_array_equal(space.low, [-1, -1])
        np.testing.assert_array_equal(space.high, [1, 1])
    assert env.possible_agents == [f"robot_{i}" for i in range(5)]


@pytest.mark.parametrize("n_values", [2, 3])
def test_observation_layout_sizes(n_values):
    nw = 7
    lay = observation_layout(nw, n_values)
    documented = {
        "position": 2,
        "sensor_radius": 1,
        "max_accuracy": 1,
        "marginals": nw * (n_values - 1),
        "cell_offsets": 2 * nw,
        "n_neighbors": 1,
        "beta": 1,
        "utility": 1,
        "utility_gradient": 2,
        "time": 1,
    }
    assert list(lay) == list(documented)
    stop = 0
    for name, sl in lay.items():
        assert sl.start == stop and sl.step in (None, 1), name
        assert sl.stop - sl.start == documented[name], name
        stop = sl.stop
    assert stop == sum(documented.values())


@pytest.mark.parametrize(
    "scenario, kwargs",
    [("indoor", {}), ("outdoor", {}), ("indoor", {"n_values": 3, "min_accuracy": 1 / 3})],
    ids=["indoor", "outdoor", "three_values"],
)
def test_observation_contents(make_env, scenario, kwargs):
    env = make_env(scenario, max_cycles=10, **kwargs)
    u = env.unwrapped
    sc = u.scenario
    lay = observation_layout(sc.n_cells, sc.n_values)
    obs, infos = env.reset(seed=2)
    rng = np.random.default_rng(0)
    for k in range(4):
        for a, o in obs.items():
            i = int(a.split("_")[1])
            info = infos[a]
            assert o.dtype == np.float32 and env.observation_space(a).contains(o)
            np.testing.assert_allclose(o[lay["position"]], info["position"], rtol=1e-6, atol=1e-5)
            np.testing.assert_allclose(o[lay["position"]], u.positions[i], rtol=1e-6, atol=1e-5)
            assert o[lay["sensor_radius"]][0] == np.float32(sc.sensor_radii[i])
            assert o[lay["max_accuracy"]][0] == np.float32(sc.max_accuracy[i])
            marg = o[lay["marginals"]].reshape(sc.n_cells, sc.n_values - 1)
            assert np.all(marg >= 0) and np.all(marg.sum(axis=1) <= 1 + 1e-5)
            offsets = o[lay["cell_offsets"]].reshape(sc.n_cells, 2)
            np.testing.assert_allclose(
                offsets, sc.partition.centers - info["position"], rtol=1e-5, atol=1e-4
            )
            assert o[lay["n_neighbors"]][0] == info["n_neighbors"]
            np.testing.assert_allclose(o[lay["beta"]][0], info["beta"], rtol=1e-6)
            assert 0 <= info["beta"] <= sc.n_robots
            np.testing.assert_allclose(o[lay["utility"]][0], u.utility(a), rtol=1e-5, atol=1e-7)
            np.testing.assert_allclose(
                o[lay["utility_gradient"]], u.utility_gradient(a), rtol=1e-5, atol=1e-7
            )
            np.testing.assert_allclose(o[lay["time"]][0], k / 10, atol=1e-7)
        obs, _, _, _, infos = env.step(random_actions(env, rng))


def test_neighbour_count_is_the_disk_graph(make_env):
    env = make_env(max_cycles=10)
    obs, infos = env.reset(seed=0)
    rng = np.random.default_rng(2)
    rc = env.unwrapped.scenario.comm_radius
    for _ in range(5):
        pos = env.unwrapped.positions
        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
        expected = ((d <= rc) & ~np.eye(len(pos), dtype=bool)).sum(axis=1)
        near = np.abs(d - rc) < 1e-9  # ties at exactly rc would be ambiguous
        assert not near.any()
        assert [infos[a]["n_neighbors"] for a in env.possible_agents] == expected.tolist()
        obs, _, _, _, infos = env.step(random_actions(env, rng))


def test_returned_arrays_are_fresh(make_env):
    env, twin = make_env(), make_env()
    obs, infos = env.reset(seed=6)
    twin.reset(seed=6)
    internal = env.unwrapped.positions.copy()
    obs2, infos2 = env.reset(seed=6)
    for a in obs:
        assert obs[a] is not obs2[a] and not np.shares_memory(obs[a], obs2[a])
    for a in env.agents:
        assert not np.shares_memory(obs2[a], obs2[env.agents[0]]) or a == env.agents[0]
        obs2[a][:] = 1e6  # scribble over everything handed out
        infos2[a]["position"][:] = -1e6
    np.testing.assert_array_equal(env.unwrapped.positions, internal)
    actions = {a: np.array([0.5, 0.5], np.float32) for a in env.agents}
    out = env.step(actions)
    assert_same_step(out, twin.step(actions))
    for a in out[0]:
        out[0][a][:] = 0.0
        out[4][a]["position"][:] = 0.0
    assert_same_step(env.step(actions), twin.step(actions))


def test_state_is_fresh(make_env):
    env = make_env()
    env.reset(seed=6)
    state = env.state()
    expected = state.copy()
    state[:] = 0.0
    np.testing.assert_array_equal(env.state(), expected)


# ------------------------------------------------------------------ physics
def min_pair_distance(points):
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return d.min()


def circle_start(center, radius, n):
    ang = 2 * np.pi * np.arange(n) / n
    return tuple(map(tuple, np.asarray(center) + radius * np.c_[np.cos(ang), np.sin(ang)]))


@pytest.mark.parametrize(
    "scenario, kwargs, steps",
    [
        ("indoor", {}, 40),
        ("indoor", {"start": circle_start((5.5, 2.0), 3.0, 5)}, 40),
        ("indoor", {"n_robots": 8, "start": "center"}, 30),
        ("outdoor", {}, 40),
    ],
    ids=["indoor", "indoor_circle", "indoor_8_center", "outdoor"],
)
def test_safety_radius_and_bounds_under_crowding(make_env, scenario, kwargs, steps):
    env = make_env(scenario, max_cycles=steps, **kwargs)
    sc = env.unwrapped.scenario
    lo, hi = np.asarray(sc.bounds)
    target = sc.partition.centers.mean(axis=0)
    env.reset(seed=0)
    closest = np.inf
    while env.agents:
        pos = env.unwrapped.positions
        assert np.all(pos >= lo - 1e-9) and np.all(pos <= hi + 1e-9)
        closest = min(closest, min_pair_distance(pos))
        assert closest >= sc.safety_radius - 1e-6
        # everybody at full speed toward the same point
        push = (target - pos) / sc.max_step
        env.step({a: push[int(a.split("_")[1])] for a in env.agents})
    pos = env.unwrapped.positions
    assert min_pair_distance(pos) >= sc.safety_radius - 1e-6
    assert np.all(pos >= lo - 1e-9) and np.all(pos <= hi + 1e-9)
    # they did crowd: the constraint was active
    assert min_pair_distance(pos) < sc.safety_radius * 1.05


def test_robots_stay_in_bounds_when_pushed_out(make_env):
    env = make_env(max_cycles=80)
    sc = env.unwrapped.scenario
    lo, hi = np.asarray(sc.bounds)
    env.reset(seed=0)
    directions = [(-1, -1), (1, -1), (1, 1), (-1, 1), (0, -1)]
    while env.agents:
        env.step({a: np.array(directions[k], np.float32) for k, a in enumerate(env.agents)})
        pos = env.unwrapped.positions
        assert np.all(pos >= lo - 1e-9) and np.all(pos <= hi + 1e-9)
    assert min_pair_distance(pos) >= sc.safety_radius - 1e-6


def test_positions_follow_the_integrator(make_env):
    """Far apart, eq. (8): c_{k+1} = c_k + T_s max_speed u."""
    env = make_env(start=SPREAD_INDOOR)
    sc = env.unwrapped.scenario
    env.reset(seed=0)
    start = env.unwrapped.positions.copy()
    u = np.array([[0.3, -0.5], [1.0, 0.0], [-0.2, 0.2], [-1.0, 0.4], [0.0, -1.0]])
    _, _, _, _, infos = env.step({f"robot_{i}": u[i] for i in range(5)})
    expected = start + sc.sample_period * sc.max_speed * u
    np.testing.assert_allclose(env.unwrapped.positions, expected, atol=1e-9)
    for i in range(5):
        np.testing.assert_allclose(infos[f"robot_{i}"]["position"], expected[i], atol=1e-9)


# ------------------------------------------------------------------ entropy
@pytest.mark.parametrize(
    "scenario, n_values, n_x",
    [("indoor", 2, 500), ("outdoor", 2, 500), ("indoor", 3, 60), ("indoor", 4, 64), ("outdoor", 5, 40)],
)
def test_initial_entropy_is_exactly_n_cells_log2_v_bits(scenario, n_values, n_x):
    """The stratified prior holds every value n_x / V times in every cell: n_w log2 V bits exactly."""
    env = infogather_v0.parallel_env(
        scenario=scenario, n_values=n_values, min_accuracy=1 / n_values,
        n_state_samples=n_x, n_obs_samples=16,
    )
    sc = env.unwrapped.scenario
    lay = observation_layout(sc.n_cells, n_values)
    for seed in range(2):
        obs, infos = env.reset(seed=seed)
        for a, info in infos.items():
            assert info["entropy_bits"] == pytest.approx(sc.n_cells * np.log2(n_values), abs=1e-9), a
            np.testing.assert_allclose(obs[a][lay["marginals"]], 1 / n_values, rtol=1e-6)


def test_entropy_is_sum_of_marginal_entropies(make_env):
    env = make_env(max_cycles=10)
    sc = env.unwrapped.scenario
    lay = observation_layout(sc.n_cells, sc.n_values)
    obs, infos = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs, _, _, _, infos = env.step(random_actions(env, rng))
        for a in obs:
            p = obs[a][lay["marginals"]].astype(np.float64)
            with np.errstate(divide="ignore", invalid="ignore"):
                h = -np.nansum(p * np.log2(p) + (1 - p) * np.log2(1 - p))
            np.testing.assert_allclose(infos[a]["entropy_bits"], h, atol=1e-4)
            assert 0 <= infos[a]["entropy_bits"] <= sc.n_cells + 1e-9


# ------------------------------------------------------------------ failures and episode end
def test_failure_terminates_and_leaves_network(make_env):
    env = make_env(failures={"robot_2": 5}, max_cycles=12)
    rc = env.unwrapped.scenario.comm_radius
    obs, infos = env.reset(seed=0)
    policy = RandomPolicy(env, seed=0)
    for k in range(1, 13):
        obs, rewards, terms, truncs, infos = env.step(policy.actions(obs))
        if k < 5:
            assert "robot_2" in env.agents and not any(terms.values())
        elif k == 5:
            # the failing step still reports robot_2, terminated
            assert terms["robot_2"] is True
            assert not any(v for a, v in terms.items() if a != "robot_2")
            assert "robot_2" in obs and "robot_2" in rewards
            assert env.agents == ["robot_0", "robot_1", "robot_3", "robot_4"]
        else:
            assert "robot_2" not in env.agents
            assert set(obs) == set(rewards) == set(terms) == set(infos)
            assert "robot_2" not in obs
            assert not any(terms.values())
        if k >= 5:
            u = env.unwrapped
            assert not u.adjacency[2].any() and not u.adjacency[:, 2].any()
            pos = u.positions
            for a in ("robot_0", "robot_1", "robot_3", "robot_4"):
                i = int(a[-1])
                live = [j for j in (0, 1, 3, 4) if j != i]
                expected = sum(np.linalg.norm(pos[j] - pos[i]) <= rc for j in live)
                assert infos[a]["n_neighbors"] == expected, (k, a)
                assert np.isfinite(infos[a]["entropy_bits"]) and np.isfinite(rewards[a])
                assert np.isfinite(infos[a]["utility_bits"]) and np.isfinite(infos[a]["beta"])
                assert infos[a]["beta"] <= 4 + 1e-9
                assert np.all(np.isfinite(obs[a]))
            with pytest.raises(ValueError, match="robot_2"):
                u.utility("robot_2")
        if not env.agents:
            break
    assert k == 12 and env.agents == []
    assert truncs == {a: True for a in ("robot_0", "robot_1", "robot_3", "robot_4")}


def test_episode_log_holds_nan_for_failed_robots(make_env):
    """EpisodeLog's promise: a robot that failed holds NaN from the step after its failure on."""
    from baselines import StaticPolicy
    from infogather_env.rollout import run_episode

    env = make_env(max_cycles=6, failures={"robot_1": 2, "robot_4": 4})
    log = run_episode(env, StaticPolicy(env), seed=0)
    assert log.n_steps == 6
    per_robot = {"entropy_bits": log.entropy_bits, "utilities": log.utilities,
                 "n_neighbors": log.n_neighbors, "beta": log.beta,
                 "positions": log.positions.reshape(7, 5 * 2)[:, [2, 8]]}
    # rows k = 0 .. 6 (row k after step k); robot_1 fails at step 2, robot_4 at step 4
    for name, arr in per_robot.items():
        cols = (1, 4) if name != "positions" else (0, 1)
        for col, fail in zip(cols, (2, 4)):
            assert np.all(np.isfinite(arr[:fail, col])), (name, col)
            assert np.all(np.isnan(arr[fail:, col])), (name, col)
    alive = [0, 2, 3]
    assert np.all(np.isfinite(log.entropy_bits[:, alive])) and np.all(np.isfinite(log.beta[:, alive]))
    # rewards: the failing step still pays the robot, later steps do not
    assert np.all(np.isfinite(log.rewards[:2, 1])) and np.all(np.isnan(log.rewards[2:, 1]))
    assert np.all(np.isfinite(log.rewards[:4, 4])) and np.all(np.isnan(log.rewards[4:, 4]))
    assert np.all(np.isfinite(log.rewards[:, alive]))
    # the mean entropy is over the live robots only
    np.testing.assert_allclose(log.mean_entropy_bits, np.nanmean(log.entropy_bits, axis=1))


def test_failed_robot_no_longer_blocks(make_env):
    # robot_1 fails at step 1; robot_0 then drives through its position unhindered
    start = ((2.0, -1.0), (3.5, -1.0), (8.0, -1.0), (11.0, -1.0), (5.5, 5.5))
    env = make_env(start=start, failures={"robot_1": 1}, max_cycles=20)
    env.reset(seed=0)
    env.step({})
    failed_at = env.unwrapped.positions[1].copy()
    for _ in range(15):
        env.step({"robot_0": np.array([1.0, 0.0])})
    pos = env.unwrapped.positions
    np.testing.assert_array_equal(pos[1], failed_at)
    assert pos[0, 0] > failed_at[0] + 0.5  # passed through where robot_1 stands
    assert abs(pos[0, 1] - start[0][1]) < 1e-9


def test_truncation_at_max_cycles(make_env):
    env = make_env(max_cycles=7)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for k in range(1, 8):
        obs, rewards, terms, truncs, infos = env.step(random_actions(env, rng))
        assert set(terms) == set(truncs) == set(obs) == set(rewards) == set(env.possible_agents)
        assert not any(terms.values())
        assert all(truncs.values()) == (k == 7) and any(truncs.values()) == (k == 7)
    assert env.agents == []
    assert env.step({}) == ({}, {}, {}, {}, {})  # after the end: five empty dicts
    obs, _ = env.reset(seed=0)  # a new episode after the end
    assert env.agents == env.possible_agents and set(obs) == set(env.possible_agents)


# ------------------------------------------------------------------ utility API
def central_difference(u, agent, p, h=1e-5):
    return np.array(
        [(u.utility(agent, p + h * e) - u.utility(agent, p - h * e)) / (2 * h) for e in np.eye(2)]
    )


@pytest.mark.parametrize("scenario", ["indoor", "outdoor"])
def test_utility_gradient_is_the_derivative(make_env, scenario):
    env = make_env(scenario, max_cycles=10)
    u = env.unwrapped
    radius_scale = max(u.scenario.sensor_radii)
    obs, _ = env.reset(seed=4)
    rng = np.random.default_rng(4)
    for _ in range(3):
        obs, *_ = env.step(random_actions(env, rng))
    n_nonzero = 0
    for a in env.agents:
        p0 = u.positions[int(a[-1])]
        points = [p0] + [p0 + rng.normal(0, 0.4 * radius_scale, 2) for _ in range(4)]
        for p in points:
            g = u.utility_gradient(a, p)
            assert g.shape == (2,) and g.dtype == np.float64
            fd = central_difference(u, a, p, h=1e-5 * radius_scale)
            np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-7 / radius_scale)
            n_nonzero += bool(np.any(g != 0))
        # default position is the current one
        assert u.utility(a) == u.utility(a, p0)
        np.testing.assert_array_equal(u.utility_gradient(a), u.utility_gradient(a, p0))
    assert n_nonzero >= 10  # the comparison is not vacuous


def test_utility_does_not_change_the_env(make_env):
    env, twin = make_env(), make_env()
    env.reset(seed=0)
    twin.reset(seed=0)
    before = internals(env)
    for a in env.agents:
        env.unwrapped.utility(a, [3.0, 1.0])
        env.unwrapped.utility_gradient(a, np.array([5.0, 2.0]))
    assert data_equivalence(internals(env), before)
    actions = {a: np.array([0.1, 0.6]) for a in env.agents}
    assert_same_step(env.step(actions), twin.step(actions))


def test_utility_bad_arguments(make_env):
    env = make_env()
    u = env.unwrapped
    env.reset(seed=0)
    for bad_agent in ("robot_99", "robot", 3):
        with pytest.raises(ValueError, match="agent"):
            u.utility(bad_agent)
        with pytest.raises(ValueError, match="agent"):
            u.utility_gradient(bad_agent)
    for bad_pos in ([1.0, np.nan], [np.inf, 0.0], [1.0, 2.0, 3.0], 1.0, "ab", [[1.0, 2.0]]):
        with pytest.raises(ValueError, match="position"):
            u.utility("robot_0", bad_pos)
        with pytest.raises(ValueError, match="position"):
            u.utility_gradient("robot_0", bad_pos)


def test_utility_is_own_data_only(make_env):
    """Robot i's utility field does not change when another robot is asked about."""
    env = make_env()
    u = env.unwrapped
    env.reset(seed=0)
    values = [u.utility(a, [4.0, 1.0]) for a in env.agents]
    u.utility("robot_3", [0.0, 0.0])
    assert values == [u.utility(a, [4.0, 1.0]) for a in env.agents]


# ------------------------------------------------------------------ rewards
def test_utility_reward_is_taken_where_the_robot_observed(make_env):
    """reward and info ``utility_bits`` = U[i] (eq. 11, bits) of the step's field at the
    position the robot moved to, computed independently through the twin's utility API."""
    env, twin = make_env(max_cycles=8), make_env(max_cycles=8)
    env.reset(seed=3)
    twin.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(5):
        actions = random_actions(env, rng)
        _, rewards, _, _, infos = env.step(actions)
        new_positions = env.unwrapped.positions
        # the twin has not stepped yet: its field is the one in force during env's step
        expected = {a: twin.unwrapped.utility(a, new_positions[int(a[-1])]) for a in rewards}
        twin.step(actions)
        for a in rewards:
            assert isinstance(rewards[a], float)
            np.testing.assert_allclose(rewards[a], expected[a], rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(infos[a]["utility_bits"], expected[a], rtol=1e-10, atol=1e-12)


def test_entropy_drop_reward(make_env):
    env = make_env(max_cycles=8, reward="entropy_drop")
    obs, infos = env.reset(seed=0)
    rng = np.random.default_rng(0)
    total = {a: 0.0 for a in env.agents}
    start = {a: infos[a]["entropy_bits"] for a in env.agents}
    while env.agents:
        previous = infos
        obs, rewards, _, _, infos = env.step(random_actions(env, rng))
        for a in rewards:
            drop = previous[a]["entropy_bits"] - infos[a]["entropy_bits"]
            np.testing.assert_allclose(rewards[a], drop, atol=1e-12)
            total[a] += rewards[a]
    for a in total:
        np.testing.assert_allclose(total[a], start[a] - infos[a]["entropy_bits"], atol=1e-9)


@pytest.mark.parametrize("reward", ["utility", "entropy_drop"])
def test_team_reward_is_the_mean(make_env, reward):
    kwargs = {"max_cycles": 8, "reward": reward, "failures": {"robot_3": 4}}
    env = make_env(team_reward=True, **kwargs)
    solo = make_env(team_reward=False, **kwargs)
    env.reset(seed=0)
    solo.reset(seed=0)
    rng = np.random.default_rng(0)
    while env.agents:
        actions = random_actions(env, rng)
        _, rewards, *_ = env.step(actions)
        _, solo_rewards, *_ = solo.step(actions)
        assert set(rewards) == set(solo_rewards)
        mean = np.mean(list(solo_rewards.values()))
        for a in rewards:
            np.testing.assert_allclose(rewards[a], mean, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------ scenario in use
def test_scenario_reflects_overrides(make_env):
    env = make_env(n_consensus_rounds=7, comm_radius=4.5, max_speed=0.2)
    sc = env.unwrapped.scenario
    assert (sc.n_consensus_rounds, sc.comm_radius, sc.max_speed) == (7, 4.5, 0.2)
    assert sc.n_state_samples == 64 and sc.n_obs_samples == 64
    assert sc == scenarios.get("indoor").replace(
        n_consensus_rounds=7, comm_radius=4.5, max_speed=0.2, n_state_samples=64, n_obs_samples=64
    )
    # a Scenario object works as well, with overrides on top
    base = scenarios.get("outdoor").replace(n_state_samples=32, n_obs_samples=32)
    env2 = infogather_v0.parallel_env(scenario=base, n_robots=3)
    assert env2.unwrapped.scenario == base.replace(n_robots=3)
    assert env2.possible_agents == ["robot_0", "robot_1", "robot_2"]
    obs, _ = env2.reset(seed=0)
    assert set(obs) == set(env2.possible_agents)


def test_n_robots_override_repeats_tuples_and_adapts_start(make_env):
    base = scenarios.get("indoor")
    sc = base.replace(n_robots=8)
    assert sc.sensor_radii == (2.0, 2.1, 2.2, 2.3, 2.4, 2.0, 2.1, 2.2)
    assert sc.max_accuracy == (0.95, 0.9, 0.85, 0.8, 0.75, 0.95, 0.9, 0.85)
    pts = scenarios.start_positions(sc)
    assert pts.shape == (8, 2)
    assert min_pair_distance(pts) >= sc.safety_radius - 1e-9
    lo, hi = np.asarray(sc.bounds)
    assert np.all(pts >= lo) and np.all(pts <= hi)
    env = make_env(n_robots=8)
    assert env.unwrapped.scenario.sensor_radii == sc.sensor_radii
    obs, infos = env.reset(seed=0)
    assert env.agents == [f"robot_{i}" for i in range(8)]
    positions = np.array([infos[a]["position"] for a in env.agents])
    np.testing.assert_allclose(positions, pts)
    # fewer robots: tuples are cut
    sc2 = base.replace(n_robots=2)
    assert sc2.sensor_radii == (2.0, 2.1) and sc2.max_accuracy == (0.95, 0.9)


def test_centralized_reference_info(make_env):
    env = make_env(centralized_reference=True, max_cycles=6)
    plain = make_env(max_cycles=6)
    nw = env.unwrapped.scenario.n_cells
    _, infos = env.reset(seed=0)
    _, plain_infos = plain.reset(seed=0)
    assert all("centralized_entropy_bits" not in i for i in plain_infos.values())
    for info in infos.values():
        np.testing.assert_allclose(info["centralized_entropy_bits"], nw, atol=1e-9)  # exact prior
    rng = np.random.default_rng(0)
    previous = nw
    while env.agents:
        _, _, _, _, infos = env.step(random_actions(env, rng))
        values = {i["centralized_entropy_bits"] for i in infos.values()}
        assert len(values) == 1  # one centralized posterior, the same for everybody
        (h,) = values
        assert isinstance(h, float) and 0 <= h <= nw + 1e-9
        previous = h
    assert previous < nw  # it learned something


def test_every_robot_failing_ends_the_episode_cleanly():
    from infogather_env import infogather_v0

    env = infogather_v0.parallel_env(
        scenario="indoor", max_cycles=10, n_state_samples=32, n_obs_samples=32,
        failures={f"robot_{i}": 2 for i in range(5)},
    )
    env.reset(seed=0)
    env.step({a: [0.0, 0.0] for a in env.agents})
    obs, rew, term, trunc, infos = env.step({a: [0.0, 0.0] for a in env.agents})
    assert all(term.values()) and env.agents == []
    assert all(np.isfinite(r) for r in rew.values())
    assert env.state().shape == env.state_space.shape


def test_max_cycles_can_be_set_between_episodes_and_is_checked():
    """PettingZoo's test utilities set env.max_cycles: the engine's truncation follows it."""
    env = InfoGatherEnv(max_cycles=50, n_state_samples=20, n_obs_samples=20)
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="max_cycles"):
            env.max_cycles = bad
        assert env.max_cycles == 50
    env.max_cycles = 3
    env.reset(seed=0)
    for _ in range(3):
        *_, truncations, _ = env.step({a: np.zeros(2) for a in env.agents})
    assert all(truncations.values()) and env.agents == []
