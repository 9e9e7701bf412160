"""Run an episode with a policy and keep what happened: ``run_episode(env, policy, seed)``.

``evaluate(policy_factory, scenario, episodes, seed)`` rolls a policy out on seeded episodes
and summarises them (stable-baselines3's ``evaluate_policy`` is the model).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["EpisodeLog", "run_episode", "evaluate"]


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


def evaluate(
    policy_factory: Callable,
    scenario="indoor",
    episodes: int = 5,
    seed: int = 0,
    name: str | None = None,
    **overrides,
) -> dict:
    """Roll a policy out on ``episodes`` seeded episodes and summarise them.

    Episode ``e`` resets with seed ``seed + e`` and gets a fresh policy
    ``policy_factory(env, seed + e)``, so every policy evaluated with the same arguments meets
    the same worlds, and a seeded random policy is reproducible.

    Parameters
    ----------
    policy_factory : callable ``(env, seed) -> policy``
        E.g. a ``baselines.POLICIES`` class; the policy is anything :func:`run_episode` takes.
    scenario : str or Scenario
    episodes : int
    seed : int
        The first episode's seed (``>= 0``).
    name : str, optional
        The ``policy`` entry of the result (default: the first policy's class name).
    **overrides
        Env options (``max_cycles``, ``reward``, ``failures``, ...) and Scenario fields,
        passed to ``infogather_v0.parallel_env``.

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
    env = infogather_v0.parallel_env(scenario=scenario, **overrides)
    seeds = [int(seed) + e for e in range(int(episodes))]
    t0 = time.perf_counter()
    try:
        logs = []
        for s in seeds:
            policy = policy_factory(env, s)
            if name is None:
                name = type(policy).__name__
            logs.append(run_episode(env, policy, seed=s))
    finally:
        env.close()
    # per-robot return (NaN-free over the steps a robot lived), mean over robots
    rewards = np.array([np.nanmean(np.nansum(log.rewards, axis=0)) for log in logs])
    curves = [log.mean_entropy_bits for log in logs]
    finals = np.array([c[-1] for c in curves])
    lengths = [log.n_steps for log in logs]
    mean_curve = (np.mean(np.stack(curves), axis=0).tolist()
                  if len(set(lengths)) == 1 else None)
    return {
        "policy": name,
        "episodes": int(episodes),
        "seeds": seeds,
        "mean_reward": float(np.mean(rewards)),
        "std_reward": float(np.std(rewards)),
        "mean_final_entropy_bits": float(np.mean(finals)),
        "std_final_entropy_bits": float(np.std(finals)),
        "episode_rewards": rewards.tolist(),
        "final_entropy_bits": finals.tolist(),
        "episode_lengths": lengths,
        "entropy_curves": [c.tolist() for c in curves],
        "entropy_curve": mean_curve,
        "wall_time_s": time.perf_counter() - t0,
    }
