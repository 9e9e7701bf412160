"""The sparse consensus form against the dense one (the oracle), and the paper's lemmas on it."""

import numpy as np
import pytest
import scipy.sparse as sp

from infogather_env import consensus


def random_disk_graph(n, seed, radius):
    pos = np.random.default_rng(seed).uniform(0, 10, size=(n, 2))
    return consensus.disk_graph(pos, radius)


def block_diagonal(graphs):
    return sp.block_diag([sp.csr_matrix(g) for g in graphs], format="csr")


# (n robots, seed, radius): connected, fragmented and nearly complete graphs, isolated robots
RANDOM_GRAPHS = [(1, 0, 1.0), (7, 1, 3.0), (30, 2, 1.5), (30, 3, 4.0), (60, 4, 2.0), (45, 5, 12.0)]
ROUNDS = [0, 1, 4, 30]


@pytest.fixture(params=["blocks", "blocks+csr_product", "csr"])
def form(request, monkeypatch):
    """Every sparse variant, forced on every component whatever its size.

    ``blocks``: dense per-component weights and batched dense products; ``blocks+csr_product``:
    the same weights, ``log pi`` as one CSR product (what small components use); ``csr``: CSR
    weights (what components above ``DENSE_BLOCK_MAX`` use).
    """
    if request.param == "blocks":
        monkeypatch.setattr(consensus.sparse, "_SMALL_BLOCK", 0)
    elif request.param == "blocks+csr_product":
        monkeypatch.setattr(consensus.sparse, "_SMALL_BLOCK", 10**9)
    else:
        monkeypatch.setattr(consensus.sparse, "DENSE_BLOCK_MAX", 0)
    return request.param


@pytest.mark.parametrize("rule", consensus.RULES)
@pytest.mark.parametrize("n, seed, radius", RANDOM_GRAPHS)
def test_sparse_equals_dense_on_random_graphs(n, seed, radius, rule, form):
    a = random_disk_graph(n, seed, radius)
    l0 = np.random.default_rng(seed + 100).normal(size=(n, 4, 3))
    for rounds in ROUNDS:
        ld, bd = consensus.belief_consensus(l0, a, rounds, rule, method="dense")
        for adj in (a, sp.csr_matrix(a), sp.coo_matrix(a)) if form == "blocks" else (a,):
            ls, bs = consensus.belief_consensus(l0, adj, rounds, rule, method="sparse")
            assert ls.shape == l0.shape
            np.testing.assert_allclose(ls, ld, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(bs, bd, rtol=1e-12)
        # and the weights themselves
        _, psi_d = consensus.consensus_with_weights(l0, a, rounds, rule, method="dense")
        _, psi_s = consensus.consensus_with_weights(l0, a, rounds, rule, method="sparse")
        assert sp.issparse(psi_s)
        np.testing.assert_allclose(psi_s.toarray(), psi_d, rtol=1e-12, atol=1e-15)


def test_sparse_equals_dense_on_a_mixed_size_network(form):
    """Components of many sizes (isolated robots, pairs, a path, a disk cluster), shuffled."""
    parts = [np.zeros((1, 1)), np.ones((2, 2)) - np.eye(2), random_disk_graph(13, 8, 3.0),
             random_disk_graph(40, 9, 2.5), np.diag(np.ones(4), 1) + np.diag(np.ones(4), -1)]
    a = block_diagonal(parts).toarray()
    perm = np.random.default_rng(10).permutation(len(a))
    a = a[np.ix_(perm, perm)]  # components interleaved along the robot axis
    l0 = np.random.default_rng(11).normal(size=(len(a), 6))
    for rule in consensus.RULES:
        for rounds in (1, 4, 25):
            ld, bd = consensus.belief_consensus(l0, a, rounds, rule, method="dense")
            ls, bs = consensus.belief_consensus(l0, a, rounds, rule, method="sparse")
            np.testing.assert_allclose(ls, ld, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(bs, bd, rtol=1e-12)


def test_default_thresholds_mix_batched_and_csr_products():
    """With the default thresholds a network with small and large components uses both products."""
    n_big = consensus.sparse._SMALL_BLOCK + 8
    path = np.diag(np.ones(n_big - 1), 1) + np.diag(np.ones(n_big - 1), -1)  # connected, > small
    parts = [np.ones((3, 3)) - np.eye(3), path, np.zeros((1, 1)), random_disk_graph(20, 18, 3.0)]
    a = block_diagonal(parts).toarray()
    perm = np.random.default_rng(19).permutation(len(a))
    a = a[np.ix_(perm, perm)]
    l0 = np.random.default_rng(20).normal(size=(len(a), 5))
    for rounds in (2, 50):
        ld, bd = consensus.belief_consensus(l0, a, rounds, method="dense")
        ls, bs = consensus.belief_consensus(l0, a, rounds, method="sparse")
        np.testing.assert_allclose(ls, ld, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(bs, bd, rtol=1e-12)


@pytest.mark.parametrize("rule", consensus.RULES)
def test_block_diagonal_worlds_equal_each_world_alone(rule, form):
    """Several worlds flattened into one robot axis: each block is its own consensus."""
    worlds = [random_disk_graph(12, s, 3.0) for s in range(5)] + [random_disk_graph(9, 20, 2.0)]
    rng = np.random.default_rng(12)
    l0s = [rng.normal(size=(len(g), 5, 2)) for g in worlds]
    big = block_diagonal(worlds)
    flat = np.concatenate(l0s)
    for rounds in (1, 3, 40):
        ls, bs = consensus.belief_consensus(flat, big, rounds, rule)  # sparse input: auto -> sparse
        start = 0
        for g, l0 in zip(worlds, l0s):
            ld, bd = consensus.belief_consensus(l0, g, rounds, rule, method="dense")
            sl = slice(start, start + len(g))
            np.testing.assert_allclose(ls[sl], ld, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(bs[sl], bd, rtol=1e-12)
            start += len(g)


def test_identical_connected_worlds_take_the_contiguous_path(monkeypatch):
    """Equal connected worlds in order (the batched engine's layout) give each world's result."""
    monkeypatch.setattr(consensus.sparse, "_SMALL_BLOCK", 0)  # batched products even for these small worlds
    world = np.ones((6, 6)) - np.eye(6)
    world[0, 5] = world[5, 0] = 0  # not complete: consensus takes more than one round
    pair = np.ones((2, 2)) - np.eye(2)  # a smaller world first: the equal ones start at robot 2
    big = block_diagonal([pair] + [world] * 4)
    l0 = np.random.default_rng(13).normal(size=(26, 3))
    ls, bs = consensus.belief_consensus(l0, big, 3)
    for w, sl in enumerate([slice(0, 2)] + [slice(2 + 6 * k, 8 + 6 * k) for k in range(4)]):
        ld, bd = consensus.belief_consensus(l0[sl], pair if w == 0 else world, 3, method="dense")
        np.testing.assert_allclose(ls[sl], ld, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(bs[sl], bd, rtol=1e-12)


@pytest.mark.parametrize("n", [2, 6, 300])
def test_lemma2_complete_graph_exact_after_one_round(n, form):
    a = sp.csr_matrix(np.ones((n, n)) - np.eye(n))
    l0 = np.random.default_rng(14).normal(size=(n, 4))
    lpi, beta = consensus.belief_consensus(l0, a, 1, method="sparse")
    np.testing.assert_allclose(beta, n)
    exact = np.broadcast_to(l0.sum(0), (n, 4))  # the product of every robot's belief
    np.testing.assert_allclose(beta[:, None] * lpi, exact, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("rule", consensus.RULES)
@pytest.mark.parametrize("n, seed, radius", RANDOM_GRAPHS)
def test_beta_at_most_n_robots_and_no_double_counting(n, seed, radius, rule, form):
    a = random_disk_graph(n, seed, radius)
    l0 = np.zeros((n, 1))
    for rounds in ROUNDS:
        _, psi = consensus.consensus_with_weights(l0, a, rounds, rule, method="sparse")
        psi = psi.toarray()
        beta = 1.0 / psi.max(axis=1)
        np.testing.assert_allclose(psi.sum(axis=1), 1.0)  # stochastic rows
        assert np.all(psi >= 0)
        assert np.all(beta[:, None] * psi <= 1.0 + 1e-12)  # each observation counted at most once
        assert np.all(beta <= n + 1e-9) and np.all(beta >= 1.0 - 1e-12)


def test_sparse_floodmax_equals_dense():
    for n, seed, radius in RANDOM_GRAPHS:
        a = random_disk_graph(n, seed, radius)
        np.testing.assert_array_equal(
            consensus.floodmax(sp.csr_matrix(a), 12), consensus.floodmax(a, 12)
        )


def test_sparse_disk_graph_equals_dense():
    rng = np.random.default_rng(15)
    for n in (0, 1, 5, 80):
        pos = rng.uniform(0, 5, size=(n, 2))
        active = rng.random(n) > 0.2
        for radius in (0.0, 0.7, 2.0, np.inf):
            dense = consensus.disk_graph(pos, radius, active)
            sparse = consensus.disk_graph(pos, radius, active, sparse=True)
            assert sp.issparse(sparse) and sparse.dtype == np.int8
            np.testing.assert_array_equal(sparse.toarray(), dense)
    # links at exactly the radius are kept (inclusive), as in the dense form
    pos = np.array([[0.0, 0.0], [1.5, 0.0], [3.0, 0.0]])
    np.testing.assert_array_equal(consensus.disk_graph(pos, 1.5, sparse=True).toarray(),
                                  consensus.disk_graph(pos, 1.5))


def test_auto_picks_sparse_for_large_or_sparse_input():
    a = random_disk_graph(consensus.AUTO_SPARSE_MIN, 16, 1.0)
    l0 = np.zeros((len(a), 2))
    _, psi = consensus.consensus_with_weights(l0, a, 2)
    assert sp.issparse(psi)
    _, psi = consensus.consensus_with_weights(l0[:10], a[:10, :10], 2)
    assert not sp.issparse(psi)
    _, psi = consensus.consensus_with_weights(l0[:10], sp.csr_matrix(a[:10, :10]), 2)
    assert sp.issparse(psi)


def test_sparse_adjacency_validation():
    l0 = np.zeros((3, 2))
    bad = {
        "square": sp.csr_matrix(np.zeros((3, 2))),
        "0 or 1": sp.csr_matrix(np.full((3, 3), 0.5) * (1 - np.eye(3))),
        "symmetric": sp.csr_matrix(np.triu(np.ones((3, 3)), 1)),
        "self loops": sp.csr_matrix(np.eye(3)),
    }
    for msg, adj in bad.items():
        with pytest.raises(ValueError, match=msg):
            consensus.belief_consensus(l0, adj, 1)
    with pytest.raises(ValueError, match="expected shape"):
        consensus.belief_consensus(l0, sp.csr_matrix((4, 4)), 1)
    with pytest.raises(ValueError, match="method"):
        consensus.belief_consensus(l0, np.zeros((3, 3)), 1, method="fast")
    # duplicate COO entries summing to 2 are not a 0/1 matrix
    dup = sp.coo_matrix((np.ones(4), ([0, 0, 1, 1], [1, 1, 0, 0])), shape=(3, 3))
    with pytest.raises(ValueError, match="0 or 1"):
        consensus.belief_consensus(l0, dup, 1)


def test_block_disk_graph_is_the_worlds_disk_graphs_on_the_diagonal():
    rng = np.random.default_rng(17)
    pos = rng.uniform(0, 4, size=(5, 9, 2))
    active = rng.random((5, 9)) > 0.2
    for act in (None, active):
        big = consensus.block_disk_graph(pos, 1.3, act)
        assert sp.issparse(big) and big.dtype == np.int8 and big.shape == (45, 45)
        blocks = [consensus.disk_graph(pos[w], 1.3, None if act is None else act[w]) for w in range(5)]
        np.testing.assert_array_equal(big.toarray(), block_diagonal(blocks).toarray())
    # and consensus over it is each world's consensus
    l0 = rng.normal(size=(45, 3))
    ls, bs = consensus.belief_consensus(l0, big, 4)
    for w in range(5):
        ld, bd = consensus.belief_consensus(l0[9 * w : 9 * w + 9], blocks[w], 4, method="dense")
        np.testing.assert_allclose(ls[9 * w : 9 * w + 9], ld, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(bs[9 * w : 9 * w + 9], bd, rtol=1e-12)


# --------------------------------------------------------------------- world-batched dense form
@pytest.mark.parametrize("rule", consensus.RULES)
@pytest.mark.parametrize("rounds", ROUNDS)
def test_world_consensus_is_the_dense_form_in_every_world(rule, rounds):
    """Worlds stacked on a leading axis, with absent (linkless) robots: each world's result is
    the dense reference run on that world alone."""
    rng = np.random.default_rng(rounds)
    n_worlds, n = 5, 9
    pos = rng.uniform(0, 5, size=(n_worlds, n, 2))
    present = rng.random((n_worlds, n)) > 0.2
    adj = np.stack([consensus.disk_graph(pos[w], 2.0, present[w]) for w in range(n_worlds)])
    l0 = rng.normal(size=(n_worlds, n, 4, 3))
    lpi, beta = consensus.world_consensus(l0, adj, rounds, rule)
    assert lpi.shape == l0.shape and beta.shape == (n_worlds, n)
    for w in range(n_worlds):
        ld, bd = consensus.belief_consensus(l0[w], adj[w], rounds, rule, method="dense")
        np.testing.assert_allclose(lpi[w], ld, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(beta[w], bd, rtol=1e-12)


def test_world_consensus_refuses_bad_input():
    l0 = np.zeros((2, 3, 4))
    good = np.zeros((2, 3, 3), dtype=np.int8)
    one_way = good.copy()
    one_way[1, 0, 1] = 1
    loop = good.copy()
    loop[0, 2, 2] = 1
    for adj, match in ((good[:1], "shape"), (good + 2, "0 or 1"), (one_way, "symmetric"),
                       (loop, "self loops")):
        with pytest.raises(ValueError, match=match):
            consensus.world_consensus(l0, adj, 2)
    with pytest.raises(ValueError, match="rule"):
        consensus.world_consensus(l0, good, 2, rule="gossip")
    with pytest.raises(ValueError, match="finite"):
        consensus.world_consensus(np.full((2, 3, 4), np.nan), good, 2)
