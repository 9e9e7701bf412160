"""Tests of the scripted baselines: valid actions, the paper's controller, coverage, behaviour."""

import numpy as np
import pytest

from baselines import GradientPolicy, LawnmowerPolicy, RandomPolicy, StaticPolicy, make_policy
from infogather_env import infogather_v0, observation_layout

LN2 = np.log(2.0)
POLICIES = {
    "gradient": GradientPolicy,
    "random": lambda env: RandomPolicy(env, seed=0),
    "static": StaticPolicy,
    "lawnmower": LawnmowerPolicy,
}
SETTINGS = [
    ("indoor", {}),
    ("outdoor", {}),
    ("indoor", {"n_robots": 8, "failures": {"robot_1": 3, "robot_6": 5}}),
    ("swarm100_spread", {"n_robots": 20}),
]
SETTING_IDS = ["indoor", "outdoor", "indoor_8_failures", "swarm20"]


@pytest.mark.parametrize("scenario, kwargs", SETTINGS, ids=SETTING_IDS)
@pytest.mark.parametrize("policy_name", list(POLICIES))
def test_actions_in_action_space(make_env, policy_name, scenario, kwargs):
    env = make_env(scenario, max_cycles=8, **kwargs)
    policy = POLICIES[policy_name](env)
    obs, _ = env.reset(seed=0)
    policy.reset()
    while env.agents:
        actions = policy.actions(obs)
        assert set(actions) == set(env.agents)
        for a, act in actions.items():
            act = np.asarray(act)
            assert act.shape == (2,) and np.all(np.isfinite(act)), (a, act)
            assert env.action_space(a).contains(act), (a, act)
        obs, *_ = env.step(actions)
        obs = {a: o for a, o in obs.items() if a in env.agents}
    assert policy.actions({}) == {}


def test_make_policy():
    env = infogather_v0.parallel_env(n_state_samples=16, n_obs_samples=16)
    for name, cls in [("gradient", GradientPolicy), ("random", RandomPolicy),
                      ("static", StaticPolicy), ("lawnmower", LawnmowerPolicy)]:
        assert isinstance(make_policy(name, env), cls)
    assert make_policy("random", env, seed=3).seed == 3
    with pytest.raises(ValueError, match="policy"):
        make_policy("greedy", env)


def test_random_policy_seeding(make_env):
    env = make_env()
    obs, _ = env.reset(seed=0)
    p1, p2, p3 = RandomPolicy(env, seed=5), RandomPolicy(env, seed=5), RandomPolicy(env, seed=6)
    first = [p1.actions(obs) for _ in range(3)]
    second = [p2.actions(obs) for _ in range(3)]
    for a1, a2 in zip(first, second):
        for a in a1:
            np.testing.assert_array_equal(a1[a], a2[a])
    other = p3.actions(obs)
    assert any(not np.array_equal(first[0][a], other[a]) for a in obs)
    # reset restarts the stream
    p1.reset()
    again = p1.actions(obs)
    for a in obs:
        np.testing.assert_array_equal(again[a], first[0][a])
    # the actions spread over the whole box: 2010 uniform(-1, 1) coordinates all stay above -0.9
    # with probability 0.95^2010 < 1e-44 (the same for the maximum)
    many = np.stack([RandomPolicy(env, seed=1).actions(obs)[a] for a in obs])
    big = np.concatenate([many] + [np.stack(list(p3.actions(obs).values())) for _ in range(200)])
    assert big.min() < -0.9 and big.max() > 0.9


def test_static_policy_stays(make_env):
    env = make_env(max_cycles=5)
    obs, _ = env.reset(seed=0)
    start = env.unwrapped.positions.copy()
    policy = StaticPolicy(env)
    while env.agents:
        actions = policy.actions(obs)
        assert all(np.array_equal(a, [0, 0]) for a in actions.values())
        obs, *_ = env.step(actions)
    np.testing.assert_array_equal(env.unwrapped.positions, start)


@pytest.mark.parametrize("scenario, gain", [("indoor", None), ("outdoor", None), ("indoor", 2.5)])
def test_gradient_policy_is_eq_13(make_env, scenario, gain):
    env = make_env(scenario, max_cycles=12)
    u = env.unwrapped
    sc = u.scenario
    lay = observation_layout(sc.n_cells, sc.n_values)
    policy = GradientPolicy(env, gain=gain)
    gamma = sc.control_gain if gain is None else gain
    assert policy.gain == gamma
    obs, _ = env.reset(seed=1)
    n_uphill = n_clipped = 0
    for _ in range(10):
        actions = policy.actions(obs)
        for a, act in actions.items():
            grad_bits = obs[a][lay["utility_gradient"]].astype(np.float64)
            # eq. (13): u = gamma dU/dc (nats per metre), as a fraction of max_speed, clipped
            expected = np.clip(gamma * LN2 * grad_bits / sc.max_speed, -1.0, 1.0)
            np.testing.assert_allclose(act, expected, rtol=1e-6, atol=1e-7)
            n_clipped += bool(np.any(np.abs(expected) == 1.0))
            # it points uphill on the robot's own utility
            grad = u.utility_gradient(a)
            if np.linalg.norm(grad) > 1e-6:
                p = u.positions[int(a.split("_")[1])]
                direction = np.asarray(act, np.float64)
                h = 1e-4 * max(sc.sensor_radii) / np.linalg.norm(direction)
                assert u.utility(a, p + h * direction) > u.utility(a, p), (a, grad, act)
                assert direction @ grad > 0
                n_uphill += 1
            else:
                np.testing.assert_allclose(act, 0.0, atol=1e-4)
        obs, *_ = env.step(actions)
    assert n_uphill >= 10  # not vacuous


@pytest.mark.parametrize("scenario, steps", [("indoor", 120), ("outdoor", 80)])
def test_lawnmower_covers_every_cell(make_env, scenario, steps):
    env = make_env(scenario, max_cycles=steps, n_state_samples=16, n_obs_samples=16)
    sc = env.unwrapped.scenario
    centers = sc.partition.centers
    radii = np.asarray(sc.sensor_radii)
    policy = LawnmowerPolicy(env)
    obs, _ = env.reset(seed=0)
    seen = np.zeros(sc.n_cells, dtype=bool)
    path = [env.unwrapped.positions.copy()]
    while env.agents:
        obs, *_ = env.step(policy.actions(obs))
        pos = env.unwrapped.positions
        path.append(pos.copy())
        d = np.linalg.norm(pos[:, None] - centers[None], axis=-1)
        seen |= (d < radii[:, None]).any(axis=0)
    assert seen.all(), f"cells never under a sensor: {np.flatnonzero(~seen)}"
    # and it keeps sweeping (robots travel, not stuck at a waypoint)
    travelled = np.linalg.norm(np.diff(np.array(path), axis=0), axis=-1).sum(axis=0)
    assert np.all(travelled > 0.5 * steps * sc.max_step)


def run(policy_name, seed, steps=100):
    """Full-size indoor episode; returns (initial, final) mean entropy in bits."""
    env = infogather_v0.parallel_env(scenario="indoor", max_cycles=steps)
    policy = RandomPolicy(env, seed=seed) if policy_name == "random" else POLICIES[policy_name](env)
    obs, infos = env.reset(seed=seed)
    initial = np.mean([i["entropy_bits"] for i in infos.values()])
    while env.agents:
        obs, _, _, _, infos = env.step(policy.actions(obs))
    return initial, np.mean([i["entropy_bits"] for i in infos.values()])


@pytest.mark.slow
def test_gradient_beats_the_baselines_indoor():
    """The paper's controller gathers more information than the non-information baselines.

    3 seeds x 100 steps on the full indoor preset (n_x = n_y = 500). Final entropies (bits) per
    seed when the thresholds were last checked: gradient 3.19, 3.03, 3.14 (mean 3.12, seed sd
    0.08); lawnmower 3.92, 3.94, 3.85 (3.91, sd 0.05); random 8.20, 7.65, 9.31 (8.39, sd 0.85);
    static 8.64, 9.24, 8.59 (8.82, sd 0.36); initial exactly 10. The closest comparison,
    gradient < lawnmower, holds by 0.79 bits = 14 standard errors of the difference of the
    3-seed means (sqrt(0.08^2 + 0.05^2) / sqrt(3) = 0.056); gradient < 0.6 x initial = 6 bits
    by 2.9 bits = 60 standard errors (0.048).
    """
    seeds = (0, 1, 2)
    results = {name: [run(name, s) for s in seeds] for name in POLICIES}
    initial = np.array([r[0] for rs in results.values() for r in rs])
    final = {name: np.mean([r[1] for r in rs]) for name, rs in results.items()}
    summary = ", ".join(f"{k} {v:.3f}" for k, v in final.items())
    print(f"\nmean final entropy (bits): {summary}; initial {initial.mean():.3f}")
    # the stratified prior: exactly n_w = 10 bits (test_env.test_initial_entropy_is_exactly_...)
    np.testing.assert_allclose(initial, 10.0, atol=1e-9)
    for name in ("random", "static", "lawnmower"):
        assert final["gradient"] < final[name], summary
    assert final["gradient"] < 0.6 * initial.mean(), summary
