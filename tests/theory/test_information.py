import itertools

import numpy as np
import pytest

from infogather_env import belief, consensus, information, scenarios, sensors
from infogather_env.world import Partition
from tests.oracles import oracle_information as oracle

LOG2E = information.LOG2E


def square_cells(n, size=1.0):
    return Partition.from_polygons(
        [np.array([[x, 0], [x + size, 0], [x + size, size], [x, size]], float) for x in range(n)]
    )


def build(part, radii, pmax, pos, nx, ny, V=2, rounds=1, comm=np.inf, seed=0, common=False,
          profile="quadratic"):
    """One step's sampled consensus, as the env does it."""
    rng = np.random.default_rng(seed)
    nr = len(radii)
    sens = sensors.SensorArray(part.centers, radii, pmax, 1.0 / V, profile)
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
        # The prior is stratified (exactly half the x_j are 1), so the only randomness is the
        # number n_1 of samples y_l = 1, f = n_1 / n_y ~ Binomial(4000, 1/2) / 4000 (sd 0.008).
        # The estimate is the capacity 1 - h2(q) at f = 1/2 and symmetric in f <-> 1 - f, so its
        # error is second order, O((f - 1/2)^2) ~ 1e-4: over 12 other seeds per distance the
        # relative error stayed below 0.0007. 3 % is >= 40x that: it catches any real bias.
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
    assert ref > exact_joint_mi(sens.accuracy(pos)[:1, 0]) + 0.05  # exact values: robot 2 adds info
    # The estimate's randomness is the joint observation samples' pattern frequencies (3000
    # draws). Over 12 other seeds its relative error had mean -0.004 / +0.001 and sd 0.004 /
    # 0.010 (independent / common random numbers), at most 0.021: 3 % is 3 sd of the noisier
    # case, and a missing robot (the line above: >= 0.05 bits of ~0.6) is far outside it.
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
    u_slow, g_slow = oracle.evaluate(oracle.prepare(states, lw, y, lb, beta, pos, sens, V)[0], new)
    # exact same sums in another order: float64 rounding (~1e-13 relative) with margin
    np.testing.assert_allclose(u_new, u_slow, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(g_new, g_slow, rtol=1e-8, atol=1e-12)
    for i in range(4):
        assert u_k[i] == pytest.approx(reference_utility(sens, states, lw, y, lb, beta, pos[i], i, pos[i], V))
        ref = reference_utility(sens, states, lw, y, lb, beta, pos[i], i, new[i], V)
        assert u_new[i] == pytest.approx(ref, rel=1e-9, abs=1e-12)
    # at c_k, U = sum_j w_j KL(p̌_j || m) with m = sum_j w_j p̌_j: >= 0 (Gibbs), up to rounding
    assert np.all(u_k >= -1e-12)
    # evaluating a subset uses only those robots' data
    u_sub, _ = information.evaluate(field, new[[2, 0]], robots=[2, 0])
    np.testing.assert_allclose(u_sub, u_new[[2, 0]])


def near_edge(sens, pos, tol):
    d = np.linalg.norm(pos[:, None] - sens.centers[None], axis=-1)
    return np.any(np.abs(d - sens.radii[:, None]) < tol, axis=1)


def near_centre(sens, pos, tol):
    d = np.linalg.norm(pos[:, None] - sens.centers[None], axis=-1)
    return np.any(d < tol, axis=1)


@pytest.mark.parametrize("profile", sensors.PROFILES)
@pytest.mark.parametrize("V", [2, 3])
@pytest.mark.parametrize("name", ["indoor", "outdoor"])
def test_gradient_equals_finite_differences(name, V, profile):
    sc = scenarios.get(name)
    rng = np.random.default_rng(11)
    (x0, y0), (x1, y1) = sc.partition.bounds
    pos = rng.uniform([x0, y0], [x1, y1], size=(sc.n_robots, 2))
    n = 300 if name == "indoor" else 150
    sens, states, lw, y, lb, beta = build(
        sc.partition, sc.sensor_radii, sc.max_accuracy, pos, n, n, V=V, rounds=3,
        comm=sc.comm_radius, profile=profile,
    )
    field, _, g_k = information.prepare(states, lw, y, lb, beta, pos, sens, V)
    scale = max(sc.sensor_radii)
    h = 1e-6 * scale
    for trial in range(3):
        # trial 0: at c_k against prepare's gradient; then at c != c_k against evaluate's
        c = pos if trial == 0 else pos + rng.normal(0, 0.2 * scale, size=pos.shape)
        # q is only once differentiable across a footprint's edge ("quadratic") and at a cell's
        # centre ("smooth_edge": a cone): central differences straddling either are no derivative
        keep = ~near_edge(sens, c, 10 * h) & ~near_centre(sens, c, 10 * h)
        u, g = information.evaluate(field, c)
        if trial == 0:
            np.testing.assert_allclose(g, g_k, rtol=1e-9, atol=1e-14)  # same function: rounding
        fd = np.zeros_like(g)
        for k in range(2):
            e = np.zeros(2)
            e[k] = h
            up, _ = information.evaluate(field, c + e, gradient=False)
            um, _ = information.evaluate(field, c - e, gradient=False)
            fd[:, k] = (up - um) / (2 * h)
        assert keep.sum() >= 3
        # central differences: truncation h^2 |d3U| / 6 ~ 1e-12 relative (U varies on the scale
        # of the sensor radius), rounding eps |U| / h ~ 1e-16 / 1e-6 = 1e-10 relative to
        # |U| / scale: rtol 1e-5 leaves a wide margin and still catches any wrong term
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
    # Over 12 other seeds dU/dx at c_k was -0.281 +- 0.0001 nats/m and U(c - 0.5 m) - U(c_k)
    # +0.117 +- 0.00005 nats: both signs hold by > 1000 sd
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


# --------------------------------------------------------------------------- batched vs oracle
def footprint_case(V, big, seed=5):
    """Robots with 0, 1 and several cells in reach, two at cell centres; ``big`` adds one robot
    that reaches every one of the 24 cells (K > 16)."""
    part = Partition.hexagonal(6, 4, 1.0)
    c = part.centers
    pos = np.array([[-20.0, -20.0], c[7], [3.1, 2.0], c[15]])
    radii = [1.0, 0.5, 0.9, 0.75]
    pmax = [0.9, 0.95, 0.8, 0.85]
    if big:
        pos = np.vstack([pos, [[3.4, 2.3]]])
        radii.append(6.0)
        pmax.append(0.9)
    sens, states, lw, y, lb, beta = build(part, radii, pmax, pos, 60, 50, V=V, rounds=2, comm=2.5,
                                          seed=seed)
    rng = np.random.default_rng(seed)
    lw = lw + rng.normal(0, 0.5, size=lw.shape)  # non-uniform weights
    lw -= np.log(np.exp(lw).sum(1, keepdims=True))
    shift = [[0.5, 0.0], [0.3, -0.1], [-0.4, 0.35], [0.0, 0.0], [0.2, 0.1]]
    moved = pos + shift[: len(pos)]
    moved[3] = c[16]  # from one cell centre to another
    return part, sens, states, lw, y, lb, beta, pos, moved


def n_footprint(sens, pos, V):
    return int((sens.accuracy(pos) != 1.0 / V).sum(axis=1).max())


def assert_rounding(a, b):
    """Equal to float64 rounding of sums of a few thousand terms."""
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * max(1.0, np.abs(b).max()))


#: kernel vs oracle, relative to the largest entry: float64 rounding of sums of a few thousand
#: terms in another order (~1e-14), and float32's rounding of the stored B' (~6e-8 per entry)
TOLERANCE = {"float64": 1e-12, "float32": 1e-5}


def assert_oracle(a, b, dtype="float64"):
    """``a`` (kernel) equals ``b`` (oracle) within the dtype's tolerance of ``b``'s largest entry."""
    a, b = np.asarray(a), np.asarray(b)
    assert np.all(np.isfinite(a))
    np.testing.assert_allclose(a, b, rtol=0, atol=TOLERANCE[dtype] * max(np.abs(b).max(), 1e-300))


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("V", [2, 3, 4])
@pytest.mark.parametrize("big", [False, True])
def test_prepare_and_evaluate_equal_the_oracle(V, big, dtype):
    """Footprints of 0, 1 and several cells, and (``big``) one of all 24 cells, at ``c_k`` and
    at moved configurations (cells leaving and entering the footprint)."""
    part, sens, states, lw, y, lb, beta, pos, moved = footprint_case(V, big=big)
    counts = (sens.accuracy(pos) != 1.0 / V).sum(axis=1)
    assert counts[0] == 0 and counts[1] == 1 and counts[2] > 1  # 0, 1 and many cells
    if big:
        assert counts[4] == 24
    field, u_k, g_k = information.prepare(states, lw, y, lb, beta, pos, sens, V, dtype=dtype)
    assert field.b_unscaled.dtype == np.dtype(dtype)
    ref, u_ref, g_ref = oracle.prepare(states, lw, y, lb, beta, pos, sens, V)
    assert_oracle(field.b, ref.b, dtype)
    assert_oracle(u_k, u_ref, dtype)
    assert_oracle(g_k, g_ref, dtype)
    assert np.abs(g_ref[2]).max() > 1e-3  # a real gradient is compared
    for c in (pos, moved):
        u, g = information.evaluate(field, c)
        u_o, g_o = oracle.evaluate(ref, c)
        assert_oracle(u, u_o, dtype)
        assert_oracle(g, g_o, dtype)
        u_only, none = information.evaluate(field, c, gradient=False)
        assert none is None and np.array_equal(u_only, u)
    # and against eq. (11) written plainly over every cell
    for i in range(len(pos)):
        expect = reference_utility(sens, states, lw, y, lb, beta, pos[i], i, moved[i], V)
        assert u[i] == pytest.approx(expect, rel=TOLERANCE[dtype], abs=1e-12)


def test_prepare_on_a_stack_of_worlds_equals_prepare_per_world_and_per_robot():
    worlds = [footprint_case(2, big=False, seed=s) for s in (1, 2)]
    cat = [np.concatenate([w[i] for w in worlds]) for i in (2, 3, 4, 5, 6, 7)]
    states, lw, y, lb, beta, pos = cat
    sens = sensors.SensorArray(
        worlds[0][1].centers, np.concatenate([w[1].radii for w in worlds]),
        np.concatenate([w[1].max_accuracy for w in worlds]), 0.5,
    )
    field, u, g = information.prepare(states, lw, y, lb, beta, pos, sens, 2)
    moved = np.concatenate([w[8] for w in worlds])
    u_m, g_m = information.evaluate(field, moved)
    for i in range(len(states)):
        one = slice(i, i + 1)
        f1, u1, g1 = information.prepare(
            states[one], lw[one], y[one], lb[one], beta[one], pos[one], sens.subset([i]), 2
        )
        assert_rounding(u[one], u1)
        assert_rounding(g[one], g1)
        um1, gm1 = information.evaluate(f1, moved[one])
        assert_rounding(u_m[one], um1)
        assert_rounding(g_m[one], gm1)
    n0 = len(worlds[0][2])
    w0 = information.prepare(*(a[:n0] for a in cat), sens.subset(np.arange(n0)), 2)
    assert_rounding(u[:n0], w0[1])


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_wide_rows_and_extreme_sensors_equal_the_oracle(dtype):
    part, sens, states, lw, y, lb, beta, pos, moved = footprint_case(2, big=True)
    big_beta = beta * 2000.0  # rows of beta log pi span far beyond exp's range: true max, clamp
    field, u, g = information.prepare(states, lw, y, lb, big_beta, pos, sens, 2, dtype=dtype)
    ref, u_ref, g_ref = oracle.prepare(states, lw, y, lb, big_beta, pos, sens, 2)
    assert_oracle(u, u_ref, dtype)
    assert_oracle(g, g_ref, dtype)
    assert_oracle(information.evaluate(field, moved)[0], oracle.evaluate(ref, moved)[0], dtype)
    # own likelihoods spanning far beyond exp's range: robot 4 sees all 24 cells at q ~ 1 - 1e-12
    radii = np.r_[sens.radii[:4], 1e7]
    sharp = sensors.SensorArray(sens.centers, radii, np.r_[sens.max_accuracy[:4], 1 - 1e-13], 0.5)
    q = sharp.accuracy(pos[4:], np.array([4]))[0]
    lr = np.log(q) - np.log1p(-q)
    assert lr.sum() > information._SPAN_LIMIT[np.dtype(np.float64)]
    field, u, g = information.prepare(states, lw, y, lb, beta, pos, sharp, 2, dtype=dtype)
    ref, u_ref, g_ref = oracle.prepare(states, lw, y, lb, beta, pos, sharp, 2)
    assert_oracle(u, u_ref, dtype)
    assert_oracle(g, g_ref, dtype)
    near = pos + 0.01 * (moved - pos)  # the ratio of eq. (11) stays within float64's range
    u_m, g_m = information.evaluate(field, near)
    u_o, g_o = oracle.evaluate(ref, near)
    assert_oracle(u_m, u_o, dtype)
    assert_oracle(g_m, g_o, dtype)


def adversarial_rows(n_cells=10, depth=12.0, nx=64, seed=0):
    """Rows of ``beta log pi`` whose cells each peak at one observation sample of their own:
    ``L[m, 1, l] = 0`` at ``l = m``, ``L[m, 0, l] = 0`` at ``l = n_w + m``, ``-depth`` elsewhere.
    Every row's maximum lies ``(n_w - 1) depth`` below the sum of the cells' maxima."""
    rng = np.random.default_rng(seed)
    ny = 2 * n_cells + 4
    lb = np.full((1, 2 * n_cells, ny), -depth)
    for m in range(n_cells):
        lb[0, 2 * m + 1, m] = 0.0
        lb[0, 2 * m, n_cells + m] = 0.0
    states = rng.integers(0, 2, size=(1, nx, n_cells)).astype(np.int8)
    y = rng.integers(0, 2, size=(1, ny, n_cells)).astype(np.int8)
    lw = np.full((1, nx), -np.log(nx))
    part = square_cells(n_cells)
    sens = sensors.SensorArray(part.centers, [1.2], [0.9], 0.5)
    pos = np.array([[2.3, 0.6]])
    return states, lw, y, lb, np.ones(1), pos, sens


def test_float32_rows_far_below_the_cells_maxima_stay_finite_and_equal_float64():
    """Span 10 x 12 = 120 with the row maxima 108 below the bound: the product form would leave
    every entry of ``B'`` below float32's smallest number; float32 takes the true-maximum form."""
    states, lw, y, lb, beta, pos, sens = adversarial_rows()
    assert 80.0 < 10 * 12.0 <= 160.0
    f64, u64, g64 = information.prepare(states, lw, y, lb, beta, pos, sens, 2)
    f32, u32, g32 = information.prepare(states, lw, y, lb, beta, pos, sens, 2, dtype="float32")
    ref, u_ref, g_ref = oracle.prepare(states, lw, y, lb, beta, pos, sens, 2)
    assert u_ref[0] > 0.1 and np.abs(g_ref).max() > 1e-3  # information to lose
    assert_oracle(u64, u_ref)
    assert_oracle(g64, g_ref)
    assert_oracle(u32, u_ref, "float32")
    assert_oracle(g32, g_ref, "float32")
    assert_oracle(f32.b, ref.b, "float32")


def test_a_kept_field_goes_stale_when_its_buffer_is_reused():
    part, sens, states, lw, y, lb, beta, pos, moved = footprint_case(2, big=False)
    buf = np.empty((len(pos), states.shape[1], y.shape[1]))
    ws = information.UtilityWorkspace()
    old, u_old, _ = information.prepare(states, lw, y, lb, beta, pos, sens, 2, out=buf, workspace=ws)
    assert old.workspace is ws
    np.testing.assert_allclose(information.evaluate(old, pos, gradient=False)[0], u_old)
    new, u_new, _ = information.prepare(states, lw, y, lb, beta * 0.5, pos, sens, 2, out=buf,
                                        workspace=old.workspace)
    with pytest.raises(information.StaleFieldError, match="stale"):
        information.evaluate(old, pos)
    with pytest.raises(ValueError, match="stale"):
        old.b  # noqa: B018
    np.testing.assert_allclose(information.evaluate(new, pos, gradient=False)[0], u_new)
    # the workspace does not keep a buffer alive
    import gc
    import weakref

    gone = weakref.ref(buf)
    del old, new, buf
    gc.collect()
    assert gone() is None and not ws._tokens
    # without a shared buffer nothing is reused: both fields stay valid
    a, ua, _ = information.prepare(states, lw, y, lb, beta, pos, sens, 2)
    b, ub, _ = information.prepare(states, lw, y, lb, beta, pos, sens, 2)
    np.testing.assert_allclose(information.evaluate(a, pos, gradient=False)[0], ua)


# --------------------------------------------------------------------------- compute dtype
@pytest.mark.parametrize("V", [2, 3])
def test_float32_utilities_within_one_percent_of_float64(V):
    sc = scenarios.get("indoor")
    rng = np.random.default_rng(3)
    (x0, y0), (x1, y1) = sc.partition.bounds
    pos = rng.uniform([x0, y0], [x1, y1], size=(sc.n_robots, 2))
    sens, states, lw, y, lb, beta = build(
        sc.partition, sc.sensor_radii, sc.max_accuracy, pos, 300, 300, V=V, rounds=3, comm=3.0
    )
    f64, u64, g64 = information.prepare(states, lw, y, lb, beta, pos, sens, V)
    f32, u32, g32 = information.prepare(states, lw, y, lb, beta, pos, sens, V, dtype="float32")
    assert f32.b_unscaled.dtype == np.float32 and f64.b_unscaled.dtype == np.float64
    # float32 rounds each of the ~n_w terms of log pi to ~1e-7 relative (|log pi| <~ 100):
    # p̌ is off by ~1e-5 relative, far inside the 1 % asked of the compute dtype
    np.testing.assert_allclose(u32, u64, rtol=1e-2, atol=1e-2 * np.abs(u64).max())
    np.testing.assert_allclose(g32, g64, rtol=1e-2, atol=1e-2 * np.abs(g64).max())
    moved = pos + rng.normal(0, 0.5, size=pos.shape)
    e64, eg64 = information.evaluate(f64, moved)
    e32, eg32 = information.evaluate(f32, moved)
    np.testing.assert_allclose(e32, e64, rtol=1e-2, atol=1e-2 * np.abs(e64).max())
    np.testing.assert_allclose(eg32, eg64, rtol=1e-2, atol=1e-2 * np.abs(eg64).max())
    with pytest.raises(ValueError, match="dtype"):
        information.prepare(states, lw, y, lb, beta, pos, sens, V, dtype="float16")


def test_scenario_dtype_is_validated():
    assert scenarios.get("indoor").dtype == "float64"
    assert scenarios.get("indoor", dtype="float32").dtype == "float32"
    for bad in ("float16", "double", 32, None):
        with pytest.raises(ValueError, match="dtype"):
            scenarios.get("indoor", dtype=bad)


def test_float32_env_over_100_indoor_steps(monkeypatch):
    """The env computes in float32 when asked; its utilities stay within 1 % of float64 on the
    same states, and the entropy trajectory matches the float64 env driven by the same actions.

    Closed loop, each dtype following its own gradient, trajectories of one seed cannot be
    compared: the gradient controller amplifies a 1e-8 m difference in position exponentially
    (about tenfold every two steps) until an observation draw flips, with float64 alone as well.
    """
    from infogather_env.env import InfoGatherEnv

    real = information.prepare
    worst = []

    def both(*args, **kw):
        out = real(*args, **kw)
        kw64 = dict(kw, dtype="float64", out=None)
        _, u64, g64 = real(*args, **kw64)
        worst.append(max(np.abs(out[1] - u64).max() / np.abs(u64).max(),
                         np.abs(out[2] - g64).max() / np.abs(g64).max()))
        return out

    monkeypatch.setattr(information, "prepare", both)
    kw = dict(n_state_samples=100, n_obs_samples=100, max_cycles=100)
    env32 = InfoGatherEnv("indoor", dtype="float32", **kw)
    env64 = InfoGatherEnv("indoor", **kw)
    obs, info32 = env32.reset(seed=4)
    _, info64 = env64.reset(seed=4)
    assert env32.field.b_unscaled.dtype == np.float32
    lay, sc = env32.layout, env32.scenario
    gap = []
    for _ in range(100):
        acts = {a: np.clip(sc.control_gain * o[lay["utility_gradient"]] / LOG2E / sc.max_speed, -1, 1)
                for a, o in obs.items()}
        obs, _, _, _, info32 = env32.step(acts)
        _, _, _, _, info64 = env64.step(acts)
        gap.append(abs(np.mean([i["entropy_bits"] for i in info32.values()])
                       - np.mean([i["entropy_bits"] for i in info64.values()])))
    assert max(gap) <= 0.05
    assert len(worst) == 2 * 101 and max(worst) < 1e-2


def test_a_copied_field_keeps_its_own_data_and_never_goes_stale():
    import copy
    import pickle

    part, sens, states, lw, y, lb, beta, pos, moved = footprint_case(2, big=False)
    buf = np.empty((len(pos), states.shape[1], y.shape[1]))
    ws = information.UtilityWorkspace()
    field, u, _ = information.prepare(states, lw, y, lb, beta, pos, sens, 2, out=buf, workspace=ws)
    clones = [copy.deepcopy(field), pickle.loads(pickle.dumps(field))]
    information.prepare(states, lw, y, lb, beta * 0.5, pos, sens, 2, out=buf, workspace=ws)  # reuses buf
    with pytest.raises(information.StaleFieldError):
        information.evaluate(field, pos)
    for clone in clones:
        np.testing.assert_allclose(information.evaluate(clone, pos, gradient=False)[0], u)
        assert clone.workspace is not ws and clone.workspace.next_generation(buf) == ([0], 0)


# --------------------------------------------------------------------------- factored chain
@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("V, n_cells, nx, wide", [(2, 10, 80, False), (2, 4, 10, False), (3, 4, 24, False),
                                                  (4, 3, 20, False), (2, 58, 30, False), (2, 10, 80, True)])
def test_factored_chain_equals_the_dense_oracle(V, n_cells, nx, wide, dtype):
    """``factored_chain`` (group code tables, no exp over (n_x, n_y)) against the dense one-hot
    chain; ``wide``: rows beyond the dtype's span limit (the true-maximum form)."""
    part = square_cells(n_cells)
    pos = np.array([[0.4, 0.5], [2.2, 0.4], [n_cells - 0.5, 0.6]])
    sens, states, lw, y, lb, beta = build(part, [1.2, 2.0, 0.8], [0.9, 0.85, 0.95], pos, nx, 7,
                                          V=V, rounds=1, comm=1.5, seed=V)
    if wide:
        beta = beta * 400.0
    b = np.empty((3, nx, 7), dtype=dtype)
    r = np.empty((3, nx))
    information.factored_chain(states, lw, lb, beta, V, b, r)
    ref = oracle.reference_chain(states, lw, lb, beta, V)
    assert_oracle(r[:, :, None] * b, ref, dtype)
    field, _, _ = information.prepare(states, lw, y, lb, beta, pos, sens, V, dtype=dtype)
    np.testing.assert_array_equal(field.b_unscaled, b)  # the same chain inside prepare
    np.testing.assert_array_equal(field.row_scale, r)
    with pytest.raises(ValueError, match="out"):
        information.factored_chain(states, lw, lb, beta, V, b[:2], r)
    with pytest.raises(ValueError, match="row_scale"):
        information.factored_chain(states, lw, lb, beta, V, b, r.astype(np.float32))


def test_chain_groups_cover_the_cells_with_small_tables():
    assert information._chain_groups(10, 2, 100).tolist() == [0, 5, 10]  # 2 x 32 rows
    for n_cells, v, nx in [(10, 2, 100), (58, 2, 500), (4, 3, 24), (3, 4, 20), (1, 2, 5), (7, 2, 1)]:
        bounds = information._chain_groups(n_cells, v, nx)
        sizes = np.diff(bounds)
        assert bounds[0] == 0 and bounds[-1] == n_cells and np.all(sizes >= 1)
        assert v ** sizes.max() <= max(v, information._MAX_TABLE_ROWS)
        assert sizes.max() - sizes.min() <= 1 or len(sizes) == 1 or sizes[-1] < sizes[0]


THREADS_SCRIPT = """
import hashlib
import numpy as np
from tests.theory.test_information import footprint_case
from infogather_env import information
digest = hashlib.sha256()
for V, big, scale in [(2, True, 1.0), (3, False, 1.0), (2, False, 2000.0)]:
    part, sens, states, lw, y, lb, beta, pos, moved = footprint_case(V, big=big)
    for dtype in ("float64", "float32"):
        f, u, g = information.prepare(states, lw, y, lb, beta * scale, pos, sens, V, dtype=dtype)
        for a in (f.b_unscaled, f.row_scale, u, g, *information.evaluate(f, moved)):
            digest.update(np.ascontiguousarray(a).tobytes())
print(digest.hexdigest())
"""


def test_kernels_are_bit_for_bit_independent_of_the_thread_count():
    import os
    import pathlib
    import subprocess
    import sys

    root = str(pathlib.Path(__file__).resolve().parents[2])
    out = []
    for threads in ("1", "2"):
        env = dict(os.environ, NUMBA_NUM_THREADS=threads,
                   PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]))
        run = subprocess.run([sys.executable, "-c", THREADS_SCRIPT], env=env, capture_output=True, text=True,
                             check=True)
        out.append(run.stdout.strip())
    assert len(out[0]) == 64 and out[0] == out[1]


def test_evaluate_refuses_bad_rows_and_positions():
    part, sens, states, lw, y, lb, beta, pos, moved = footprint_case(2, big=False)
    field, _, _ = information.prepare(states, lw, y, lb, beta, pos, sens, 2)
    with pytest.raises(ValueError, match="robots"):
        information.evaluate(field, pos[:1], robots=[len(pos)])
    with pytest.raises(ValueError, match="robots"):
        information.evaluate(field, pos[:1], robots=[-1])
    with pytest.raises(ValueError, match="positions"):
        information.evaluate(field, pos[:2], robots=[0])
    with pytest.raises(ValueError, match="log_belief"):
        information.prepare(states, lw, y, lb[:, :-1], beta, pos, sens, 2)


def test_evaluate_takes_the_callers_q_and_the_fields_q_at_c_k():
    """A caller's ``q`` and the field's ``q`` at ``c_k`` give bit for bit the recomputed result."""
    import dataclasses

    part = Partition.hexagonal(3, 2, 2.0)
    rng = np.random.default_rng(3)
    pos = rng.uniform([0, 0], [6, 4], size=(3, 2))
    sens, states, lw, y, lb, beta = build(part, [2.0, 2.4, 1.8], [0.9, 0.85, 0.8], pos, 40, 30, V=3)
    q, dq = sens.accuracy_and_gradient(pos)
    field, u_k, g_k = information.prepare(states, lw, y, lb, beta, pos, sens, 3)
    np.testing.assert_array_equal(field.accuracy_k, q)
    given, u_given, g_given = information.prepare(states, lw, y, lb, beta, pos, sens, 3, accuracy=(q, dq))
    np.testing.assert_array_equal(u_given, u_k)
    np.testing.assert_array_equal(g_given, g_k)
    new = pos + rng.normal(0, 0.5, size=pos.shape)
    u_full, _ = information.evaluate(field, new)
    u_plain, g_plain = information.evaluate(field, new, gradient=False)
    assert g_plain is None
    u_q, _ = information.evaluate(field, new[[2, 0]], robots=[2, 0], gradient=False,
                                  accuracy=sens.accuracy(new[[2, 0]], np.array([2, 0])))
    recomputed = dataclasses.replace(field, accuracy_k=None)  # q at c_k from the sensors
    u_re, _ = information.evaluate(recomputed, new, gradient=False)
    np.testing.assert_array_equal(u_plain, u_full)
    np.testing.assert_array_equal(u_re, u_full)
    np.testing.assert_array_equal(u_q, u_full[[2, 0]])
    with pytest.raises(ValueError, match="accuracy"):
        information.evaluate(field, new, accuracy=sens.accuracy(new))  # dq needed
    with pytest.raises(ValueError, match="accuracy"):
        information.evaluate(field, new, gradient=False, accuracy=q[:2])
    with pytest.raises(ValueError, match="accuracy"):
        information.prepare(states, lw, y, lb, beta, pos, sens, 3, accuracy=(q, dq[:, :1]))
