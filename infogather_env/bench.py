"""``infogather bench``: the inference step and the env step against the dense-kernel floor.

For each scenario the benchmark warms an environment up with the gradient controller (so beliefs
are no longer uniform), then times, in the same process and with the same single-threaded BLAS:

* **inference**: one full inference step for every robot -- observed consensus and SIR, then
  the next step's observation samples, sampled consensus, and ``U`` with its gradient
  (``InfoGatherEnv._observed_update`` + ``_sampled_consensus``);
* **env step**: ``env.step`` with ``GradientPolicy`` actions (physics, reward, everything);
* **floor**: the dense kernels any implementation must run for these shapes, per robot: the
  ``(n_x x n_w V) @ (n_w V x n_y)`` product giving ``log pi``, an ``exp`` over ``n_x x n_y``, and
  the ``(n_x x n_y) @ (n_y x n_w)`` reduction.

Speed is reported as the ratio to that floor. Times are medians over ``repeats`` of the
thread's CPU time (``time.thread_time``; BLAS runs single-threaded), which stays meaningful when
other processes share the cores.
"""

from __future__ import annotations

import time

import numpy as np

from ._blas import single_threaded

__all__ = ["bench_scenario", "bench_command", "floor_time"]


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.thread_time()
        fn()
        times.append(time.thread_time() - t0)
    return float(np.median(times))


def floor_time(n_robots: int, nx: int, ny: int, n_cells: int, n_values: int, repeats: int, rng) -> float:
    """Median seconds of the dense per-robot kernels (see module docstring)."""
    h = (rng.integers(0, n_values, size=(n_robots, nx, n_cells))[..., None] == np.arange(n_values))
    h = h.reshape(n_robots, nx, -1).astype(np.float64)
    lb = rng.normal(size=(n_robots, n_cells * n_values, ny))
    y = rng.integers(0, 2, size=(n_robots, ny, n_cells)).astype(np.float64)

    def kernels():
        for i in range(n_robots):
            x = h[i] @ lb[i]
            np.exp(x, out=x)
            x @ y[i]

    with single_threaded():
        kernels()
        return _median_time(kernels, repeats)


def bench_scenario(name: str, repeats: int = 5, samples: int | None = None, env_steps: bool = True,
                   overrides: dict | None = None, warmup: int = 3, seed: int = 0,
                   policy_factory=None) -> dict:
    """Time one scenario; returns a dict of seconds and ratios to the floor.

    ``policy_factory`` ``(env, seed=None) -> policy`` drives the warm-up and the timed env steps
    (the command line passes the paper's gradient controller).
    """
    from .env import InfoGatherEnv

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
    obs, _ = env.reset(seed=seed)
    for _ in range(warmup):
        obs, *_ = env.step(policy.actions(obs))

    def inference():
        with single_threaded():
            env._observed_update()
            env._sampled_consensus()

    inference()
    t_inf = _median_time(inference, repeats)
    t_env = float("nan")
    if env_steps:
        state = {"obs": obs}

        def step():
            state["obs"], *_ = env.step(policy.actions(state["obs"]))

        step()
        t_env = _median_time(step, repeats)
    t_floor = floor_time(
        sc.n_robots, sc.n_state_samples, sc.n_obs_samples, sc.n_cells, sc.n_values, repeats,
        np.random.default_rng(seed),
    )
    return {
        "scenario": name,
        "n_robots": sc.n_robots,
        "n_cells": sc.n_cells,
        "nx": sc.n_state_samples,
        "ny": sc.n_obs_samples,
        "n_rounds": sc.n_consensus_rounds,
        "floor_s": t_floor,
        "inference_s": t_inf,
        "env_step_s": t_env,
        "inference_ratio": t_inf / t_floor,
        "env_step_ratio": t_env / t_floor,
    }


def bench_command(args, policy_factory) -> int:
    """CLI entry: ``infogather bench [--scenarios a,b] [--repeats R] [--samples N] [--set F=V]``.

    ``policy_factory`` as in :func:`bench_scenario`.
    """
    from tqdm import tqdm

    from .scenarios import parse_overrides

    overrides = parse_overrides(args.overrides)
    names = [s for s in args.scenarios.split(",") if s]
    rows = []
    for name in tqdm(names, desc="bench", unit="scenario"):
        rows.append(bench_scenario(name, args.repeats, args.samples, args.env_steps, overrides,
                                   policy_factory=policy_factory))
    header = (
        f"{'scenario':<16}{'n_r':>5}{'n_w':>5}{'n_x=n_y':>9}{'floor ms':>10}"
        f"{'infer ms':>10}{'x floor':>9}{'env ms':>10}{'x floor':>9}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r['scenario']:<16}{r['n_robots']:>5}{r['n_cells']:>5}{r['nx']:>9}"
            f"{1e3 * r['floor_s']:>10.2f}{1e3 * r['inference_s']:>10.2f}{r['inference_ratio']:>9.2f}"
            f"{1e3 * r['env_step_s']:>10.2f}{r['env_step_ratio']:>9.2f}"
        )
    return 0
