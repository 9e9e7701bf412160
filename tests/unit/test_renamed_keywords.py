"""Renamed keywords: the old name still works, with a DeprecationWarning, and gives the same result."""

import warnings

import numpy as np
import pytest

from infogather_env import infogather_v0
from infogather_env.paper import BaselinePolicy
from infogather_env.sweep import run_sweep, simulate_run
from infogather_env.validation import renamed_keyword
from tests.configs import TINY

GRADIENT = BaselinePolicy("gradient")


def _same_run(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for name in a:
        if name != "wall_time_s":
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_renamed_keyword_passes_the_new_name_through_silently():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert renamed_keyword("new", 3, "old", None, "f") == 3
        assert renamed_keyword("new", None, "old", None, "f") is None


def test_renamed_keyword_warns_for_the_old_name_and_refuses_both():
    with pytest.warns(DeprecationWarning, match=r"f: old= is deprecated, use new="):
        assert renamed_keyword("new", None, "old", 5, "f") == 5
    with pytest.raises(ValueError, match=r"^old: the old name of new"):
        renamed_keyword("new", 1, "old", 2, "f")


def test_simulate_run_policy_keyword_warns_and_gives_the_same_run():
    new = simulate_run("indoor", TINY, rounds=2, seed=3, steps=3, policy_factory=GRADIENT)
    with pytest.warns(DeprecationWarning, match="simulate_run: policy= is deprecated"):
        old = simulate_run("indoor", TINY, rounds=2, seed=3, steps=3, policy=GRADIENT)
    _same_run(new, old)
    with pytest.raises(ValueError, match="policy"):
        simulate_run("indoor", TINY, steps=3, policy_factory=GRADIENT, policy=GRADIENT)


def test_run_sweep_policy_keyword_warns_and_gives_the_same_summary(tmp_path):
    new = run_sweep("indoor", [0, 2], 2, 3, tmp_path / "new", overrides=TINY, policy_factory=GRADIENT,
                    progress=False)
    with pytest.warns(DeprecationWarning, match="run_sweep: policy= is deprecated"):
        old = run_sweep("indoor", [0, 2], 2, 3, tmp_path / "old", overrides=TINY, policy=GRADIENT,
                        progress=False)
    assert old == new
    with pytest.raises(ValueError, match="policy"):
        run_sweep("indoor", [0], 1, 3, tmp_path / "both", overrides=TINY, policy_factory=GRADIENT,
                  policy=GRADIENT, progress=False)
    assert not (tmp_path / "both").exists()  # refused before anything is written


def test_env_failures_are_by_agent_name_and_fail_step_by_index():
    env = infogather_v0.parallel_env(scenario="indoor", failures={"robot_3": 4, "robot_1": 9}, **TINY)
    assert env.failures == {"robot_3": 4, "robot_1": 9}
    assert env.fail_step.tolist() == [0, 9, 0, 4, 0]
    assert env.fail_step.dtype == np.int64
    env.close()
