"""Why the single-point swarm release spreads (DESIGN.md, "where the gradient vanishes").

Released together from one point that sees one cell, the swarm's consensus makes that cell known
after a step. With a static belief model (stay_probability = 1) its utility and gradient then
vanish and the swarm stalls (Theorem 2's equilibrium). With the paper's transition model
(stay 0.99, Table II) each prediction step gives the visible cell back ~H(0.01) = 0.08 bits;
re-observing it stays worth something, its gradient points towards the cell's centre, the
saturated controller (gain 10, U = [-0.1, 0.1]^2) creeps in, new cells enter the footprints and
the swarm spreads.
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
    assert static[:, 1].mean() < 0.6  # stalls near the release point
    assert paper[:, 1].mean() > 1.5  # fans out over the environment
    assert paper[:, 0].mean() < static[:, 0].mean() - 1.5  # and learns far more
