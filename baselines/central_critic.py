"""A centralized critic for the shared PPO policy (MAPPO-style), as an SB3 ``ActorCriticPolicy``.

Decentralized actors, centralized critic (Lowe et al. 2017; Yu et al. 2022, "MAPPO"): during
training the value function sees the world's global ``state()`` (every robot's position, β and
marginals, the ground truth, the time), while each robot's action depends on its own
observation only, as the paper's controller's does. So the trained actor runs on the plain
environment, and the critic can predict rewards that depend on the other robots (``team_reward``).

The observation SB3 sees is ``[obs, state()]`` per slot (``EngineVecEnv(critic_state=True)``,
:mod:`baselines.engine_vec_env`); :class:`CentralCriticPolicy` splits it:

| network                       | input                              | output          |
|-------------------------------|------------------------------------|-----------------|
| ``mlp_extractor.policy_net``  | ``features[:, :actor_dim]`` (obs)  | actor latent    |
| ``mlp_extractor.value_net``   | ``features`` (obs and state)       | critic latent   |

``actor_dim`` is the single env's observation size. The actor is an MLP of ``Linear`` and
activation layers like ``MlpPolicy``'s, so :func:`baselines.policy_io.export_policy` writes it to
the data-only ``policy.npz`` (its first layer takes ``actor_dim`` inputs; the normalisation
statistics are cut to them).

``baselines.ppo.train(..., centralized_critic=True)`` builds all of it. This module imports
torch and stable-baselines3 when it is imported (the ``[rl]`` extra); ``baselines.ppo`` imports
it only for that option.
"""

from __future__ import annotations

from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn

__all__ = ["CentralCriticPolicy", "SplitMlpExtractor"]


def _mlp(n_in: int, widths, activation_fn) -> tuple[nn.Sequential, int]:
    """SB3's ``create_mlp`` hidden layers (no output layer) and their output width."""
    widths = [int(w) for w in widths]
    return nn.Sequential(*create_mlp(n_in, -1, widths, activation_fn)), (widths or [n_in])[-1]


class SplitMlpExtractor(nn.Module):
    """SB3's ``MlpExtractor`` with the actor reading only the first ``actor_dim`` features.

    Parameters
    ----------
    actor_dim : int
        Features the actor reads (the robot's own observation).
    feature_dim : int
        All features (observation and global state): the critic's input.
    net_arch : list of int or dict
        Hidden widths shared by both networks (``[64, 64]``), or ``dict(pi=[...], vf=[...])``.
    activation_fn : type of nn.Module
    """

    def __init__(self, actor_dim: int, feature_dim: int, net_arch, activation_fn):
        super().__init__()
        if isinstance(net_arch, dict):
            pi, vf = net_arch.get("pi", []), net_arch.get("vf", [])
        else:
            pi = vf = list(net_arch)
        self.actor_dim = int(actor_dim)
        self.policy_net, self.latent_dim_pi = _mlp(self.actor_dim, pi, activation_fn)
        self.value_net, self.latent_dim_vf = _mlp(int(feature_dim), vf, activation_fn)

    def forward(self, features):
        """``(actor latent, critic latent)`` of the features."""
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features):
        """The actor's latent from the first ``actor_dim`` features only."""
        return self.policy_net(features[..., : self.actor_dim])

    def forward_critic(self, features):
        """The critic's latent from every feature (observation and global state)."""
        return self.value_net(features)


class CentralCriticPolicy(ActorCriticPolicy):
    """``ActorCriticPolicy`` whose actor sees ``obs[:, :actor_dim]`` and critic all of ``obs``.

    Parameters
    ----------
    observation_space, action_space, lr_schedule
        As SB3's ``ActorCriticPolicy``.
    actor_dim : int
        The actor's part of each observation (``EngineVecEnv.actor_dim``); must lie in
        ``1 .. obs_size``.
    **actor_critic_kwargs
        ``net_arch``, ``activation_fn`` and the rest of ``ActorCriticPolicy``'s arguments;
        the features extractor must stay the default flatten (``share_features_extractor``
        is irrelevant: it has no weights).
    """

    def __init__(self, observation_space, action_space, lr_schedule, *args, actor_dim: int,
                 **actor_critic_kwargs):
        size = int(observation_space.shape[0])
        if isinstance(actor_dim, bool) or not 1 <= int(actor_dim) <= size:
            raise ValueError(f"actor_dim: must be an integer in 1..{size}, got {actor_dim!r}")
        self.actor_dim = int(actor_dim)
        super().__init__(observation_space, action_space, lr_schedule, *args, **actor_critic_kwargs)

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = SplitMlpExtractor(self.actor_dim, self.features_dim, self.net_arch,
                                               self.activation_fn)

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data["actor_dim"] = self.actor_dim
        return data
