"""Policies rolled out over a batch of worlds: the pieces the benchmark, the sweep and evaluation share.

World ``k`` of ``vector_env(W).reset(seed=s)`` is the single env reset with seed ``s + k`` (the
vector env's seeding guarantee), so ``W`` seeded episodes of one scenario are one batch of
worlds stepped together. A policy acts on the batched observations ``(W, n_r, obs_dim)``
through ``actions_batch``; :class:`WorldPolicies` gives every world its own policy instance
(built with that world's seed, as a single env's episode would build it) and calls each on its
world's rows, through ``actions_batch`` where the policy has it, else through ``actions`` with
the dict of the robots in that world's observations, as the single env hands it (a robot that
failed in the last step is in it once more, with its last observation).

:func:`rollout_batch` is the loop: reset with a seed, then ``steps`` steps, a callback after the
reset and after every step with that step's infos (a world that ended in the step reports its
last step, from ``final_info``, in the vector env's same-step autoreset mode).
:func:`run_episodes` runs one seeded episode per world and returns their ``EpisodeLog``
objects, equal to ``rollout.run_episode``'s of the single envs (:class:`EpisodeLogs` records
them): the sweep's runs, and any evaluation of seeded episodes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .rollout import BatchView, EpisodeLog

__all__ = ["BatchView", "WorldPolicies", "batch_policy", "step_infos", "rollout_batch", "EpisodeLogs",
           "run_episodes"]


class WorldPolicies:
    """One policy per world: world ``k``'s built as ``factory(view, seed=seeds[k])``.

    Each is reset (when it has ``reset``) as ``rollout.run_episode`` resets a single env's
    policy. Its world's actions come from ``actions_batch`` on the world's ``(1, n_r, obs_dim)``
    rows where the policy has it, else from ``actions`` (or a call) on the dict of the robots
    in the world's observations (:func:`rollout_batch` says which).

    Parameters
    ----------
    factory : callable
        ``(env, seed=None) -> policy``.
    view : BatchView
    seeds : sequence of int or None
        One per world.
    """

    def __init__(self, factory: Callable, view: BatchView, seeds: Sequence):
        self.agents = list(view.possible_agents)
        self.policies = [factory(view, seed=s) for s in seeds]
        for policy in self.policies:
            if hasattr(policy, "reset"):
                policy.reset()

    def actions_batch(self, obs: np.ndarray, observed: np.ndarray | None = None) -> np.ndarray:
        """``(W, n_r, obs_dim)`` observations -> ``(W, n_r, 2)`` float32 actions.

        ``observed`` ``(W, n_r) bool``: the robots a dict-only policy is given (default: all).
        """
        out = np.zeros((*obs.shape[:2], 2), dtype=np.float32)
        for k, policy in enumerate(self.policies):
            if hasattr(policy, "actions_batch"):
                out[k] = policy.actions_batch(obs[k:k + 1])[0]
                continue
            rows = range(len(self.agents)) if observed is None else np.flatnonzero(observed[k])
            given = {self.agents[i]: obs[k, i] for i in rows}
            act = policy.actions(given) if hasattr(policy, "actions") else policy(given)
            for i in rows:
                out[k, i] = act[self.agents[i]]
        return out


def batch_policy(factory: Callable, view: BatchView, seed: int | None):
    """One policy for the whole batch when it has ``actions_batch``, else one per world.

    The shared instance is built with ``seed``; the per-world ones with ``seed + k``.
    """
    policy = factory(view, seed=seed)
    if hasattr(policy, "actions_batch"):
        return policy
    seeds = [None if seed is None else seed + k for k in range(view.num_envs)]
    return WorldPolicies(factory, view, seeds)


def step_infos(infos: dict) -> dict:
    """The infos of the step just taken: a world that ended in it reports them from ``final_info``.

    In the vector env's same-step autoreset mode the infos of a world reset in the step are its
    new episode's first; ``infos["final_info"]`` holds the ended episode's last (where
    ``infos["_final"]``). Without ended worlds (or in next-step mode) ``infos`` is returned.
    """
    ended = infos.get("_final")
    if ended is None or not ended.any():
        return infos
    final = infos["final_info"]
    return {key: np.where(ended.reshape(-1, *([1] * (v.ndim - 1))), final[key], v)
            for key, v in infos.items() if key in final}


def rollout_batch(venv, policy, seed: int | None, steps: int, record: Callable,
                  progress: Callable | None = None) -> None:
    """Reset ``venv`` with ``seed`` and step it ``steps`` times under ``policy``.

    Parameters
    ----------
    venv : InfoGatherVectorEnv
    policy : object with ``actions_batch(obs)``, or :class:`WorldPolicies`
        ``(W, n_r, obs_dim) -> (W, n_r, 2)``; a :class:`WorldPolicies` is also given the
        robots in the observations, as a single env's observation dict holds them: after the
        reset every robot, after a step the robots alive when it was taken (a robot failing in
        it reports its last observation), in a world reset in the step its new episode's.
    seed : int or None
        World ``k`` is seeded with ``seed + k``.
    steps : int
    record : callable
        ``record(k, infos, rewards, alive)`` after the reset (``k = 0``, ``rewards`` None) and
        after step ``k``: the step's infos (:func:`step_infos`), its ``(W, n_r)`` rewards and the
        ``(W, n_r) bool`` robots that were alive when it was taken.
    progress : callable, optional
        Called after every step.
    """
    obs, infos = venv.reset(seed=seed)
    record(0, infos, None, None)
    per_world = isinstance(policy, WorldPolicies)
    observed = infos["alive"]
    for k in range(1, steps + 1):
        alive = infos["alive"]
        actions = policy.actions_batch(obs, observed) if per_world else policy.actions_batch(obs)
        obs, rewards, _, _, infos = venv.step(actions)
        record(k, step_infos(infos), rewards, alive)
        ended = infos.get("_final")
        observed = alive if ended is None else np.where(ended[:, None], infos["alive"], alive)
        if progress is not None:
            progress()


class EpisodeLogs:
    """Every world's ``EpisodeLog`` arrays, step by step; NaN where a robot has failed.

    As ``rollout.run_episode`` records a single env: entropies, positions, ``n_neighbors`` and
    ``beta`` from the step's infos, ``U[i](c_k)`` from the engine state, the ground truth from
    ``state()``, rewards of the robots alive when the step was taken. The vector env needs
    next-step autoreset (``autoreset_mode="next_step"``), so that after the last step its
    worlds still hold their episodes' ends.

    Parameters
    ----------
    venv : InfoGatherVectorEnv
    steps : int
        Steps of every episode.

    ``centralized_entropy_bits`` is recorded when the infos carry it (an env made with
    ``centralized_reference=True``).
    """

    def __init__(self, venv, steps: int):
        from .spec import state_layout

        sc, w, n = venv.scenario, venv.num_envs, venv.scenario.n_robots
        self.venv = venv
        self.truth_slice = state_layout(sc)["truth"]
        nan = np.nan
        self.entropy_bits = np.full((steps + 1, w, n), nan)
        self.positions = np.full((steps + 1, w, n, 2), nan)
        self.utilities = np.full((steps + 1, w, n), nan)
        self.n_neighbors = np.full((steps + 1, w, n), nan)
        self.beta = np.full((steps + 1, w, n), nan)
        self.rewards = np.full((steps, w, n), nan)
        self.truth = np.zeros((steps + 1, w, sc.n_cells), dtype=np.int8)
        self.central = None

    def record(self, k: int, info: dict, rewards, alive) -> None:
        """:func:`rollout_batch`'s callback: step ``k``'s rows of every world."""
        live = info["alive"]
        self.entropy_bits[k] = np.where(live, info["entropy_bits"], np.nan)
        self.positions[k] = np.where(live[..., None], info["position"], np.nan)
        self.n_neighbors[k] = np.where(live, info["n_neighbors"], np.nan)
        self.beta[k] = np.where(live, info["beta"], np.nan)
        # U[i](c_k) of the engine state (the infos carry U where the observation was taken)
        self.utilities[k] = np.where(live, self.venv.utility_k, np.nan)
        self.truth[k] = self.venv.state()[:, self.truth_slice]
        if rewards is not None:
            self.rewards[k - 1] = np.where(alive, rewards, np.nan)
        if "centralized_entropy_bits" in info:  # the same for every live robot of a world
            if self.central is None:
                self.central = np.full((len(self.truth), live.shape[0]), np.nan)
            first = live.argmax(axis=1)
            self.central[k] = info["centralized_entropy_bits"][np.arange(live.shape[0]), first]

    def log(self, k: int, meta: dict):
        """World ``k``'s ``EpisodeLog``."""
        def world(a):
            return np.ascontiguousarray(a[:, k])

        return EpisodeLog(
            entropy_bits=world(self.entropy_bits), positions=world(self.positions),
            rewards=world(self.rewards), utilities=world(self.utilities),
            n_neighbors=world(self.n_neighbors), beta=world(self.beta),
            centralized_entropy_bits=None if self.central is None else world(self.central),
            truth=world(self.truth), meta=meta,
        )


def run_episodes(venv, factory: Callable, seed: int, steps: int,
                 progress: Callable | None = None) -> list:
    """Episode ``k`` of every world of ``venv``, as ``rollout.run_episode`` logs a single env's.

    World ``k`` is reset with ``seed + k`` and acts through its own policy
    ``factory(view, seed=seed + k)`` (:class:`WorldPolicies`), so its ``EpisodeLog`` is the one
    ``run_episode(env, factory(env, seed=seed + k), seed=seed + k)`` gives a single env (for a
    policy whose ``actions_batch`` gives a world's robots what ``actions`` gives them).

    Parameters
    ----------
    venv : InfoGatherVectorEnv
        Made with ``max_cycles=steps`` and ``autoreset_mode="next_step"``.
    factory : callable
        ``(env, seed=None) -> policy``.
    seed : int
    steps : int
    progress : callable, optional
        Called after every step.

    Returns
    -------
    list of EpisodeLog
        One per world; ``meta`` holds ``seed``, ``policy`` (the world's policy's class name),
        ``n_robots`` and ``n_consensus_rounds``, as ``run_episode``'s.
    """
    sc = venv.scenario
    policy = WorldPolicies(factory, BatchView(venv), [seed + k for k in range(venv.num_envs)])
    logs = EpisodeLogs(venv, steps)
    rollout_batch(venv, policy, seed, steps, logs.record, progress)
    return [logs.log(k, {"seed": seed + k, "policy": type(p).__name__, "n_robots": sc.n_robots,
                         "n_consensus_rounds": sc.n_consensus_rounds})
            for k, p in enumerate(policy.policies)]
