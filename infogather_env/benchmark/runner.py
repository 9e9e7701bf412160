"""Score a policy on the task suite, every task's episodes as one batch of worlds.

Episode ``e`` of a task is world ``e`` of ``vector_env(episodes, ...)`` reset with the task's
first seed, so it equals ``parallel_env(...)`` reset with ``first_seed + e`` (the vector env's
seeding guarantee); the batch is stepped by :func:`infogather_env.rollout.rollout_batch`. The
policy, made once with the first seed, acts on the batched observations through
``actions_batch`` (the baselines and saved policies have it; a seeded one draws one stream for
the batch); a policy with only ``actions(dict)`` gets one instance per world (seed
``first_seed + k``), fed that world's live agents (:class:`~infogather_env.rollout.PerWorldPolicy`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .. import __version__, registry
from ..infogather_v0 import vector_env
from ..rollout import BatchView, PerWorldPolicy, rollout_batch
from ..validation import check_int, check_seed
from .metrics import EpisodeBatch, curve_band, episode_metrics, paired, summarize
from .tasks import TASKS, Task, get_task

__all__ = ["FORMAT", "BatchView", "rollout", "run", "run_many", "policy_label"]

FORMAT = "infogather-benchmark"
_REFERENCE_POLICY = "gradient"


def _batched(factory, view, seed):
    """``factory(view, seed=seed)`` if it has ``actions_batch``, else one per world (``seed + k``)."""
    policy = factory(view, seed=seed)
    if hasattr(policy, "actions_batch"):
        return policy
    return PerWorldPolicy([factory(view, seed=None if seed is None else seed + k)
                           for k in range(view.num_envs)], view.possible_agents)


def rollout(task: Task, factory, episodes: int | None = None, first_seed: int | None = None,
            progress=None) -> EpisodeBatch:
    """Run ``episodes`` episodes of ``task`` as one batch of worlds (``rollout.rollout_batch``).

    Parameters
    ----------
    task : Task
    factory : callable
        ``factory(env, seed=None) -> policy`` (:func:`infogather_env.registry.policy_factory`).
    episodes, first_seed : int, optional
        Default: the task's held-out seeds.
    progress : callable, optional
        Called after every step.
    """
    e = task.episodes if episodes is None else int(episodes)
    s0 = task.first_seed if first_seed is None else int(first_seed)
    venv = vector_env(e, **task.env_options())
    try:
        log = rollout_batch(venv, _batched(factory, BatchView(venv), s0), s0, progress)
    finally:
        venv.close()
    alive = log.active
    # team entropy: the mean over the robots alive at each step
    team = np.where(alive, log.entropy_bits, 0.0).sum(axis=2) / np.maximum(alive.sum(axis=2), 1)
    distance = np.zeros(alive.shape[1:])
    for k in range(1, task.steps + 1):
        moved = alive[k - 1] & alive[k]
        step = np.linalg.norm(log.positions[k] - log.positions[k - 1], axis=2)
        distance += np.where(moved, step, 0.0)
    central = log.centralized_entropy_bits
    if central is not None:
        central = np.ascontiguousarray(central.T)
    return EpisodeBatch(np.ascontiguousarray(team.T), central, distance.mean(axis=1), log.seeds)


def policy_label(spec) -> str:
    """A short name for a policy spec: its name, ``module:factory`` or a saved policy's stem.

    A saved policy is named by its file stem, or by its folder for ``DIR`` and ``DIR/policy.npz``.
    """
    if isinstance(spec, str):
        path = Path(spec)
        if spec and (path.suffix == ".npz" or path.is_dir()):
            return path.name if path.is_dir() else (path.parent.name if path.stem == "policy" else path.stem)
        return spec
    return getattr(spec, "name", None) or repr(spec)


def _task_result(task: Task, batch: EpisodeBatch, reference: EpisodeBatch | None, wall: float) -> dict:
    per_episode = episode_metrics(batch)
    out = {
        "version": task.version,
        "digest": task.digest,
        "description": task.description,
        "definition": task.definition(),
        "seeds": batch.seeds,
        "metrics": summarize(per_episode),
        "entropy_curve": curve_band(batch.team_entropy),
        "wall_time_s": wall,
    }
    if reference is not None:
        out["vs_gradient"] = paired(per_episode, episode_metrics(reference))
        out["gradient_entropy_curve"] = curve_band(reference.team_entropy)
    return out


def _check_run_args(tasks, episodes, seed) -> list[str]:
    keys = list(TASKS) if tasks is None else [get_task(k).key for k in tasks]
    if episodes is not None:
        check_int(episodes, "episodes", 1)
    check_seed(seed)
    return keys


def run(policy, tasks=None, episodes: int | None = None, seed: int | None = None,
        progress: bool = False) -> dict:
    """Score ``policy`` on ``tasks``, paired with the gradient controller on the same seeds.

    Parameters
    ----------
    policy : str or callable
        A registered policy's name (``"gradient"``, ``"lawnmower"``, ...), a saved policy's path
        (``policy.npz``), ``"module:factory"``, or a factory ``(env, seed=None) -> policy``.
    tasks : sequence of str, optional
        Versioned task names (default: every task of :data:`TASKS`).
    episodes : int, optional
        Episodes per task (default: each task's own number of held-out seeds).
    seed : int, optional
        First seed (default: each task's held-out first seed). Results with other seeds or fewer
        episodes are not comparable with the reference rows.
    progress : bool
        Show a progress bar (tqdm).

    Returns
    -------
    dict
        ``format``, ``package_version``, ``policy``, ``protocol`` (``"held-out"`` when the task
        seeds were used), and ``tasks``: per versioned name the task's ``digest``,
        ``definition``, ``seeds``, ``metrics`` (mean, 95 % interval and per-episode values of
        every metric of :mod:`.metrics`), ``vs_gradient`` (paired 95 % intervals of policy minus
        gradient), ``entropy_curve`` and ``gradient_entropy_curve`` (pointwise means and
        intervals) and ``wall_time_s``.
    """
    return run_many([policy], tasks, episodes, seed, progress)[0]


def run_many(policies, tasks=None, episodes: int | None = None, seed: int | None = None,
             progress: bool = False) -> list[dict]:
    """:func:`run` for several policies, the gradient controller's episodes run once per task."""
    keys = _check_run_args(tasks, episodes, seed)
    factories = [registry.policy_factory(p) for p in policies]  # refuse a bad spec before running
    gradient = registry.policy_factory(_REFERENCE_POLICY)
    bar = None
    if progress:
        from tqdm import tqdm

        runs = len(policies) + 1
        bar = tqdm(total=sum(TASKS[k].steps for k in keys) * runs, desc="benchmark", unit="step")
    tick = bar.update if bar is not None else None
    per_policy = [{} for _ in policies]
    for key in keys:
        task = TASKS[key]
        start = time.perf_counter()
        reference = rollout(task, gradient, episodes, seed, tick)
        ref_wall = time.perf_counter() - start
        for out, spec, factory in zip(per_policy, policies, factories):
            if isinstance(spec, str) and spec == _REFERENCE_POLICY:
                out[key] = _task_result(task, reference, reference, ref_wall)
                continue
            start = time.perf_counter()
            batch = rollout(task, factory, episodes, seed, tick)
            out[key] = _task_result(task, batch, reference, time.perf_counter() - start)
    if bar is not None:
        bar.close()
    protocol = "held-out" if episodes is None and seed is None else "custom"
    return [{"format": FORMAT, "package_version": __version__, "policy": policy_label(p),
             "protocol": protocol, "tasks": res} for p, res in zip(policies, per_policy)]
