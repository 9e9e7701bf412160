"""The single-agent (centralized) view, batched: a Gymnasium ``VectorEnv`` served by the engine.

``gymnasium.make_vec("infogather/Indoor-v0", num_envs=N)`` returns a ``CentralizedVectorEnv``:
``N`` worlds stepped together by the vector engine (``vector_env.py``), each seen as
``gym_view.CentralizedGymEnv`` sees one world.

| Array        | Shape                          | Meaning                                           |
|--------------|--------------------------------|---------------------------------------------------|
| actions      | ``(N, 2 n_r)``                 | world k, robot i: ``actions[k, 2i:2i+2]``         |
| observations | ``(N, n_r * obs_dim) float32`` | world k, robot i: ``obs[k, i*obs_dim:(i+1)*obs_dim]`` |
| rewards      | ``(N,) float64``               | sum (``aggregate="sum"``) or mean of robots' rewards |
| terminations | ``(N,) bool``                  | every robot failed before ``max_cycles``          |
| truncations  | ``(N,) bool``                  | ``max_cycles`` reached                            |

A failed robot's slot is zeros from the step it fails on, as in the single view. Infos are
a dict of arrays with a leading ``N`` (and Gymnasium's ``_key`` masks): ``entropy_bits``
``(N, n_r)`` (NaN for failed robots), ``mean_entropy_bits`` ``(N,)``, ``utility_bits``
``(N, n_r)`` (NaN for failed robots), ``alive`` ``(N, n_r)`` bool and, with
``centralized_reference=True``, ``centralized_entropy_bits`` ``(N,)``.

Autoreset (``autoreset_mode``, in ``metadata["autoreset_mode"]``): ``"same_step"`` (default): a
world whose episode ended is reset in the same call; ``infos["final_obs"]`` (an object array, an
observation where ``infos["_final_obs"]``) and ``infos["final_info"]`` keep the ended episode's
last. ``"next_step"`` (``gymnasium.make_vec(id, num_envs=N, autoreset_mode="next_step")``, as
Gymnasium's ``SyncVectorEnv``): the ended episode's last observation is returned as it is, and the
world's next step ignores its action and returns the reset's observation with reward 0. Gymnasium's
``VectorObservationWrapper`` family (``NormalizeObservation``, ``TransformObservation``, ...)
accepts only next-step. ``make_vec``'s ``wrappers=`` and ``vector_kwargs=`` are refused by
Gymnasium for any vector entry point: with ``vectorization_mode="sync"`` they work on a
``SyncVectorEnv`` of single views, one world at a time.

Seeding: ``reset(seed=s)`` seeds world ``k`` with ``s + k``: world ``k`` then follows
``gymnasium.make(id)`` reset with ``s + k``; its ``e``-th automatic reset is seeded with
``s + k + e * N`` (``vector_env.py``).

TorchRL: ``torchrl.envs.GymWrapper(gymnasium.make_vec(id, num_envs=N))`` is a batched TorchRL
env of batch size ``(N,)`` (it reads ``autoreset_mode`` and ``final_obs``, and refuses next-step).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector.utils import batch_space

from .gym_view import CentralizedGymEnv
from .scenarios import Scenario
from .validation import check_actions, check_seed
from .vector_env import InfoGatherVectorEnv, check_autoreset_mode

__all__ = ["CentralizedVectorEnv"]

# gymnasium >= 1.1 names the autoreset modes with an enum; 1.0 has only the strings
_ENUM = getattr(gymnasium.vector, "AutoresetMode", None)
_MODES = {"same_step": getattr(_ENUM, "SAME_STEP", "same_step"),
          "next_step": getattr(_ENUM, "NEXT_STEP", "next_step")}


class CentralizedVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` worlds of the centralized Gymnasium view (see the module docstring).

    Parameters
    ----------
    num_envs : int
    scenario : str or Scenario
    max_cycles : int
    render_mode : str or None
    aggregate : str
        ``"sum"`` or ``"mean"`` of the live robots' rewards.
    autoreset_mode : str or gymnasium.vector.AutoresetMode
        ``"same_step"`` (default) or ``"next_step"`` (module docstring).
    **kwargs
        The parallel env's options (``reward``, ``team_reward``, ``failures``,
        ``centralized_reference``) and Scenario fields.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 4,
                "autoreset_mode": _MODES["same_step"]}

    def __init__(self, num_envs: int = 1, scenario: str | Scenario = "indoor",
                 max_cycles: int = 200, render_mode: str | None = None, aggregate: str = "sum",
                 autoreset_mode: Any = _MODES["same_step"], **kwargs: Any):
        mode = check_autoreset_mode(autoreset_mode)
        # the single view checks aggregate and builds the single spaces: one source of truth
        view = CentralizedGymEnv(scenario=scenario, max_cycles=max_cycles, aggregate=aggregate,
                                 **kwargs)
        self.vector_env = InfoGatherVectorEnv(num_envs, scenario=scenario, max_cycles=max_cycles,
                                              render_mode=render_mode, autoreset_mode=mode, **kwargs)
        self.num_envs = self.vector_env.num_envs
        self.render_mode = render_mode
        self.autoreset_mode = _MODES[mode]  # as gymnasium's SyncVectorEnv (TorchRL reads it)
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.aggregate = aggregate
        self.n_robots = len(self.vector_env.possible_agents)
        self.single_observation_space = view.observation_space
        self.single_action_space = view.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.centralized_reference = self.vector_env.config.centralized_reference
        self._alive = np.ones((self.num_envs, self.n_robots), dtype=bool)
        self._restarting = np.zeros(self.num_envs, dtype=bool)  # next-step: reset in this step
        view.close()

    @property
    def scenario(self) -> Scenario:
        """The ``Scenario`` in use (after overrides)."""
        return self.vector_env.scenario

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        """Reset every world: world ``k`` with ``seed + k`` (a list must be ``s, s + 1, ...``).

        Returns
        -------
        obs : (num_envs, n_robots * obs_dim) float32
        infos : dict of arrays with a leading num_envs
        """
        if isinstance(seed, (list, tuple)) or (isinstance(seed, np.ndarray) and seed.ndim > 0):
            seeds = [check_seed(s, f"seed[{k}]") for k, s in enumerate(list(seed))]
            if len(seeds) != self.num_envs or None in seeds or any(
                    s != seeds[0] + k for k, s in enumerate(seeds)):
                raise ValueError(
                    f"seed: a list must hold {self.num_envs} consecutive seeds s, s + 1, ... "
                    f"(world k is seeded with s + k), got {seed!r}")
            seed = seeds[0]
        seed = check_seed(seed)  # None or any integer >= 0, as the single view
        if seed is not None:
            self._np_random, self._np_random_seed = gymnasium.utils.seeding.np_random(seed)
        obs, infos = self.vector_env.reset(seed=seed, options=options)
        self._alive = infos["active"].copy()
        self._restarting[:] = False
        return obs.reshape(self.num_envs, -1), self._infos(infos, self._alive)

    def step(self, actions):
        """Step every world with ``actions`` ``(num_envs, 2 n_robots)``; ended worlds reset."""
        # the single view's rule: finite reals only (no text, bool, complex or masked arrays)
        a = check_actions(actions, self.action_space.shape, "actions")
        obs, rewards, terms, truncs, infos = self.vector_env.step(
            a.reshape(self.num_envs, self.n_robots, 2))
        restarting = self._restarting[:, None]  # next-step: the vector env has just reset them
        stepped = self._alive & ~restarting  # the robots the single view steps (and sums rewards over)
        # robots failing in this step show zeros, as in the single view
        alive = np.where(restarting, infos["active"], stepped & ~terms)
        if self.aggregate == "sum":
            reward = rewards.sum(axis=1)
        else:
            n = stepped.sum(axis=1)
            reward = np.where(n > 0, rewards.sum(axis=1) / np.maximum(n, 1), 0.0)
        truncated = truncs.any(axis=1)
        if self.vector_env.autoreset_mode == "next_step":
            ended = truncated | ~alive.any(axis=1)
            self._restarting = ended
            obs = np.where(alive[:, :, None], obs, 0.0).astype(np.float32)
            out_infos = self._infos(infos, alive)
            self._alive = alive
        else:
            ended = infos["_final"]
            obs, out_infos = self._same_step_outputs(obs, infos, alive, ended)
        return obs.reshape(self.num_envs, -1), reward, ended & ~truncated, truncated, out_infos

    def _same_step_outputs(self, obs, infos, alive, ended):
        """The new episodes' first observations and infos, the ended ones' last under ``final_*``."""
        final_obs = np.where(alive[:, :, None], infos.get("final_observation", obs), 0.0)
        obs = np.where(alive[:, :, None] | ended[:, None, None], obs, 0.0).astype(np.float32)
        out_infos = self._infos(infos, np.where(ended[:, None], infos["active"], alive))
        if ended.any():
            final = np.full(self.num_envs, None, dtype=object)
            for k in np.flatnonzero(ended):
                final[k] = final_obs[k].reshape(-1).astype(np.float32)
            out_infos["final_obs"], out_infos["_final_obs"] = final, ended.copy()
            fin = self._infos(infos["final_info"], alive)
            out_infos["final_info"] = {
                key: val for key, val in fin.items() if not key.startswith("_")}
            for key in list(out_infos["final_info"]):
                out_infos["final_info"]["_" + key] = ended.copy()
            out_infos["_final_info"] = ended.copy()
        self._alive = np.where(ended[:, None], infos["active"], alive)
        return obs, out_infos

    def _infos(self, infos: dict, alive: np.ndarray) -> dict[str, np.ndarray]:
        """The single view's infos, batched, with Gymnasium's ``_key`` masks (all True)."""
        ent = np.where(alive, infos["entropy_bits"], np.nan)
        n = alive.sum(axis=1)
        mean = np.where(n > 0, np.where(alive, ent, 0.0).sum(axis=1) / np.maximum(n, 1), np.nan)
        out = {
            "entropy_bits": ent,
            "mean_entropy_bits": mean,
            "utility_bits": np.where(alive, infos["utility_bits"], np.nan),
            "alive": alive.copy(),
        }
        if self.centralized_reference:
            # the same value in every live robot's slot (0 in a failed one; an entropy is >= 0)
            out["centralized_entropy_bits"] = infos["centralized_entropy_bits"].max(axis=1)
        every = np.ones(self.num_envs, dtype=bool)
        for key in list(out):
            out["_" + key] = every
        return out

    def render(self):
        """Every world's frame (``rgb_array``: a tuple of (H, W, 3) uint8 arrays)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; nothing drawn")
            return None
        return tuple(self.vector_env.render(world=k) for k in range(self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:
        """Close the renderer's window, if any."""
        if getattr(self, "vector_env", None) is not None:  # None if __init__ raised
            self.vector_env.close()
