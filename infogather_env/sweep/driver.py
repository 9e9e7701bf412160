"""The sweep itself: :func:`run_sweep` plans every run, claims, runs and stores what is missing.

Runs go in batches (:mod:`.runs`): the claimed runs of one grid cell with consecutive seeds are
one job on the backend (:mod:`.backends`); each run of a batch is claimed, written and released
on its own (:mod:`.claims`, :mod:`.store`), so sweeps sharing a directory share the work run by
run. ``config.json`` records the last sweep that finished, ``summary.csv`` and ``sweep.png`` its
summary (:mod:`.summary`).
"""

from __future__ import annotations

import contextlib
import time
import uuid
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from ..runner import prepare_out
from ..validation import renamed_keyword
from . import backends
from .claims import _claim_owner, _fs_now, _Heartbeat, _owns, _write_claim
from .grid import _plan
from .keys import RunSpec, _claim_path, run_path
from .runs import batches
from .store import _check_targets, _clean_temporaries, _validate, _write_atomic, _write_results, check_path
from .summary import NEVER_MOVED_FRACTION, _run_metrics, summarize

__all__ = ["run_sweep"]

_POLL_S = 0.25  # waiting for runs other sweeps have claimed


def run_sweep(
    scenario,
    rounds: Sequence[int] | None = None,
    runs: int = 10,
    steps: int = 100,
    out="runs/sweep",
    jobs: int = 1,
    backend: str = "local",
    address: str | None = None,
    policy_factory: Callable | None = None,
    seed: int = 0,
    overrides: dict | None = None,
    progress: bool = True,
    centralized: bool = False,
    *,
    grid: Mapping[str, Sequence] | None = None,
    env_options: dict | None = None,
    policy: Callable | None = None,
) -> list[dict]:
    """Run (or finish) a Monte Carlo sweep over a grid of Scenario fields and summarize it.

    Parameters
    ----------
    scenario : str or Scenario
        Preset name (``"indoor"``, ``"outdoor"``, ``"swarm100"``, ...) or a Scenario.
    rounds : sequence of int, optional
        Shorthand for ``grid={"n_consensus_rounds": rounds}``.
    runs : int
        Seeded runs per grid cell; run ``r`` uses ``seed + r``.
    steps : int
        Steps per run.
    out : str or Path
        The sweep's directory (see the module docstring); shared and reused across sweeps.
    jobs : int
        Parallel workers.
    backend : {"local", "ray"}
    address : str, optional
        A Ray cluster's address (``backend="ray"``); default: start a local instance.
    policy_factory : callable
        A policy factory ``(env, seed=None) -> policy`` that :func:`policy_identity` can
        identify (e.g. ``baselines.POLICIES["random"]``); picklable when ``jobs > 1`` or on Ray.
    seed : int
        First seed.
    overrides : dict, optional
        Scenario fields applied to every run (not the grid's fields).
    progress : bool
        Show a progress bar over the whole sweep and print what is done.
    centralized : bool
        Track the exact centralized reference; the summary gains ``centralized_gap_bits``.
    grid : dict of str -> sequence, optional
        Scenario fields and their values; the sweep runs their product. Numeric values are
        sorted; values giving the same Scenario (``1`` and ``1.0`` for a float field) count
        once, as the first given.
    env_options : dict, optional
        Env options for every run (:data:`ENV_OPTIONS`): ``reward``, ``team_reward``,
        ``failures`` (``steps`` and ``centralized`` set ``max_cycles`` and
        ``centralized_reference``).
    policy : callable, optional
        Deprecated name of ``policy_factory`` (a ``DeprecationWarning``).

    Returns
    -------
    list of dict
        The summary rows, also written to ``out/summary.csv``: one per ``(cell, step)``, keys
        the grid fields, then ``SUMMARY_COLUMNS``, then ``METRIC_COLUMNS`` (the means over runs
        of: the robots' mean utility ``U`` in bits, the mean distance travelled by a robot
        since the start in metres, the mean number of network neighbours, the number of
        robots that have not moved yet -- travelled at most 1 % of ``max_step``), then
        ``centralized_gap_bits`` (robots' mean entropy minus the centralized one) with
        ``centralized``.

    Raises
    ------
    ValueError
        Invalid arguments (before anything runs), an ``out`` that is a file or cannot be
        created, or a read-only ``out`` in which runs are missing.
    """
    policy_factory = renamed_keyword("policy_factory", policy_factory, "policy", policy, "run_sweep")
    grid = _grid_of(rounds, grid, overrides)
    overrides = dict(overrides or {})
    axes, points, cells = _plan(scenario, grid, runs, steps, jobs, backend, address, policy_factory, seed,
                                overrides, centralized, env_options)
    out = check_path("out", out)
    writable = prepare_out(out, subdirs=("runs",), missing_ok_readonly=True)
    specs = [s for cell in cells for s in cell]
    _check_targets(out, specs)
    desc = f"sweep {scenario if isinstance(scenario, str) else 'custom'}"
    curves, lock = _collect(out, specs, writable, jobs, backend, address, progress, desc)
    groups = {point: [curves[s.key] for s in cell] for point, cell in zip(points, cells)}
    rows = summarize(groups, axes)
    if writable:
        record = {"scenario": scenario, "runs": runs, "steps": steps, "seed": seed,
                  "overrides": overrides, "centralized": centralized,
                  "env_options": env_options, "policy": policy_factory}
        _write_results(out, lock, rows, axes, points, cells, record)
    return rows


def _grid_of(rounds, grid, overrides) -> dict:
    """The grid, with ``rounds`` as its ``n_consensus_rounds`` (checked against ``overrides``)."""
    grid = dict(grid or {})
    if rounds is not None:
        if "n_consensus_rounds" in grid:
            raise ValueError("rounds: give n_consensus_rounds either as rounds or in grid, not both")
        if isinstance(rounds, (str, bytes)) or not isinstance(rounds, Sequence | np.ndarray):
            raise ValueError(f"rounds: must be a sequence of integers, got {rounds!r}")
        grid = {"n_consensus_rounds": list(rounds), **grid}
    if "n_consensus_rounds" in dict(overrides or {}) and "n_consensus_rounds" in grid:
        raise ValueError("overrides: n_consensus_rounds is the swept variable; use rounds")
    return grid


def _scan(out: Path, specs: list[RunSpec], curves: dict, lock_held: bool) -> list[RunSpec]:
    """The runs of ``specs`` without a valid file; the curves of the others go into ``curves``."""
    todo = []
    for spec in specs:
        if spec.key in curves:
            continue
        path = run_path(out, spec)
        if path.exists():
            m, why = _validate(path, spec)
            if m is not None:
                curves[spec.key] = m
                continue
            if lock_held:
                warnings.warn(f"{path.name} is not a valid run of this sweep ({why}); "
                              "running it again", stacklevel=4)
        todo.append(spec)
    return todo


def _collect(out: Path, specs, writable: bool, jobs, backend, address, progress, desc):
    """Every run's metric curves by key, running what is missing; and the directory's lock."""
    curves: dict[str, dict] = {}
    if not writable:
        todo = _scan(out, specs, curves, lock_held=False)
        if todo:
            raise ValueError(f"out: {out} is read-only and {len(todo)} of {len(specs)} runs are "
                             "missing; use a writable directory")
        warnings.warn(f"out: {out} is read-only; the summary is not rewritten", stacklevel=3)
        return curves, None
    from filelock import FileLock

    lock = FileLock(str(out / ".lock"))
    with lock:
        _clean_temporaries(out, out / "runs")
        todo = _scan(out, specs, curves, lock_held=True)
    if progress:
        done = len(specs) - len(todo)
        if not todo:
            print(f"all {len(specs)} runs already done in {out}")
        elif done:
            print(f"{done} of {len(specs)} runs already done in {out}; running {len(todo)}")
    if todo:
        _drive(out, lock, todo, curves, jobs, backend, address, progress, len(specs), desc)
    return curves, lock


class _Claims:
    """The runs one call of :func:`run_sweep` still has to store, and the claims it holds on them.

    Parameters
    ----------
    out : Path
    lock : filelock.FileLock
        The directory's lock; claims and files are written under it.
    todo : list of RunSpec
    curves : dict
        Filled with every stored run's metric curves, by key.
    bar : tqdm.tqdm
    """

    def __init__(self, out: Path, lock, todo: list[RunSpec], curves: dict, bar):
        self.out, self.lock, self.todo, self.curves, self.bar = out, lock, todo, curves, bar
        self.remaining = {s.key: s for s in todo}
        self.mine: set[str] = set()
        self.heart = _Heartbeat(uuid.uuid4().hex)

    def claim(self) -> tuple[list[RunSpec], set[str]]:
        """Claim every remaining run nobody live holds; ``(claimed, the other holders)``."""
        claimed, others = [], set()
        with self.lock:
            now = _fs_now(self.out)
            for key, spec in list(self.remaining.items()):
                path = _claim_path(self.out, spec)
                owner = _claim_owner(path, now)
                if owner is not None:
                    others.add(f"{owner.get('pid')}@{owner.get('host')}")
                    continue
                if key not in self.mine and run_path(self.out, spec).exists():
                    m, _ = _validate(run_path(self.out, spec), spec)
                    if m is not None:  # finished by another sweep meanwhile
                        self.curves[key] = m
                        del self.remaining[key]
                        self.bar.update()
                        continue
                _write_claim(path, self.heart.token)
                self.heart.add(path)
                self.mine.add(key)
                claimed.append(spec)
        return claimed, others

    def release(self, spec: RunSpec) -> None:
        """Under the lock: remove this sweep's claim of ``spec`` (not one taken over since)."""
        claim = _claim_path(self.out, spec)
        self.heart.discard(claim)
        if _owns(claim, self.heart.token):
            with contextlib.suppress(OSError):
                claim.unlink()

    def done(self, batch: list[RunSpec], arrays: list[dict]) -> None:
        """Store a finished batch run by run, releasing each run's claim."""
        for spec, run in zip(batch, arrays):
            with self.lock:
                _write_atomic(run_path(self.out, spec), lambda fh, a=run: np.savez_compressed(fh, **a))
                self.release(spec)
            self.mine.discard(spec.key)
            self.remaining.pop(spec.key, None)
            tol = NEVER_MOVED_FRACTION * spec.scenario.max_step
            self.curves[spec.key] = _run_metrics(run, tol, spec.centralized)
            self.bar.set_postfix_str(f"seed={spec.seed} {float(run['wall_time_s']):.1f}s")
            self.bar.update()

    def close(self) -> None:
        """Stop the heartbeat and release the claims still held (an interrupted sweep)."""
        self.heart.close()
        if self.mine:
            with self.lock:
                for spec in self.todo:
                    if spec.key in self.mine:
                        self.release(spec)


def _drive(out: Path, lock, todo: list[RunSpec], curves: dict, jobs: int, backend: str,
           address: str | None, progress: bool, total: int, desc: str) -> None:
    """Claim, run (in batches) and store ``todo``; wait for runs other live processes have claimed."""
    from tqdm import tqdm

    bar = tqdm(total=total, initial=total - len(todo), desc=desc, unit="run", disable=not progress)
    claims = _Claims(out, lock, todo, curves, bar)
    try:
        while claims.remaining:
            claimed, others = claims.claim()
            if claimed:
                backends.execute(batches(claimed, jobs), jobs, backend, address, claims.done)
            elif claims.remaining:
                bar.set_postfix_str(f"waiting for {len(claims.remaining)} run(s) claimed by "
                                    f"{', '.join(sorted(others))}")
                time.sleep(_POLL_S)
    finally:
        claims.close()
        bar.close()
