"""RLlib PPO on infogather_env with one policy shared by every robot (parameter sharing).

The PettingZoo parallel env goes through RLlib's ``ParallelPettingZooEnv`` and is registered
with ``ray.tune.registry.register_env``; every agent maps to the one RLModule ``"shared"``.
Written for RLlib's new API stack (RLModule + Learner + EnvRunner, the default since Ray 2.40;
checked with Ray 2.61).

Run a tiny smoke training (a few seconds per iteration on 2 cores)::

    python examples/rllib_ppo.py --iterations 2 --set n_state_samples=100 --set n_obs_samples=100

Options: ``--scenario``, ``--iterations``, ``--max-cycles``, ``--set FIELD=VALUE``
(Scenario fields, repeatable), ``--reward utility|entropy_drop``, ``--train-batch`` (env steps
per iteration), ``--minibatch``, ``--epochs``, ``--num-env-runners`` (0: sample in this
process), ``--num-cpus``, ``--seed``, ``--torch-threads`` (default 1: with more, the small
MLP's forward passes cost more in thread hand-offs than they save), ``--checkpoint DIR`` (saves
the algorithm there with ``Algorithm.save_to_path`` and prints the path;
``Algorithm.from_checkpoint(DIR)`` restores it).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ENV_NAME = "infogather"
POLICY_ID = "shared"


def env_creator(env_config: dict):
    """``ParallelPettingZooEnv`` around ``infogather_v0.parallel_env(**env_config)``."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from infogather_env import infogather_v0

    return ParallelPettingZooEnv(infogather_v0.parallel_env(**dict(env_config)))


def policy_mapping_fn(agent_id, episode=None, **kwargs) -> str:
    """Every robot is driven by the one shared policy."""
    return POLICY_ID


def build_config(
    scenario: str = "indoor",
    max_cycles: int = 50,
    overrides: dict | None = None,
    train_batch: int = 1000,
    minibatch: int = 250,
    epochs: int = 5,
    num_env_runners: int = 0,
    seed: int = 0,
    lr: float = 3e-4,
):
    """A ``PPOConfig`` for the registered env with one shared RLModule.

    Parameters
    ----------
    scenario : str
        Preset name.
    max_cycles : int
        Episode length (env steps).
    overrides : dict, optional
        Env options (``reward``, ...) and Scenario fields.
    train_batch : int
        ``train_batch_size_per_learner`` (env steps per iteration).
    minibatch, epochs : int
        SGD minibatch size and epochs per iteration.
    num_env_runners : int
        0 samples in the driver process.
    seed : int
    lr : float

    Returns
    -------
    ray.rllib.algorithms.ppo.PPOConfig
    """
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    register_env(ENV_NAME, env_creator)
    env_config = {"scenario": scenario, "max_cycles": max_cycles, **(overrides or {})}
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=env_config)
        .framework("torch")
        .env_runners(
            num_env_runners=num_env_runners,
            num_envs_per_env_runner=1,
            rollout_fragment_length="auto",
        )
        .learners(num_learners=0)
        .training(
            train_batch_size_per_learner=train_batch,
            minibatch_size=minibatch,
            num_epochs=epochs,
            lr=lr,
            gamma=0.99,
            lambda_=0.95,
        )
        .multi_agent(policies={POLICY_ID}, policy_mapping_fn=policy_mapping_fn)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={POLICY_ID: RLModuleSpec()}))
        .debugging(seed=seed)
    )


def summarize(result: dict) -> dict:
    """The few numbers worth printing from an RLlib result dict."""
    runners = result.get("env_runners", {})
    return {
        "iteration": result.get("training_iteration"),
        "env_steps": runners.get("num_env_steps_sampled_lifetime"),
        "episodes": runners.get("num_episodes_lifetime"),
        "episode_return_mean": runners.get("episode_return_mean"),
        "time_s": result.get("time_total_s"),
    }


def _parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="indoor")
    p.add_argument("--iterations", type=int, default=2)
    p.add_argument("--max-cycles", type=int, default=50)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE")
    p.add_argument("--reward", default=None, choices=("utility", "entropy_drop"))
    p.add_argument("--train-batch", type=int, default=1000, help="env steps per iteration")
    p.add_argument("--minibatch", type=int, default=250)
    p.add_argument("--epochs", type=int, default=5)
    p.add_argument("--num-env-runners", type=int, default=0)
    p.add_argument("--num-cpus", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--torch-threads", type=int, default=1,
                   help="torch threads in this process (1 is ~3x faster for this small MLP)")
    p.add_argument("--checkpoint", default=None, help="save the trained algorithm there")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Train ``--iterations`` PPO iterations and print a line per iteration."""
    import ray
    import torch

    from infogather_env.scenarios import parse_overrides

    args = _parse_args(argv)
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    overrides = parse_overrides(args.overrides)
    if args.reward:
        overrides["reward"] = args.reward
    ray.init(num_cpus=args.num_cpus, include_dashboard=False, ignore_reinit_error=True)
    try:
        config = build_config(
            args.scenario, args.max_cycles, overrides, args.train_batch, args.minibatch,
            args.epochs, args.num_env_runners, args.seed,
        )
        algo = config.build_algo()
        t0 = time.perf_counter()
        for _ in range(args.iterations):
            s = summarize(algo.train())
            print(f"iter {s['iteration']:>3}  env steps {s['env_steps']:>8.0f}  "
                  f"episodes {s['episodes'] or 0:>4.0f}  "
                  f"return/episode (all robots) {s['episode_return_mean'] or float('nan'):8.4f}  "
                  f"({time.perf_counter() - t0:.1f} s)", flush=True)
        if args.checkpoint:  # the path only (Algorithm.save's result holds every metric: ~20 KB)
            print(f"checkpoint: {algo.save_to_path(Path(args.checkpoint).resolve())}")
        algo.stop()
    finally:
        ray.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
