"""Plots as pure functions: an ``EpisodeLog`` or a sweep's summary in, a matplotlib Figure out.

Plain matplotlib (Agg-safe, no pyplot state); every function returns a
:class:`matplotlib.figure.Figure` and also saves it to ``path`` when one is given.

- :func:`plot_entropy`: entropy against the time step, Fig. 10 / Fig. 11 style -- every robot of
  every run as a thin grey line, the decentralized mean in bold, the centralized reference dashed;
- :func:`plot_sweep`: a sweep's mean entropy against the time step with 95 % confidence bands, one
  line per value of one grid field (``n_consensus_rounds`` when swept: Fig. 13, bottom), one
  panel per combination of the other grid fields;
- :func:`plot_final`: a metric at one step (the last by default) against one grid field, one
  line per value of another;
- :func:`plot_snapshots`: the robots' configurations at given steps (Fig. 10 / Fig. 13, top).

:func:`load_summary` reads a sweep's ``summary.csv``. The experiments that produce these
numbers live in :mod:`infogather_env.paper` and :mod:`infogather_env.sweep`; this module imports
neither.
"""

from __future__ import annotations

import ast
import csv
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure

from .consensus import disk_graph
from .rollout import EpisodeLog

__all__ = [
    "plot_entropy",
    "plot_sweep",
    "plot_final",
    "plot_snapshots",
    "load_summary",
    "grid_fields",
]

_STEP = "step"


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


# --------------------------------------------------------------------- sweeps (Fig. 13)
def _parse_cell(text: str):
    """A CSV cell back to the value it was written from: int, float, bool, tuple or str."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        pass
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def load_summary(path) -> list[dict]:
    """Read a sweep's ``summary.csv`` into a list of row dicts, in the file's column order.

    Returns
    -------
    list of dict
        The grid fields' values (ints, floats, strings, tuples as written), ``step`` (int),
        ``mean_entropy_bits``, ``ci_low``, ``ci_high`` and the further metrics (float; an
        empty cell is NaN).
    """
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = []
        for cells in reader:
            rows.append({k: (float("nan") if v == "" else _parse_cell(v)) for k, v in zip(header, cells)})
    return rows


def _summary_rows(summary) -> list[dict]:
    if isinstance(summary, (str, Path)):
        summary = load_summary(summary)
    if isinstance(summary, np.ndarray) and summary.dtype.names:
        names = summary.dtype.names
        return [{k: row[k].item() for k in names} for row in summary]
    rows = list(summary)
    if not rows:
        raise ValueError("summary: no rows")
    if _STEP not in rows[0]:
        raise ValueError(f"summary: rows need a {_STEP!r} column, got {list(rows[0])}")
    return rows


def grid_fields(summary) -> list[str]:
    """The grid fields of a summary: its columns before ``step``."""
    keys = list(_summary_rows(summary)[0])
    return keys[: keys.index(_STEP)]


def _value_label(field: str, value) -> str:
    if field == "n_consensus_rounds":
        return rf"$n_\pi = {value}$"
    return f"{field} = {value}"


def _group(rows: list[dict], fields: Sequence[str]) -> dict[tuple, list[dict]]:
    """Rows by their values of ``fields``, in first-seen order."""
    out: dict[tuple, list[dict]] = {}
    for r in rows:
        out.setdefault(tuple(r[f] for f in fields), []).append(r)
    return out


def plot_sweep(summary, path=None, title: str | None = None, hue: str | None = None) -> Figure:
    """Mean entropy against the time step, one line per grid value, Fig. 13 style.

    Parameters
    ----------
    summary : list of dict, numpy structured array, or path of a ``summary.csv``
        Rows with the grid fields, ``step``, ``mean_entropy_bits``, ``ci_low`` and ``ci_high``
        (what :func:`infogather_env.sweep.run_sweep` returns).
    path : str or Path, optional
    title : str, optional
    hue : str, optional
        The grid field drawn as lines in one panel; default ``n_consensus_rounds`` when it is
        swept, else the last grid field. The other fields facet: one panel per combination.

    Returns
    -------
    matplotlib.figure.Figure
        One line per ``hue`` value with its 95 % confidence band over the runs, in one panel per
        combination of the other grid fields (panels share the axes).
    """
    rows = _summary_rows(summary)
    fields = grid_fields(rows)
    if hue is None and fields:
        hue = "n_consensus_rounds" if "n_consensus_rounds" in fields else fields[-1]
    if hue is not None and hue not in fields:
        raise ValueError(f"hue: must be one of the grid fields {fields}, got {hue!r}")
    facets = [f for f in fields if f != hue]
    panels = _group(rows, facets)
    ncols = min(len(panels), 3)
    nrows = -(-len(panels) // ncols)
    fig = Figure(figsize=(4.2 * ncols if ncols > 1 else 6.4, 3.4 * nrows + 0.4), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True, sharey=True).ravel()
    top = 0.0
    hues = list(_group(rows, [hue])) if hue is not None else [()]
    cmap = _colormap(len(hues))
    for ax, (facet, prows) in zip(axes, panels.items()):
        lines = _group(prows, [hue]) if hue is not None else {(): prows}
        for key, lrows in lines.items():
            c = cmap[hues.index(key)]
            lrows = sorted(lrows, key=lambda r: r[_STEP])
            k = np.array([r[_STEP] for r in lrows])
            m = np.array([r["mean_entropy_bits"] for r in lrows], dtype=np.float64)
            lo = np.array([r["ci_low"] for r in lrows], dtype=np.float64)
            hi = np.array([r["ci_high"] for r in lrows], dtype=np.float64)
            ax.fill_between(k, lo, hi, color=c, alpha=0.2, lw=0)
            ax.plot(k, m, color=c, lw=1.6,
                    label=_value_label(hue, key[0]) if hue is not None else "mean entropy")
            top = max(top, float(np.nanmax(hi)))
        if facets:
            ax.set_title(", ".join(f"{f} = {v}" for f, v in zip(facets, facet)), fontsize=9)
        ax.grid(alpha=0.3)
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    for ax in axes[: len(panels)]:
        ax.set_xlabel("time step $k$")
        ax.set_ylabel("entropy [bit]")
    axes[0].set_xlim(0, max(r[_STEP] for r in rows))
    axes[0].set_ylim(0, top * 1.05 if top > 0 else 1)
    axes[0].legend(loc="upper right", fontsize=8, ncol=2 if len(hues) > 4 else 1)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_final(summary, x: str, hue: str | None = None, metric: str = "mean_entropy_bits",
               step: int | None = None, path=None, title: str | None = None) -> Figure:
    """A metric at one step against one grid field, one line per value of another.

    Parameters
    ----------
    summary : list of dict, numpy structured array, or path of a ``summary.csv``
    x : str
        The grid field on the horizontal axis (numeric values).
    hue : str, optional
        The grid field drawn as separate lines; default: the first other grid field, if any.
        Further grid fields, if any, become further lines (their combinations).
    metric : str
        A summary column; ``mean_entropy_bits`` is drawn with its 95 % interval as error bars.
    step : int, optional
        Default: the last step.

    Returns
    -------
    matplotlib.figure.Figure
    """
    rows = _summary_rows(summary)
    fields = grid_fields(rows)
    if x not in fields:
        raise ValueError(f"x: must be one of the grid fields {fields}, got {x!r}")
    if metric not in rows[0]:
        raise ValueError(f"metric: must be a summary column, got {metric!r}")
    k = max(r[_STEP] for r in rows) if step is None else int(step)
    rows = [r for r in rows if r[_STEP] == k]
    if not rows:
        raise ValueError(f"step: no row at step {k}")
    others = [f for f in fields if f != x]
    if hue is not None and hue not in others:
        raise ValueError(f"hue: must be another grid field of {fields}, got {hue!r}")
    if hue is not None:
        others = [hue] + [f for f in others if f != hue]
    lines = _group(rows, others)
    cmap = _colormap(len(lines))
    fig = Figure(figsize=(6.4, 3.8), layout="constrained")
    ax = fig.add_subplot()
    for c, (key, lrows) in enumerate(lines.items()):
        lrows = sorted(lrows, key=lambda r: r[x])
        xs = np.array([r[x] for r in lrows], dtype=np.float64)
        ys = np.array([r[metric] for r in lrows], dtype=np.float64)
        label = ", ".join(_value_label(f, v) for f, v in zip(others, key)) or None
        if metric == "mean_entropy_bits":
            err = np.array([[r[metric] - r["ci_low"], r["ci_high"] - r[metric]] for r in lrows]).T
            ax.errorbar(xs, ys, yerr=err, color=cmap[c], lw=1.6, marker="o", ms=4, capsize=3,
                        label=label)
        else:
            ax.plot(xs, ys, color=cmap[c], lw=1.6, marker="o", ms=4, label=label)
    ax.set_xlabel(x)
    ax.set_ylabel(f"{metric} at $k = {k}$")
    ax.grid(alpha=0.3)
    if len(lines) > 1 or others:
        ax.legend(fontsize=8)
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
        Draw the links (green) of the ideal disk graph of this radius
        (:func:`infogather_env.consensus.disk_graph`, the engine's).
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
            ii, jj = np.nonzero(np.triu(disk_graph(p, comm_radius), 1))  # the engine's link test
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
