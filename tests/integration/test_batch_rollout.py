"""``batch_rollout``: seeded episodes as the worlds of one vector env equal the single envs' episodes."""

import numpy as np
import pytest

from infogather_env import infogather_v0, registry
from infogather_env.batch_rollout import run_episodes, step_infos
from infogather_env.env import InfoGatherEnv
from infogather_env.rollout import run_episode
from tests.configs import TINY

THREE_ROBOTS = {**TINY, "n_robots": 3}


class CountingDictPolicy:
    """Dict-only: records which robots it is given, and moves them by a seeded draw."""

    def __init__(self, env, seed=None):
        self.rng = np.random.default_rng(seed)
        self.given = []

    def actions(self, observations):
        self.given.append(sorted(observations))
        act = self.rng.uniform(-1.0, 1.0, size=(len(observations), 2)).astype(np.float32)
        return {a: act[k] for k, a in enumerate(observations)}


@pytest.mark.parametrize("name", ["gradient", "dict-only"])
def test_run_episodes_logs_what_run_episode_logs_for_each_seed(name):
    made = []

    def factory(env, seed=None):
        cls = CountingDictPolicy if name == "dict-only" else registry.policies()["gradient"]
        made.append(cls(env, seed=seed))
        return made[-1]

    options = dict(max_cycles=4, failures={"robot_1": 2}, centralized_reference=True, **THREE_ROBOTS)
    venv = infogather_v0.vector_env(3, autoreset_mode="next_step", **options)
    logs = run_episodes(venv, factory, 7, 4)
    batched = made[:]
    for k, log in enumerate(logs):
        env = InfoGatherEnv(**options)
        single = run_episode(env, factory(env, seed=7 + k), seed=7 + k)
        assert log.meta == single.meta
        for key, value in single.arrays().items():
            np.testing.assert_array_equal(log.arrays()[key], value, err_msg=key)
        if name == "dict-only":  # the same robots given: robot_1 once more after it failed
            assert batched[k].given == made[-1].given
            assert batched[k].given[2] == ["robot_0", "robot_1", "robot_2"]
            assert batched[k].given[3] == ["robot_0", "robot_2"]


def test_step_infos_take_an_ended_worlds_last_step_from_final_info():
    venv = infogather_v0.vector_env(2, max_cycles=1, **THREE_ROBOTS)
    venv.reset(seed=0)
    _, _, _, _, infos = venv.step(np.zeros((2, 3, 2)))
    assert infos["_final"].all()
    merged = step_infos(infos)
    np.testing.assert_array_equal(merged["entropy_bits"], infos["final_info"]["entropy_bits"])
    assert not np.array_equal(merged["entropy_bits"], infos["entropy_bits"])  # the new episodes'
    assert step_infos({"active": np.ones((2, 3), bool)}).keys() == {"active"}
