"""Thread CPU time of a call, and its split into the phases of a step by a profiler hook.

Every benchmark times calls with the CPU clock of the calling thread (``time.thread_time``),
which stays meaningful when other processes share the cores. Where a step is split into its
phases (the inference, the swarm scaling's parts, the physics of robots in contact), the step
runs once under :mod:`cProfile` with that clock, and each phase is the time spent inside the
package's public functions that make it (:data:`SPLIT_PARTS`), found in the profile by their
code objects. Nothing is replaced or wrapped: the functions run as they always do, so a phase
keeps its name and its functions wherever a module moves them. The profiler adds a little time
to every Python call, so Python-heavy phases come out slightly larger than they run unprofiled;
rates are therefore always taken from unprofiled calls.
"""

from __future__ import annotations

import contextlib
import cProfile
import importlib
import inspect
import os
import pstats
import time
from collections.abc import Callable, Iterable
from types import MappingProxyType

import numpy as np

__all__ = ["SPLIT_PARTS", "INFERENCE_PARTS", "median_thread_time", "profile_call", "phase_seconds",
           "was_called", "load_average"]

#: the step's parts: name -> the public functions (``"module:qualified name"`` in
#: ``infogather_env``) whose calls make it; a call made directly from another listed function
#: counts for the caller's part only
SPLIT_PARTS = MappingProxyType({
    "consensus": tuple(f"consensus:{f}" for f in (
        "disk_graphs", "block_adjacency", "world_weights", "apply_world_weights",
        "apply_world_weights_unchecked", "sparse_weights",
        "apply_sparse_weights")),
    "prepare": ("information:prepare",),
    "reward": ("information:evaluate",),
    "samples": ("belief:observation_samples", "sensors:read"),
    "sir": ("belief:observed_sir_update",),
    "physics": ("batched_physics:BatchedPhysics.step",),
})

#: the parts that make the inference step: observation and its likelihood, observed and
#: sampled consensus, SIR, the observation samples and the utility field (eq. 11-12, 15-21)
INFERENCE_PARTS = ("consensus", "prepare", "samples", "sir")


def median_thread_time(fn: Callable[[], object], repeats: int) -> float:
    """Median over ``repeats`` calls of ``fn()`` of the calling thread's CPU seconds."""
    times = []
    for _ in range(repeats):
        t0 = time.thread_time()
        fn()
        times.append(time.thread_time() - t0)
    return float(np.median(times))


def profile_call(fn: Callable[[], object]) -> pstats.Stats:
    """Run ``fn()`` once under :mod:`cProfile` with the thread's CPU clock; its statistics."""
    profile = cProfile.Profile(time.thread_time)
    profile.enable()
    try:
        fn()
    finally:
        profile.disable()
    return pstats.Stats(profile)


def _function(name: str):
    """The function named ``"module:qualified name"`` inside ``infogather_env``."""
    module, _, qualname = name.partition(":")
    obj = importlib.import_module(f"infogather_env.{module}")
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def _keys(names: Iterable[str]) -> set:
    """The profile keys ``(file, first line, name)`` of the functions ``names``."""
    codes = (inspect.unwrap(_function(n)).__code__ for n in names)
    return {(c.co_filename, c.co_firstlineno, c.co_name) for c in codes}


def phase_seconds(stats: pstats.Stats, parts=SPLIT_PARTS) -> dict[str, float]:
    """CPU seconds per part of ``parts`` in a profile, and ``"other"`` (the rest of its total).

    A part's time is the cumulative time of its functions' calls, except calls made directly
    from a function of any part (they count for that caller's part), so no time is counted
    twice when a listed function calls another. (A listed function reached from another only
    through an unlisted one would be counted in both: no two parts' functions nest so.)

    Parameters
    ----------
    stats : pstats.Stats
        From :func:`profile_call`.
    parts : mapping of str -> sequence of str
        Part name -> ``"module:qualified name"`` of its functions (default :data:`SPLIT_PARTS`).
    """
    keys = {part: _keys(names) for part, names in parts.items()}
    listed = set().union(*keys.values())
    out = {}
    for part, own in keys.items():
        out[part] = sum(ct for key in own if key in stats.stats
                        for caller, (_, _, _, ct) in stats.stats[key][4].items() if caller not in listed)
    out["other"] = stats.total_tt - sum(out.values())
    return out


def was_called(stats: pstats.Stats, names: Iterable[str]) -> bool:
    """Whether any of the functions ``names`` (``"module:qualified name"``) ran in the profile."""
    return any(key in stats.stats for key in _keys(names))


def load_average(prefix: str = "") -> list[str]:
    """``[prefix + "load average a, b, c"]``, or ``[]`` where the system has none (not Unix)."""
    with contextlib.suppress(OSError, AttributeError):
        return [prefix + "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())]
    return []
