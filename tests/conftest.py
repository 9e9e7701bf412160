"""Shared test set-up: headless rendering and small, fast environments."""

import os

# headless: set before anything imports pygame or matplotlib
os.environ["SDL_VIDEODRIVER"] = "dummy"
os.environ["MPLBACKEND"] = "Agg"

import pytest  # noqa: E402

#: sample sizes small enough for fast tests (the presets use n_x = n_y = 500)
SMALL = {"n_state_samples": 64, "n_obs_samples": 64}


@pytest.fixture
def make_env():
    """Factory ``make_env(scenario="indoor", **kwargs)`` of parallel envs with small samples.

    Keyword arguments override the small defaults; every env made is closed after the test.
    """
    from infogather_env import infogather_v0

    made = []

    def factory(scenario="indoor", **kwargs):
        kw = {**SMALL, **kwargs}
        env = infogather_v0.parallel_env(scenario=scenario, **kw)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()
