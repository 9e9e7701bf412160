"""Agent-steps per second of ``vector_env`` against the single environment, random actions.

``python -m infogather_env.bench_vector --num-envs 1,16,64 --steps 30`` prints one row per
setting, timed in this process's CPU seconds (``time.process_time``: steady on a shared machine).
Run it with ``OMP_NUM_THREADS=1`` (the kernels run single-threaded anyway). Timings are
measurements, never test assertions.
"""

from __future__ import annotations

import argparse
import contextlib
import time

import numpy as np

from . import consensus, infogather_v0, information, physics

__all__ = ["vector_rate", "single_rate", "breakdown", "main"]

_PARTS = {
    "utility (information.prepare, evaluate)": (information, ("prepare", "evaluate")),
    "consensus (disk graphs, weights, products)": (consensus, (
        "disk_graphs", "block_adjacency", "world_weights", "apply_world_weights", "sparse_weights",
        "apply_sparse_weights")),
    "physics (BatchedPhysics.step)": (physics.BatchedPhysics, ("step",)),
}


@contextlib.contextmanager
def _timed(totals: dict):
    """Time the parts of ``_PARTS`` (CPU seconds into ``totals``) while the block runs."""
    saved = []
    for name, (owner, attrs) in _PARTS.items():
        totals[name] = 0.0
        for attr in attrs:
            original = getattr(owner, attr)
            saved.append((owner, attr, original))

            def wrapper(*args, _f=original, _name=name, **kwargs):
                start = time.process_time()
                try:
                    return _f(*args, **kwargs)
                finally:
                    totals[_name] += time.process_time() - start

            setattr(owner, attr, wrapper)
    try:
        yield totals
    finally:
        for owner, attr, original in saved:
            setattr(owner, attr, original)


def breakdown(num_envs: int, steps: int, scenario: str = "indoor", seed: int = 0, **overrides) -> dict:
    """CPU seconds per step of ``vector_env`` split into utility, consensus, physics and the rest."""
    totals: dict = {}
    venv = infogather_v0.vector_env(num_envs, scenario=scenario, max_cycles=10**6, **overrides)
    venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (steps, num_envs, len(venv.possible_agents), 2))
    venv.step(actions[0])
    with _timed(totals):
        start = time.process_time()
        for a in actions[1:]:
            venv.step(a)
        total = time.process_time() - start
    out = {name: t / (steps - 1) for name, t in totals.items()}
    out["rest (engine, sampling, SIR, outputs)"] = total / (steps - 1) - sum(out.values())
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
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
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


if __name__ == "__main__":
    main()
