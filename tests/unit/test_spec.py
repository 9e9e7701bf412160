"""EnvSpec: one validated definition; its dictionary round trip; what the faces take from it."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from infogather_env import EnvSpec, infogather_v0, scenarios, serialize
from infogather_env import spec as spec_module
from tests.configs import MINIMAL


def _json(d):
    return json.loads(json.dumps(d))


@pytest.mark.parametrize("preset", scenarios.names())
def test_to_dict_round_trips_every_preset_through_json(preset):
    spec = EnvSpec.make(preset, num_envs=3, max_cycles=7, team_reward=True, **MINIMAL)
    back = EnvSpec.from_dict(_json(spec.to_dict()))
    assert back == spec and back.digest == spec.digest
    assert serialize.canonical(back.scenario) == serialize.canonical(spec.scenario)
    assert back.scenario.partition.n_cells == spec.scenario.partition.n_cells


def test_a_changed_field_changes_the_dictionary_and_the_digest():
    spec = EnvSpec.make("indoor", **MINIMAL)
    others = (spec.replace(num_envs=2), spec.replace(max_cycles=9), spec.replace(reward="entropy_drop"),
              spec.replace(failures={"robot_1": 3}),
              EnvSpec.make("indoor", **{**MINIMAL, "n_state_samples": 17}))
    for other in others:
        assert other != spec and other.digest != spec.digest


def test_failures_are_held_by_agent_in_robot_order_and_as_per_robot_steps():
    spec = EnvSpec.make("indoor", failures={"robot_3": 4, "robot_1": 9}, **MINIMAL)
    assert spec.failures == (("robot_1", 9), ("robot_3", 4))
    np.testing.assert_array_equal(spec.fail_step, [0, 9, 0, 4, 0])
    assert not spec.fail_step.flags.writeable
    np.testing.assert_array_equal(spec.engine_config().fail_step, spec.fail_step)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_envs": 0}, "num_envs"),
        ({"num_envs": True}, "num_envs"),
        ({"max_cycles": 0}, "max_cycles"),
        ({"max_cycles": 2.5}, "max_cycles"),
        ({"reward": "nope"}, "reward"),
        ({"team_reward": "yes"}, "team_reward"),
        ({"centralized_reference": 1.0}, "centralized_reference"),
        ({"failures": {"robot_9": 3}}, "robot_9"),
        ({"failures": {"robot_1": 0}}, "failures"),
        ({"failures": [("robot_1", 2), ("robot_1", 3)]}, "twice"),
        ({"failures": "robot_1"}, "failures"),
        ({"n_state_samples": 0}, "n_state_samples"),
    ],
)
def test_bad_fields_are_a_value_error_naming_them(kwargs, match):
    with pytest.raises(ValueError, match=match):
        EnvSpec.make("indoor", **{**MINIMAL, **kwargs})


def test_from_dict_refuses_unknown_or_missing_entries():
    d = EnvSpec.make("indoor", **MINIMAL).to_dict()
    with pytest.raises(ValueError, match="unknown entries"):
        EnvSpec.from_dict({**d, "colour": 1})
    with pytest.raises(ValueError, match="no scenario"):
        EnvSpec.from_dict({k: v for k, v in d.items() if k != "scenario"})
    with pytest.raises(ValueError, match="unknown Scenario fields"):
        EnvSpec.from_dict({**d, "scenario": {**d["scenario"], "colour": 1}})
    with pytest.raises(ValueError, match="partition"):
        EnvSpec.from_dict({**d, "scenario": {**d["scenario"], "partition": None}})
    with pytest.raises(ValueError, match="mapping"):
        EnvSpec.from_dict([1, 2])


def test_memory_is_checked_for_every_world_before_anything_is_allocated(monkeypatch):
    spec = EnvSpec.make("indoor", **MINIMAL)
    one = spec.memory_bytes
    assert spec.replace(num_envs=5).memory_bytes == 5 * one == spec_module.memory_estimate_bytes(
        spec.scenario, 5)
    monkeypatch.setattr(spec_module, "_available_memory_bytes", lambda: 10 * one)
    spec.replace(num_envs=10)
    with pytest.raises(ValueError, match="num_envs=11.*GiB"):
        spec.replace(num_envs=11)


def test_spaces_and_bounds_are_the_single_envs():
    spec = EnvSpec.make("outdoor", **MINIMAL)
    env = infogather_v0.parallel_env(scenario="outdoor", **MINIMAL)
    agent = env.possible_agents[0]
    assert spec.observation_space == env.observation_space(agent)
    assert spec.action_space == env.action_space(agent)
    assert spec.state_space == env.state_space
    assert list(spec.agents) == env.possible_agents
    assert spec.layout == env.layout
    low, high = spec.observation_bounds
    assert spec.utility_max == pytest.approx(np.log2(MINIMAL["n_state_samples"]))
    assert np.all(low <= high)


def test_a_spec_pickles_and_is_hashable():
    spec = EnvSpec.make("indoor", failures={"robot_2": 5}, **MINIMAL)
    back = pickle.loads(pickle.dumps(spec))
    assert back == spec and hash(back) == hash(spec) and len({spec, back}) == 1


def test_scenario_from_dict_reads_the_older_plain_list_form():
    sc = scenarios.get("indoor", **MINIMAL)
    old = {k: (np.asarray(v).tolist() if isinstance(v, tuple) else v)
           for k, v in serialize.canonical(sc).items()}
    assert serialize.canonical(serialize.scenario_from_dict(_json(old))) == serialize.canonical(sc)


def test_fields_added_later_are_recorded_only_away_from_their_default():
    """A sweep directory of an earlier version keeps its run keys: its Scenario records lacked them."""
    import dataclasses

    from infogather_env.scenarios import Scenario

    names = {f.name for f in dataclasses.fields(Scenario)}
    assert serialize.LATER_FIELDS <= names
    for preset in scenarios.names():
        record = serialize.canonical(scenarios.get(preset))
        assert set(record) == names - serialize.LATER_FIELDS
        back = serialize.scenario_from_dict(_json(record))
        assert serialize.canonical(back) == record and back.random_partition is False
    drawn = serialize.canonical(scenarios.get("outdoor", random_partition=True))
    assert drawn["random_partition"] is True
    assert serialize.scenario_from_dict(_json(drawn)).random_partition is True
