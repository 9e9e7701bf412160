"""Scripted baselines for infogather_env: the paper's gradient controller and simple references.

Each policy is built as ``Policy(env, seed=None)`` and maps an observation dict to an action
dict: ``policy.actions(observations) -> {agent: action}``. :data:`POLICIES` names them all;
``POLICIES[name]`` is a policy factory ``(env, seed) -> policy`` as
``infogather_env.rollout.evaluate`` takes. The trained PPO policy lives in
:mod:`baselines.ppo` (it needs the ``[rl]`` extra).
"""

from .gradient import GradientPolicy
from .simple import LawnmowerPolicy, RandomPolicy, StaticPolicy

__all__ = ["GradientPolicy", "RandomPolicy", "StaticPolicy", "LawnmowerPolicy", "POLICIES",
           "make_policy"]

#: every baseline by name; each is constructible as ``POLICIES[name](env, seed=None)``
POLICIES = {
    "gradient": GradientPolicy,
    "random": RandomPolicy,
    "static": StaticPolicy,
    "lawnmower": LawnmowerPolicy,
}


def make_policy(name: str, env, seed: int | None = None):
    """A baseline by name (``"gradient"``, ``"random"``, ``"static"``, ``"lawnmower"``)."""
    if name not in POLICIES:
        raise ValueError(f"policy: unknown baseline {name!r}; choose from {sorted(POLICIES)}")
    return POLICIES[name](env, seed=seed)
