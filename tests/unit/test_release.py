"""The release schedule (Scenario.release_interval; env module docstring, "Release schedule")."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from baselines import GradientPolicy
from infogather_env import consensus, scenarios
from infogather_env.env import InfoGatherEnv
from infogather_env.rollout import run_episode
from tests.configs import TINY

#: swarm100 cut to six robots, two consensus rounds: a release schedule that fits a short episode
SIX_ROBOTS = {**TINY, "n_robots": 6, "n_consensus_rounds": 2}


def trajectory(env, steps, seed=3):
    """Positions, entropies, betas and rewards of a GradientPolicy run: arrays per step."""
    obs, _ = env.reset(seed=seed)
    policy = GradientPolicy(env)
    out = [(env.positions.copy(), env.entropy.copy(), env.beta.copy(), np.zeros(len(env.beta)))]
    for _ in range(steps):
        obs, rew, *_ = env.step(policy.actions(obs))
        out.append((env.positions.copy(), env.entropy.copy(), env.beta.copy(),
                    np.array([rew[a] for a in env.possible_agents])))
    return [np.array(x) for x in zip(*out)]


def test_default_is_all_at_once_and_bit_identical_to_the_unmasked_code(monkeypatch):
    sc = scenarios.get("swarm100", **SIX_ROBOTS)
    assert sc.release_interval == 0
    masked = trajectory(InfoGatherEnv(sc, max_cycles=12), 12)
    # the code path without a release mask: participating == alive
    monkeypatch.setattr(InfoGatherEnv, "_participating", property(lambda self: self.active))
    plain = trajectory(InfoGatherEnv(sc, max_cycles=12), 12)
    for a, b in zip(masked, plain):
        np.testing.assert_array_equal(a, b)
    assert masked[0][-1].std(axis=0).max() > 0.05  # the swarm did move apart (not a trivial run)


def test_single_robot_is_released_at_once_for_any_interval():
    runs = [trajectory(InfoGatherEnv("swarm100", n_robots=1, n_state_samples=50, n_obs_samples=50,
                                     release_interval=k, max_cycles=6), 6) for k in (0, 4)]
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("k", [1, 2])
def test_unreleased_robots_neither_move_sense_nor_communicate(k):
    env = InfoGatherEnv("swarm100", release_interval=k, max_cycles=14, **SIX_ROBOTS)
    sc = env.scenario
    obs, infos = env.reset(seed=0)
    assert env.agents == env.possible_agents  # everyone is an agent from the reset on
    start, entropy0 = env.positions.copy(), env.entropy.copy()
    prior = sc.n_cells * np.log2(sc.n_values)  # stratified uniform prior: n_w bits
    lay = env.layout
    rewards = {a: 0.0 for a in env.agents}
    for t in range(14):
        release = np.arange(sc.n_robots) * k
        waiting = release > t
        np.testing.assert_array_equal(env.released, ~waiting)
        # links only between released robots, exactly the disk graph among them
        rel = np.flatnonzero(~waiting)
        expect = np.zeros_like(env.adjacency)
        expect[np.ix_(rel, rel)] = consensus.disk_graph(env.positions[rel], sc.comm_radius)
        np.testing.assert_array_equal(env.adjacency, expect)
        for i, a in enumerate(env.possible_agents):
            o, info = obs[a], infos[a]
            assert info["released"] == (not waiting[i])
            if waiting[i]:
                np.testing.assert_array_equal(env.positions[i], start[i])
                assert env.entropy[i] == entropy0[i]  # the belief is untouched
                assert abs(env.entropy[i] - prior) < 1e-12
                assert info["n_neighbors"] == 0 and info["beta"] == 0.0
                assert o[lay["beta"]][0] == 0.0 and o[lay["n_neighbors"]][0] == 0.0
                assert o[lay["utility"]][0] == 0.0 and np.all(o[lay["utility_gradient"]] == 0.0)
                assert rewards[a] == 0.0
                with pytest.raises(ValueError, match="released"):
                    env.utility(a)
            else:
                # released: fused with everyone released in range (beta >= 1 flags it)
                assert info["beta"] >= 1.0
                assert info["n_neighbors"] == expect[i].sum()
                if t > release[i]:  # it has moved and observed since its release
                    assert not np.array_equal(env.positions[i], start[i])
                    assert env.entropy[i] < prior - 1e-3
        # unreleased robots are told to move: their actions are ignored
        obs, rewards, _, _, infos = env.step({a: np.ones(2) for a in env.agents})
    assert env.released.all()


def test_released_robots_keep_the_safety_radius():
    """Waiting robots are out of the pymunk space (they block nobody); once released, the
    physics' projection pushes a newcomer out of any overlap and keeps the radius after."""
    env = InfoGatherEnv("indoor", release_interval=2, max_cycles=20, n_state_samples=50,
                        n_obs_samples=50, start="center")
    obs, _ = env.reset(seed=1)
    policy = GradientPolicy(env)
    r = env.scenario.safety_radius
    lo, hi = np.asarray(env.scenario.bounds)

    def distances(p):
        return np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p)) * 1e9

    overlapped = False
    for _ in range(20):
        moving = env.released.copy()  # the robots in the space during this step
        before = distances(env.positions[moving])
        obs, *_ = env.step(policy.actions(obs))
        after = distances(env.positions[moving])
        overlapped |= bool((before < r - 1e-9).any())
        # pairs feasible at the step's start stay feasible (physics.py's guarantee)
        assert np.all(after[before >= r - 1e-9] >= r - 1e-9)
        assert np.all(env.positions >= lo - 1e-12) and np.all(env.positions <= hi + 1e-12)
    assert overlapped  # a robot was released into another's footprint: the case is exercised
    assert distances(env.positions).min() >= r - 1e-9  # and every overlap was resolved


def test_episode_log_records_waiting_robots_with_beta_zero():
    env = InfoGatherEnv("swarm100", release_interval=3, max_cycles=8, **SIX_ROBOTS)
    log = run_episode(env, GradientPolicy(env), seed=0)
    waiting = np.arange(6)[None, :] * 3 > np.arange(9)[:, None]  # (T + 1, n_robots)
    np.testing.assert_array_equal(log.beta == 0, waiting)
    np.testing.assert_allclose(log.entropy_bits[waiting], 10.0, atol=1e-12)  # the prior
    np.testing.assert_array_equal(log.rewards[waiting[:-1]], 0.0)


def test_pettingzoo_api_with_a_release_schedule():
    parallel_api_test(InfoGatherEnv("swarm100", release_interval=2, max_cycles=10, **SIX_ROBOTS),
                      num_cycles=10)


def test_staggered_preset():
    sc = scenarios.get("swarm100_staggered")
    assert sc == scenarios.get("swarm100").replace(release_interval=1)
    assert "swarm100_staggered" in scenarios.names()
    with pytest.raises(ValueError, match="release_interval"):
        scenarios.get("swarm100", release_interval=-2)


def test_resample_sensors_draws_pairs_from_the_set_at_every_reset():
    env = InfoGatherEnv("swarm100", resample_sensors=True, n_state_samples=20, n_obs_samples=20)
    sc = env.scenario
    pairs = set(zip(sc.sensor_radii, sc.max_accuracy))
    drawn = []
    for seed in (0, 1, 0):
        env.reset(seed=seed)
        got = list(zip(env.sensors.radii, env.sensors.max_accuracy))
        assert set(got) <= pairs  # radius and accuracy stay paired as in the set
        drawn.append(got)
    assert drawn[0] != drawn[1] and drawn[0] == drawn[2]  # anew per run, seeded
    fixed = InfoGatherEnv("swarm100", n_state_samples=20, n_obs_samples=20)
    fixed.reset(seed=1)
    assert list(fixed.sensors.radii) == list(sc.sensor_radii)  # default: the preset's sensors
