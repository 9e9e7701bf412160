"""``infogather sweep``: the command line over :func:`~infogather_env.sweep.run_sweep`."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from .backends import check_ray_address
from .driver import run_sweep
from .grid import parse_grid

__all__ = ["sweep_command"]


def _format_table(rows: list[dict], steps: int) -> str:
    fields = list(rows[0])[: list(rows[0]).index("step")]
    ks = [k for k in (0, 50, 100, 200) if k < steps] + [steps]
    label = ", ".join("n_pi" if f == "n_consensus_rounds" else f for f in fields) or "cell"
    cells: dict[tuple, dict] = {}
    for r in rows:
        cells.setdefault(tuple(r[f] for f in fields), {})[r["step"]] = r
    keys = [", ".join(map(str, c)) or "-" for c in cells]
    width = max(len(label), *map(len, keys))
    head = f"{label:<{width}} | " + " | ".join(f"H(k={k}) [bit] (95% CI)" for k in ks)
    lines = [head, "-" * len(head)]
    for key, by in zip(keys, cells.values()):
        parts = [f"{by[k]['mean_entropy_bits']:6.3f} [{by[k]['ci_low']:6.3f}, {by[k]['ci_high']:6.3f}]"
                 for k in ks]
        lines.append(f"{key:<{width}} | " + " | ".join(parts))
    return "\n".join(lines)


def sweep_command(args, policy_factory: Callable) -> int:
    """``infogather sweep SCENARIO --grid F=v1,v2 [--grid ...] --runs R --steps N --out DIR``.

    Parameters
    ----------
    args : argparse.Namespace
        ``scenario``, ``overrides`` (``FIELD=VALUE`` strings), ``grid`` (``FIELD=v1,v2``
        strings), ``rounds`` (comma-separated, or None), ``runs``, ``steps``, ``jobs``,
        ``backend``, ``address``, ``seed``, ``out``, ``centralized``.
    policy_factory : callable
        The policy factory (the command line builds it from ``--policy``).

    Returns
    -------
    int
        0 on success.
    """
    from ..scenarios import parse_overrides

    grid = parse_grid(args.grid or [])
    if args.rounds is not None:
        if "n_consensus_rounds" in grid:
            raise ValueError("--rounds: is shorthand for --grid n_consensus_rounds=...; give one")
        grid = {**parse_grid([f"n_consensus_rounds={args.rounds}"]), **grid}
    elif not grid:
        grid = {"n_consensus_rounds": [0, 3, 10]}
    if args.address is not None and args.backend == "ray":
        check_ray_address(args.address, "--address")  # before ray.init, which retries for minutes
    t0 = time.perf_counter()
    rows = run_sweep(
        args.scenario, runs=args.runs, steps=args.steps, out=args.out, jobs=args.jobs,
        backend=args.backend, address=args.address, policy_factory=policy_factory,
        seed=args.seed, overrides=parse_overrides(args.overrides), progress=True,
        centralized=bool(args.centralized), grid=grid,
    )
    print(_format_table(rows, args.steps))
    print(f"wall time {time.perf_counter() - t0:.1f} s; summary in {Path(args.out) / 'summary.csv'}")
    return 0

