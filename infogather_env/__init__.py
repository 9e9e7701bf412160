"""infogather_env: Julian et al. (IJRR 2012) as a PettingZoo ParallelEnv.

The distributed robotic sensor network of Julian, Angermann, Schwager & Rus, *Distributed
robotic sensor networks: an information-theoretic approach* (IJRR 2012).

>>> from infogather_env import infogather_v0, scenarios, Scenario
>>> penv = infogather_v0.parallel_env(scenario="indoor", max_cycles=200)
"""

from . import infogather_v0, scenarios, world
from .env import InfoGatherEnv, observation_layout
from .gym_view import GYM_IDS  # noqa: F401  (import registers infogather/Indoor-v0 ...)
from .scenarios import Scenario
from .spec import EnvSpec
from .vector_env import InfoGatherVectorEnv

__all__ = [
    "EnvSpec",
    "InfoGatherEnv",
    "InfoGatherVectorEnv",
    "Scenario",
    "infogather_v0",
    "observation_layout",
    "scenarios",
    "world",
    "__version__",
]
__version__ = "0.1.0"
