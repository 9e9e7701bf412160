"""The Gymnasium view: one agent commanding every robot."""

import warnings

import gymnasium
import numpy as np
import pytest

import infogather_env  # noqa: F401  (registers the ids)
from infogather_env import infogather_v0
from infogather_env.gym_view import GYM_IDS, CentralizedGymEnv, register_envs
from tests.configs import TINY


def make(**kw):
    return CentralizedGymEnv("indoor", **{"max_cycles": 6, **TINY, **kw})


def test_gymnasium_env_checker_passes():
    from gymnasium.utils.env_checker import check_env

    check_env(make(), skip_render_check=True)


def test_gymnasium_env_checker_passes_with_rendering():
    from gymnasium.utils.env_checker import check_env

    check_env(make(render_mode="rgb_array"))


def test_sb3_env_checker_passes():
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # not even a warning
        sb3_checker.check_env(make(), warn=True)


@pytest.mark.parametrize("env_id", sorted(GYM_IDS))
def test_registered_ids_make_the_centralized_env(env_id):
    env = gymnasium.make(env_id, max_cycles=2, **TINY)
    base = env.unwrapped
    assert isinstance(base, CentralizedGymEnv)
    assert base.scenario == infogather_v0.parallel_env(scenario=GYM_IDS[env_id], **TINY).scenario
    nr = base.scenario.n_robots
    per_robot = base.env_spec.observation_space.shape[0]
    assert env.action_space == gymnasium.spaces.Box(-1, 1, (2 * nr,), np.float32)
    assert env.observation_space.shape == (nr * per_robot,)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert info["entropy_bits"].shape == (nr,)
    env.close()


def test_registration_is_idempotent():
    before = {k: gymnasium.registry[k] for k in GYM_IDS}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # re-registering would warn "Overriding environment"
        register_envs()
    assert {k: gymnasium.registry[k] for k in GYM_IDS} == before


def test_reward_is_the_sum_of_the_robots_rewards_and_obs_the_concatenation():
    genv = make(max_cycles=4)
    penv = infogather_v0.parallel_env(scenario="indoor", max_cycles=4, **TINY)
    gobs, _ = genv.reset(seed=11)
    pobs, _ = penv.reset(seed=11)
    rng = np.random.default_rng(0)
    for _ in range(4):
        np.testing.assert_array_equal(gobs, np.concatenate([pobs[a] for a in penv.possible_agents]))
        act = rng.uniform(-1, 1, size=(5, 2)).astype(np.float32)
        gobs, reward, term, trunc, _ = genv.step(act.reshape(-1))
        pobs, prew, *_ = penv.step({a: act[i] for i, a in enumerate(penv.possible_agents)})
        assert reward == pytest.approx(sum(prew.values()))
    assert trunc and not term


def test_mean_aggregate_and_bad_arguments():
    env = make(aggregate="mean", max_cycles=2)
    env.reset(seed=0)
    _, reward, *_ = env.step(np.zeros(10, np.float32))
    genv = make(max_cycles=2)
    genv.reset(seed=0)
    _, total, *_ = genv.step(np.zeros(10, np.float32))
    assert reward == pytest.approx(total / 5)
    with pytest.raises(ValueError, match="aggregate"):
        make(aggregate="max")
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(4, np.float32))


def test_failed_robots_keep_zero_slots_and_the_shape():
    env = make(max_cycles=5, failures={"robot_1": 2})
    obs, _ = env.reset(seed=0)
    size = obs.shape[0] // 5
    for k in range(1, 6):
        obs, _, term, trunc, info = env.step(env.action_space.sample())
        assert obs.shape == env.observation_space.shape
        assert env.observation_space.contains(obs)
        slot = obs.reshape(5, size)[1]
        if k >= 3:  # an empty slot from the step after the failure (the faces' slot convention)
            assert not info["alive"][1] and info["entropy_bits"][1] == 0
            assert np.all(slot == 0)
        elif k == 2:  # the failing step: its real last observation, no longer alive
            assert not info["alive"][1] and slot[2] > 0
        else:
            assert info["alive"][1] and slot[2] > 0  # sensor radius of a live robot
    assert trunc and not term


def test_terminated_when_every_robot_fails():
    env = make(max_cycles=10, failures={f"robot_{i}": 2 for i in range(5)})
    env.reset(seed=0)
    _, _, term, trunc, _ = env.step(np.zeros(10, np.float32))
    assert not term and not trunc
    obs, _, term, trunc, info = env.step(np.zeros(10, np.float32))
    assert term and not trunc
    assert not info["alive"].any() and np.all(obs.reshape(5, -1)[:, 2] > 0)  # their last observations


def test_a_single_agent_algorithm_trains_on_the_view():
    sb3 = pytest.importorskip("stable_baselines3")
    env = gymnasium.make("infogather/Indoor-v0", max_cycles=8, **TINY)
    model = sb3.PPO("MlpPolicy", env, n_steps=16, batch_size=16, n_epochs=1, seed=0,
                    device="cpu")
    model.learn(32)
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)
    env.close()


def test_numpy_integer_seeds_and_bad_seeds():
    env = make()
    obs_np, _ = env.reset(seed=np.int64(3))
    obs_int, _ = make().reset(seed=3)
    np.testing.assert_array_equal(obs_np, obs_int)
    for bad in (-1, 1.5, "3"):
        with pytest.raises(ValueError, match="seed"):
            env.reset(seed=bad)


def test_bounds_are_finite():
    env = make()
    assert np.all(np.isfinite(env.observation_space.low))
    assert np.all(np.isfinite(env.observation_space.high))


@pytest.mark.parametrize(
    "bad,words",
    [
        (np.array(["0.1"] * 10), "strings"),
        (np.ones(10, dtype=bool), "booleans"),
        (np.ones(10, dtype=complex), "complex"),
        (np.ma.masked_array(np.zeros(10)), "masked"),
        (np.full(10, np.nan), "finite"),
        (np.zeros(4), "shape"),
    ],
    ids=["strings", "bool", "complex", "masked", "nan", "shape"],
)
def test_bad_actions_raise_value_error_before_any_change(bad, words):
    env = make()
    env.reset(seed=0)
    before = env.unwrapped.state().copy()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning on the way
        with pytest.raises(ValueError, match=words):
            env.step(bad)
    np.testing.assert_array_equal(env.unwrapped.state(), before)


@pytest.mark.parametrize("factory", [
    lambda **kw: gymnasium.make("infogather/Indoor-v0", **kw),
    lambda **kw: gymnasium.make_vec("infogather/Indoor-v0", num_envs=2, **kw),
    lambda **kw: infogather_v0.parallel_env(**kw),
    lambda **kw: infogather_v0.env(**kw),
    lambda **kw: infogather_v0.vector_env(2, **kw),
])
def test_unknown_keyword_raises_pythons_type_error_on_every_face(factory):
    with pytest.raises(TypeError, match="got an unexpected keyword argument 'frameskip'") as excinfo:
        factory(frameskip=4)
    assert isinstance(excinfo.value, ValueError)
