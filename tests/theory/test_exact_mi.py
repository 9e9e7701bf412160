"""Exact joint mutual information (exact.py) and the dense eq. (11)-(12) reference (estimators.py)."""

import numpy as np
import pytest

from infogather_env import belief, consensus, estimators, information, sensors
from infogather_env.exact import binary_cell_mutual_information, joint_mutual_information


def entropy_nats(p):
    p = np.asarray(p, dtype=np.float64)
    return float(-(p * np.log(p)).sum())


@pytest.mark.parametrize("q", [0.5, 0.62, 0.95])
def test_one_robot_one_cell_closed_form(q):
    # I(X; Y) = H(Y) - H(Y | X) = log V - H(q, (1 - q) / (V - 1), ...)
    assert joint_mutual_information(np.array([[q]])) == pytest.approx(
        np.log(2) - entropy_nats([q, 1 - q]), abs=1e-14)
    assert joint_mutual_information(np.array([[q]]), n_values=3) == pytest.approx(
        np.log(3) - entropy_nats([q, (1 - q) / 2, (1 - q) / 2]), abs=1e-14)
    assert binary_cell_mutual_information(np.array([q])) == pytest.approx(
        np.log(2) - entropy_nats([q, 1 - q]), abs=1e-14)


def test_two_identical_robots_closed_form():
    # two robots, accuracy q: P(Y1 = Y2) = q^2 + (1-q)^2 =: a; Y is uniform on 4 outcomes given
    # the agreement pattern, so I = log 4 - H(Y | X) - ... computed directly:
    q = 0.8
    a = q * q + (1 - q) ** 2
    h_y = entropy_nats([a / 2, a / 2, (1 - a) / 2, (1 - a) / 2])
    h_y_x = 2 * entropy_nats([q, 1 - q])
    assert joint_mutual_information(np.array([[q], [q]])) == pytest.approx(h_y - h_y_x, abs=1e-14)


def test_cells_add_and_the_grouped_sum_matches_the_enumeration():
    rng = np.random.default_rng(0)
    q = rng.uniform(0.5, 0.95, size=(5, 2))
    q[3] = q[1]  # equal probabilities form a group in the grouped sum
    joint = joint_mutual_information(q)
    per_cell = sum(binary_cell_mutual_information(q[:, m]) for m in range(2))
    assert joint == pytest.approx(per_cell, rel=1e-12)


def test_mutual_information_rises_with_every_robots_accuracy_and_saturates():
    rng = np.random.default_rng(1)
    q = rng.uniform(0.55, 0.7, size=8)
    base = binary_cell_mutual_information(q)
    for i in range(8):
        up = q.copy()
        up[i] += 1e-4
        assert binary_cell_mutual_information(up) > base
    assert binary_cell_mutual_information(np.full(200, 0.65)) < np.log(2)
    assert binary_cell_mutual_information(np.full(200, 0.65)) > np.log(2) - 1e-3


def test_too_large_enumeration_is_refused():
    with pytest.raises(ValueError, match="q"):
        joint_mutual_information(np.full((12, 2), 0.7))


# --------------------------------------------------------------------- dense reference of eq. 11-12
def small_case(seed=0, n=3, nx=40, ny=30):
    rng = np.random.default_rng(seed)
    nw, v = 3, 2
    centers = np.array([[0.0, 0.0], [1.5, 0.0], [0.7, 1.2]])
    sens = sensors.SensorArray(centers, [1.6, 1.8, 2.0][:n], [0.9, 0.8, 0.85][:n], 0.5)
    pos = rng.uniform(-0.3, 1.2, size=(n, 2))
    states = rng.integers(0, v, size=(n, nx, nw)).astype(np.int8)
    lw = rng.normal(size=(n, nx))
    lw -= np.logaddexp.reduce(lw, axis=1, keepdims=True)
    q = sens.accuracy(pos)
    y = belief.draw_observation_samples(states, lw, q, ny, v, rng)
    lpi, beta = consensus.belief_consensus(
        sensors.observation_log_likelihood(y, q, v), np.ones((n, n)) - np.eye(n), 1)
    return states, lw, y, lpi, beta, pos, sens


def test_dense_reference_matches_information_prepare():
    states, lw, y, lpi, beta, pos, sens = small_case()
    _, u, g = information.prepare(states, lw, y, lpi, beta, pos, sens, 2)
    lp = information.sampled_log_probabilities(states, lpi, beta, 2)
    q, dq = sens.accuracy_and_gradient(pos)
    for i in range(len(pos)):
        ui = estimators.sampled_utility(states[i], lw[i], y[i], lp[i], q[i], q[i])
        gi = estimators.sampled_utility_gradient(states[i], lw[i], y[i], lp[i], q[i], dq[i])
        assert ui == pytest.approx(u[i], rel=1e-10)
        np.testing.assert_allclose(gi, g[i], rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("normalize", [True, False])
def test_dense_reference_gradient_is_the_finite_difference(normalize):
    states, lw, y, lpi, beta, pos, sens = small_case(seed=2)
    lp = information.sampled_log_probabilities(states, lpi, beta, 2)
    q, dq = sens.accuracy_and_gradient(pos)
    h = 1e-6
    for i in range(len(pos)):
        g = estimators.sampled_utility_gradient(states[i], lw[i], y[i], lp[i], q[i], dq[i],
                                                normalize=normalize)
        fd = np.zeros(2)
        for a in range(2):
            vals = []
            for s in (1, -1):
                p = pos.copy()
                p[i, a] += s * h
                qc = sens.accuracy(p)[i]
                vals.append(estimators.sampled_utility(states[i], lw[i], y[i], lp[i], qc, q[i],
                                                       normalize=normalize))
            fd[a] = (vals[0] - vals[1]) / (2 * h)
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-9)
