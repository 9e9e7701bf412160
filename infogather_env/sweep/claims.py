"""Claims of a sweep directory: who runs which run, and when a claim is stale.

``DIR/runs/seed{seed}_{key[:16]}.claim`` marks a run in progress: the pid, host, start time and
token of its sweep, written under the directory's lock (``DIR/.lock``, ``filelock``). A claim is
taken over when its owner is gone: on the same host, when its process has died (or its pid was
reused); from another host, when its file has not been touched for :data:`CLAIM_EXPIRY_S`. A
sweep touches its claims every :data:`CLAIM_HEARTBEAT_S` from a thread (:class:`_Heartbeat`).
Ages are read on the file system's clock (:func:`_fs_now`). A batch of runs claims each of
its runs.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
import time
from pathlib import Path

from .store import _pid_alive, _write_atomic

CLAIM_HEARTBEAT_S = 30.0  # a sweep touches its claim files this often while it runs them
CLAIM_EXPIRY_S = 300.0  # another host's claim untouched this long is taken over
_HOST = socket.gethostname()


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




def _write_claim(path: Path, token: str) -> None:
    """Under the lock: claim a run for this process (its pid, host, start time and ``token``)."""
    text = json.dumps({"pid": os.getpid(), "host": _HOST, "time": time.time(),
                       "start": _start_time(os.getpid()), "token": token})
    _write_atomic(path, lambda fh: fh.write(text.encode()))
