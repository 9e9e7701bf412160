
import numpy as np
import pytest

from infogather_env import _sensor_kernels, sensors
from infogather_env.world import Partition
from tests.oracles import oracle_sensors
from tests.threads import run_with_two_numba_threads

PART = Partition.hexagonal(5, 2, 2.0)


@pytest.mark.parametrize("profile", sensors.PROFILES)
def test_accuracy_values_center_edge_beyond(profile):
    c = PART.centers[:1]
    radii, pmax, pmin = np.array([2.0]), np.array([0.9]), 0.5
    on = c.copy()
    q, _ = sensors.accuracy_and_gradient(on, c, radii, pmax, pmin, profile)
    assert q[0, 0] == pytest.approx(0.9)
    edge = c + [[2.0 - 1e-12, 0.0]]
    q, _ = sensors.accuracy_and_gradient(edge, c, radii, pmax, pmin, profile)
    assert q[0, 0] == pytest.approx(0.5, abs=1e-9)
    far = c + [[3.0, 0.0]]
    q, dq = sensors.accuracy_and_gradient(far, c, radii, pmax, pmin, profile)
    assert q[0, 0] == 0.5 and np.all(dq == 0)
    # quadratic fall-off: halfway down the radius
    half = c + [[1.0, 0.0]]
    q, _ = sensors.accuracy_and_gradient(half, c, radii, pmax, pmin, profile)
    g = 0.75 if profile == "quadratic" else 0.25
    assert q[0, 0] == pytest.approx(0.5 + 0.4 * g)


@pytest.mark.parametrize("n_values", [2, 3, 4])
@pytest.mark.parametrize("profile", sensors.PROFILES)
def test_derivative_matches_finite_differences(profile, n_values):
    rng = np.random.default_rng(1)
    nr = 6
    pmin = 1.0 / n_values  # the uninformative far accuracy (module docstring)
    radii = rng.uniform(1.5, 3.0, nr)
    pmax = rng.uniform(pmin + 0.1, 0.99, nr)
    pos = rng.uniform([-1, -1], [12, 6], size=(nr, 2))
    q, dq = sensors.accuracy_and_gradient(pos, PART.centers, radii, pmax, pmin, profile)
    d = np.linalg.norm(pos[:, None] - PART.centers[None], axis=-1)
    assert np.any(dq != 0)  # some cells inside a footprint: the comparison below is not vacuous
    h = 1e-6
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        qp, _ = sensors.accuracy_and_gradient(pos + e, PART.centers, radii, pmax, pmin, profile)
        qm, _ = sensors.accuracy_and_gradient(pos - e, PART.centers, radii, pmax, pmin, profile)
        fd = (qp - qm) / (2 * h)
        ok = np.abs(d - radii[:, None]) > 1e-4  # away from the footprint's edge
        ok &= d > 1e-4
        np.testing.assert_allclose(dq[..., k][ok], fd[ok], rtol=1e-6, atol=1e-8)
    assert np.all((q > 0) & (q < 1))  # Remark 6


@pytest.mark.parametrize("n_values", [2, 3])
def test_sampled_observation_frequencies_match_model(n_values):
    rng = np.random.default_rng(2)
    n = 200_000
    q = np.array([[0.8, 0.6, 1.0 / n_values]])
    states = np.broadcast_to(np.array([0, 1, n_values - 1], dtype=np.int8), (1, n, 3))
    y = sensors.sample_observations(np.ascontiguousarray(states), q, n_values, rng)
    for m in range(3):
        hit = (y[0, :, m] == states[0, 0, m]).mean()
        assert hit == pytest.approx(q[0, m], abs=4 * np.sqrt(0.25 / n))
        # the other values share 1 - q uniformly
        for v in range(n_values):
            if v != states[0, 0, m]:
                frac = (y[0, :, m] == v).mean()
                assert frac == pytest.approx((1 - q[0, m]) / (n_values - 1), abs=4 * np.sqrt(0.25 / n))


def test_observation_log_likelihood_layout():
    q = np.array([[0.9, 0.7], [0.6, 0.5]])
    y = np.array([[1, 0], [0, 2]])
    table = sensors.observation_log_likelihood(y, q, 3)
    assert table.shape == (2, 6)
    # row m * V + v holds log P(Y[m] = y[m] | X[m] = v)
    assert table[0, 0 * 3 + 1] == pytest.approx(np.log(0.9))
    assert table[0, 0 * 3 + 0] == pytest.approx(np.log(0.1 / 2))
    assert table[1, 1 * 3 + 2] == pytest.approx(np.log(0.5))
    # sampled form: (n_robots, n_cells * V, n_samples), columns are samples
    ys = np.stack([y, 1 - np.minimum(y, 1)], axis=1)  # (2, 2 samples, 2 cells)
    mat = sensors.observation_log_likelihood(ys, q, 3)
    assert mat.shape == (2, 6, 2)
    np.testing.assert_allclose(mat[:, :, 0], table)


def test_sensor_array_matches_functions():
    rng = np.random.default_rng(3)
    pos = rng.uniform(0, 10, size=(4, 2))
    arr = sensors.SensorArray(PART.centers, [2, 2.1, 2.2, 2.3], [0.95, 0.9, 0.85, 0.8], 0.5)
    q = sensors.accuracy(pos, PART.centers, arr.radii, arr.max_accuracy, 0.5)
    np.testing.assert_array_equal(arr.accuracy(pos), q)
    np.testing.assert_array_equal(arr.accuracy(pos[1:3], np.array([1, 2])), q[1:3])
    assert np.array_equal(arr.in_reach(pos), q > 0.5)


@pytest.mark.parametrize("n_values", [2, 3, 4])
def test_far_observation_is_uninformative(n_values):
    """At ``q = 1 / V`` every value has the same likelihood whatever the truth."""
    q = np.full((1, 3), 1.0 / n_values)
    log_hit, log_miss = sensors.log_likelihood_tables(q, n_values)
    np.testing.assert_allclose(log_hit, log_miss, rtol=0, atol=1e-15)
    # and any other far accuracy is informative: the likelihood ratio is not 1
    for other in (0.3, 0.7):
        if not np.isclose(other, 1.0 / n_values):
            h, m = sensors.log_likelihood_tables(np.full((1, 1), other), n_values)
            assert abs(h - m).min() > 0.1


@pytest.mark.parametrize("n_values", [2, 3, 4])
def test_far_robots_learn_nothing(make_env, n_values):
    """Robots parked 130 m from every cell keep the uniform prior, ``n_w log2 V`` bits.

    With ``stay_probability = 1`` the samples do not move, so the only thing that could change
    the belief is an observation; a far observation has the same likelihood for every value
    (``q = 1 / V``), so the weights stay uniform and the entropy stays at the prior's to rounding.
    ``n_state_samples = 120`` is divisible by 2, 3 and 4, so the stratified prior is exactly
    uniform: the entropy is ``n_w log2 V`` at reset.
    """
    start = tuple((2.0 * i, -130.0) for i in range(5))
    env = make_env(
        "indoor", n_values=n_values, start=start, arena=((-140.0, -140.0), (140.0, 140.0)),
        stay_probability=1.0, n_state_samples=120, n_obs_samples=120,
    )
    sc = env.unwrapped.scenario if hasattr(env, "unwrapped") else env.scenario
    assert sc.min_accuracy == 1.0 / n_values
    d = np.linalg.norm(np.asarray(start)[:, None] - sc.partition.centers[None], axis=-1)
    assert d.min() > 120.0 > max(sc.sensor_radii)
    expected = sc.n_cells * np.log2(n_values)
    _, infos = env.reset(seed=3)
    for step in range(11):
        for agent, info in infos.items():
            assert info["entropy_bits"] == pytest.approx(expected, rel=0, abs=1e-9), (step, agent)
        _, _, _, _, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})


# --------------------------------------------------------------------------- compiled kernel vs oracle
@pytest.mark.parametrize("gradient", [True, False])
@pytest.mark.parametrize("n_robots", [1, 7, 500])  # 500 robots x 10 cells: the parallel kernel
@pytest.mark.parametrize("profile", sensors.PROFILES)
def test_compiled_accuracy_matches_the_numpy_oracle(profile, n_robots, gradient):
    """Centres (d = 0), footprint edges, outside and inside, every robot its own radius and p_max."""
    rng = np.random.default_rng(n_robots)
    centers = PART.centers
    radii = rng.uniform(0.5, 3.0, n_robots)
    pmax = rng.uniform(0.6, 0.99, n_robots)
    pos = rng.uniform([-2, -2], [12, 6], size=(n_robots, 2))
    pos[0] = centers[0] + [0.3, 0.2]  # inside cell 0's footprint, off its centre
    pos[2::3] = centers[rng.integers(0, len(centers), len(pos[2::3]))]  # on a cell centre
    pos[1::5] = centers[0]
    pos[1::5, 0] += radii[1::5]  # exactly on the footprint's edge of cell 0
    assert (n_robots * len(centers) >= _sensor_kernels.PARALLEL_MIN_CELLS) == (n_robots == 500)
    q, dq = sensors.accuracy_and_gradient(pos, centers, radii, pmax, 0.5, profile, gradient)
    q_ref, dq_ref = oracle_sensors.accuracy_and_gradient(pos, centers, radii, pmax, 0.5, profile)
    assert np.any(q != 0.5) and np.any(q == 0.5)  # cells inside and outside some footprint
    np.testing.assert_allclose(q, q_ref, rtol=1e-12, atol=0)
    if gradient:
        assert np.any(dq != 0)
        np.testing.assert_allclose(dq, dq_ref, rtol=1e-12, atol=1e-15)
    else:
        assert dq is None
    np.testing.assert_array_equal(sensors.accuracy(pos, centers, radii, pmax, 0.5, profile), q)


def test_accuracy_refuses_mismatched_sensors():
    with pytest.raises(ValueError, match="radii"):
        sensors.accuracy_and_gradient(np.zeros((3, 2)), PART.centers, np.ones(2), np.full(2, 0.9), 0.5)
    with pytest.raises(ValueError, match="positions"):
        sensors.accuracy_and_gradient(np.zeros((3, 3)), PART.centers, np.ones(3), np.full(3, 0.9), 0.5)
    with pytest.raises(ValueError, match="sensor_profile"):
        sensors.accuracy_and_gradient(np.zeros((3, 2)), PART.centers, np.ones(3), np.full(3, 0.9), 0.5,
                                      "cubic")


_THREADS_SCRIPT = r"""
import numba
import numpy as np
from infogather_env import sensors
from infogather_env.world import Partition

assert numba.config.NUMBA_NUM_THREADS == 2
rng = np.random.default_rng(0)
centers = Partition.hexagonal(5, 2, 2.0).centers
pos, radii, pmax = rng.uniform(-2, 12, (2000, 2)), rng.uniform(0.5, 3.0, 2000), rng.uniform(0.6, 0.99, 2000)
out = {}
for n in (1, 2):
    numba.set_num_threads(n)
    out[n] = [sensors.accuracy_and_gradient(pos, centers, radii, pmax, 0.5, p) for p in sensors.PROFILES]
for a, b in zip(out[1], out[2]):
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]), "results depend on the threads"
print("same")
"""


def test_compiled_accuracy_is_bit_identical_on_one_and_two_threads():
    assert run_with_two_numba_threads(_THREADS_SCRIPT).strip() == "same"
