"""PettingZoo module convention: ``env()``, ``parallel_env()``, ``raw_env``.

``parallel_env(**overrides)`` is the native ``InfoGatherEnv``; ``raw_env`` its AEC form through
``parallel_to_aec``; ``env()`` adds :class:`ActionCheckWrapper` and PettingZoo's
``OrderEnforcingWrapper``. Each takes ``spec=`` (an ``EnvSpec``) in place of the keywords;
``env(spec=spec).unwrapped.spec`` is it.
"""

from __future__ import annotations

import numpy as np
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec

from .env import InfoGatherEnv, check_action, observation_layout
from .faces import MAX_CYCLES, NUM_ENVS, SCENARIO
from .spec import EnvSpec
from .validation import UnknownAgentError

__all__ = [
    "env", "parallel_env", "raw_env", "vector_env", "observation_layout", "InfoGatherEnv",
    "ActionCheckWrapper",
]


def parallel_env(**overrides) -> InfoGatherEnv:
    """The native parallel environment (keywords, ``spec=``: see ``InfoGatherEnv``)."""
    return InfoGatherEnv(**overrides)


def raw_env(**overrides):
    """AEC environment made from the parallel one."""
    return parallel_to_aec(InfoGatherEnv(**overrides))


class ActionCheckWrapper(wrappers.BaseWrapper):
    """Validate each agent's action at its own AEC step, as the parallel env does.

    In place of PettingZoo's ``ClipOutOfBoundsWrapper``, which asserts on bad shapes and warns
    on every float64 action (``Box.contains`` checks the dtype): a bad action raises the
    parallel env's ``ValueError`` at once, before the AEC buffer holds it; a good one is clipped
    to ``[-1, 1]`` and cast to the space's float32, silently. Terminated or truncated agents
    step with ``None`` as PettingZoo requires. ``observe`` of an unknown agent raises
    ``UnknownAgentError`` (a ``ValueError``, and a ``KeyError``) naming it.
    """

    def step(self, action) -> None:
        """Check (``ValueError``) and clip a live agent's action, then step."""
        agent = self.agent_selection
        dead = self.terminations.get(agent, False) or self.truncations.get(agent, False)
        if not dead:
            action = check_action(action, f"action for {agent!r}").astype(np.float32)
        super().step(action)

    @property
    def spec(self) -> EnvSpec:
        """The parallel env's :class:`EnvSpec`."""
        return self.unwrapped.spec

    def observe(self, agent: str):
        """``agent``'s observation; an id that is not the env's raises ``UnknownAgentError``."""
        if not isinstance(agent, str) or agent not in self.possible_agents:
            raise UnknownAgentError(f"agent: unknown agent {agent!r}")
        return super().observe(agent)


def env(**overrides):
    """AEC environment with the action check and PettingZoo's order enforcement."""
    aec = raw_env(**overrides)
    aec = ActionCheckWrapper(aec)
    aec = wrappers.OrderEnforcingWrapper(aec)
    return aec


def vector_env(num_envs: int = NUM_ENVS, scenario=SCENARIO, max_cycles: int = MAX_CYCLES,
               threads: int | None = None, *, spec: EnvSpec | None = None, **overrides):
    """``num_envs`` worlds stepped together (``InfoGatherVectorEnv``; overrides as ``parallel_env``).

    ``vector_env(spec=spec)`` takes the number of worlds from the spec; ``vector_env(8, ...)``
    makes one. ``threads``: numba threads of the compiled kernels (default: every core).
    """
    from .vector_env import InfoGatherVectorEnv

    return InfoGatherVectorEnv(num_envs, scenario=scenario, max_cycles=max_cycles, threads=threads,
                               spec=spec, **overrides)
