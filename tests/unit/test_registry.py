"""Policies by entry points: the registry baselines fills is baselines.POLICIES, name for name."""

import pickle

import pytest

from infogather_env import registry


def test_the_entry_points_are_the_baselines_registry():
    from baselines import POLICIES

    assert registry.policy_names() == sorted(POLICIES)
    assert registry.policies() == POLICIES


def test_named_policies_pickle_and_keep_the_sweep_keys():
    from infogather_env.paper import BaselinePolicy

    factory = BaselinePolicy("gradient", gain=5.0)
    assert factory.policy_key == {"baseline": "gradient", "params": {"gain": 5.0}}
    clone = pickle.loads(pickle.dumps(factory))
    assert clone.policy_key == factory.policy_key


def test_specs_resolve_to_factories(tmp_path):
    assert isinstance(registry.policy_factory("lawnmower"), registry.NamedPolicy)
    from baselines.simple import StaticPolicy

    assert registry.policy_factory("baselines.simple:StaticPolicy") is StaticPolicy
    assert registry.policy_factory(StaticPolicy) is StaticPolicy
    with pytest.raises(ValueError, match="neither"):
        registry.policy_factory(str(tmp_path / "missing.npz"))
    with pytest.raises(ValueError, match="unknown policy"):
        registry.NamedPolicy("bogus")
    with pytest.raises(ValueError, match="not callable"):
        registry.policy_factory("baselines:POLICIES")
