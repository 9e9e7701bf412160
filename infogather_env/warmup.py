"""Compile (or load from numba's on-disk cache) every kernel a step runs: ``python -m infogather_env.warmup``.

The kernels are compiled on first use with ``cache=True``, so the first ``reset`` + ``step`` after
a fresh install pays the compilation once and later processes load the cached machine code.
:func:`warm` runs one reset and two steps of small envs that reach every kernel signature (float64
and float32; ``V = 2`` and ``3``; few and many cells; dense and sparse consensus; robots in
contact); ``make test`` runs it before the test workers start, so the suite compiles once.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["warm"]

_SMALL = {"n_state_samples": 8, "n_obs_samples": 8, "max_cycles": 3}


def _cases():
    for dtype in ("float64", "float32"):
        for n_values in (2, 3):
            yield "indoor", {"dtype": dtype, "n_values": n_values}
        yield "outdoor", {"dtype": dtype}
        yield "swarm100_spread", {"dtype": dtype}
        yield "indoor", {"dtype": dtype, "safety_radius": 3.0}


def warm(verbose: bool = False) -> float:
    """Reset and step every case once, one world and two; returns the wall time in seconds."""
    from .infogather_v0 import parallel_env, vector_env

    start = time.perf_counter()
    for scenario, overrides in _cases():
        t0 = time.perf_counter()
        for n_worlds in (1, 2):
            venv = vector_env(n_worlds, scenario=scenario, **_SMALL, **overrides)
            venv.reset(seed=0)
            act = np.ones((n_worlds, venv.scenario.n_robots, 2))
            for _ in range(2):
                venv.step(act)
        env = parallel_env(scenario=scenario, **_SMALL, **overrides)
        obs, _ = env.reset(seed=0)
        env.step({a: np.ones(2, dtype=np.float32) for a in env.agents})
        if verbose:
            print(f"{scenario:<16} {overrides}: {time.perf_counter() - t0:.1f} s")
    return time.perf_counter() - start


if __name__ == "__main__":  # pragma: no cover
    print(f"kernels ready in {warm(verbose=True):.1f} s")
