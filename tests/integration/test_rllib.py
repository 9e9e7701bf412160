"""RLlib (new API stack): one tiny PPO iteration with one policy shared by every robot."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from tests.configs import TINY

pytest.importorskip("ray.rllib")

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "rllib_ppo.py"


def _example():
    spec = importlib.util.spec_from_file_location("rllib_ppo_example", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def ray_local():
    import ray
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the example does: the small MLP is fastest on one thread
    ray.init(num_cpus=2, include_dashboard=False, ignore_reinit_error=True,
             log_to_driver=False)
    yield ray
    ray.shutdown()
    torch.set_num_threads(threads)


def test_env_works_under_parallel_pettingzoo_env():
    ex = _example()
    env = ex.env_creator({"scenario": "indoor", "max_cycles": 3, **TINY})
    obs, infos = env.reset(seed=0)
    assert set(obs) == {f"robot_{i}" for i in range(5)}
    done = False
    while not done:
        obs, rew, term, trunc, infos = env.step(
            {a: env.action_space[a].sample() for a in obs})
        done = term["__all__"] or trunc["__all__"]
    assert trunc["__all__"] and not term["__all__"]
    assert all(env.observation_space[a].contains(o) for a, o in obs.items())


def test_example_command_line_parses():
    args = _example()._parse_args(["--iterations", "1", "--set", "n_obs_samples=20",
                                   "--reward", "entropy_drop"])
    assert args.iterations == 1 and args.overrides == ["n_obs_samples=20"]
    assert args.torch_threads == 1 and args.num_env_runners == 0


def test_one_tiny_shared_policy_ppo_iteration(ray_local):
    ex = _example()
    config = ex.build_config(
        "indoor", max_cycles=10, overrides=TINY, train_batch=40, minibatch=20, epochs=1,
        num_env_runners=0, seed=0,
    )
    algo = config.build_algo()
    try:
        result = algo.train()
        s = ex.summarize(result)
        assert s["iteration"] == 1
        assert s["env_steps"] >= 40
        assert np.isfinite(s["episode_return_mean"])
        # every robot's experience went into the one shared module
        assert set(result["env_runners"]["num_module_steps_sampled"]) == {ex.POLICY_ID}
        assert result["env_runners"]["num_module_steps_sampled"][ex.POLICY_ID] == 5 * result[
            "env_runners"]["num_env_steps_sampled"]
        assert set(result["learners"]) >= {ex.POLICY_ID}
        module = algo.get_module(ex.POLICY_ID)
        assert module is not None
    finally:
        algo.stop()


def test_example_checkpoint_prints_its_path_and_restores(tmp_path, capsys):
    ex = _example()
    target = tmp_path / "ckpt"
    assert ex.main(["--iterations", "1", "--max-cycles", "10", "--train-batch", "40",
                    "--minibatch", "20", "--epochs", "1", "--checkpoint", str(target),
                    *[f"--set={k}={v}" for k, v in TINY.items()]]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1] == f"checkpoint: {target.resolve()}"  # one short line, not the result dict
    import ray
    from ray.rllib.algorithms.algorithm import Algorithm
    from ray.tune.registry import register_env

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        register_env(ex.ENV_NAME, ex.env_creator)  # main() shut its Ray session down
        algo = Algorithm.from_checkpoint(str(target))
        assert algo.get_module(ex.POLICY_ID) is not None and algo.iteration == 1
        algo.stop()
    finally:
        ray.shutdown()
