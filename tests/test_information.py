import itertools

import numpy as np
import pytest

from infogather_env import belief, consensus, information, scenarios, sensors
from infogather_env.world import Partition

LOG2E = information.LOG2E


def square_cells(n, size=1.0):
    return Partition.from_polygons(
        [np.array([[x, 0], [x + size, 0], [x + size, size], [x, size]], float) for x in range(n)]
    )


def build(part, radii, pmax, pos, nx, ny, V=2, rounds=1, comm=np.inf, seed=0, common=False):
    """One step's sampled consensus, as the env does it."""
    rng = np.random.default_rng(seed)
    nr = len(radii)
    sens = sensors.SensorArray(part.centers, radii, pmax, 1.0 / V)
    states, lw = belief.init_samples(nr, nx, part.n_cells, V, rng)
    # a non-uniform belief: reweight by a fake earlier observation
    q = sens.accuracy(pos)
    y = belief.draw_observation_samples(states, lw, q, ny, V, rng, common)
    l0 = sensors.observation_log_likelihood(y, q, V)
    adj = consensus.disk_graph(pos, comm)
    lb, beta = consensus.belief_consensus(l0, adj, rounds)
    return sens, states, lw, y, lb, beta


def h2(p):
    return -p * np.log2(p) - (1 - p) * np.log2(1 - p)


def test_one_robot_one_cell_uniform_prior_gives_channel_capacity():
    part = square_cells(1)
    for d, seed in [(0.0, 0), (0.5, 1), (1.0, 2)]:
        pos = part.centers + [[d, 0.0]]
        sens, states, lw, y, lb, beta = build(part, [1.5], [0.9], pos, 4000, 4000, rounds=0, seed=seed)
        _, u, _ = information.prepare(states, lw, y, lb, beta, pos, sens, 2)
        q = sens.accuracy(pos)[0, 0]
        assert u[0] * LOG2E == pytest.approx(1 - h2(q), rel=0.03)


def exact_joint_mi(qs):
    """I(X; Y_1..Y_n) in bits for a uniform binary cell and binary symmetric sensors."""
    mi = 0.0
    for ys in itertools.product([0, 1], repeat=len(qs)):
        lik = np.array([np.prod([q if y == x else 1 - q for q, y in zip(qs, ys)]) for x in (0, 1)])
        py = 0.5 * lik.sum()
        mi += sum(0.5 * lik[x] * np.log2(lik[x] / py) for x in (0, 1))
    return mi


@pytest.mark.parametrize("common", [False, True])
def test_two_robots_one_cell_give_the_exact_joint_information(common):
    part = square_cells(1)
    pos = part.centers + [[0.2, 0.0], [-0.4, 0.1]]
    sens, states, lw, y, lb, beta = build(
        part, [1.5, 1.2], [0.9, 0.8], pos, 3000, 3000, rounds=1, seed=3, common=common
    )
    np.testing.assert_allclose(beta, 2.0)  # complete graph: exact after one round (Lemma 2)
    _, u, _ = information.prepare(states, lw, y, lb, beta, pos, sens, 2)
    ref = exact_joint_mi(sens.accuracy(pos)[:, 0])
    assert ref > exact_joint_mi(sens.accuracy(pos)[:1, 0]) + 0.05  # the second robot adds info
    np.testing.assert_allclose(u * LOG2E, ref, rtol=0.03)


def reference_utility(sens, states, lw, y, lb, beta, c_k, i, c, V):
    """Eq. (11) written plainly for robot i, over every cell, no tricks."""
    def sampled(pos):
        q = sens.accuracy(pos[None], np.array([i]))[0]
        lik = np.ones((states.shape[1], y.shape[1]))
        for m in range(len(q)):
            match = states[i][:, m][:, None] == y[i][:, m][None, :]
            lik *= np.where(match, q[m], (1 - q[m]) / (V - 1))
        return lik / lik.sum(axis=1, keepdims=True)
    log_pi = np.zeros((states.shape[1], y.shape[1]))
    for m in range(states.shape[2]):
        log_pi += lb[i][m * V + states[i][:, m], :]
    pc = np.exp(beta[i] * log_pi)
    pc /= pc.sum(axis=1, keepdims=True)  # eq. (20)
    w = np.exp(lw[i])
    m = w @ pc
    return float(np.sum(sampled(c) / sampled(c_k) * w[:, None] * pc * np.log(pc / m)))


@pytest.mark.parametrize("V", [2, 3])
def test_batched_equals_per_robot_loop(V):
    part = Partition.hexagonal(4, 2, 2.0)
    rng = np.random.default_rng(7)
    pos = rng.uniform([0, 0], [8, 4], size=(4, 2))
    sens, states, lw, y, lb, beta = build(
        part, [2.0, 2.2, 2.4, 1.8], [0.95, 0.85, 0.8, 0.9], pos, 120, 90, V=V, rounds=2, comm=3.0
    )
    lw = lw + rng.normal(0, 0.5, size=lw.shape)
    lw -= np.log(np.exp(lw).sum(1, keepdims=True))
    field, u_k, g_k = information.prepare(states, lw, y, lb, beta, pos, sens, V)
    new = pos + rng.normal(0, 0.6, size=pos.shape)
    u_new, g_new = information.evaluate(field, new)
    u_slow, g_slow = information.evaluate(field, new, fast=False)
    np.testing.assert_allclose(u_new, u_slow, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(g_new, g_slow, rtol=1e-8, atol=1e-12)
    for i in range(4):
        assert u_k[i] == pytest.approx(reference_utility(sens, states, lw, y, lb, beta, pos[i], i, pos[i], V))
        ref = reference_utility(sens, states, lw, y, lb, beta, pos[i], i, new[i], V)
        assert u_new[i] == pytest.approx(ref, rel=1e-9, abs=1e-12)
    # the utility at c_k is an estimate of mutual information: non-negative
    assert np.all(u_k >= -1e-12)
    # evaluating a subset uses only those robots' data
    u_sub, _ = information.evaluate(field, new[[2, 0]], robots=[2, 0])
    np.testing.assert_allclose(u_sub, u_new[[2, 0]])


def near_edge(sens, pos, tol):
    d = np.linalg.norm(pos[:, None] - sens.centers[None], axis=-1)
    return np.any(np.abs(d - sens.radii[:, None]) < tol, axis=1)


@pytest.mark.parametrize("name", ["indoor", "outdoor"])
def test_gradient_equals_finite_differences(name):
    sc = scenarios.get(name)
    rng = np.random.default_rng(11)
    (x0, y0), (x1, y1) = sc.partition.bounds
    pos = rng.uniform([x0, y0], [x1, y1], size=(sc.n_robots, 2))
    n = 500 if name == "indoor" else 250
    sens, states, lw, y, lb, beta = build(
        sc.partition, sc.sensor_radii, sc.max_accuracy, pos, n, n, rounds=3, comm=sc.comm_radius
    )
    field, _, g_k = information.prepare(states, lw, y, lb, beta, pos, sens, 2)
    scale = max(sc.sensor_radii)
    h = 1e-6 * scale
    for trial in range(3):
        c = pos if trial == 0 else pos + rng.normal(0, 0.2 * scale, size=pos.shape)
        keep = ~near_edge(sens, c, 10 * h)
        u, g = information.evaluate(field, c)
        if trial == 0:
            np.testing.assert_allclose(g, g_k, rtol=1e-9, atol=1e-14)
        fd = np.zeros_like(g)
        for k in range(2):
            e = np.zeros(2)
            e[k] = h
            up, _ = information.evaluate(field, c + e, gradient=False)
            um, _ = information.evaluate(field, c - e, gradient=False)
            fd[:, k] = (up - um) / (2 * h)
        assert keep.sum() >= 3
        np.testing.assert_allclose(g[keep], fd[keep], rtol=1e-5, atol=1e-9 / scale)
        assert np.abs(g[keep]).max() > 1e-4 / scale  # the comparison is not vacuous


def test_zero_utility_and_gradient_with_no_cell_in_reach():
    part = Partition.hexagonal(5, 2, 2.0)
    pos = np.array([[-10.0, -10.0], [30.0, 20.0]])
    sens, states, lw, y, lb, beta = build(part, [2.0, 2.4], [0.95, 0.75], pos, 200, 200, comm=100.0)
    field, u, g = information.prepare(states, lw, y, lb, beta, pos, sens, 2)
    np.testing.assert_allclose(u, 0.0, atol=1e-12)
    np.testing.assert_allclose(g, 0.0, atol=1e-12)
    u2, g2 = information.evaluate(field, pos + 1.0)
    np.testing.assert_allclose(u2, 0.0, atol=1e-12)
    np.testing.assert_allclose(g2, 0.0, atol=1e-12)


def test_utility_grows_towards_an_uncertain_cell_and_ratio_is_one_at_ck():
    part = square_cells(1, size=2.0)
    pos = part.centers + [[1.5, 0.0]]
    sens, states, lw, y, lb, beta = build(part, [2.0], [0.95], pos, 800, 800, rounds=0)
    field, u_k, g_k = information.prepare(states, lw, y, lb, beta, pos, sens, 2)
    assert g_k[0, 0] < 0  # uphill is towards the cell's centre (at negative x)
    u_closer, _ = information.evaluate(field, pos - [[0.5, 0.0]])
    assert u_closer[0] > u_k[0]
    u_same, _ = information.evaluate(field, pos)
    np.testing.assert_allclose(u_same, u_k, rtol=1e-12)


def test_sampled_log_probabilities_normalized_over_samples():
    part = Partition.hexagonal(3, 1, 2.0)
    pos = part.centers.copy()
    sens, states, lw, y, lb, beta = build(part, [2.0, 2.0, 2.0], [0.9] * 3, pos, 50, 40, rounds=2, comm=2.5)
    lp = information.sampled_log_probabilities(states, lb, beta, 2)
    np.testing.assert_allclose(np.exp(lp).sum(axis=2), 1.0)
    # the reduced one-hot product equals the plain H @ log pi̯ of eq. (20)
    x = beta[:, None, None] * (belief.one_hot(states, 2) @ lb)
    ref = x - np.log(np.exp(x).sum(axis=2, keepdims=True))
    np.testing.assert_allclose(lp, ref, atol=1e-12)
