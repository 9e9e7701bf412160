"""InfoGather: distributed robotic sensor networks (PettingZoo ParallelEnv).

A PettingZoo ``ParallelEnv`` of the multi-robot information-gathering system of Julian,
Angermann, Schwager & Rus, *Distributed robotic sensor networks: an information-theoretic
approach* (IJRR 2012).

| Import             | `from infogather_env import infogather_v0`                      |
|--------------------|-----------------------------------------------------------------|
| Actions            | Continuous                                                      |
| Parallel API       | Yes                                                             |
| Manual Control     | No                                                              |
| Agents             | `agents = ["robot_0", ..., "robot_{n_r - 1}"]`                  |
| Agents count       | `n_robots` (5 indoor/outdoor, 100 swarm)                        |
| Action Shape       | `(2,)`                                                          |
| Action Values      | `[-1, 1]` (fraction of `max_speed` per axis; clipped)           |
| Observation Shape  | `(10 + n_cells * (V + 1),)`                                     |
| Observation Values | see the table below                                             |
| State Shape        | `(n_robots * (4 + n_cells * (V - 1)) + n_cells + 1,)`           |

Robots with heterogeneous downward sensors fly over an environment split into cells of unknown
state. Every step each robot (Fig. 5, Algorithm 1):

1. has drawn observation samples from its particle belief and run belief consensus (sampled)
   with its disk-graph neighbours, giving ``p̌`` (eq. 19-20) and its utility ``U[i]`` (eq. 11);
2. moves with the commanded velocity for one sample period ``T_s`` (eq. 8; pymunk keeps robots
   ``safety_radius`` apart);
3. observes the ground truth and runs belief consensus (observed), giving ``p`` (eq. 21);
4. updates its weighted sample set by sequential importance resampling (Algorithm 2);
5. draws the next step's samples and runs the next sampled consensus, so a policy can act.

The simulation is the world-batched engine's (``engine.py``) with one world: this class adds the
PettingZoo side (agent dicts, validation, spaces, infos, rendering). ``infogather_v0.vector_env``
runs many worlds through the same code, world ``k`` reset with seed ``s + k`` being this env
reset with ``s + k``.

### Observations

One ``Box(float32)`` of the same shape for every agent; the layout is exported as named slices
by :func:`observation_layout` (``OBS`` below is ``observation_layout(n_cells, V)``):

| Slice              | Size         | Observation                                        | Min        | Max        |
|--------------------|--------------|----------------------------------------------------|------------|------------|
| `position`         | 2            | own position ``c[i]`` (m)                          | arena low  | arena high |
| `sensor_radius`    | 1            | own footprint radius ``r[i]`` (m)                  | 0          | max r      |
| `max_accuracy`     | 1            | own ``p_max[i]``                                   | 0          | 1          |
| `marginals`        | n_w (V - 1)  | own ``P[i](X[m] = v)``, v = 1 .. V-1, cell-major   | 0          | 1          |
| `cell_offsets`     | 2 n_w        | cell centre minus own position (m), cell-major     | ctr - high | ctr - low  |
| `n_neighbors`      | 1            | ``|N[i]|`` in the disk graph                       | 0          | n_r        |
| `beta`             | 1            | consensus exponent ``beta[i]``                     | 0          | n_r        |
| `utility`          | 1            | ``U[i](c_k)`` (bits)                               | 0          | ``U_max``  |
| `utility_gradient` | 2            | ``dU[i]/dc[i]`` at ``c_k`` (bits / m, eq. 12)      | ``-G_max`` | ``G_max``  |
| `time`             | 1            | ``k / max_cycles``                                 | 0          | 1          |

Every bound is finite, one per slice (per axis and per cell for positions and offsets): the
arena ``bounds`` (physics keeps robots inside it), the cell centres ``ctr`` minus a position
in it, the largest sensor radius. At ``c_k`` the ratio in eq. (11) is 1, so ``U[i](c_k)`` is
the mutual information between the state-sample index (weights ``w``) and the observation-
sample index ``l`` (likelihoods ``p̌``, rows normalized over ``l``), and ``p̌[j]`` depends on
``x[j]`` only: ``0 <= U <= U_max = log2 min(n_x, n_y, V**n_w)`` (rounding below 0 is clipped).
For the gradient, eq. (12) reads ``dU/dc = sum_m dq_m/dc / (q_m (1 - q_m)) S_m`` with
``S_m = sum_{j,l} F[j,l] [x[j,m] = y[l,m]]`` and ``F = B - P̌ sum_l B`` at ``c_k`` (``P̌`` the
robot's own sampled likelihoods, rows normalized over ``l``, so every row of ``F`` sums to 0
and a partial sum of a row is at most half its absolute sum): ``|S_m| <= sum_j sum_l |B[j,l]|
<= U + 2/e`` nats (each negative term ``w p̌ log(p̌/m)`` is at least ``-w m / e``). Only the
cells within ``r[i]`` enter, at most ``K(r[i])``, the most cell centres within ``2 r[i]`` of
one; on them ``|dq/dc| / (q (1 - q)) <= phi[i] / r[i]``, the maximum over the footprint of
``(p_max[i] - 1/V) |g'(d / r[i])| / (q (1 - q))``, found in closed form for each profile
(``gradient_bound_bits``). Hence ``G_max = max_i K(r[i]) phi[i] / r[i] * (U_max + 2/e)`` (in
bits): guaranteed, but loose by orders of magnitude (indoor: about 160 bits/m, 860 with the
``"smooth_edge"`` profile, while random motion saw at most 0.4 and 0.5 in three 60-step
episodes), so do not normalize by it: use running statistics
(Stable-Baselines3's ``VecNormalize``) instead. A scenario whose bounds exceed float32's range
(sensor radii of 1e-38 m or arenas of 1e39 m) is refused with a ``ValueError`` naming the fields.
:func:`observation_bounds` gives the arrays.

Everything in a robot's observation is its own data or its neighbourhood's (the paper's
knowledge model, Remark 1), so policies stay decentralized. ``state()`` gives the global state
for centralized critics: every robot's position, alive flag, ``beta`` and marginals, the ground
truth and the time.

### Actions

``Box(-1, 1, (2,), float32)``: the velocity command as a fraction of ``max_speed`` per axis
(``U = [-max_speed, max_speed]^2``); out-of-range values are clipped. Any real (integer or
float) array-like of shape ``(2,)`` is accepted. NaN or infinite values, wrong shapes, strings,
booleans, complex numbers, masked arrays and unknown agent ids raise ``ValueError`` before any
state changes; a live agent missing from the action dict stands still. The AEC form
(``infogather_v0.env()``) checks each action at its agent's own turn, with the same errors.

### Rewards

``reward="utility"`` (default): ``U[i]`` in bits (eq. 11) at the configuration ``c_{k+1}``
where the observation was taken, evaluated with the previous step's samples and ``B``. There the
ratio ``P̌(c_{k+1}) / P̌(c_k)`` of eq. (11) is not 1, so the reward is an importance-weighted
*estimator* of the mutual information, not a mutual information itself: it can be slightly
negative (a few thousandths to hundredths of a bit under random motion on the indoor
preset), unlike the observation's
``utility`` at ``c_k``, which is >= 0. ``reward="entropy_drop"``: bits by which the robot's
belief entropy (sum of cell-marginal entropies) fell this step. ``team_reward=True`` gives every
robot the mean.

### Infos

``entropy_bits``, ``utility_bits``, ``n_neighbors``, ``beta``, ``position``, ``alive``,
``released`` and ``live`` per agent, and ``centralized_entropy_bits`` (cell-marginal entropy of
the exact centralized posterior, ``exact.py``) with ``centralized_reference=True``: the batched
infos of every face (``faces.infos``), one agent at a time. A failing agent gets its real last
observation, reward and infos (``alive = False``) on its failing step, then leaves ``agents``
(the slot convention of every face: ``faces``).

### Arguments

``InfoGatherEnv(scenario="indoor", max_cycles=200, render_mode=None, reward="utility",
team_reward=False, centralized_reference=False, failures=None, threads=None, *, spec=None,
**overrides)``: ``scenario`` is a preset's name or a ``Scenario``; keyword overrides
replace its fields. The keywords make the env's :class:`~infogather_env.spec.EnvSpec`
(``EnvSpec.make``, which checks them all); ``spec=`` gives one instead (``num_envs = 1``), and
then the keywords that it holds (scenario, env options, Scenario fields) are a ``ValueError``
naming them. ``env.spec`` is the env's spec either way.
The memory the env will allocate is estimated at construction (:func:`memory_estimate_bytes`)
and a scenario needing more than the machine's available memory (or ``MEMORY_CAP_BYTES`` where
that is unknown) is refused with a ``ValueError`` giving the estimate. ``n_state_samples=1``
(a belief of one state: the utility is identically 0) and ``stay_probability=1`` (no
transition noise: resampled duplicates never diversify again, so a belief that has lost the
truth cannot recover it) are degenerate: the env warns once with a ``UserWarning``.
``reset(seed=...)`` takes ``None`` or any integer >= 0 (Python or numpy), as
``gymnasium.utils.seeding`` does; ``max_cycles`` and failure steps are integers in
``[1, 2**63)``. An agent id that is not one of the env's (in actions, ``failures``,
``observation_space``, ``action_space``, ``utility``, the AEC ``observe``) raises
``validation.UnknownAgentError``, a ``ValueError`` (and a ``KeyError``) naming it. ``copy.deepcopy(env)``
copies the whole episode (the pymunk space included): both copies continue identically. To
that end the original's pymunk space is re-created from the same snapshot; with robots in
contact this changes its motion at the contact solver's precision (about 1e-3 m) against an
env never copied. ``pickle`` keeps the constructor arguments only (a fresh env).
``failures={"robot_2": 5}`` makes robot_2 fail at step 5: it is terminated, leaves the network,
and the others carry on. No other termination; truncation at ``max_cycles``.
``threads`` is the number of numba threads the env's compiled kernels use inside ``reset`` and
``step`` (default None: every thread numba has, ``NUMBA_NUM_THREADS`` honoured; the calling
thread's setting is restored after each call); the results do not depend on it.

### Release schedule

With the Scenario field ``release_interval = k > 0`` robot ``i`` is released at step ``i k``
(``swarm100_staggered``: one robot per step). Every robot is in ``agents`` from the reset on
(SuperSuit needs a fixed agent list). Until its release a robot is alive but out of the system:
its actions are ignored and it stays at its start (out of the pymunk space, so it blocks
nobody); it neither senses nor communicates (no links, ``n_neighbors = 0``, ``beta = 0``,
utility and gradient 0) and its belief stays at the prior; its reward is 0. ``beta = 0`` in
the observation flags it (a released robot has ``beta >= 1``), and its info has
``released = False``. ``EpisodeLog`` records its prior entropy, start position and ``beta = 0``
like any robot's; ``log.beta > 0`` selects the released robots.

### Version History

* v0: initial release.
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import EzPickle, seeding
from pettingzoo import ParallelEnv

from . import engine, faces, information, sensors
from ._blas import check_threads, kernel_threads, single_threaded
from .batched_physics import BatchedPhysics
from .engine import REWARDS, observation_layout  # one layout for the single env and the engine
from .exact import FactoredFilter
from .faces import CENTRALIZED_REFERENCE, FAILURES, MAX_CYCLES, REWARD, SCENARIO, TEAM_REWARD, check_action
from .scenarios import Scenario
from .spec import (  # the bounds and the memory estimate, re-exported: env.py was their home
    MEMORY_CAP_BYTES,
    EnvSpec,
    gradient_bound_bits,
    memory_estimate_bytes,
    observation_bounds,
    state_bounds,
    state_layout,
    utility_bound_bits,
)
from .validation import as_real_array, check_seed

__all__ = [
    "InfoGatherEnv",
    "observation_layout",
    "observation_bounds",
    "state_bounds",
    "utility_bound_bits",
    "gradient_bound_bits",
    "check_action",
    "check_seed",
    "as_real_array",
    "memory_estimate_bytes",
    "state_layout",
    "MEMORY_CAP_BYTES",
    "REWARDS",
]


def _world_view(name: str, doc: str | None = None) -> property:
    """A read-only property: ``EngineState.<name>`` of the env's one world (``[0]``)."""
    return property(lambda self: self._world(name), doc=doc)


def _spec_view(read, doc: str) -> property:
    """A read-only property computed from the env's :class:`EnvSpec`."""
    return property(lambda self: read(self.spec), doc=doc)


class InfoGatherEnv(ParallelEnv, EzPickle):
    """Distributed information gathering (Julian et al. 2012) as a ParallelEnv.

    See the module docstring for observations, actions, rewards and arguments. The env is the
    one-world case of the batched engine (``engine.py``): ``reset`` and ``step`` call
    :func:`engine.reset_worlds` and :func:`engine.step` on a one-world
    :class:`engine.EngineState`, and the attributes below are views of that world. Its
    outputs are the batched ones of :mod:`infogather_env.faces` with ``W = 1``.

    Attributes
    ----------
    spec : EnvSpec
        The env's definition (``num_envs = 1``): given as ``spec=``, or made from the keywords.
    positions : (n_robots, 2) float64
        ``c[i]``.
    states : (n_robots, n_state_samples, n_cells) int8
        State samples ``x[i, j]``.
    log_weights : (n_robots, n_state_samples) float64
        Normalized log weights.
    truth : (n_cells,) int8
        The ground truth.
    marginals : (n_robots, n_cells, V) float64
    entropy : (n_robots,) float64
        Belief entropy, bits.
    adjacency : (n_robots, n_robots) int8
        The disk graph of the last sampled consensus.
    beta, utility_k : (n_robots,) float64
        Consensus exponents; ``U[i](c_k)`` in bits.
    gradient_k : (n_robots, 2) float64
        ``dU[i]/dc[i]`` at ``c_k``, bits per metre.
    utility_bits : (n_robots,) float64
        ``U[i]`` where the last observation was taken (the ``utility`` reward).
    active, released : (n_robots,) bool
        Robots alive (not failed); robots the release schedule has let go.
    num_steps : int
    sensors : sensors.SensorArray
        The episode's sensors (drawn at each reset with ``resample_sensors``).
    """

    metadata = {
        "name": "infogather_v0",
        "render_modes": list(faces.RENDER_MODES),
        "render_fps": 4,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str | Scenario = SCENARIO,
        max_cycles: int = MAX_CYCLES,
        render_mode: str | None = None,
        reward: str = REWARD,
        team_reward: bool = TEAM_REWARD,
        centralized_reference: bool = CENTRALIZED_REFERENCE,
        failures: dict[str, int] | None = FAILURES,
        threads: int | None = None,
        *,
        spec: EnvSpec | None = None,
        **overrides: Any,
    ):
        self.spec = faces.build_spec(
            spec, scenario=scenario, max_cycles=max_cycles, reward=reward, team_reward=team_reward,
            centralized_reference=centralized_reference, failures=failures, **overrides,
        )
        if self.spec.num_envs != 1:
            raise ValueError(f"num_envs: the single env has one world, got {self.spec.num_envs}; "
                             "use vector_env, or spec.replace(num_envs=1)")
        self.render_mode = faces.check_render_mode(render_mode)
        self.threads = check_threads(threads)
        EzPickle.__init__(self, spec=self.spec, render_mode=render_mode, threads=threads)
        self.scenario: Scenario = self.spec.scenario
        self.possible_agents = list(self.spec.agents)
        self._index = dict(self.spec.agent_index)
        self.agents: list[str] = []
        self._config = self.spec.engine_config()
        self._state: engine.EngineState | None = None  # allocated by the first reset
        self.layout = self.spec.layout
        self.observation_spaces = {a: self.spec.observation_space for a in self.possible_agents}
        self.action_spaces = {a: self.spec.action_space for a in self.possible_agents}
        self.state_space = self.spec.state_space
        self._utility_max = self.spec.utility_max
        self._renderer = None
        self._initialized = False
        self._rng, self._np_random_seed = seeding.np_random(None)

    reward_mode = _spec_view(lambda spec: spec.reward, "``\"utility\"`` or ``\"entropy_drop\"``")
    team_reward = _spec_view(lambda spec: spec.team_reward, "every robot gets the mean reward")
    centralized_reference = _spec_view(lambda spec: spec.centralized_reference, "the exact posterior is kept")
    failures = _spec_view(lambda spec: dict(spec.failures), "``{agent: failure step}``")
    fail_step = _spec_view(lambda spec: spec.fail_step,
                           "``(n_robots,)`` int64, each robot's failure step by index, 0 for never")

    # ------------------------------------------------------------------ spaces
    def _agent_index(self, agent, name: str = "agent") -> int:
        """Robot index of ``agent``; :class:`UnknownAgentError` naming it if it is not one of ours."""
        return faces.agent_index(agent, self._index, name)

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        """The (shared) observation space; an unknown agent raises :class:`UnknownAgentError`."""
        return self.observation_spaces[self.possible_agents[self._agent_index(agent)]]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        """``Box(-1, 1, (2,), float32)``; an unknown agent raises :class:`UnknownAgentError`."""
        return self.action_spaces[self.possible_agents[self._agent_index(agent)]]

    @property
    def max_cycles(self) -> int:
        """Steps before truncation (settable, as PettingZoo's test utilities do)."""
        return self.spec.max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        self.spec = self.spec.replace(max_cycles=value)  # checked again
        self._config = self.spec.engine_config()

    # ------------------------------------------------------------------ the world's arrays
    @property
    def np_random(self) -> np.random.Generator:
        """The episode's generator (every draw of the world comes from it)."""
        return self._rng if self._state is None else self._state.rngs[0]

    @np_random.setter
    def np_random(self, value: np.random.Generator) -> None:
        self._rng = value
        if self._state is not None:
            self._state.rngs[0] = value

    def _world(self, name: str):
        if self._state is None:
            raise AttributeError(f"{name}: call reset() first")
        return getattr(self._state, name)[0]

    positions = _world_view("positions", "``(n_robots, 2)`` float64")
    states = _world_view("states", "``(n_robots, n_x, n_w)`` int8")
    log_weights = _world_view("log_weights", "``(n_robots, n_x)``")
    truth = _world_view("truth", "``(n_cells,)`` int8")
    marginals = _world_view("marginals", "``(n_robots, n_w, V)``")
    entropy = _world_view("entropy", "``(n_robots,)`` bits")
    adjacency = _world_view("adjacency", "``(n_robots, n_robots)`` int8")
    beta = _world_view("beta", "``(n_robots,)``")
    utility_k = _world_view("utility_k", "``U[i](c_k)``, bits")
    gradient_k = _world_view("gradient_k", "``(n_robots, 2)`` bits / m")
    utility_bits = _world_view("utility_bits", "the utility reward")
    active = _world_view("active", "``(n_robots,)`` bool")
    released = _world_view("released", "``(n_robots,)`` bool")
    _field_index = _world_view("field_index")

    @property
    def num_steps(self) -> int:
        """Steps taken in the episode."""
        return int(self._world("num_steps"))

    @property
    def field(self) -> information.UtilityField:
        """The step's utility field (eq. 11-12) of the participating robots."""
        if self._state is None:
            raise AttributeError("field: call reset() first")
        return self._state.field

    @property
    def sensors(self) -> sensors.SensorArray:
        """The episode's sensors, ``n_robots`` rows (before the first reset: the scenario's)."""
        return self._config.sensors if self._state is None else self._state.sensors

    @property
    def physics(self) -> BatchedPhysics:
        """The robots' motion (one world of :class:`~infogather_env.batched_physics.BatchedPhysics`)."""
        if self._state is None:
            raise AttributeError("physics: call reset() first")
        return self._state.physics

    @property
    def reference(self) -> FactoredFilter | None:
        """The exact centralized posterior (``centralized_reference=True``), else None."""
        if self._state is None or self._state.reference is None:
            return None
        return self._state.reference[0]

    @property
    def _participating(self) -> np.ndarray:
        """``(n_robots,) bool``: alive and released, i.e. moving, sensing and communicating."""
        return self.active & self.released

    # ------------------------------------------------------------------ reset / step
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode: ground truth, uniform beliefs, start positions, step-0 consensus."""
        seed = check_seed(seed)
        with single_threaded(), kernel_threads(self.threads):
            if seed is not None or not self._initialized:
                self.np_random, self._np_random_seed = seeding.np_random(seed)
            if self._state is None:
                self._state = engine.make_state(self._config)
                self._state.rngs[0] = self._rng
            engine.reset_worlds(self._config, self._state, np.ones(1, dtype=bool), seeds=[None])
            self._initialized = True
            self.agents = list(self.possible_agents)
            live = self._state.active.copy()
            return self._observations(live), self._infos(live)

    def __deepcopy__(self, memo):
        """The whole episode (the pymunk space included); the copy has no window of its own.

        pymunk restores a copied space's cached contacts, but not bit for bit like the live
        space, so the original's physics is replaced by a second copy of the same snapshot:
        both envs then continue identically under the same actions.
        """
        new = object.__new__(type(self))
        memo[id(self)] = new
        for key, value in self.__dict__.items():
            new.__dict__[key] = None if key == "_renderer" else copy.deepcopy(value, memo)
        if self._state is not None:
            self._state.physics = copy.deepcopy(self._state.physics)
        return new

    def step(self, actions: dict):
        """Move, observe, observed consensus, SIR, next sampled consensus (Algorithm 1).

        After the episode has ended (no live agents) it returns five empty dicts, as
        PettingZoo's own environments do; before the first ``reset`` it raises.
        """
        if not self.agents:
            if not self._initialized:
                raise RuntimeError("step() called before reset()")
            return {}, {}, {}, {}, {}
        u = faces.actions_from_dict(actions, self._index)  # raises before any state changes
        with single_threaded(), kernel_threads(self.threads):
            _, out = engine.step(self._config, self._state, u[None])
        live = list(self.agents)
        rewards = {a: float(out.rewards[0, self._index[a]]) for a in live}
        terminated = out.terminated[0]
        terminations = {a: bool(terminated[self._index[a]]) for a in live}
        truncated = bool(out.truncated[0])
        truncations = {a: truncated for a in live}
        # self.agents is still the live agents: observations and infos are theirs
        observations, infos = self._observations(out.live), self._infos(out.live)
        self.agents = [a for a in live if not terminations[a] and not truncated]
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _observed_update(self) -> None:
        """Observe, observed consensus and SIR of the participating robots, without moving."""
        engine._observed_update(self._config, self._state, np.flatnonzero(self._participating))

    def _sampled_consensus(self) -> None:
        """Observation samples, sampled consensus and the utility field at ``c_k``."""
        engine._sampled_consensus(self._config, self._state, np.ones(1, dtype=bool))

    # ------------------------------------------------------------------ outputs
    def _observations(self, live: np.ndarray) -> dict[str, np.ndarray]:
        """The live agents' observations (:func:`faces.observations` of the one world)."""
        obs = faces.observations(self._config, self._state, live, self._utility_max)[0]
        return {a: obs[self._index[a]].copy() for a in self.agents}

    def _infos(self, live: np.ndarray) -> dict[str, dict]:
        """The live agents' infos (:func:`faces.infos` of the one world, per agent)."""
        return faces.per_agent(faces.infos(self._config, self._state, live), self.agents, self._index)

    def state(self) -> np.ndarray:
        """Global state for centralized critics: ``state_space``-shaped float32 vector.

        Positions ``(n_r, 2)``, alive flags ``(n_r,)``, ``beta`` ``(n_r,)``, every robot's
        marginals ``(n_r, n_w (V - 1))``, the ground truth ``(n_w,)`` and ``k / max_cycles``.
        ``state_space`` bounds them slice by slice (:func:`state_bounds`): the arena per axis,
        [0, 1], [0, n_r], [0, 1], [0, V - 1] and [0, 1].
        """
        if not self._initialized:
            raise RuntimeError("state() called before reset()")
        return engine.global_state(self._config, self._state)[0]

    # ------------------------------------------------------------------ utility API
    def _robot(self, agent: str) -> int:
        i = self._agent_index(agent)
        if not self._initialized:
            raise RuntimeError("call reset() first")
        if not self.active[i]:
            raise ValueError(f"agent: {agent!r} has failed")
        if not self.released[i]:
            raise ValueError(f"agent: {agent!r} has not been released yet")
        return i

    def _position(self, i: int, position) -> np.ndarray:
        if position is None:
            return self.positions[i][None].copy()
        p = as_real_array(position, "position")
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise ValueError(f"position: must be a finite (x, y), got {position!r}")
        return p[None]

    def utility(self, agent: str, position=None) -> float:
        """Robot ``agent``'s ``U[i]`` (eq. 11) in bits at ``position`` (default: where it is).

        The step's samples, weights and ``p̌[i]`` are held fixed; only robot i's data is used.
        """
        i = self._robot(agent)
        u, _ = information.evaluate(
            self.field, self._position(i, position), [self._field_index[i]], gradient=False
        )
        return float(u[0] * information.LOG2E)

    def utility_gradient(self, agent: str, position=None) -> np.ndarray:
        """``dU[i]/dc[i]`` (eq. 12) in bits per metre at ``position`` (default: where it is)."""
        i = self._robot(agent)
        _, g = information.evaluate(self.field, self._position(i, position), [self._field_index[i]])
        return g[0] * information.LOG2E

    # ------------------------------------------------------------------ rendering
    def render(self):
        """Draw the scene (Fig. 10 style): ``rgb_array`` returns an (H, W, 3) uint8 array."""
        state = self._state if self._initialized else None
        frame, self._renderer = faces.draw(self._renderer, self.render_mode, self._config, state,
                                            fps=self.metadata["render_fps"])
        return frame

    def close(self) -> None:
        """Close the renderer's window, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
