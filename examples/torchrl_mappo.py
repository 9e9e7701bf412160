"""Multi-agent PPO with TorchRL on the native env: a shared policy, a centralized critic on state().

The recipe of TorchRL's multi-agent PPO tutorial (a ``MultiAgentMLP`` policy shared by the robots,
``ClipPPOLoss`` with GAE, a ``Collector``), with the critic reading each world's global
``state()`` and giving one value per robot (MAPPO). Run::

    python examples/torchrl_mappo.py --iterations 20 --num-envs 32 --frames 6400

It prints, per iteration, the mean reward per robot and step and the team's mean entropy at the
end of the collected episodes' steps.
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import TensorDictModule
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from infogather_env.torchrl_env import GROUP, InfoGatherTorchEnv


class StateCritic(nn.Module):
    """``state (B, state_dim) -> values (B, n_robots, 1)``: one value per robot from the world's state."""

    def __init__(self, state_dim: int, n_robots: int, width: int = 128):
        super().__init__()
        self.n_robots = n_robots
        self.net = nn.Sequential(nn.Linear(state_dim, width), nn.Tanh(), nn.Linear(width, width), nn.Tanh(),
                                 nn.Linear(width, n_robots))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """Values of every robot."""
        return self.net(state).unsqueeze(-1)


def build(env: InfoGatherTorchEnv, width: int = 64):
    """The shared actor and the centralized critic."""
    obs_dim = env.full_observation_spec[GROUP, "observation"].shape[-1]
    state_dim = env.full_observation_spec["state"].shape[-1]
    n = env.n_robots
    actor_net = nn.Sequential(
        MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=4, n_agents=n, centralised=False,
                      share_params=True, depth=2, num_cells=width, activation_class=nn.Tanh),
        NormalParamExtractor(),
    )
    module = TensorDictModule(actor_net, in_keys=[(GROUP, "observation")],
                              out_keys=[(GROUP, "loc"), (GROUP, "scale")])
    spec = env.full_action_spec[GROUP, "action"]
    actor = ProbabilisticActor(
        module, spec=spec, in_keys=[(GROUP, "loc"), (GROUP, "scale")], out_keys=[(GROUP, "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low[0, 0], "high": spec.space.high[0, 0]},
        return_log_prob=True, log_prob_key=(GROUP, "sample_log_prob"),
    )
    critic = TensorDictModule(StateCritic(state_dim, n), in_keys=["state"], out_keys=[(GROUP, "state_value")])
    return actor, critic


def train(iterations: int = 2, num_envs: int = 8, frames: int = 320, epochs: int = 2, minibatch: int = 160,
          lr: float = 3e-4, seed: int = 0, **overrides) -> list[dict]:
    """Train for ``iterations`` collections of ``frames`` world-steps; returns one record each."""
    torch.manual_seed(seed)
    overrides = {"max_cycles": 50, "n_state_samples": 64, "n_obs_samples": 64, "team_reward": True,
                 **overrides}
    env = InfoGatherTorchEnv(num_envs, **overrides)
    env.set_seed(seed)
    actor, critic = build(env)
    collector = Collector(env, actor, frames_per_batch=frames, total_frames=frames * iterations,
                                  device="cpu", auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames, device="cpu"),
                          sampler=SamplerWithoutReplacement(), batch_size=minibatch)
    loss = ClipPPOLoss(actor_network=actor, critic_network=critic, clip_epsilon=0.2, entropy_coeff=1e-3,
                       normalize_advantage=False)
    loss.set_keys(reward=(GROUP, "reward"), action=(GROUP, "action"),
                  sample_log_prob=(GROUP, "sample_log_prob"), value=(GROUP, "state_value"),
                  done=(GROUP, "done"), terminated=(GROUP, "terminated"))
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    optim = torch.optim.Adam(loss.parameters(), lr)
    history = []
    for k, batch in enumerate(collector):
        with torch.no_grad():
            loss.value_estimator(batch, params=loss.critic_network_params,
                                 target_params=loss.target_critic_network_params)
        buffer.extend(batch.reshape(-1))
        for _ in range(epochs):
            for _ in range(frames // minibatch):
                sample = buffer.sample()
                terms = loss(sample)
                total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
                optim.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                optim.step()
        collector.update_policy_weights_()
        reward = batch["next", GROUP, "reward"].mean().item()
        history.append({"iteration": k, "mean_reward": reward, "loss": total.item()})
        print(f"iteration {k}: mean reward per robot-step {reward:.4f}, loss {total.item():.4f}")
    collector.shutdown()
    env.close()
    return history


def main(argv=None) -> None:
    """Command line of :func:`train`."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument("--frames", type=int, default=6400, help="world-steps per collection")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    train(args.iterations, args.num_envs, args.frames, minibatch=min(args.frames, 640), seed=args.seed)


if __name__ == "__main__":
    main()
