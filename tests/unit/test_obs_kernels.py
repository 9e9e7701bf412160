"""The compiled observation, likelihood, SIR and marginal kernels against their numpy oracles.

``tests/oracles/oracle_belief.py`` holds the plain numpy forms; each test feeds both the same generator
seed (or the same drawn numbers) and compares: integers exactly, float64 within 1e-12 relative,
and the generators' states afterwards (the same draws in the same order and shapes).
"""

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from infogather_env import belief, scenarios, sensors
from tests.oracles import oracle_belief as oracle

RTOL = 1e-12
CENTERS = scenarios.get("indoor").partition.centers  # 10 cells, neighbours 2 m apart
#: robots whose footprints hold 0 cells (far), 1 cell (small radius on a centre), many cells
POSITIONS = np.array([[40.0, 40.0], [3.0, 1.2], [5.0, 2.0], [2.5, 2.0], [9.0, 1.1], [6.0, 2.9]])
RADII = np.array([2.0, 0.8, 6.0, 3.0, 1.0, 9.0])
P_MAX = np.array([0.95, 0.9, 0.85, 0.8, 0.75, 0.97])


def sensor_q(n_values, profile):
    """``q (6, 10)`` at :data:`POSITIONS`, with footprints of 0, 1 and many cells."""
    q = sensors.accuracy(POSITIONS, CENTERS, RADII, np.maximum(P_MAX, 1.0 / n_values + 0.05),
                         1.0 / n_values, profile)
    inside = (q != 1.0 / n_values).sum(axis=1)
    assert inside[0] == 0 and inside[1] == 1 and inside[2] > 5  # the footprints they claim
    return q


def sample_sets(n, nx, nw, n_values, seed, concentration=0.7):
    """Random states ``(n, n_x, n_w)`` int8 and normalized, unequal log weights ``(n, n_x)``.

    The weights are Dirichlet with ``concentration``: 0.7 spreads them (ESS about n_x / 2), 50
    keeps them near equal.
    """
    rng = np.random.default_rng(seed)
    states = rng.integers(0, n_values, (n, nx, nw)).astype(np.int8)
    log_weights = np.log(rng.dirichlet(np.full(nx, concentration), n))
    return states, log_weights


def assert_same_log_weights(got, want):
    """Normalized log weights: the weights within 1e-12 relative (log weights within 1e-12).

    A log weight near 0 is a difference of two large numbers (``t - logsumexp t``), so its own
    relative error is not the measure; the weight's is.
    """
    np.testing.assert_allclose(np.exp(got), np.exp(want), rtol=RTOL)
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL)


def same_stream(a, b):
    """The two generators drew the same amount: their next numbers agree."""
    return np.array_equal(a.random(4), b.random(4))


# --------------------------------------------------------------------------- sampled side
@pytest.mark.parametrize("n_values", [2, 3, 4])
@pytest.mark.parametrize("profile", sensors.PROFILES)
@pytest.mark.parametrize("common", [False, True])
def test_observation_samples_equal_the_oracle(n_values, profile, common):
    q = sensor_q(n_values, profile)
    states, lw = sample_sets(6, 40, 10, n_values, seed=n_values)
    rk, ro = np.random.default_rng(7), np.random.default_rng(7)
    y = belief.draw_observation_samples(states, lw, q, 30, n_values, rk, common)
    y_ref = oracle.draw_observation_samples(states, lw, q, 30, n_values, ro, common)
    assert y.dtype == np.int8
    np.testing.assert_array_equal(y, y_ref)
    assert same_stream(rk, ro)
    if common:  # one uniform per l: robots with the same weights draw the same indices
        same_lw = np.broadcast_to(lw[:1], lw.shape)
        idx = belief.draw_indices(same_lw, 30, np.random.default_rng(1), common=True)
        assert all(np.array_equal(idx[0], row) for row in idx)
    # the fused pass: indices, readings and log belief (eq. 19) from drawn numbers
    rng = np.random.default_rng(8)
    u_index = rng.random((1 if common else 6, 30))
    u_obs, shifts = sensors.draw_reading_numbers((6, 30, 10), n_values, rng)
    u_row = np.zeros(6, dtype=np.int64) if common else None
    index, y2, lb = belief.observation_samples(states, lw, q, n_values, u_index, u_obs, shifts,
                                               u_row=u_row)
    cdf = np.cumsum(np.exp(lw), axis=1)
    cdf /= cdf[:, -1:]
    u_full = np.broadcast_to(u_index, (6, 30))
    index_ref = np.minimum([np.searchsorted(c, u, side="right") for c, u in zip(cdf, u_full)], 39)
    np.testing.assert_array_equal(index, index_ref)
    drawn = np.take_along_axis(states, index[:, :, None], axis=1)
    keep = u_obs < q[:, None, :]
    switched = (1 - drawn) if n_values == 2 else (drawn + shifts) % n_values
    np.testing.assert_array_equal(y2, np.where(keep, drawn, switched))
    np.testing.assert_allclose(lb, oracle.observation_log_likelihood(y2, q, n_values), rtol=RTOL)


@pytest.mark.parametrize("n_values", [2, 3])
def test_observation_samples_from_other_robots_sets(n_values):
    """``source`` / ``u_row`` (shared draws): robot i reads the states drawn by its leader."""
    q = sensor_q(n_values, "quadratic")
    states, lw = sample_sets(6, 25, 10, n_values, seed=11)
    source = np.array([0, 0, 2, 2, 2, 5])
    u_row = np.array([0, 0, 1, 1, 1, 2])
    rng = np.random.default_rng(12)
    u_index = rng.random((3, 20))
    u_obs, shifts = sensors.draw_reading_numbers((6, 20, 10), n_values, rng)
    index, y, _ = belief.observation_samples(states, lw, q, n_values, u_index, u_obs, shifts,
                                             source, u_row)
    leaders = np.array([0, 2, 5])
    lead_idx = oracle.draw_indices(lw[leaders], 20, _Replay(u_index))
    np.testing.assert_array_equal(index, lead_idx[u_row])
    drawn = np.take_along_axis(states[leaders], lead_idx[:, :, None], axis=1)[u_row]
    replay = np.random.default_rng(12)
    replay.random((3, 20))
    np.testing.assert_array_equal(y, oracle.sample_observations(drawn, q, n_values, replay))


class _Replay:
    """A generator stand-in returning given uniforms."""

    def __init__(self, u):
        self.u = u

    def random(self, shape):
        assert shape == self.u.shape
        return self.u


# --------------------------------------------------------------------------- observed side
@pytest.mark.parametrize("n_values", [2, 3, 4])
@pytest.mark.parametrize("profile", sensors.PROFILES)
def test_observation_of_the_truth_equals_the_oracle(n_values, profile):
    q = sensor_q(n_values, profile)
    truth = np.random.default_rng(2).integers(0, n_values, 10).astype(np.int8)
    rows = np.ascontiguousarray(np.broadcast_to(truth, (6, 10)))
    rk, ro = np.random.default_rng(3), np.random.default_rng(3)
    uniforms, shifts = sensors.draw_reading_numbers(rows.shape, n_values, rk)
    y, l0 = sensors.read(rows, q, n_values, uniforms, shifts)
    y_ref = oracle.sample_observations(rows, q, n_values, ro)
    np.testing.assert_array_equal(y, y_ref)
    assert same_stream(rk, ro)
    l0_ref = oracle.observation_log_likelihood(y_ref, q, n_values)
    assert l0.shape == (6, 10 * n_values)
    np.testing.assert_allclose(l0, l0_ref, rtol=RTOL)
    np.testing.assert_allclose(sensors.observation_log_likelihood(y, q, n_values), l0_ref, rtol=RTOL)
    with pytest.raises(ValueError, match="values"):  # the log belief of 3-d readings: not this way
        sensors.read(rows[:, None], q, n_values, uniforms, shifts)
    # the public sampler and the sampled (3-d) layout
    ys = sensors.sample_observations(np.stack([rows, rows], 1), q, n_values, np.random.default_rng(4))
    ys_ref = oracle.sample_observations(np.stack([rows, rows], 1), q, n_values, np.random.default_rng(4))
    np.testing.assert_array_equal(ys, ys_ref)
    np.testing.assert_allclose(sensors.observation_log_likelihood(ys, q, n_values),
                               oracle.observation_log_likelihood(ys_ref, q, n_values), rtol=RTOL)


# --------------------------------------------------------------------------- eq. (21) and SIR
#: per-robot scales of log pi: robots 0 and 2 learn little (no resampling at 1/2), 3 and 5 much
SCALES = np.array([1e-3, 0.0, 1e-3, 4.0, 0.0, 4.0])


@pytest.mark.parametrize("n_values", [2, 3, 4])
@pytest.mark.parametrize("stay", [1.0, 0.9])
@pytest.mark.parametrize("threshold", [0.0, 0.5, 1.0])
def test_observed_sir_update_equals_the_oracle(n_values, stay, threshold):
    """Rows 1 and 4 are failed or unreleased robots: untouched, and drawn for by no one."""
    nx, nw = 50, 10
    states0, lw0 = sample_sets(6, nx, nw, n_values, seed=20 + n_values, concentration=50.0)
    rows = np.array([0, 2, 3, 5])
    rng = np.random.default_rng(21)
    log_pi = -rng.uniform(0.1, 2.0, (4, nw * n_values)) * SCALES[rows, None]
    beta = rng.uniform(1.0, 5.0, 4)
    states, lw = states0.copy(), lw0.copy()
    rk, ro = np.random.default_rng(22), np.random.default_rng(22)
    resampled = belief.observed_sir_update(states, lw, rows, log_pi, beta, stay, n_values, rk,
                                           threshold)
    log_p = oracle.observed_log_likelihood(states0[rows], log_pi, beta, n_values)  # eq. (21)
    s_ref, lw_ref, res_ref = oracle.sir_update(states0[rows], lw0[rows], log_p, stay, n_values,
                                               ro, threshold)
    np.testing.assert_array_equal(resampled, res_ref)
    np.testing.assert_array_equal(states[rows], s_ref)
    assert_same_log_weights(lw[rows], lw_ref)
    assert same_stream(rk, ro)
    others = np.array([1, 4])
    np.testing.assert_array_equal(states[others], states0[others])
    np.testing.assert_array_equal(lw[others], lw0[others])
    with pytest.raises(ValueError, match="states"):  # a copy would lose the update
        belief.observed_sir_update(states[:, :, ::2], lw, rows, log_pi, beta, stay, n_values, rk)
    if threshold == 0.5:  # both branches exercised
        np.testing.assert_array_equal(resampled, [False, False, True, True])
    # eq. (21) alone, and the public sir_update on the same log p
    np.testing.assert_allclose(belief.observed_log_likelihood(states0[rows], log_pi, beta, n_values),
                               log_p, rtol=RTOL)
    rk, ro = np.random.default_rng(23), np.random.default_rng(23)
    s1, w1, r1 = belief.sir_update(states0[rows], lw0[rows], log_p, stay, n_values, rk, threshold)
    s2, w2, r2 = oracle.sir_update(states0[rows], lw0[rows], log_p, stay, n_values, ro, threshold)
    np.testing.assert_array_equal(s1, s2)
    assert_same_log_weights(w1, w2)
    np.testing.assert_array_equal(r1, r2)
    assert same_stream(rk, ro)


@pytest.mark.parametrize("n_values", [2, 3, 4])
def test_propagate_and_systematic_resampling_equal_the_oracle(n_values):
    states, lw = sample_sets(5, 60, 7, n_values, seed=30)
    np.testing.assert_array_equal(
        belief.propagate(states, 0.8, n_values, np.random.default_rng(31)),
        oracle.propagate(states, 0.8, n_values, np.random.default_rng(31)),
    )
    w = np.exp(lw)
    np.testing.assert_array_equal(belief.systematic_resample(w, np.random.default_rng(32)),
                                  oracle.systematic_resample(w, np.random.default_rng(32)))
    np.testing.assert_allclose(belief.effective_sample_size(lw), oracle.effective_sample_size(lw),
                               rtol=RTOL)


@pytest.mark.parametrize("nx", [5, 7, 8, 14, 16, 64, 100, 120, 500])
def test_equal_weights_have_an_ess_of_exactly_n_x(nx):
    """ESS = n_x exactly for equal weights (``1 / sum w**2`` rounds to n_x (1 - 1e-15) for these
    n_x), so ``resample_threshold = 1`` leaves a set that learnt nothing alone, whatever n_x."""
    lw = np.full((3, nx), -np.log(nx))
    assert np.all(belief.effective_sample_size(lw) == nx)
    states, _ = sample_sets(3, nx, 4, 2, seed=nx)
    flat_p = np.full((3, nx), -0.7)  # the same likelihood for every sample
    rng, untouched = np.random.default_rng(nx), np.random.default_rng(nx)
    s, w, res = belief.sir_update(states, lw, flat_p, 1.0, 2, rng, threshold=1.0)
    assert not res.any()
    np.testing.assert_array_equal(s, states)
    assert same_stream(rng, untouched)  # nothing drawn
    log_p = flat_p.copy()
    # unequal weights: ESS = n_x / (1 + cv**2) (cv: the weights' relative spread) < n_x,
    # resampled at threshold 1 (a spread below ~1e-7 would round to n_x)
    log_p[:, 0] += 1e-3
    _, w, res = belief.sir_update(states, lw, log_p, 1.0, 2, rng, threshold=1.0)
    assert res.all()
    np.testing.assert_array_equal(w, -np.log(nx))


# --------------------------------------------------------------------------- marginals, entropy
@pytest.mark.parametrize("n_values", [2, 3, 4])
def test_marginals_and_entropy_equal_the_oracle(n_values):
    states, lw = sample_sets(5, 80, 9, n_values, seed=40)
    marg, ent = belief.marginals_and_entropy(states, lw, n_values)
    marg_ref = oracle.marginals(states, lw, n_values)
    np.testing.assert_allclose(marg, marg_ref, rtol=RTOL)
    np.testing.assert_allclose(ent, oracle.entropy_bits(marg_ref), rtol=RTOL)
    np.testing.assert_array_equal(belief.marginals(states, lw, n_values), marg)
    np.testing.assert_array_equal(belief.entropy_bits(marg), ent)
    # a certain cell contributes 0 bits (0 log 0 = 0), leading axes kept
    marg[0, 0] = 0.0
    marg[0, 0, 1] = 1.0
    both = np.stack([marg, marg])
    np.testing.assert_allclose(belief.entropy_bits(both), oracle.entropy_bits(both), rtol=RTOL)


# --------------------------------------------------------------------------- thread count
_THREAD_SCRIPT = """
import hashlib, numpy as np
from infogather_env import infogather_v0
h = hashlib.sha256()
for kw in ({"n_values": 3, "stay_probability": 0.9, "resample_threshold": 1.0},
           {"common_random_numbers": True, "failures": {"robot_1": 2}},
           {"sampled_estimator": "shared_draws", "n_robots": 7, "release_interval": 1}):
    venv = infogather_v0.vector_env(3, "indoor", n_state_samples=40, n_obs_samples=30, **kw)
    venv.reset(seed=3)
    act = np.random.default_rng(0).uniform(-1, 1, (4, 3, venv.config.scenario.n_robots, 2))
    for a in act:
        out = venv.step(a)
        st = venv._state  # the engine state (EngineState)
        for arr in (out[0], st.states, st.log_weights, st.marginals, st.entropy):
            h.update(np.ascontiguousarray(arr).tobytes())
import numba
print(numba.get_num_threads(), h.hexdigest())
"""


def test_results_do_not_depend_on_the_thread_count():
    """The same episodes with NUMBA_NUM_THREADS = 1 and 2: every array bit for bit."""
    root = Path(__file__).resolve().parents[2]
    digests = []
    for threads in ("1", "2"):
        env = {**os.environ, "NUMBA_NUM_THREADS": threads, "PYTHONPATH": str(root)}
        done = subprocess.run([sys.executable, "-c", _THREAD_SCRIPT], env=env, cwd=root,
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-2000:]
        used, digest = done.stdout.split()
        assert used == threads  # the kernels really ran on that many threads
        digests.append(digest)
    assert digests[0] == digests[1]
    assert len(digests[0]) == len(hashlib.sha256().hexdigest())
