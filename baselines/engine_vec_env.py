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

Failed robots (``failures=``) follow every face's slot convention
(:mod:`infogather_env.faces`): a robot's slot is done **once**, on the step it fails
(``terminal_observation`` its real last observation, no ``TimeLimit.truncated``: a failure is
a true termination); the returned observation starts the slot's next episode, which is empty
until its world resets: observation all zeros (a zero ``sensor_radius`` marks it), reward 0,
done ``False``. When the world resets, the slot simply continues with the new episode's first
observation, so SB3's next episode of that slot (and ``VecMonitor``'s length ``l``) includes
the zero steps; its return does not change (they add 0).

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

``EngineVecEnv(spec=spec)`` (an :class:`~infogather_env.spec.EnvSpec`; its ``num_envs`` worlds)
or the keywords, which make the spec; ``.env_spec`` is it either way (``.spec`` is Gymnasium's
registry spec to SB3's ``VecMonitor``, so the adapters leave that name alone).

The class is :class:`baselines.sb3_vec_envs.EngineVecEnv`; stable-baselines3 is imported only
when it is first used (:func:`engine_vec_env_class`).
"""

from __future__ import annotations

from infogather_env import infogather_v0  # noqa: F401  (the face the adapter is built on)
from infogather_env.faces import NUM_ENVS, SCENARIO, Default

from .arguments import check_bool

__all__ = ["make_engine_vec_env", "engine_vec_env_class", "MAX_CYCLES"]

#: the engine adapter's episode length when neither ``max_cycles`` nor a spec is given
MAX_CYCLES = Default(100)


def engine_vec_env_class():
    """The ``EngineVecEnv`` class (:class:`baselines.sb3_vec_envs.EngineVecEnv`), imported on first use."""
    from .sb3_vec_envs import EngineVecEnv

    return EngineVecEnv


def make_engine_vec_env(scenario=SCENARIO, num_envs: int = NUM_ENVS, seed: int | None = None,
                        max_cycles: int = MAX_CYCLES, monitor: bool = True, *, spec=None, **overrides):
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
        Default 100.
    monitor : bool
        Wrap in ``VecMonitor`` (episode returns and ``final_entropy_bits`` in the infos).
    spec : EnvSpec, optional
        In place of ``scenario``, ``num_envs``, ``max_cycles`` and the env options.
    **overrides
        Env options and Scenario fields, and the adapter's ``bootstrap_truncation``,
        ``render_mode``.

    Returns
    -------
    stable_baselines3.common.vec_env.VecEnv
        Observations ``(num_envs * n_robots, obs_dim) float32``; ``.scenario`` is the Scenario,
        ``.env_spec`` the spec.
    """
    from stable_baselines3.common.vec_env import VecMonitor

    monitor = check_bool("monitor", monitor)
    vec = engine_vec_env_class()(scenario, num_envs=num_envs, max_cycles=max_cycles, seed=seed,
                                 spec=spec, **overrides)
    if monitor:
        sc, spec = vec.scenario, vec.env_spec
        vec = VecMonitor(vec, info_keywords=("final_entropy_bits",))
        vec.scenario, vec.env_spec = sc, spec
    return vec
