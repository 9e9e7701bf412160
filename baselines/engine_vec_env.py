"""The vector engine as a stable-baselines3 ``VecEnv``: one slot per (world, robot), no SuperSuit.

``EngineVecEnv(scenario, num_envs=W, ...)`` steps ``W`` worlds of
:class:`infogather_env.vector_env.InfoGatherVectorEnv` at once and shows SB3 ``W * n_robots``
slots; slot ``k * n_robots + i`` is robot ``i`` of world ``k``. One SB3 policy on all slots is
**parameter sharing**, the same as the SuperSuit route (:func:`baselines.vec_env.make_vec_env`),
but every step is one batched engine call.

| SB3 array        | shape                                 | from the vector env                     |
|------------------|---------------------------------------|-----------------------------------------|
| observations     | ``(W * n_robots, obs_dim) float32``   | ``obs.reshape(-1, obs_dim)``            |
| actions          | ``(W * n_robots, 2)``                 | reshaped to ``(W, n_robots, 2)``        |
| rewards, dones   | ``(W * n_robots,)``                   | ``rewards``; the convention below       |
| infos            | a list of ``W * n_robots`` dicts      | filled on done slots only               |

Episode ends (SB3's same-step autoreset): when a world's episode ends (truncated at
``max_cycles``, or every robot failed) its live slots are done, ``info["terminal_observation"]``
holds the ended episode's last observation (the vector env's ``final_observation``) and the
returned observation is the new episode's first. ``info["TimeLimit.truncated"]`` is ``True`` on
slots truncated at ``max_cycles`` (SB3 then bootstraps from the terminal observation); with
``bootstrap_truncation=False`` it is never set, and truncation counts as terminal.

Failed robots (``failures=``): a robot's slot is done **once**, on the step it fails
(``terminal_observation`` its real last observation, no ``TimeLimit.truncated``: a failure is
a true termination). From the next step until its world resets the slot holds zeros: observation
all zeros (a zero ``sensor_radius`` marks it), reward 0, done ``False``. When the world resets,
the slot simply continues with the new episode's first observation, so SB3's next episode of
that slot (and ``VecMonitor``'s length ``l``) includes the zero steps; its return does not
change (they add 0).

Centralized critic (``critic_state=True``): every slot's observation is the robot's own
observation followed by its world's global state, ``[obs, state()]``
``(obs_dim + state_dim,) float32`` (``terminal_observation``: the ended episode's last
observation and ``final_state``); ``actor_dim = obs_dim`` marks where the actor's part ends.
:class:`baselines.central_critic.CentralCriticPolicy` reads only that part for its actions and
the whole vector for its value (MAPPO's centralized critic). A failed robot's zero slot is zero
in both parts.

Every done slot's info has ``final_entropy_bits``: that robot's belief entropy (bits) after
its episode's last step (the vector env's ``entropy_bits``), read by ``VecMonitor``'s
``info_keywords`` and the training curve.

Seeding: ``seed(s)`` makes the next ``reset()`` seed world ``k`` with ``s + k`` (and returns
every slot's world seed); ``PPO(seed=s)`` calls it. Later episodes follow the vector env's
rule (``infogather_env.vector_env``): the same seed, the same trajectory.

``get_attr`` / ``set_attr`` / ``env_method`` act on the one vector env (every slot sees the same
value); ``get_images`` returns one frame per world; ``render()`` tiles them.

Stable-baselines3 is imported only when the class is first built (:func:`engine_vec_env_class`).
"""

from __future__ import annotations

import functools

import gymnasium
import numpy as np

from infogather_env import infogather_v0

from .arguments import check_bool, check_int, check_seed

__all__ = ["make_engine_vec_env", "engine_vec_env_class"]


@functools.cache
def engine_vec_env_class():
    """The ``EngineVecEnv`` class (a ``stable_baselines3`` ``VecEnv``), built after the import."""
    from stable_baselines3.common.vec_env import VecEnv

    class EngineVecEnv(VecEnv):
        """``num_envs`` worlds x ``n_robots`` slots of the vector engine (module docstring).

        Parameters
        ----------
        scenario : str or Scenario
        num_envs : int
            Worlds; the VecEnv has ``num_envs * n_robots`` slots (its ``num_envs``).
        max_cycles : int
            Episode length (env steps).
        seed : int, optional
            Seed of the first ``reset`` (world ``k`` gets ``seed + k``).
        bootstrap_truncation : bool
            Mark ``TimeLimit.truncated`` on slots truncated at ``max_cycles``.
        render_mode : str, optional
        critic_state : bool
            Append the world's ``state()`` to every slot's observation (module docstring).
        **options
            Env options (``reward``, ``team_reward``, ``failures``, ``centralized_reference``)
            and Scenario fields, as ``infogather_v0.vector_env`` takes them.
        """

        def __init__(self, scenario="indoor", num_envs: int = 1, max_cycles: int = 100,
                     seed: int | None = None, bootstrap_truncation: bool = True,
                     render_mode: str | None = None, critic_state: bool = False, **options):
            num_envs = check_int("num_envs", num_envs, 1)
            seed = check_seed("seed", seed, n=num_envs)  # world k is reset with seed + k
            max_cycles = check_int("max_cycles", max_cycles, 1)
            bootstrap_truncation = check_bool("bootstrap_truncation", bootstrap_truncation)
            critic_state = check_bool("critic_state", critic_state)
            self.vector_env = infogather_v0.vector_env(
                num_envs, scenario=scenario, max_cycles=max_cycles, render_mode=render_mode,
                **options,
            )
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
            self._dead = np.zeros((self.n_worlds, self.n_robots), dtype=bool)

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
            self._dead[:] = False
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
            done = (terms | truncs) & ~self._dead
            self._dead = terms & ~ended[:, None]  # masked from the next step until the reset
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
            # a dead robot's slot is zeros, from the step it fails on (the vector env masks only
            # its own observation, and from the next step)
            obs[self._dead.reshape(-1)] = 0.0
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
            self.vector_env.close()

        def get_images(self):
            """One ``(H, W, 3) uint8`` frame per world (``render_mode="rgb_array"``)."""
            return [self.vector_env.render(world=k) for k in range(self.n_worlds)]

        def get_attr(self, attr_name, indices=None):
            """The vector env's attribute, once per slot in ``indices``."""
            own = ("scenario", "n_worlds", "n_robots", "critic_state", "actor_dim")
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
            return [False] * len(list(self._get_indices(indices)))

    return EngineVecEnv


def make_engine_vec_env(scenario="indoor", num_envs: int = 1, seed: int | None = None,
                        max_cycles: int = 100, monitor: bool = True, **options):
    """An :func:`engine_vec_env_class` VecEnv, optionally in SB3's ``VecMonitor``.

    ``PPO("MlpPolicy", make_engine_vec_env("indoor", num_envs=16), seed=0)`` trains one policy
    shared by the 80 robot slots of 16 worlds.

    Parameters
    ----------
    scenario : str or Scenario
    num_envs : int
        Worlds (each gives ``n_robots`` slots).
    seed : int, optional
        Seed of the first reset (world ``k`` gets ``seed + k``).
    max_cycles : int
    monitor : bool
        Wrap in ``VecMonitor`` (episode returns and ``final_entropy_bits`` in the infos).
    **options
        ``bootstrap_truncation``, ``render_mode``, env options and Scenario fields.

    Returns
    -------
    stable_baselines3.common.vec_env.VecEnv
        Observations ``(num_envs * n_robots, obs_dim) float32``; ``.scenario`` is the Scenario.
    """
    from stable_baselines3.common.vec_env import VecMonitor

    monitor = check_bool("monitor", monitor)
    vec = engine_vec_env_class()(scenario, num_envs=num_envs, max_cycles=max_cycles, seed=seed,
                                 **options)
    sc = vec.scenario
    if monitor:
        vec = VecMonitor(vec, info_keywords=("final_entropy_bits",))
        vec.scenario = sc
    return vec
