"""The ``--contacts`` rows of ``infogather bench``: the indoor robots pressed together.

Constant actions (:func:`contact_actions`) drive every robot towards the middle of the bottom
wall, so that after the untimed warm-up steps they press against each other and the wall; the
single env and ``vector_env(N)`` are timed over the following steps, in CPU time per
agent-step. The physics' share is the time of as many steps of a copy of the worlds' physics
(``batched_physics.BatchedPhysics.step``, pymunk, under the same commands, still in contact) over the
time of the env steps. The vector env's physics is that of an engine state of the same worlds
stepped beside it through the public engine API (as in :mod:`infogather_env.bench.vector`).
"""

from __future__ import annotations

import copy
import time

import numpy as np

from .. import engine, infogather_v0
from .._blas import single_threaded
from ..validation import check_int
from .vector import engine_beside

__all__ = ["contact_actions", "contact_bench"]


def contact_actions(positions, arena) -> np.ndarray:
    """Constant actions towards the middle of the arena's bottom wall, largest component 1.

    Parameters
    ----------
    positions : (..., n_robots, 2) float64
    arena : ((x_min, y_min), (x_max, y_max))
        The arena in use (``Scenario.bounds``).

    Returns
    -------
    actions : (..., n_robots, 2) float64
        In ``[-1, 1]``: fractions of ``max_speed``.
    """
    (x_min, y_min), (x_max, _) = arena
    towards = np.array([0.5 * (x_min + x_max), y_min]) - positions
    return towards / np.maximum(np.abs(towards).max(axis=-1, keepdims=True), 1e-12)


def _touching(positions: np.ndarray, radius: float) -> int:
    """Worlds of ``positions`` ``(W, n, 2)`` with two robots within 1 % of the safety radius."""
    d = np.linalg.norm(positions[:, :, None] - positions[:, None], axis=-1)
    d[:, np.eye(positions.shape[1], dtype=bool)] = np.inf
    return int((d.min(axis=(1, 2)) <= radius * 1.01).sum())


def _physics_time(physics, velocities: np.ndarray, duration: float, steps: int) -> float:
    """CPU seconds of ``steps`` calls of ``BatchedPhysics.step`` on a copy of ``physics``.

    Parameters
    ----------
    physics : batched_physics.BatchedPhysics
        Left as it is.
    velocities : (n_worlds, n_robots, 2) float64
        Commands in m/s.
    """
    moved = copy.deepcopy(physics)
    t0 = time.thread_time()
    for _ in range(steps):
        moved.step(velocities, duration)  # eq. (8) with the safety radius and the walls
    return time.thread_time() - t0


def _timed_contact_steps(run: dict, sc, warmup: int, steps: int) -> dict:
    """``warmup`` untimed and ``steps`` timed calls of ``run["step"]()``, then the physics alone."""
    for _ in range(warmup):
        run["step"]()
        run["after"]()
    touching, total = 0, 0.0
    for _ in range(steps):
        t0 = time.thread_time()
        run["step"]()
        total += time.thread_time() - t0
        run["after"]()
        touching += _touching(run["positions"](), sc.safety_radius)
    physics = _physics_time(run["physics"](), run["actions"] * sc.max_speed, sc.sample_period, steps)
    return {"total_s": total, "physics_s": physics, "touching": touching}


def _contact_runs(num_envs: int, scenario: str, seed: int, kw: dict) -> tuple:
    """The Scenario, and the single env's and ``vector_env(num_envs)``'s runs after their reset.

    A run has ``setting``, ``worlds``, ``step`` (timed), ``after`` (untimed, after each step),
    ``positions()`` and ``physics()`` (of every world now) and ``actions`` ``(W, n_robots, 2)``.
    """
    env = infogather_v0.parallel_env(scenario=scenario, max_cycles=10**9, **kw)
    env.reset(seed=seed)
    sc = env.scenario
    action = contact_actions(env.positions, sc.bounds)
    actions = dict(zip(env.possible_agents, action))
    venv = infogather_v0.vector_env(num_envs, scenario=scenario, max_cycles=10**9, **kw)
    latest = {"position": venv.reset(seed=seed)[1]["position"]}
    vector_actions = contact_actions(latest["position"], sc.bounds)
    config, state = engine_beside(venv, seed)

    def vector_step():
        latest["position"] = venv.step(vector_actions)[4]["position"]

    def beside():
        with single_threaded():
            engine.step(config, state, vector_actions)

    return sc, [
        {"setting": "single env", "worlds": 1, "step": lambda: env.step(actions), "after": lambda: None,
         "positions": lambda: env.positions[None], "physics": lambda: env.physics, "actions": action[None]},
        {"setting": "vector_env", "worlds": num_envs, "step": vector_step, "after": beside,
         "positions": lambda: latest["position"], "physics": lambda: state.physics,
         "actions": vector_actions},
    ]


def contact_bench(num_envs: int = 64, samples: int = 100, steps: int = 20, warmup: int = 10,
                  overrides: dict | None = None, seed: int = 0, scenario: str = "indoor") -> list[dict]:
    """Time the single env and ``vector_env(num_envs)`` with the robots driven into contact.

    Every robot gets the constant action of :func:`contact_actions` (computed at the reset);
    after ``warmup`` untimed steps, ``steps`` steps are timed in thread CPU time with BLAS
    single-threaded, then ``steps`` steps of a copy of the worlds' physics (module docstring).

    Returns
    -------
    list of dict
        One row for the single env, one for ``vector_env``: ``setting``, ``num_envs``,
        ``n_robots``, ``nx``, ``us_per_agent_step``, ``agent_steps_per_s``, ``physics_share``
        (the physics' CPU time over the env steps') and ``touching`` (share of the timed world-steps that
        ended with two robots within 1 % of the safety radius).
    """
    num_envs = check_int(num_envs, "num_envs", 1)
    if steps < 1 or warmup < 0:
        raise ValueError(f"steps, warmup: need steps >= 1 and warmup >= 0, got {steps}, {warmup}")
    kw = {**(overrides or {}), "n_state_samples": samples, "n_obs_samples": samples}
    sc, runs = _contact_runs(num_envs, scenario, seed, kw)
    rows = []
    with single_threaded():
        for run in runs:
            t = _timed_contact_steps(run, sc, warmup, steps)
            agent_steps = steps * run["worlds"] * sc.n_robots
            rows.append({
                "setting": run["setting"], "num_envs": run["worlds"], "n_robots": sc.n_robots,
                "nx": sc.n_state_samples,
                "us_per_agent_step": 1e6 * t["total_s"] / agent_steps,
                "agent_steps_per_s": agent_steps / t["total_s"],
                "physics_share": t["physics_s"] / t["total_s"],
                "touching": t["touching"] / (steps * run["worlds"]),
            })
    return rows
