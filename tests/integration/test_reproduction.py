"""The paper's claims at a small size (indoor, n_x = n_y = 200, 100 steps, a few seeds).

- Fig. 13 / Sec. V-D: larger consensus round sizes give lower entropy.
- Theorem 4 in practice: under one fixed set of trajectories, each robot's entropy approaches the
  exact centralized entropy as n_pi grows.
"""

import numpy as np
import pytest

from infogather_env.paper import BaselinePolicy
from infogather_env.sweep import simulate_run

#: the size at which the claims are stated (module docstring): not a shared test size
CLAIM_SIZE = {"n_state_samples": 200, "n_obs_samples": 200}
STEPS = 100
SEEDS = (0, 1, 2)


def _final_mean_entropy(rounds, policy="gradient", centralized=False):
    out = []
    for s in SEEDS:
        run = simulate_run("indoor", CLAIM_SIZE, rounds, s, STEPS, BaselinePolicy(policy), centralized)
        out.append(run)
    return out


@pytest.mark.slow
def test_entropy_falls_as_consensus_rounds_grow():
    """Margins, from the three seeds' final mean entropies (bits) when the test was written:
    n_pi = 0: 6.57, 6.82, 6.60 (mean 6.66, seed sd 0.13); n_pi = 3: 2.85, 4.01, 3.90 (3.59, sd
    0.64); n_pi = 10: 2.40, 1.89, 2.50 (2.26, sd 0.33). Standard errors of the 3-seed means: 0.08,
    0.37, 0.19 bits. Differences of the means: 0 - 3: 3.07 bits = 8 standard errors of the
    difference (0.38); 3 - 10: 1.33 = 3.2 se (0.42); 0 - 10: 4.40, and the 2-bit floor below it
    sits 2.40 bits = 12 se (0.20) under the measured difference.
    """
    final = {nr: np.mean([r["mean_entropy_bits"][-1] for r in _final_mean_entropy(nr)])
             for nr in (0, 3, 10)}
    assert final[0] > final[3] > final[10], final
    # and not by a hair: without consensus each robot only has its own observations
    assert final[0] - final[10] > 2.0, final


@pytest.mark.slow
def test_robots_approach_the_centralized_entropy_as_rounds_grow():
    """Margin: mean |robot - centralized| final entropy gap per seed when the test was written,
    n_pi = 0: 1.44, 2.92, 1.46 bits; n_pi = 10: 0.50, 1.72, 1.35 bits. The trajectories are the
    same for both, so the comparison is paired: differences 0.94, 1.21, 0.11, mean 0.75 bits,
    standard error 0.33, i.e. the assertion holds with 2.3 standard errors to spare (the particle
    sets of n_x = 200 keep a gap even at many rounds; more seeds would tighten it).
    """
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
