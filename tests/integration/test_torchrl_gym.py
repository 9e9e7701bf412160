"""TorchRL's own entry point, ``GymEnv("infogather/...")``: it passes ``frameskip=`` to the
constructor and drops it only on Python's ``TypeError`` for an unexpected keyword argument."""

import gymnasium
import numpy as np
import pytest

import infogather_env  # noqa: F401  (registers the ids)

pytest.importorskip("torchrl")
from torchrl.envs import GymEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from tests.configs import SHORT  # noqa: E402


def test_gymenv_builds_and_passes_check_env_specs():
    env = GymEnv("infogather/Indoor-v0", **SHORT)
    single = gymnasium.make("infogather/Indoor-v0", **SHORT)
    assert tuple(env.batch_size) == ()
    assert tuple(env.observation_spec["observation"].shape) == single.observation_space.shape
    assert tuple(env.action_spec.shape) == single.action_space.shape
    check_env_specs(env)
    env.close()


@pytest.mark.parametrize("frame_skip", [1, 2])
def test_gymenv_rollout_is_gymnasium_make_with_the_same_seed(frame_skip):
    """``gymnasium.make`` reset with the same seed and driven by the rollout's actions (each held
    for ``frame_skip`` steps, rewards summed, as TorchRL's own frame skip does) is the oracle."""
    env = GymEnv("infogather/Indoor-v0", frame_skip=frame_skip, **SHORT)
    n = SHORT["max_cycles"] // frame_skip
    td = env.rollout(n, tensordict=env.reset(seed=3), auto_reset=False, break_when_any_done=False)
    ref = gymnasium.make("infogather/Indoor-v0", **SHORT)
    obs, _ = ref.reset(seed=3)
    np.testing.assert_array_equal(td["observation"][0].numpy(), obs)
    for t in range(n):
        reward = 0.0
        for _ in range(frame_skip):
            obs, r, terminated, truncated, _ = ref.step(td["action"][t].numpy())
            reward += r
        np.testing.assert_array_equal(td["next", "observation"][t].numpy(), obs)
        np.testing.assert_allclose(td["next", "reward"][t, 0].item(), reward, rtol=1e-6)
        assert td["next", "truncated"][t, 0].item() == truncated
        assert td["next", "terminated"][t, 0].item() == terminated
    assert truncated  # the episode ended with the rollout: max_cycles env steps
    env.close()


def test_an_unknown_keyword_still_fails_through_gymenv():
    with pytest.raises(TypeError, match="unexpected keyword argument 'no_such_option'"):
        GymEnv("infogather/Indoor-v0", no_such_option=1, **SHORT)


@pytest.mark.parametrize("done_on_any, length", [(None, 3), (False, 6)])
def test_pettingzoo_wrapper_recipe_for_robot_failures(done_on_any, length):
    """docs/TRAINING.md: TorchRL's PettingZooWrapper ends a parallel env's episode when any robot is
    done (robot_2 fails at step 3) unless ``done_on_any=False``; the mask marks the failed robot."""
    from torchrl.envs import PettingZooWrapper

    from infogather_env import infogather_v0

    penv = infogather_v0.parallel_env(failures={"robot_2": 3}, **SHORT)
    env = PettingZooWrapper(penv, use_mask=True, done_on_any=done_on_any,
                            group_map={"robots": penv.possible_agents})
    td = env.rollout(10, break_when_any_done=True)
    assert td.batch_size[0] == length
    assert td["next", "done"][:, 0].tolist() == [False] * (length - 1) + [True]
    mask = td["next", "robots", "mask"]
    assert not mask[2:, 2].any() and mask[:2].all()  # robot_2 masked from its failure on
    if length == 6:
        assert mask[2:5][:, [0, 1, 3, 4]].all()  # the others carry on
