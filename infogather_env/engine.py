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
the same. Physics moves every world in one call (:class:`~infogather_env.batched_physics.BatchedPhysics`).

The Scenario's options act as in the single environment: with ``release_interval = k`` only
robots both active and released (robot ``i`` from step ``i k``) move, sense and communicate;
``resample_sensors`` draws each world's sensors at its reset, ``random_partition`` its cells
(before the sensors; :attr:`EngineState.cell_centers`, ``procedural.py``); ``sampled_estimator``
selects the sampled consensus's draws and exponent (``estimators.py``).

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

from . import belief, information, procedural, sensors
from ._engine_outputs import centralized_entropy_bits, global_state, observation_layout, observations
from ._engine_phases import (  # the step's phases, re-exported
    _observed_update,
    _released,
    _sampled_consensus,
    observed_update,
    sampled_consensus,
)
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
        ``resample_sensors``, and hold each world's cell centres with ``random_partition``).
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
    partitions : list of world.Partition
        Each world's cells: the scenario's, or drawn at each reset with ``random_partition``.
    cell_centers : (W, n_w, 2) float64
        Each world's cell centres (``partitions[k].centers``).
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
    partitions: list = None
    cell_centers: np.ndarray = None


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
        partitions=[sc.partition] * w,
        cell_centers=np.broadcast_to(sc.partition.centers, (w, nw, 2)).copy(),
    )


def reset_worlds(config: EngineConfig, state: EngineState, worlds, seeds=None) -> EngineState:
    """Start new episodes in ``worlds``: ground truth, uniform beliefs, starts, step-0 consensus.

    Draws as the single environment's ``reset``: the cells (``random_partition``), the sensors
    (``resample_sensors``), the truth, the initial samples, then the first sampled consensus,
    each from the world's own generator.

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
        if sc.random_partition:  # new cells first (procedural.py)
            state.partitions[k] = procedural.draw_partition(sc.partition, rng)
            state.cell_centers[k] = state.partitions[k].centers
        if sc.resample_sensors:  # Sec. V-D: each robot's (radius, p_max) drawn from the set
            pick = rng.integers(0, len(pairs), size=sc.n_robots)
            radii[k], p_max[k] = pairs[pick, 0], pairs[pick, 1]
        state.truth[k] = sample_truth(sc.n_cells, sc.n_values, rng)
        state.states[k], state.log_weights[k] = belief.init_samples(
            sc.n_robots, sc.n_state_samples, sc.n_cells, sc.n_values, rng
        )
        if state.reference is not None:
            state.reference[k] = FactoredFilter(sc.n_cells, sc.n_values, sc.stay_probability)
    if sc.resample_sensors or sc.random_partition:
        centers = (procedural.row_centers(state.cell_centers, sc.n_robots) if sc.random_partition
                   else sc.partition.centers)
        state.sensors = sensors.SensorArray(
            centers, radii.ravel(), p_max.ravel(), sc.min_accuracy, sc.sensor_profile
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
