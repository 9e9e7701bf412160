"""infogather_env: the distributed robotic sensor network of Julian et al. (IJRR 2012) as a
PettingZoo ParallelEnv.

>>> from infogather_env import infogather_v0, scenarios, Scenario
>>> penv = infogather_v0.parallel_env(scenario="indoor", max_cycles=200)
"""

from . import scenarios, world
from .scenarios import Scenario

__all__ = ["Scenario", "scenarios", "world", "__version__"]
__version__ = "0.1.0"
