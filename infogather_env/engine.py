"""The world-batched engine: every state array with a leading world axis, one step for all worlds.

:class:`EngineState` holds everything that changes during an episode, for ``n_worlds``
independent worlds of the same :class:`~infogather_env.scenarios.Scenario`; :class:`EngineConfig`
holds what does not (the scenario, the episode options). :func:`reset_worlds` starts episodes in
some worlds and :func:`step` maps a state and the velocity commands to the next state and the
step's outputs, following the paper's cycle (Fig. 5, Algorithm 1) exactly as the single
environment does::

    move (eq. 8) -> U[i] at the new configuration (eq. 11, the reward) -> observe
    -> belief consensus (observed, eq. 21) -> SIR (Algorithm 2) -> ground truth evolves
    -> marginals and entropy -> failures -> next observation samples and belief consensus
       (sampled, eq. 19-20) -> U[i] and its gradient at c_k (eq. 11-12)

The numerical kernels see the live robots of every world flattened into one robot axis
(world-major, robots in index order within a world): sensors, sampling, SIR and the utility
treat each robot independently, and consensus runs in each world separately (compiled kernels
over the worlds; for large swarms the sparse form over the block-diagonal adjacency of all
worlds' disk graphs), its weights kept from one consensus to the next while the graph stays
the same. Physics moves every world in one call (:class:`~infogather_env.physics.BatchedPhysics`).

The Scenario's options act as in the single environment: with ``release_interval = k`` only
robots both active and released (robot ``i`` from step ``i k``) move, sense and communicate;
``resample_sensors`` draws each world's sensors at its reset; ``sampled_estimator`` selects the
sampled consensus's draws and exponent (``estimators.py``).

Seeding: each world has its own ``numpy.random.Generator``. :class:`WorldStreams` gives the
kernels one generator-like object over the flattened robot axis that draws each world's rows
from that world's generator, in world order, with the shapes the single environment draws, so
world ``k`` seeded with ``s`` follows the single environment reset with seed ``s``. Those draws
(one call per world and draw site) are the only per-world Python loop of a step, besides the
optional centralized reference and the pymunk step of worlds with possible contacts.

Use::

    config = EngineConfig(scenarios.get("indoor"), n_worlds=8, max_cycles=200)
    state = make_state(config)
    reset_worlds(config, state, np.ones(8, dtype=bool), seeds=range(8))
    state, out = step(config, state, velocities)  # (8, n_r, 2), fractions of max_speed
    obs = observations(config, state)             # (8, n_r, obs_dim) float32
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium.utils import seeding

from . import belief, consensus, estimators, information, sensors
from ._engine_outputs import centralized_entropy_bits, global_state, observation_layout, observations
from ._engine_phases import _merge_fields, _released, _shared_state_draws
from .batched_physics import BatchedPhysics
from .exact import FactoredFilter
from .scenarios import Scenario, start_positions
from .streams import DrawPool, WorldStreams
from .world import evolve_truth, sample_truth

__all__ = [
    "REWARDS",
    "EngineConfig",
    "EngineState",
    "StepOutputs",
    "WorldStreams",
    "make_state",
    "reset_worlds",
    "step",
    "observed_update",
    "sampled_consensus",
    "observations",
    "global_state",
    "centralized_entropy_bits",
    "observation_layout",
]

REWARDS = ("utility", "entropy_drop")


# --------------------------------------------------------------------------- config and state
@dataclass(frozen=True)
class EngineConfig:
    """What stays fixed over episodes: the scenario and the environment's options.

    Attributes
    ----------
    scenario : Scenario
    n_worlds : int
    max_cycles : int
        Steps before truncation.
    reward : str
        ``"utility"`` or ``"entropy_drop"``.
    team_reward : bool
    centralized_reference : bool
    fail_step : (n_robots,) int64
        The step at which each robot fails, 0 for never.
    """

    scenario: Scenario
    n_worlds: int = 1
    max_cycles: int = 200
    reward: str = "utility"
    team_reward: bool = False
    centralized_reference: bool = False
    fail_step: np.ndarray = None

    def __post_init__(self):
        nr = self.scenario.n_robots
        if isinstance(self.n_worlds, bool) or int(self.n_worlds) != self.n_worlds or self.n_worlds < 1:
            raise ValueError(f"n_worlds: must be an integer >= 1, got {self.n_worlds!r}")
        if self.reward not in REWARDS:
            raise ValueError(f"reward: must be one of {REWARDS}, got {self.reward!r}")
        fail = np.zeros(nr, dtype=np.int64) if self.fail_step is None else np.asarray(self.fail_step)
        if fail.shape != (nr,):
            raise ValueError(f"fail_step: must have shape ({nr},), got {fail.shape}")
        fail = fail.astype(np.int64)
        fail.setflags(write=False)
        object.__setattr__(self, "fail_step", fail)
        object.__setattr__(self, "n_worlds", int(self.n_worlds))

    @property
    def layout(self) -> dict[str, slice]:
        """The observation layout (:func:`observation_layout`)."""
        return observation_layout(self.scenario.n_cells, self.scenario.n_values)

    @property
    def obs_dim(self) -> int:
        """Length of one agent's observation."""
        return self.layout["time"].stop

    @property
    def state_dim(self) -> int:
        """Length of one world's global state (:func:`global_state`)."""
        sc = self.scenario
        return sc.n_robots * (4 + sc.n_cells * (sc.n_values - 1)) + sc.n_cells + 1

    @property
    def sensors(self) -> sensors.SensorArray:
        """The scenario's sensors for every world, world-major: ``n_worlds * n_robots`` rows.

        The sensors of an episode are :attr:`EngineState.sensors` (they differ from these with
        ``resample_sensors``).
        """
        sc = self.scenario
        return sensors.SensorArray(
            sc.partition.centers, np.tile(sc.sensor_radii, self.n_worlds),
            np.tile(sc.max_accuracy, self.n_worlds), sc.min_accuracy, sc.sensor_profile,
        )


@dataclass
class EngineState:
    """Everything that changes in an episode, for ``W = n_worlds`` worlds of ``n_r`` robots.

    Attributes
    ----------
    rngs : list of numpy.random.Generator
        One per world.
    num_steps : (W,) int64
        Steps taken in the current episode.
    positions : (W, n_r, 2) float64
        ``c[i]``.
    active : (W, n_r) bool
        Robots that have not failed.
    released : (W, n_r) bool
        Robots released by the schedule (robot ``i`` at step ``i * release_interval``); only
        robots both active and released move, sense and communicate.
    sensors : sensors.SensorArray
        The episode's sensors of every world, world-major (``W n_r`` rows): the scenario's, or
        drawn anew at each reset with ``resample_sensors``.
    truth : (W, n_w) int8
        The ground truth.
    states : (W, n_r, n_x, n_w) int8
        State samples ``x[i, j]``.
    log_weights : (W, n_r, n_x) float64
        Normalized log weights.
    marginals : (W, n_r, n_w, V) float64
        Cell marginals of the weighted samples.
    entropy : (W, n_r) float64
        Sum of the cell-marginal entropies, bits.
    adjacency : (W, n_r, n_r) int8
        Disk graph among the active robots at ``c_k`` (the sampled consensus's).
    beta : (W, n_r) float64
        Sampled consensus exponents (0 for failed robots).
    utility_k : (W, n_r) float64
        ``U[i](c_k)``, bits.
    gradient_k : (W, n_r, 2) float64
        ``dU[i]/dc[i]`` at ``c_k``, bits per metre (eq. 12).
    utility_bits : (W, n_r) float64
        ``U[i]`` at the configuration where the last observation was taken (the reward).
    field : information.UtilityField
        The step's utility field for the active robots, rows given by ``field_index``.
    field_index : (W, n_r) int64
        Row of each robot in ``field``, -1 for failed robots.
    physics : BatchedPhysics
        The robots' motion (its positions equal ``positions``).
    reference : list of FactoredFilter or None
        The exact centralized posterior per world (``centralized_reference=True``).
    b_buffer : (W n_r, n_x, n_y) float64 or float32 (``Scenario.dtype``)
        Storage of eq. (11)'s ``B``, reused step after step.
    consensus_weights : consensus.WorldWeights or consensus.SparseWeights or None
        The weights ``psi`` of the last belief consensus, with the graph they belong to; the
        next consensus keeps them for every graph that has not changed.
    draw_pool : streams.DrawPool or None
        Worker threads of the per-world draws (:class:`~infogather_env.streams.WorldStreams`)
        and of the pymunk steps of worlds with contacts (``physics.pool``).
    """

    rngs: list
    num_steps: np.ndarray
    positions: np.ndarray
    active: np.ndarray
    released: np.ndarray
    sensors: sensors.SensorArray
    truth: np.ndarray
    states: np.ndarray
    log_weights: np.ndarray
    marginals: np.ndarray
    entropy: np.ndarray
    adjacency: np.ndarray
    beta: np.ndarray
    utility_k: np.ndarray
    gradient_k: np.ndarray
    utility_bits: np.ndarray
    field: information.UtilityField | None
    field_index: np.ndarray
    physics: BatchedPhysics
    reference: list | None
    b_buffer: np.ndarray
    consensus_weights: object = None
    draw_pool: DrawPool | None = None


@dataclass(frozen=True)
class StepOutputs:
    """What one :func:`step` reports, per world and robot.

    Attributes
    ----------
    live : (W, n_r) bool
        Robots alive during the step (they get rewards and observations; those not yet
        released get reward 0).
    rewards : (W, n_r) float64
        0 for robots not live.
    terminated : (W, n_r) bool
        Robots that failed at this step.
    truncated : (W,) bool
        Worlds whose episode reached ``max_cycles``.
    """

    live: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray


# --------------------------------------------------------------------------- reset
def make_state(config: EngineConfig) -> EngineState:
    """An engine state with every array allocated; call :func:`reset_worlds` before stepping."""
    sc = config.scenario
    w, nr, nx, nw, v = config.n_worlds, sc.n_robots, sc.n_state_samples, sc.n_cells, sc.n_values
    start = np.broadcast_to(start_positions(sc), (w, nr, 2))
    pool = DrawPool() if w > 1 else None
    physics = BatchedPhysics(start, sc.safety_radius, sc.bounds, substeps=sc.physics_substeps, pool=pool)
    return EngineState(
        rngs=[seeding.np_random(None)[0] for _ in range(w)],
        num_steps=np.zeros(w, dtype=np.int64),
        positions=physics.positions,
        active=np.zeros((w, nr), dtype=bool),
        released=np.zeros((w, nr), dtype=bool),
        sensors=config.sensors,
        truth=np.zeros((w, nw), dtype=np.int8),
        states=np.zeros((w, nr, nx, nw), dtype=np.int8),
        log_weights=np.full((w, nr, nx), -np.log(nx)),
        marginals=np.full((w, nr, nw, v), 1.0 / v),
        entropy=np.zeros((w, nr)),
        adjacency=np.zeros((w, nr, nr), dtype=np.int8),
        beta=np.zeros((w, nr)),
        utility_k=np.zeros((w, nr)),
        gradient_k=np.zeros((w, nr, 2)),
        utility_bits=np.zeros((w, nr)),
        field=None,
        field_index=np.full((w, nr), -1, dtype=np.int64),
        physics=physics,
        reference=[None] * w if config.centralized_reference else None,
        b_buffer=np.empty((w * nr, nx, sc.n_obs_samples), dtype=sc.dtype),
        draw_pool=pool,
    )


def reset_worlds(config: EngineConfig, state: EngineState, worlds, seeds=None) -> EngineState:
    """Start new episodes in ``worlds``: ground truth, uniform beliefs, starts, step-0 consensus.

    Draws as the single environment's ``reset``: the sensors (``resample_sensors``), the truth,
    the initial samples, then the first sampled consensus, each from the world's own generator.

    Parameters
    ----------
    worlds : (n_worlds,) bool
        The worlds to reset; the others are untouched (their generators too).
    seeds : sequence of (int or None), optional
        One per world in ``worlds`` (in world order): a world given an int is reseeded with
        ``gymnasium.utils.seeding.np_random(seed)``; ``None`` keeps its generator going.

    Returns
    -------
    EngineState
        ``state``, updated in place (its arrays are replaced or written).
    """
    sc = config.scenario
    worlds = np.asarray(worlds, dtype=bool)
    ks = np.flatnonzero(worlds)
    seeds = [None] * len(ks) if seeds is None else list(seeds)
    if len(seeds) != len(ks):
        raise ValueError(f"seeds: one per reset world expected ({len(ks)}), got {len(seeds)}")
    radii = state.sensors.radii.reshape(config.n_worlds, sc.n_robots).copy()
    p_max = state.sensors.max_accuracy.reshape(config.n_worlds, sc.n_robots).copy()
    pairs = np.unique(np.stack([sc.sensor_radii, sc.max_accuracy], axis=1), axis=0)
    for k, seed in zip(ks, seeds):  # per-world draws, in the single environment's order
        if seed is not None:
            state.rngs[k] = seeding.np_random(int(seed))[0]
        rng = state.rngs[k]
        if sc.resample_sensors:  # Sec. V-D: each robot's (radius, p_max) drawn from the set
            pick = rng.integers(0, len(pairs), size=sc.n_robots)
            radii[k], p_max[k] = pairs[pick, 0], pairs[pick, 1]
        state.truth[k] = sample_truth(sc.n_cells, sc.n_values, rng)
        state.states[k], state.log_weights[k] = belief.init_samples(
            sc.n_robots, sc.n_state_samples, sc.n_cells, sc.n_values, rng
        )
        if state.reference is not None:
            state.reference[k] = FactoredFilter(sc.n_cells, sc.n_values, sc.stay_probability)
    if sc.resample_sensors:
        state.sensors = sensors.SensorArray(
            sc.partition.centers, radii.ravel(), p_max.ravel(), sc.min_accuracy, sc.sensor_profile
        )
    state.num_steps[worlds] = 0
    state.active[worlds] = True
    state.released = _released(config, state.num_steps)
    state.physics.reset_worlds(worlds, start_positions(sc))
    state.positions = state.physics.positions
    marg, ent = belief.marginals_and_entropy(
        state.states[worlds].reshape(-1, sc.n_state_samples, sc.n_cells),
        state.log_weights[worlds].reshape(-1, sc.n_state_samples), sc.n_values,
    )
    state.marginals[worlds] = marg.reshape(len(ks), sc.n_robots, sc.n_cells, sc.n_values)
    state.entropy[worlds] = ent.reshape(len(ks), sc.n_robots)
    sampled_consensus(config, state, worlds)
    state.utility_bits[worlds] = state.utility_k[worlds]  # before any move, U at c_0
    return state


# --------------------------------------------------------------------------- step
def step(config: EngineConfig, state: EngineState, velocities: np.ndarray):
    """One step of every world (Algorithm 1), in the single environment's order.

    Parameters
    ----------
    velocities : (n_worlds, n_robots, 2) float64
        Velocity commands as a fraction of ``max_speed``, already clipped to [-1, 1]; rows of
        failed robots and of robots not yet released are ignored.

    Returns
    -------
    state : EngineState
        The next state (``state`` updated in place: its utility field's buffer is reused).
    outputs : StepOutputs
    """
    sc = config.scenario
    w, nr = config.n_worlds, sc.n_robots
    live = state.active.copy()
    part = live & state.released  # moving, sensing and communicating
    u = np.where(part[..., None], velocities, 0.0)
    # eq. (8): integrator dynamics for T_s, velocities in U = [-max_speed, max_speed]^2
    state.positions = state.physics.step(u * sc.max_speed, sc.sample_period, active=part)
    flat = np.flatnonzero(part.ravel())
    pos = state.positions.reshape(-1, 2)
    # reward: U[i] (eq. 11) at the configuration where the observation is taken
    state.utility_bits = np.zeros((w, nr))
    accuracy = None
    if len(flat):
        # Sec. V-A: q and dq at the new positions, once for the reward, the observation and the
        # next field (eq. 12 needs dq there)
        accuracy = (flat, *state.sensors.accuracy_and_gradient(pos[flat], flat))
        utility_new, _ = information.evaluate(
            state.field, pos[flat], state.field_index.ravel()[flat], gradient=False,
            accuracy=accuracy[1],
        )
        state.utility_bits.ravel()[flat] = utility_new * information.LOG2E
        _observed_update(config, state, flat, accuracy[1])
    truth_rng = WorldStreams(state.rngs, np.arange(w), pool=state.draw_pool)
    state.truth = evolve_truth(state.truth, sc.truth_flip_probability, sc.n_values, truth_rng)
    old_entropy = state.entropy
    marg, ent = belief.marginals_and_entropy(
        state.states.reshape(w * nr, sc.n_state_samples, sc.n_cells),
        state.log_weights.reshape(w * nr, sc.n_state_samples), sc.n_values,
    )
    state.marginals = marg.reshape(w, nr, sc.n_cells, sc.n_values)
    state.entropy = ent.reshape(w, nr)
    state.num_steps = state.num_steps + 1
    state.released = _released(config, state.num_steps)

    # rewards for the robots alive during this step (0 for those not yet released)
    r = state.utility_bits.copy() if config.reward == "utility" else old_entropy - state.entropy
    if config.team_reward:
        n_part = part.sum(axis=1)
        mean = np.where(part, r, 0.0).sum(axis=1) / np.maximum(n_part, 1)
        r = np.where(part, mean[:, None], 0.0)
    rewards = np.where(live, r, 0.0)

    # failures: the robot is terminated and leaves the network
    terminated = live & (config.fail_step[None, :] == state.num_steps[:, None])
    if terminated.any():
        state.active = state.active & ~terminated
        state.physics.remove(terminated)
    truncated = state.num_steps >= config.max_cycles
    _sampled_consensus(config, state, np.ones(w, dtype=bool), accuracy)
    return state, StepOutputs(live=live, rewards=rewards, terminated=terminated, truncated=truncated)


def _consensus(config: EngineConfig, adjacency: np.ndarray, degree: np.ndarray, l0: np.ndarray,
               flat: np.ndarray, previous=None):
    """Belief consensus of the robots ``flat`` in their own worlds: ``(log_pi, beta)`` per row.

    Small networks run per world in the compiled kernels (``consensus.world_weights``, then
    ``consensus.apply_world_weights`` on the rows ``flat``); from ``consensus.AUTO_SPARSE_MIN``
    robots on, the worlds' block-diagonal adjacency goes to the sparse form. The weights ``psi``
    of ``previous`` are kept for every graph that equals its own.

    Parameters
    ----------
    adjacency : (W, n_r, n_r) int8, zero for robots not in ``flat``
    degree : (W, n_r) int64
        Its row sums.
    l0 : (n, ...) float64
        The log beliefs of the robots ``flat`` (flat world-major indices, ascending).
    previous : consensus.WorldWeights or consensus.SparseWeights, optional
        The weights of the last consensus.

    Returns
    -------
    log_pi : (n, ...) float64
    beta : (n,) float64
    weights : consensus.WorldWeights or consensus.SparseWeights
        For the next consensus.
    """
    sc = config.scenario
    rounds, rule = sc.n_consensus_rounds, sc.consensus_rule
    if sc.n_robots >= consensus.AUTO_SPARSE_MIN:
        adj = consensus.block_adjacency(adjacency, degree, flat)
        weights = consensus.sparse_weights(adj, rounds, rule, previous=previous)
        return (*consensus.apply_sparse_weights(weights, l0), weights)
    weights = consensus.world_weights(adjacency, rounds, rule, previous=previous)
    # l0: the kernels' finite log likelihoods of the robots flat, the graphs' only members
    return (*consensus.apply_world_weights_unchecked(weights, l0, flat), weights)


def observed_update(config: EngineConfig, state: EngineState, flat: np.ndarray) -> None:
    """Observe the ground truth, belief consensus (observed, eq. 21), SIR, centralized reference.

    The part of :func:`step` after the move and the reward, in place on ``state``: the
    observation and its log likelihood (``sensors.read``), then eq. (21) and SIR (Algorithm 2)
    fused per robot on the state arrays (``belief.observed_sir_update``), all compiled. Draws
    from the worlds' generators as :func:`step` does.

    Parameters
    ----------
    flat : (n,) int
        Flat (world-major) indices of the robots that observe, ascending, each active and
        released (``numpy.flatnonzero((state.active & state.released).ravel())`` in a step).
    """
    flat = _checked_rows(config, state, flat)
    _observed_update(config, state, flat)


def sampled_consensus(config: EngineConfig, state: EngineState, worlds: np.ndarray) -> None:
    """Observation samples, belief consensus (sampled, eq. 19-20) and the utility field (eq. 11-12).

    The last part of :func:`step` (and of :func:`reset_worlds`), in place on ``state``, for the
    active and released robots of ``worlds``; the other worlds keep their field rows,
    consensus results and generators untouched.

    Parameters
    ----------
    worlds : (n_worlds,) bool
    """
    worlds = np.asarray(worlds)
    if worlds.shape != (config.n_worlds,) or worlds.dtype != bool:
        raise ValueError(f"worlds: a ({config.n_worlds},) bool array expected, got {worlds.dtype} "
                         f"{worlds.shape}")
    _sampled_consensus(config, state, worlds)


def _checked_rows(config: EngineConfig, state: EngineState, flat) -> np.ndarray:
    """``flat`` as int64 flat indices of active, released robots, ascending; else ValueError."""
    flat = np.asarray(flat)
    if flat.ndim != 1 or (len(flat) and not np.issubdtype(flat.dtype, np.integer)):
        raise ValueError(f"flat: a 1-d array of robot indices expected, got {flat.dtype} {flat.shape}")
    flat = flat.astype(np.int64)
    part = (state.active & state.released).ravel()
    if len(flat) and (flat.min() < 0 or flat.max() >= part.size or np.any(np.diff(flat) <= 0)
                      or not part[flat].all()):
        raise ValueError("flat: ascending flat indices of active, released robots expected")
    return flat


def _observed_update(config: EngineConfig, state: EngineState, flat: np.ndarray, q=None) -> None:
    """:func:`observed_update` of checked rows; ``q (n, n_w)`` at the robots' positions if known."""
    sc = config.scenario
    w, nr = config.n_worlds, sc.n_robots
    if len(flat) == 0:
        return
    rows = flat // nr  # the world of each robot
    streams = WorldStreams(state.rngs, rows, pool=state.draw_pool)
    if q is None:
        q = state.sensors.accuracy(state.positions.reshape(-1, 2)[flat], flat)
    truth = state.truth[rows]
    uniforms, shifts = sensors.draw_reading_numbers(truth.shape, sc.n_values, streams)
    y, l0 = sensors.read(truth, q, sc.n_values, uniforms, shifts)
    # belief consensus (observed) on the belief vectors pi_0[j] = P(y[i] | x_j), eq. (21)
    live = np.zeros(w * nr, dtype=bool)
    live[flat] = True
    adjacency, degree = consensus.disk_graphs(state.positions, live.reshape(w, nr), sc.comm_radius)
    lpi, beta, state.consensus_weights = _consensus(
        config, adjacency, degree, l0, flat, state.consensus_weights
    )
    # eq. (21) and sequential importance resampling (Algorithm 2), in place
    belief.observed_sir_update(
        state.states.reshape(w * nr, sc.n_state_samples, sc.n_cells),
        state.log_weights.reshape(w * nr, sc.n_state_samples), flat, lpi, beta,
        sc.stay_probability, sc.n_values, streams, sc.resample_threshold,
    )
    if state.reference is not None:
        for k in np.unique(rows):  # optional analysis: one small exact filter per world
            state.reference[k].update(y[rows == k], q[rows == k])
            state.reference[k].predict()


def _sampled_consensus(config: EngineConfig, state: EngineState, worlds: np.ndarray,
                       accuracy=None) -> None:
    """:func:`sampled_consensus`; ``accuracy = (rows, q, dq)`` at the current positions if known.

    ``accuracy`` is used when its rows are this call's robots (no failure or release since).
    """
    sc = config.scenario
    w, nr = config.n_worlds, sc.n_robots
    chosen = state.active & state.released & worlds[:, None]
    flat = np.flatnonzero(chosen.ravel())
    adjacency, degree = consensus.disk_graphs(state.positions, chosen, sc.comm_radius)
    state.adjacency = np.where(worlds[:, None, None], adjacency, state.adjacency)
    for name in ("beta", "utility_k"):
        arr = getattr(state, name).copy()
        arr[worlds] = 0.0
        setattr(state, name, arr)
    state.gradient_k = state.gradient_k.copy()
    state.gradient_k[worlds] = 0.0
    keep = state.field_index.copy()
    keep[worlds] = -1
    if len(flat) == 0:
        state.field_index = keep
        if not (keep >= 0).any():
            state.field = None
        return
    rows = flat // nr  # the world of each robot
    streams = WorldStreams(state.rngs, rows, pool=state.draw_pool)
    pos = state.positions.reshape(-1, 2)[flat]
    if accuracy is None or not np.array_equal(accuracy[0], flat):
        accuracy = (flat, *state.sensors.accuracy_and_gradient(pos, flat))
    q = accuracy[1]
    states = state.states.reshape(w * nr, sc.n_state_samples, sc.n_cells)[flat]
    log_weights = state.log_weights.reshape(w * nr, sc.n_state_samples)[flat]
    if sc.sampled_estimator == "shared_draws":
        source, u_row, u_index = _shared_state_draws(adjacency, flat, sc.n_obs_samples, streams)
    elif sc.common_random_numbers:  # one row of index uniforms per world (Fig. 6)
        worlds_drawn, u_row = np.unique(rows, return_inverse=True)
        u_index = WorldStreams(state.rngs, worlds_drawn).random((len(worlds_drawn), sc.n_obs_samples))
        source = None
    else:
        source, u_row, u_index = None, None, streams.random((len(flat), sc.n_obs_samples))
    u_obs, shifts = sensors.draw_reading_numbers(
        (len(flat), sc.n_obs_samples, sc.n_cells), sc.n_values, streams
    )
    # Fig. 6 and eq. (19): index draws, readings and l0 (n, n_w V, n_y) in one compiled pass
    _, y, l0 = belief.observation_samples(
        states, log_weights, q, sc.n_values, u_index, u_obs, shifts, source, u_row
    )
    lpi, beta, state.consensus_weights = _consensus(
        config, adjacency, degree, l0, flat, state.consensus_weights
    )
    everything = bool(worlds.all())
    field, utility, grad = information.prepare(
        states, log_weights, y, lpi, estimators.sampled_beta(beta, sc.sampled_estimator), pos,
        state.sensors.subset(flat), sc.n_values,
        out=state.b_buffer if everything else None, dtype=sc.dtype,
        workspace=None if state.field is None else state.field.workspace, accuracy=accuracy[1:],
    )
    state.beta.ravel()[flat] = beta
    state.utility_k.ravel()[flat] = utility * information.LOG2E
    state.gradient_k.reshape(-1, 2)[flat] = grad * information.LOG2E
    if everything or state.field is None:
        index_of = np.full(w * nr, -1, dtype=np.int64)
        index_of[flat] = np.arange(len(flat))
        state.field, state.field_index = field, index_of.reshape(w, nr)
        if not everything:  # first reset of a subset: rows of other worlds are never read
            state.field_index[~worlds] = -1
        return
    state.field, state.field_index = _merge_fields(state.field, keep, field, flat)
