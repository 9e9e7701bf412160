"""The paper's claims at a small size (indoor, n_x = n_y = 200, 100 steps, a few seeds).

- Fig. 13 / Sec. V-D: larger consensus round sizes give lower entropy.
- Theorem 4 in practice: under one fixed set of trajectories, each robot's entropy approaches the
  exact centralized entropy as n_pi grows.
"""

import numpy as np
import pytest

from infogather_env.paper import BaselinePolicy
from infogather_env.sweep import simulate_run

SMALL = {"n_state_samples": 200, "n_obs_samples": 200}
STEPS = 100
SEEDS = (0, 1, 2)


def _final_mean_entropy(rounds, policy="gradient", centralized=False):
    out = []
    for s in SEEDS:
        run = simulate_run("indoor", SMALL, rounds, s, STEPS, BaselinePolicy(policy), centralized)
        out.append(run)
    return out


@pytest.mark.slow
def test_entropy_falls_as_consensus_rounds_grow():
    final = {nr: np.mean([r["mean_entropy_bits"][-1] for r in _final_mean_entropy(nr)])
             for nr in (0, 3, 10)}
    assert final[0] > final[3] > final[10], final
    # and not by a hair: without consensus each robot only has its own observations
    assert final[0] - final[10] > 2.0, final


@pytest.mark.slow
def test_robots_approach_the_centralized_entropy_as_rounds_grow():
    gaps, positions = {}, {}
    for nr in (0, 10):
        runs = _final_mean_entropy(nr, policy="random", centralized=True)
        gaps[nr] = np.mean([
            np.abs(r["entropy_bits"][-1] - r["centralized_entropy_bits"][-1]).mean() for r in runs
        ])
        positions[nr] = np.stack([r["positions"] for r in runs])
    # the seeded random policy gives the same trajectories whatever n_pi
    np.testing.assert_array_equal(positions[0], positions[10])
    assert gaps[10] < gaps[0], gaps
