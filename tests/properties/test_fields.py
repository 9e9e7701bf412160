"""Every Scenario field and every env option is wired: a test per field that fails if the env
ignores it.

Each test varies a field and checks what the theory says must change, against a small exact
reference computed here: the accuracy at a known distance, a consensus product worked out by
hand, the exact Bayes update of one step, the integrator, the transition models.

Coverage checks itself: ``WIRING`` maps every field and option to the tests that guard it (the
``@wires(...)`` decorator), and ``test_every_field_and_option_has_a_wiring_test`` fails as soon
as a Scenario field or an ``InfoGatherEnv`` keyword has no entry. A new field gets its entry with
one line: ``@wires("new_field")`` above the test here that exercises it, or, for a test in another
module, ``"new_field": "tier/test_module.py::test_name",`` (its path under ``tests/``) in
``WIRED_ELSEWHERE``.
"""

import dataclasses
import inspect
import itertools
import re
from pathlib import Path

import numpy as np
import pytest

from baselines import GradientPolicy
from infogather_env import InfoGatherEnv, belief, observation_layout
from infogather_env.scenarios import Scenario
from infogather_env.world import Partition

WIRING: dict[str, list] = {}
#: fields guarded by a test in another module: field -> "tier/test_module.py::test_name" under tests/
WIRED_ELSEWHERE: dict[str, str] = {
    "dtype": "theory/test_information.py::test_float32_env_over_100_indoor_steps",
    "release_interval": "unit/test_release.py::test_unreleased_robots_neither_move_sense_nor_communicate",
    "resample_sensors": "unit/test_release.py::test_resample_sensors_draws_pairs_from_the_set_at_every_reset",
    "sampled_estimator": "theory/test_fusion.py::test_shared_draws_and_tempering_restore_the_sign_in_part",
    "threads": "unit/test_consensus_kernels.py::test_results_are_bit_identical_on_one_and_two_threads",
    "random_partition": "unit/test_procedural.py::test_geometry_is_new_at_every_reset_and_in_every_world",
    "spec": "unit/test_faces.py::test_each_face_from_a_spec_equals_its_keyword_form",
}


def wires(*names):
    """Register the decorated test as a guard of the named Scenario fields / env options."""

    def mark(test):
        for name in names:
            WIRING.setdefault(name, []).append(test)
        return test

    return mark


ENV_OPTIONS = {
    name
    for name, p in inspect.signature(InfoGatherEnv.__init__).parameters.items()
    if name not in ("self", "scenario") and p.kind is not inspect.Parameter.VAR_KEYWORD
}
LN2 = np.log(2.0)
ATOL = 1e-9  # exact identities, up to float64 round-off on O(10) log-likelihoods


# --------------------------------------------------------------------------- a tiny world
def squares(n_cells, width=2.0):
    """``n_cells`` squares of side ``width`` in a row along x, centred on y = 0."""
    h = width / 2
    return Partition.from_polygons(
        [np.array([[x, -h], [x + width, -h], [x + width, h], [x, h]]) for x in width * np.arange(n_cells)]
    )


# Five robots whose disk graph (comm_radius 1.2) is 0 - 1 - 2 < (3, 4): edges 0-1 (1 m), 1-2 (1 m),
# 2-3 and 2-4 (0.99 m); every other pair is more than 1.4 m apart. Degrees (1, 2, 3, 1, 1).
GRAPH_START = ((0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (2.7, 0.7), (2.7, -0.7))
GRAPH_EDGES = ((0, 1), (1, 2), (2, 3), (2, 4))
HAND_WORLD = dict(
    partition=squares(2),  # centres (1, 0) and (3, 0)
    n_robots=5,
    sensor_radii=(2.5, 2.6, 2.7, 2.8, 2.9),
    max_accuracy=(0.9, 0.85, 0.8, 0.75, 0.7),
    min_accuracy=0.5,
    n_state_samples=48,
    n_obs_samples=16,
    n_consensus_rounds=1,
    comm_radius=1.2,
    safety_radius=0.0,
    start=GRAPH_START,
    resample_threshold=0.0,  # keep the weights of one step readable (no resampling)
)


def tiny_env(env_options=None, **fields):
    """An InfoGatherEnv on the tiny world, with field overrides."""
    sc = Scenario(**{**HAND_WORLD, **fields})
    return InfoGatherEnv(sc, **(env_options or {}))


# --------------------------------------------------------------------------- references by hand
def hand_accuracy(positions, centers, radii, p_max, n_values, profile):
    """Sec. V-A with ``p_min = 1 / V``: ``q = 1/V + (p_max - 1/V) g(d / r)`` inside, ``1/V`` beyond."""
    d = np.linalg.norm(np.asarray(positions)[:, None] - np.asarray(centers)[None], axis=-1)
    s = d / np.asarray(radii)[:, None]
    g = 1 - s**2 if profile == "quadratic" else (1 - s) ** 2
    p_min = 1.0 / n_values
    return np.where(s < 1, p_min + (np.asarray(p_max)[:, None] - p_min) * g, p_min)


# Consensus weights psi (rows: robots) after one round on GRAPH_EDGES, worked out by hand.
# FloodMax (eq. 15-17): delta0 = deg + 1 = (2, 3, 4, 2, 2); after one round every robot holds the
# maximum over its closed neighbourhood, delta1 = (3, 4, 4, 4, 4); then
# psi[i] = (1 - deg_i / delta1_i) e_i + (1 / delta1_i) sum_{v in N_i} e_v.
FLOODMAX_ONE_ROUND = np.array([
    [2 / 3, 1 / 3, 0, 0, 0],
    [1 / 4, 1 / 2, 1 / 4, 0, 0],
    [0, 1 / 4, 1 / 4, 1 / 4, 1 / 4],
    [0, 0, 1 / 4, 3 / 4, 0],
    [0, 0, 1 / 4, 0, 3 / 4],
])
# Metropolis: W[i, v] = 1 / (1 + max(deg_i, deg_v)) on edges, 1 - row sum on the diagonal:
# edge 0-1 -> 1/3, 1-2 -> 1/4, 2-3 and 2-4 -> 1/4. Robot 1 differs: (1/3, 5/12, 1/4).
METROPOLIS_ONE_ROUND = np.array([
    [2 / 3, 1 / 3, 0, 0, 0],
    [1 / 3, 5 / 12, 1 / 4, 0, 0],
    [0, 1 / 4, 1 / 4, 1 / 4, 1 / 4],
    [0, 0, 1 / 4, 3 / 4, 0],
    [0, 0, 1 / 4, 0, 3 / 4],
])
# complete graph, one round: delta = 5 everywhere, psi = 1/5 everywhere (both rules)
COMPLETE_ONE_ROUND = np.full((5, 5), 1 / 5)
DEGREES = [1, 2, 3, 1, 1]

CONSENSUS_CASES = {
    # id: (field overrides, psi by hand, degrees)
    "floodmax": ({}, FLOODMAX_ONE_ROUND, DEGREES),
    "metropolis": ({"consensus_rule": "metropolis"}, METROPOLIS_ONE_ROUND, DEGREES),
    "no_rounds": ({"n_consensus_rounds": 0}, np.eye(5), DEGREES),
    "complete_graph": ({"comm_radius": 10.0}, COMPLETE_ONE_ROUND, [4] * 5),
}


def log_likelihood(y, v, q, n_values):
    """``log P(Y = y | X = v)`` of the sensor model."""
    return np.where(y == v, np.log(q), np.log((1 - q) / (n_values - 1)))


def observed_contrasts(env, actions=None):
    """Step once; return each robot's per-cell log-likelihood contrasts read off its weights.

    With no resampling, ``log w' = log w + log p - const`` and, by eqs. (21)-(22), ``log p[i]_j``
    is a sum over cells of a term depending on the cell's value only. A least-squares fit on the
    robot's own samples recovers ``theta[i, m, v] - theta[i, m, 0]``; the fit must be exact.

    Returns
    -------
    (n_robots, n_cells, V - 1) float64
    """
    u = env.unwrapped
    sc = u.scenario
    states, lw = u.states.copy(), u.log_weights.copy()
    env.step(actions or {})
    nr, nx, nw = states.shape
    v = sc.n_values
    out = np.empty((nr, nw, v - 1))
    for i in range(nr):
        design = np.ones((nx, nw * (v - 1) + 1))
        design[:, :-1] = belief.one_hot(states[i], v).reshape(nx, nw, v)[:, :, 1:].reshape(nx, -1)
        rhs = u.log_weights[i] - lw[i]
        theta, *_ = np.linalg.lstsq(design, rhs, rcond=None)
        assert np.linalg.matrix_rank(design) == design.shape[1]
        np.testing.assert_allclose(design @ theta, rhs, atol=ATOL)  # additive over cells (eq. 22)
        out[i] = theta[:-1].reshape(nw, v - 1)
    return out


def consistent_with_bayes(contrasts, q, weights, n_values):
    """Is there one observation per robot and cell explaining every robot's contrasts?

    Robot ``i``'s contrast on cell ``m`` must be ``sum_k weights[i, k] (log P(y_km | v) -
    log P(y_km | 0))`` for a joint observation ``y_{.m}`` shared by all robots, with
    ``weights = beta psi`` (eq. 18, 21). Returns a per-cell bool array.
    """
    nr, nw, _ = contrasts.shape
    ok = np.zeros(nw, dtype=bool)
    values = np.arange(1, n_values)
    for m in range(nw):
        for y in itertools.product(range(n_values), repeat=nr):
            y = np.array(y)
            term = (
                log_likelihood(y[:, None], values[None], q[:, m, None], n_values)
                - log_likelihood(y[:, None], 0, q[:, m, None], n_values)
            )  # (robot k, value v)
            if np.allclose(weights @ term, contrasts[:, m], rtol=0, atol=1e-7):
                ok[m] = True
                break
    return ok


# --------------------------------------------------------------------------- the registry
def test_every_field_and_option_has_a_wiring_test():
    fields = {f.name for f in dataclasses.fields(Scenario)}
    assert ENV_OPTIONS >= {"max_cycles", "render_mode", "reward", "team_reward",
                           "centralized_reference", "failures"}
    covered = set(WIRING) | set(WIRED_ELSEWHERE)
    missing = (fields | ENV_OPTIONS) - covered
    assert not missing, f"no wiring test for {sorted(missing)}: add @wires(...) to a test"
    assert covered <= fields | ENV_OPTIONS, sorted(covered - fields - ENV_OPTIONS)
    module = globals()
    for name, tests in WIRING.items():
        for test in tests:  # a registered test is a collected module-level test
            assert test.__name__.startswith("test_") and module.get(test.__name__) is test, name
    for name, node in WIRED_ELSEWHERE.items():  # the named test exists
        path, test = node.split("::")
        source = (Path(__file__).parents[1] / path).read_text()
        assert test.startswith("test_") and re.search(rf"^def {test}\(", source, re.M), (name, node)


# --------------------------------------------------------------------------- sensing and consensus
OBSERVED_CASES = {
    **{k: (kw, psi) for k, (kw, psi, _) in CONSENSUS_CASES.items()},
    "smooth_edge": ({"sensor_profile": "smooth_edge"}, FLOODMAX_ONE_ROUND),
    "three_values": ({"n_values": 3, "min_accuracy": 1 / 3}, FLOODMAX_ONE_ROUND),
    "other_sensors": (
        {"sensor_radii": (3.5, 2.2, 1.9, 3.1, 2.4), "max_accuracy": (0.62, 0.97, 0.71, 0.88, 0.55)},
        FLOODMAX_ONE_ROUND,
    ),
    "other_partition": ({"partition": squares(3, width=1.5)}, FLOODMAX_ONE_ROUND),
}


@wires("partition", "sensor_radii", "max_accuracy", "min_accuracy", "n_values", "sensor_profile",
       "consensus_rule", "n_consensus_rounds", "comm_radius", "start")
@pytest.mark.parametrize("case", OBSERVED_CASES)
def test_observed_update_is_exact_bayes_with_the_hand_consensus(case):
    """One step's weight update is eq. (21): ``beta[i] sum_k psi[i, k] log P(y_k | x)``.

    The accuracies come from the sensor model at the known distances (``hand_accuracy``), the
    consensus weights from the hand tables, ``beta[i] = 1 / max_k psi[i, k]``; only the
    observations ``y`` are unknown, so some joint ``y`` must explain every robot exactly.
    """
    overrides, psi = OBSERVED_CASES[case]
    env = tiny_env(**overrides)
    sc = env.scenario
    env.reset(seed=1)
    contrasts = observed_contrasts(env)
    q = hand_accuracy(GRAPH_START, sc.partition.centers, sc.sensor_radii, sc.max_accuracy,
                      sc.n_values, sc.sensor_profile)
    weights = psi / psi.max(axis=1, keepdims=True)  # beta[i] psi[i, k]
    ok = consistent_with_bayes(contrasts, q, weights, sc.n_values)
    assert ok.all(), f"cells {np.flatnonzero(~ok)} are not the exact update"
    # and the update is not trivially zero: the robots did learn
    assert np.abs(contrasts).max() > 0.1


@wires("consensus_rule", "n_consensus_rounds", "comm_radius", "start")
@pytest.mark.parametrize("case", CONSENSUS_CASES)
def test_sampled_consensus_beta_is_the_hand_product(case):
    """After reset (the sampled consensus), ``beta[i] = 1 / max_k psi[i, k]`` of the hand tables."""
    overrides, psi, degrees = CONSENSUS_CASES[case]
    env = tiny_env(**overrides)
    _, infos = env.reset(seed=0)
    beta = [infos[f"robot_{i}"]["beta"] for i in range(5)]
    np.testing.assert_allclose(beta, 1 / psi.max(axis=1), rtol=1e-12)
    assert [infos[f"robot_{i}"]["n_neighbors"] for i in range(5)] == degrees


# --------------------------------------------------------------------------- sample sets
@wires("n_state_samples")
@pytest.mark.parametrize("n_x, n_values", [(3, 2), (5, 3), (8, 4)])
def test_prior_marginals_count_the_state_samples(n_x, n_values):
    """The stratified prior holds every value floor or ceil of ``n_x / V`` times per cell.

    With ``n_x = a V + b``, ``b`` values have ``a + 1`` samples and ``V - b`` have ``a``: every
    cell's marginal and entropy at reset are known exactly.
    """
    env = tiny_env(n_state_samples=n_x, n_values=n_values, min_accuracy=1 / n_values)
    obs, infos = env.reset(seed=2)
    a, b = divmod(n_x, n_values)
    p = np.array([(a + 1) / n_x] * b + [a / n_x] * (n_values - b))
    h_cell = -(p[p > 0] * np.log2(p[p > 0])).sum()
    nw = env.scenario.n_cells
    lay = observation_layout(nw, n_values)
    for agent, info in infos.items():
        assert info["entropy_bits"] == pytest.approx(nw * h_cell, abs=ATOL)
        marg = np.sort(obs[agent][lay["marginals"]])
        allowed = np.array([a / n_x, (a + 1) / n_x], np.float32)
        assert np.all(np.isin(marg, allowed)), marg


@wires("n_values")
@pytest.mark.parametrize("n_values", [2, 3, 5])
def test_ground_truth_takes_every_value(n_values):
    """The ground truth is uniform over the ``V`` values: over 6 resets of 10 cells (60 draws) a
    value is missing with probability <= V (1 - 1/V)^60 < 1e-4 (V = 5); a frequency of 60 draws has
    sd sqrt((1/V)(1 - 1/V) / 60) <= 0.065, and 5 sd is allowed."""
    env = InfoGatherEnv("indoor", n_values=n_values, min_accuracy=1 / n_values,
                        n_state_samples=2 * n_values, n_obs_samples=4)
    truth = []
    for seed in range(6):
        env.reset(seed=seed)
        nw = env.scenario.n_cells
        truth.append(env.state()[-nw - 1:-1])  # the ground truth slice of state()
    freq = np.bincount(np.concatenate(truth).astype(int), minlength=n_values) / (6 * nw)
    assert len(freq) == n_values, freq  # no value beyond V - 1
    sd = np.sqrt((1 / n_values) * (1 - 1 / n_values) / (6 * nw))
    np.testing.assert_allclose(freq, 1 / n_values, atol=5 * sd)


@wires("n_obs_samples")
def test_utility_is_bounded_by_the_observation_samples():
    """``U[i](c_k)`` is a mutual information with the sample index ``l``: ``0 <= U <= log2 n_y``.

    One observation sample carries no information (``U = 0`` up to round-off).
    """
    for n_y in (1, 2):
        env = tiny_env(n_obs_samples=n_y, n_consensus_rounds=3)
        for seed in range(3):
            _, infos = env.reset(seed=seed)
            u = np.array([i["utility_bits"] for i in infos.values()])
            assert np.all(u >= -ATOL) and np.all(u <= np.log2(n_y) + ATOL), (n_y, u)
            if n_y == 1:
                np.testing.assert_allclose(u, 0.0, atol=1e-12)
    # with more samples the same robots expect information: the zero above is n_y's doing
    env = tiny_env(n_obs_samples=64, n_consensus_rounds=3)
    _, infos = env.reset(seed=0)
    assert min(i["utility_bits"] for i in infos.values()) > 0.1


@wires("resample_threshold")
def test_resampling_happens_exactly_below_the_threshold():
    """Systematic resampling iff ``ESS < threshold n_x`` (Algorithm 2, line 7).

    A twin that never resamples gives the post-update weights, hence every robot's ESS; the env
    with a threshold just above a robot's ESS ratio resamples it (equal weights), just below does not.
    """
    twin = tiny_env(resample_threshold=0.0)
    twin.reset(seed=3)
    twin.step({})
    ratio = belief.effective_sample_size(twin.log_weights) / twin.scenario.n_state_samples
    assert np.all(ratio < 0.97) and np.all(ratio > 0.1), ratio  # every robot learned a little
    nx = twin.scenario.n_state_samples
    for i in range(5):
        for shift, expect in ((+0.02, True), (-0.02, False)):
            env = tiny_env(resample_threshold=float(ratio[i] + shift))
            env.reset(seed=3)
            env.step({})
            uniform = np.all(env.log_weights[i] == -np.log(nx))
            assert uniform == expect, (i, ratio[i], shift)


@wires("common_random_numbers")
def test_common_random_numbers_share_the_sample_indices():
    """With CRN every robot draws its ``l``-th observation sample with the same uniform.

    At reset all weights are equal, so the drawn state indices coincide across robots. Sensors
    that are practically noiseless over every cell (``p_max = 1 - 1e-12``, huge footprints) let
    the test read which state samples each ``y[i, l]`` may have come from.
    """
    def candidates(env):
        u = env.unwrapped
        y = u.field.obs_samples  # (n_r, n_y, n_w)
        match = (y[:, :, None, :] == u.states[:, None, :, :]).all(axis=-1)  # (n_r, n_y, n_x)
        assert match.any(axis=2).all()  # every sample is some state, observed without error
        return match

    part = Partition.hexagonal(5, 2, 2.0)  # 10 cells: the samples' patterns are nearly unique
    kw = dict(partition=part, n_robots=2, sensor_radii=(1e6, 1e6), max_accuracy=(1 - 1e-12,) * 2,
              start=((3.0, 1.0), (6.0, 1.0)), arena=((-1.0, -1.0), (12.0, 6.0)),
              n_state_samples=64, n_obs_samples=64)
    shared = {}
    for crn in (True, False):
        env = tiny_env(common_random_numbers=crn, **kw)
        env.reset(seed=4)
        match = candidates(env)
        # a state index both robots' l-th samples can have come from
        shared[crn] = (match[0] & match[1]).any(axis=1).mean()
    assert shared[True] == 1.0
    # independent draws coincide with probability 1/n_x per l (plus rare duplicate patterns):
    # the shared count is ~ Binomial(64, 1/64 + dup), P(>= 16 of 64) < 1e-6 even for dup = 0.05
    assert shared[False] < 0.25, shared


@wires("stay_probability")
def test_transition_models_use_stay_probability():
    """Samples propagate with ``stay_probability`` (Algorithm 2 line 3); the centralized
    reference predicts with it (eq. 5).

    ``stay = 0``: every sample's every cell changes (binary: flips). ``stay = 1 / V``: the
    transition matrix is uniform, so the reference is uniform after every step.
    """
    for n_values in (2, 3):
        env = tiny_env(stay_probability=0.0, n_values=n_values, min_accuracy=1 / n_values)
        env.reset(seed=5)
        before = env.states.copy()
        env.step({})
        if n_values == 2:
            np.testing.assert_array_equal(env.states, 1 - before)
        else:
            assert np.all(env.states != before)
    env = tiny_env({"centralized_reference": True}, stay_probability=0.5)
    env.reset(seed=5)
    for _ in range(3):
        _, _, _, _, infos = env.step({})
        for info in infos.values():
            assert info["centralized_entropy_bits"] == pytest.approx(2.0, abs=ATOL)
    # default stay = 0.99 keeps most of what was learnt
    env = tiny_env({"centralized_reference": True})
    env.reset(seed=5)
    _, _, _, _, infos = env.step({})
    assert infos["robot_0"]["centralized_entropy_bits"] < 1.9


@wires("truth_flip_probability")
def test_ground_truth_flips_with_its_probability():
    """``truth_flip_probability = 1``: every cell changes every step; 0: it never does."""
    for n_values in (2, 3):
        env = tiny_env(truth_flip_probability=1.0, n_values=n_values, min_accuracy=1 / n_values)
        env.reset(seed=6)
        for _ in range(3):
            before = env.truth.copy()
            env.step({})
            assert np.all(env.truth != before)
            if n_values == 2:
                np.testing.assert_array_equal(env.truth, 1 - before)
    # an intermediate probability, with the metropolis rule: binary cells flip independently.
    # 10 cells x 40 steps = 400 draws at p = 0.3: mean 120, sd sqrt(400 * 0.3 * 0.7) = 9.2;
    # the window 120 +- 46 is 5 sd.
    env = InfoGatherEnv("indoor", n_state_samples=16, n_obs_samples=16, truth_flip_probability=0.3,
                        consensus_rule="metropolis", max_cycles=40)
    env.reset(seed=7)
    flips = 0
    while env.agents:
        before = env.truth.copy()
        _, rewards, _, _, infos = env.step({})
        flips += int((env.truth != before).sum())
        assert all(np.isfinite(r) for r in rewards.values())
    assert abs(flips - 120) <= 46, flips


# --------------------------------------------------------------------------- motion
def two_robots(**fields):
    """Two robots 3 m apart on the x axis, each commanded toward the other."""
    kw = dict(n_robots=2, sensor_radii=(2.5, 2.5), max_accuracy=(0.9, 0.9),
              start=((0.0, 0.0), (3.0, 0.0)), arena=((-2.0, -2.0), (6.0, 2.0)))
    env = tiny_env(**{**kw, **fields})
    env.reset(seed=0)
    return env, {"robot_0": np.array([1.0, 0.0]), "robot_1": np.array([-1.0, 0.0])}


@wires("safety_radius")
@pytest.mark.parametrize("radius", [0.0, 0.5, 2.0])
def test_robots_stop_at_the_safety_radius(radius):
    env, toward = two_robots(safety_radius=radius, max_speed=0.25, sample_period=1.0)
    for _ in range(20):  # 5 m of commanded travel each
        env.step(toward)
    (a, b) = env.positions
    if radius == 0:  # no shapes: pure integration, they cross
        np.testing.assert_allclose([a[0], b[0]], [5.0, -2.0], atol=1e-9)
    else:
        gap = np.linalg.norm(a - b)
        assert radius - 1e-9 <= gap < radius * 1.05, gap
        assert a[0] < b[0]


@wires("physics_substeps")
def test_substeps_resolve_contacts_within_the_step():
    """One 2 m move per step: with a single substep the robots jump through each other (1 m gap
    after the move, no contact seen); ten substeps of 0.2 m catch the contact."""
    order = {}
    for substeps in (1, 10):
        env, toward = two_robots(safety_radius=0.5, max_speed=1.0, sample_period=2.0,
                                 physics_substeps=substeps)
        env.step(toward)
        (a, b) = env.positions
        order[substeps] = a[0] < b[0]
        assert np.linalg.norm(a - b) >= 0.5 - 1e-9
    assert order == {1: False, 10: True}


@wires("max_speed", "sample_period")
@pytest.mark.parametrize("max_speed, sample_period", [(0.3, 0.5), (0.05, 3.0)])
def test_displacement_is_the_integrator(max_speed, sample_period):
    """Eq. (8): ``c_{k+1} = c_k + T_s max_speed u`` for far-apart robots."""
    env = tiny_env(max_speed=max_speed, sample_period=sample_period)
    env.reset(seed=0)
    start = env.positions.copy()
    u = np.array([[0.3, -0.5], [1.0, 0.0], [-0.2, 0.2], [-1.0, 0.4], [0.0, -1.0]])
    env.step({f"robot_{i}": u[i] for i in range(5)})
    np.testing.assert_allclose(env.positions, start + sample_period * max_speed * u, atol=1e-12)


@wires("arena")
def test_robots_are_held_in_the_arena():
    arena = ((-0.5, -1.5), (4.5, 1.0))
    env = tiny_env(arena=arena, max_speed=0.5, sample_period=1.0)
    env.reset(seed=0)
    lay = observation_layout(env.scenario.n_cells)
    space = env.observation_space("robot_0")
    np.testing.assert_array_equal(space.low[lay["position"]], arena[0])
    np.testing.assert_array_equal(space.high[lay["position"]], arena[1])
    for _ in range(12):  # 6 m of travel: every robot reaches a wall
        env.step({a: np.array([-1.0, 1.0]) for a in env.agents})
    np.testing.assert_allclose(env.positions[:, 0], arena[0][0], atol=1e-12)
    np.testing.assert_allclose(env.positions[:, 1], arena[1][1], atol=1e-12)


@wires("control_gain")
def test_gradient_policy_uses_the_scenario_gain():
    """Eq. (13): ``u = gamma dU/dc`` (nats per metre) with ``gamma = control_gain``."""
    for gain in (0.4, 7.0):
        env = tiny_env(control_gain=gain, max_speed=0.3)
        obs, _ = env.reset(seed=0)
        lay = observation_layout(env.scenario.n_cells)
        actions = GradientPolicy(env).actions(obs)
        for a, act in actions.items():
            grad_bits = obs[a][lay["utility_gradient"]].astype(np.float64)
            expected = np.clip(gain * LN2 * grad_bits / 0.3, -1, 1)
            np.testing.assert_allclose(act, expected, rtol=1e-6, atol=1e-9)
        assert any(np.any(np.abs(act) > 1e-3) for act in actions.values())


@wires("n_robots")
@pytest.mark.parametrize("n_robots", [1, 3])
def test_one_agent_per_robot(n_robots):
    env = tiny_env(n_robots=n_robots, sensor_radii=(2.5,) * n_robots,
                   max_accuracy=(0.8,) * n_robots, start=GRAPH_START[:n_robots])
    obs, _ = env.reset(seed=0)
    assert env.possible_agents == [f"robot_{i}" for i in range(n_robots)] == list(obs)
    nw = env.scenario.n_cells
    assert env.state().shape == (n_robots * (4 + nw) + nw + 1,)
    _, rewards, *_ = env.step({})
    assert len(rewards) == n_robots


# --------------------------------------------------------------------------- env options
@wires("max_cycles")
@pytest.mark.parametrize("max_cycles", [1, 3])
def test_truncation_and_time_follow_max_cycles(max_cycles):
    env = tiny_env({"max_cycles": max_cycles})
    lay = observation_layout(env.scenario.n_cells)
    env.reset(seed=0)
    for k in range(1, max_cycles + 1):
        obs, _, _, truncs, _ = env.step({})
        assert all(truncs.values()) == (k == max_cycles)
        assert obs["robot_0"][lay["time"]][0] == pytest.approx(k / max_cycles)
    assert env.agents == []


@wires("render_mode")
def test_render_mode_decides_what_render_returns():
    env = tiny_env({"render_mode": "rgb_array"})
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    env.close()
    plain = tiny_env()
    plain.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert plain.render() is None


@wires("reward", "team_reward")
@pytest.mark.parametrize("reward", ["utility", "entropy_drop"])
@pytest.mark.parametrize("team", [False, True])
def test_reward_is_the_chosen_quantity(reward, team):
    """utility: ``U[i]`` at the new position (the twin's field); entropy_drop: entropy fall;
    team_reward: the mean over the robots."""
    env = tiny_env({"reward": reward, "team_reward": team, "max_cycles": 4})
    twin = tiny_env({"max_cycles": 4})
    _, infos = env.reset(seed=8)
    twin.reset(seed=8)
    act = {a: np.array([0.5, -0.3]) for a in env.agents}
    for _ in range(3):
        previous = infos
        _, rewards, _, _, infos = env.step(act)
        own = {a: twin.utility(a, env.positions[int(a[-1])]) for a in rewards}
        twin.step(act)
        if reward == "entropy_drop":
            own = {a: previous[a]["entropy_bits"] - infos[a]["entropy_bits"] for a in rewards}
        mean = np.mean(list(own.values()))
        for a in rewards:
            np.testing.assert_allclose(rewards[a], mean if team else own[a], rtol=1e-10, atol=1e-12)
        assert len({round(v, 12) for v in own.values()}) > 1  # robots differ: team is not a no-op


@wires("centralized_reference")
def test_centralized_reference_is_reported_only_when_asked():
    for flag in (True, False):
        env = tiny_env({"centralized_reference": flag}, n_values=3, min_accuracy=1 / 3)
        _, infos = env.reset(seed=0)
        _, _, _, _, later = env.step({})
        for i, j in zip(infos.values(), later.values()):
            assert ("centralized_entropy_bits" in i) == flag == ("centralized_entropy_bits" in j)
            if flag:  # the exact uniform prior over 2 cells of 3 values
                assert i["centralized_entropy_bits"] == pytest.approx(2 * np.log2(3), abs=ATOL)
                assert j["centralized_entropy_bits"] < 2 * np.log2(3) - 0.01


@wires("failures")
def test_failed_robot_is_terminated_at_its_step():
    env = tiny_env({"failures": {"robot_2": 2}, "max_cycles": 4})
    env.reset(seed=0)
    _, _, terms, _, infos = env.step({})
    assert not any(terms.values()) and infos["robot_1"]["n_neighbors"] == 2
    _, _, terms, _, _ = env.step({})
    assert terms == {a: a == "robot_2" for a in env.possible_agents}
    obs, _, _, _, infos = env.step({})
    assert "robot_2" not in obs and "robot_2" not in env.agents
    # robot_2 was the hub: robots 3 and 4 are now isolated, robot 1 has one neighbour
    assert [infos[a]["n_neighbors"] for a in ("robot_0", "robot_1", "robot_3", "robot_4")] == [1, 1, 0, 0]
