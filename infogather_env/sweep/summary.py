"""The summary of a sweep: per-run metric curves, their means and intervals, ``summary.csv``.

:func:`summarize` turns every run's curves (:func:`_run_metrics`) into one row per grid cell and
step: ``mean_entropy_bits`` with its 95 % confidence interval over the runs, then the means of
:data:`METRIC_COLUMNS` (and ``centralized_gap_bits`` with the centralized reference).
:func:`load_runs` reads the runs the last finished sweep in a directory recorded.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

__all__ = ["SUMMARY_COLUMNS", "METRIC_COLUMNS", "summarize", "load_runs"]

SUMMARY_COLUMNS = ("step", "mean_entropy_bits", "ci_low", "ci_high")
METRIC_COLUMNS = ("mean_utility_bits", "distance_m", "mean_degree", "never_moved")
CENTRAL_COLUMN = "centralized_gap_bits"
NEVER_MOVED_FRACTION = 0.01  # a robot "moved" once it travelled 1 % of one step's max distance
_Z95 = 1.96


def _run_metrics(arrays: Mapping, move_tol: float, centralized: bool) -> dict[str, np.ndarray]:
    """Per-step curves of one run, each (steps + 1,): the summary's metrics before averaging."""
    pos = np.asarray(arrays["positions"], dtype=np.float64)
    step_len = np.nan_to_num(np.linalg.norm(np.diff(pos, axis=0), axis=-1))  # dead robots: 0
    travelled = np.concatenate([np.zeros((1, pos.shape[1])), np.cumsum(step_len, axis=0)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a step where every robot failed
        out = {
            "mean_entropy_bits": np.asarray(arrays["mean_entropy_bits"], dtype=np.float64),
            "mean_utility_bits": np.nanmean(np.asarray(arrays["utilities"], dtype=np.float64), axis=1),
            "distance_m": travelled.mean(axis=1),
            "mean_degree": np.nanmean(np.asarray(arrays["n_neighbors"], dtype=np.float64), axis=1),
            "never_moved": (travelled <= move_tol).sum(axis=1).astype(np.float64),
        }
    if centralized:
        out[CENTRAL_COLUMN] = out["mean_entropy_bits"] - np.asarray(
            arrays["centralized_entropy_bits"], dtype=np.float64)
    return out


def summarize(curves: Mapping[tuple, Sequence[Mapping[str, np.ndarray]]],
              fields: Sequence[str] = ()) -> list[dict]:
    """Means over runs per grid cell and step, with the entropy's 95 % confidence interval.

    Parameters
    ----------
    curves : dict of tuple -> list of dict of str -> (steps + 1,) float
        Per grid cell (its values of ``fields``, in order), every run's metric curves: at
        least ``mean_entropy_bits``; the others of ``METRIC_COLUMNS`` (and
        ``centralized_gap_bits``) when present. For backward compatibility a cell may also map
        to a ``(runs, steps + 1)`` array of mean entropies, and a key may be a bare value when
        ``fields`` has one name.
    fields : sequence of str
        The grid fields (default: ``("n_consensus_rounds",)`` for bare integer keys, else none).

    Returns
    -------
    list of dict
        One row per ``(cell, step)``, cells in the given order: the grid values, ``step``,
        ``mean_entropy_bits`` with ``ci_low/ci_high = mean -/+ 1.96 std / sqrt(runs)``
        (``ddof=1``; the mean when runs == 1), then the other metrics' means over runs.
    """
    fields = list(fields)
    rows = []
    for cell, runs in curves.items():
        if not isinstance(cell, tuple):
            cell = (cell,)
            if not fields:
                fields = ["n_consensus_rounds"]
        if isinstance(runs, np.ndarray) or (runs and not isinstance(runs[0], Mapping)):
            runs = [{"mean_entropy_bits": np.asarray(c)} for c in np.atleast_2d(runs)]
        m = np.stack([np.asarray(r["mean_entropy_bits"], dtype=np.float64) for r in runs])
        mean = m.mean(axis=0)
        half = (_Z95 * m.std(axis=0, ddof=1) / math.sqrt(len(runs)) if len(runs) > 1
                else np.zeros_like(mean))
        extra = {c: np.mean([r[c] for r in runs], axis=0) for c in (*METRIC_COLUMNS, CENTRAL_COLUMN)
                 if c in runs[0]}
        for k in range(m.shape[1]):
            row = {f: _plain(v) for f, v in zip(fields, cell)}
            row.update(step=k, mean_entropy_bits=float(mean[k]), ci_low=float(mean[k] - half[k]),
                       ci_high=float(mean[k] + half[k]))
            row.update({c: float(v[k]) for c, v in extra.items()})
            rows.append(row)
    return rows


def _plain(v):
    """Grid values as plain Python (tuples for sequences)."""
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, list):
        return tuple(_plain(x) for x in v)
    return v


def _cell_text(v) -> str:
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _summary_csv(rows: list[dict]) -> str:
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = list(rows[0])
    w.writerow(cols)
    for r in rows:
        w.writerow([_cell_text(r[c]) for c in cols])
    return buf.getvalue()


def _recorded_cells(path: Path) -> list[dict]:
    """``config.json``'s ``cells``: each a dict with ``point`` (dict), ``seeds`` and ``files``.

    ``ValueError`` naming the file and the field for a record that is not JSON or lacks one.
    """
    try:
        config = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise ValueError(f"sweep: {str(path)!r} is not a readable JSON record ({err})") from None
    cells = config.get("cells") if isinstance(config, dict) else None
    if not isinstance(cells, list):
        raise ValueError(f"sweep: {str(path)!r}, cells: must be a list, got {cells!r}")
    kinds = {"point": dict, "seeds": list, "files": list}
    for i, cell in enumerate(cells):
        bad = [k for k, kind in kinds.items()
               if not isinstance(cell, dict) or not isinstance(cell.get(k), kind)]
        if bad or len(cell["seeds"]) != len(cell["files"]):
            field = bad[0] if bad else "files"
            raise ValueError(f"sweep: {str(path)!r}, cells[{i}].{field}: needs point (an "
                             f"object), seeds and files (lists of one length), got {cell!r}")
    return cells


def load_runs(out, rounds: Sequence | None = None, seeds: Sequence[int] | None = None):
    """The runs of the sweep recorded in ``out/config.json``, as EpisodeLogs.

    Parameters
    ----------
    out : str or Path
        The sweep's directory.
    rounds : sequence, optional
        A subset of the cells by their grid value (for a one-field grid) or value tuple.
    seeds : sequence of int, optional
        A subset of the seeds.

    Returns
    -------
    dict
        Per cell, the runs in seed order. A cell's key is its value for a one-field grid (e.g.
        ``n_pi``), the tuple of its values otherwise (``()`` for no grid).
    """
    from ..rollout import EpisodeLog

    out = Path(out)
    logs = {}
    for cell in _recorded_cells(out / "config.json"):
        values = tuple(_plain(v) for v in cell["point"].values())
        key = values[0] if len(values) == 1 else values
        if rounds is not None and key not in list(rounds):
            continue
        logs[key] = [EpisodeLog.load(out / f) for s, f in zip(cell["seeds"], cell["files"])
                     if seeds is None or s in list(seeds)]
    return logs
