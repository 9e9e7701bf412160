"""The compiled consensus of many small networks against its numpy oracles (``oracle_consensus``).

Disk graphs, weights ``psi`` (eq. 15, 17) and ``log pi`` (eq. 18 in log form) per world, the
reuse of ``psi`` between a step's observed and next sampled consensus, and the independence of
the results from the number of numba threads.
"""


import numpy as np
import pytest
import scipy.sparse as sp

from infogather_env import _engine_phases, consensus, infogather_v0
from tests.oracles import oracle_consensus as oracle
from tests.threads import run_with_two_numba_threads

ROUNDS = (0, 1, 3, 10)


def random_worlds(seed, n_worlds=6, n=9, radius=2.0, present=0.8, features=(4, 3)):
    """Positions, membership, disk graphs and log beliefs of ``n_worlds`` random worlds."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 5, size=(n_worlds, n, 2))
    member = rng.random((n_worlds, n)) < present
    adj = oracle.disk_graphs(pos, member, radius)
    l0 = -rng.exponential(size=(n_worlds, n, *features))  # log-likelihoods: negative
    return pos, member, adj, l0


# --------------------------------------------------------------------------- disk graphs
@pytest.mark.parametrize("seed", range(4))
def test_disk_graphs_equal_the_numpy_form_and_count_neighbours(seed):
    pos, member, adj, _ = random_worlds(seed, n_worlds=5, n=12, radius=1.5 + 0.3 * seed)
    kernel, degree = consensus.disk_graphs(pos, member, 1.5 + 0.3 * seed)
    assert kernel.dtype == np.int8 and degree.dtype == np.int64
    np.testing.assert_array_equal(kernel, adj)
    np.testing.assert_array_equal(degree, adj.sum(axis=2))
    assert adj.any() and not adj.all()  # neither empty nor complete: the test can tell


def test_disk_graph_radius_is_inclusive():
    """Robots exactly ``comm_radius`` apart are linked; a hair further they are not."""
    # squared distances 25 = 5^2 and 0.25 = 0.5^2 exactly in binary floating point
    pos = np.array([[[0.0, 0.0], [3.0, 4.0], [10.0, 10.0], [10.5, 10.0]]])
    member = np.ones((1, 4), dtype=bool)
    for radius, links in ((5.0, {(0, 1)}), (0.5, {(2, 3)}), (np.nextafter(0.5, 0.0), set())):
        adj, degree = consensus.disk_graphs(pos, member, radius)
        got = {(i, j) for i, j in zip(*np.nonzero(adj[0])) if i < j}
        if radius == 5.0:
            links = {(0, 1), (2, 3)}  # 0.5 apart is within 5 too
        assert got == links, radius
        np.testing.assert_array_equal(degree[0], adj[0].sum(axis=1))
    # the single-network and sparse forms agree on the boundary
    for radius in (5.0, 0.5):
        np.testing.assert_array_equal(consensus.disk_graphs(pos, member, radius)[0][0],
                                      consensus.disk_graph(pos[0], radius))
        np.testing.assert_array_equal(consensus.disk_graph(pos[0], radius, sparse=True).toarray(),
                                      consensus.disk_graph(pos[0], radius))


def test_disk_graphs_refuse_bad_shapes():
    with pytest.raises(ValueError, match="positions"):
        consensus.disk_graphs(np.zeros((2, 3)), np.ones((2, 3), bool), 1.0)
    with pytest.raises(ValueError, match="member"):
        consensus.disk_graphs(np.zeros((2, 3, 2)), np.ones((2, 4), bool), 1.0)


def test_block_adjacency_is_the_live_robots_block_diagonal_graph():
    pos, member, adj, _ = random_worlds(3, n_worlds=4, n=10, radius=2.5)
    kernel, degree = consensus.disk_graphs(pos, member, 2.5)
    flat = np.flatnonzero(member.ravel())
    block = consensus.block_adjacency(kernel, degree, flat)
    assert sp.issparse(block) and block.has_canonical_format
    expect = sp.block_diag(list(adj)).toarray()[np.ix_(flat, flat)]  # the numpy oracle's graphs
    np.testing.assert_array_equal(block.toarray(), expect)
    assert expect.any()


@pytest.mark.parametrize("seed", range(3))
def test_disk_graph_shapes_are_the_numpy_oracle(seed):
    """One network (dense and CSR) and the block-diagonal worlds: the oracle's links exactly."""
    pos, member, adj, _ = random_worlds(seed, n_worlds=3, n=11, radius=1.8)
    for w in range(3):
        for active in (None, member[w]):
            expect = oracle.disk_graphs(pos[w : w + 1], np.ones((1, 11), bool) if active is None
                                        else member[w : w + 1], 1.8)[0]
            dense = consensus.disk_graph(pos[w], 1.8, active)
            csr = consensus.disk_graph(pos[w], 1.8, active, sparse=True)
            assert dense.dtype == np.int8 and csr.dtype == np.int8 and csr.has_canonical_format
            np.testing.assert_array_equal(dense, expect)
            np.testing.assert_array_equal(csr.toarray(), expect)
    block = consensus.block_disk_graph(pos, 1.8, member)
    assert block.has_canonical_format and block.shape == (33, 33)
    np.testing.assert_array_equal(block.toarray(), sp.block_diag(list(adj)).toarray())
    assert adj.any() and not adj.all()
    with pytest.raises(ValueError, match="positions"):
        consensus.disk_graph(np.zeros((4, 3)), 1.0)
    with pytest.raises(ValueError, match="active"):
        consensus.disk_graph(np.zeros((4, 2)), 1.0, active=np.ones(3, bool))


# --------------------------------------------------------------------------- dense weights
@pytest.mark.parametrize("rule", consensus.RULES)
@pytest.mark.parametrize("rounds", ROUNDS)
def test_world_consensus_equals_the_numpy_oracle(rule, rounds):
    """Absent robots included: their rows keep their own belief with beta = 1."""
    _, member, adj, l0 = random_worlds(rounds)
    lpi, beta = consensus.world_consensus(l0, adj, rounds, rule)
    lo, bo = oracle.world_consensus(l0, adj, rounds, rule)
    np.testing.assert_allclose(lpi, lo, rtol=1e-12, atol=0)
    np.testing.assert_allclose(beta, bo, rtol=1e-12, atol=0)
    absent = ~member
    assert absent.any()
    np.testing.assert_array_equal(lpi[absent], l0[absent])
    np.testing.assert_array_equal(beta[absent], 1.0)
    assert np.all(beta >= 1.0) and np.all(beta <= member.sum(axis=1, keepdims=True) + 1e-12)
    if rounds:
        assert np.any(beta > 1.0)  # some robots did combine beliefs


@pytest.mark.parametrize("rule", consensus.RULES)
@pytest.mark.parametrize("rounds", ROUNDS)
def test_rows_of_live_robots_equal_the_oracle(rule, rounds):
    """The engine's input: only the live robots' rows, with their flat world-major indices."""
    _, member, adj, l0 = random_worlds(10 + rounds, features=(7,))
    flat = np.flatnonzero(member.ravel())
    rows = l0.reshape(-1, 7)[flat]
    weights = consensus.world_weights(adj, rounds, rule)
    lpi, beta = consensus.apply_world_weights(weights, rows, flat)
    lo, bo = oracle.world_consensus(l0, adj, rounds, rule)
    np.testing.assert_allclose(lpi, lo.reshape(-1, 7)[flat], rtol=1e-12, atol=0)
    np.testing.assert_allclose(beta, bo.ravel()[flat], rtol=1e-12, atol=0)
    np.testing.assert_allclose(weights.psi, oracle.world_weights(adj, rounds, rule), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("rule", consensus.RULES)
def test_disconnected_worlds_are_their_components_alone(rule):
    """Two components in one world: each is the oracle run on that component only."""
    comp_a = np.ones((3, 3), dtype=np.int8) - np.eye(3, dtype=np.int8)
    comp_b = np.diag(np.ones(3, dtype=np.int8), 1) + np.diag(np.ones(3, dtype=np.int8), -1)  # path of 4
    adj = np.zeros((1, 7, 7), dtype=np.int8)
    adj[0, :3, :3], adj[0, 3:, 3:] = comp_a, comp_b
    l0 = -np.random.default_rng(1).exponential(size=(1, 7, 5))
    lpi, beta = consensus.world_consensus(l0, adj, 3, rule)
    for part, rows in ((comp_a, slice(0, 3)), (comp_b, slice(3, 7))):
        lo, bo = oracle.world_consensus(l0[:, rows], part[None], 3, rule)
        np.testing.assert_allclose(lpi[:, rows], lo, rtol=1e-12, atol=0)
        np.testing.assert_allclose(beta[:, rows], bo, rtol=1e-12, atol=0)
    assert np.all(beta[0, :3] <= 3 + 1e-12) and np.all(beta[0, 3:] <= 4 + 1e-12)


@pytest.mark.parametrize("n", [2, 5, 9])
def test_lemma2_complete_graph_gives_the_exact_sum_after_one_round(n):
    adj = np.broadcast_to(np.ones((n, n), dtype=np.int8) - np.eye(n, dtype=np.int8), (3, n, n))
    l0 = -np.random.default_rng(n).exponential(size=(3, n, 6))
    lpi, beta = consensus.world_consensus(l0, adj, 1)
    np.testing.assert_allclose(beta, n, rtol=1e-14)
    total = np.broadcast_to(l0.sum(axis=1, keepdims=True), l0.shape)
    np.testing.assert_allclose(beta[..., None] * lpi, total, rtol=1e-12)


def test_world_weights_refuse_bad_input():
    good = np.zeros((2, 3, 3), dtype=np.int8)
    with pytest.raises(ValueError, match="rule"):
        consensus.world_weights(good, 1, rule="gossip")
    with pytest.raises(ValueError, match="n_rounds"):
        consensus.world_weights(good, -1)
    with pytest.raises(ValueError, match="adjacency"):
        consensus.world_weights(np.zeros((2, 3, 4)), 1)
    weights = consensus.world_weights(good, 1)
    with pytest.raises(ValueError, match="log_pi0"):
        consensus.apply_world_weights(weights, np.zeros((2, 4)), np.array([0, 1, 2]))
    with pytest.raises(ValueError, match="flat"):
        consensus.apply_world_weights(weights, np.zeros((1, 4)), np.array([6]))
    with pytest.raises(ValueError, match="finite"):
        consensus.apply_world_weights(weights, np.full((6, 4), np.nan))
    linked = good.copy()
    linked[1, 0, 2] = linked[1, 2, 0] = 1  # robot 5 of the flat axis is linked, but not a row
    with pytest.raises(ValueError, match="flat"):
        consensus.apply_world_weights(consensus.world_weights(linked, 1), np.zeros((5, 4)), np.arange(5))


# --------------------------------------------------------------------------- reuse of psi
@pytest.mark.parametrize("rule", consensus.RULES)
def test_weights_are_kept_for_unchanged_graphs_and_recomputed_for_changed_ones(rule):
    _, member, adj, _ = random_worlds(4, n_worlds=5)
    first = consensus.world_weights(adj, 3, rule)
    assert consensus.world_weights(adj.copy(), 3, rule, previous=first) is first
    changed = adj.copy()
    i, j = np.argwhere(changed[2])[0]
    changed[2, i, j] = changed[2, j, i] = 0  # one link of world 2 drops (a failure, say)
    again = consensus.world_weights(changed, 3, rule, previous=first)
    fresh = consensus.world_weights(changed, 3, rule)
    np.testing.assert_array_equal(again.psi, fresh.psi)
    np.testing.assert_array_equal(again.beta, fresh.beta)
    assert not np.array_equal(again.psi[2], first.psi[2])
    # other rounds or rules never reuse
    other = consensus.world_weights(adj, 4, rule, previous=first)
    np.testing.assert_array_equal(other.psi, consensus.world_weights(adj, 4, rule).psi)


def test_sparse_weights_are_kept_for_the_same_graph_only():
    a = oracle.disk_graphs(np.random.default_rng(2).uniform(0, 6, (1, 40, 2)), np.ones((1, 40), bool), 1.5)[0]
    first = consensus.sparse_weights(sp.csr_matrix(a), 3)
    assert consensus.sparse_weights(sp.csr_matrix(a), 3, previous=first) is first
    b = a.copy()
    i, j = np.argwhere(b)[0]
    b[i, j] = b[j, i] = 0
    again = consensus.sparse_weights(sp.csr_matrix(b), 3, previous=first)
    assert again is not first
    l0 = -np.random.default_rng(3).exponential(size=(40, 5))
    lpi, beta = consensus.apply_sparse_weights(again, l0)
    ld, bd = consensus.belief_consensus(l0, b, 3, method="dense")
    np.testing.assert_allclose(lpi, ld, rtol=1e-12)
    np.testing.assert_allclose(beta, bd, rtol=1e-12)


def _trajectory(venv, steps, seed=3):
    obs, infos = venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs, infos["beta"]]
    for _ in range(steps):
        obs, rew, *_, infos = venv.step(rng.uniform(-1, 1, (venv.num_envs, len(venv.possible_agents), 2)))
        out += [obs, rew, infos["beta"], venv._state.log_weights.copy()]
    return out


REUSE_CASES = [
    {"scenario": "indoor", "failures": {"robot_1": 2, "robot_3": 4}},
    {"scenario": "swarm100", "n_robots": 8, "release_interval": 2, "failures": {"robot_0": 3}},
    {"scenario": "indoor", "consensus_rule": "metropolis", "n_consensus_rounds": 4,
     "failures": {"robot_4": 3}},
]


@pytest.mark.parametrize("kw", REUSE_CASES, ids=["failures", "release-failure", "metropolis"])
@pytest.mark.parametrize("sparse", [False, True], ids=["dense", "sparse"])
def test_reused_weights_give_the_recomputed_results(monkeypatch, kw, sparse):
    """A step's two consensus runs share psi unless a failure or release changed the graph."""
    if sparse:
        monkeypatch.setattr(consensus, "AUTO_SPARSE_MIN", 4)
    kw = {**kw, "n_state_samples": 40, "n_obs_samples": 40, "max_cycles": 7}
    recomputed = {}

    def counting(f):
        def wrapper(*args, previous=None, **kwargs):
            weights = f(*args, previous=previous, **kwargs)
            recomputed["fresh"] = recomputed.get("fresh", 0) + (weights is not previous)
            recomputed["calls"] = recomputed.get("calls", 0) + 1
            return weights
        return wrapper

    monkeypatch.setattr(consensus, "world_weights", counting(consensus.world_weights))
    monkeypatch.setattr(consensus, "sparse_weights", counting(consensus.sparse_weights))
    reused = _trajectory(infogather_v0.vector_env(3, **kw), 9)
    counts = dict(recomputed)
    assert 0 < counts["fresh"] < counts["calls"]  # some consensus runs reused psi, not all

    def never_reuse(f):
        return lambda *args, previous=None, **kwargs: f(*args, **kwargs)

    monkeypatch.setattr(consensus, "world_weights", never_reuse(consensus.world_weights))
    monkeypatch.setattr(consensus, "sparse_weights", never_reuse(consensus.sparse_weights))
    fresh = _trajectory(infogather_v0.vector_env(3, **kw), 9)
    for a, b in zip(reused, fresh):
        np.testing.assert_array_equal(a, b)


def test_a_failure_between_the_two_consensus_runs_recomputes_its_world():
    """At the failing step the sampled consensus sees a graph without the failed robot."""
    venv = infogather_v0.vector_env(2, scenario="indoor", failures={"robot_2": 2}, comm_radius=100.0,
                                    n_state_samples=30, n_obs_samples=30)
    venv.reset(seed=0)
    state = venv._state
    venv.step(np.zeros((2, 5, 2)))
    observed_graph = None

    original = _engine_phases._consensus

    def spy(config, adjacency, degree, l0, flat, previous=None):
        nonlocal observed_graph
        out = original(config, adjacency, degree, l0, flat, previous)
        if observed_graph is None:
            observed_graph = adjacency.copy()
        else:  # the sampled consensus: robot 2 has left every world's graph
            assert not adjacency[:, 2].any() and observed_graph[:, 2].any()
            np.testing.assert_array_equal(out[2].psi, consensus.world_weights(adjacency, out[2].n_rounds,
                                                                              out[2].rule).psi)
            assert out[2] is not previous
        return out

    _engine_phases._consensus = spy
    try:
        venv.step(np.zeros((2, 5, 2)))
    finally:
        _engine_phases._consensus = original
    assert observed_graph is not None and not state.active[:, 2].any()


# --------------------------------------------------------------------------- threads
_THREADS_SCRIPT = r"""
import sys
import numba
import numpy as np
from tests.oracles import oracle_consensus as oracle
from infogather_env import _consensus_kernels as kernels, consensus, engine, infogather_v0

assert numba.config.NUMBA_NUM_THREADS == 2, numba.config.NUMBA_NUM_THREADS
seen = []
kernels.run(lambda: seen.append(numba.get_num_threads()), kernels.PARALLEL_MIN_WORK - 1)
kernels.run(lambda: seen.append(numba.get_num_threads()), kernels.PARALLEL_MIN_WORK)
assert seen == [1, 2] and numba.get_num_threads() == 2, seen  # small work on the calling thread
kernels.PARALLEL_MIN_WORK = 0  # every kernel below through its parallel loop
rng = np.random.default_rng(0)
pos = rng.uniform(0, 5, (40, 9, 2))
member = rng.random((40, 9)) < 0.8
l0 = -rng.exponential(size=(40, 9, 30))
flat = np.flatnonzero(member.ravel())
kernel = {}
for n in (1, 2):
    numba.set_num_threads(n)
    adj, degree = consensus.disk_graphs(pos, member, 2.0)
    block = consensus.block_adjacency(adj, degree, flat)
    parts = [adj, degree, block.indptr, block.indices]
    for rule in consensus.RULES:
        weights = consensus.world_weights(adj, 5, rule)
        lpi, beta = consensus.apply_world_weights(weights, l0.reshape(-1, 30)[flat], flat)
        parts += [weights.psi, lpi, beta]
    kernel[n] = parts
for a, b in zip(kernel[1], kernel[2]):
    assert a.dtype == b.dtype and np.array_equal(a, b), "kernel results depend on the threads"
np.testing.assert_allclose(kernel[1][4], oracle.world_weights(kernel[1][0], 5), rtol=1e-12, atol=1e-15)
seen = []
original = engine.step


def spy(*args, **kwargs):
    seen.append(numba.get_num_threads())
    return original(*args, **kwargs)


engine.step = spy
single = infogather_v0.parallel_env(threads=1, n_state_samples=20, n_obs_samples=20)
single.reset(seed=0)
single.step({a: np.zeros(2) for a in single.agents})
assert seen == [1] and numba.get_num_threads() == 2, seen
runs = {}
for threads in (1, 2):
    venv = infogather_v0.vector_env(4, scenario="indoor", threads=threads, n_state_samples=40,
                                    n_obs_samples=40, failures={"robot_1": 3})
    obs, infos = venv.reset(seed=11)
    out = [obs, infos["beta"]]
    acts = np.random.default_rng(1).uniform(-1, 1, (6, 4, 5, 2))
    for a in acts:
        obs, rew, term, trunc, infos = venv.step(a)
        out += [obs, rew, infos["beta"], infos["entropy_bits"]]
    runs[threads] = out
    assert numba.get_num_threads() == 2  # restored after reset and step
assert seen[1:] == [1] * 6 + [2] * 6, seen
for a, b in zip(runs[1], runs[2]):
    assert np.array_equal(a, b), "env results depend on threads"
print("same")
"""


def test_results_are_bit_identical_on_one_and_two_threads():
    """NUMBA_NUM_THREADS=2 in a fresh process: kernels at 1 and 2 threads, envs at threads=1, 2."""
    assert run_with_two_numba_threads(_THREADS_SCRIPT).strip().endswith("same")


@pytest.mark.parametrize("bad", [0, -1, 1.5, "2", True, 10**6])
def test_threads_refuses_bad_values(bad):
    with pytest.raises(ValueError, match="threads"):
        infogather_v0.vector_env(2, threads=bad)
    with pytest.raises(ValueError, match="threads"):
        infogather_v0.parallel_env(threads=bad)


def test_kernel_threads_none_keeps_the_callers_setting():
    import numba

    from infogather_env._blas import kernel_threads

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs two numba threads")
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        with kernel_threads(None):
            assert numba.get_num_threads() == 1  # a sweep worker's share is kept
        with kernel_threads(2):
            assert numba.get_num_threads() == 2
        assert numba.get_num_threads() == 1
    finally:
        numba.set_num_threads(before)
