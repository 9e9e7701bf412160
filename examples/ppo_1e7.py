"""PPO for 10^7 agent-steps on indoor (n_x = n_y = 100) through the vector engine (docs/TRAINING.md).

64 worlds x 5 robots = 320 SB3 slots, one shared policy, the ``entropy_drop`` reward, float32
beliefs for training (the evaluation runs the default float64), a rollout of 32 x 320 = 10,240
agent-steps cut into minibatches of 1024, a checkpoint every 10^6 agent-steps.

    python examples/ppo_1e7.py --out runs/ppo_1e7                      # ~1.8 h on one busy core
    python examples/ppo_1e7.py --timesteps 2000000 --team-reward --centralized-critic \
        --checkpoint-every 500000 --out runs/mappo_team               # MAPPO-style (TRAINING.md)
    infogather eval runs/ppo_1e7/policy.npz --against gradient,lawnmower,random,static \
        --episodes 20 --seed 1000 --set n_state_samples=100 --set n_obs_samples=100
"""

from __future__ import annotations

import argparse
import json

from baselines import ppo


def main(argv=None) -> None:
    """Train (see the module docstring) and print the run's ``train_stats``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=10_000_000)
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/ppo_1e7")
    ap.add_argument("--checkpoint-every", type=int, default=1_000_000)
    ap.add_argument("--gamma", type=float, default=0.99)
    ap.add_argument("--team-reward", action="store_true", help="every robot gets the team's mean")
    ap.add_argument("--centralized-critic", action="store_true",
                    help="value function on [obs, state()] (baselines.central_critic)")
    args = ap.parse_args(argv)
    model = ppo.train(
        "indoor", total_timesteps=args.timesteps, seed=args.seed, out=args.out,
        num_envs=args.num_envs, checkpoint_every=args.checkpoint_every, max_cycles=100,
        centralized_critic=args.centralized_critic, team_reward=args.team_reward,
        ppo_kwargs={"n_steps": 32, "batch_size": 1024, "n_epochs": 10, "gamma": args.gamma},
        n_state_samples=100, n_obs_samples=100, reward="entropy_drop", dtype="float32",
    )
    print(json.dumps(model.train_stats))


if __name__ == "__main__":
    main()
