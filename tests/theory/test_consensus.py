import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components, shortest_path

from infogather_env import consensus


def path_graph(n):
    a = np.zeros((n, n), dtype=int)
    i = np.arange(n - 1)
    a[i, i + 1] = a[i + 1, i] = 1
    return a


def star_graph(n):
    a = np.zeros((n, n), dtype=int)
    a[0, 1:] = a[1:, 0] = 1
    return a


def complete_graph(n):
    return 1 - np.eye(n, dtype=int)


def disk_graph(n, seed, radius=0.35):
    pos = np.random.default_rng(seed).uniform(0, 1, size=(n, 2))
    return consensus.disk_graph(pos, radius).astype(int)


def connected_disk_graph(n, seed):
    for s in range(seed, seed + 100):
        a = disk_graph(n, s)
        if connected_components(a, directed=False)[0] == 1:
            return a
    raise AssertionError("no connected graph found")


GRAPHS = {
    "path7": path_graph(7),
    "star6": star_graph(6),
    "complete5": complete_graph(5),
    "disk12": connected_disk_graph(12, 0),
    "disk20": connected_disk_graph(20, 7),
}


def diameter(a):
    return int(shortest_path(a, unweighted=True, directed=False).max())


@pytest.mark.parametrize("name", GRAPHS)
def test_lemma1_floodmax_gives_max_degree_plus_one_after_diameter_rounds(name):
    a = GRAPHS[name]
    deltas = consensus.floodmax(a, diameter(a))
    np.testing.assert_array_equal(deltas[0], a.sum(1) + 1)
    np.testing.assert_array_equal(deltas[-1], a.sum(1).max() + 1)
    if diameter(a) > 1 and a.sum(1).min() < a.sum(1).max():
        # not everybody knows it one round earlier on a path/star with a far-away hub
        assert np.any(consensus.floodmax(a, 0)[-1] < a.sum(1).max() + 1)


def test_lemma2_complete_graph_exact_after_one_round():
    rng = np.random.default_rng(0)
    n = 6
    l0 = rng.normal(size=(n, 4, 3))
    lpi, beta = consensus.belief_consensus(l0, complete_graph(n), 1)
    np.testing.assert_allclose(beta, n)
    for i in range(n):
        np.testing.assert_allclose(beta[i] * lpi[i], l0.sum(0))  # the exact product
    # further rounds keep it (induction on k')
    lpi3, beta3 = consensus.belief_consensus(l0, complete_graph(n), 3)
    np.testing.assert_allclose(lpi3, lpi)
    np.testing.assert_allclose(beta3, n)


@pytest.mark.parametrize("rule", consensus.RULES)
@pytest.mark.parametrize("name", ["path7", "star6", "disk12", "disk20"])
def test_theorem3_convergence_to_the_sum_on_connected_graphs(name, rule):
    a = GRAPHS[name]
    n = len(a)
    rng = np.random.default_rng(1)
    l0 = rng.normal(size=(n, 5))
    lpi, beta = consensus.belief_consensus(l0, a, 2000, rule)
    np.testing.assert_allclose(beta, n, rtol=1e-6)
    np.testing.assert_allclose(beta[:, None] * lpi, np.broadcast_to(l0.sum(0), (n, 5)), atol=1e-6)
    # and it is not there after a single round on a sparse graph
    lpi1, beta1 = consensus.belief_consensus(l0, a, 1, rule)
    assert np.any(beta1 < n - 1e-9)  # a star's hub is exact after one round, leaves are not


@pytest.mark.parametrize("rule", consensus.RULES)
@pytest.mark.parametrize("name", GRAPHS)
def test_never_double_counting_when_stopped_early(name, rule):
    a = GRAPHS[name]
    n = len(a)
    rng = np.random.default_rng(2)
    l0 = rng.normal(size=(n, 3))
    for rounds in range(0, 8):
        lpi, psi = consensus.consensus_with_weights(l0, a, rounds, rule)
        beta = 1.0 / psi.max(axis=1)
        # the log consensus state is the psi-weighted sum of the initial ones
        np.testing.assert_allclose(lpi, psi @ l0, atol=1e-12)
        np.testing.assert_allclose(psi.sum(axis=1), 1.0)
        # implied exponent weight of every robot's observation <= 1
        assert np.all(beta[:, None] * psi <= 1.0 + 1e-12)
        assert np.all(beta <= n + 1e-9) and np.all(beta >= 1.0 - 1e-12)


def test_split_network_converges_per_component():
    a = np.zeros((7, 7), dtype=int)
    a[:4, :4] = path_graph(4)
    a[4:, 4:] = complete_graph(3)
    rng = np.random.default_rng(3)
    l0 = rng.normal(size=(7, 2))
    lpi, beta = consensus.belief_consensus(l0, a, 1000)
    np.testing.assert_allclose(beta, [4, 4, 4, 4, 3, 3, 3], rtol=1e-6)
    np.testing.assert_allclose(beta[:4, None] * lpi[:4], np.broadcast_to(l0[:4].sum(0), (4, 2)), atol=1e-6)
    np.testing.assert_allclose(beta[4:, None] * lpi[4:], np.broadcast_to(l0[4:].sum(0), (3, 2)), atol=1e-6)


def test_results_are_local_no_knowledge_of_the_network():
    """After k rounds robot i's result depends only on robots within k hops."""
    a = path_graph(8)
    rng = np.random.default_rng(4)
    l0 = rng.normal(size=(8, 3))
    k = 2
    lpi, beta = consensus.belief_consensus(l0, a, k)
    changed = l0.copy()
    changed[7] += 10.0  # 7 hops from robot 0
    lpi2, beta2 = consensus.belief_consensus(changed, a, k)
    np.testing.assert_array_equal(lpi2[:4], lpi[:4])  # robots more than k hops away
    np.testing.assert_array_equal(beta2, beta)
    # robot 0's outputs are the same if the network beyond its reach grows
    big = np.zeros((12, 12), dtype=int)
    big[:8, :8] = a
    big[7, 8] = big[8, 7] = 1
    big[8:, 8:] = complete_graph(4)
    l0b = np.concatenate([l0, rng.normal(size=(4, 3))])
    lpib, betab = consensus.belief_consensus(l0b, big, k)
    np.testing.assert_array_equal(lpib[:4], lpi[:4])
    np.testing.assert_array_equal(betab[:4], beta[:4])


def test_zero_rounds_and_isolated_robots():
    l0 = np.arange(6.0).reshape(3, 2)
    lpi, beta = consensus.belief_consensus(l0, np.zeros((3, 3)), 5)
    np.testing.assert_array_equal(lpi, l0)
    np.testing.assert_array_equal(beta, 1.0)
    lpi, beta = consensus.belief_consensus(l0, complete_graph(3), 0)
    np.testing.assert_array_equal(lpi, l0)


def test_batched_equals_per_robot_loop():
    """Vectorised eq. (15, 17, 18) vs a plain loop over robots and neighbours."""
    a = GRAPHS["disk12"]
    n = len(a)
    rng = np.random.default_rng(5)
    l0 = rng.normal(size=(n, 4, 3))
    rounds = 4
    nbrs = [np.flatnonzero(a[i]) for i in range(n)]
    delta = [len(nbrs[i]) + 1.0 for i in range(n)]
    psi = [np.eye(n)[i] for i in range(n)]
    lp = [l0[i].copy() for i in range(n)]
    for _ in range(rounds):
        new_delta = [max([delta[i]] + [delta[v] for v in nbrs[i]]) for i in range(n)]
        new_psi, new_lp = [], []
        for i in range(n):
            d0, d1, deg = delta[i], new_delta[i], len(nbrs[i])
            ca, cb, cc = (d1 - d0) / d1, (d0 - deg) / d1, 1.0 / d1
            new_psi.append(ca * np.eye(n)[i] + cb * psi[i] + cc * sum(psi[v] for v in nbrs[i]))
            new_lp.append(ca * l0[i] + cb * lp[i] + cc * sum(lp[v] for v in nbrs[i]))
        delta, psi, lp = new_delta, new_psi, new_lp
    lpi, beta = consensus.belief_consensus(l0, a, rounds)
    np.testing.assert_allclose(lpi, np.array(lp), atol=1e-12)
    np.testing.assert_allclose(beta, [1 / p.max() for p in psi])


def test_disk_graph_and_validation():
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]])
    a = consensus.disk_graph(pos, 1.0)
    np.testing.assert_array_equal(a, [[0, 1, 0], [1, 0, 0], [0, 0, 0]])
    a = consensus.disk_graph(pos, 5.0, active=np.array([True, False, True]))
    np.testing.assert_array_equal(a, [[0, 0, 1], [0, 0, 0], [1, 0, 0]])
    l0 = np.zeros((3, 2))
    bad = {
        "square": np.zeros((3, 2)),
        "0 or 1": np.full((3, 3), 0.5) * (1 - np.eye(3)),
        "symmetric": np.triu(np.ones((3, 3)), 1),
        "self loops": np.eye(3),
    }
    for msg, adj in bad.items():
        with pytest.raises(ValueError, match=msg):
            consensus.belief_consensus(l0, adj, 1)
    with pytest.raises(ValueError, match="expected shape"):
        consensus.belief_consensus(l0, np.zeros((4, 4)), 1)
    with pytest.raises(ValueError, match="n_rounds"):
        consensus.belief_consensus(l0, np.zeros((3, 3)), -1)
    with pytest.raises(ValueError, match="rule"):
        consensus.belief_consensus(l0, np.zeros((3, 3)), 1, rule="gossip")
