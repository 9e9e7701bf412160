"""The fused start (docs/REPRODUCTION.md, "Fig. 13 and the fused start: the mechanism").

At k = 0 of ``swarm100`` every robot sits at one point that sees one cell, the graph is
complete and one round gives ``beta = n_r`` (Lemma 2). The exact joint mutual information
rises with every robot's accuracy (exact.py), so its gradient points toward the cell. The
paper's sampled estimator (eq. 11-12) does so for every robot without consensus but, once
``n_r`` fused robots' independently drawn samples are combined, for only about half of them.
"""

import numpy as np
import pytest

from infogather_env import belief, consensus, estimators, information, sensors
from infogather_env.env import InfoGatherEnv
from infogather_env.exact import binary_cell_mutual_information

SEEDS = (0, 1, 2)


def fused(n_robots=100, n_samples=100, n_obs=None, seed=0, **kw):
    env = InfoGatherEnv("swarm100", n_robots=n_robots, n_state_samples=n_samples,
                        n_obs_samples=n_obs or n_samples, **kw)
    env.reset(seed=seed)
    q = env.sensors.accuracy(env.positions)
    cells = np.flatnonzero((q > env.scenario.min_accuracy).any(axis=0))
    assert len(cells) == 1  # the point start sees one cell
    toward = env.scenario.partition.centers[cells[0]] - env.positions
    toward /= np.linalg.norm(toward, axis=1, keepdims=True)
    return env, cells[0], toward


def toward_fraction(**kw):
    """Fraction of robots whose gradient (eq. 12) points toward the visible cell, over seeds."""
    out = []
    for seed in SEEDS:
        env, _, toward = fused(seed=seed, **kw)
        out.append(((env.gradient_k * toward).sum(axis=1) > 0).mean())
    return float(np.mean(out))


def exact_radial_gradient(env, cell, toward):
    """``dI/dc[i]`` along ``toward[i]`` of the exact ``I(X; Y[1..n_r])`` (nats/m), by central
    differences in each robot's accuracy (robots of equal ``q`` share the value)."""
    q, dq = env.sensors.accuracy_and_gradient(env.positions)
    qc = q[:, cell]
    out = np.empty(len(qc))
    h = 1e-6
    for v in np.unique(qc):
        i = np.flatnonzero(qc == v)
        up, down = qc.copy(), qc.copy()
        up[i[0]] += h
        down[i[0]] -= h
        d_i = (binary_cell_mutual_information(up) - binary_cell_mutual_information(down)) / (2 * h)
        out[i] = d_i * (dq[i, cell] * toward[i]).sum(axis=1)
    return out


def test_without_consensus_every_gradient_points_to_the_cell():
    # n_pi = 0: p̌ is the robot's own likelihood and eq. (12) is a one-robot estimate; measured
    # 1.00 over 3 seeds x 100 robots, the bound 0.9 is the brief's
    assert toward_fraction(n_consensus_rounds=0) >= 0.9


@pytest.mark.parametrize("rounds", [1, 3])
def test_fusion_turns_about_half_the_gradients_away(rounds):
    # measured 0.45 (per seed 0.37-0.56) for n_pi = 1 and 3 (complete graph: the same after
    # one round, Lemma 2). 0.7 is above every seed measured; were the true fraction >= 0.9,
    # 300 robot-gradients would put the mean within 0.9 +- 0.05 even with the per-seed spread
    assert toward_fraction(n_consensus_rounds=rounds) <= 0.7


@pytest.mark.parametrize("n_obs", [25, 400])
def test_the_wrong_sign_is_not_sample_noise(n_obs):
    # n_y from 25 to 400 (and 1600, docs) leaves the fraction at 0.41-0.58 per seed: a bias of
    # the estimator, not noise that more samples would average away (same bound as above)
    assert toward_fraction(n_consensus_rounds=1, n_obs=n_obs) <= 0.7


def test_the_normalisation_over_l_is_not_the_cause():
    # eq. (11)-(12) without normalizing the robot's sampled probabilities over l (dense
    # reference): the same wrong signs (measured 0.45 with and without, seed 0)
    sc_kw = dict(n_robots=100, n_samples=100, seed=0, n_consensus_rounds=1)
    env, cell, toward = fused(**sc_kw)
    sc = env.scenario
    rng = np.random.default_rng(0)
    q, dq = env.sensors.accuracy_and_gradient(env.positions)
    y = belief.draw_observation_samples(env.states, env.log_weights, q, sc.n_obs_samples, 2, rng)
    lpi, beta = consensus.belief_consensus(sensors.observation_log_likelihood(y, q, 2),
                                           env.adjacency, 1)
    lp = information.sampled_log_probabilities(env.states, lpi, beta, 2)
    signs = {}
    for normalize in (True, False):
        g = np.array([estimators.sampled_utility_gradient(
            env.states[i], env.log_weights[i], y[i], lp[i], q[i], dq[i], normalize=normalize)
            for i in range(sc.n_robots)])
        signs[normalize] = (g * toward).sum(axis=1) > 0
    assert signs[True].mean() <= 0.7 and signs[False].mean() <= 0.7
    assert (signs[True] == signs[False]).mean() >= 0.8  # and mostly the very same robots


def test_exact_gradient_points_to_the_cell_and_fades_as_more_robots_fuse():
    med = {}
    for n in (8, 30):
        env, cell, toward = fused(n_robots=n, n_consensus_rounds=1)
        exact = exact_radial_gradient(env, cell, toward)
        assert np.all(exact > 0)  # more accuracy never loses information
        med[n] = np.median(exact)
    # measured 0.074 and 0.019 nats/m (0.0003 at 100 robots: docs); the joint observation
    # saturates, I -> log 2, and one robot's accuracy matters less and less
    assert med[30] < 0.5 * med[8]


def test_the_estimator_agrees_with_the_exact_sign_for_few_fused_robots_only():
    # 8 robots: measured 1.00 agreement (the estimate is close: U 0.36 vs exact 0.35 nats at
    # 10 robots); 30 robots: 0.68 over 3 seeds (per seed 0.53-0.77 at n_y 100-400): 0.85 is
    # three standard errors of 90 robot-gradients (sd 0.05) above it
    agree = {}
    for n in (8, 30):
        out = []
        for seed in SEEDS:
            env, cell, toward = fused(n_robots=n, n_consensus_rounds=1, seed=seed)
            exact = exact_radial_gradient(env, cell, toward)
            est = (env.gradient_k * toward).sum(axis=1)
            out.append((np.sign(est) == np.sign(exact)).mean())
        agree[n] = np.mean(out)
    assert agree[8] >= 0.9
    assert agree[30] <= 0.85


def test_shared_draws_and_tempering_restore_the_sign_in_part():
    # measured over 3 seeds x 100 robots: paper 0.45, common random numbers alone 0.46,
    # shared draws 0.70, tempered beta 0.85. Bounds midway between paper and alternative
    paper = toward_fraction(n_consensus_rounds=1)
    assert toward_fraction(n_consensus_rounds=1, common_random_numbers=True) <= 0.7
    assert toward_fraction(n_consensus_rounds=1, sampled_estimator="shared_draws") > paper + 0.12
    assert toward_fraction(n_consensus_rounds=1, sampled_estimator="tempered") > paper + 0.2
