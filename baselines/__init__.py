"""Scripted baselines for infogather_env: the paper's gradient controller and simple references.

Each policy is built with the environment and maps an observation dict to an action dict:
``policy.actions(observations) -> {agent: action}``.
"""

from .gradient import GradientPolicy
from .simple import LawnmowerPolicy, RandomPolicy, StaticPolicy

__all__ = ["GradientPolicy", "RandomPolicy", "StaticPolicy", "LawnmowerPolicy", "make_policy"]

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
    if name == "random":
        return RandomPolicy(env, seed=seed)
    return POLICIES[name](env)
