"""Bad input through the Python API: a clear ValueError naming what was wrong, nothing lost."""

import copy
import dataclasses
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from pettingzoo.test.seed_test import data_equivalence

from infogather_env import env as env_module
from infogather_env import infogather_v0, scenarios
from infogather_env import spec as spec_module
from tests.configs import TINY


def make(**kw):
    return infogather_v0.parallel_env(**{**TINY, "max_cycles": 30, **kw})


def snapshot(env):
    """Everything a step changes, copied."""
    return {
        "state": env.state().copy(),
        "states": env.states.copy(),
        "log_weights": env.log_weights.copy(),
        "truth": env.truth.copy(),
        "positions": env.positions.copy(),
        "num_steps": env.num_steps,
        "rng": copy.deepcopy(env.np_random.bit_generator.state),
        "agents": list(env.agents),
    }


def assert_same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], np.ndarray):
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        else:
            assert a[k] == b[k], k


def assert_same_step(out1, out2):
    for k, (x, y) in enumerate(zip(out1, out2, strict=True)):
        assert data_equivalence(x, y), f"step output {k} differs"


# ------------------------------------------------------------------ actions
BAD = [
    ("string", "up", "strings"),
    ("string_array", np.array(["0.1", "0.2"]), "strings"),
    ("complex", np.array([0.1 + 1j, 0.0]), "complex"),
    ("complex_tuple", (1j, 0), "complex"),
    ("bool_array", np.array([True, False]), "booleans"),
    ("bool_list", [True, 0.5], "booleans"),
    ("masked", np.ma.masked_array([0.1, 0.2], mask=[False, True]), "masked"),
    ("masked_unmasked", np.ma.masked_array([0.1, 0.2]), "masked"),
    ("dict", {"x": 1}, "real numbers"),
    ("nan", [np.nan, 0.0], "finite"),
    ("inf", [0.0, -np.inf], "finite"),
]


@pytest.mark.parametrize("bad,words", [(b[1], b[2]) for b in BAD], ids=[b[0] for b in BAD])
def test_bad_action_is_refused_before_any_change(bad, words):
    env = make()
    env.reset(seed=0)
    env.step({a: np.zeros(2) for a in env.agents})
    before = snapshot(env)
    with pytest.raises(ValueError, match="robot_3") as err:
        env.step({"robot_0": np.zeros(2), "robot_3": bad})
    assert words in str(err.value)
    assert "\n" not in str(err.value).split(": ", 1)[0]
    assert_same(snapshot(env), before)


@pytest.mark.parametrize("good", [[1, -1], np.array([0.5, 0.5], np.float16), (np.int8(1), 0.25)])
def test_real_array_likes_are_accepted(good):
    env = make()
    env.reset(seed=0)
    env.step({"robot_0": good})


# ------------------------------------------------------------------ seeds
@pytest.mark.parametrize("seed", [np.int64(3), np.int32(3), np.uint8(3), 3])
def test_numpy_integer_seeds_work_and_agree(seed):
    ref_obs, _ = make().reset(seed=3)
    obs, _ = make().reset(seed=seed)
    for a in ref_obs:
        np.testing.assert_array_equal(obs[a], ref_obs[a])


@pytest.mark.parametrize("seed", [-1, np.int64(-5), 1.5, "3", True, np.float64(2.0)])
def test_bad_seeds_raise_value_error(seed):
    env = make()
    env.reset(seed=0)
    before = snapshot(env)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=seed)
    assert_same(snapshot(env), before)


# ------------------------------------------------------------------ scenario fields
def test_nan_start_names_the_bad_values():
    start = [[0.0, -1.0], [2.0, -1.0], [np.nan, -1.0], [6.0, -1.0], [8.0, np.inf]]
    with pytest.raises(ValueError) as err:
        make(start=start)
    msg = str(err.value)
    assert "start[2][0]=nan" in msg and "start[4][1]=inf" in msg
    assert "got (5, 2)" not in msg


FLOAT_TYPES = ("float", float, "float | None")
FLOAT_FIELDS = [f.name for f in dataclasses.fields(scenarios.Scenario) if f.type in FLOAT_TYPES]
INT_FIELDS = [f.name for f in dataclasses.fields(scenarios.Scenario) if f.type in ("int", int)]


def test_every_float_field_is_covered():
    assert {"min_accuracy", "comm_radius", "stay_probability", "resample_threshold"} <= set(FLOAT_FIELDS)
    assert {"n_robots", "n_state_samples", "physics_substeps"} <= set(INT_FIELDS)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
@pytest.mark.parametrize("field", FLOAT_FIELDS + INT_FIELDS + ["sensor_radii", "max_accuracy"])
def test_set_field_to_nan_or_inf_names_the_field(field, value):
    if field == "comm_radius" and value == "inf":
        pytest.skip("comm_radius=inf is allowed: a fully connected network")
    if field in ("sensor_radii", "max_accuracy"):  # per robot: one bad value among good ones
        good = getattr(scenarios.get("indoor"), field)
        overrides = {field: (float(value),) + good[1:]}
    else:
        overrides = scenarios.parse_overrides([f"{field}={value}"])
    with pytest.raises(ValueError, match=field):
        scenarios.get("indoor", **overrides)


# ------------------------------------------------------------------ memory
def test_absurd_sample_counts_are_refused_with_an_estimate():
    # 5e10 state samples: B alone is 5 * 5e10 * 32 * 8 bytes = 64 TB, beyond any machine
    with pytest.raises(ValueError, match=r"GiB") as err:
        make(n_state_samples=5 * 10**10)
    assert "n_state_samples" in str(err.value)


@pytest.mark.parametrize("available", [2**30, None])
def test_the_memory_limit_is_the_available_memory_or_the_cap(monkeypatch, available):
    monkeypatch.setattr(spec_module, "_available_memory_bytes", lambda: available)
    limit = available or env_module.MEMORY_CAP_BYTES
    # just above and below the limit: B (n_r n_x n_y float64) dominates with n_y = 4096
    sizes = {n: env_module.memory_estimate_bytes(scenarios.get("indoor", n_state_samples=n,
                                                                n_obs_samples=4096))
             for n in (2**k for k in range(4, 20))}
    over = min(n for n, b in sizes.items() if b > limit)
    under = max(n for n, b in sizes.items() if b <= limit)
    with pytest.raises(ValueError, match=f"{limit / 2**30:.3g} GiB"):
        make(n_state_samples=over, n_obs_samples=4096)
    make(n_state_samples=under, n_obs_samples=4096, centralized_reference=False)  # constructs


def test_float_sample_count_is_refused_by_name():
    with pytest.raises(ValueError, match="n_state_samples: must be an integer"):
        make(**scenarios.parse_overrides(["n_state_samples=5e10"]))


def test_memory_estimate_matches_the_allocation():
    import tracemalloc

    env = infogather_v0.parallel_env(scenario="indoor", n_state_samples=400, n_obs_samples=300)
    # one step of another env first: compiled kernels (numba) are built and cached once per
    # process, memory that is not the env's
    warm = infogather_v0.parallel_env(scenario="indoor", n_state_samples=40, n_obs_samples=30)
    warm.reset(seed=0)
    warm.step({a: np.ones(2) for a in warm.agents})
    tracemalloc.start()
    env.reset(seed=0)
    env.step({a: np.ones(2) for a in env.agents})
    held, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    est = env_module.memory_estimate_bytes(env.scenario)
    # the estimate names the large arrays; the env holds at least half of it and peaks at
    # no more than twice it (temporaries of one step on top of the held arrays)
    assert 0.5 * est <= held and peak <= 2.0 * est, (held, peak, est)


# ------------------------------------------------------------------ degenerate beliefs
@pytest.mark.parametrize("field,value", [("n_state_samples", 1), ("stay_probability", 1.0)])
def test_degenerate_beliefs_warn_once_and_run_quietly(field, value):
    with pytest.warns(UserWarning, match=field) as record:
        env = make(**{field: value}, centralized_reference=True)
    assert len([w for w in record if field in str(w.message)]) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning (log(0), division) in an episode
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        while env.agents:
            env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})


def test_static_model_reference_survives_underflow():
    # stay_probability=1 and robots hovering over their cells: the exact reference's odds of
    # the wrong value shrink by up to q / (1 - q) = 19 per observation (p_max = 0.95), so its
    # probability underflows to 0 (about 745 nats) within about 200 steps (seen: step 202):
    # no log(0) warning, and the marginals stay valid
    with pytest.warns(UserWarning, match="stay_probability"):
        env = make(stay_probability=1.0, centralized_reference=True, start="center",
                   max_cycles=240, n_state_samples=8, n_obs_samples=8)
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        while env.agents:
            env.step({a: np.zeros(2) for a in env.agents})
    p = env.reference.marginals()
    assert np.any(p == 0.0)  # the underflow did happen
    assert np.all(np.isfinite(p)) and np.allclose(p.sum(axis=1), 1.0)


def test_regular_settings_do_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make(stay_probability=0.999, n_state_samples=2)


# ------------------------------------------------------------------ utility sign
def test_observed_utility_is_nonnegative_while_the_reward_may_be_negative():
    """U(c_k) is a mutual information (>= 0); the reward U(c_{k+1}) is an estimator."""
    env = make(max_cycles=40)
    lay = env.layout
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    min_reward, n = np.inf, 0
    while env.agents:
        raw = env.utility_k[env.active]
        assert np.all(raw >= -1e-12)  # float rounding only
        assert all(o[lay["utility"]][0] >= 0 for o in obs.values())
        obs, rewards, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
        min_reward = min(min_reward, *rewards.values())
        n += len(rewards)
    assert n == 40 * 5
    # under random motion the importance ratio of eq. (11) dips some rewards below 0
    assert min_reward < 0


# ------------------------------------------------------------------ deepcopy
@pytest.mark.parametrize("start", ["bottom_edge", "center"])
def test_deepcopy_mid_episode_continues_identically(start):
    # "center" packs robots at the safety radius: pymunk's contacts are part of the copy
    env = make(start=start, failures={"robot_2": 2})
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(3):
        env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    clone = copy.deepcopy(env)
    assert clone.physics is not env.physics
    # the one world's pymunk space (kept while robots may touch) is copied, not shared
    space, clone_space = env.physics._spaces[0], clone.physics._spaces[0]
    assert (space is None) == (clone_space is None) == (start != "center")
    assert space is None or clone_space.space is not space.space
    assert_same(snapshot(clone), snapshot(env))
    for _ in range(8):
        actions = {a: rng.uniform(-1, 1, 2) for a in env.agents}
        assert_same_step(env.step(actions), clone.step(actions))
    assert_same(snapshot(clone), snapshot(env))


def test_deepcopy_is_independent():
    env = make()
    env.reset(seed=1)
    clone = copy.deepcopy(env)
    env.step({a: np.ones(2) for a in env.agents})
    assert clone.num_steps == 0
    np.testing.assert_array_equal(clone.positions, clone.physics.positions[0])
    assert not np.array_equal(clone.positions, env.positions)


# ------------------------------------------------------------------ property test
_ENV = make(max_cycles=10_000)
_ENV.reset(seed=0)

_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(-10, 10),
    st.booleans(),
    st.complex_numbers(max_magnitude=5),
    st.text(max_size=3),
    st.none(),
)
_arrays = hnp.arrays(
    dtype=st.sampled_from([np.float32, np.float64, np.int8, np.int64, np.bool_, np.complex64, "U2"]),
    shape=hnp.array_shapes(min_dims=0, max_dims=2, max_side=3),
)
_good = hnp.arrays(np.float64, (2,), elements=st.floats(-5, 5))
_actions = st.one_of(
    _good, _arrays, st.lists(_values, max_size=3), st.tuples(_values, _values), _values
)
_known = st.dictionaries(st.sampled_from(_ENV.possible_agents), _actions, max_size=5)
_keys = st.one_of(st.sampled_from(_ENV.possible_agents), st.text(max_size=8), st.integers())
_any_keys = st.dictionaries(_keys, _actions, max_size=6)


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(actions=st.one_of(_known, _known, _any_keys, _actions))
def test_any_action_dict_steps_or_raises_value_error_leaving_state_unchanged(actions):
    env = _ENV
    clone = copy.deepcopy(env)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no ComplexWarning, no RuntimeWarning
            out = env.step(actions)
    except ValueError:
        assert_same(snapshot(env), snapshot(clone))
        probe = {a: np.full(2, 0.5) for a in env.agents}
        assert_same_step(env.step(probe), clone.step(probe))
    else:
        assert set(out[1]) == set(clone.agents)  # one reward per live agent


# ------------------------------------------------------------------ every face, one rule
def _faces(**kw):
    """The five faces, reset: name -> (env, a good action, the name its errors use)."""
    import gymnasium

    kw = {**TINY, "max_cycles": 30, **kw}
    par = infogather_v0.parallel_env(**kw)
    aec = infogather_v0.env(**kw)
    vec = infogather_v0.vector_env(2, **kw)
    gym = gymnasium.make("infogather/Indoor-v0", **kw)
    gvec = gymnasium.make_vec("infogather/Indoor-v0", num_envs=2, **kw)
    for env in (par, aec, vec, gym, gvec):
        env.reset(seed=0)
    return {"parallel": (lambda a: par.step({"robot_0": a}), (2,)), "aec": (aec.step, (2,)),
            "vector": (vec.step, (2, 5, 2)), "gym": (gym.step, (10,)), "gym_vector": (gvec.step, (2, 10))}


def _nested_list_with(shape, element):
    """Zeros of ``shape`` as nested lists, the last entry replaced by ``element``."""
    flat = [0.0] * (int(np.prod(shape)) - 1) + [element]
    for n in reversed(shape[1:]):
        flat = [flat[k:k + n] for k in range(0, len(flat), n)]
    return flat


def test_tensors_that_require_grad_are_refused_by_name_on_every_face():
    torch = pytest.importorskip("torch")
    for face, (step, shape) in _faces().items():
        with pytest.raises(ValueError, match="action.*detach") as err:
            step(torch.zeros(shape, requires_grad=True))
        assert not isinstance(err.value, RuntimeError), face
        step(torch.zeros(shape))  # a plain tensor is a real array: it steps


@pytest.mark.parametrize("bad, words", [
    (lambda shape: np.full(shape, "0.5"), "strings"),
    (lambda shape: np.ones(shape, dtype=bool), "booleans"),
    (lambda shape: np.full(shape, 0.5 + 0.5j), "complex"),
    (lambda shape: np.ma.masked_array(np.zeros(shape)), "masked"),
    (lambda shape: _nested_list_with(shape, True), "booleans"),
], ids=["strings", "bools", "complex", "masked", "nested_bool"])
def test_every_face_refuses_actions_the_single_env_refuses(bad, words):
    for step, shape in _faces().values():
        with pytest.raises(ValueError, match=words):
            step(bad(shape))
        step(np.zeros(shape))  # and the face goes on


@pytest.mark.parametrize("overrides, fields", [
    ({"sensor_radii": (1e-38,) * 5}, "sensor_radii"),
    ({"sensor_radii": (1e40,) * 5}, "sensor_radii"),
    ({"arena": ((-1e39, -1e39), (1e39, 1e39))}, "arena"),
    ({"start": [[k * 1e39, -1.0] for k in range(5)], "safety_radius": 0.0}, "start"),
])
def test_bounds_beyond_float32_are_refused_naming_the_fields(overrides, fields):
    import gymnasium

    for make in (lambda: infogather_v0.parallel_env(**TINY, **overrides),
                 lambda: infogather_v0.vector_env(2, **TINY, **overrides),
                 lambda: gymnasium.make("infogather/Indoor-v0", **TINY, **overrides)):
        with pytest.raises(ValueError, match=fields) as err:
            make()
        assert "float32" in str(err.value)


@pytest.mark.parametrize("overrides", [{"sensor_radii": (1e-6,) * 5}, {"sensor_radii": (1e30,) * 5},
                                       {"arena": ((-1e30, -1e30), (1e30, 1e30))}])
def test_extreme_but_representable_values_keep_finite_float32_bounds(overrides):
    env = make(**overrides)
    for space in (env.observation_space("robot_0"), env.state_space):
        assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    obs, _ = env.reset(seed=0)
    assert all(env.observation_space(a).contains(o) for a, o in obs.items())


@pytest.mark.parametrize("option, value", [("max_cycles", 2**63), ("failures", {"robot_1": 2**63}),
                                           ("failures", {"robot_1": np.uint64(2**63)})])
def test_counts_beyond_int64_are_refused_by_name(option, value):
    with pytest.raises(ValueError, match=option):
        make(**{option: value})


def test_unknown_agents_raise_an_error_that_is_both_value_and_key_error():
    from infogather_env.validation import UnknownAgentError

    env = make()
    env.reset(seed=0)
    aec = infogather_v0.env(**TINY)
    aec.reset(seed=0)
    for call in (lambda: env.observation_space("robot_9"), lambda: env.action_space("robot_9"),
                 lambda: env.utility("robot_9"), lambda: aec.observe("robot_9"),
                 lambda: make(failures={"robot_9": 2}), lambda: env.step({"robot_9": np.zeros(2)})):
        with pytest.raises(UnknownAgentError, match="unknown agent 'robot_9'") as err:
            call()
        assert isinstance(err.value, ValueError) and isinstance(err.value, KeyError)
        assert str(err.value).startswith(("agent:", "failures:", "actions:"))  # not quoted


def test_a_hundred_thousand_robot_env_is_refused_by_its_pairwise_arrays(monkeypatch):
    # one sample each: only the (n_r, n_r) disk graph and consensus weights are large, 84 GiB
    monkeypatch.setattr(spec_module, "_available_memory_bytes", lambda: 16 * 2**30)
    with pytest.raises(ValueError, match="n_robots=100000.*GiB"):
        infogather_v0.parallel_env(scenario="swarm100", n_robots=100_000, n_state_samples=1,
                                   n_obs_samples=1)


@pytest.mark.parametrize("seeds", [[0, None], [None, 1], [-1, 0], [0.0, 1.0], [True, 2], [3, 5]])
def test_gym_vector_seed_lists_hold_consecutive_integers(seeds):
    import gymnasium

    env = gymnasium.make_vec("infogather/Indoor-v0", num_envs=2, **TINY)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=seeds)
    obs, _ = env.reset(seed=[4, 5])
    np.testing.assert_array_equal(obs, env.reset(seed=4)[0])


@pytest.mark.parametrize("bad", [np.array([np.longdouble("0.1"), 0.5]), np.array([2**60 + 1, 0]),
                                 [2**60 + 1, 0.5]], ids=["long_double", "int64", "list"])
def test_actions_float64_would_round_are_refused_alike_by_the_dict_and_the_array_faces(bad):
    env = make()
    env.reset(seed=0)
    venv = infogather_v0.vector_env(1, **TINY)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="not exactly representable"):
        env.step({a: bad for a in env.agents})  # every action a plain ndarray: the fast path
    with pytest.raises(ValueError, match="not exactly representable"):
        venv.step([[bad] * 5])
