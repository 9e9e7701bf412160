"""``vector_env`` (the world-batched engine) timed against both floors, and against the single env.

:func:`vector_bench` gives the ``--num-envs`` rows of ``infogather bench``: agent-steps per CPU
second of one thread and microseconds per agent-step of ``vector_env(num_envs, ...).step``
under random actions, beside the dense and the compiled floor measured in the same run over all
``num_envs * n_robots`` robots at once. The floors need the worlds' state samples after the
timed steps: an :class:`~infogather_env.engine.EngineState` of the same worlds is stepped beside
the vector env through the public engine API (``engine.make_state`` / ``reset_worlds`` /
``step``) with the same seeds and actions, untimed; by the seeding guarantee (world ``k`` of
``reset(seed=s)`` is seeded with ``s + k``) it holds the vector env's arrays exactly.

``python -m infogather_env.bench_vector --num-envs 1,16,64 --steps 30`` (:func:`main`) prints
agent-steps/s of the single env and of each number of worlds in this process's CPU seconds
(``time.process_time``: steady on a shared machine), and with ``--breakdown`` each step split
into utility, consensus, physics and the rest (profiled, :mod:`infogather_env.bench.timing`).
Run it with ``OMP_NUM_THREADS=1`` (the kernels' BLAS runs single-threaded anyway). Timings are
measurements, never test assertions.
"""

from __future__ import annotations

import argparse
import time
from types import MappingProxyType

import numpy as np

from .. import engine, infogather_v0
from .._blas import single_threaded
from ..validation import check_int
from . import floors
from .timing import SPLIT_PARTS, phase_seconds, profile_call

__all__ = ["vector_bench", "vector_rate", "single_rate", "breakdown", "BREAKDOWN_PARTS", "engine_beside",
           "random_actions", "main"]

#: the parts of :func:`breakdown` (the functions of :data:`~infogather_env.bench.timing.SPLIT_PARTS`)
BREAKDOWN_PARTS = MappingProxyType({
    "utility (information.prepare, evaluate)": SPLIT_PARTS["prepare"] + SPLIT_PARTS["reward"],
    "consensus (disk graphs, weights, products)": SPLIT_PARTS["consensus"],
    "physics (BatchedPhysics.step)": SPLIT_PARTS["physics"],
})


def random_actions(num_envs: int, n_robots: int, rng) -> np.ndarray:
    """``(num_envs, n_robots, 2)`` velocity commands, uniform in ``[-1, 1]``."""
    return rng.uniform(-1.0, 1.0, (num_envs, n_robots, 2))


def engine_beside(venv, seed: int):
    """``(config, state)``: an engine state of ``venv``'s worlds as ``venv.reset(seed=seed)`` left them.

    Stepped with ``engine.step`` under the actions ``venv.step`` gets (clipped to ``[-1, 1]``)
    it keeps holding the vector env's arrays (world ``k`` seeded ``seed + k``), as long as no
    world is reset automatically.
    """
    config = venv.config
    state = engine.make_state(config)
    with single_threaded():
        engine.reset_worlds(config, state, np.ones(config.n_worlds, dtype=bool),
                            seeds=[seed + k for k in range(config.n_worlds)])
    return config, state


def _vector_floors(config, state, repeats: int, seed: int) -> tuple[float, float]:
    """Median seconds of the dense and the compiled floor over every robot of every world."""
    sc = config.scenario
    n_agents, nx, nw = config.n_worlds * sc.n_robots, sc.n_state_samples, sc.n_cells
    flat = np.flatnonzero(state.active.ravel())
    width = floors.reduction_width(state.positions.reshape(-1, 2)[flat], flat, state.sensors, sc.n_values)
    t_floor = floors.floor_time(
        n_agents, nx, sc.n_obs_samples, nw, sc.n_values, repeats, np.random.default_rng(seed),
        n_reduce=width, dtype=sc.dtype,
    )
    with single_threaded():
        t_compiled = floors.compiled_floor_time(
            state.states.reshape(n_agents, nx, nw), state.log_weights.reshape(n_agents, nx),
            sc.n_values, sc.n_obs_samples, repeats, np.random.default_rng(seed), dtype=sc.dtype,
        )
    return t_floor, t_compiled


def vector_bench(num_envs: int, scenario: str = "indoor", samples: int | None = 100, steps: int = 10,
                 repeats: int = 3, overrides: dict | None = None, warmup: int = 2, seed: int = 0) -> dict:
    """Time ``vector_env(num_envs, ...)`` steps and both floors per agent, in this run.

    Each step's CPU time (``time.thread_time``, BLAS single-threaded) is measured under random
    actions after ``warmup`` untimed steps; the median step is reported. The dense floor is
    :func:`~infogather_env.bench.floors.floor_time` for all ``num_envs * n_robots`` robots at
    once (the shapes of the world-batched engine), the compiled floor
    :func:`~infogather_env.bench.floors.compiled_floor_time` over the same robots' samples after
    the last step (module docstring), each divided per agent.

    Returns
    -------
    dict
        ``num_envs``, ``n_robots``, ``nx``, ``dtype``, ``step_s`` (median seconds per step),
        ``agent_steps_per_s``, ``us_per_agent_step``, ``floor_us_per_agent`` (dense) and ``ratio``
        (``us_per_agent_step / floor_us_per_agent``), ``compiled_floor_us_per_agent`` and
        ``compiled_ratio`` (``us_per_agent_step / compiled_floor_us_per_agent``).
    """
    num_envs = check_int(num_envs, "num_envs", 1)
    steps = check_int(steps, "steps", 1)
    kw = dict(overrides or {})
    if samples is not None:
        kw.setdefault("n_state_samples", samples)
        kw.setdefault("n_obs_samples", samples)
    venv = infogather_v0.vector_env(num_envs, scenario=scenario, max_cycles=10**9, **kw)
    sc = venv.scenario
    rng = np.random.default_rng(seed)
    venv.reset(seed=seed)
    config, state = engine_beside(venv, seed)
    times = []
    for i in range(warmup + steps):
        actions = random_actions(num_envs, sc.n_robots, rng)
        t0 = time.thread_time()
        venv.step(actions)
        if i >= warmup:
            times.append(time.thread_time() - t0)
        with single_threaded():  # the same step of the same worlds, untimed
            engine.step(config, state, actions)
    t_step = float(np.median(times))
    t_floor, t_compiled = _vector_floors(config, state, repeats, seed)
    n_agents = num_envs * sc.n_robots
    us_agent = 1e6 * t_step / n_agents
    floor_agent = 1e6 * t_floor / n_agents
    compiled_agent = 1e6 * t_compiled / n_agents
    return {
        "num_envs": num_envs,
        "n_robots": sc.n_robots,
        "nx": sc.n_state_samples,
        "dtype": sc.dtype,
        "step_s": t_step,
        "agent_steps_per_s": n_agents / t_step,
        "us_per_agent_step": us_agent,
        "floor_us_per_agent": floor_agent,
        "ratio": us_agent / floor_agent,
        "compiled_floor_us_per_agent": compiled_agent,
        "compiled_ratio": us_agent / compiled_agent,
    }


# --------------------------------------------------------------------------- vector vs single env
def breakdown(num_envs: int, steps: int, scenario: str = "indoor", seed: int = 0, **overrides) -> dict:
    """CPU seconds per step of ``vector_env`` split into :data:`BREAKDOWN_PARTS` and the rest.

    ``steps - 1`` random-action steps after one untimed step run under the profiler hook of
    :mod:`infogather_env.bench.timing` (which adds a little to Python-heavy parts).
    """
    venv = infogather_v0.vector_env(num_envs, scenario=scenario, max_cycles=10**6, **overrides)
    venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (steps, num_envs, len(venv.possible_agents), 2))
    venv.step(actions[0])

    def run():
        for a in actions[1:]:
            venv.step(a)

    split = phase_seconds(profile_call(run), BREAKDOWN_PARTS)
    out = {name: split[name] / (steps - 1) for name in BREAKDOWN_PARTS}
    out["rest (engine, sampling, SIR, outputs)"] = split["other"] / (steps - 1)
    return out


def vector_rate(num_envs: int, steps: int, scenario: str = "indoor", seed: int = 0, **overrides) -> float:
    """Agent-steps per second of ``vector_env(num_envs, ...)`` over ``steps`` random-action steps."""
    venv = infogather_v0.vector_env(num_envs, scenario=scenario, max_cycles=10**6, **overrides)
    venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    n = len(venv.possible_agents)
    actions = rng.uniform(-1.0, 1.0, (steps, num_envs, n, 2))
    venv.step(actions[0])  # warm-up: first-touch allocations
    start = time.process_time()
    for a in actions[1:]:
        venv.step(a)
    return (steps - 1) * num_envs * n / (time.process_time() - start)


def single_rate(steps: int, scenario: str = "indoor", seed: int = 0, **overrides) -> float:
    """Agent-steps per second of ``parallel_env`` over ``steps`` random-action steps."""
    env = infogather_v0.parallel_env(scenario=scenario, max_cycles=10**6, **overrides)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (steps, len(env.possible_agents), 2))
    env.step(dict(zip(env.agents, actions[0])))
    start = time.process_time()
    for a in actions[1:]:
        env.step(dict(zip(env.agents, a)))
    return (steps - 1) * len(env.possible_agents) / (time.process_time() - start)


def main(argv=None) -> None:
    """Command line: print agent-steps/s for the single env and each ``--num-envs``."""
    p = argparse.ArgumentParser(prog="python -m infogather_env.bench_vector",
                                description="agent-steps per second of vector_env against the single env")
    p.add_argument("--scenario", default="indoor")
    p.add_argument("--num-envs", default="1,16,64")
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--samples", type=int, default=100, help="n_state_samples = n_obs_samples")
    p.add_argument("--breakdown", action="store_true", help="also split each step's CPU time")
    args = p.parse_args(argv)
    kw = {"n_state_samples": args.samples, "n_obs_samples": args.samples}
    print(f"{'setting':>14} {'agent-steps/s':>14}")
    print(f"{'single env':>14} {single_rate(args.steps, args.scenario, **kw):>14,.0f}")
    for w in (int(x) for x in args.num_envs.split(",")):
        print(f"{f'{w} worlds':>14} {vector_rate(w, args.steps, args.scenario, **kw):>14,.0f}")
        if args.breakdown:
            for name, sec in breakdown(w, args.steps, args.scenario, **kw).items():
                print(f"{'':>14}   {1e3 * sec:9.2f} ms/step  {name}")
