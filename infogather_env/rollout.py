"""Run an episode with a policy and keep what happened: ``run_episode(env, policy, seed)``.

``evaluate(policy_factory, scenario, episodes, seed)`` rolls a policy out on seeded episodes
and summarises them (stable-baselines3's ``evaluate_policy`` is the model).

Batches of episodes: world ``k`` of ``vector_env(W, ...)`` reset with seed ``s`` is the single
env reset with ``s + k``, so ``W`` seeded episodes are one batch of worlds. :func:`rollout_batch`
is the one loop that steps such a batch under a policy and records a :class:`BatchLog`;
:func:`evaluate` and the benchmark (:mod:`infogather_env.benchmark.runner`) both run on it. A
policy acts on the whole batch through ``actions_batch`` ``(W, n_r, obs_dim) -> (W, n_r, 2)``;
:class:`PerWorldPolicy` runs policies without it (or seeded ones) one per world, each fed its
world's live agents as a dict, as the single env does. Factories see a :class:`BatchView`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._blas import single_threaded

__all__ = ["EpisodeLog", "run_episode", "evaluate", "BatchView", "PerWorldPolicy", "batch_policy",
           "BatchLog", "rollout_batch"]


@dataclass
class EpisodeLog:
    """What one episode did; robots that failed hold NaN afterwards.

    Robots not yet released (``Scenario.release_interval``) are recorded like any robot: their
    prior entropy, their start position, reward, utility and ``n_neighbors`` 0 and ``beta = 0``,
    which only they have (a released robot's ``beta`` is at least 1), so ``beta > 0`` selects
    the released robots (e.g. ``np.where(log.beta > 0, log.entropy_bits, np.nan)``).

    Attributes
    ----------
    entropy_bits : (T + 1, n_robots) float64
        Each robot's belief entropy (sum of cell-marginal entropies), from the reset on.
    positions : (T + 1, n_robots, 2) float64
    rewards : (T, n_robots) float64
    utilities : (T + 1, n_robots) float64
        ``U[i]`` in bits at ``c_k`` (the value the controller ascends).
    n_neighbors : (T + 1, n_robots) float64
    beta : (T + 1, n_robots) float64
    centralized_entropy_bits : (T + 1,) float64 or None
        The exact centralized reference (env made with ``centralized_reference=True``).
    truth : (T + 1, n_cells) int8
    frames : list of (H, W, 3) uint8
        Rendered frames when ``render`` was asked.
    meta : dict
        Scenario name, seed, policy name.
    """

    entropy_bits: np.ndarray
    positions: np.ndarray
    rewards: np.ndarray
    utilities: np.ndarray
    n_neighbors: np.ndarray
    beta: np.ndarray
    centralized_entropy_bits: np.ndarray | None
    truth: np.ndarray
    frames: list = field(default_factory=list, repr=False)
    meta: dict = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        """Number of steps ``T``."""
        return len(self.rewards)

    @property
    def mean_entropy_bits(self) -> np.ndarray:
        """``(T + 1,)`` mean over the robots alive at each step."""
        return np.nanmean(self.entropy_bits, axis=1)

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-step arrays by name (``centralized_entropy_bits`` only when tracked)."""
        keys = ("entropy_bits", "positions", "rewards", "utilities", "n_neighbors", "beta", "truth")
        out = {k: np.asarray(getattr(self, k)) for k in keys}
        if self.centralized_entropy_bits is not None:
            out["centralized_entropy_bits"] = self.centralized_entropy_bits
        return out

    def save(self, path: str | Path) -> Path:
        """Write the arrays to ``path`` (``.npz``); frames are not stored."""
        path = Path(path)
        arrays = self.arrays()
        meta = np.array([f"{k}={v}" for k, v in self.meta.items()])
        np.savez_compressed(path, meta=meta, **arrays)
        return path if path.suffix == ".npz" else path.with_suffix(path.suffix + ".npz")

    @classmethod
    def load(cls, path: str | Path) -> EpisodeLog:
        """Read a log written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as data:
            meta = dict(s.split("=", 1) for s in data["meta"].tolist())
            central = data["centralized_entropy_bits"] if "centralized_entropy_bits" in data else None
            return cls(
                entropy_bits=data["entropy_bits"],
                positions=data["positions"],
                rewards=data["rewards"],
                utilities=data["utilities"],
                n_neighbors=data["n_neighbors"],
                beta=data["beta"],
                centralized_entropy_bits=central,
                truth=data["truth"],
                meta=meta,
            )


def _policy_actions(policy, observations):
    if hasattr(policy, "actions"):
        return policy.actions(observations)
    return policy(observations)


def run_episode(
    env,
    policy,
    seed: int | None = None,
    render: bool = False,
    progress=None,
    max_steps: int | None = None,
    render_every: int = 1,
) -> EpisodeLog:
    """Roll out ``policy`` in the parallel ``env`` until every agent is done.

    Parameters
    ----------
    env : InfoGatherEnv (or a ParallelEnv wrapper of it)
    policy : object with ``.actions(obs) -> actions`` (the baselines), or a callable
    seed : int, optional
        Passed to ``env.reset``.
    render : bool
        Keep ``env.render()`` frames (the env needs ``render_mode="rgb_array"``).
    progress : callable, optional
        Called with no argument after every step (a progress bar's ``update``).
    max_steps : int, optional
        Stop earlier than the env's truncation.
    render_every : int
        With ``render``, keep the frame of every ``render_every``-th step (and of the last).

    Returns
    -------
    EpisodeLog
    """
    base = env.unwrapped
    agents = list(base.possible_agents)
    nr = len(agents)
    index = {a: i for i, a in enumerate(agents)}
    if hasattr(policy, "reset"):
        policy.reset()
    observations, infos = env.reset(seed=seed)

    def row(infos, key, shape=()):
        out = np.full((nr, *shape), np.nan)
        for a, info in infos.items():
            out[index[a]] = info[key]
        return out

    ent, pos, util, nb, beta, rew, central, truth, frames = [], [], [], [], [], [], [], [], []

    if int(render_every) < 1:
        raise ValueError(f"render_every: must be an integer >= 1, got {render_every!r}")

    def record(infos, last):
        ent.append(row(infos, "entropy_bits"))
        pos.append(row(infos, "position", (2,)))
        util.append(base.utility_k.copy())
        util[-1][~base.active] = np.nan
        nb.append(row(infos, "n_neighbors"))
        beta.append(row(infos, "beta"))
        truth.append(base.truth.copy())
        if infos:
            first = next(iter(infos.values()))
            if "centralized_entropy_bits" in first:
                central.append(first["centralized_entropy_bits"])
        if render and ((len(ent) - 1) % render_every == 0 or last):
            frames.append(env.render())

    record(infos, last=False)
    steps = 0
    while env.agents and (max_steps is None or steps < max_steps):
        actions = _policy_actions(policy, observations)
        observations, rewards, terms, truncs, infos = env.step(actions)
        r = np.full(nr, np.nan)
        for a, v in rewards.items():
            r[index[a]] = v
        rew.append(r)
        live = {a: infos[a] for a in infos if not terms.get(a, False)}
        steps += 1
        record(live, last=not env.agents or (max_steps is not None and steps >= max_steps))
        if progress is not None:
            progress()
    sc = base.scenario
    return EpisodeLog(
        entropy_bits=np.array(ent),
        positions=np.array(pos),
        rewards=np.array(rew).reshape(-1, nr),
        utilities=np.array(util),
        n_neighbors=np.array(nb),
        beta=np.array(beta),
        centralized_entropy_bits=np.array(central) if len(central) == len(ent) else None,
        truth=np.array(truth, dtype=np.int8),
        frames=frames,
        meta={
            "seed": seed,
            "policy": type(policy).__name__,
            "n_robots": sc.n_robots,
            "n_consensus_rounds": sc.n_consensus_rounds,
        },
    )


# --------------------------------------------------------------------------- batches of worlds
class BatchView:
    """What a policy factory reads of an env, for a batch of worlds of one scenario.

    ``unwrapped`` is the view itself; ``scenario``, ``possible_agents``,
    ``observation_space(agent)`` and ``action_space(agent)`` are the single env's.
    """

    def __init__(self, venv):
        self.scenario = venv.scenario
        self.possible_agents = list(venv.possible_agents)
        self.num_envs = venv.num_envs
        self._obs_space = venv.single_observation_space
        self._act_space = venv.single_action_space

    @property
    def unwrapped(self):
        """The view itself (policies read ``env.unwrapped.scenario``)."""
        return self

    def observation_space(self, agent):
        """One agent's observation space."""
        return self._obs_space

    def action_space(self, agent):
        """One agent's action space."""
        return self._act_space


class PerWorldPolicy:
    """One policy per world, each called as the single env calls it: with its world's live agents.

    For policies without ``actions_batch`` (``actions(dict)``, or a plain callable) and for seeded
    ones, whose per-episode random streams one batched call would merge into one.

    Parameters
    ----------
    policies : list
        World ``k``'s policy at index ``k``.
    agents : list of str
        The agents' names in slot order (``possible_agents``).
    """

    def __init__(self, policies, agents):
        self.policies = list(policies)
        self.agents = list(agents)

    def reset(self) -> None:
        """Reset every world's policy that has ``reset``."""
        for policy in self.policies:
            if hasattr(policy, "reset"):
                policy.reset()

    def actions_batch(self, observations: np.ndarray, live: np.ndarray | None = None) -> np.ndarray:
        """``(W, n_r, obs_dim)`` -> ``(W, n_r, 2) float32``, world by world.

        ``live`` ``(W, n_r)`` bool: the agents each world's policy is given (default: all), as
        the single env's observation dict holds only the robots with a real observation (not
        failed before the last step); the other slots get zeros.
        """
        obs = np.asarray(observations)
        live = np.ones(obs.shape[:2], dtype=bool) if live is None else np.asarray(live)
        out = np.zeros((*obs.shape[:2], 2), dtype=np.float32)
        for k, policy in enumerate(self.policies):  # policies without one batched form
            slots = np.flatnonzero(live[k])
            act = _policy_actions(policy, {self.agents[i]: obs[k, i] for i in slots})
            for i in slots:
                out[k, i] = act[self.agents[i]]
        return out


def batch_policy(factory: Callable, view: BatchView, seeds: list[int]):
    """The policy of a batch of seeded episodes, one fresh ``factory(view, seed)`` per episode.

    The first world's policy acts for the whole batch through its ``actions_batch`` when it has
    one and keeps no seed (no ``seed`` attribute, or ``None``): it acts the same in every world.
    A seeded policy (``RandomPolicy(env, seed)``, whose random stream is its episode's) and a
    policy without ``actions_batch`` run per world (:class:`PerWorldPolicy`), so every world
    gets the actions its single env would.

    Parameters
    ----------
    factory : callable ``(env, seed) -> policy``
    view : BatchView
    seeds : list of int
        World ``k``'s episode seed at index ``k``.

    Returns
    -------
    policy with ``actions_batch`` (the first world's, or a :class:`PerWorldPolicy`)
    """
    policies = [factory(view, s) for s in seeds]
    first = policies[0]
    if hasattr(first, "actions_batch") and getattr(first, "seed", None) is None:
        return first
    return PerWorldPolicy(policies, view.possible_agents)


@dataclass
class BatchLog:
    """What a batch of ``W`` seeded episodes did; world ``k`` is the episode of ``seeds[k]``.

    Rows after a world's episode ended (``k > lengths[w]``) are NaN (``active`` False).

    Attributes
    ----------
    entropy_bits : (T + 1, W, n_robots) float64
        Each robot's belief entropy as the infos give it (0 in failed robots' slots).
    active : (T + 1, W, n_robots) bool
        The robots alive (not failed) in that row's observations.
    positions : (T + 1, W, n_robots, 2) float64
    rewards : (T, W, n_robots) float64
        Row ``k - 1``: step ``k``'s rewards of every slot (0 for robots failed before it).
    centralized_entropy_bits : (T + 1, W) float64 or None
        The exact centralized reference (env option ``centralized_reference=True``).
    lengths : (W,) int64
        Steps of each episode: ``max_cycles``, or fewer when every robot failed.
    seeds : list of int
    """

    entropy_bits: np.ndarray
    active: np.ndarray
    positions: np.ndarray
    rewards: np.ndarray
    centralized_entropy_bits: np.ndarray | None
    lengths: np.ndarray
    seeds: list

    def record(self, k: int, infos: dict, rows: np.ndarray) -> None:
        """Row ``k`` of the worlds ``rows`` ``(W,) bool`` from the vector env's ``infos``."""
        self.entropy_bits[k, rows] = infos["entropy_bits"][rows]
        self.active[k, rows] = infos["alive"][rows]
        self.positions[k, rows] = infos["position"][rows]
        if self.centralized_entropy_bits is not None:
            self.centralized_entropy_bits[k, rows] = infos["centralized_entropy_bits"][rows, 0]


def _last_rows(infos: dict, ended: np.ndarray) -> dict:
    """``infos`` with the worlds that ended (and were reset) read from ``infos["final_info"]``."""
    if not ended.any():
        return infos
    final = infos["final_info"]
    return {key: np.where(ended.reshape(-1, *([1] * (val.ndim - 1))), final[key], val)
            for key, val in infos.items() if key in final}


def rollout_batch(venv, policy, seed: int, progress=None) -> BatchLog:
    """Step every world of ``venv`` through one episode under ``policy``.

    Parameters
    ----------
    venv : InfoGatherVectorEnv
        In the default ``"same_step"`` autoreset mode: a world whose episode ends is reset in
        the same step, and its last row is read from ``infos["final_info"]``.
    policy : object with ``actions_batch(obs) -> (W, n_r, 2)``, or a :class:`PerWorldPolicy`
        ``reset()`` is called first when it has one. It acts with BLAS limited to one thread:
        a saved network's float32 products are summed in an order that depends on the BLAS
        threads, and the episodes would follow it.
    seed : int
        World ``k`` resets with ``seed + k``.
    progress : callable, optional
        Called with no argument after every step.

    Returns
    -------
    BatchLog
    """
    if venv.autoreset_mode != "same_step":
        raise ValueError(f"venv: rollout_batch reads ended worlds from final_info, which needs "
                         f"autoreset_mode='same_step', got {venv.autoreset_mode!r}")
    w, n, t = venv.num_envs, venv.scenario.n_robots, venv.max_cycles
    log = BatchLog(np.full((t + 1, w, n), np.nan), np.zeros((t + 1, w, n), dtype=bool),
                   np.full((t + 1, w, n, 2), np.nan), np.full((t, w, n), np.nan), None,
                   np.full(w, t, dtype=np.int64), [int(seed) + k for k in range(w)])
    if hasattr(policy, "reset"):
        policy.reset()
    per_world = isinstance(policy, PerWorldPolicy)
    obs, infos = venv.reset(seed=int(seed))
    if "centralized_entropy_bits" in infos:
        log.centralized_entropy_bits = np.full((t + 1, w), np.nan)
    running = np.ones(w, dtype=bool)
    log.record(0, infos, running)
    # robots with a real observation: alive before the last step (a robot that failed in it
    # still reports its last one, as the single env's dict holds it once more)
    observed = infos["alive"]
    for k in range(1, t + 1):
        with single_threaded():  # a float32 network's products: the same sums for any BLAS setting
            actions = policy.actions_batch(obs, observed) if per_world else policy.actions_batch(obs)
        observed = infos["alive"]
        obs, rewards, _, _, infos = venv.step(actions)
        ended = infos["_final"]
        log.rewards[k - 1, running] = rewards[running]
        log.record(k, _last_rows(infos, ended), running)
        log.lengths[running & ended] = k
        running &= ~ended
        if progress is not None:
            progress()
        if not running.any():
            break
    return log


def evaluate(
    policy_factory: Callable,
    scenario="indoor",
    episodes: int = 5,
    seed: int = 0,
    name: str | None = None,
    **overrides,
) -> dict:
    """Roll a policy out on ``episodes`` seeded episodes, as one batch of worlds, and summarise them.

    Episode ``e`` is world ``e`` of ``vector_env(episodes, ...)`` reset with ``seed``, i.e. the
    single env reset with ``seed + e``, and gets a fresh policy ``policy_factory(view, seed + e)``
    (``view`` a :class:`BatchView`: the env's scenario, agents and spaces), so every policy
    evaluated with the same arguments meets the same worlds, a seeded random policy is
    reproducible, and each episode's results are those of :func:`run_episode` on the single env.
    The policies act through ``actions_batch`` on the whole batch where they have it; seeded
    policies and those with only ``actions(dict)`` (or plain callables) are called per world
    with that world's live agents (:func:`batch_policy`).

    Parameters
    ----------
    policy_factory : callable ``(env, seed) -> policy``
        E.g. a ``baselines.POLICIES`` class; the policy has ``actions_batch``, ``actions(dict)``
        or is a callable ``dict -> dict``.
    scenario : str or Scenario
    episodes : int
    seed : int
        The first episode's seed (``>= 0``).
    name : str, optional
        The ``policy`` entry of the result (default: the first policy's class name).
    **overrides
        Env options (``max_cycles``, ``reward``, ``failures``, ...) and Scenario fields,
        passed to ``infogather_v0.vector_env``.

    Returns
    -------
    dict
        ``policy``, ``episodes``, ``seeds``; ``mean_reward`` / ``std_reward`` (the per-robot
        episode return, averaged over robots, then its mean and standard deviation over
        episodes), ``mean_final_entropy_bits`` / ``std_final_entropy_bits`` (the robots' mean
        belief entropy after the last step); per episode ``episode_rewards``,
        ``final_entropy_bits``, ``episode_lengths`` and ``entropy_curves``
        (episodes x (T + 1)), their mean ``entropy_curve``; ``wall_time_s``.
    """
    from . import infogather_v0

    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes: must be a positive integer, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: must be a non-negative integer, got {seed!r}")
    if not callable(policy_factory):
        raise ValueError(f"policy_factory: must be a callable (env, seed) -> policy, "
                         f"got {policy_factory!r}")
    t0 = time.perf_counter()
    venv = infogather_v0.vector_env(int(episodes), scenario=scenario, **overrides)
    seeds = [int(seed) + e for e in range(int(episodes))]
    try:
        policy = batch_policy(policy_factory, BatchView(venv), seeds)
        if name is None:
            first = policy.policies[0] if isinstance(policy, PerWorldPolicy) else policy
            name = type(first).__name__
        log = rollout_batch(venv, policy, int(seed))
    finally:
        venv.close()
    return {"policy": name, "episodes": int(episodes), "seeds": seeds, **_summary(log),
            "wall_time_s": time.perf_counter() - t0}


def _summary(log: BatchLog) -> dict:
    """:func:`evaluate`'s statistics of a batch, each episode's computed as from its EpisodeLog."""
    rewards, curves = [], []
    for e, steps in enumerate(log.lengths):
        # an EpisodeLog's arrays: NaN for the robots absent from the step's dicts
        alive = log.active[: steps + 1, e]
        entropy = np.ascontiguousarray(np.where(alive, log.entropy_bits[: steps + 1, e], np.nan))
        reward = np.ascontiguousarray(np.where(alive[:-1], log.rewards[:steps, e], np.nan))
        # per-robot return (NaN-free over the steps a robot lived), mean over robots
        rewards.append(np.nanmean(np.nansum(reward, axis=0)))
        curves.append(np.nanmean(entropy, axis=1))
    rewards = np.array(rewards)
    finals = np.array([c[-1] for c in curves])
    lengths = [int(n) for n in log.lengths]
    mean_curve = (np.mean(np.stack(curves), axis=0).tolist()
                  if len(set(lengths)) == 1 else None)
    return {
        "mean_reward": float(np.mean(rewards)),
        "std_reward": float(np.std(rewards)),
        "mean_final_entropy_bits": float(np.mean(finals)),
        "std_final_entropy_bits": float(np.std(finals)),
        "episode_rewards": rewards.tolist(),
        "final_entropy_bits": finals.tolist(),
        "episode_lengths": lengths,
        "entropy_curves": [c.tolist() for c in curves],
        "entropy_curve": mean_curve,
    }
