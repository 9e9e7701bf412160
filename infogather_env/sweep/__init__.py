"""Monte Carlo sweeps over any grid of Scenario fields (see :mod:`.backends` while it is split)."""

from .backends import *  # noqa: F403
from .backends import __all__  # noqa: F401
