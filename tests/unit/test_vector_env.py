"""Tests of infogather_v0.vector_env: world k equals parallel_env reset with seed s + k.

``parallel_env`` is itself the engine's one-world case, so the main oracle test also runs each
world against ``reference_env.ReferenceEnv``, the single environment's timeline written out
without the engine (tests/oracles/reference_env.py).
"""

import numpy as np
import pytest

from infogather_env import InfoGatherVectorEnv, infogather_v0
from tests.configs import SMALL
from tests.oracles.reference_env import ReferenceEnv

# float32 observations of the same float64 numbers, up to rounding in the consensus products
RTOL, ATOL = 2e-6, 1e-6


def random_actions(n_steps, n_worlds, n_robots, seed=0):
    """Commands ``(n_steps, n_worlds, n_robots, 2)``, some out of range (they are clipped)."""
    return np.random.default_rng(seed).uniform(-1.3, 1.3, (n_steps, n_worlds, n_robots, 2))


def compare(venv_out, single_out, k):
    """World ``k`` of a vector step against one parallel_env step (live agents only)."""
    obs, rewards, terms, truncs, infos = venv_out
    s_obs, s_rew, s_term, s_trunc, s_infos = single_out
    final = infos.get("_final", np.zeros(len(obs), dtype=bool))[k]
    src_obs = infos["final_observation"] if final else obs
    src_infos = infos["final_info"] if final else infos
    for agent in s_obs:
        i = int(agent.split("_")[1])
        np.testing.assert_allclose(src_obs[k, i], s_obs[agent], rtol=RTOL, atol=ATOL, err_msg=agent)
        np.testing.assert_allclose(rewards[k, i], s_rew[agent], rtol=1e-6, atol=1e-9, err_msg=agent)
        assert terms[k, i] == s_term[agent] and truncs[k, i] == s_trunc[agent]
        for key, val in s_infos[agent].items():
            np.testing.assert_allclose(src_infos[key][k, i], val, rtol=1e-6, atol=1e-9, err_msg=key)


def check_against_singles(n_worlds, n_steps, seed=5, single=infogather_v0.parallel_env, **kw):
    """Run a vector env and one ``single`` env per world side by side; compare every output."""
    venv = infogather_v0.vector_env(n_worlds, **kw)
    obs, infos = venv.reset(seed=seed)
    singles = [single(**kw) for _ in range(n_worlds)]
    for k, env in enumerate(singles):
        s_obs, s_infos = env.reset(seed=seed + k)
        compare((obs, np.zeros(obs.shape[:2]), *np.zeros((2, *obs.shape[:2]), bool), infos),
                (s_obs, dict.fromkeys(s_obs, 0.0), *[dict.fromkeys(s_obs, False)] * 2, s_infos), k)
    actions = random_actions(n_steps, n_worlds, len(venv.possible_agents))
    for a in actions:
        out = venv.step(a)
        for k, env in enumerate(singles):
            compare(out, env.step({agent: a[k, env._index[agent]] for agent in env.agents}), k)
    return venv, singles


@pytest.mark.parametrize(
    "kw",
    [
        {"scenario": "indoor", "failures": {"robot_1": 4, "robot_3": 9}},
        {"scenario": "outdoor", "reward": "entropy_drop"},
        {"scenario": "swarm100", "n_robots": 12, "team_reward": True},
        {"scenario": "indoor", "n_consensus_rounds": 0, "common_random_numbers": True},
        {"scenario": "indoor", "n_consensus_rounds": 10, "consensus_rule": "metropolis",
         "centralized_reference": True, "failures": {"robot_0": 3}},
        {"scenario": "indoor", "common_random_numbers": True, "reward": "entropy_drop", "team_reward": True},
        {"scenario": "indoor", "dtype": "float32"},
        {"scenario": "swarm100", "n_robots": 8, "release_interval": 2},
        {"scenario": "swarm100", "n_robots": 8, "release_interval": 3, "team_reward": True,
         "failures": {"robot_2": 4, "robot_6": 5}},
        {"scenario": "indoor", "resample_sensors": True},
        {"scenario": "swarm100", "n_robots": 8, "sampled_estimator": "shared_draws"},
        {"scenario": "swarm100", "n_robots": 8, "sampled_estimator": "tempered"},
        # components {0}, {1}, {2, 3, 4} at the start (neighbours 2.30, 2.30, 2.20, 2.20 m apart)
        {"scenario": "indoor", "sampled_estimator": "shared_draws", "comm_radius": 2.25},
        {"scenario": "outdoor", "random_partition": True, "failures": {"robot_1": 6}},
        {"scenario": "outdoor", "random_partition": True, "resample_sensors": True, "dtype": "float32"},
    ],
    ids=["indoor-failures", "outdoor-entropy", "swarm12-team", "rounds0-crn", "rounds10-metro", "crn-team",
         "float32", "release2", "release3-team-failures", "resample-sensors", "shared-draws", "tempered",
         "shared-draws-components", "random-partition", "random-partition-sensors-f32"],
)
@pytest.mark.parametrize("single", [infogather_v0.parallel_env, ReferenceEnv], ids=["engine", "reference"])
def test_each_world_follows_parallel_env_with_its_seed(kw, single):
    venv, singles = check_against_singles(3, 25, single=single, **kw, **SMALL)
    for k, env in enumerate(singles):  # the global state too
        np.testing.assert_allclose(venv.state()[k], env.state(), rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("sampled_estimator", ["paper", "shared_draws"])
def test_release_schedule_on_the_sparse_consensus_path(monkeypatch, sampled_estimator):
    """From consensus.AUTO_SPARSE_MIN robots on the engine runs one block-diagonal consensus
    over the released robots of every world: lowered here so 8 robots take that path."""
    from infogather_env import consensus

    monkeypatch.setattr(consensus, "AUTO_SPARSE_MIN", 4)
    check_against_singles(2, 25, scenario="swarm100", n_robots=8, release_interval=2,
                          sampled_estimator=sampled_estimator, **SMALL)


@pytest.mark.parametrize(
    "kw",
    [{}, {"resample_sensors": True}, {"release_interval": 2, "sampled_estimator": "shared_draws"},
     {"scenario": "outdoor", "random_partition": True}],
    ids=["default", "resample-sensors", "release-shared-draws", "random-partition"],
)
def test_autoreset_restarts_with_the_next_seed_of_the_worlds_stream(kw):
    """Episode e of world k is parallel_env reset with seed s + k + e n: sensors redrawn and
    the release schedule restarted at every automatic reset too."""
    n_worlds, seed, cycles = 2, 7, 6
    kw = {**kw, **SMALL}
    venv = infogather_v0.vector_env(n_worlds, max_cycles=cycles, **kw)
    out = venv.reset(seed=seed)
    actions = random_actions(3 * cycles, n_worlds, 5, seed=3)
    for episode in range(3):
        # episode e of world k is parallel_env reset with seed s + k + e * num_envs
        singles = [infogather_v0.parallel_env(max_cycles=cycles, **kw) for _ in range(n_worlds)]
        for k, env in enumerate(singles):
            first, _ = env.reset(seed=seed + k + episode * n_worlds)
            # the observation returned by reset, or by the previous episode's last step
            for agent, o in first.items():
                np.testing.assert_allclose(out[0][k, int(agent[6:])], o, rtol=RTOL, atol=ATOL)
        for t in range(cycles):
            a = actions[episode * cycles + t]
            out = venv.step(a)
            last = t == cycles - 1
            np.testing.assert_array_equal(out[4]["_final"], [last] * n_worlds)
            assert out[3].all() == last and out[3].any() == last  # truncations
            for k, env in enumerate(singles):
                compare(out, env.step({agent: a[k, env._index[agent]] for agent in env.agents}), k)
        assert np.all(out[4]["final_info"]["entropy_bits"] > 0)
        assert np.all(out[0][:, :, venv.layout["time"]] == 0.0)  # the new episodes' first obs


def test_failed_robots_slots_are_masked_until_their_world_resets():
    venv = infogather_v0.vector_env(2, max_cycles=5, failures={"robot_2": 2}, **SMALL)
    obs, infos = venv.reset(seed=0)
    assert infos["alive"].all()
    for t in range(1, 6):
        obs, rewards, terms, truncs, infos = venv.step(np.full((2, 5, 2), 0.5))
        if t == 2:  # the failing step: its real last observation and reward
            assert terms[:, 2].all() and np.any(obs[:, 2] != 0, axis=-1).all() and np.all(rewards[:, 2] != 0)
        if 2 < t < 5:
            assert terms[:, 2].all() and np.all(obs[:, 2] == 0) and np.all(rewards[:, 2] == 0)
            assert not infos["alive"][:, 2].any() and np.all(infos["entropy_bits"][:, 2] == 0)
        assert not terms[:, [0, 1, 3, 4]].any() and not truncs[:, 2].any()
    assert infos["_final"].all() and infos["alive"].all()  # reset: robot_2 is back
    assert np.any(obs[:, 2] != 0, axis=-1).all()


def test_all_robots_failed_ends_the_episode():
    venv = infogather_v0.vector_env(2, failures={f"robot_{i}": 2 for i in range(5)}, **SMALL)
    venv.reset(seed=1)
    _, _, terms, truncs, infos = venv.step(np.zeros((2, 5, 2)))
    assert not infos["_final"].any()
    _, _, terms, truncs, infos = venv.step(np.zeros((2, 5, 2)))
    assert terms.all() and not truncs.any() and infos["_final"].all() and infos["alive"].all()


def test_actions_are_validated_before_any_state_changes_and_clipped():
    venv = infogather_v0.vector_env(2, **SMALL)
    twin = infogather_v0.vector_env(2, **SMALL)
    venv.reset(seed=3)
    twin.reset(seed=3)
    for bad in (np.zeros((2, 5)), np.zeros((3, 5, 2)), np.full((2, 5, 2), np.nan), "left"):
        with pytest.raises(ValueError, match="actions"):
            venv.step(bad)
    inf = np.zeros((2, 5, 2))
    inf[1, 3, 0] = np.inf
    with pytest.raises(ValueError, match="actions"):
        venv.step(inf)
    a = np.full((2, 5, 2), 7.0)
    a[0, 0] = -3.0
    got, want = venv.step(a), twin.step(np.clip(a, -1, 1))
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])


@pytest.mark.parametrize(
    "kwargs, message",
    [({"num_envs": 0}, "num_envs"), ({"reward": "bits"}, "reward"), ({"max_cycles": 0}, "max_cycles"),
     ({"failures": {"robot_9": 1}}, "failures"), ({"n_robots": 0}, "n_robots"),
     ({"render_mode": "video"}, "render_mode")],
)
def test_invalid_options(kwargs, message):
    args = {"num_envs": 2, **kwargs}
    with pytest.raises(ValueError, match=message):
        infogather_v0.vector_env(**args)


def test_spaces_state_render_and_fresh_arrays():
    venv = infogather_v0.vector_env(3, render_mode="rgb_array", **SMALL)
    env = infogather_v0.parallel_env(render_mode="rgb_array", **SMALL)
    assert isinstance(venv, InfoGatherVectorEnv) and venv.num_envs == 3
    assert venv.possible_agents == env.possible_agents
    assert venv.single_observation_space == env.observation_space("robot_0")
    assert venv.single_action_space == env.action_space("robot_0")
    assert venv.observation_space.shape == (3, 5, venv.single_observation_space.shape[0])
    assert venv.action_space.shape == (3, 5, 2)
    obs, infos = venv.reset(seed=10)
    assert venv.observation_space.contains(obs)
    env.reset(seed=11)
    assert obs.shape == (3, 5, venv.single_observation_space.shape[0]) and obs.dtype == np.float32
    assert all(venv.single_observation_space.contains(o) for o in obs.reshape(-1, obs.shape[-1]))
    assert infos["position"].shape == (3, 5, 2) and infos["n_neighbors"].dtype == np.int64
    a = random_actions(1, 3, 5)[0]
    out = venv.step(a)
    env.step({agent: a[1, i] for i, agent in enumerate(env.possible_agents)})
    state = venv.state()
    assert state.shape == (3, env.state_space.shape[0]) and state.dtype == np.float32
    np.testing.assert_allclose(state[1], env.state(), rtol=RTOL, atol=ATOL)
    np.testing.assert_array_equal(venv.render(world=1), env.render())
    with pytest.raises(ValueError, match="world"):
        venv.render(world=3)
    out[0][:] = -5.0
    out[4]["position"][:] = -5.0
    assert not np.any(venv.step(a)[0] == -5.0)  # fresh arrays every call
    venv.close()


def test_reset_without_seed_and_step_before_reset():
    venv = infogather_v0.vector_env(2, **SMALL)
    with pytest.raises(RuntimeError):
        venv.step(np.zeros((2, 5, 2)))
    first, _ = venv.reset()
    second, _ = venv.reset()
    assert not np.array_equal(first, second)  # the generators went on
    a, _ = venv.reset(seed=4)
    b, _ = infogather_v0.vector_env(2, **SMALL).reset(seed=4)
    np.testing.assert_array_equal(a, b)


def test_release_schedule_flags_and_holds_the_waiting_robots():
    """Robot i leaves at step i k: until then it is live, released=False, beta 0, unmoved."""
    venv = infogather_v0.vector_env(2, scenario="swarm100", n_robots=6, release_interval=2, **SMALL)
    obs, infos = venv.reset(seed=0)
    start = infos["position"].copy()
    for t in range(1, 12):
        obs, rewards, terms, truncs, infos = venv.step(np.ones((2, 6, 2)))
        released = np.arange(6) * 2 <= t
        np.testing.assert_array_equal(infos["released"], np.broadcast_to(released, (2, 6)))
        assert np.all(infos["beta"][:, ~released] == 0) and np.all(rewards[:, ~released] == 0)
        assert np.all(infos["beta"][:, released] >= 1)
        np.testing.assert_array_equal(infos["position"][:, ~released], start[:, ~released])


def test_resampled_sensors_differ_between_worlds_and_episodes():
    venv = infogather_v0.vector_env(4, scenario="indoor", resample_sensors=True, **SMALL)
    lay = venv.layout
    first, _ = venv.reset(seed=0)
    second, _ = venv.reset(seed=4)
    obs = np.concatenate([first, second])  # 8 episodes
    radii = obs[:, :, lay["sensor_radius"]][..., 0]
    # 5 distinct pairs in the indoor set: all 8 rows alike by chance has probability (5**-5)**7
    assert len({tuple(r) for r in radii}) > 1
    pairs = {(np.float32(r), np.float32(a))
             for r, a in zip(venv.scenario.sensor_radii, venv.scenario.max_accuracy)}
    got = obs[:, :, [lay["sensor_radius"].start, lay["max_accuracy"].start]].reshape(-1, 2)
    assert {tuple(p) for p in got} <= pairs  # every robot carries one of the set's pairs


def test_render_draws_the_worlds_own_resampled_sensors():
    venv = infogather_v0.vector_env(2, render_mode="rgb_array", resample_sensors=True, **SMALL)
    env = infogather_v0.parallel_env(render_mode="rgb_array", resample_sensors=True, **SMALL)
    venv.reset(seed=20)
    env.reset(seed=21)
    assert not np.array_equal(env.sensors.radii, venv.scenario.sensor_radii)  # seed 21 redraws them
    np.testing.assert_array_equal(venv.render(world=1), env.render())
    venv.close()
    env.close()


# ------------------------------------------------------------------ dead slots, seeds, memory
def test_every_info_of_a_dead_slot_is_zero_or_false():
    """From the step after a robot failed until its world resets, each info key is 0 / False."""
    venv = infogather_v0.vector_env(2, max_cycles=6, failures={"robot_1": 2, "robot_3": 3},
                                    centralized_reference=True, **SMALL)
    venv.reset(seed=0)
    dead = np.zeros((2, 5), dtype=bool)
    checked = 0
    for t in range(1, 7):
        obs, rewards, terms, truncs, infos = venv.step(np.full((2, 5, 2), 0.5))
        keys = [k for k in infos if not k.startswith(("_", "final_"))]
        assert {"entropy_bits", "released", "alive", "beta", "position"} <= set(keys)
        source = infos["final_info"] if infos["_final"].any() else infos  # the ended episode's
        for key in keys:
            assert not np.any(source[key][dead]), (t, key)
            checked += int(dead.sum())
        last_obs = infos["final_observation"] if infos["_final"].any() else obs
        assert np.all(last_obs[dead] == 0) and np.all(rewards[dead] == 0) and terms[dead].all()
        dead = dead | terms  # robots that failed at this step are dead from the next on
    assert infos["_final"].all() and checked > 0
    assert infos["alive"].all() and infos["released"].all()  # the new episodes: every robot back


@pytest.mark.parametrize("seed", [2**63 - 1, 2**64 + 5, np.uint64(2**64 - 1)])
def test_seeds_beyond_int64_follow_the_single_env(seed):
    """World k equals parallel_env reset with seed + k for any seed the single env takes."""
    venv = infogather_v0.vector_env(2, max_cycles=2, **SMALL)
    obs, _ = venv.reset(seed=seed)
    for k in range(2):
        single, _ = infogather_v0.parallel_env(max_cycles=2, **SMALL).reset(seed=int(seed) + k)
        np.testing.assert_array_equal(obs[k], np.stack([single[a] for a in venv.possible_agents]))
    for _ in range(2):  # the autoreset's next seeds, s + k + num_envs, are Python ints too
        _, _, _, _, infos = venv.step(np.zeros((2, 5, 2)))
    assert infos["_final"].all()


@pytest.mark.parametrize("seed", [-1, np.int64(-3), 1.0, True, "1", 2**64 + 0.5])
def test_bad_seeds_are_refused_alike_by_the_single_and_the_vector_env(seed):
    messages = []
    for env in (infogather_v0.parallel_env(**SMALL), infogather_v0.vector_env(2, **SMALL)):
        with pytest.raises(ValueError, match="seed") as err:
            env.reset(seed=seed)
        messages.append(str(err.value))
    assert messages[0] == messages[1]


def test_memory_estimate_covers_every_world_before_anything_is_allocated(monkeypatch):
    import tracemalloc

    from infogather_env import env as env_module
    from infogather_env import scenarios
    from infogather_env import spec as spec_module

    sc = scenarios.get("indoor")
    one = env_module.memory_estimate_bytes(sc)
    assert env_module.memory_estimate_bytes(sc, 7) == 7 * one
    monkeypatch.setattr(spec_module, "_available_memory_bytes", lambda: 100 * one)
    infogather_v0.vector_env(100)  # fits
    tracemalloc.start()
    with pytest.raises(ValueError, match="num_envs=101") as err:
        infogather_v0.vector_env(101)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert "GiB" in str(err.value) and peak < one  # refused before a single world was allocated


def test_utility_k_is_the_observations_utility_in_float64():
    venv = infogather_v0.vector_env(3, n_state_samples=16, n_obs_samples=16)
    with pytest.raises(RuntimeError, match="before reset"):
        venv.utility_k  # noqa: B018
    obs, _ = venv.reset(seed=4)
    for _ in range(3):
        u = venv.utility_k
        assert u.dtype == np.float64 and u.shape == (3, 5)
        np.testing.assert_allclose(obs[..., venv.layout["utility"]][..., 0], np.clip(u, 0, None), rtol=1e-6,
                                   atol=1e-7)
        obs, *_ = venv.step(np.random.default_rng(0).uniform(-1, 1, (3, 5, 2)))
