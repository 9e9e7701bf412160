"""Single-threaded BLAS and the numba threads of the inference kernels.

The per-robot matrix products are small (``n_x x n_w V`` by ``n_w V x n_y``); a multi-threaded
BLAS gains nothing on them and, when several rollouts share the cores, its spinning threads
slow everything down. ``single_threaded()`` limits BLAS to one thread for the duration of a
``with`` block (threadpoolctl), leaving the caller's setting untouched outside it.

The compiled kernels are parallel over robots or worlds instead; ``kernel_threads(threads)``
runs them on an env's number of numba threads inside a ``with`` block and restores the calling
thread's setting after it (numba's setting is per thread), so envs with different settings can
share a process.
"""

from __future__ import annotations

import contextlib

import numpy as np

__all__ = ["single_threaded", "check_threads", "kernel_threads"]

_controller = None


def single_threaded():
    """Context manager: BLAS on one thread inside the block."""
    global _controller
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:  # pragma: no cover - threadpoolctl is a declared dependency
        return contextlib.nullcontext()
    if _controller is None:
        _controller = ThreadpoolController()
    return _controller.limit(limits=1, user_api="blas")


def check_threads(threads) -> int | None:
    """Validate an env's ``threads``: None (every numba thread) or an integer in [1, available].

    Raises
    ------
    ValueError
        Naming ``threads``, for a non-integer, a value below 1 or above
        ``numba.config.NUMBA_NUM_THREADS`` (which honours the ``NUMBA_NUM_THREADS`` variable).
    """
    if threads is None:
        return None
    import numba

    most = numba.config.NUMBA_NUM_THREADS
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or not 1 <= threads <= most:
        raise ValueError(f"threads: must be None or an integer in [1, {most}] (NUMBA_NUM_THREADS), "
                         f"got {threads!r}")
    return int(threads)


@contextlib.contextmanager
def kernel_threads(threads: int | None):
    """Context manager: numba's parallel kernels on ``threads`` threads in the block.

    ``None`` keeps the calling thread's setting: every core (``NUMBA_NUM_THREADS``) unless the
    process chose fewer with ``numba.set_num_threads`` (as a sweep's worker processes do, so that
    ``jobs`` workers share the cores without oversubscribing them).
    """
    if threads is None:
        yield
        return
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        yield
    finally:
        numba.set_num_threads(before)
