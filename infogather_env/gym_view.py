"""Gymnasium view: one agent commanding every robot, for single-agent algorithms.

Importing ``infogather_env`` registers (once) the ids

| id                         | scenario   | robots | cells | action shape | observation shape |
|----------------------------|------------|--------|-------|--------------|-------------------|
| ``infogather/Indoor-v0``   | indoor     | 5      | 10    | ``(10,)``    | ``(200,)``        |
| ``infogather/Outdoor-v0``  | outdoor    | 5      | 58    | ``(10,)``    | ``(920,)``        |
| ``infogather/Swarm100-v0`` | swarm100   | 100    | 10    | ``(200,)``   | ``(4000,)``       |

(``n_r * (10 + 3 n_w)`` with the presets' binary cells: ``n_r`` times the parallel env's
observation size.)

>>> import gymnasium, infogather_env
>>> env = gymnasium.make("infogather/Indoor-v0", max_cycles=100, n_consensus_rounds=10)

### Actions

``Box(-1, 1, (2 n_r,), float32)``: robot ``i``'s velocity command (fraction of ``max_speed``)
is ``action[2 i : 2 i + 2]``; commands to failed robots are ignored, values outside [-1, 1]
clipped. Wrong shapes, NaN or infinite values, strings, booleans, complex numbers and masked
arrays raise ``ValueError`` before any state changes.

### Observations

``Box(float32)`` of shape ``(n_r * obs_size,)``: robot ``i``'s own observation (the parallel
env's layout, ``observation_layout``) in ``obs[i * obs_size : (i + 1) * obs_size]``. The
robots' observations are used rather than ``state()``, which holds the ground truth that no
robot can see. A failed robot keeps its slot, filled with zeros, so the shape never changes
(its zero ``sensor_radius`` marks it: a live robot's radius is positive); the bounds are the
parallel env's finite per-slice bounds (see ``infogather_env.env``), widened to contain 0.

### Rewards

``aggregate="sum"`` (default): the sum of the live robots' rewards (the parallel env's
``reward`` option: ``"utility"`` or ``"entropy_drop"``); ``aggregate="mean"``: their mean.

### Episode end

``truncated`` at ``max_cycles``; ``terminated`` when every robot has failed before that.

### Infos

``entropy_bits`` ``(n_r,)`` (NaN for failed robots), ``mean_entropy_bits``, ``utility_bits``
``(n_r,)``, ``alive`` ``(n_r,)`` bool, and ``centralized_entropy_bits`` when the env is made with
``centralized_reference=True``.

### Arguments

``CentralizedGymEnv(scenario="indoor", max_cycles=200, render_mode=None, aggregate="sum",
**kwargs)``: ``kwargs`` are the parallel env's options (``reward``, ``team_reward``,
``failures``, ``centralized_reference``) and Scenario fields.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from .env import InfoGatherEnv
from .scenarios import Scenario
from .validation import check_actions, check_seed

__all__ = ["CentralizedGymEnv", "GYM_IDS", "register_envs"]

#: Registered ids and their scenario preset.
GYM_IDS = {
    "infogather/Indoor-v0": "indoor",
    "infogather/Outdoor-v0": "outdoor",
    "infogather/Swarm100-v0": "swarm100",
}
AGGREGATES = ("sum", "mean")


class CentralizedGymEnv(gymnasium.Env):
    """Every robot of an ``InfoGatherEnv`` driven by one Gymnasium agent.

    See the module docstring for the spaces, the reward and the arguments.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        scenario: str | Scenario = "indoor",
        max_cycles: int = 200,
        render_mode: str | None = None,
        aggregate: str = "sum",
        **kwargs: Any,
    ):
        if aggregate not in AGGREGATES:
            raise ValueError(f"aggregate: must be one of {AGGREGATES}, got {aggregate!r}")
        self.par_env = InfoGatherEnv(
            scenario=scenario, max_cycles=max_cycles, render_mode=render_mode, **kwargs
        )
        self.render_mode = render_mode
        self.aggregate = aggregate
        self.agents = list(self.par_env.possible_agents)
        self._index = {a: i for i, a in enumerate(self.agents)}
        n = len(self.agents)
        single = self.par_env.observation_space(self.agents[0])
        self._obs_size = single.shape[0]
        low = np.minimum(np.tile(single.low, n), 0.0).astype(np.float32)
        high = np.maximum(np.tile(single.high, n), 0.0).astype(np.float32)
        self.observation_space = gymnasium.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (2 * n,), dtype=np.float32)

    @property
    def scenario(self) -> Scenario:
        """The ``Scenario`` in use (after overrides)."""
        return self.par_env.scenario

    def _flat_obs(self, observations: dict) -> np.ndarray:
        out = np.zeros((len(self.agents), self._obs_size), dtype=np.float32)
        alive = self.par_env.active
        for i, a in enumerate(self.agents):
            if a in observations and alive[i]:
                out[i] = observations[a]
        return out.reshape(-1)

    def _info(self, infos: dict) -> dict:
        n = len(self.agents)
        ent = np.full(n, np.nan)
        util = np.full(n, np.nan)
        alive = np.zeros(n, dtype=bool)
        for i, a in enumerate(self.agents):
            if a in infos and self.par_env.active[i]:
                ent[i] = infos[a]["entropy_bits"]
                util[i] = infos[a]["utility_bits"]
                alive[i] = True
        info = {
            "entropy_bits": ent,
            "mean_entropy_bits": float(np.nanmean(ent)) if alive.any() else float("nan"),
            "utility_bits": util,
            "alive": alive,
        }
        for v in infos.values():
            if "centralized_entropy_bits" in v:
                info["centralized_entropy_bits"] = float(v["centralized_entropy_bits"])
            break
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset the parallel env (seeded like it) and return the joint observation."""
        seed = check_seed(seed)  # numpy integers too; negative or non-integer: ValueError
        super().reset(seed=seed)
        observations, infos = self.par_env.reset(seed=seed, options=options)
        return self._flat_obs(observations), self._info(infos)

    def step(self, action):
        """Split ``action`` into per-robot commands and step every live robot at once."""
        # the parallel env's rule: finite reals only (no text, bool, complex or masked arrays)
        a = check_actions(action, self.action_space.shape, "action").reshape(len(self.agents), 2)
        actions = {ag: a[self._index[ag]] for ag in self.par_env.agents}
        observations, rewards, terms, truncs, infos = self.par_env.step(actions)
        r = np.array(list(rewards.values()), dtype=np.float64)
        reward = float(r.sum() if self.aggregate == "sum" else r.mean()) if len(r) else 0.0
        truncated = bool(truncs) and all(truncs.values())
        terminated = not self.par_env.agents and not truncated
        return self._flat_obs(observations), reward, terminated, truncated, self._info(infos)

    def render(self):
        """The parallel env's drawing (``rgb_array``: an (H, W, 3) uint8 array)."""
        return self.par_env.render()

    def close(self) -> None:
        """Close the parallel env's renderer."""
        self.par_env.close()


def register_envs() -> None:
    """Register :data:`GYM_IDS` with Gymnasium; ids already registered are left alone."""
    for env_id, preset in GYM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="infogather_env.gym_view:CentralizedGymEnv",
                vector_entry_point="infogather_env.gym_vector:CentralizedVectorEnv",
                kwargs={"scenario": preset},
            )


register_envs()
