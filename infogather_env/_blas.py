"""Single-threaded BLAS for the inference kernels.

The per-robot matrix products are small (``n_x x n_w V`` by ``n_w V x n_y``); a multi-threaded
BLAS gains nothing on them and, when several rollouts share the cores, its spinning threads
slow everything down. ``single_threaded()`` limits BLAS to one thread for the duration of a
``with`` block (threadpoolctl), leaving the caller's setting untouched outside it.
"""

from __future__ import annotations

import contextlib

__all__ = ["single_threaded"]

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
