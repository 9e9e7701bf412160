"""Property tests: any input to any face is used exactly as given or refused by name.

Scenario fields, env options, seeds and actions of every face (the parallel env, AEC,
``vector_env``, the Gym view and vector env through ``gymnasium.make`` / ``make_vec``) take
values of every kind: real ints and floats of every size, numpy scalars, booleans, text,
complex numbers, None, sequences and arrays. Each input either gives a valid result, with the
value kept exactly (never ``True`` -> 1, ``'3.5'`` -> 3.5, complex -> real, 1.7 -> 1), or raises
``ValueError``/``TypeError`` naming the parameter and changes nothing. Which inputs are valid is
decided here, independently of the package's checks. Then the observation's bounds: ``G_max``
recomputed from its derivation, and each step of the derivation checked on the env's own
numbers.
"""

import dataclasses
import math
import warnings

import gymnasium
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from infogather_env import env as env_module
from infogather_env import infogather_v0, information, scenarios, sensors
from infogather_env.validation import UnknownAgentError
from tests.configs import MINIMAL

BASE = scenarios.get("indoor", **MINIMAL)
FIELDS = {f.name: f.type for f in dataclasses.fields(scenarios.Scenario)}
INT_FIELDS = sorted(k for k, t in FIELDS.items() if t in ("int", int))
FLOAT_FIELDS = sorted(k for k, t in FIELDS.items() if t in ("float", float, "float | None"))
BOOL_FIELDS = sorted(k for k, t in FIELDS.items() if t in ("bool", bool))
CHOICE_FIELDS = sorted(k for k, t in FIELDS.items() if t in ("str", str))
PER_ROBOT = ["sensor_radii", "max_accuracy"]
PROPERTY = settings(max_examples=40, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


# ------------------------------------------------------------------ what a valid input is
def is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def is_real(v) -> bool:
    return is_int(v) or isinstance(v, (float, np.floating))


def exact_float(v) -> bool:
    """A real number that float64 holds exactly (so keeping it as a float changes nothing)."""
    try:
        f = float(v)
    except OverflowError:
        return False
    return math.isnan(f) or f == v


def plain_real(v) -> bool:
    """Real numbers only, at every level, each held exactly by float64: no bool, complex, text,
    object, mask."""
    if isinstance(v, np.ma.MaskedArray):
        return False
    if isinstance(v, np.ndarray):
        return v.dtype.kind in "iuf" and all(exact_float(x) for x in v.reshape(-1).tolist()) and (
            v.dtype.kind != "f" or v.dtype.itemsize <= 8 or bool(np.all(v.astype(float) == v)))
    if isinstance(v, (list, tuple)):
        return all(plain_real(x) for x in v)
    return is_real(v) and exact_float(v)


def real_shape(v):
    """The shape of a regular nested sequence of reals, else None."""
    if not plain_real(v):
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            arr = np.array(v, dtype=np.float64)
    except (ValueError, TypeError, OverflowError, Warning):
        return None
    return arr.shape


def finite_array(v, shape) -> bool:
    """``v`` is a regular, finite real array-like of ``shape``."""
    return real_shape(v) == shape and bool(np.all(np.isfinite(np.array(v, dtype=np.float64))))


# ------------------------------------------------------------------ strategies
EXTREMES = [0, 1, -1, 2, 3, 5, 127, 128, 2**31, 2**63 - 1, 2**63, 2**63 + 1, 2**64, -(2**63),
            10**400, 0.0, -0.0, 0.5, 1.5, 3.5, 1e-38, 1e40, 1e308, 5e-324, math.inf, -math.inf,
            math.nan]
_numpy_scalars = st.one_of(
    st.builds(np.float32, st.floats(-1e6, 1e6, width=32)),
    st.builds(np.float64, st.floats(allow_nan=True, allow_infinity=True)),
    st.builds(np.int64, st.integers(-10, 2**63 - 1)),
    st.builds(np.uint64, st.integers(0, 2**64 - 1)),
    st.builds(np.int8, st.integers(-128, 127)),
    st.builds(np.longdouble, st.sampled_from(["0.1", "2.5", "1e4000"])),
    st.just(np.True_),
)
scalars = st.one_of(
    st.sampled_from(EXTREMES),
    st.integers(-2**70, 2**70),
    st.integers(0, 12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(0.0, 1.0),
    st.floats(0.0, 20.0),
    st.booleans(),
    st.text(max_size=4),
    st.sampled_from(["3.5", "inf", "1", "indoor", "quadratic", "floodmax", "float32", "paper"]),
    st.complex_numbers(max_magnitude=10),
    st.none(),
    _numpy_scalars,
    st.sampled_from([np.array(3.0), np.array([0.5, 1.0]), np.array(["paper"]), np.zeros((2, 2))]),
)


def per_robot_values(field):
    good = list(getattr(BASE, field))
    one_bad = st.tuples(st.integers(0, 4), scalars).map(
        lambda t: good[: t[0]] + [t[1]] + good[t[0] + 1:])
    return st.one_of(one_bad, st.lists(scalars, min_size=0, max_size=6),
                     st.lists(st.floats(0.3, 5.0), min_size=5, max_size=5).map(np.array), scalars)


def point_values(n):
    pair = st.one_of(st.tuples(st.floats(-30, 30), st.floats(-30, 30)), st.tuples(scalars, scalars),
                     st.lists(scalars, max_size=3))
    return st.one_of(st.lists(pair, min_size=n, max_size=n), st.lists(pair, max_size=n + 1), scalars)


def values_for(field):
    if field in PER_ROBOT:
        return per_robot_values(field)
    if field == "start":
        return st.one_of(st.sampled_from(scenarios.NAMED_STARTS), point_values(5))
    if field == "arena":
        return st.one_of(st.just(None), point_values(2),
                         st.tuples(st.floats(-1e3, -5), st.floats(-1e3, -5)).map(
                             lambda lo: (lo, (-lo[0] + 20, -lo[1] + 20))))
    if field == "partition":
        return st.one_of(scalars, st.just(BASE.partition))
    return st.one_of(plausible(field), scalars)


def plausible(field):
    """Values of the field's kind, in or near its range (valid most of the time)."""
    from infogather_env import consensus, estimators

    choices = {"sensor_profile": sensors.PROFILES, "consensus_rule": consensus.RULES,
               "sampled_estimator": estimators.ESTIMATORS, "dtype": ("float64", "float32")}
    if field in choices:
        return st.sampled_from(choices[field])
    if field in BOOL_FIELDS:
        return st.one_of(st.booleans(), st.just(np.True_))
    if field in INT_FIELDS:
        return st.one_of(st.integers(0, 12), st.builds(np.int32, st.integers(0, 12)))
    return st.one_of(st.floats(0.0, 1.0), st.floats(0.0, 6.0), st.builds(np.float32, st.floats(0.0, 1.0)))


def stored_as_given(field, value, sc) -> bool:
    """Scenario ``sc`` kept ``value`` of ``field`` exactly, in its normal form (never coerced)."""
    stored = getattr(sc, field)
    if field in INT_FIELDS:
        return is_int(value) and type(stored) is int and stored == value
    if field == "min_accuracy":
        return stored == 1.0 / sc.n_values and (value is None or (
            is_real(value) and math.isclose(value, stored, rel_tol=1e-12)))
    if field in FLOAT_FIELDS:
        return is_real(value) and exact_float(value) and type(stored) is float and stored == value
    if field in BOOL_FIELDS:
        return isinstance(value, (bool, np.bool_)) and stored is bool(value)
    if field in CHOICE_FIELDS:
        return isinstance(value, str) and stored == value
    if field in PER_ROBOT:
        return (real_shape(value) == (sc.n_robots,)
                and stored == tuple(float(v) for v in np.asarray(value)))
    if field in ("start", "arena"):
        if value is None or isinstance(value, str):
            return stored == value
        return real_shape(value) is not None and np.array_equal(np.array(value, float), stored)
    return stored is value  # partition


# ------------------------------------------------------------------ Scenario fields
@settings(PROPERTY, max_examples=80)
@given(fields=st.lists(st.sampled_from(sorted(FIELDS)), min_size=1, max_size=2, unique=True),
       data=st.data())
def test_any_scenario_values_are_kept_exactly_or_refused_by_name(fields, data):
    values = {f: data.draw(values_for(f), label=f) for f in fields}
    try:
        sc = BASE.replace(**values)
    except (ValueError, TypeError) as err:
        assert any(f in str(err) for f in fields), str(err)
        event("refused")
        return
    event("accepted")
    for f, value in values.items():
        assert stored_as_given(f, value, sc), (f, value, getattr(sc, f))
    check_env_of(sc)


def check_env_of(sc):
    """A valid Scenario makes an env whose step is valid, or a ValueError naming a field."""
    try:
        env = infogather_v0.parallel_env(scenario=sc, max_cycles=3)
    except ValueError as err:  # bounds beyond float32, memory
        assert any(f in str(err) for f in FIELDS), str(err)
        return
    space = env.observation_space("robot_0")
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    assert np.all(np.isfinite(env.state_space.low)) and np.all(np.isfinite(env.state_space.high))
    if env_module.memory_estimate_bytes(sc) > 2**26 or sc.n_robots > 50:
        return  # valid but large: constructing it is the check
    event("stepped")
    obs, _ = env.reset(seed=0)
    obs, rewards, _, _, _ = env.step({a: np.full(2, 0.7) for a in env.agents})
    assert all(np.all(np.isfinite(o)) for o in obs.values())
    assert all(math.isfinite(r) for r in rewards.values())
    assert np.all(np.isfinite(env.state()))


# ------------------------------------------------------------------ env options, every face
OPTIONS = ["max_cycles", "reward", "team_reward", "centralized_reference", "failures", "render_mode"]


def option_values(name):
    """Valid values about half the time, anything else otherwise."""
    if name == "failures":
        keys = st.one_of(st.sampled_from(["robot_0", "robot_4", "robot_5"]), scalars)
        steps = st.one_of(st.integers(1, 2**63 - 1), st.builds(np.int64, st.integers(1, 99)))
        good = st.dictionaries(st.sampled_from(["robot_0", "robot_4"]), steps, max_size=2)
        return st.one_of(good, st.none(), st.dictionaries(keys, st.one_of(steps, scalars), max_size=2),
                         scalars)
    good = {"reward": st.sampled_from(env_module.REWARDS),
            "render_mode": st.sampled_from([None, "rgb_array"]),
            "max_cycles": st.one_of(st.integers(1, 2**63 - 1), st.builds(np.uint16, st.integers(1, 99))),
            }.get(name, st.one_of(st.booleans(), st.just(np.False_)))
    return st.one_of(good, scalars)


def outcome(make):
    """``("ok", object)`` or ``("error", message)`` of ``make()``."""
    try:
        return "ok", make()
    except (ValueError, TypeError) as err:
        return "error", str(err)


@settings(PROPERTY, max_examples=30)
@given(name=st.sampled_from(OPTIONS), data=st.data())
def test_any_option_is_kept_or_refused_alike_by_every_face(name, data):
    value = data.draw(option_values(name), label="value")
    kw = {**MINIMAL, name: value}
    faces = {
        "parallel": lambda: infogather_v0.parallel_env(**kw),
        "aec": lambda: infogather_v0.env(**kw),
        "vector": lambda: infogather_v0.vector_env(2, **kw),
        "gym": lambda: gymnasium.make("infogather/Indoor-v0", **kw),
        "gym_vector": lambda: gymnasium.make_vec("infogather/Indoor-v0", num_envs=2, **kw),
    }
    if name == "render_mode":  # gymnasium.make reads render_mode itself before the env exists
        del faces["gym"]
    results = {face: outcome(make) for face, make in faces.items()}
    kinds = {face: r[0] for face, r in results.items()}
    event(f"{name}: {kinds['parallel']}")
    assert len(set(kinds.values())) == 1, kinds  # every face accepts, or every face refuses
    kind, env = results["parallel"]
    if kind == "error":
        assert name in env, env
        assert len({r[1] for r in results.values()}) == 1  # the same message
        return
    if name == "max_cycles":
        assert is_int(value) and env.max_cycles == value and type(env.max_cycles) is int
    elif name in ("team_reward", "centralized_reference"):
        assert isinstance(value, (bool, np.bool_)) and getattr(env, name) is bool(value)
    elif name == "reward":
        assert isinstance(value, str) and env.reward_mode == value
    elif name == "render_mode":
        assert value is None or isinstance(value, str) and env.render_mode == value
    elif value is not None:  # failures
        assert all(isinstance(k, str) and is_int(s) for k, s in value.items())
        assert env.failures == {a: int(s) for a, s in value.items()}
        assert {env.possible_agents[i]: int(s) for i, s in enumerate(env.fail_step) if s} == env.failures


@settings(PROPERTY, max_examples=20)
@given(n=scalars)
def test_any_num_envs_is_used_exactly_or_refused_by_name(n):
    for make in (lambda: infogather_v0.vector_env(n, **MINIMAL),
                 lambda: gymnasium.make_vec("infogather/Indoor-v0", num_envs=n, **MINIMAL)):
        kind, got = outcome(make)
        if kind == "error":
            assert "num_envs" in got, got
        else:
            assert is_int(n) and got.num_envs == n and type(got.num_envs) is int


# ------------------------------------------------------------------ seeds, every face
_FACES = {
    "parallel": infogather_v0.parallel_env(max_cycles=50, **MINIMAL),
    "gym": gymnasium.make("infogather/Indoor-v0", max_cycles=50, **MINIMAL),
    "vector": infogather_v0.vector_env(2, max_cycles=50, **MINIMAL),
    "gym_vector": gymnasium.make_vec("infogather/Indoor-v0", num_envs=2, max_cycles=50, **MINIMAL),
}
_AEC = infogather_v0.env(max_cycles=50, **MINIMAL)
for _face in (*_FACES.values(), _AEC):
    _face.reset(seed=0)
_SEEDS = st.one_of(scalars, st.integers(0, 2**80), st.integers(2**63 - 3, 2**64 + 3))


def _reset_obs(face, seed):
    if face == "parallel":
        obs, _ = _FACES[face].reset(seed=seed)
        return np.stack([obs[a] for a in _FACES[face].possible_agents])
    obs, _ = _FACES[face].reset(seed=seed)
    return np.asarray(obs)


@settings(PROPERTY, max_examples=30)
@given(seed=_SEEDS)
def test_any_seed_is_accepted_or_refused_alike_by_every_face(seed):
    ok = seed is None or (is_int(seed) and seed >= 0)  # gymnasium.utils.seeding's rule
    got = {}
    for face in _FACES:
        kind, obs = outcome(lambda face=face: _reset_obs(face, seed))
        if kind == "error":
            assert "seed" in obs, obs
        got[face] = kind
        if kind == "ok" and seed is not None:
            got[face + "_obs"] = obs
    kind, msg = outcome(lambda: _AEC.reset(seed=seed))
    assert kind == got["parallel"] and (kind == "ok" or "seed" in msg)
    assert {got[f] for f in _FACES} == {"ok" if ok else "error"}, got
    if ok and seed is not None:  # world 0 of the vector faces is the single env with the seed
        single = got["parallel_obs"]
        np.testing.assert_array_equal(got["vector_obs"][0], single)
        np.testing.assert_array_equal(got["gym_obs"], single.reshape(-1))
        np.testing.assert_array_equal(got["gym_vector_obs"][0], single.reshape(-1))


# ------------------------------------------------------------------ actions, every face
_elements = st.one_of(st.floats(-3, 3), st.integers(-2**62, 2**62), st.sampled_from(
    [math.nan, math.inf, True, np.True_, 1j, "0.5", None, np.float32(0.25), np.int8(-1)]))
_dtypes = st.sampled_from([np.float64, np.float32, np.int64, np.uint8, np.bool_, np.complex128,
                           "U3", object])


def actions_of(shape):
    n = int(np.prod(shape))
    good = st.lists(st.floats(-2, 2), min_size=n, max_size=n).map(lambda v: np.reshape(v, shape))
    return st.one_of(
        good,
        good.map(lambda a: a.tolist()),
        good.map(lambda a: np.ma.masked_array(a)),
        st.tuples(good, _dtypes).map(lambda t: t[0].astype(t[1])),
        st.tuples(good, st.integers(0, n - 1), _elements).map(lambda t: _with_element(*t)),
        st.lists(_elements, max_size=4),
        _elements,
        good.map(lambda a: a.reshape(-1)[:-1]),
    )


def _with_element(a, k, element):
    lst = a.reshape(-1).tolist()
    lst[k] = element
    return np.reshape(np.array(lst, dtype=object), a.shape).tolist()


def _inner(face):
    """The env that holds the face's state: the parallel env, or the vector env."""
    env = _FACES[face]
    if face == "gym":
        return env.unwrapped.vector_env.vector_env
    return env.unwrapped.vector_env if face == "gym_vector" else env


def _snapshot(face):
    if face == "aec":
        return _AEC.state().copy(), _AEC.agent_selection
    inner = _inner(face)
    if face == "parallel":
        return inner.state().copy(), inner.num_steps
    return inner.state().copy(), inner._state.num_steps.copy()


def _shape(face):
    return {"parallel": (2,), "aec": (2,), "gym": (10,), "vector": (2, 5, 2),
            "gym_vector": (2, 10)}[face]


def _step(face, action):
    if face == "parallel":
        return _FACES[face].step({"robot_3": action})
    if face == "aec":
        return _AEC.step(action)
    return _FACES[face].step(action)


@PROPERTY
@given(face=st.sampled_from(["parallel", "aec", "gym", "vector", "gym_vector"]), data=st.data())
def test_any_action_steps_every_face_or_is_refused_leaving_it_unchanged(face, data):
    _ensure_live(face)
    action = data.draw(actions_of(_shape(face)), label="action")
    before = _snapshot(face)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning or RuntimeWarning on the way
        kind, msg = outcome(lambda: _step(face, action))
    assert kind == ("ok" if finite_array(action, _shape(face)) else "error"), (kind, msg, action)
    event(f"{face}: {kind}")
    if kind == "error":
        assert "action" in msg, msg
        after = _snapshot(face)
        np.testing.assert_array_equal(after[0], before[0])
        assert np.all(np.asarray(after[1] == before[1]))


def _ensure_live(face):
    """Reset a face whose episode has not started or has ended."""
    if face == "aec":
        if not _AEC.agents or any(_AEC.terminations.values()) or any(_AEC.truncations.values()):
            _AEC.reset(seed=0)
        return
    inner = _inner(face)
    if (inner.agents == []) if face == "parallel" else inner._state is None:
        _FACES[face].reset(seed=0)


# ------------------------------------------------------------------ unknown agents
@settings(PROPERTY, max_examples=20)
@given(agent=st.one_of(st.text(max_size=9), st.sampled_from(["robot_5", "robot_-1", " robot_0"]),
                       scalars))
def test_unknown_agents_raise_one_error_naming_them_on_every_call(agent):
    env = _FACES["parallel"]
    if not env.agents:
        env.reset(seed=0)
    known = isinstance(agent, str) and agent in env.possible_agents
    calls = {
        "observation_space": lambda: env.observation_space(agent),
        "action_space": lambda: env.action_space(agent),
        "utility": lambda: env.utility(agent),
        "utility_gradient": lambda: env.utility_gradient(agent),
        "observe": lambda: _AEC.observe(agent),
        "aec_observation_space": lambda: _AEC.observation_space(agent),
        "step": lambda: env.step({agent: np.zeros(2)}),
    }
    for name, call in calls.items():
        if known:
            call()
            continue
        with pytest.raises(UnknownAgentError) as err:
            call()
        assert isinstance(err.value, ValueError) and isinstance(err.value, KeyError), name
        assert repr(agent)[:20] in str(err.value), (name, str(err.value))


# ------------------------------------------------------------------ the gradient bound G_max
def falloff_factor_on_a_grid(p_max, q_0, profile, n=200_001):
    """max over the footprint of ``|dq/dd| r / (q (1 - q))``, from sensors' own q and dq."""
    ends = np.logspace(-12, -3, 500)  # the maximum may be at either end of the footprint
    s = np.concatenate([np.linspace(0.0, 1.0, n, endpoint=False), ends, 1.0 - ends])
    centers = np.zeros((1, 2))
    positions = np.stack([s, np.zeros_like(s)], axis=1)  # radius 1: d = s
    q, dq = sensors.accuracy_and_gradient(positions, centers, np.ones(len(s)), np.full(len(s), p_max),
                                          q_0, profile)
    q, slope = q[:, 0], np.abs(dq[:, 0, 0])
    return float((slope / (q * (1.0 - q))).max())


def cells_in_reach_brute_force(centers, r):
    d = np.linalg.norm(centers[:, None] - centers[None], axis=-1)
    return int((d <= 2 * r).sum(axis=1).max())


def gradient_bound_from_its_derivation(sc):
    """``max_i K(r_i) phi_i / r_i * (U_max + 2/e)`` bits/m, each factor computed afresh."""
    u_max_bits = min(math.log2(sc.n_state_samples), math.log2(sc.n_obs_samples),
                     sc.n_cells * math.log2(sc.n_values))
    f_nats = u_max_bits * math.log(2.0) + 2.0 / math.e
    per_robot = [cells_in_reach_brute_force(sc.partition.centers, r)
                 * falloff_factor_on_a_grid(p, 1.0 / sc.n_values, sc.sensor_profile) / r
                 for r, p in zip(sc.sensor_radii, sc.max_accuracy, strict=True)]
    return max(per_robot) * f_nats / math.log(2.0)


@pytest.mark.parametrize("profile", ["quadratic", "smooth_edge"])
@pytest.mark.parametrize("preset, overrides", [
    ("indoor", {}), ("outdoor", {}), ("indoor", {"n_values": 3, "max_accuracy": (0.99,) * 5}),
    ("indoor", {"n_values": 5, "max_accuracy": (0.25, 0.3, 0.5, 0.9, 0.999)}),
    ("indoor", {"max_accuracy": (0.999, 0.6, 0.51, 0.7, 0.95), "n_obs_samples": 8}),
])
def test_gradient_bound_is_its_documented_formula(preset, overrides, profile):
    sc = scenarios.get(preset, sensor_profile=profile, **overrides)
    want = gradient_bound_from_its_derivation(sc)  # a grid maximum: at most the exact one
    got = env_module.gradient_bound_bits(sc)
    assert want <= got * (1 + 1e-12) and got <= want * (1 + 1e-4), (got, want)
    lay = env_module.observation_layout(sc.n_cells, sc.n_values)
    low, high = env_module.observation_bounds(sc)
    np.testing.assert_array_equal(high[lay["utility_gradient"]], [got, got])
    np.testing.assert_array_equal(low[lay["utility_gradient"]], [-got, -got])


@pytest.mark.parametrize("profile", ["quadratic", "smooth_edge"])
@pytest.mark.parametrize("kw", [{"n_state_samples": 24, "n_obs_samples": 24},
                                {"n_state_samples": 64, "n_obs_samples": 6, "n_values": 3,
                                 "max_accuracy": (0.99, 0.9, 0.8, 0.7, 0.6)}])
def test_each_step_of_the_gradient_bound_holds_on_the_env_numbers(kw, profile):
    """|dU/dc| <= sum_m |dq_m/dc| / (q_m (1 - q_m)) * sum |B| (rows of F sum to 0), per robot."""
    env = infogather_v0.parallel_env(start="center", sensor_profile=profile, safety_radius=0.5,
                                     max_cycles=30, **kw)
    env.reset(seed=7)
    rng = np.random.default_rng(7)
    sc, tight = env.scenario, 0.0
    for _ in range(12):
        live = np.flatnonzero(env.active & env.released)
        b = env.field.b
        q, dq = env.sensors.accuracy_and_gradient(env.positions)
        for i in live:
            row = env._field_index[i]
            factor = np.linalg.norm(dq[i], axis=-1) / (q[i] * (1 - q[i]))  # (n_w,)
            bound = factor.sum() * np.abs(b[row]).sum() * information.LOG2E
            grad = np.abs(env.gradient_k[i]).max()
            assert grad <= bound * (1 + 1e-9) + 1e-12
            assert bound <= env_module.gradient_bound_bits(sc) * (1 + 1e-9)
            tight = max(tight, grad / bound if bound > 0 else 0.0)
        env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    assert tight > 0.0  # gradients were not all zero: the inequality was exercised
