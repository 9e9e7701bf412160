"""The stable-baselines3 classes of the two SB3 adapters, defined at module level.

:class:`EngineVecEnv` is the vector engine as an SB3 ``VecEnv`` (:mod:`baselines.engine_vec_env`
documents its slots); :class:`SeededSB3VecEnv` is SuperSuit's SB3 wrapper with a working
``seed`` (:mod:`baselines.vec_env`). Importing this module imports stable-baselines3 and
SuperSuit (the ``[rl]`` extra); the factories of those two modules import it on first use.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from stable_baselines3.common.vec_env import VecEnv
from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

from infogather_env import infogather_v0
from infogather_env.env import observation_layout
from infogather_env.faces import NUM_ENVS, SCENARIO, build_spec
from infogather_env.spec import EnvSpec

from .arguments import check_bool, check_seed
from .engine_vec_env import MAX_CYCLES
from .vec_env import final_entropy_from_obs

__all__ = ["EngineVecEnv", "SeededSB3VecEnv"]


class EngineVecEnv(VecEnv):
    """``num_envs`` worlds x ``n_robots`` slots of the vector engine (module docstring).

    Parameters
    ----------
    scenario : str or Scenario
    num_envs : int
        Worlds; the VecEnv has ``num_envs * n_robots`` slots (its ``num_envs``).
    max_cycles : int
        Episode length (env steps; default 100).
    seed : int, optional
        Seed of the first ``reset`` (world ``k`` gets ``seed + k``).
    bootstrap_truncation : bool
        Mark ``TimeLimit.truncated`` on slots truncated at ``max_cycles``.
    render_mode : str, optional
    critic_state : bool
        Append the world's ``state()`` to every slot's observation (module docstring).
    spec : EnvSpec, optional
        The worlds' definition (its ``num_envs`` worlds), in place of ``scenario``,
        ``num_envs``, ``max_cycles`` and ``**overrides``; ``.env_spec`` is it either way (SB3's
        ``VecMonitor`` reads ``.spec`` as Gymnasium's registry spec).
    **overrides
        Env options (``reward``, ``team_reward``, ``failures``, ``centralized_reference``)
        and Scenario fields, as ``infogather_v0.vector_env`` takes them.
    """

    def __init__(self, scenario=SCENARIO, num_envs: int = NUM_ENVS, max_cycles: int = MAX_CYCLES,
                 seed: int | None = None, bootstrap_truncation: bool = True,
                 render_mode: str | None = None, critic_state: bool = False, *,
                 spec: EnvSpec | None = None, **overrides):
        self.env_spec = build_spec(spec, scenario=scenario, num_envs=num_envs, max_cycles=max_cycles,
                               **overrides)
        seed = check_seed("seed", seed, n=self.env_spec.num_envs)  # world k is reset with seed + k
        bootstrap_truncation = check_bool("bootstrap_truncation", bootstrap_truncation)
        critic_state = check_bool("critic_state", critic_state)
        self.vector_env = infogather_v0.vector_env(spec=self.env_spec, render_mode=render_mode)
        self.scenario = self.vector_env.scenario
        self.n_worlds = self.vector_env.num_envs
        self.n_robots = len(self.vector_env.possible_agents)
        self.bootstrap_truncation = bootstrap_truncation
        self.critic_state = critic_state
        space = self.vector_env.single_observation_space
        self.actor_dim = space.shape[0]
        if self.critic_state:
            st = self.vector_env.single_state_space
            space = gymnasium.spaces.Box(np.concatenate([space.low, st.low]),
                                         np.concatenate([space.high, st.high]),
                                         dtype=np.float32)
        super().__init__(self.n_worlds * self.n_robots, space,
                         self.vector_env.single_action_space)
        self._next_seed = None if seed is None else int(seed)
        self._actions = None
        self._empty = np.zeros((self.n_worlds, self.n_robots), dtype=bool)

    # ------------------------------------------------------------ reset / step
    def seed(self, seed: int | None = None) -> list[int | None]:
        """Seed the next ``reset``: world ``k`` with ``seed + k``; returns each slot's seed."""
        self._next_seed = seed = check_seed("seed", seed, n=self.n_worlds)
        if seed is None:
            return [None] * self.num_envs
        return list(np.repeat(seed + np.arange(self.n_worlds), self.n_robots).tolist())

    def reset(self) -> np.ndarray:
        """Reset every world (seeded by the last ``seed()``); ``(num_envs, obs_dim) float32``."""
        obs, infos = self.vector_env.reset(seed=self._next_seed)
        self._next_seed = None
        self._empty[:] = False
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._slots(obs, self.vector_env.state() if self.critic_state else None)

    def _slots(self, obs: np.ndarray, state: np.ndarray | None) -> np.ndarray:
        """``(W, n_r, obs_dim)`` (+ ``(W, state_dim)``) -> the ``(W * n_r, ...)`` slot rows."""
        if state is None:
            return obs.reshape(self.num_envs, -1)
        rows = np.empty((self.n_worlds, self.n_robots, self.observation_space.shape[0]),
                        dtype=np.float32)
        rows[..., :self.actor_dim] = obs
        rows[..., self.actor_dim:] = state[:, None, :]
        return rows.reshape(self.num_envs, -1)

    def step_async(self, actions: np.ndarray) -> None:
        """Keep ``actions`` ``(num_envs, 2)`` (slot order) for the next ``step_wait``."""
        a = np.asarray(actions)
        if a.shape != (self.num_envs, 2):
            raise ValueError(f"actions: must have shape {(self.num_envs, 2)}, got {a.shape}")
        self._actions = a.reshape(self.n_worlds, self.n_robots, 2)

    def step_wait(self):
        """One engine step of every world; the SB3 view of its outputs (module docstring)."""
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        obs, rewards, terms, truncs, infos = self.vector_env.step(self._actions)
        self._actions = None
        ended = infos["_final"]
        # a slot is done on the step its episode ends: its world ended, or it failed now
        done = (terms | truncs) & ~self._empty
        self._empty = terms & ~ended[:, None]  # the failed robots' slots, until their world resets
        state = self.vector_env.state() if self.critic_state else None
        terminal = obs.copy() if not ended.any() else np.where(
            ended[:, None, None], infos["final_observation"], obs)
        terminal_state = state
        if state is not None and ended.any():
            terminal_state = np.where(ended[:, None], infos["final_state"], state)
        terminal = self._slots(terminal, terminal_state)
        entropy = infos["entropy_bits"] if not ended.any() else np.where(
            ended[:, None], infos["final_info"]["entropy_bits"], infos["entropy_bits"])
        obs = self._slots(obs, state)
        # a failed robot's slot is empty from the step it fails on: the returned observation
        # starts the slot's next episode, its real last one is the terminal observation
        obs[self._empty.reshape(-1)] = 0.0
        flat_done = done.reshape(-1)
        infos_out = [{} for _ in range(self.num_envs)]
        # a robot that fails on the truncation step is terminated (its failure is real):
        # SB3 must not bootstrap it, so only slots truncated and not terminated are marked
        truncated = (truncs & ~terms).reshape(-1)
        entropy = entropy.reshape(-1)
        for j in np.flatnonzero(flat_done):
            info = infos_out[j]
            info["terminal_observation"] = terminal[j]
            info["final_entropy_bits"] = float(entropy[j])
            if self.bootstrap_truncation and truncated[j]:
                info["TimeLimit.truncated"] = True
        return (obs, rewards.reshape(-1).astype(np.float32),
                flat_done, infos_out)

    # ------------------------------------------------------------ the rest of VecEnv
    def close(self) -> None:
        """Close the vector env (and its renderer)."""
        self.vector_env.close()

    def get_images(self):
        """One ``(H, W, 3) uint8`` frame per world (``render_mode="rgb_array"``)."""
        return [self.vector_env.render(world=k) for k in range(self.n_worlds)]

    def get_attr(self, attr_name, indices=None):
        """The vector env's attribute, once per slot in ``indices``."""
        own = ("scenario", "env_spec", "n_worlds", "n_robots", "critic_state", "actor_dim")
        target = self if attr_name in own else self.vector_env
        return [getattr(target, attr_name)] * len(list(self._get_indices(indices)))

    def set_attr(self, attr_name, value, indices=None) -> None:
        """Set an attribute of the vector env (shared by every slot)."""
        setattr(self.vector_env, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        """Call a vector-env method once; its result is returned for every slot."""
        result = getattr(self.vector_env, method_name)(*method_args, **method_kwargs)
        return [result] * len(list(self._get_indices(indices)))

    def env_is_wrapped(self, wrapper_class, indices=None):
        """No slot is wrapped in a Gymnasium wrapper."""
        return [False] * len(list(self._get_indices(indices)))


class SeededSB3VecEnv(SB3VecEnvWrapper):
    """SuperSuit's SB3 wrapper whose ``seed`` reaches the next ``reset``.

    It also adds ``final_entropy_bits`` to the infos of finished episodes: from the
    ``terminal_observation``, or, when that is ``black_death_v3``'s empty slot, from the
    slot's observation one step earlier (NaN for a robot that had failed).
    """

    def __init__(self, venv, n_cells: int, n_values: int):
        super().__init__(venv)
        self._next_seed = None
        self._cells = (n_cells, n_values)
        self._radius = observation_layout(n_cells, n_values)["sensor_radius"]
        self._last_obs = None

    def seed(self, seed=None):
        """Seed the next ``reset``: copy ``j`` with ``seed + j``; returns each slot's seed."""
        self._next_seed = seed = check_seed("seed", seed, n=self.num_envs)
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def get_attr(self, attr_name, indices=None):
        """SuperSuit's ``get_attr``, with ``render_mode`` answered by the wrapper."""
        if attr_name == "render_mode":
            return [self.render_mode] * self.num_envs
        return super().get_attr(attr_name, indices)

    def reset(self, seed=None, options=None):
        """Reset every copy, seeded by the last ``seed()`` unless ``seed`` is given."""
        seed = self._next_seed if seed is None else seed
        self._next_seed = None
        observations, self.reset_infos = self.venv.reset(seed=seed, options=options)
        self._last_obs = np.array(observations)
        return observations

    def step_wait(self):
        """SuperSuit's step, with ``final_entropy_bits`` in the infos of finished episodes."""
        obs, rewards, dones, infos = super().step_wait()
        for i in np.flatnonzero(dones):
            final = infos[i].get("terminal_observation")
            # a zero sensor radius marks an empty slot (a failed robot, black death)
            if (final is None or final[self._radius][0] <= 0) and self._last_obs is not None:
                final = self._last_obs[i]
            alive = final is not None and final[self._radius][0] > 0
            infos[i]["final_entropy_bits"] = (
                float(final_entropy_from_obs(final, *self._cells)) if alive else np.nan
            )
        self._last_obs = np.array(obs)
        return obs, rewards, dones, infos
