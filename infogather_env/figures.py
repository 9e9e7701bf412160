"""Former home of the plots and the paper's figures; kept so that old imports keep working.

The plotting functions live in :mod:`infogather_env.plots` (pure functions: a log or a summary in,
a Figure out) and the experiment drivers in :mod:`infogather_env.paper` (Fig. 10, 11, 13). This
module re-exports both; the drivers are imported on first use, so importing it loads neither the
sweep nor the baselines.
"""

from __future__ import annotations

from .plots import load_summary, plot_entropy, plot_final, plot_snapshots, plot_sweep

__all__ = [
    "plot_entropy",
    "plot_sweep",
    "plot_final",
    "plot_snapshots",
    "load_summary",
    "fig10",  # noqa: F822 - provided by __getattr__
    "fig11",  # noqa: F822
    "fig13",  # noqa: F822
]

_PAPER = ("fig10", "fig11", "fig13")


def __getattr__(name: str):
    if name in _PAPER:
        from . import paper

        return getattr(paper, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
