"""The runs of a sweep, stepped as batches of worlds through the vector env.

The seeded runs of one grid cell differ only in their seed, and world ``k`` of
``vector_env(W).reset(seed=s)`` is the single env reset with seed ``s + k``: a batch of runs
with consecutive seeds is one vector env (:func:`simulate_batch`). Each world gets its own
policy, built as the single run builds it, ``policy(env, seed=seed + k)``
(:class:`~infogather_env.batch_rollout.WorldPolicies`), so a run's arrays do not depend on
the batch it ran in: they are the single run's (``rollout.run_episode`` on an
``InfoGatherEnv``), for every policy whose ``actions_batch`` gives a world's live robots what
its ``actions`` gives them (every baseline; ``RandomPolicy`` draws for every row, so after a
robot fails it meets other random numbers than in a single env). A run's ``wall_time_s`` is its
share of its batch's time.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence

import numpy as np

from ..batch_rollout import run_episodes
from ..serialize import canonical
from ..validation import renamed_keyword
from .claims import _HOST
from .keys import RunSpec, _spec, policy_identity

__all__ = ["simulate_run", "simulate_batch", "batches", "MAX_BATCH"]

MAX_BATCH = 64  # worlds in one batch
BATCH_MEMORY_BYTES = 2 * 2**30  # a batch's worlds allocate at most this (spec.memory_estimate_bytes)


def _same_cell(a: RunSpec, b: RunSpec) -> bool:
    """Whether two runs differ only in their seed (the runs of one cell share its Scenario)."""
    return (a.scenario is b.scenario and a.policy is b.policy and a.point == b.point
            and (a.steps, a.centralized, a.env_options, a.name)
            == (b.steps, b.centralized, b.env_options, b.name))


def batch_size(scenario, limit: int = MAX_BATCH) -> int:
    """Worlds of ``scenario`` in one batch: at most ``limit`` and :data:`BATCH_MEMORY_BYTES`."""
    from ..spec import memory_estimate_bytes

    per_world = max(memory_estimate_bytes(scenario, 1), 1)
    return int(max(1, min(limit, BATCH_MEMORY_BYTES // per_world)))


def batches(specs: Sequence[RunSpec], jobs: int = 1) -> list[list[RunSpec]]:
    """Split ``specs`` into batches: runs of one cell with consecutive seeds, in the given order.

    A batch holds at most :func:`batch_size` worlds, and with ``jobs > 1`` at most
    ``ceil(len(specs) / jobs)``, so that every worker gets a batch.
    """
    share = -(-len(specs) // max(1, int(jobs)))
    out: list[list[RunSpec]] = []
    room = 0
    for spec in specs:
        last = out[-1] if out else None
        if last and room and _same_cell(last[-1], spec) and spec.seed == last[-1].seed + 1:
            last.append(spec)
            room -= 1
        else:
            out.append([spec])
            room = min(share, batch_size(spec.scenario)) - 1
    return out


def _run_file(spec: RunSpec, log, wall: float) -> dict[str, np.ndarray]:
    """A run file's arrays: the log's, ``mean_entropy_bits``, ``meta`` and ``wall_time_s``."""
    arrays = log.arrays()
    arrays["mean_entropy_bits"] = log.mean_entropy_bits
    meta = dict(log.meta, scenario=spec.name, steps=spec.steps, seed=spec.seed, run_key=spec.key,
                point=json.dumps(canonical(dict(spec.point))),
                policy_identity=json.dumps(policy_identity(spec.policy)),
                host=_HOST, pid=os.getpid())
    arrays["meta"] = np.array([f"{k}={v}" for k, v in meta.items()])
    arrays["wall_time_s"] = np.float64(wall)
    return arrays


def simulate_batch(specs: Sequence[RunSpec]) -> list[dict[str, np.ndarray]]:
    """The run files' arrays of a batch: runs of one cell with consecutive seeds, as one vector env.

    Parameters
    ----------
    specs : sequence of RunSpec
        Runs that differ only in their seeds, ``s, s + 1, ...`` (:func:`batches`).

    Returns
    -------
    list of dict of str -> ndarray
        Per run, what :func:`simulate_run` returns.
    """
    from threadpoolctl import threadpool_limits

    from ..infogather_v0 import vector_env

    first = specs[0]
    if [s.seed for s in specs] != list(range(first.seed, first.seed + len(specs))):
        raise ValueError("specs: a batch needs consecutive seeds")
    t0 = time.perf_counter()
    with threadpool_limits(limits=1):
        # next-step autoreset: after the last step the worlds still hold their episodes' ends
        venv = vector_env(len(specs), scenario=first.scenario, max_cycles=first.steps,
                          centralized_reference=first.centralized, autoreset_mode="next_step",
                          **dict(first.env_options))
        try:
            logs = run_episodes(venv, first.policy, first.seed, first.steps)
        finally:
            venv.close()
    wall = (time.perf_counter() - t0) / len(specs)
    return [_run_file(spec, log, wall) for spec, log in zip(specs, logs)]


def simulate_run(
    scenario,
    overrides: dict | None = None,
    rounds: int | None = None,
    seed: int = 0,
    steps: int = 100,
    policy_factory: Callable | None = None,
    centralized: bool = False,
    env_options: dict | None = None,
    *,
    policy: Callable | None = None,
) -> dict[str, np.ndarray]:
    """One run of a sweep, as arrays; a pure function of its arguments.

    Parameters
    ----------
    scenario : str or Scenario
        Preset name or Scenario.
    overrides : dict, optional
        Scenario fields applied on top of it.
    rounds : int, optional
        ``n_consensus_rounds`` (shorthand for an override).
    seed : int
        ``env.reset(seed)``, and ``policy_factory(env, seed=seed)``.
    steps : int
        Episode length (``max_cycles``).
    policy_factory : callable
        A policy factory ``(env, seed=None) -> policy`` (e.g. ``baselines.POLICIES[name]``).
    centralized : bool
        Track the exact centralized reference.
    env_options : dict, optional
        ``reward``, ``team_reward``, ``failures``.
    policy : callable, optional
        Deprecated name of ``policy_factory`` (a ``DeprecationWarning``).

    Returns
    -------
    dict of str -> ndarray
        ``entropy_bits`` (steps + 1, n_robots), ``mean_entropy_bits`` (steps + 1,),
        ``positions`` (steps + 1, n_robots, 2), ``rewards`` (steps, n_robots), ``utilities``,
        ``n_neighbors``, ``beta`` (steps + 1, n_robots), ``truth`` (steps + 1, n_cells) int8,
        ``centralized_entropy_bits`` (steps + 1,) when asked, ``meta`` (str array of
        ``key=value``, with ``run_key`` and ``seed``), ``wall_time_s`` () float64.
    """
    from ..scenarios import get

    policy_factory = renamed_keyword("policy_factory", policy_factory, "policy", policy, "simulate_run")
    if policy_factory is None or isinstance(policy_factory, str):
        raise ValueError("policy_factory: must be a policy factory (env, seed=None) -> policy, "
                         f"got {policy_factory!r}")
    overrides = dict(overrides or {})
    if rounds is not None:
        overrides["n_consensus_rounds"] = int(rounds)
    sc = get(scenario, **overrides)
    name = scenario if isinstance(scenario, str) else "custom"
    return simulate_batch([_spec(sc, name, seed, steps, centralized, env_options or {}, policy_factory,
                                 sorted(overrides.items()))])[0]
