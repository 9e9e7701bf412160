"""The ``--contacts`` rows of ``infogather bench``: the indoor robots pressed together.

Constant actions (:func:`contact_actions`) drive every robot towards the middle of the bottom
wall, so that after the untimed warm-up steps they press against each other and the wall; the
single env and ``vector_env(N)`` are timed over the following steps, in CPU time per
agent-step, and then as many further steps run under the profiler hook of
:mod:`infogather_env.bench.timing` for the share of the physics
(``physics.BatchedPhysics.step``, pymunk) in a step.
"""

from __future__ import annotations

import time

import numpy as np

from .. import infogather_v0
from .._blas import single_threaded
from ..validation import check_int
from .timing import phase_seconds, profile_call

__all__ = ["contact_actions", "contact_bench"]


def contact_actions(positions, bounds) -> np.ndarray:
    """Constant actions towards the middle of the arena's bottom wall, largest component 1.

    Parameters
    ----------
    positions : (..., n_robots, 2) float64
    bounds : ((x_min, y_min), (x_max, y_max))

    Returns
    -------
    actions : (..., n_robots, 2) float64
        In ``[-1, 1]``: fractions of ``max_speed``.
    """
    (x_min, y_min), (x_max, _) = bounds
    towards = np.array([0.5 * (x_min + x_max), y_min]) - positions
    return towards / np.maximum(np.abs(towards).max(axis=-1, keepdims=True), 1e-12)


def _touching(positions: np.ndarray, radius: float) -> int:
    """Worlds of ``positions`` ``(W, n, 2)`` with two robots within 1 % of the safety radius."""
    d = np.linalg.norm(positions[:, :, None] - positions[:, None], axis=-1)
    d[:, np.eye(positions.shape[1], dtype=bool)] = np.inf
    return int((d.min(axis=(1, 2)) <= radius * 1.01).sum())


def _timed_contact_steps(step, positions, radius: float, warmup: int, steps: int) -> dict:
    """``warmup`` untimed, ``steps`` timed, then ``steps`` profiled calls of ``step()``.

    ``positions()`` gives the ``(W, n_robots, 2)`` positions after a step.
    """
    for _ in range(warmup):
        step()
    touching, total = 0, 0.0
    for _ in range(steps):
        t0 = time.thread_time()
        step()
        total += time.thread_time() - t0
        touching += _touching(positions(), radius)

    def profiled():
        for _ in range(steps):
            step()

    split = phase_seconds(profile_call(profiled))
    return {"total_s": total, "physics_share": split["physics"] / sum(split.values()),
            "touching": touching}


def _contact_runs(num_envs: int, scenario: str, seed: int, kw: dict) -> tuple:
    """The Scenario, and ``(setting, worlds, step, positions)`` of both envs, after their reset."""
    env = infogather_v0.parallel_env(scenario=scenario, max_cycles=10**9, **kw)
    env.reset(seed=seed)
    bounds = env.scenario.bounds
    actions = dict(zip(env.possible_agents, contact_actions(env.positions, bounds)))
    venv = infogather_v0.vector_env(num_envs, scenario=scenario, max_cycles=10**9, **kw)
    latest = {"position": venv.reset(seed=seed)[1]["position"]}
    vector_actions = contact_actions(latest["position"], bounds)

    def vector_step():
        latest["position"] = venv.step(vector_actions)[4]["position"]

    return env.scenario, [("single env", 1, lambda: env.step(actions), lambda: env.positions[None]),
                          ("vector_env", num_envs, vector_step, lambda: latest["position"])]


def contact_bench(num_envs: int = 64, samples: int = 100, steps: int = 20, warmup: int = 10,
                  overrides: dict | None = None, seed: int = 0, scenario: str = "indoor") -> list[dict]:
    """Time the single env and ``vector_env(num_envs)`` with the robots driven into contact.

    Every robot gets the constant action of :func:`contact_actions` (computed at the reset);
    after ``warmup`` untimed steps, ``steps`` steps are timed in thread CPU time with BLAS
    single-threaded, then ``steps`` more are profiled for the physics' share.

    Returns
    -------
    list of dict
        One row for the single env, one for ``vector_env``: ``setting``, ``num_envs``,
        ``n_robots``, ``nx``, ``us_per_agent_step``, ``agent_steps_per_s``, ``physics_share``
        (of a profiled step's CPU time) and ``touching`` (share of the timed world-steps that
        ended with two robots within 1 % of the safety radius).
    """
    num_envs = check_int(num_envs, "num_envs", 1)
    if steps < 1 or warmup < 0:
        raise ValueError(f"steps, warmup: need steps >= 1 and warmup >= 0, got {steps}, {warmup}")
    kw = {**(overrides or {}), "n_state_samples": samples, "n_obs_samples": samples}
    sc, runs = _contact_runs(num_envs, scenario, seed, kw)
    rows = []
    with single_threaded():
        for setting, worlds, step, positions in runs:
            t = _timed_contact_steps(step, positions, sc.safety_radius, warmup, steps)
            agent_steps = steps * worlds * sc.n_robots
            rows.append({
                "setting": setting, "num_envs": worlds, "n_robots": sc.n_robots,
                "nx": sc.n_state_samples,
                "us_per_agent_step": 1e6 * t["total_s"] / agent_steps,
                "agent_steps_per_s": agent_steps / t["total_s"],
                "physics_share": t["physics_share"],
                "touching": t["touching"] / (steps * worlds),
            })
    return rows
