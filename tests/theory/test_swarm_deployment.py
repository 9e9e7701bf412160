"""The transition model keeps the single-point swarm release moving.

See docs/ARCHITECTURE.md and docs/REPRODUCTION.md, "Fig. 13 and the fused start: the
mechanism". Released together from one point that sees one cell, the robots fuse their beliefs
in the first step. With a static belief model (stay_probability = 1) that cell is then known,
its utility and gradient vanish, and the swarm stalls (Theorem 2's equilibrium). With the
paper's transition model (stay 0.99, Table II) each prediction step gives the visible cell back
~H(0.01) = 0.08 bits, so re-observing it stays worth something. The saturated controller (gain
10, U = [-0.1, 0.1]^2) keeps the robots that are still in reach of the cell moving, new cells
enter their footprints and the swarm spreads. That the fused start's first gradients point
away from the cell for many robots (the stalls at 100 robots) is tests/theory/test_fusion.py.
"""

import numpy as np

from baselines import GradientPolicy
from infogather_env import infogather_v0


def release(seed, stay):
    env = infogather_v0.parallel_env(
        scenario="swarm100", max_cycles=40, n_robots=20, n_state_samples=150, n_obs_samples=150,
        n_consensus_rounds=10, stay_probability=stay,
    )
    obs, _ = env.reset(seed=seed)
    policy = GradientPolicy(env)
    while env.agents:
        obs, *_ = env.step(policy.actions(obs))
    u = env.unwrapped
    spread = np.linalg.norm(u.positions - u.positions.mean(axis=0), axis=1).mean()
    return float(np.mean(u.entropy)), float(spread)


def test_transition_model_makes_the_single_point_release_spread():
    static = np.array([release(s, 1.0) for s in range(3)])
    paper = np.array([release(s, 0.99) for s in range(3)])
    # measured (seeds 0-2): stay 1 -> mean distance from the centroid 0.15-0.16 m, 8.95-8.96 bits;
    # stay 0.99 -> 1.69-2.02 m, 4.77-5.44 bits. Bounds: the static spread is below 4x its
    # largest value; the paper's mean spread (1.82, per-seed sd 0.17, so sd 0.1 for the mean of
    # three) is above 1.5, three of its standard deviations below it; the entropy gap (3.9 bits)
    # is above 1.5, more than five per-seed spreads (0.34 bits) below the measured gap
    assert static[:, 1].mean() < 0.6  # stalls near the release point
    assert paper[:, 1].mean() > 1.5  # fans out over the environment
    assert paper[:, 0].mean() < static[:, 0].mean() - 1.5  # and learns far more
