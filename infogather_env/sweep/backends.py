"""Monte Carlo sweeps over any grid of Scenario fields: ``infogather sweep`` and :func:`run_sweep`.

A sweep is a grid -- the product of ``grid = {field: values}`` over any Scenario fields (for
instance ``{"comm_radius": [1.5, 4.0], "n_robots": [3, 5]}``; ``rounds`` is shorthand for
``{"n_consensus_rounds": rounds}``) -- times ``runs`` seeded runs of ``steps`` steps; run ``r`` of
every cell resets the env with ``seed + r`` and builds its policy with
``policy(env, seed=seed + r)``. A run is a pure function of what it is given (BLAS on one
thread), so the numbers are the same on every backend and with any number of workers.

**Content-addressed runs.** Each run is identified by :func:`run_key`: the SHA-256 of a
canonical JSON record of everything that determines it -- every field of the Scenario after
overrides (the partition's vertices included), the env options, the policy's identity
(:func:`policy_identity`: a baseline's name and parameters, a checkpoint's content hash), the
seed, the number of steps, the package version and the run-file format. A stored run is reused
only when its file carries that key and its contents validate (shapes, finite values, the seed
in its metadata, the mean entropy consistent with the per-robot entropies); anything else is
run again. ``config.json`` is a record of the last sweep that finished in the directory, not a
guard: sweeps with other parameters may share a directory and reuse each other's runs where
they coincide (more runs, another grid value).

Layout of the output directory ``DIR``::

    DIR/runs/seed{seed}_{key[:16]}.npz   one finished run (EpisodeLog arrays + metadata)
    DIR/runs/seed{seed}_{key[:16]}.claim a run in progress: the pid, host and token of its sweep
    DIR/config.json                      record of the sweep that wrote the summary
    DIR/summary.csv                      one column per grid field, then SUMMARY_COLUMNS, then
                                         METRIC_COLUMNS (+ centralized_gap_bits)
    DIR/sweep.png                        plots.plot_sweep of the summary, faceted by grid field
    DIR/.lock                            the lock around claims and writes

**Concurrency.** Claims and writes happen under a file lock (``filelock``), so sweeps started
together into one directory share the work: each run is done by whoever claims it first, the
others wait for its file. A claim is taken over when its owner is gone: on the same host, when
its process has died (or its pid was reused); from another host, sharing ``DIR`` over a network
file system, when its file has not been touched for ``CLAIM_EXPIRY_S`` (300 s). A sweep touches
its claims every ``CLAIM_HEARTBEAT_S`` (30 s) from a thread, however long its runs take, so a
slow but live sweep keeps them; one stalled longer than the expiry (suspended, cut off from the
share) loses them, and the run may then be done twice -- with the same result, since a run is a
pure function of its key, and each sweep removes only its own claim. Ages are read on the file
system's clock (the mtime of ``DIR/.lock`` just touched), so the hosts' clocks need not agree.
Files are written to a temporary file beside their target and moved into place
(``os.replace``); temporary files of dead processes are removed at the start. A directory (or
anything but a regular file) where a run, claim or result file belongs is refused before any
run starts. A read-only ``DIR`` whose runs are all present still gives its summary (printed,
not rewritten).

**Limits.** A sweep plans every run before it starts one: at most ``MAX_RUNS`` (10,000) runs
(grid cells x runs), ``MAX_JOBS`` (1,024) local workers, seeds ``seed .. seed + runs - 1`` within
an int64. Grid values that give the same Scenario after validation (``1`` and ``1.0`` for a float
field) are one grid value, the first given, in the summary and in ``config.json`` alike.

**Backends.** ``"local"`` runs serially in this process (``jobs == 1``) or in a pool of
``jobs`` spawned processes that exit when their parent dies (each polls its parent's pid), and
that are terminated on an interrupt; ``"ray"`` sends one Ray task per run to a local Ray
instance with ``num_cpus=jobs`` (shut down on an interrupt; a small reaper process stops its
agents if the driver is killed outright) or to the cluster at ``address`` (the sweep's tasks are
cancelled on an interrupt), refused at once if no gRPC server answers there within
``RAY_CONNECT_TIMEOUT_S`` (10 s; :func:`check_ray_address`). The driver writes every file, so a
remote cluster needs no shared file system. The command line turns SIGTERM into the same clean
interrupt as Ctrl-C.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import itertools
import json
import math
import os
import pickle
import signal
import socket
import threading
import time
import uuid
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from ..runner import prepare_out
from ..validation import check_int_in

__all__ = [
    "SUMMARY_COLUMNS",
    "METRIC_COLUMNS",
    "RunSpec",
    "run_sweep",
    "sweep_command",
    "simulate_run",
    "summarize",
    "load_runs",
    "run_path",
    "run_key",
    "policy_identity",
    "scenario_record",
    "parse_grid",
    "check_ray_address",
    "check_path",
]

SUMMARY_COLUMNS = ("step", "mean_entropy_bits", "ci_low", "ci_high")
METRIC_COLUMNS = ("mean_utility_bits", "distance_m", "mean_degree", "never_moved")
CENTRAL_COLUMN = "centralized_gap_bits"
BACKENDS = ("local", "ray")
ENV_OPTIONS = ("reward", "team_reward", "failures")
RUN_FORMAT = 2  # bump when the run file's layout or the meaning of its arrays changes
NEVER_MOVED_FRACTION = 0.01  # a robot "moved" once it travelled 1 % of one step's max distance
_Z95 = 1.96
MAX_INT = 2**63 - 1  # largest int64: seeds and counts beyond it overflow numpy's integers
MAX_RUNS = 10_000  # runs in one sweep (cells x runs): each run's key is hashed before any starts
MAX_JOBS = 1024  # local worker processes (or CPUs of a local Ray instance)
_POLL_S = 0.25
CLAIM_HEARTBEAT_S = 30.0  # a sweep touches its claim files this often while it runs them
CLAIM_EXPIRY_S = 300.0  # another host's claim untouched this long is taken over
RAY_CONNECT_TIMEOUT_S = 10.0  # a Ray address must accept a connection within this
_HOST = socket.gethostname()


# --------------------------------------------------------------------- identities
def _canonical(value):
    """A JSON-able, order-stable form of ``value`` (floats kept exactly by ``repr``)."""
    from ..world import Partition

    if isinstance(value, Partition):
        return {"polygons": [_canonical(p) for p in value.polygons]}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _canonical(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray):
        return [_canonical(v) for v in value.tolist()]
    if isinstance(value, (np.generic,)):
        return _canonical(value.item())
    if isinstance(value, (bool, int, str)) or value is None:
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else repr(value)
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    raise ValueError(f"cannot serialise {type(value).__name__} {value!r} canonically")


def _digest(record) -> str:
    text = json.dumps(_canonical(record), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def scenario_record(scenario) -> dict:
    """Every field of a Scenario as canonical JSON (the partition as its cells' vertices)."""
    return _canonical(scenario)


def policy_identity(factory) -> dict:
    """What identifies a policy factory ``(env, seed=None) -> policy`` in a run's key.

    Parameters
    ----------
    factory : callable
        One of: an object with a ``policy_key`` attribute (a JSON-able value, or a method
        returning one: a baseline's name and parameters, a checkpoint's content hash); a
        ``functools.partial`` (its function's identity, arguments and keywords); a class or a
        module-level function (its import path).

    Returns
    -------
    dict

    Raises
    ------
    ValueError
        For a factory that cannot be identified (a lambda or a local function without
        ``policy_key``): a stored run could not be told from another policy's.
    """
    key = getattr(factory, "policy_key", None)
    if key is not None:
        return {"key": _canonical(key() if callable(key) else key)}
    if isinstance(factory, functools.partial):
        return {"partial": policy_identity(factory.func), "args": _canonical(list(factory.args)),
                "kwargs": _canonical(dict(factory.keywords))}
    qual, mod = getattr(factory, "__qualname__", None), getattr(factory, "__module__", None)
    if not callable(factory) or not qual or not mod or "<" in qual:
        raise ValueError(
            f"policy: must be a factory (env, seed=None) -> policy that can be identified (a class, "
            f"a module-level function, a functools.partial of one, or an object with a "
            f"policy_key attribute), got {factory!r}"
        )
    return {"callable": f"{mod}.{qual}"}


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: everything that determines it, and its key.

    Attributes
    ----------
    scenario : Scenario
        After overrides and the grid point.
    seed, steps : int
    centralized : bool
        Track the exact centralized reference.
    env_options : tuple of (str, value)
        Further ``InfoGatherEnv`` options (``reward``, ``team_reward``, ``failures``).
    policy : callable
        ``(env, seed=None) -> policy``.
    point : tuple of (str, value)
        The grid point (for records and the summary).
    name : str
        The preset's name, or ``"custom"``.
    key : str
        :func:`run_key` of the above.
    """

    scenario: object
    seed: int
    steps: int
    centralized: bool
    env_options: tuple
    policy: Callable
    point: tuple
    name: str
    key: str = ""

    @property
    def stem(self) -> str:
        """File name without suffix: ``seed{seed}_{key[:16]}``."""
        return f"seed{self.seed}_{self.key[:16]}"


def run_key(scenario, seed: int, steps: int, centralized: bool, env_options, policy) -> str:
    """SHA-256 of the canonical record of one run (see the module docstring)."""
    from .. import __version__

    record = {
        "scenario": scenario_record(scenario),
        "env": {"max_cycles": int(steps), "centralized_reference": bool(centralized),
                **dict(env_options)},
        "policy": policy_identity(policy),
        "seed": int(seed),
        "steps": int(steps),
        "version": __version__,
        "format": RUN_FORMAT,
    }
    return _digest(record)


def _spec(scenario, name, seed, steps, centralized, env_options, policy, point) -> RunSpec:
    env_options = tuple(sorted(dict(env_options).items()))
    key = run_key(scenario, seed, steps, centralized, env_options, policy)
    return RunSpec(scenario, int(seed), int(steps), bool(centralized), env_options, policy,
                   tuple(point), name, key)


def run_path(out, spec: RunSpec) -> Path:
    """``out/runs/seed{seed}_{key[:16]}.npz``."""
    return Path(out) / "runs" / f"{spec.stem}.npz"


# --------------------------------------------------------------------- one run
def _simulate(spec: RunSpec) -> dict[str, np.ndarray]:
    from threadpoolctl import threadpool_limits

    from ..env import InfoGatherEnv
    from ..rollout import run_episode

    t0 = time.perf_counter()
    with threadpool_limits(limits=1):
        env = InfoGatherEnv(scenario=spec.scenario, max_cycles=spec.steps,
                            centralized_reference=spec.centralized, **dict(spec.env_options))
        try:
            log = run_episode(env, spec.policy(env, seed=spec.seed), seed=spec.seed)
        finally:
            env.close()
    arrays = log.arrays()
    arrays["mean_entropy_bits"] = log.mean_entropy_bits
    meta = dict(log.meta, scenario=spec.name, steps=spec.steps, seed=spec.seed, run_key=spec.key,
                point=json.dumps(_canonical(dict(spec.point))),
                policy_identity=json.dumps(policy_identity(spec.policy)),
                host=_HOST, pid=os.getpid())
    arrays["meta"] = np.array([f"{k}={v}" for k, v in meta.items()])
    arrays["wall_time_s"] = np.float64(time.perf_counter() - t0)
    return arrays


def _run_spec(spec: RunSpec) -> tuple[RunSpec, dict]:
    """Worker entry point."""
    return spec, _simulate(spec)


def simulate_run(
    scenario,
    overrides: dict | None = None,
    rounds: int | None = None,
    seed: int = 0,
    steps: int = 100,
    policy: Callable | None = None,
    centralized: bool = False,
    env_options: dict | None = None,
) -> dict[str, np.ndarray]:
    """One run of a sweep, as arrays; a pure function of its arguments.

    Parameters
    ----------
    scenario : str or Scenario
        Preset name or Scenario.
    overrides : dict, optional
        Scenario fields applied on top of it.
    rounds : int, optional
        ``n_consensus_rounds`` (shorthand for an override).
    seed : int
        ``env.reset(seed)``, and ``policy(env, seed=seed)``.
    steps : int
        Episode length (``max_cycles``).
    policy : callable
        A policy factory ``(env, seed=None) -> policy`` (e.g. ``baselines.POLICIES[name]``).
    centralized : bool
        Track the exact centralized reference.
    env_options : dict, optional
        ``reward``, ``team_reward``, ``failures``.

    Returns
    -------
    dict of str -> ndarray
        ``entropy_bits`` (steps + 1, n_robots), ``mean_entropy_bits`` (steps + 1,),
        ``positions`` (steps + 1, n_robots, 2), ``rewards`` (steps, n_robots), ``utilities``,
        ``n_neighbors``, ``beta`` (steps + 1, n_robots), ``truth`` (steps + 1, n_cells) int8,
        ``centralized_entropy_bits`` (steps + 1,) when asked, ``meta`` (str array of
        ``key=value``, with ``run_key`` and ``seed``), ``wall_time_s`` () float64.
    """
    from ..scenarios import get

    if policy is None or isinstance(policy, str):
        raise ValueError(f"policy: must be a policy factory (env, seed=None) -> policy, got {policy!r}")
    overrides = dict(overrides or {})
    if rounds is not None:
        overrides["n_consensus_rounds"] = int(rounds)
    sc = get(scenario, **overrides)
    name = scenario if isinstance(scenario, str) else "custom"
    return _simulate(_spec(sc, name, seed, steps, centralized, env_options or {}, policy,
                           sorted(overrides.items())))


# --------------------------------------------------------------------- run files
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


# --------------------------------------------------------------------- claims
def _claim_path(out: Path, spec: RunSpec) -> Path:
    return out / "runs" / f"{spec.stem}.claim"


def _start_time(pid: int) -> str | None:
    """A process's start time in clock ticks since boot (Linux ``/proc``), or None."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat[stat.rindex(")") + 2:].split()[19]


def _fs_now(out: Path) -> float:
    """Now on the clock of ``out``'s file system: the mtime of ``out/.lock``, just touched.

    On a shared (NFS) directory the server sets the times, so claims written by hosts whose
    clocks disagree are aged on one clock.
    """
    lock = out / ".lock"
    try:
        os.utime(lock)
        return lock.stat().st_mtime
    except OSError:
        return time.time()


def _claim_owner(path: Path, now: float) -> dict | None:
    """The live owner of a claim, or None when there is no claim or its owner is gone.

    A claim of this host is stale when its process is gone, or its pid now belongs to a
    younger process (pid reuse). A claim of another host is stale when its file has not been
    touched (the owner's heartbeat) for ``CLAIM_EXPIRY_S`` seconds of ``now``.
    """
    try:
        owner = json.loads(path.read_text())
        pid, host = int(owner["pid"]), str(owner["host"])
        age = now - path.stat().st_mtime
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    if host != _HOST:
        return owner if age <= CLAIM_EXPIRY_S else None
    if pid == os.getpid() or not _pid_alive(pid):
        return None
    if owner.get("start") is not None and _start_time(pid) not in (None, owner["start"]):
        return None
    return owner


def _owns(path: Path, token: str) -> bool:
    """Whether the claim at ``path`` is still the one written with ``token``."""
    try:
        return json.loads(path.read_text()).get("token") == token
    except (OSError, ValueError, AttributeError):
        return False


class _Heartbeat:
    """Touches this process's claim files every ``CLAIM_HEARTBEAT_S`` seconds, in a thread.

    Parameters
    ----------
    token : str
        Written in every claim of this sweep; a claim taken over by another sweep (this one
        was stalled past the expiry) carries another token and is left alone.
    """

    def __init__(self, token: str):
        self.token = token
        self.paths: set[Path] = set()
        self._guard = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, daemon=True, name="claim-heartbeat")
        self._thread.start()

    def add(self, path: Path) -> None:
        with self._guard:
            self.paths.add(path)

    def discard(self, path: Path) -> None:
        with self._guard:
            self.paths.discard(path)

    def _beat(self) -> None:
        while not self._stop.wait(CLAIM_HEARTBEAT_S):
            with self._guard:
                paths = list(self.paths)
            for p in paths:
                if _owns(p, self.token):
                    with contextlib.suppress(OSError):
                        os.utime(p)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


# --------------------------------------------------------------------- summary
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


# --------------------------------------------------------------------- backends
def worker_threads(jobs: int, cores: int | None = None) -> int:
    """Numba threads of each of ``jobs`` worker processes: ``max(1, cores // jobs)``.

    The workers together never run more kernel threads than there are cores (``cores``: the
    process's usable CPUs by default).
    """
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, int(cores) // max(1, int(jobs)))


def _watch_parent(parent: int, threads: int | None = None) -> None:
    """In a worker: ignore SIGINT, exit when the driver is gone, set the kernels' threads.

    SIGINT is the driver's to decide; ``threads`` is :func:`worker_threads`' share of the cores.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if threads is not None:
        import numba

        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))

    def watch():
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(_POLL_S)

    threading.Thread(target=watch, daemon=True, name="watch-parent").start()


def _execute_serial(specs, on_done) -> None:
    for spec in specs:
        on_done(*_run_spec(spec))


def _execute_pool(specs, jobs: int, on_done) -> None:
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    workers = min(jobs, len(specs))
    pool = ctx.Pool(workers, initializer=_watch_parent, initargs=(os.getpid(), worker_threads(workers)))
    try:
        for spec, arrays in pool.imap_unordered(_run_spec, specs):
            on_done(spec, arrays)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


def _descendants(root: int) -> list[tuple[int, str]]:
    """``(pid, start time)`` of every descendant of ``root`` (Linux ``/proc``; else empty)."""
    parents: dict[int, list[tuple[int, str]]] = {}
    for d in Path("/proc").glob("[0-9]*"):
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "
        parents.setdefault(int(fields[1]), []).append((int(d.name), fields[19]))
    out, todo = [], [root]
    while todo:
        for pid, start in parents.get(todo.pop(), []):
            out.append((pid, start))
            todo.append(pid)
    return out


_REAPER = """
import json, os, signal, sys
known = set()
for line in sys.stdin:
    known.update(tuple(p) for p in json.loads(line))
for pid, start in known:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            stat = fh.read()
        if stat[stat.rindex(")") + 2:].split()[19] == start:
            os.kill(pid, signal.SIGKILL)
    except (OSError, ValueError):
        pass
"""


class _Reaper:
    """A process that kills a local Ray instance's processes once this process is gone.

    Ray's own fate sharing stops its workers when the driver dies, but not all of its agents;
    the reaper reads the instance's process ids on a pipe and, at end of file (this process
    exited or was killed), kills those still running (checked by start time).
    """

    def __init__(self):
        import subprocess
        import sys

        self.proc = None
        if Path("/proc/self/stat").exists():
            self.before = {pid for pid, _ in _descendants(os.getpid())}
            self.proc = subprocess.Popen([sys.executable, "-c", _REAPER], stdin=subprocess.PIPE,
                                         start_new_session=True, text=True)
            self.before.add(self.proc.pid)

    @staticmethod
    def _is_ray(pid: int) -> bool:
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
        except OSError:
            return False
        return any(w in cmd for w in (b"ray::", b"raylet", b"gcs_server", b"/ray/"))

    def watch(self) -> None:
        """Send the Ray processes started under this process since the reaper was made."""
        if self.proc is not None:
            pids = [p for p in _descendants(os.getpid())
                    if p[0] not in self.before and self._is_ray(p[0])]
            with contextlib.suppress(OSError):
                self.proc.stdin.write(json.dumps(pids) + "\n")
                self.proc.stdin.flush()

    def close(self) -> None:
        """After ``ray.shutdown``: let the reaper kill any leftover, then reap it."""
        if self.proc is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()
            with contextlib.suppress(Exception):
                self.proc.wait(timeout=30)


def _execute_ray(specs, jobs: int, address: str | None, on_done) -> None:
    import logging

    import ray

    started, reaper = False, None
    if not ray.is_initialized():
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        kwargs = {"include_dashboard": False, "logging_level": logging.ERROR,
                  "log_to_driver": False}
        main = threading.current_thread() is threading.main_thread()
        on_term = signal.getsignal(signal.SIGTERM) if main else None
        reaper = _Reaper() if address is None else None
        if address is None:  # "local": a new instance even if RAY_ADDRESS or `ray start` names one
            ray.init(address="local", num_cpus=jobs, **kwargs)
        else:
            ray.init(address=address, **kwargs)
        started = True
        if callable(on_term):  # Ray's driver aborts on SIGTERM; keep the caller's clean shutdown
            signal.signal(signal.SIGTERM, on_term)
    pending = []
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(_run_spec)
        pending = [remote.remote(s) for s in specs]
        first = True
        while pending:
            if started and reaper is not None and first:
                reaper.watch()  # the instance's processes, agents included, once it is up
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                if started and reaper is not None and first:
                    reaper.watch()
                    first = False
                on_done(*ray.get(ref))
    finally:
        # Ray initialised by the caller: cancel this sweep's tasks; otherwise ray.shutdown()
        # ends this driver's job, and a cluster at ``address`` drops its pending tasks with it
        if not started:
            for ref in pending:  # not force=True: killing a task as it completes can crash Ray
                with contextlib.suppress(Exception):
                    ray.cancel(ref)
        if started:
            ray.shutdown()
            if reaper is not None:
                reaper.close()


# --------------------------------------------------------------------- arguments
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
        c = json.dumps(_canonical(v), sort_keys=True)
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
            f"policy: must be a policy factory (env, seed=None) -> policy (e.g. "
            f"baselines.POLICIES['gradient']; the command line takes names), got {policy!r}"
        )
    policy_identity(policy)  # raises for a factory that cannot be identified
    if workers:
        try:
            pickle.dumps(policy)
        except Exception as err:  # noqa: BLE001 - any pickling failure
            raise ValueError(f"policy: must be picklable to run in workers ({err})") from None


def _cells(scenario, axes, values, overrides) -> tuple[list[tuple], list]:
    """The grid's points and their Scenarios; points whose Scenarios are equal count once.

    Two values that validate to the same field value (``1`` and ``1.0`` for a float field)
    give the same Scenario, hence the same runs: the first point given is kept.
    """
    from ..scenarios import get

    points, scs, seen = [], [], set()
    for combo in itertools.product(*values):
        sc = get(scenario, **overrides, **dict(zip(axes, combo)))  # a ValueError names the field
        ident = _digest(scenario_record(sc))
        if ident not in seen:
            seen.add(ident)
            points.append(combo)
            scs.append(sc)
    return points, scs


def _plan(scenario, grid, runs, steps, jobs, backend, address, policy, seed, overrides,
          centralized, env_options) -> tuple[list[str], list[tuple], list[list[RunSpec]]]:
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
        raise ValueError(f"env_options: unknown option(s) {bad}; choose from {list(ENV_OPTIONS)}")
    axes = list(grid)
    values = [_grid_values(f, grid[f]) for f in axes]
    if math.prod(map(len, values)) * runs > MAX_RUNS:
        raise ValueError(f"runs: {runs} runs x {math.prod(map(len, values))} grid cells is more "
                         f"than {MAX_RUNS} runs in one sweep")
    points, scs = _cells(scenario, axes, values, overrides)
    name = scenario if isinstance(scenario, str) else "custom"
    specs = [[_spec(sc, name, seed + r, steps, centralized, env_options, policy, zip(axes, combo))
              for r in range(runs)] for combo, sc in zip(points, scs)]
    if env_options:
        from ..env import InfoGatherEnv

        InfoGatherEnv(scenario=specs[0][0].scenario, max_cycles=steps, **env_options).close()
    if address is not None:
        check_ray_address(address)
    return axes, points, specs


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


#: HTTP/2's client connection preface and an empty SETTINGS frame (RFC 9113, 3.4 and 6.5)
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


def _parse_ray_address(address, name: str) -> tuple[str, int] | None:
    """``(host, port)`` of ``[ray://]HOST:PORT``, None for ``"auto"`` without ``RAY_ADDRESS``."""
    import re

    if address == "auto":
        address = os.environ.get("RAY_ADDRESS", "auto")
        if address in ("auto", "local", ""):
            return None
    m = re.fullmatch(r"(?:ray://)?(\[[0-9A-Fa-f:.]+\]|[^\s:/\[\]]+):([0-9]{1,5})",
                     address if isinstance(address, str) else "")
    if m is None or not 1 <= int(m.group(2)) <= 65535:
        shown = _short(address) if isinstance(address, str) else address
        raise ValueError(f"{name}: expected HOST:PORT, ray://HOST:PORT or auto (a port in "
                         f"1..65535), got {shown!r}")
    return m.group(1).strip("[]"), int(m.group(2))


def check_ray_address(address, name: str = "address") -> None:
    """Refuse a Ray address where no gRPC server answers within ``RAY_CONNECT_TIMEOUT_S``.

    ``ray.init(address=...)`` retries an address where nothing listens, or where something
    listens that never answers, for many minutes. Here a TCP connection is opened to it (the
    head's GCS port, or the Ray Client port of ``ray://HOST:PORT``) and HTTP/2's connection
    preface sent: a gRPC server answers with its SETTINGS frame (with ``RAY_USE_TLS`` set, the
    connection alone is checked). ``"auto"`` is checked through ``RAY_ADDRESS`` when that
    names an address.

    Parameters
    ----------
    address : str
        ``HOST:PORT``, ``ray://HOST:PORT`` or ``"auto"``.
    name : str
        The argument's name in the error (``--address`` on the command line).

    Raises
    ------
    ValueError
        A malformed address, or one that does not answer as a gRPC server in time.
    """
    parsed = _parse_ray_address(address, name)
    if parsed is None:
        return
    host, port = parsed
    tls = os.environ.get("RAY_USE_TLS", "0").lower() in ("1", "true")
    deadline = time.monotonic() + RAY_CONNECT_TIMEOUT_S
    try:
        with socket.create_connection((host, port), timeout=RAY_CONNECT_TIMEOUT_S) as conn:
            if tls:
                return
            conn.sendall(_H2_PREFACE)
            reply = b""
            while len(reply) < 9:  # a frame header: length (3 bytes), type, flags, stream (4)
                conn.settimeout(max(deadline - time.monotonic(), 1e-3))
                chunk = conn.recv(9 - len(reply))
                if not chunk:
                    break
                reply += chunk
    except OSError as err:
        why = (f"no answer within {RAY_CONNECT_TIMEOUT_S:g} s" if isinstance(err, TimeoutError)
               else err.strerror or str(err))
        raise ValueError(f"{name}: no Ray cluster answers at {host}:{port} ({why}); start one "
                         "(ray start --head) or fix the address") from None
    if len(reply) < 9 or reply[3] != 4:
        raise ValueError(f"{name}: {host}:{port} accepts connections but does not answer as a "
                         "Ray cluster (no gRPC handshake); check the address and port")


# --------------------------------------------------------------------- the sweep
def run_sweep(
    scenario,
    rounds: Sequence[int] | None = None,
    runs: int = 10,
    steps: int = 100,
    out="runs/sweep",
    jobs: int = 1,
    backend: str = "local",
    address: str | None = None,
    policy: Callable | None = None,
    seed: int = 0,
    overrides: dict | None = None,
    progress: bool = True,
    centralized: bool = False,
    *,
    grid: Mapping[str, Sequence] | None = None,
    env_options: dict | None = None,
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
    policy : callable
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
        ``InfoGatherEnv`` options for every run: ``reward``, ``team_reward``, ``failures``.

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
    grid = dict(grid or {})
    if rounds is not None:
        if "n_consensus_rounds" in grid:
            raise ValueError("rounds: give n_consensus_rounds either as rounds or in grid, not both")
        if isinstance(rounds, (str, bytes)) or not isinstance(rounds, Sequence | np.ndarray):
            raise ValueError(f"rounds: must be a sequence of integers, got {rounds!r}")
        grid = {"n_consensus_rounds": list(rounds), **grid}
    overrides = dict(overrides or {})
    if "n_consensus_rounds" in overrides and "n_consensus_rounds" in grid:
        raise ValueError("overrides: n_consensus_rounds is the swept variable; use rounds")
    axes, points, cells = _plan(scenario, grid, runs, steps, jobs, backend, address, policy, seed,
                                overrides, centralized, env_options)
    out = check_path("out", out)
    writable = prepare_out(out, subdirs=("runs",), missing_ok_readonly=True)
    specs = [s for cell in cells for s in cell]
    _check_targets(out, specs)
    curves: dict[str, dict] = {}

    def scan(lock_held: bool) -> list[RunSpec]:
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
                                  "running it again", stacklevel=3)
            todo.append(spec)
        return todo

    if not writable:
        todo = scan(lock_held=False)
        if todo:
            raise ValueError(f"out: {out} is read-only and {len(todo)} of {len(specs)} runs are "
                             "missing; use a writable directory")
        warnings.warn(f"out: {out} is read-only; the summary is not rewritten", stacklevel=2)
    else:
        from filelock import FileLock

        lock = FileLock(str(out / ".lock"))
        with lock:
            _clean_temporaries(out, out / "runs")
            todo = scan(lock_held=True)
        if progress:
            done = len(specs) - len(todo)
            if not todo:
                print(f"all {len(specs)} runs already done in {out}")
            elif done:
                print(f"{done} of {len(specs)} runs already done in {out}; running {len(todo)}")
        if todo:
            _drive(out, lock, todo, curves, jobs, backend, address, progress,
                   total=len(specs), desc=f"sweep {scenario if isinstance(scenario, str) else 'custom'}")

    groups = {point: [curves[s.key] for s in cell] for point, cell in zip(points, cells)}
    rows = summarize(groups, axes)
    if writable:
        _write_results(out, lock, rows, axes, points, cells, scenario, runs, steps, seed, overrides,
                       centralized, env_options, policy)
    return rows


def _drive(out: Path, lock, todo: list[RunSpec], curves: dict, jobs: int, backend: str,
           address: str | None, progress: bool, total: int, desc: str) -> None:
    """Claim, run and store ``todo``; wait for runs other live processes have claimed."""
    from tqdm import tqdm

    remaining = {s.key: s for s in todo}
    mine: set[str] = set()
    heart = _Heartbeat(uuid.uuid4().hex)
    bar = tqdm(total=total, initial=total - len(todo), desc=desc, unit="run", disable=not progress)

    def release(spec: RunSpec) -> None:
        """Under the lock: remove this sweep's claim of ``spec`` (not one taken over since)."""
        claim = _claim_path(out, spec)
        heart.discard(claim)
        if _owns(claim, heart.token):
            with contextlib.suppress(OSError):
                claim.unlink()

    def on_done(spec: RunSpec, arrays: dict) -> None:
        with lock:
            _write_atomic(run_path(out, spec), lambda fh: np.savez_compressed(fh, **arrays))
            release(spec)
        mine.discard(spec.key)
        remaining.pop(spec.key, None)
        tol = NEVER_MOVED_FRACTION * spec.scenario.max_step
        curves[spec.key] = _run_metrics(arrays, tol, spec.centralized)
        bar.set_postfix_str(f"seed={spec.seed} {float(arrays['wall_time_s']):.1f}s")
        bar.update()

    try:
        while remaining:
            claimed, others = [], set()
            with lock:
                now = _fs_now(out)
                for key, spec in list(remaining.items()):
                    owner = _claim_owner(_claim_path(out, spec), now)
                    if owner is not None:
                        others.add(f"{owner.get('pid')}@{owner.get('host')}")
                        continue
                    path = run_path(out, spec)
                    if key not in mine and path.exists():
                        m, _ = _validate(path, spec)
                        if m is not None:  # finished by another sweep meanwhile
                            curves[key] = m
                            del remaining[key]
                            bar.update()
                            continue
                    text = json.dumps({"pid": os.getpid(), "host": _HOST, "time": time.time(),
                                       "start": _start_time(os.getpid()), "token": heart.token})
                    _write_atomic(_claim_path(out, spec), lambda fh, t=text: fh.write(t.encode()))
                    heart.add(_claim_path(out, spec))
                    mine.add(key)
                    claimed.append(spec)
            if claimed:
                if backend == "ray":
                    _execute_ray(claimed, jobs, address, on_done)
                elif jobs == 1 or len(claimed) == 1:
                    _execute_serial(claimed, on_done)
                else:
                    _execute_pool(claimed, jobs, on_done)
            elif remaining:
                bar.set_postfix_str(f"waiting for {len(remaining)} run(s) claimed by "
                                    f"{', '.join(sorted(others))}")
                time.sleep(_POLL_S)
    finally:
        heart.close()
        bar.close()
        if mine:
            with lock:
                for spec in todo:
                    if spec.key in mine:
                        release(spec)


def _write_results(out, lock, rows, axes, points, cells, scenario, runs, steps, seed, overrides,
                   centralized, env_options, policy) -> None:
    """config.json (the record), summary.csv and sweep.png, together under the lock."""
    import io

    from .. import __version__
    from ..plots import plot_sweep

    name = scenario if isinstance(scenario, str) else "custom"
    config = {
        "scenario": name, "grid": {f: [_canonical(p[i]) for p in points] for i, f in enumerate(axes)},
        "runs": runs, "steps": steps, "seed": seed, "overrides": _canonical(overrides),
        "centralized": bool(centralized), "env_options": _canonical(dict(env_options or {})),
        "policy": policy_identity(policy), "version": __version__,
        "cells": [{"point": {f: _canonical(v) for f, v in zip(axes, p)},
                   "seeds": [s.seed for s in cell],
                   "files": [f"runs/{s.stem}.npz" for s in cell],
                   "keys": [s.key for s in cell]} for p, cell in zip(points, cells)],
    }
    fig = plot_sweep(rows, title=f"{name}: {runs} run(s) per cell")
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=120)
    text = json.dumps(config, indent=2, sort_keys=True) + "\n"
    with lock:
        _write_atomic(out / "config.json", lambda fh: fh.write(text.encode()))
        _write_atomic(out / "summary.csv", lambda fh: fh.write(_summary_csv(rows).encode()))
        _write_atomic(out / "sweep.png", lambda fh: fh.write(png.getvalue()))


# --------------------------------------------------------------------- command line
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


def sweep_command(args, policy: Callable) -> int:
    """``infogather sweep SCENARIO --grid F=v1,v2 [--grid ...] --runs R --steps N --out DIR``.

    Parameters
    ----------
    args : argparse.Namespace
        ``scenario``, ``overrides`` (``FIELD=VALUE`` strings), ``grid`` (``FIELD=v1,v2``
        strings), ``rounds`` (comma-separated, or None), ``runs``, ``steps``, ``jobs``,
        ``backend``, ``address``, ``seed``, ``out``, ``centralized``.
    policy : callable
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
        backend=args.backend, address=args.address, policy=policy, seed=args.seed,
        overrides=parse_overrides(args.overrides), progress=True,
        centralized=bool(args.centralized), grid=grid,
    )
    print(_format_table(rows, args.steps))
    print(f"wall time {time.perf_counter() - t0:.1f} s; summary in {Path(args.out) / 'summary.csv'}")
    return 0
