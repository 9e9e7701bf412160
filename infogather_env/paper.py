"""The paper's experiments (Sec. V): Fig. 10, Fig. 11 and Fig. 13 at a chosen size.

:func:`fig10` (indoor, with the centralized reference), :func:`fig11` (outdoor) and
:func:`fig13` (the 100-robot swarm over ``n_pi``) run seeded episodes of the paper's gradient
controller through :func:`infogather_env.sweep.run_sweep` -- so their runs are cached in a work
directory, run in parallel (``jobs``) and are reproducible from their seeds -- and draw them with
:mod:`infogather_env.plots`.

:class:`BaselinePolicy` (:class:`infogather_env.registry.NamedPolicy`) turns a registered
policy's name (the ``infogather.policies`` entry points that ``baselines`` fills) into the policy
factory ``(env, seed=None) -> policy`` that the sweep, the runner and the benchmark take.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .plots import plot_entropy, plot_snapshots, plot_sweep
from .registry import NamedPolicy

__all__ = ["BaselinePolicy", "fig10", "fig11", "fig13"]

_ROUNDS_PAPER = (0, 1, 2, 5, 10, 20, 50)


#: a registered policy's name as a policy factory (the name the drivers and tests have used)
BaselinePolicy = NamedPolicy


def _work_dir(work, name: str) -> Path:
    return Path("runs") / "figures" / name if work is None else Path(work) / name


def _episode_figure(scenario, name, snapshot_file, title, out, runs, steps, jobs, seed, overrides,
                    work, backend, progress, trails) -> dict:
    """Fig. 10/11: seeded runs of one scenario with the centralized reference, two PNGs."""
    from .scenarios import get
    from .sweep import load_runs, run_sweep

    overrides = dict(overrides or {})
    nr = int(overrides.pop("n_consensus_rounds", get(scenario).n_consensus_rounds))
    sc = get(scenario, **overrides)
    wdir = _work_dir(work, name)
    summary = run_sweep(scenario, [nr], runs, steps, wdir, jobs=jobs, backend=backend, seed=seed,
                        overrides=overrides, progress=progress, centralized=True,
                        policy_factory=BaselinePolicy("gradient"))
    logs = load_runs(wdir)[nr]
    out = Path(out)
    paths = [out / f"{name}.png", out / snapshot_file]
    plot_entropy(logs, paths[0], title=title.format(nr=nr, n_cells=sc.n_cells, runs=len(logs)))
    plot_snapshots(logs[0], sc.partition, [0, steps // 2, steps], paths[1],
                   comm_radius=sc.comm_radius, sensor_radii=sc.sensor_radii, trails=trails)
    return {
        "logs": logs,
        "summary": summary,
        "paths": paths,
        "final_mean_entropy_bits": float(np.mean([lg.mean_entropy_bits[-1] for lg in logs])),
        "final_centralized_entropy_bits": float(
            np.mean([lg.centralized_entropy_bits[-1] for lg in logs])
        ),
    }


def fig10(out="docs/figures", runs: int = 10, steps: int = 100, jobs: int = 1, seed: int = 0,
          overrides: dict | None = None, work=None, backend: str = "local", progress: bool = True) -> dict:
    """Fig. 10: the indoor experiment, decentralized against centralized entropy.

    Runs ``runs`` seeded episodes of ``"indoor"`` (``n_pi = 3``, Table I) under the gradient
    controller with the exact centralized reference and writes ``fig10_indoor.png`` (entropy)
    and ``fig10_snapshots.png`` (beginning, middle and end of the first run) in ``out``.

    Parameters
    ----------
    out : str or Path
        Directory of the PNGs.
    runs, steps, jobs, seed : int
        Monte Carlo size, episode length, parallel workers, first seed.
    overrides : dict, optional
        Scenario fields (e.g. ``{"n_state_samples": 200}``).
    work : str or Path, optional
        Where the runs are cached (default ``runs/figures``).
    backend : {"local", "ray"}
    progress : bool

    Returns
    -------
    dict
        ``logs`` (list of EpisodeLog), ``summary`` (rows), ``paths`` (written PNGs),
        ``final_mean_entropy_bits``, ``final_centralized_entropy_bits`` (means over runs).
    """
    return _episode_figure("indoor", "fig10_indoor", "fig10_snapshots.png",
                           "indoor, $n_\\pi = {nr}$, {runs} runs", out, runs, steps, jobs, seed,
                           overrides, work, backend, progress, trails=False)


def fig11(out="docs/figures", runs: int = 3, steps: int = 200, jobs: int = 1, seed: int = 0,
          overrides: dict | None = None, work=None, backend: str = "local", progress: bool = True) -> dict:
    """Fig. 11: the outdoor experiment (58 Voronoi cells, Table III), entropy over time.

    Writes ``fig11_outdoor.png`` (entropy, with the centralized reference) and
    ``fig11_snapshots.png`` (configurations and paths of the first run) in ``out``. The paper's
    relay assignment (a higher-level scheme overriding the controller) is not modelled.

    Parameters and returns as :func:`fig10`.
    """
    return _episode_figure("outdoor", "fig11_outdoor", "fig11_snapshots.png",
                           "outdoor, {n_cells} cells, {runs} runs", out, runs, steps, jobs, seed,
                           overrides, work, backend, progress, trails=True)


def fig13(scenario: str = "swarm100", out="docs/figures", rounds: Sequence[int] = _ROUNDS_PAPER,
          runs: int = 10, steps: int = 200, jobs: int = 1, seed: int = 0, overrides: dict | None = None,
          work=None, backend: str = "local", snapshot_rounds: int | None = 10,
          progress: bool = True) -> dict:
    """Fig. 13: the swarm's mean entropy against time for several consensus round sizes.

    Writes ``fig13_{scenario}.png`` (the sweep with 95 % bands) and
    ``fig13_{scenario}_snapshots.png`` (the first run with ``snapshot_rounds`` rounds at
    ``k = steps/2, 3 steps/4, steps``: the paper's 100, 150, 200) in ``out``.

    Parameters
    ----------
    scenario : str
        ``"swarm100"`` (single-point release, the paper's) or ``"swarm100_spread"``.
    rounds : sequence of int
        The ``n_pi`` values.
    snapshot_rounds : int, optional
        Which ``n_pi`` to draw (the paper: 10); skipped when not in ``rounds`` or None.

    Other parameters as :func:`fig10`.

    Returns
    -------
    dict
        ``summary`` (rows), ``paths``, ``table`` (``{n_pi: {k: mean entropy}}`` at
        ``k = 50, 100, 200`` where within the episode, and at ``k = steps``), ``wall_time_s`` of the sweep.
    """
    import time

    from .scenarios import get
    from .sweep import load_runs, run_sweep

    overrides = dict(overrides or {})
    wdir = _work_dir(work, f"fig13_{scenario}")
    t0 = time.perf_counter()
    summary = run_sweep(scenario, list(rounds), runs, steps, wdir, jobs=jobs, backend=backend,
                        seed=seed, overrides=overrides, progress=progress,
                        policy_factory=BaselinePolicy("gradient"))
    wall = time.perf_counter() - t0
    out = Path(out)
    paths = [out / f"fig13_{scenario}.png"]
    sc = get(scenario, **overrides)
    plot_sweep(summary, paths[0], title=f"{scenario}, {sc.n_robots} robots, {runs} runs")
    if snapshot_rounds is not None and snapshot_rounds in list(rounds):
        log = load_runs(wdir, rounds=[snapshot_rounds], seeds=[seed])[snapshot_rounds][0]
        ks = sorted({steps // 2, (3 * steps) // 4, steps})
        paths.append(out / f"fig13_{scenario}_snapshots.png")
        plot_snapshots(log, sc.partition, ks, paths[-1], comm_radius=sc.comm_radius,
                       title=f"{scenario}, $n_\\pi = {snapshot_rounds}$")
    table = {}
    for row in summary:
        if row["step"] in (50, 100, 200, steps):
            table.setdefault(row["n_consensus_rounds"], {})[row["step"]] = row["mean_entropy_bits"]
    return {"summary": summary, "paths": paths, "table": table, "wall_time_s": wall}
