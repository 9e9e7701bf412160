"""The single-env rows of ``infogather bench``: the inference step and the env step against both floors.

For each scenario an environment is warmed up with the given controller (so beliefs are no
longer uniform); then, in the same process and with single-threaded BLAS, it times:

* **inference**: the inference part of a step for every robot -- observation and its
  likelihood, observed consensus (eq. 21) and SIR (Algorithm 2), the next step's observation
  samples, sampled consensus (eq. 19-20) and ``U`` with its gradient (eq. 11-12): the engine's
  :func:`~infogather_env.engine.observed_update` and
  :func:`~infogather_env.engine.sampled_consensus` called directly, unprofiled, on a copy of an
  engine state stepped beside the env (the same scenario, seed and actions), so their glue
  (sensor accuracy, random draws, index bookkeeping) is inside it;
* **env step**: ``env.step`` with the controller's actions (physics, reward, everything),
  unprofiled;
* both floors (:mod:`infogather_env.bench.floors`) for the scenario's robots, the compiled one
  over the env's own state samples and weights after the warm-up.
"""

from __future__ import annotations

import copy
import time

import numpy as np

from .. import engine
from . import floors
from .timing import median_thread_time

__all__ = ["bench_scenario"]


def _inference_time(config, state, repeats: int) -> float:
    """Median CPU seconds of ``observed_update`` + ``sampled_consensus`` on fresh copies of ``state``."""
    flat = np.flatnonzero((state.active & state.released).ravel())
    worlds = np.ones(config.n_worlds, dtype=bool)
    times = []
    for _ in range(repeats):
        trial = copy.deepcopy(state)
        start = time.thread_time()
        engine.observed_update(config, trial, flat)
        engine.sampled_consensus(config, trial, worlds)
        times.append(time.thread_time() - start)
    return float(np.median(times))


def bench_scenario(name: str, repeats: int = 5, samples: int | None = None, env_steps: bool = True,
                   overrides: dict | None = None, warmup: int = 3, seed: int = 0,
                   policy_factory=None) -> dict:
    """Time one scenario; returns a dict of seconds and ratios to the floors.

    Parameters
    ----------
    name : str
        A preset's name.
    repeats : int
        Profiled steps for the inference, then timed steps for the env step; medians.
    samples : int, optional
        ``n_x = n_y`` (the row is then named ``name@samples``).
    env_steps : bool
        Also report the unprofiled ``env.step`` (else its entries are NaN).
    overrides : dict, optional
        Scenario fields.
    warmup : int
        Untimed steps after ``reset(seed)``.
    policy_factory : callable
        ``(env, seed=None) -> policy``: drives the warm-up and the timed steps (the command
        line passes the paper's gradient controller).

    Returns
    -------
    dict
        ``scenario``, ``dtype``, ``n_robots``, ``n_cells``, ``nx``, ``ny``, ``n_rounds``,
        ``floor_s`` (dense), ``compiled_floor_s``, ``inference_s``, ``env_step_s`` (median
        seconds), ``inference_ratio``, ``env_step_ratio`` (over the dense floor),
        ``inference_compiled_ratio``, ``env_step_compiled_ratio``, ``inference_us_per_robot``
        and ``floor_us_per_robot``.
    """
    from ..env import InfoGatherEnv

    if policy_factory is None:
        raise ValueError("policy_factory: needed to warm up and step the env, e.g. "
                         "baselines.POLICIES['gradient']")
    kw = dict(overrides or {})
    if samples is not None:
        kw.setdefault("n_state_samples", samples)
        kw.setdefault("n_obs_samples", samples)
    env = InfoGatherEnv(scenario=name, max_cycles=10_000, **kw)
    sc = env.scenario
    policy = policy_factory(env, seed=seed)
    latest = {"obs": env.reset(seed=seed)[0]}
    config = env.spec.engine_config()  # the engine beside the env: same worlds, seed and actions
    state = engine.make_state(config)
    engine.reset_worlds(config, state, np.ones(1, dtype=bool), seeds=[seed])

    def step():
        actions = policy.actions(latest["obs"])
        latest["obs"] = env.step(actions)[0]
        return actions

    for _ in range(warmup + 1):  # the last one untimed too: first-touch allocations
        actions = step()
        u = np.array([actions.get(a, (0.0, 0.0)) for a in env.possible_agents], dtype=np.float64)
        engine.step(config, state, np.clip(u, -1.0, 1.0)[None])
    t_inf = _inference_time(config, state, repeats)
    t_env = median_thread_time(step, repeats) if env_steps else float("nan")
    live = np.flatnonzero(env.active)
    width = floors.reduction_width(env.positions[live], live, env.sensors, sc.n_values)
    t_floor = floors.floor_time(
        sc.n_robots, sc.n_state_samples, sc.n_obs_samples, sc.n_cells, sc.n_values, repeats,
        np.random.default_rng(seed), n_reduce=width, dtype=sc.dtype,
    )
    t_compiled = floors.compiled_floor_time(env.states, env.log_weights, sc.n_values, sc.n_obs_samples,
                                            repeats, np.random.default_rng(seed), dtype=sc.dtype)
    return {
        "scenario": name if samples is None else f"{name}@{samples}",
        "dtype": sc.dtype,
        "n_robots": sc.n_robots,
        "n_cells": sc.n_cells,
        "nx": sc.n_state_samples,
        "ny": sc.n_obs_samples,
        "n_rounds": sc.n_consensus_rounds,
        "floor_s": t_floor,
        "inference_s": t_inf,
        "env_step_s": t_env,
        "inference_ratio": t_inf / t_floor,
        "inference_us_per_robot": 1e6 * t_inf / sc.n_robots,
        "floor_us_per_robot": 1e6 * t_floor / sc.n_robots,
        "env_step_ratio": t_env / t_floor,
        "compiled_floor_s": t_compiled,
        "inference_compiled_ratio": t_inf / t_compiled,
        "env_step_compiled_ratio": t_env / t_compiled,
    }
