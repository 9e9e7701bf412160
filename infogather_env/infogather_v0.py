"""PettingZoo module convention: ``env()``, ``parallel_env()``, ``raw_env``.

``parallel_env(**kwargs)`` is the native ``InfoGatherEnv``; ``raw_env`` its AEC form through
``parallel_to_aec``; ``env()`` adds the standard wrappers.
"""

from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec

from .env import InfoGatherEnv, observation_layout

__all__ = ["env", "parallel_env", "raw_env", "vector_env", "observation_layout", "InfoGatherEnv"]


def parallel_env(**kwargs) -> InfoGatherEnv:
    """The native parallel environment (keywords: see ``InfoGatherEnv``)."""
    return InfoGatherEnv(**kwargs)


def raw_env(**kwargs):
    """AEC environment made from the parallel one."""
    return parallel_to_aec(InfoGatherEnv(**kwargs))


def env(**kwargs):
    """AEC environment with PettingZoo's standard wrappers."""
    aec = raw_env(**kwargs)
    aec = wrappers.ClipOutOfBoundsWrapper(aec)
    aec = wrappers.OrderEnforcingWrapper(aec)
    return aec


def vector_env(num_envs: int, scenario="indoor", max_cycles: int = 200, **options_and_overrides):
    """``num_envs`` worlds stepped together (``InfoGatherVectorEnv``; options as ``parallel_env``)."""
    from .vector_env import InfoGatherVectorEnv

    return InfoGatherVectorEnv(num_envs, scenario=scenario, max_cycles=max_cycles, **options_and_overrides)
