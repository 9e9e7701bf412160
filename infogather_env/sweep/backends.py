"""Where the batches of a sweep run: this process, a pool of local processes, or Ray.

A job is a batch: runs of one grid cell with consecutive seeds, stepped together as the worlds
of one vector env (:func:`.runs.simulate_batch`). ``"local"`` runs them serially in this
process (``jobs == 1``) or in a pool of ``jobs`` spawned processes that exit when their parent
dies (each polls its parent's pid) and are terminated on an interrupt; ``"ray"`` sends one Ray
task per batch to a local Ray instance with ``num_cpus=jobs`` (shut down on an interrupt; a
small reaper process stops its agents if the driver is killed outright) or to the cluster at
``address`` (the sweep's tasks are cancelled on an interrupt), refused at once if no gRPC server
answers there within :data:`RAY_CONNECT_TIMEOUT_S` (:func:`check_ray_address`). The driver
writes every file, so a remote cluster needs no shared file system.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import threading
import time
from pathlib import Path

from . import runs
from .store import _short

__all__ = ["BACKENDS", "check_ray_address", "worker_threads"]

BACKENDS = ("local", "ray")
RAY_CONNECT_TIMEOUT_S = 10.0  # a Ray address must accept a connection within this
_POLL_S = 0.25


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


def _run_batch(batch: list) -> tuple[list, list[dict]]:
    """Worker entry point: a batch of run specs and their run files' arrays."""
    return batch, runs.simulate_batch(batch)


def _execute_serial(batches, on_done) -> None:
    for batch in batches:
        on_done(*_run_batch(batch))


def _execute_pool(batches, jobs: int, on_done) -> None:
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    workers = min(jobs, len(batches))
    pool = ctx.Pool(workers, initializer=_watch_parent, initargs=(os.getpid(), worker_threads(workers)))
    try:
        for batch, arrays in pool.imap_unordered(_run_batch, batches):
            on_done(batch, arrays)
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


def _execute_ray(batches, jobs: int, address: str | None, on_done) -> None:
    import logging

    import ray

    started, reaper = False, None
    if not ray.is_initialized():
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        init_kwargs = {"include_dashboard": False, "logging_level": logging.ERROR,
                       "log_to_driver": False}
        main = threading.current_thread() is threading.main_thread()
        on_term = signal.getsignal(signal.SIGTERM) if main else None
        reaper = _Reaper() if address is None else None
        if address is None:  # "local": a new instance even if RAY_ADDRESS or `ray start` names one
            ray.init(address="local", num_cpus=jobs, **init_kwargs)
        else:
            ray.init(address=address, **init_kwargs)
        started = True
        if callable(on_term):  # Ray's driver aborts on SIGTERM; keep the caller's clean shutdown
            signal.signal(signal.SIGTERM, on_term)
    # a cluster's CPUs, not only --jobs, say how many batches the runs are cut into
    cpus = int(ray.cluster_resources().get("CPU", jobs))
    batches = runs.batches([s for batch in batches for s in batch], max(jobs, cpus))
    pending = []
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(_run_batch)
        pending = [remote.remote(b) for b in batches]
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




def execute(batches: list[list], jobs: int, backend: str, address: str | None, on_done) -> None:
    """Run ``batches`` on ``backend``; ``on_done(batch, arrays)`` in this process for each."""
    if backend == "ray":
        _execute_ray(batches, jobs, address, on_done)
    elif jobs == 1 or len(batches) == 1:
        _execute_serial(batches, on_done)
    else:
        _execute_pool(batches, jobs, on_done)
