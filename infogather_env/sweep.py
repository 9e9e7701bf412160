"""Monte Carlo sweeps over the consensus round size: ``infogather sweep`` and :func:`run_sweep`.

The grid is ``rounds`` (values of ``n_consensus_rounds``, ``n_pi``) times ``runs`` seeded runs of
``steps`` steps; run ``r`` resets the env with ``seed + r`` (and seeds the random policy with it).
Every run is a pure function of ``(scenario, overrides, n_pi, seed, steps, policy,
centralized)``, computed with BLAS on one thread, so the numbers are the same on every backend
and with any number of workers.

Layout of the output directory ``DIR``::

    DIR/config.json                     the sweep's parameters (checked on a rerun)
    DIR/runs/nr{n_pi}_seed{seed}.npz    one finished run, written atomically
    DIR/summary.csv                     n_consensus_rounds,step,mean_entropy_bits,ci_low,ci_high
    DIR/sweep.png                       plot_sweep of the summary (Fig. 13 style)

A run file is written as soon as its run finishes (to a temporary file in ``DIR/runs``, then
``os.replace``), so an interrupted sweep loses at most the runs in flight, and a rerun with the
same ``DIR`` does only what is missing. Run files hold the :class:`~infogather_env.rollout.
EpisodeLog` arrays (readable with ``EpisodeLog.load``; see :func:`load_runs`) plus
``mean_entropy_bits`` ``(steps + 1,)`` and the run's ``wall_time_s``.

Backends: ``"local"`` runs serially in this process (``jobs == 1``) or in a pool of ``jobs``
spawned processes; ``"ray"`` sends one Ray task per run to a local Ray instance with
``num_cpus=jobs`` (or to the cluster at ``address``). The driver writes every file, so a remote
cluster needs no shared file system.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
import uuid
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

__all__ = [
    "SUMMARY_COLUMNS",
    "run_sweep",
    "sweep_command",
    "simulate_run",
    "summarize",
    "load_runs",
    "run_path",
]

SUMMARY_COLUMNS = ("n_consensus_rounds", "step", "mean_entropy_bits", "ci_low", "ci_high")
BACKENDS = ("local", "ray")
_EXECUTION_KEYS = ("jobs", "backend", "address")  # may change between a sweep and its rerun
_Z95 = 1.96


# --------------------------------------------------------------------- one run
def simulate_run(
    scenario: str,
    overrides: dict,
    rounds: int,
    seed: int,
    steps: int,
    policy: str = "gradient",
    centralized: bool = False,
) -> dict[str, np.ndarray]:
    """One episode of the sweep's grid, as arrays; a pure function of its arguments.

    Parameters
    ----------
    scenario : str
        Preset name.
    overrides : dict
        Scenario fields applied on top of the preset (not ``n_consensus_rounds``).
    rounds : int
        ``n_consensus_rounds``.
    seed : int
        ``env.reset(seed)``, and the random policy's seed.
    steps : int
        Episode length (``max_cycles``).
    policy : str
        A baseline's name (``baselines.make_policy``).
    centralized : bool
        Track the exact centralized reference.

    Returns
    -------
    dict of str -> ndarray
        ``entropy_bits`` (steps + 1, n_robots), ``mean_entropy_bits`` (steps + 1,),
        ``positions`` (steps + 1, n_robots, 2), ``rewards`` (steps, n_robots), ``utilities``,
        ``n_neighbors``, ``beta`` (steps + 1, n_robots), ``truth`` (steps + 1, n_cells) int8,
        ``centralized_entropy_bits`` (steps + 1,) when asked, ``meta`` (str array of
        ``key=value``), ``wall_time_s`` () float64.
    """
    from threadpoolctl import threadpool_limits

    from baselines import make_policy  # the sweep is a command-line backend

    from .env import InfoGatherEnv
    from .rollout import run_episode

    t0 = time.perf_counter()
    with threadpool_limits(limits=1):
        env = InfoGatherEnv(
            scenario=scenario, max_cycles=steps, centralized_reference=centralized,
            n_consensus_rounds=rounds, **overrides,
        )
        try:
            log = run_episode(env, make_policy(policy, env, seed=seed), seed=seed)
        finally:
            env.close()
    arrays = log.arrays()
    arrays["mean_entropy_bits"] = log.mean_entropy_bits
    meta = dict(log.meta, scenario=scenario, policy=policy, steps=steps)
    arrays["meta"] = np.array([f"{k}={v}" for k, v in meta.items()])
    arrays["wall_time_s"] = np.float64(time.perf_counter() - t0)
    return arrays


def _run_task(task: tuple) -> tuple[int, int, dict]:
    """Worker entry point: ``task = (scenario, overrides, rounds, seed, steps, policy, central)``."""
    scenario, overrides, rounds, seed, steps, policy, centralized = task
    return rounds, seed, simulate_run(scenario, overrides, rounds, seed, steps, policy, centralized)


# --------------------------------------------------------------------- files
def run_path(out, rounds: int, seed: int) -> Path:
    """``out/runs/nr{rounds}_seed{seed}.npz``."""
    return Path(out) / "runs" / f"nr{int(rounds)}_seed{int(seed)}.npz"


def _write_atomic(path: Path, write: Callable) -> None:
    """Write through ``write(fh)`` to a temporary file beside ``path``, then ``os.replace``."""
    tmp = path.parent / f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"
    try:
        with open(tmp, "xb") as fh:  # the umask's permissions, unlike mkstemp's 0600
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _save_run(path: Path, arrays: dict) -> None:
    _write_atomic(path, lambda fh: np.savez_compressed(fh, **arrays))


def _load_mean_entropy(path: Path, steps: int) -> np.ndarray | None:
    """The run's ``mean_entropy_bits`` (steps + 1,), or None if the file is unusable."""
    try:
        with np.load(path, allow_pickle=False) as data:
            m = np.array(data["mean_entropy_bits"], dtype=np.float64)
    except Exception:  # noqa: BLE001 - any unreadable file is redone
        return None
    return m if m.shape == (steps + 1,) else None


def _normalize(value):
    """JSON round trip: tuples become lists, so stored and new configs compare equal."""
    return json.loads(json.dumps(value))


def _check_config(out: Path, config: dict) -> None:
    """Store ``config`` in ``out/config.json``, or check it against the stored one."""
    path = out / "config.json"
    if path.exists():
        stored = json.loads(path.read_text())
        keys = (set(stored) | set(config)) - set(_EXECUTION_KEYS)
        diff = sorted(k for k in keys if stored.get(k) != config.get(k))
        if diff:
            detail = ", ".join(f"{k}: stored {stored.get(k)!r}, now {config.get(k)!r}" for k in diff)
            raise ValueError(
                f"out: {out} holds a sweep with other parameters ({detail}); "
                "use another directory or the stored parameters"
            )
    text = json.dumps(config, indent=2, sort_keys=True) + "\n"
    _write_atomic(path, lambda fh: fh.write(text.encode()))


# --------------------------------------------------------------------- summary
def summarize(curves: dict[int, np.ndarray]) -> list[dict]:
    """Mean entropy and its 95 % confidence interval per ``n_pi`` and step.

    Parameters
    ----------
    curves : dict of int -> (runs, steps + 1) float
        Per ``n_pi``, every run's robot-mean entropy at each step.

    Returns
    -------
    list of dict
        One row per ``(n_pi, step)``, sorted, with the keys of ``SUMMARY_COLUMNS``: the mean
        over runs and ``mean -/+ 1.96 std / sqrt(runs)`` (``ddof=1``; the mean when runs == 1).
    """
    rows = []
    for nr in sorted(curves):
        m = np.asarray(curves[nr], dtype=np.float64)
        runs = m.shape[0]
        mean = m.mean(axis=0)
        half = _Z95 * m.std(axis=0, ddof=1) / math.sqrt(runs) if runs > 1 else np.zeros_like(mean)
        for k in range(m.shape[1]):
            rows.append({
                "n_consensus_rounds": int(nr),
                "step": k,
                "mean_entropy_bits": float(mean[k]),
                "ci_low": float(mean[k] - half[k]),
                "ci_high": float(mean[k] + half[k]),
            })
    return rows


def _write_summary(path: Path, rows: list[dict]) -> None:
    lines = [",".join(SUMMARY_COLUMNS)]
    for r in rows:
        lines.append(",".join(
            str(r[c]) if isinstance(r[c], int) else repr(float(r[c])) for c in SUMMARY_COLUMNS
        ))
    text = "\n".join(lines) + "\n"
    _write_atomic(path, lambda fh: fh.write(text.encode()))


def load_runs(out, rounds: Sequence[int] | None = None, seeds: Sequence[int] | None = None):
    """The finished runs of a sweep directory as EpisodeLogs.

    Parameters
    ----------
    out : str or Path
        The sweep's directory (with ``config.json``).
    rounds, seeds : sequence of int, optional
        Subsets of the grid (default: all of it).

    Returns
    -------
    dict of int -> list of EpisodeLog
        Per ``n_pi``, the runs in seed order.
    """
    from .rollout import EpisodeLog

    out = Path(out)
    config = json.loads((out / "config.json").read_text())
    rounds = config["rounds"] if rounds is None else list(rounds)
    if seeds is None:
        seeds = range(config["seed"], config["seed"] + config["runs"])
    return {int(nr): [EpisodeLog.load(run_path(out, nr, s)) for s in seeds] for nr in rounds}


# --------------------------------------------------------------------- backends
def _execute_serial(tasks, on_done) -> None:
    for task in tasks:
        on_done(*_run_task(task))


def _execute_pool(tasks, jobs: int, on_done) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=ctx)
    try:
        futures = [pool.submit(_run_task, t) for t in tasks]
        for fut in as_completed(futures):
            on_done(*fut.result())
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _execute_ray(tasks, jobs: int, address: str | None, on_done) -> None:
    import logging

    import ray

    started = False
    if not ray.is_initialized():
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        kwargs = {"include_dashboard": False, "logging_level": logging.ERROR,
                  "log_to_driver": False}
        if address is None:
            ray.init(num_cpus=jobs, **kwargs)
        else:
            ray.init(address=address, **kwargs)
        started = True
    pending = []
    try:
        remote = ray.remote(num_cpus=1)(_run_task)
        pending = [remote.remote(t) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                on_done(*ray.get(ref))
    finally:
        for ref in pending:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


# --------------------------------------------------------------------- the sweep
def _check_args(scenario, rounds, runs, steps, jobs, backend, address, policy, seed, overrides):
    from baselines import POLICIES

    from .scenarios import get, names

    if not isinstance(scenario, str) or scenario not in names():
        raise ValueError(f"scenario: must be one of {names()}, got {scenario!r}")
    try:
        rounds = sorted({int(r) for r in rounds})
    except (TypeError, ValueError):
        raise ValueError(f"rounds: must be integers >= 0, got {rounds!r}") from None
    if not rounds or rounds[0] < 0:
        raise ValueError(f"rounds: need at least one value, each >= 0, got {rounds!r}")
    for name, val, low in (("runs", runs, 1), ("steps", steps, 1), ("jobs", jobs, 1)):
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < low:
            raise ValueError(f"{name}: must be an integer >= {low}, got {val!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: must be an integer >= 0, got {seed!r}")
    if backend not in BACKENDS:
        raise ValueError(f"backend: must be one of {BACKENDS}, got {backend!r}")
    if address is not None and backend != "ray":
        raise ValueError("address: only with backend='ray'")
    if policy not in POLICIES:
        raise ValueError(f"policy: must be one of {sorted(POLICIES)}, got {policy!r}")
    if "n_consensus_rounds" in overrides:
        raise ValueError("overrides: n_consensus_rounds is the swept variable; use rounds")
    for nr in (rounds[0], rounds[-1]):
        get(scenario, n_consensus_rounds=nr, **overrides)  # raises ValueError naming the field
    return rounds


def run_sweep(
    scenario: str,
    rounds: Sequence[int],
    runs: int,
    steps: int,
    out,
    jobs: int = 1,
    backend: str = "local",
    address: str | None = None,
    policy: str = "gradient",
    seed: int = 0,
    overrides: dict | None = None,
    progress: bool = True,
    centralized: bool = False,
) -> list[dict]:
    """Run (or finish) a Monte Carlo sweep over ``n_consensus_rounds`` and summarize it.

    Parameters
    ----------
    scenario : str
        Preset name (``"indoor"``, ``"outdoor"``, ``"swarm100"``, ``"swarm100_spread"``).
    rounds : sequence of int
        Values of ``n_consensus_rounds``.
    runs : int
        Seeded runs per value; run ``r`` uses ``seed + r``.
    steps : int
        Steps per run.
    out : str or Path
        The sweep's directory (see the module docstring); reused on a rerun.
    jobs : int
        Parallel workers.
    backend : {"local", "ray"}
    address : str, optional
        A Ray cluster's address (``backend="ray"``); default: start a local instance.
    policy : str
        A baseline's name.
    seed : int
        First seed.
    overrides : dict, optional
        Scenario fields applied to every run (not ``n_consensus_rounds``).
    progress : bool
        Show a progress bar over runs and print what is done.
    centralized : bool
        Track and store the exact centralized reference (``centralized_entropy_bits``).

    Returns
    -------
    list of dict
        The summary rows, also written to ``out/summary.csv``: keys ``SUMMARY_COLUMNS``, one row
        per ``(n_pi, step)`` with ``step = 0 .. steps``.

    Raises
    ------
    ValueError
        Invalid arguments, or ``out`` holding a sweep with other parameters (``jobs``,
        ``backend`` and ``address`` may change).
    """
    from tqdm import tqdm

    from .figures import plot_sweep

    overrides = _normalize(dict(overrides or {}))
    rounds = _check_args(scenario, rounds, runs, steps, jobs, backend, address, policy, seed,
                         overrides)
    runs, steps, jobs, seed = int(runs), int(steps), int(jobs), int(seed)
    out = Path(out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    config = {
        "scenario": scenario, "rounds": rounds, "runs": runs, "steps": steps, "policy": policy,
        "seed": seed, "overrides": overrides, "centralized": bool(centralized),
        "jobs": jobs, "backend": backend, "address": address,
    }
    _check_config(out, config)
    for stray in (out / "runs").glob(".*.tmp"):  # left by a run killed while writing
        with contextlib.suppress(OSError):
            stray.unlink()

    grid = [(nr, seed + r) for r in range(runs) for nr in rounds]
    curves: dict[int, dict[int, np.ndarray]] = {nr: {} for nr in rounds}
    todo = []
    for nr, s in grid:
        path = run_path(out, nr, s)
        m = _load_mean_entropy(path, steps) if path.exists() else None
        if m is None:
            if path.exists():
                warnings.warn(f"{path} is unreadable or incomplete; running it again", stacklevel=2)
            todo.append((scenario, overrides, nr, s, steps, policy, bool(centralized)))
        else:
            curves[nr][s] = m
    if not todo:
        if progress:
            print(f"all {len(grid)} runs already done in {out}")
    else:
        if progress and len(todo) < len(grid):
            print(f"{len(grid) - len(todo)} of {len(grid)} runs already done in {out}; "
                  f"running {len(todo)}")
        bar = tqdm(total=len(todo), desc=f"sweep {scenario}", unit="run", disable=not progress)

        def on_done(nr: int, s: int, arrays: dict) -> None:
            _save_run(run_path(out, nr, s), arrays)
            curves[nr][s] = np.asarray(arrays["mean_entropy_bits"], dtype=np.float64)
            bar.set_postfix_str(f"n_pi={nr} seed={s} {float(arrays['wall_time_s']):.1f}s")
            bar.update()

        try:
            if backend == "ray":
                _execute_ray(todo, jobs, address, on_done)
            elif jobs == 1 or len(todo) == 1:
                _execute_serial(todo, on_done)
            else:
                _execute_pool(todo, jobs, on_done)
        finally:
            bar.close()

    rows = summarize({nr: np.stack([c[s] for s in sorted(c)]) for nr, c in curves.items()})
    _write_summary(out / "summary.csv", rows)
    fig = plot_sweep(rows, title=f"{scenario}: {runs} run(s) per $n_\\pi$")
    _write_atomic(out / "sweep.png", lambda fh: fig.savefig(fh, format="png", dpi=120))
    return rows


# --------------------------------------------------------------------- command line
def _parse_rounds(text: str) -> list[int]:
    try:
        return [int(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"--rounds: expected comma-separated integers, got {text!r}") from None


def _format_table(rows: list[dict], steps: int) -> str:
    ks = [k for k in (0, 50, 100, 200) if k < steps] + [steps]
    head = "n_pi | " + " | ".join(f"H(k={k}) [bit] (95% CI)" for k in ks)
    lines = [head, "-" * len(head)]
    by = {(r["n_consensus_rounds"], r["step"]): r for r in rows}
    for nr in sorted({r["n_consensus_rounds"] for r in rows}):
        cells = []
        for k in ks:
            r = by[(nr, k)]
            cells.append(f"{r['mean_entropy_bits']:6.3f} [{r['ci_low']:6.3f}, {r['ci_high']:6.3f}]")
        lines.append(f"{nr:4d} | " + " | ".join(cells))
    return "\n".join(lines)


def sweep_command(args) -> int:
    """``infogather sweep SCENARIO --rounds 0,3,10 --runs R --steps N --jobs J --out DIR``.

    Parameters
    ----------
    args : argparse.Namespace
        ``scenario``, ``overrides`` (``FIELD=VALUE`` strings), ``rounds`` (comma-separated),
        ``runs``, ``steps``, ``jobs``, ``backend``, ``address``, ``policy``, ``seed``, ``out``
        and, optionally, ``centralized``.

    Returns
    -------
    int
        0 on success.
    """
    from .scenarios import parse_overrides

    t0 = time.perf_counter()
    rows = run_sweep(
        args.scenario, _parse_rounds(args.rounds), args.runs, args.steps, args.out,
        jobs=args.jobs, backend=args.backend, address=args.address, policy=args.policy,
        seed=args.seed, overrides=parse_overrides(args.overrides), progress=True,
        centralized=bool(getattr(args, "centralized", False)),
    )
    print(_format_table(rows, args.steps))
    print(f"wall time {time.perf_counter() - t0:.1f} s; summary in {Path(args.out) / 'summary.csv'}")
    return 0
