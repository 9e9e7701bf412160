"""PettingZoo's own API checks over several keyword combinations.

Modelled on PettingZoo's ``test/all_parameter_combs_test.py``: every combination runs the
parallel API test, the AEC API test, the seed test, the max-cycles test, the render test (on a
subset) and state-space checks.
"""

import functools
import re
import types
import warnings

import numpy as np
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    state_test,
)

from infogather_env import env as env_module
from infogather_env import infogather_v0
from tests.configs import SMALL, TINY

# (id, keyword arguments); every preset, other robot counts and every env option
COMBINATIONS = [
    ("indoor", {"scenario": "indoor", **SMALL}),
    ("indoor_full_size", {"scenario": "indoor"}),
    ("outdoor", {"scenario": "outdoor", **SMALL}),
    ("swarm100", {"scenario": "swarm100", **TINY}),
    ("swarm100_spread", {"scenario": "swarm100_spread", **TINY}),
    ("swarm100_20_robots", {"scenario": "swarm100", "n_robots": 20, **SMALL}),
    ("n_robots_2", {"scenario": "indoor", "n_robots": 2, **SMALL}),
    ("n_robots_8", {"scenario": "indoor", "n_robots": 8, **SMALL}),
    ("n_robots_8_outdoor", {"scenario": "outdoor", "n_robots": 8, **SMALL}),
    ("no_consensus", {"scenario": "indoor", "n_consensus_rounds": 0, **SMALL}),
    ("entropy_drop", {"scenario": "indoor", "reward": "entropy_drop", **SMALL}),
    ("team_reward", {"scenario": "indoor", "team_reward": True, **SMALL}),
    ("centralized_reference", {"scenario": "indoor", "centralized_reference": True, **SMALL}),
    ("failure", {"scenario": "indoor", "failures": {"robot_1": 2}, **SMALL}),
    (
        "outdoor_everything",
        {
            "scenario": "outdoor",
            "reward": "entropy_drop",
            "team_reward": True,
            "centralized_reference": True,
            "failures": {"robot_1": 2, "robot_3": 4},
            **SMALL,
        },
    ),
    ("three_values", {"scenario": "indoor", "n_values": 3, "min_accuracy": 1 / 3, **SMALL}),
    ("common_random_numbers", {"scenario": "indoor", "common_random_numbers": True, **SMALL}),
]
IDS = [c[0] for c in COMBINATIONS]
KWARGS = [c[1] for c in COMBINATIONS]
RENDERED = ["indoor", "outdoor", "swarm100", "failure"]
DOCUMENTED = ["indoor", "outdoor", "n_robots_8", "three_values"]

# every observation and state bound is finite: PettingZoo's checks must not warn about it
pytestmark = pytest.mark.filterwarnings(
    "error:Agent's (minimum|maximum) observation space value is:UserWarning"
)


def with_max_cycles(kwargs, max_cycles):
    """The combination's keywords with a (short) episode length."""
    return {**kwargs, "max_cycles": max_cycles}


@pytest.mark.parametrize("kwargs", KWARGS, ids=IDS)
def test_parallel_api(kwargs):
    # parallel_api_test sets env.max_cycles = num_cycles: its last cycle is the truncation
    env = infogather_v0.parallel_env(**kwargs)
    parallel_api_test(env, num_cycles=8)
    assert env.agents == []


@pytest.mark.parametrize("kwargs", KWARGS, ids=IDS)
def test_aec_api(kwargs):
    # num_cycles > max_cycles: the episode ends inside the test (truncation is exercised)
    env = infogather_v0.env(**with_max_cycles(kwargs, 5))
    api_test(env, num_cycles=7)


@pytest.mark.parametrize("kwargs", KWARGS, ids=IDS)
def test_parallel_seed(kwargs):
    parallel_seed_test(functools.partial(infogather_v0.parallel_env, **with_max_cycles(kwargs, 5)))


def test_max_cycles_module():
    # PettingZoo's check on the module itself, with the default (full-size indoor) scenario
    max_cycles_test(infogather_v0)


@pytest.mark.parametrize("kwargs", KWARGS, ids=IDS)
def test_max_cycles(kwargs):
    # the same check on a stand-in module whose constructors carry the combination's keywords
    mod = types.SimpleNamespace(
        env=functools.partial(infogather_v0.env, **kwargs),
        parallel_env=functools.partial(infogather_v0.parallel_env, **kwargs),
    )
    max_cycles_test(mod)


@pytest.mark.parametrize(
    "kwargs", [dict(COMBINATIONS)[name] for name in RENDERED], ids=RENDERED
)
def test_render(kwargs):
    render_test(functools.partial(infogather_v0.env, **with_max_cycles(kwargs, 20)))


@pytest.mark.parametrize("kwargs", KWARGS, ids=IDS)
def test_pettingzoo_state(kwargs):
    aec = infogather_v0.env(**with_max_cycles(kwargs, 5))
    par = infogather_v0.parallel_env(**with_max_cycles(kwargs, 5))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # finite state bounds: not even a warning
        state_test(aec, par, num_cycles=4)


@pytest.mark.parametrize("kwargs", KWARGS, ids=IDS)
def test_state_in_state_space(kwargs):
    env = infogather_v0.parallel_env(**with_max_cycles(kwargs, 5))
    space = env.state_space
    assert space.dtype == np.float32
    assert space.shape == space.low.shape == space.high.shape
    assert np.all(space.low <= space.high)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    n_states = 0
    while True:
        state = env.state()
        assert isinstance(state, np.ndarray)
        assert state.dtype == np.float32
        assert state.shape == space.shape
        assert np.all(np.isfinite(state))
        assert space.contains(state), "state() outside state_space"
        n_states += 1
        if not env.agents:
            break
        env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
    assert n_states == 6  # reset + 5 steps, the last one after the episode ended


@pytest.mark.parametrize("kwargs", KWARGS, ids=IDS)
def test_observations_in_space(kwargs):
    env = infogather_v0.parallel_env(**with_max_cycles(kwargs, 4))
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(1)
    while True:
        for agent, o in obs.items():
            space = env.observation_space(agent)
            assert o.shape == space.shape and o.dtype == np.float32
            assert space.contains(o), (agent, o[~((o >= space.low) & (o <= space.high))])
        if not env.agents:
            break
        obs, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})


def _documented_shape(name):
    """The expression in the env docstring's header table row ``name``, e.g. "State Shape"."""
    match = re.search(rf"\|\s*{name}\s*\|\s*`(.+?)`", env_module.__doc__)
    assert match, f"no {name!r} row in infogather_env.env's docstring"
    return match.group(1)


@pytest.mark.parametrize("kwargs", [dict(COMBINATIONS)[n] for n in DOCUMENTED], ids=DOCUMENTED)
def test_documented_shapes(kwargs):
    """The docstring's header table states the observation and state shapes: they must hold."""
    env = infogather_v0.parallel_env(**kwargs)
    sc = env.unwrapped.scenario
    names = {"n_cells": sc.n_cells, "V": sc.n_values, "n_robots": sc.n_robots}
    obs_shape = eval(_documented_shape("Observation Shape"), {}, names)  # noqa: S307
    state_shape = eval(_documented_shape("State Shape"), {}, names)  # noqa: S307
    assert env.observation_space("robot_0").shape == obs_shape
    assert env.state_space.shape == state_shape
    obs, _ = env.reset(seed=0)
    assert obs["robot_0"].shape == obs_shape
    assert env.state().shape == state_shape
