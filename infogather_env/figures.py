"""The paper's figures with plain matplotlib (Agg-safe, no pyplot state).

Plotting functions take logged numbers and return a :class:`matplotlib.figure.Figure`
(saved to ``path`` when given):

- :func:`plot_entropy`: entropy against the time step, Fig. 10 / Fig. 11 style — every robot of
  every run as a thin grey line, the decentralized mean in bold, the centralized reference dashed;
- :func:`plot_sweep`: mean entropy against the time step, one line per consensus round size
  ``n_pi`` with its 95 % confidence band (Fig. 13, bottom);
- :func:`plot_snapshots`: the robots' configurations at given steps (Fig. 10 / Fig. 13, top):
  cells shaded by their true state, robots as circles, communication links.

Experiment functions run the paper's experiments at a chosen size and write the PNGs:
:func:`fig10` (indoor, with the centralized reference), :func:`fig11` (outdoor) and
:func:`fig13` (the 100-robot swarm over ``n_pi``). They go through
:func:`infogather_env.sweep.run_sweep`, so their runs are cached in a work directory, run in
parallel (``jobs``) and are reproducible from their seeds.
"""

from __future__ import annotations

import csv
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure

from .rollout import EpisodeLog

__all__ = [
    "plot_entropy",
    "plot_sweep",
    "plot_snapshots",
    "load_summary",
    "fig10",
    "fig11",
    "fig13",
]

_ROUNDS_PAPER = (0, 1, 2, 5, 10, 20, 50)


def _save(fig: Figure, path) -> Figure:
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=120)
    return fig


def _as_logs(log_or_logs) -> list[EpisodeLog]:
    if isinstance(log_or_logs, EpisodeLog):
        return [log_or_logs]
    logs = list(log_or_logs)
    if not logs or not all(isinstance(lg, EpisodeLog) for lg in logs):
        raise ValueError("log_or_logs: must be an EpisodeLog or a non-empty list of them")
    return logs


# --------------------------------------------------------------------- entropy (Fig. 10, 11)
def plot_entropy(log_or_logs, path=None, title: str | None = None) -> Figure:
    """Entropy against the time step, Fig. 10 style.

    Parameters
    ----------
    log_or_logs : EpisodeLog or list of EpisodeLog
        Runs of one scenario; ``entropy_bits`` is ``(T + 1, n_robots)`` per run (runs may have
        different lengths; the means are taken over the runs that reached a step).
    path : str or Path, optional
        Where to save the PNG.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
        Thin grey lines: each robot of each run; bold: the mean over robots and runs
        ("averaged over all robots' beliefs"); dashed: the mean over runs of the exact
        centralized reference, when the runs carry it.
    """
    logs = _as_logs(log_or_logs)
    fig = Figure(figsize=(6.4, 3.6), layout="constrained")
    ax = fig.add_subplot()
    horizon = max(lg.entropy_bits.shape[0] for lg in logs)
    total = np.full((len(logs), horizon), np.nan)
    central = np.full((len(logs), horizon), np.nan)
    for r, lg in enumerate(logs):
        ent = lg.entropy_bits
        steps = np.arange(ent.shape[0])
        ax.plot(steps, ent, color="0.75", lw=0.6, zorder=1)
        total[r, : len(steps)] = lg.mean_entropy_bits
        if lg.centralized_entropy_bits is not None:
            central[r, : len(steps)] = lg.centralized_entropy_bits
    k = np.arange(horizon)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: "mean of empty slice"
        mean = np.nanmean(total, axis=0)
        cmean = np.nanmean(central, axis=0)
    label = "averaged over all robots' beliefs"
    if len(logs) > 1:
        label += f" ({len(logs)} runs)"
    ax.plot(k, mean, color="k", lw=2.2, label=label, zorder=3)
    if np.isfinite(cmean).any():
        ax.plot(k, cmean, color="k", lw=1.6, ls="--", label="centralized beliefs", zorder=2)
    ax.set_xlabel("time step $k$")
    ax.set_ylabel("entropy [bit]")
    ax.set_xlim(0, horizon - 1)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    return _save(fig, path)


# --------------------------------------------------------------------- sweep (Fig. 13)
def load_summary(path) -> list[dict]:
    """Read a sweep's ``summary.csv`` into a list of row dicts.

    Returns
    -------
    list of dict
        Keys ``n_consensus_rounds`` (int), ``step`` (int), ``mean_entropy_bits``, ``ci_low``,
        ``ci_high`` (float).
    """
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return [
        {
            "n_consensus_rounds": int(r["n_consensus_rounds"]),
            "step": int(r["step"]),
            "mean_entropy_bits": float(r["mean_entropy_bits"]),
            "ci_low": float(r["ci_low"]),
            "ci_high": float(r["ci_high"]),
        }
        for r in rows
    ]


def _summary_columns(summary) -> dict[str, np.ndarray]:
    if isinstance(summary, (str, Path)):
        summary = load_summary(summary)
    if isinstance(summary, np.ndarray) and summary.dtype.names:
        return {k: np.asarray(summary[k]) for k in summary.dtype.names}
    rows = list(summary)
    if not rows:
        raise ValueError("summary: no rows")
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


def plot_sweep(summary, path=None, title: str | None = None) -> Figure:
    """Mean entropy against the time step per consensus round size, Fig. 13 style.

    Parameters
    ----------
    summary : list of dict, numpy structured array, or path of a ``summary.csv``
        Rows with ``n_consensus_rounds``, ``step``, ``mean_entropy_bits``, ``ci_low`` and
        ``ci_high`` (what :func:`infogather_env.sweep.run_sweep` returns).
    path : str or Path, optional
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
        One line per ``n_pi`` with its 95 % confidence band over the runs.
    """
    cols = _summary_columns(summary)
    fig = Figure(figsize=(6.4, 3.8), layout="constrained")
    ax = fig.add_subplot()
    rounds = np.unique(cols["n_consensus_rounds"])
    cmap = _colormap(len(rounds))
    top = 0.0
    for c, nr in enumerate(rounds):
        sel = cols["n_consensus_rounds"] == nr
        order = np.argsort(cols["step"][sel])
        k = cols["step"][sel][order]
        m = cols["mean_entropy_bits"][sel][order]
        lo, hi = cols["ci_low"][sel][order], cols["ci_high"][sel][order]
        ax.fill_between(k, lo, hi, color=cmap[c], alpha=0.2, lw=0)
        ax.plot(k, m, color=cmap[c], lw=1.6, label=rf"$n_\pi = {int(nr)}$")
        top = max(top, float(np.nanmax(hi)))
    ax.set_xlabel("time step $k$")
    ax.set_ylabel("entropy [bit]")
    ax.set_xlim(0, cols["step"].max())
    ax.set_ylim(0, top * 1.05 if top > 0 else 1)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, ncol=2 if len(rounds) > 4 else 1)
    if title:
        ax.set_title(title)
    return _save(fig, path)


def _colormap(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    return [cmap(x) for x in np.linspace(0.0, 0.9, max(n, 1))]


# --------------------------------------------------------------------- snapshots (Fig. 10, 13 top)
def plot_snapshots(
    logs_or_positions,
    partition,
    steps: Sequence[int],
    path=None,
    truth=None,
    comm_radius: float | None = None,
    sensor_radii=None,
    trails: bool = False,
    title: str | None = None,
) -> Figure:
    """The robots' configurations at given steps, one panel per step (Fig. 10 / 13, top).

    Parameters
    ----------
    logs_or_positions : EpisodeLog or (T + 1, n_robots, 2) float array
        One run (for a list of logs the first is drawn). A log also gives the ground truth.
    partition : world.Partition
        The cells (``.polygons``).
    steps : sequence of int
        Time steps to draw; negative values count from the end (``-1``: the last).
    path : str or Path, optional
    truth : (n_cells,) or (T + 1, n_cells) int, optional
        True cell states (black 1, white 0); default: the log's, else none.
    comm_radius : float, optional
        Draw links (green) between robots closer than this (the ideal disk graph).
    sensor_radii : (n_robots,) float, optional
        Draw each sensor footprint as a dashed red circle.
    trails : bool
        Draw each robot's path up to the step (blue).
        A common start (all robots released at one point, as in Fig. 13) is marked by a red x.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    src = logs_or_positions
    if isinstance(src, (list, tuple)) and src and isinstance(src[0], EpisodeLog):
        src = src[0]
    if isinstance(src, EpisodeLog):
        positions = src.positions
        if truth is None:
            truth = src.truth
    else:
        positions = np.asarray(src, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[-1] != 2:
        raise ValueError(f"positions: must be (T + 1, n_robots, 2), got {positions.shape}")
    horizon = positions.shape[0]
    ks = [int(k) % horizon if k < 0 else int(k) for k in steps]
    if not ks or any(k >= horizon for k in ks):
        raise ValueError(f"steps: must be non-empty and below {horizon}, got {list(steps)}")
    truth_arr = None if truth is None else np.asarray(truth)
    start = positions[0][np.isfinite(positions[0]).all(axis=1)]
    point_start = len(start) > 1 and float(np.ptp(start, axis=0).max()) < 1e-6
    polys = partition.polygons
    allv = np.concatenate([np.asarray(p) for p in polys] + [positions.reshape(-1, 2)[
        np.isfinite(positions.reshape(-1, 2)).all(axis=1)]])
    lo, hi = allv.min(axis=0), allv.max(axis=0)
    pad = 0.05 * float(np.max(hi - lo))
    aspect = (hi[1] - lo[1] + 2 * pad) / (hi[0] - lo[0] + 2 * pad)
    width = 3.4 * len(ks)
    fig = Figure(figsize=(width, max(1.6, 3.4 * aspect) + 0.5), layout="constrained")
    axes = fig.subplots(1, len(ks), squeeze=False)[0]
    for ax, k in zip(axes, ks):
        if truth_arr is None:
            face = ["white"] * len(polys)
        else:
            tk = truth_arr[k] if truth_arr.ndim == 2 else truth_arr
            vmax = max(1, int(np.max(truth_arr)))
            face = [str(1.0 - float(v) / vmax) for v in tk]
        ax.add_collection(PolyCollection(polys, facecolors=face, edgecolors="0.6", lw=0.6))
        pos = positions[k]
        alive = np.isfinite(pos).all(axis=1)
        if trails:
            for i in np.flatnonzero(alive):
                path_i = positions[: k + 1, i]
                ax.plot(path_i[:, 0], path_i[:, 1], color="tab:blue", lw=0.8, alpha=0.7)
        if comm_radius is not None:
            p = pos[alive]
            d = np.linalg.norm(p[:, None] - p[None], axis=-1)
            ii, jj = np.nonzero(np.triu(d <= comm_radius, 1))
            segs = np.stack([p[ii], p[jj]], axis=1)
            ax.add_collection(LineCollection(segs, colors="tab:green", lw=0.8))
        if sensor_radii is not None:
            from matplotlib.patches import Circle

            for i in np.flatnonzero(alive):
                ax.add_patch(Circle(pos[i], sensor_radii[i], fill=False, ls="--", lw=0.6,
                                    ec="tab:red", alpha=0.7))
        ax.scatter(pos[alive, 0], pos[alive, 1], s=36 if len(pos) <= 20 else 14,
                   facecolors="0.55", edgecolors="k", lw=0.6, zorder=4)
        if point_start:
            ax.plot(*start[0], marker="x", color="tab:red", ms=7, zorder=5)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_aspect("equal")
        ax.set_title(f"$k = {k}$", fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title)
    return _save(fig, path)


# --------------------------------------------------------------------- experiments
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
                        overrides=overrides, progress=progress, centralized=True)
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


def fig10(
    out="docs/figures",
    runs: int = 10,
    steps: int = 100,
    jobs: int = 1,
    seed: int = 0,
    overrides: dict | None = None,
    work=None,
    backend: str = "local",
    progress: bool = True,
) -> dict:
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


def fig11(
    out="docs/figures",
    runs: int = 3,
    steps: int = 200,
    jobs: int = 1,
    seed: int = 0,
    overrides: dict | None = None,
    work=None,
    backend: str = "local",
    progress: bool = True,
) -> dict:
    """Fig. 11: the outdoor experiment (58 Voronoi cells, Table III), entropy over time.

    Writes ``fig11_outdoor.png`` (entropy, with the centralized reference) and
    ``fig11_snapshots.png`` (configurations and paths of the first run) in ``out``. The paper's
    relay assignment (a higher-level scheme overriding the controller) is not modelled.

    Parameters and returns as :func:`fig10`.
    """
    return _episode_figure("outdoor", "fig11_outdoor", "fig11_snapshots.png",
                           "outdoor, {n_cells} cells, {runs} runs", out, runs, steps, jobs, seed,
                           overrides, work, backend, progress, trails=True)


def fig13(
    scenario: str = "swarm100",
    out="docs/figures",
    rounds: Sequence[int] = _ROUNDS_PAPER,
    runs: int = 10,
    steps: int = 200,
    jobs: int = 1,
    seed: int = 0,
    overrides: dict | None = None,
    work=None,
    backend: str = "local",
    snapshot_rounds: int | None = 10,
    progress: bool = True,
) -> dict:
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
                        seed=seed, overrides=overrides, progress=progress)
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
