import numpy as np
import pytest

from infogather_env import belief, sensors
from infogather_env.exact import ExactFilter, FactoredFilter
from infogather_env.world import Partition


def test_systematic_resampling_is_unbiased():
    rng = np.random.default_rng(0)
    n = 50
    w = rng.dirichlet(np.ones(n) * 0.5, size=1)
    counts = np.zeros(n)
    trials = 4000
    for _ in range(trials):
        idx = belief.systematic_resample(w, rng)[0]
        c = np.bincount(idx, minlength=n)
        # each count is floor(N w) or ceil(N w)
        assert np.all(c >= np.floor(n * w[0]) - 1e-9) and np.all(c <= np.ceil(n * w[0]) + 1e-9)
        counts += c
    # With one uniform offset, index j gets floor(n w_j) offspring plus a Bernoulli(frac(n w_j)):
    # E[count] = n w_j exactly and Var <= 1/4, so the mean over the trials has sd <= 0.5 / sqrt(trials)
    # = 0.0079. The tolerance is 5 sd (two-sided 5.7e-7 per index, < 3e-5 over the 50 indices).
    tol = 5 * 0.5 / np.sqrt(trials)
    np.testing.assert_allclose(counts / trials, n * w[0], atol=tol)


def test_batched_resampling_equals_row_by_row():
    rng = np.random.default_rng(1)
    w = rng.dirichlet(np.ones(30), size=7)
    idx = belief.systematic_resample(w, np.random.default_rng(5))
    u = np.random.default_rng(5).random((7, 1))
    for i in range(7):
        ref = np.searchsorted(np.cumsum(w[i]) / w[i].sum(), (u[i] + np.arange(30)) / 30, side="right")
        np.testing.assert_array_equal(idx[i], np.minimum(ref, 29))


def test_draw_indices_frequencies_and_common_random_numbers():
    rng = np.random.default_rng(2)
    w = np.array([[0.1, 0.2, 0.7], [0.5, 0.25, 0.25]])
    n = 100_000
    idx = belief.draw_indices(np.log(w), n, rng)
    # a frequency of n draws has sd sqrt(p (1 - p) / n) <= 0.5 / sqrt(n) = 0.0016: 5 sd = 0.0079
    tol = 5 * 0.5 / np.sqrt(n)
    for i in range(2):
        np.testing.assert_allclose(np.bincount(idx[i], minlength=3) / n, w[i], atol=tol)
    same = np.log(np.array([[0.3, 0.3, 0.4]] * 4))
    idx = belief.draw_indices(same, 1000, rng, common=True)
    assert all(np.array_equal(idx[0], idx[i]) for i in range(4))
    idx = belief.draw_indices(same, 1000, rng, common=False)
    # independent draws agree at one l with probability 0.3^2 + 0.3^2 + 0.4^2 = 0.34: all 1000
    # agree with probability 0.34^1000
    assert not np.array_equal(idx[0], idx[1])


def test_propagate_transition_model():
    rng = np.random.default_rng(3)
    states = np.zeros((2, 50_000, 2), dtype=np.int8)
    out = belief.propagate(states, 0.9, 3, rng)
    n = states.size  # independent cells: a frequency p has sd sqrt(p (1 - p) / n); 5 sd allowed
    assert (out != 0).mean() == pytest.approx(0.1, abs=5 * np.sqrt(0.1 * 0.9 / n))
    # uniform over the other values
    assert (out == 1).mean() == pytest.approx(0.05, abs=5 * np.sqrt(0.05 * 0.95 / n))
    assert np.array_equal(belief.propagate(states, 1.0, 3, rng), states)


def test_marginals_and_entropy():
    states = np.array([[[0, 1], [1, 1], [0, 0], [1, 0]]], dtype=np.int8)
    lw = np.log(np.array([[0.1, 0.2, 0.3, 0.4]]))
    m = belief.marginals(states, lw, 2)
    np.testing.assert_allclose(m[0, :, 1], [0.6, 0.3])
    np.testing.assert_allclose(m.sum(-1), 1.0)
    h = belief.entropy_bits(m)
    ref = sum(-p * np.log2(p) - (1 - p) * np.log2(1 - p) for p in (0.6, 0.3))
    assert h[0] == pytest.approx(ref)
    uniform = np.full((3, 10, 2), 0.5)
    np.testing.assert_allclose(belief.entropy_bits(uniform), 10.0)


def test_sir_weights_then_propagate_then_resample():
    rng = np.random.default_rng(4)
    states, lw = belief.init_samples(2, 200, 3, 2, rng)
    log_p = rng.normal(size=(2, 200))
    s1, w1, res = belief.sir_update(states, lw, log_p, 1.0, 2, rng, threshold=0.0)
    assert not res.any()
    np.testing.assert_allclose(np.exp(w1), np.exp(lw + log_p) / np.exp(lw + log_p).sum(1, keepdims=True))
    np.testing.assert_array_equal(s1, states)
    # log-normal weights with sigma = 5: ESS / n_x ~ exp(-sigma^2) = e^-25, far below the threshold
    s2, w2, res = belief.sir_update(states, lw, 5 * log_p, 1.0, 2, rng, threshold=0.5)
    assert res.all()
    np.testing.assert_allclose(w2, -np.log(200))


def test_particle_filter_tracks_exact_posterior():
    """SIR with exact likelihoods follows the exact Bayes filter on a 4-cell world."""
    rng = np.random.default_rng(5)
    cells = [np.array([[x, 0], [x + 1, 0], [x + 1, 1], [x, 1]], float) for x in range(4)]
    part = Partition.from_polygons(cells)
    sens = sensors.SensorArray(part.centers, [1.5, 1.8], [0.9, 0.8], 0.5)
    stay, nx, V = 0.95, 5000, 2
    truth = np.array([1, 0, 1, 1], dtype=np.int8)
    exact = ExactFilter(4, V, stay)
    states, lw = belief.init_samples(1, nx, 4, V, rng)
    errors = []
    for k in range(25):
        pos = np.array([[0.5 + 0.12 * k, 0.5], [3.5 - 0.12 * k, 0.5]])
        q = sens.accuracy(pos)
        y = sensors.sample_observations(np.broadcast_to(truth, (2, 4)), q, V, rng)
        table = sensors.observation_log_likelihood(y, q, V).sum(0)  # centralized likelihood (eq. 6)
        log_p = belief.one_hot(states, V) @ table
        states, lw, _ = belief.sir_update(states, lw, log_p, stay, V, rng)
        exact.update(y, q)
        exact.predict()
        m = belief.marginals(states, lw, V)[0]
        errors.append(np.abs(m - exact.marginals()).mean())
    # Monte Carlo error of a marginal estimated from a weighted set of effective size >= 0.5 n_x
    # (the resampling threshold): sd <= 0.5 / sqrt(0.5 n_x) = 0.01, so E|error| <= 0.8 sd = 0.008.
    # The bounds allow 5 sd on the mean over the steps and 10 sd on the worst step (resampling and
    # the transition add some variance from step to step; the mixing at stay = 0.95 bounds it).
    sd = 0.5 / np.sqrt(0.5 * nx)
    assert np.mean(errors) < 5 * sd
    assert max(errors) < 10 * sd


def test_exact_and_factored_filters_agree():
    rng = np.random.default_rng(6)
    nw, V = 5, 3
    ex, fa = ExactFilter(nw, V, 0.9), FactoredFilter(nw, V, 0.9)
    assert ex.joint_entropy_bits() == pytest.approx(nw * np.log2(V))
    for _ in range(6):
        q = rng.uniform(1 / V, 0.95, size=(3, nw))
        y = rng.integers(0, V, size=(3, nw))
        ex.update(y, q)
        fa.update(y, q)
        np.testing.assert_allclose(ex.marginals(), fa.marginals(), atol=1e-12)
        ex.predict()
        fa.predict()
        np.testing.assert_allclose(ex.marginals(), fa.marginals(), atol=1e-12)
    # a product posterior: joint entropy equals the sum of the marginal entropies
    assert ex.joint_entropy_bits() == pytest.approx(ex.marginal_entropy_bits())
    assert ex.marginal_entropy_bits() == pytest.approx(fa.marginal_entropy_bits())


def test_exact_filter_against_brute_force_bayes():
    """Two binary cells, one observation: posterior from the joint table by hand."""
    q = np.array([[0.9, 0.6]])
    y = np.array([[1, 0]])
    ex = ExactFilter(2, 2, 1.0)
    ex.update(y, q)
    lik = np.empty((2, 2))
    for a in range(2):
        for b in range(2):
            lik[a, b] = (0.9 if a == 1 else 0.1) * (0.6 if b == 0 else 0.4)
    np.testing.assert_allclose(ex.joint, lik / lik.sum())
    with pytest.raises(ValueError, match="n_cells"):
        ExactFilter(17, 2, 0.9)


def test_uniform_prior_is_stratified_and_starts_at_n_cells_bits():
    rng = np.random.default_rng(7)
    states, lw = belief.init_samples(4, 600, 10, 3, rng)
    m = belief.marginals(states, lw, 3)
    np.testing.assert_allclose(m, 1.0 / 3.0)  # every value equally often in every cell
    np.testing.assert_allclose(belief.entropy_bits(m), 10 * np.log2(3))
    # cells are drawn independently: pairs of cells are (close to) uniform over the 9 pairs.
    # Each cell holds every value 200 times in an independent order, so a pair's count is
    # hypergeometric (200 draws from 600 with 200 successes): variance
    # 200 (1/3) (2/3) (400 / 599) = 29.7, sd 5.45 counts = 0.0091 in frequency; 5 sd allowed.
    pairs = np.bincount((states[0, :, 0] * 3 + states[0, :, 1]).astype(int), minlength=9) / 600
    sd = np.sqrt(200 * (1 / 3) * (2 / 3) * (400 / 599)) / 600
    assert np.all(np.abs(pairs - 1 / 9) < 5 * sd)
    # and robots differ
    assert not np.array_equal(states[0], states[1])


def test_observed_log_likelihood_is_eq_21_by_hand():
    """log p[i]_j = beta[i] sum_m log pi[i][m V + x[i, j, m]] (eq. 21), small cases by hand."""
    # V = 2, two robots, two samples of two cells; log_pi rows: (m0 v0, m0 v1, m1 v0, m1 v1)
    states = np.array([[[0, 1], [1, 1]], [[0, 0], [1, 0]]], dtype=np.int8)
    log_pi = np.array([[-0.1, -2.3, -0.7, -0.4], [-1.0, -0.5, -0.2, -3.0]])
    beta = np.array([2.5, 1.0])
    expected = [
        [2.5 * (-0.1 - 0.4), 2.5 * (-2.3 - 0.4)],  # robot 0: x = (0, 1), (1, 1)
        [1.0 * (-1.0 - 0.2), 1.0 * (-0.5 - 0.2)],  # robot 1: x = (0, 0), (1, 0)
    ]
    out = belief.observed_log_likelihood(states, log_pi, beta, 2)
    assert out.shape == (2, 2)
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-15)
    # beta scales linearly (dropping it is not a no-op)
    np.testing.assert_allclose(
        belief.observed_log_likelihood(states, log_pi, np.ones(2), 2)[0], [-0.5, -2.7], atol=1e-15
    )
    # V = 3, one robot: rows (m0 v0, m0 v1, m0 v2, m1 v0, m1 v1, m1 v2)
    states3 = np.array([[[2, 0], [1, 2]]], dtype=np.int8)
    log_pi3 = -np.arange(1.0, 7.0)[None]
    out3 = belief.observed_log_likelihood(states3, log_pi3, np.array([0.5]), 3)
    np.testing.assert_allclose(out3, [[0.5 * (-3 - 4), 0.5 * (-2 - 6)]], atol=1e-15)
