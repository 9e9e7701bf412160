"""Monte Carlo sweeps over any grid of Scenario fields: ``infogather sweep`` and :func:`run_sweep`.

A sweep is a grid -- the product of ``grid = {field: values}`` over any Scenario fields (for
instance ``{"comm_radius": [1.5, 4.0], "n_robots": [3, 5]}``; ``rounds`` is shorthand for
``{"n_consensus_rounds": rounds}``) -- times ``runs`` seeded runs of ``steps`` steps; run ``r`` of
every cell resets the env with ``seed + r`` and builds its policy with
``policy(env, seed=seed + r)``. A run is a pure function of what it is given (BLAS on one
thread), so the numbers are the same on every backend and with any number of workers.

**Content-addressed runs.** Each run is identified by :func:`run_key`: the SHA-256 of a
canonical JSON record of everything that determines it -- every field of the Scenario after
overrides (the partition's vertices included), the env options (:data:`ENV_OPTIONS`:
``reward``, ``team_reward``, ``failures``; the sweep's ``steps`` and ``centralized`` are
``max_cycles`` and ``centralized_reference``), the policy's identity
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

**Batches.** The seeded runs of one grid cell differ only in their seeds, and world ``k`` of
``vector_env(W).reset(seed=s)`` is the single env reset with seed ``s + k``: runs of one cell
with consecutive seeds are stepped together as the worlds of one vector env (:mod:`.runs`),
each world with its own policy ``policy(env, seed=seed + r)``. A batched run's key and arrays
are the single run's, so sweep directories of single runs stay valid. A batch claims each of
its runs and writes each run's file when it finishes; a job of a backend is a batch (at most
``ceil(runs / workers)`` runs, so every worker gets one -- ``jobs`` workers, or on Ray the
cluster's CPUs if more -- and at most ``runs.MAX_BATCH`` worlds).

**Backends.** ``"local"`` runs serially in this process (``jobs == 1``) or in a pool of
``jobs`` spawned processes that exit when their parent dies (each polls its parent's pid), and
that are terminated on an interrupt; ``"ray"`` sends one Ray task per batch to a local Ray
instance with ``num_cpus=jobs`` (shut down on an interrupt; a small reaper process stops its
agents if the driver is killed outright) or to the cluster at ``address`` (the sweep's tasks are
cancelled on an interrupt), refused at once if no gRPC server answers there within
``RAY_CONNECT_TIMEOUT_S`` (10 s; :func:`check_ray_address`). The driver writes every file, so a
remote cluster needs no shared file system. The command line turns SIGTERM into the same clean
interrupt as Ctrl-C.

The package's modules: :mod:`.keys` (run specs and keys), :mod:`.runs` (batches through the
vector env), :mod:`.store` (run files, the record), :mod:`.claims` (claims and the heartbeat),
:mod:`.backends` (local processes, Ray), :mod:`.summary`, :mod:`.grid` (grid parsing and
planning), :mod:`.driver` (:func:`run_sweep`), :mod:`.cli` (``infogather sweep``).
"""

from .backends import BACKENDS, RAY_CONNECT_TIMEOUT_S, check_ray_address, worker_threads
from .claims import CLAIM_EXPIRY_S, CLAIM_HEARTBEAT_S
from .cli import sweep_command
from .driver import run_sweep
from .grid import MAX_INT, MAX_JOBS, MAX_RUNS, parse_grid
from .keys import ENV_OPTIONS, RUN_FORMAT, RunSpec, policy_identity, run_key, run_path, scenario_record
from .runs import MAX_BATCH, simulate_batch, simulate_run
from .store import check_path
from .summary import METRIC_COLUMNS, NEVER_MOVED_FRACTION, SUMMARY_COLUMNS, load_runs, summarize

__all__ = [
    "SUMMARY_COLUMNS",
    "METRIC_COLUMNS",
    "RunSpec",
    "run_sweep",
    "sweep_command",
    "simulate_run",
    "simulate_batch",
    "summarize",
    "load_runs",
    "run_path",
    "run_key",
    "policy_identity",
    "scenario_record",
    "parse_grid",
    "check_ray_address",
    "check_path",
    "worker_threads",
    "ENV_OPTIONS",
    "RUN_FORMAT",
    "BACKENDS",
    "MAX_INT",
    "MAX_RUNS",
    "MAX_JOBS",
    "MAX_BATCH",
    "NEVER_MOVED_FRACTION",
    "CLAIM_EXPIRY_S",
    "CLAIM_HEARTBEAT_S",
    "RAY_CONNECT_TIMEOUT_S",
]
