"""baselines.POLICIES: every policy is constructible as (env, seed=None) and acts validly."""

import inspect

import numpy as np
import pytest

import baselines
from baselines import POLICIES, make_policy
from infogather_env import infogather_v0
from infogather_env.rollout import evaluate


def small_env():
    return infogather_v0.parallel_env(scenario="indoor", max_cycles=4, n_state_samples=20,
                                      n_obs_samples=20)


def test_the_registry_holds_every_exported_policy():
    classes = {getattr(baselines, n) for n in baselines.__all__ if n.endswith("Policy")}
    assert set(POLICIES.values()) == classes


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_every_policy_is_constructible_as_env_seed(name):
    cls = POLICIES[name]
    params = list(inspect.signature(cls).parameters.values())
    assert [p.name for p in params[:2]] == ["env", "seed"] and params[1].default is None
    env = small_env()
    space = env.action_space("robot_0")
    for policy in (cls(env), cls(env, seed=3), cls(env, 3), make_policy(name, env, seed=3)):
        obs, _ = env.reset(seed=0)
        policy.reset()
        while env.agents:
            act = policy.actions(obs)
            assert set(act) == set(obs) and all(space.contains(a) for a in act.values())
            obs, *_ = env.step(act)


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_a_registry_entry_is_a_policy_factory_with_reproducible_results(name):
    kw = dict(scenario="indoor", episodes=2, seed=5, max_cycles=4, n_state_samples=20,
              n_obs_samples=20)
    a, b = evaluate(POLICIES[name], **kw), evaluate(POLICIES[name], **kw)
    assert a["policy"] == POLICIES[name].__name__
    assert a["final_entropy_bits"] == b["final_entropy_bits"]
    assert a["episode_rewards"] == b["episode_rewards"]


def test_random_policy_seed_matters_and_unknown_names_are_refused():
    env = small_env()
    obs, _ = env.reset(seed=0)
    a = POLICIES["random"](env, seed=1).actions(obs)
    b = POLICIES["random"](env, seed=1).actions(obs)
    c = POLICIES["random"](env, seed=2).actions(obs)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not all(np.array_equal(a[k], c[k]) for k in a)
    with pytest.raises(ValueError, match="unknown baseline"):
        make_policy("bogus", env)
