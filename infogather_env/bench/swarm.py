"""The ``--swarm-scaling`` rows of ``infogather bench``: whole steps of growing swarms.

:func:`swarm_scaling_bench` times whole env steps (the controller's actions + ``env.step``) of
``swarm100_spread`` grown to each size (:func:`swarm_scenario`): once with the disk radius
scaled so that the mean number of neighbours at the start stays the first size's ("same
density", :func:`density_comm_radius`), once with the preset's 1.5 m ("same radius", the degree
grows with ``n_r``), each as the ratio to the first size and split into
:data:`~infogather_env.bench.timing.SPLIT_PARTS` (consensus, ``information.prepare``, the
reward's utility, sample drawing, SIR and physics) by the profiler hook of
:mod:`infogather_env.bench.timing`.
"""

from __future__ import annotations

import time

import numpy as np

from .._blas import single_threaded
from .timing import phase_seconds, profile_call, was_called

__all__ = ["swarm_scaling_bench", "swarm_scenario", "start_mean_degree", "density_comm_radius"]


def _start_distances2(sc) -> np.ndarray:
    """Squared distances of every pair ``i < j`` at the start, computed as ``disk_graph`` does."""
    from ..scenarios import start_positions

    p = start_positions(sc)
    i, j = np.triu_indices(len(p), 1)
    dx, dy = p[i, 0] - p[j, 0], p[i, 1] - p[j, 1]
    return dx * dx + dy * dy


def start_mean_degree(sc) -> float:
    """Mean number of disk-graph neighbours (``comm_radius``) at the scenario's start positions."""
    from ..consensus import disk_graph
    from ..scenarios import start_positions

    return float(disk_graph(start_positions(sc), sc.comm_radius).sum(axis=1).mean())


def density_comm_radius(sc, target_degree: float) -> float:
    """The ``comm_radius`` whose mean start degree in ``sc`` is nearest ``target_degree``.

    The mean degree ``2 K(r) / n_r`` (``K(r)`` pairs within ``r``) is a step function of the
    radius; the radius returned lies in the middle of the gap between the sorted pair distances
    where the nearest step is reached, so float rounding cannot move a pair across it.
    """
    n = sc.n_robots
    d2 = np.sort(_start_distances2(sc))
    d = np.sqrt(d2)
    # cuts between distances that differ by more than rounding: below cut k lie k + 1 pairs
    cut = np.flatnonzero(np.diff(d) > 1e-9 * np.maximum(d[1:], 1e-300))
    if len(cut) == 0:  # all pairs at one distance: everyone is linked or no one is
        return float(2.0 * d[-1] if target_degree >= (n - 1) / 2 else 0.5 * d[0])
    degree = np.r_[0.0, 2.0 * (cut + 1) / n, n - 1.0]  # at radii below d[0], in each gap, above all
    radius = np.r_[0.5 * d[0], 0.5 * (d[cut] + d[cut + 1]), 2.0 * d[-1]]
    return float(radius[np.argmin(np.abs(degree - target_degree))])


def swarm_scenario(n_robots: int, same_density: bool = True, reference=None, samples: int = 100,
                   overrides: dict | None = None, base: str = "swarm100_spread"):
    """``base`` (with ``overrides``) grown to ``n_robots``, for the swarm scaling rows.

    Each robot's sensor is drawn, as the preset's are (``scenarios.get("swarm100")``, generator
    seed 100), uniformly from the preset's distinct ``(sensor_radius, max_accuracy)`` pairs; a
    swarm of the preset's size is the preset itself. With ``same_density`` the ``comm_radius``
    is chosen so that the mean number of disk-graph neighbours at the start is the nearest to
    that of the ``reference`` scenario (default: the preset); otherwise the preset's radius is
    kept.
    """
    from ..scenarios import get

    kw = dict(overrides or {})
    kw.update(n_state_samples=samples, n_obs_samples=samples)
    sc = get(base, **kw)
    reference = sc if reference is None else reference
    if n_robots != sc.n_robots:
        pairs = sorted(set(zip(sc.sensor_radii, sc.max_accuracy)))
        pick = np.random.default_rng(100).integers(0, len(pairs), size=n_robots)
        sc = sc.replace(n_robots=n_robots, sensor_radii=tuple(pairs[k][0] for k in pick),
                        max_accuracy=tuple(pairs[k][1] for k in pick))
    if same_density and n_robots != reference.n_robots:
        sc = sc.replace(comm_radius=density_comm_radius(sc, start_mean_degree(reference)))
    return sc


def _swarm_run(sc, policy_factory, seed: int, warmup: int) -> dict:
    """An env of ``sc`` reset with ``seed`` and stepped ``warmup`` times; its step closure."""
    from ..env import InfoGatherEnv

    env = InfoGatherEnv(scenario=sc, max_cycles=10**9)
    policy = policy_factory(env, seed=seed)
    latest = {"obs": env.reset(seed=seed)[0]}

    def step():
        latest["obs"] = env.step(policy.actions(latest["obs"]))[0]

    for _ in range(warmup):
        step()
    return {"sc": sc, "env": env, "step": step, "times": []}


def _swarm_row(run: dict, same_density: bool, profile_steps: int) -> dict:
    """The row of one size: graph figures now, then ``profile_steps`` profiled steps."""
    from scipy.sparse.csgraph import connected_components

    sc, env = run["sc"], run["env"]
    live = np.flatnonzero(env.active)
    adj = env.adjacency[np.ix_(live, live)]
    timed_degree = float(adj.sum(axis=1).mean()) if len(live) else 0.0
    components = connected_components(adj, directed=False)[0] if len(live) else 0

    def steps():
        for _ in range(profile_steps):
            run["step"]()

    with single_threaded():
        stats = profile_call(steps)
    per_step = max(1, profile_steps)
    split = {k: v / per_step for k, v in phase_seconds(stats).items()}
    # which form of the consensus ran: the per-world dense kernels or the sparse components
    forms = [form for form, name in (("sparse", "consensus:apply_sparse_weights"),
                                     ("dense", "consensus:apply_world_weights_unchecked"))
             if was_called(stats, [name])]
    return {
        "n_robots": sc.n_robots,
        "same_density": bool(same_density),
        "comm_radius": sc.comm_radius,
        "start_degree": start_mean_degree(sc),
        "timed_degree": timed_degree,
        "components": int(components),
        "consensus_form": "+".join(forms) or "none",
        "nx": sc.n_state_samples,
        "step_s": float(np.median(run["times"])),
        "split_s": split,
        "profile_s": stats.total_tt / per_step,
    }


def swarm_scaling_bench(sizes, samples: int = 100, steps: int = 5, same_density: bool = True,
                        warmup: int = 3, seed: int = 0, profile_steps: int = 2,
                        overrides: dict | None = None, policy_factory=None) -> list[dict]:
    """Whole ``InfoGatherEnv.step`` of ``swarm100_spread``-like swarms of several sizes.

    Every size's env is built from :func:`swarm_scenario` (the first size is the reference of
    the density and of the ratios), reset with ``seed`` and stepped ``warmup`` times under the
    policy; then ``steps`` timed rounds step every env once in turn (interleaved, so a change of
    the machine's load reaches all sizes alike). A step is the policy's actions plus
    ``env.step``, timed as the thread's CPU time with single-threaded BLAS; the median is
    reported. ``profile_steps`` further steps under the profiler hook give the split into
    :data:`~infogather_env.bench.timing.SPLIT_PARTS` (its overhead inflates Python-heavy parts).

    Parameters
    ----------
    sizes : sequence of int
        Swarm sizes ``n_r`` (each >= 2); ``sizes[0]`` is the reference.
    samples : int
        ``n_x = n_y``.
    steps : int
        Timed steps per size.
    same_density : bool
        Scale ``comm_radius`` to the reference's mean start degree, or keep the preset's.
    policy_factory : callable
        ``(env, seed=None) -> policy`` (the command line passes the gradient controller).

    Returns
    -------
    list of dict
        One per size: ``n_robots``, ``same_density``, ``comm_radius``, ``start_degree`` (mean
        disk-graph degree at the start), ``timed_degree`` and ``components`` (of the disk graph
        at the last timed step), ``consensus_form`` (``"sparse"``/``"dense"``: which form of
        ``consensus`` ran), ``nx``, ``step_s`` (median seconds), ``ratio`` (``step_s`` over the
        reference's), ``split_s`` (seconds per part, per step) and ``profile_s`` (profiled
        seconds per step).
    """
    if policy_factory is None:
        raise ValueError("policy_factory: needed to step the envs, e.g. baselines.POLICIES['gradient']")
    sizes = [int(n) for n in sizes]
    if not sizes or min(sizes) < 2:
        raise ValueError(f"sizes: need swarm sizes >= 2, got {sizes}")
    if steps < 1:
        raise ValueError(f"steps: must be >= 1, got {steps}")
    reference = swarm_scenario(sizes[0], False, samples=samples, overrides=overrides)
    runs = [_swarm_run(swarm_scenario(n, same_density, reference, samples, overrides),
                       policy_factory, seed, warmup) for n in sizes]
    for _ in range(steps):
        for run in runs:
            with single_threaded():
                t0 = time.thread_time()
                run["step"]()
                run["times"].append(time.thread_time() - t0)
    rows = [_swarm_row(run, same_density, profile_steps) for run in runs]
    for r in rows:
        r["ratio"] = r["step_s"] / rows[0]["step_s"]
    return rows
