"""The files of a sweep directory: run files, validation, paths, and the record of a finished sweep.

``DIR/runs/seed{seed}_{key[:16]}.npz`` holds one finished run (the ``EpisodeLog`` arrays and
metadata). A stored run is reused only when its file carries the run's key and its contents
validate (shapes, finite values, the seed in its metadata, the mean entropy consistent with the
per-robot entropies). Files are written to a temporary file beside their target and moved into
place (``os.replace``). :func:`_write_results` writes ``config.json`` (the record of the sweep),
``summary.csv`` and ``sweep.png`` together.
"""

from __future__ import annotations

import contextlib
import json
import os
import uuid
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ..serialize import canonical
from .keys import RunSpec, _claim_path, policy_identity, run_path
from .summary import NEVER_MOVED_FRACTION, _run_metrics, _summary_csv

__all__ = ["check_path"]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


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


def _clean_temporaries(*dirs: Path) -> None:
    """Remove temporary files left by dead processes of this host (``.NAME.PID.HEX.tmp``)."""
    for d in dirs:
        for tmp in d.glob(".*.tmp"):
            parts = tmp.name[: -len(".tmp")].rsplit(".", 2)
            try:
                pid = int(parts[1])
            except (IndexError, ValueError):
                pid = -1
            if pid == os.getpid() or pid <= 0 or not _pid_alive(pid):
                with contextlib.suppress(OSError):
                    tmp.unlink()


def _validate(path: Path, spec: RunSpec) -> tuple[dict | None, str]:
    """The run's metric curves if ``path`` is a valid run of ``spec``, else (None, why)."""
    steps, n = spec.steps, spec.scenario.n_robots
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except Exception as err:  # noqa: BLE001 - any unreadable file is redone
        return None, f"unreadable ({type(err).__name__})"
    try:
        meta = dict(s.split("=", 1) for s in arrays["meta"].tolist())
    except (KeyError, ValueError):
        return None, "no metadata"
    if meta.get("run_key") != spec.key:
        return None, "it belongs to another run (its key differs)"
    if meta.get("seed") != str(spec.seed):
        return None, f"its seed is {meta.get('seed')}, not {spec.seed}"
    shapes = {"entropy_bits": (steps + 1, n), "mean_entropy_bits": (steps + 1,),
              "positions": (steps + 1, n, 2), "utilities": (steps + 1, n),
              "n_neighbors": (steps + 1, n)}
    if spec.centralized:
        shapes["centralized_entropy_bits"] = (steps + 1,)
    for k, shape in shapes.items():
        if k not in arrays or arrays[k].shape != shape:
            return None, f"{k} has shape {arrays[k].shape if k in arrays else None}, not {shape}"
    alive = np.isfinite(arrays["positions"]).all(axis=-1)
    ent, mean = arrays["entropy_bits"], arrays["mean_entropy_bits"]
    if not np.isfinite(mean).all() or not np.isfinite(ent[alive]).all() or not alive[0].all():
        return None, "its entropies are not finite"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        if not np.allclose(np.nanmean(ent, axis=1), mean, rtol=1e-12, atol=1e-9):
            return None, "its mean entropy does not match its robots' entropies"
    if spec.centralized and not np.isfinite(arrays["centralized_entropy_bits"]).all():
        return None, "its centralized entropies are not finite"
    tol = NEVER_MOVED_FRACTION * spec.scenario.max_step
    return _run_metrics(arrays, tol, spec.centralized), ""



def _short(path) -> str:
    text = str(path)
    return text if len(text) <= 80 else f"{text[:40]}...{text[-30:]} ({len(text)} characters)"


def check_path(name: str, path) -> Path:
    """``path`` as a Path, or a ValueError naming ``name`` for a path the OS would refuse.

    A component longer than the file system's ``NAME_MAX`` or a whole path longer than its
    ``PATH_MAX`` (read at the nearest existing ancestor) is refused before anything is created.
    """
    path = Path(path)
    absolute = path.absolute()
    anchor = next((a for a in (absolute, *absolute.parents) if os.path.exists(a)), Path("/"))
    try:
        name_max, path_max = os.pathconf(anchor, "PC_NAME_MAX"), os.pathconf(anchor, "PC_PATH_MAX")
    except (OSError, ValueError):
        name_max, path_max = 255, 4096
    longest = max((len(os.fsencode(p)) for p in absolute.parts), default=0)
    if longest > name_max or len(os.fsencode(absolute)) >= path_max:
        raise ValueError(f"{name}: {_short(path)} is too long for the file system (names of at "
                         f"most {name_max} bytes, paths under {path_max})")
    try:
        path.exists()
    except OSError as err:
        raise ValueError(f"{name}: {_short(path)}: {err.strerror or type(err).__name__}") from None
    return path


def _check_targets(out: Path, specs: Sequence[RunSpec]) -> None:
    """Refuse a directory (or anything but a regular file) where the sweep reads or writes one."""
    names = [".lock", "config.json", "summary.csv", "sweep.png"]
    paths = [out / n for n in names] + [p for s in specs for p in (run_path(out, s),
                                                                  _claim_path(out, s))]
    for p in paths:
        if p.exists() and not p.is_file():
            what = "a directory" if p.is_dir() else "not a regular file"
            raise ValueError(f"out: {_short(p)} is {what}, where the sweep keeps a file; "
                             "remove it")


def _write_results(out: Path, lock, rows, axes, points, cells, record: dict) -> None:
    """config.json (the record of the sweep), summary.csv and sweep.png, together under the lock."""
    import io

    from .. import __version__
    from ..plots import plot_sweep

    name = record["scenario"] if isinstance(record["scenario"], str) else "custom"
    config = {
        "scenario": name, "grid": {f: [canonical(p[i]) for p in points] for i, f in enumerate(axes)},
        "runs": record["runs"], "steps": record["steps"], "seed": record["seed"],
        "overrides": canonical(record["overrides"]), "centralized": bool(record["centralized"]),
        "env_options": canonical(dict(record["env_options"] or {})),
        "policy": policy_identity(record["policy"]), "version": __version__,
        "cells": [{"point": {f: canonical(v) for f, v in zip(axes, p)},
                   "seeds": [s.seed for s in cell],
                   "files": [f"runs/{s.stem}.npz" for s in cell],
                   "keys": [s.key for s in cell]} for p, cell in zip(points, cells)],
    }
    fig = plot_sweep(rows, title=f"{name}: {record['runs']} run(s) per cell")
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=120)
    text = json.dumps(config, indent=2, sort_keys=True) + "\n"
    with lock:
        _write_atomic(out / "config.json", lambda fh: fh.write(text.encode()))
        _write_atomic(out / "summary.csv", lambda fh: fh.write(_summary_csv(rows).encode()))
        _write_atomic(out / "sweep.png", lambda fh: fh.write(png.getvalue()))
