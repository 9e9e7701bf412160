"""The grid of a sweep: ``--grid FIELD=v1,v2`` parsing, and every argument checked into run specs.

:func:`_plan` checks every argument of :func:`~infogather_env.sweep.run_sweep` and builds the
spec of every run before anything is written or run: at most :data:`MAX_RUNS` runs (grid cells
x runs), :data:`MAX_JOBS` local workers, seeds ``seed .. seed + runs - 1`` within an int64. Grid
values that give the same Scenario after validation (``1`` and ``1.0`` for a float field) are
one grid value, the first given.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import pickle
from collections.abc import Sequence

import numpy as np

from ..serialize import canonical, digest
from ..validation import check_int_in
from .backends import BACKENDS, check_ray_address
from .keys import ENV_OPTIONS, _spec, policy_identity, scenario_record
from .summary import _plain

__all__ = ["parse_grid", "MAX_INT", "MAX_RUNS", "MAX_JOBS"]

MAX_INT = 2**63 - 1  # largest int64: seeds and counts beyond it overflow numpy's integers
MAX_RUNS = 10_000  # runs in one sweep (cells x runs): each run's key is hashed before any starts
MAX_JOBS = 1024  # local worker processes (or CPUs of a local Ray instance)


def _split_top_level(text: str) -> list[str]:
    """Split on commas outside brackets and quotes: ``"(0, 1),(2, 3)"`` -> two items."""
    items, depth, quote, cur = [], 0, None, []
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    items.append("".join(cur))
    return items


def parse_grid(items: Sequence[str]) -> dict[str, list]:
    """Parse ``FIELD=v1,v2,...`` strings (the CLI's ``--grid``) into ``{field: values}``.

    Each value is parsed as ``--set FIELD=VALUE`` is (``scenarios.parse_overrides``); commas
    inside brackets or quotes do not split (``start=((0,0),(1,1)),point``).
    """
    from ..scenarios import Scenario, parse_overrides

    fields = {f.name for f in dataclasses.fields(Scenario)}
    grid: dict[str, list] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--grid: expected FIELD=v1,v2,..., got {item!r}")
        field, raw = (s.strip() for s in item.split("=", 1))
        if field not in fields:
            raise ValueError(f"--grid: unknown Scenario field {field!r}")
        if field in grid:
            raise ValueError(f"--grid: {field} given twice")
        values = _split_top_level(raw)
        if any(not v.strip() for v in values):
            raise ValueError(f"--grid: {field} has an empty value in {raw!r}")
        grid[field] = [parse_overrides([f"{field}={v.strip()}"])[field] for v in values]
    return grid


def _grid_values(field: str, values) -> list:
    if isinstance(values, (str, bytes)) or not isinstance(values, Sequence | np.ndarray):
        raise ValueError(f"grid: {field} needs a sequence of values, got {values!r}")
    vals, seen = [], set()
    for v in values:
        c = json.dumps(canonical(v), sort_keys=True)
        if c not in seen:
            seen.add(c)
            vals.append(_plain(v))
    if not vals:
        raise ValueError(f"grid: {field} needs at least one value")
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
        vals.sort()
    return vals


def _check_counts(runs, steps, jobs, seed) -> tuple[int, int, int, int]:
    """``runs, steps, jobs, seed`` as ints in their ranges (the last seed fits an int64)."""
    runs, steps = check_int_in(runs, "runs", 1, MAX_RUNS), check_int_in(steps, "steps", 1)
    jobs = check_int_in(jobs, "jobs", 1, MAX_JOBS)
    seed = check_int_in(seed, "seed", 0, MAX_INT - runs + 1)  # seeds seed .. seed + runs - 1
    return runs, steps, jobs, seed


def _check_policy(policy, workers: bool) -> None:
    if policy is None or isinstance(policy, str):
        raise ValueError(
            f"policy_factory: must be a policy factory (env, seed=None) -> policy (e.g. "
            f"baselines.POLICIES['gradient']; the command line takes names), got {policy!r}"
        )
    policy_identity(policy)  # raises for a factory that cannot be identified
    if workers:
        try:
            pickle.dumps(policy)
        except Exception as err:  # noqa: BLE001 - any pickling failure
            raise ValueError(f"policy_factory: must be picklable to run in workers ({err})") from None


def _cells(scenario, axes, values, overrides) -> tuple[list[tuple], list]:
    """The grid's points and their Scenarios; points whose Scenarios are equal count once.

    Two values that validate to the same field value (``1`` and ``1.0`` for a float field)
    give the same Scenario, hence the same runs: the first point given is kept.
    """
    from ..scenarios import get

    points, scs, seen = [], [], set()
    for combo in itertools.product(*values):
        sc = get(scenario, **overrides, **dict(zip(axes, combo)))  # a ValueError names the field
        ident = digest(scenario_record(sc))
        if ident not in seen:
            seen.add(ident)
            points.append(combo)
            scs.append(sc)
    return points, scs


def _check_env_options(sc, steps: int, centralized: bool, env_options: dict) -> None:
    """The env options of one cell, checked as its worlds' ``EnvSpec``; every robot failing is refused.

    A run ends when its last robot fails, so a run whose every robot fails by its last step
    would be shorter than ``steps`` and could not be summarised with the others.
    """
    from ..spec import EnvSpec

    spec = EnvSpec(sc, max_cycles=steps, centralized_reference=centralized, **env_options)
    if sc.n_robots and np.all((spec.fail_step > 0) & (spec.fail_step <= steps)):
        raise ValueError(f"env_options: failures: every robot fails by step {steps}; a run needs "
                         "a robot alive to its last step")


def _plan(scenario, grid, runs, steps, jobs, backend, address, policy, seed, overrides,
          centralized, env_options) -> tuple[list[str], list[tuple], list[list]]:
    """Check every argument and build every run's spec; nothing is written or run."""
    from ..scenarios import Scenario, names

    if not (isinstance(scenario, Scenario) or (isinstance(scenario, str) and scenario in names())):
        raise ValueError(f"scenario: must be a Scenario or one of {names()}, got {scenario!r}")
    runs, steps, jobs, seed = _check_counts(runs, steps, jobs, seed)
    if backend not in BACKENDS:
        raise ValueError(f"backend: must be one of {BACKENDS}, got {backend!r}")
    if address is not None and backend != "ray":
        raise ValueError("address: only with backend='ray'")
    _check_policy(policy, workers=jobs > 1 or backend == "ray")
    fields = {f.name for f in dataclasses.fields(Scenario)}
    unknown = sorted(set(grid) - fields)
    if unknown:
        raise ValueError(f"grid: unknown Scenario field(s) {unknown}")
    both = sorted(set(grid) & set(overrides))
    if both:
        raise ValueError(f"overrides: {both} are swept (in the grid); remove them from overrides")
    env_options = dict(env_options or {})
    bad = sorted(set(env_options) - set(ENV_OPTIONS))
    if bad:
        raise ValueError(f"env_options: unknown option(s) {bad}; choose from {list(ENV_OPTIONS)} "
                         "(steps and centralized set max_cycles and centralized_reference)")
    axes = list(grid)
    values = [_grid_values(f, grid[f]) for f in axes]
    if math.prod(map(len, values)) * runs > MAX_RUNS:
        raise ValueError(f"runs: {runs} runs x {math.prod(map(len, values))} grid cells is more "
                         f"than {MAX_RUNS} runs in one sweep")
    points, scs = _cells(scenario, axes, values, overrides)
    for sc in scs:
        _check_env_options(sc, steps, centralized, env_options)
    name = scenario if isinstance(scenario, str) else "custom"
    specs = [[_spec(sc, name, seed + r, steps, centralized, env_options, policy, zip(axes, combo))
              for r in range(runs)] for combo, sc in zip(points, scs)]
    if address is not None:
        check_ray_address(address)
    return axes, points, specs


