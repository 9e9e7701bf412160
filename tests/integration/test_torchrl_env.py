"""The native TorchRL env: its specs pass TorchRL's check, its tensors are the vector env's arrays."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from tensordict import TensorDict  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from infogather_env import infogather_v0  # noqa: E402
from infogather_env.torchrl_env import GROUP, InfoGatherTorchEnv  # noqa: E402
from tests.configs import MINIMAL  # noqa: E402

OPTIONS = {"max_cycles": 4, **MINIMAL, "failures": {"robot_1": 2}}


@pytest.mark.parametrize("options", [OPTIONS, {**OPTIONS, "failures": None, "team_reward": True}])
def test_specs_pass_torchrl_check(options):
    env = InfoGatherTorchEnv(3, "indoor", **options)
    check_env_specs(env)
    assert env.batch_size == torch.Size([3])
    assert env.full_observation_spec[GROUP, "observation"].shape == (3, 5, 40)
    assert env.full_action_spec[GROUP, "action"].shape == (3, 5, 2)
    assert env.full_reward_spec[GROUP, "reward"].shape == (3, 5, 1)
    assert env.full_done_spec[GROUP, "terminated"].shape == (3, 5, 1)


def test_steps_translate_the_vector_env_including_episode_ends_and_failures():
    n_worlds, steps = 2, 10
    env = InfoGatherTorchEnv(n_worlds, "indoor", **OPTIONS)
    venv = infogather_v0.vector_env(n_worlds, "indoor", **OPTIONS)
    env.set_seed(11)
    td = env.reset()
    obs, _ = venv.reset(seed=11)
    np.testing.assert_array_equal(td[GROUP, "observation"].numpy(), obs)
    np.testing.assert_array_equal(td["state"].numpy(), venv.state())
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, n_worlds, 5, 2)).astype(np.float32)
    ends = 0
    for k in range(steps):
        td.set((GROUP, "action"), torch.from_numpy(actions[k]))
        td = env.step(td)
        nxt = td["next"]
        v_obs, v_rew, v_term, v_trunc, infos = venv.step(actions[k])
        ended = infos["_final"]
        want_obs = np.where(ended[:, None, None], infos.get("final_observation", v_obs), v_obs)
        np.testing.assert_array_equal(nxt[GROUP, "observation"].numpy(), want_obs)
        np.testing.assert_allclose(nxt[GROUP, "reward"].numpy()[..., 0], v_rew, rtol=1e-6)
        np.testing.assert_array_equal(nxt[GROUP, "terminated"].numpy()[..., 0], v_term)
        np.testing.assert_array_equal(nxt[GROUP, "done"].numpy()[..., 0], v_term | v_trunc)
        np.testing.assert_array_equal(nxt["done"].numpy()[:, 0], ended)
        if k == 1:  # robot_1 fails at step 2 (the second step): terminated alone, the world goes on
            assert nxt[GROUP, "terminated"][:, 1].all() and not nxt["done"].any()
        if ended.any():
            ends += 1
            want_state = np.where(ended[:, None], infos["final_state"], venv.state())
            np.testing.assert_array_equal(nxt["state"].numpy(), want_state)
        td = env.step_mdp(td)
        if ended.any():  # TorchRL resets the ended worlds: the vector env's new first observation
            td = env.reset(td.set("_reset", torch.from_numpy(ended[:, None].copy())))
            np.testing.assert_array_equal(td[GROUP, "observation"].numpy(), v_obs)
    assert ends == steps // OPTIONS["max_cycles"]


def test_world_k_is_the_single_env_with_seed_s_plus_k():
    env = InfoGatherTorchEnv(3, "indoor", **OPTIONS)
    env.set_seed(40)
    td = env.reset()
    for k in range(3):
        single = infogather_v0.parallel_env(scenario="indoor", **OPTIONS)
        obs, _ = single.reset(seed=40 + k)
        np.testing.assert_array_equal(td[GROUP, "observation"][k].numpy(),
                                      np.stack([obs[a] for a in single.possible_agents]))


def test_a_rollout_collects_across_episode_ends():
    env = InfoGatherTorchEnv(2, "indoor", **OPTIONS)
    env.set_seed(0)
    td = env.rollout(9, break_when_any_done=False)
    assert td.batch_size == torch.Size([2, 9])
    done = td["next", "done"][..., 0]
    assert done[:, 3].all() and done[:, 7].all() and done.sum() == 4
    assert torch.isfinite(td["next", GROUP, "reward"]).all()


def test_bad_seeds_are_refused():
    env = InfoGatherTorchEnv(1, "indoor", **OPTIONS)
    for seed in (-1, 1.5, True):
        with pytest.raises(ValueError, match="seed"):
            env.set_seed(seed)
    assert isinstance(env.reset(), TensorDict)


def test_the_mappo_example_trains():
    path = Path(__file__).resolve().parents[2] / "examples" / "torchrl_mappo.py"
    spec = importlib.util.spec_from_file_location("torchrl_mappo", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    history = module.train(iterations=2, num_envs=2, frames=40, minibatch=20, max_cycles=10)
    assert len(history) == 2 and all(np.isfinite(h["loss"]) for h in history)
