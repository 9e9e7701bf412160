"""The suite's shared sizes: Scenario overrides that keep a test fast (the presets use n_x = n_y = 500).

A test whose assertion holds for any sample size takes one of these; a test whose assertion depends
on its size (a statistical claim, a bound, a hand-worked world) keeps its own, named for what it is.
The sizes are read-only mappings: spread them (``**TINY``, ``{**TINY, "n_robots": 3}``).
"""

from types import MappingProxyType

#: the fewest samples that still take every code path: property tests over hundreds of inputs
MINIMAL = MappingProxyType({"n_state_samples": 16, "n_obs_samples": 16})
#: adapters, training loops and refusals: shapes and plumbing, a few episodes
TINY = MappingProxyType({"n_state_samples": 32, "n_obs_samples": 32})
#: env timelines against their oracles, API checks, sweeps (``make_env``'s default in conftest.py)
SMALL = MappingProxyType({"n_state_samples": 64, "n_obs_samples": 64})
#: six steps at the tiny size: episodes that end inside a short rollout or training run
SHORT = MappingProxyType({**TINY, "max_cycles": 6})


def cli_args(overrides):
    """The command line's ``--set field=value`` arguments for a dict of Scenario overrides.

    Parameters
    ----------
    overrides : dict
        Scenario field -> value, e.g. ``TINY``.

    Returns
    -------
    list of str
        ``["--set", "n_state_samples=32", "--set", "n_obs_samples=32"]`` for ``TINY``.
    """
    return [arg for field, value in overrides.items() for arg in ("--set", f"{field}={value}")]
