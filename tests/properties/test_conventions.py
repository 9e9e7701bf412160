"""PettingZoo / Gymnasium conventions: finite per-slice bounds, the AEC action check, TorchRL."""

import logging
import warnings

import numpy as np
import pytest

from infogather_env import env as env_module
from infogather_env import infogather_v0, information
from infogather_env.gym_view import CentralizedGymEnv
from tests.configs import TINY

# rollouts over which observations and states must stay inside their spaces
SCENARIOS = [
    ("indoor", {"scenario": "indoor", **TINY}),
    ("outdoor", {"scenario": "outdoor", **TINY}),
    ("three_values", {"scenario": "indoor", "n_values": 3, "min_accuracy": 1 / 3, **TINY}),
    ("four_obs_samples", {"scenario": "indoor", "n_state_samples": 64, "n_obs_samples": 4}),
    ("swarm_20", {"scenario": "swarm100", "n_robots": 20, "n_state_samples": 24, "n_obs_samples": 24}),
    ("failure_center", {"scenario": "indoor", "start": "center", "failures": {"robot_2": 3}, **TINY}),
]
IDS = [s[0] for s in SCENARIOS]
KWARGS = [s[1] for s in SCENARIOS]


def _rollout(env, seed, n_steps, policy):
    """Yield (observations, state) after reset and after each step."""
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    yield obs, env.state()
    for _ in range(n_steps):
        if not env.agents:
            return
        obs, *_ = env.step(policy(env, obs, rng))
        yield obs, env.state()


def _random(env, obs, rng):
    # beyond [-1, 1] on purpose: robots are pushed against the arena's walls
    return {a: rng.uniform(-3, 3, 2) for a in env.agents}


def _uphill(env, obs, rng):
    # along the utility gradient, full speed: explores where the gradient is large
    g = env.layout["utility_gradient"]
    return {a: 1e3 * o[g] for a, o in obs.items()}


@pytest.mark.parametrize("kwargs", KWARGS, ids=IDS)
def test_bounds_are_finite_and_one_per_slice(kwargs):
    env = infogather_v0.parallel_env(**kwargs)
    sc, lay = env.scenario, env.layout
    space = env.observation_space("robot_0")
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    assert np.all(np.isfinite(env.state_space.low)) and np.all(np.isfinite(env.state_space.high))
    lo, hi = (np.asarray(b, dtype=np.float32) for b in sc.bounds)
    np.testing.assert_array_equal(space.low[lay["position"]], lo)
    np.testing.assert_array_equal(space.high[lay["position"]], hi)
    centers = sc.partition.centers
    np.testing.assert_allclose(space.low[lay["cell_offsets"]], (centers - hi).ravel(), rtol=1e-6)
    np.testing.assert_allclose(space.high[lay["cell_offsets"]], (centers - lo).ravel(), rtol=1e-6)
    assert space.high[lay["sensor_radius"]][0] == np.float32(max(sc.sensor_radii))
    expected_u = min(
        np.log2(sc.n_state_samples), np.log2(sc.n_obs_samples), sc.n_cells * np.log2(sc.n_values)
    )
    assert space.high[lay["utility"]][0] == pytest.approx(expected_u, rel=1e-6)
    assert space.low[lay["utility"]][0] == 0
    for key in ("n_neighbors", "beta"):
        assert (space.low[lay[key]][0], space.high[lay[key]][0]) == (0, sc.n_robots)
    nr, nw = sc.n_robots, sc.n_cells
    s_hi = env.state_space.high
    np.testing.assert_array_equal(s_hi[: 2 * nr].reshape(nr, 2), np.broadcast_to(hi, (nr, 2)))
    np.testing.assert_array_equal(s_hi[-1 - nw : -1], sc.n_values - 1)  # ground truth
    np.testing.assert_array_equal(s_hi[2 * nr : 3 * nr], 1)  # alive flags


@pytest.mark.parametrize("policy", [_random, _uphill], ids=["random", "uphill"])
@pytest.mark.parametrize("kwargs", KWARGS, ids=IDS)
def test_observations_and_states_stay_inside_their_spaces(kwargs, policy):
    env = infogather_v0.parallel_env(max_cycles=12, **kwargs)
    space, lay = env.observation_space("robot_0"), env.layout
    n_checked = 0
    for seed in (0, 1):
        for obs, state in _rollout(env, seed, 12, policy):
            assert env.state_space.contains(state), np.flatnonzero(
                (state < env.state_space.low) | (state > env.state_space.high)
            )
            for agent, o in obs.items():
                outside = np.flatnonzero((o < space.low) | (o > space.high))
                names = [k for k, sl in lay.items() if set(range(sl.start, sl.stop)) & set(outside)]
                assert space.contains(o), (agent, names, o[outside])
                n_checked += 1
    assert n_checked >= 2 * env.scenario.n_robots * 6


def test_utility_bound_holds_where_it_binds():
    # n_y = 4: the binding term is log2 n_y = 2 bits (log2 n_x = 8, n_w log2 V = 10): the
    # mutual information with a 4-valued index stays below it, informative robots above 0
    env = infogather_v0.parallel_env(n_state_samples=256, n_obs_samples=4, start="center")
    lay = env.layout
    assert env.observation_space("robot_0").high[lay["utility"]][0] == 2.0
    obs, _ = env.reset(seed=0)
    u = np.array([o[lay["utility"]][0] for o in obs.values()])
    assert np.all(u <= 2.0) and np.all(u > 0)


@pytest.mark.parametrize("profile", ["quadratic", "smooth_edge"])
@pytest.mark.parametrize("kwargs", [KWARGS[0], KWARGS[2]], ids=[IDS[0], IDS[2]])
def test_gradient_bound_derivation_steps(kwargs, profile):
    """The inequalities behind U_max and G_max, on the env's own B and gradient (nats)."""
    env = infogather_v0.parallel_env(start="center", sensor_profile=profile, **kwargs)
    env.reset(seed=4)
    rng = np.random.default_rng(4)
    for _ in range(4):
        b = env.field.b[: len(env.agents)]
        u = b.sum(axis=(1, 2))
        # sum |B| <= U + 2/e: every negative term w p log(p/m) >= -w m / e
        assert np.all(np.abs(b).sum(axis=(1, 2)) <= u + 2 / np.e + 1e-12)
        # U(c_k) is a mutual information: 0 <= U <= log min(n_x, n_y, V**n_w)
        assert np.all(u >= -1e-12)
        assert np.all(u * information.LOG2E <= env_module.utility_bound_bits(env.scenario) + 1e-9)
        env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    g_max = env_module.gradient_bound_bits(env.scenario)
    assert np.all(np.abs(env.gradient_k) <= g_max)


def test_gym_view_check_env_without_warnings():
    from gymnasium.utils.env_checker import check_env

    env = CentralizedGymEnv("indoor", max_cycles=6, **TINY)
    assert np.all(np.isfinite(env.observation_space.low))
    assert np.all(np.isfinite(env.observation_space.high))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "infinite bounds" warning, no other warning
        check_env(env, skip_render_check=True)


def test_gym_view_docstring_table_shapes():
    import re

    from infogather_env import gym_view

    for env_id, preset in gym_view.GYM_IDS.items():
        pattern = rf"``{re.escape(env_id)}``.*\|\s*``(\(.+?\))``\s*\|\s*``(\(.+?\))``"
        row = re.search(pattern, gym_view.__doc__)
        assert row, env_id
        env = CentralizedGymEnv(preset, n_state_samples=8, n_obs_samples=8)
        assert env.action_space.shape == eval(row.group(1))  # noqa: S307
        assert env.observation_space.shape == eval(row.group(2))  # noqa: S307


# ------------------------------------------------------------------ AEC
AEC_BAD = [
    ("shape", np.zeros(3)),
    ("nan", np.array([np.nan, 0.0])),
    ("string", "left"),
    ("bool", np.array([True, False])),
    ("complex", np.array([1j, 0])),
    ("masked", np.ma.masked_array([0.1, 0.2], mask=[0, 1])),
    ("none", None),
]


@pytest.mark.parametrize("bad", [b[1] for b in AEC_BAD], ids=[b[0] for b in AEC_BAD])
def test_aec_bad_action_raises_value_error_and_keeps_the_turn(bad):
    aec = infogather_v0.env(max_cycles=3, **TINY)
    aec.reset(seed=0)
    before = aec.state().copy()
    with pytest.raises(ValueError, match="robot_0"):
        aec.step(bad)
    assert aec.agent_selection == "robot_0"
    np.testing.assert_array_equal(aec.state(), before)
    aec.step(np.zeros(2, np.float32))  # the episode goes on
    assert aec.agent_selection == "robot_1"


def test_aec_float64_and_out_of_range_actions_are_silent(caplog):
    aec = infogather_v0.env(max_cycles=3, **TINY)
    aec.reset(seed=0)
    n_live = 0
    with warnings.catch_warnings(), caplog.at_level(logging.DEBUG):
        warnings.simplefilter("error")
        for _agent in aec.agent_iter():
            _, _, term, trunc, _ = aec.last()
            aec.step(None if term or trunc else np.array([2.5, -0.25], dtype=np.float64))
            n_live += not (term or trunc)
    assert n_live == 3 * 5
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING], caplog.text


def test_aec_clips_like_the_parallel_env():
    aec = infogather_v0.env(max_cycles=3, **TINY)
    par = infogather_v0.parallel_env(max_cycles=3, **TINY)
    aec.reset(seed=5)
    par.reset(seed=5)
    act = np.array([3.0, -0.5])
    for _ in range(5):
        aec.step(act)
    par.step({a: np.clip(act, -1, 1).astype(np.float32) for a in par.agents})
    np.testing.assert_array_equal(aec.state(), par.state())


# ------------------------------------------------------------------ TorchRL
@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested using version")
def test_torchrl_pettingzoo_wrapper_rolls_out():
    pytest.importorskip("torchrl")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    par = infogather_v0.parallel_env(max_cycles=5, **TINY)
    env = PettingZooWrapper(env=par, return_state=True, use_mask=False, seed=0)
    td = env.rollout(4)
    assert td.batch_size[0] == 4
    obs = td["robot", "observation"]
    assert tuple(obs.shape) == (4, 5, par.observation_space("robot_0").shape[0])
    assert tuple(td["state"].shape) == (4, par.state_space.shape[0])
    space = par.observation_space("robot_0")
    o = obs.numpy()
    assert np.all((o >= space.low) & (o <= space.high))


def test_rounding_below_zero_is_clipped_out_of_the_observed_utility():
    # robots far from every cell: U(c_k) = 0 exactly in theory, and sum B rounds to about
    # -2e-15 for some robots; the observation must stay in its space (low = 0)
    far = [[x, -30.0] for x in (0.0, 3.0, 6.0, 9.0, 12.0)]
    env = infogather_v0.parallel_env(
        start=far, arena=((-40, -40), (40, 40)), n_state_samples=32, n_obs_samples=32
    )
    lay, space = env.layout, env.observation_space("robot_0")
    obs, _ = env.reset(seed=0)
    lowest = 0.0
    for _ in range(3):
        assert np.all(np.abs(env.utility_k) < 1e-12)
        lowest = min(lowest, env.utility_k.min())
        for o in obs.values():
            assert 0.0 <= o[lay["utility"]][0] < 1e-12 and space.contains(o)
        obs, *_ = env.step({a: np.zeros(2) for a in env.agents})
    assert lowest < 0  # the case the clip exists for
