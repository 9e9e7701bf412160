"""Former home of the plots and the paper's figures; kept so that old imports keep working.

The plotting functions live in :mod:`infogather_env.plots` (pure functions: a log or a summary in,
a Figure out) and the experiment drivers in :mod:`infogather_env.paper` (Fig. 10, 11, 13). This
module re-exports both, every name of ``plots.__all__`` and the drivers; the drivers are imported
on first use, so importing it loads neither the sweep nor the baselines.
"""

from __future__ import annotations

from . import plots

_PAPER = ("fig10", "fig11", "fig13")

__all__ = [*plots.__all__, *_PAPER]


def __getattr__(name: str):
    if name in _PAPER:
        from . import paper

        return getattr(paper, name)
    if name in plots.__all__:
        return getattr(plots, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
