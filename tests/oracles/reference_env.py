"""The test oracle of the engine: the single environment's own timeline, written out directly.

``InfoGatherEnv`` is the one-world case of the batched engine (``infogather_env/engine.py``).
This module keeps the plain form the package had before that: one world, the kernels called on
the participating robots' rows, every step of Algorithm 1 spelled out in order, a
``RobotPhysics`` pymunk space; the observations, eq. (21), SIR, marginals and entropy are the
numpy oracles of ``tests/oracles/oracle_belief.py``, not the package's compiled kernels.
``tests/unit/test_vector_env.py`` and ``tests/unit/test_physics.py`` check the engine against it step
by step (observations, rewards, infos, ``state()``), so the engine's batching, world streams,
masks and kernels have an independent reference. Not shipped with the package.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from infogather_env import belief, consensus, estimators, information, sensors
from infogather_env._blas import single_threaded
from infogather_env.env import InfoGatherEnv, check_action, check_seed
from infogather_env.exact import FactoredFilter
from infogather_env.physics import RobotPhysics
from infogather_env.scenarios import Scenario, start_positions
from infogather_env.world import draw_voronoi, evolve_truth, sample_truth
from tests.oracles import oracle_belief as oracle
from tests.oracles import oracle_consensus

__all__ = ["ReferenceEnv"]


def _disk_graph(positions, radius):
    """The numpy oracle's disk graph ``(n, n)`` int8 of the robots at ``positions`` ``(n, 2)``."""
    return oracle_consensus.disk_graphs(positions[None], np.ones((1, len(positions)), bool), radius)[0]


class ReferenceEnv(ParallelEnv):
    """The single environment's timeline written out robot set by robot set (the oracle).

    Same constructor, spaces, outputs and draws as ``InfoGatherEnv`` (its utility API,
    rendering and ``deepcopy`` are left out: the oracle is the timeline); see the module docstring.
    """

    metadata = {
        "name": "infogather_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 4,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str | Scenario = "indoor",
        max_cycles: int = 200,
        render_mode: str | None = None,
        reward: str = "utility",
        team_reward: bool = False,
        centralized_reference: bool = False,
        failures: dict[str, int] | None = None,
        **overrides: Any,
    ):
        # InfoGatherEnv checks the options and builds the spaces; the oracle takes them over
        checked = InfoGatherEnv(
            scenario=scenario, max_cycles=max_cycles, render_mode=render_mode, reward=reward,
            team_reward=team_reward, centralized_reference=centralized_reference,
            failures=failures, **overrides,
        )
        for name in ("scenario", "max_cycles", "render_mode", "reward_mode", "team_reward",
                     "centralized_reference", "possible_agents", "_index", "fail_step", "layout",
                     "observation_spaces", "action_spaces", "state_space", "_utility_max"):
            setattr(self, name, getattr(checked, name))
        sc = self.scenario
        self.agents: list[str] = []
        self.partition = sc.partition
        self.sensors = sensors.SensorArray(
            sc.partition.centers, sc.sensor_radii, sc.max_accuracy, sc.min_accuracy, sc.sensor_profile
        )
        self._initialized = False
        self.np_random, self._np_random_seed = seeding.np_random(None)

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        """The (shared) observation space."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        """``Box(-1, 1, (2,), float32)``."""
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ reset / step
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode: ground truth, uniform beliefs, start positions, step-0 consensus."""
        seed = check_seed(seed)
        with single_threaded():
            return self._reset(seed)

    def _reset(self, seed: int | None):
        if seed is not None or not self._initialized:
            self.np_random, self._np_random_seed = seeding.np_random(seed)
        rng = self.np_random
        sc = self.scenario
        self._initialized = True
        self.agents = list(self.possible_agents)
        self.num_steps = 0
        self.active = np.ones(sc.n_robots, dtype=bool)
        self._update_released()
        if sc.random_partition:  # first: n_w Voronoi sites over the box, one Lloyd move
            self.partition = draw_voronoi(sc.n_cells, sc.partition.bounds, rng, 1)
            self.sensors = sensors.SensorArray(
                self.partition.centers, sc.sensor_radii, sc.max_accuracy,
                sc.min_accuracy, sc.sensor_profile,
            )
        if sc.resample_sensors:  # Sec. V-D: sensors drawn anew from the set for every run
            pairs = np.unique(np.stack([sc.sensor_radii, sc.max_accuracy], axis=1), axis=0)
            pick = rng.integers(0, len(pairs), size=sc.n_robots)
            self.sensors = sensors.SensorArray(
                self.partition.centers, pairs[pick, 0], pairs[pick, 1], sc.min_accuracy,
                sc.sensor_profile,
            )
        self.truth = sample_truth(sc.n_cells, sc.n_values, rng)
        self.states, self.log_weights = belief.init_samples(
            sc.n_robots, sc.n_state_samples, sc.n_cells, sc.n_values, rng
        )
        self.physics = RobotPhysics(
            start_positions(sc), sc.safety_radius, sc.bounds, substeps=sc.physics_substeps
        )
        self.positions = self.physics.positions
        self.marginals = oracle.marginals(self.states, self.log_weights, sc.n_values)
        self.entropy = oracle.entropy_bits(self.marginals)
        # eq. (11)'s B for every robot, reused step after step (a large array: no page faults)
        self._b_buffer = np.empty((sc.n_robots, sc.n_state_samples, sc.n_obs_samples), dtype=sc.dtype)
        self.reference = (
            FactoredFilter(sc.n_cells, sc.n_values, sc.stay_probability)
            if self.centralized_reference else None
        )
        self._sampled_consensus()
        self.utility_bits = self.utility_k.copy()  # before any move, U at c_0
        return self._observations(), self._infos()

    def _update_released(self) -> None:
        """Robot ``i`` is released at step ``i * release_interval`` (module docstring)."""
        release_step = np.arange(self.scenario.n_robots) * self.scenario.release_interval
        self.released = release_step <= self.num_steps

    @property
    def _participating(self) -> np.ndarray:
        """``(n_robots,) bool``: alive and released, i.e. moving, sensing and communicating."""
        return self.active & self.released

    def _validate_actions(self, actions: dict) -> np.ndarray:
        if not isinstance(actions, dict):
            raise ValueError("actions: must be a dict {agent: action}")
        u = np.zeros((self.scenario.n_robots, 2))
        for agent, act in actions.items():
            if not isinstance(agent, str) or agent not in self._index:
                raise ValueError(f"actions: unknown agent {agent!r}")
            u[self._index[agent]] = check_action(act, f"actions[{agent!r}]")
        return u

    def step(self, actions: dict):
        """Move, observe, observed consensus, SIR, next sampled consensus (Algorithm 1).

        After the episode has ended (no live agents) it returns five empty dicts, as
        PettingZoo's own environments do; before the first ``reset`` it raises.
        """
        if not self.agents:
            if not self._initialized:
                raise RuntimeError("step() called before reset()")
            return {}, {}, {}, {}, {}
        u = self._validate_actions(actions)  # raises before any state changes
        with single_threaded():
            return self._step(u)

    def _step(self, u: np.ndarray):
        sc = self.scenario
        rng = self.np_random
        act = self._participating
        u[~act] = 0.0
        # eq. (8): integrator dynamics for T_s, velocities in U = [-max_speed, max_speed]^2
        self.positions = self.physics.step(u * sc.max_speed, sc.sample_period, active=act)
        idx = np.flatnonzero(act)
        # reward: U[i] (eq. 11) at the configuration where the observation is taken
        utility_new, _ = information.evaluate(
            self.field, self.positions[idx], self._field_index[idx], gradient=False
        )
        self.utility_bits = np.zeros(sc.n_robots)
        self.utility_bits[idx] = utility_new * information.LOG2E
        self._observed_update()
        self.truth = evolve_truth(self.truth, sc.truth_flip_probability, sc.n_values, rng)
        old_entropy = self.entropy
        self.marginals = oracle.marginals(self.states, self.log_weights, sc.n_values)
        self.entropy = oracle.entropy_bits(self.marginals)
        self.num_steps += 1
        self._update_released()

        # rewards for the robots alive during this step
        live = list(self.agents)
        if self.reward_mode == "utility":
            r = self.utility_bits.copy()
        else:
            r = old_entropy - self.entropy
        if self.team_reward:
            r = np.where(act, r[idx].mean(), 0.0)  # robots not yet released earn nothing
        rewards = {a: float(r[self._index[a]]) for a in live}

        # failures: the robot is terminated and leaves the network
        failed = [i for i, k in enumerate(self.fail_step) if k == self.num_steps and self.active[i]]
        for i in failed:
            self.active[i] = False
            self.physics.remove(i)
        terminations = {a: self._index[a] in failed for a in live}
        truncated = self.num_steps >= self.max_cycles
        truncations = {a: truncated for a in live}

        self._sampled_consensus()
        observations = {a: o for a, o in self._observations().items() if a in live}
        infos = {a: i for a, i in self._infos().items() if a in live}
        self.agents = [a for a in live if not terminations[a] and not truncated]
        return observations, rewards, terminations, truncations, infos

    def _observed_update(self) -> None:
        """Observe the ground truth, belief consensus (observed), SIR, centralized reference."""
        sc = self.scenario
        rng = self.np_random
        idx = np.flatnonzero(self._participating)
        q = self.sensors.accuracy(self.positions[idx], idx)
        truth = np.broadcast_to(self.truth, (len(idx), sc.n_cells))
        y = oracle.sample_observations(truth, q, sc.n_values, rng)
        # belief consensus (observed) on the belief vectors pi_0[j] = P(y[i] | x_j), eq. (21)
        adj = _disk_graph(self.positions[idx], sc.comm_radius)
        l0 = oracle.observation_log_likelihood(y, q, sc.n_values)
        lpi, beta = consensus.belief_consensus(l0, adj, sc.n_consensus_rounds, sc.consensus_rule)
        log_p = oracle.observed_log_likelihood(self.states[idx], lpi, beta, sc.n_values)  # eq. (21)
        # sequential importance resampling (Algorithm 2)
        new_states, new_lw, _ = oracle.sir_update(
            self.states[idx], self.log_weights[idx], log_p, sc.stay_probability, sc.n_values, rng,
            sc.resample_threshold,
        )
        self.states[idx], self.log_weights[idx] = new_states, new_lw
        if self.reference is not None:
            self.reference.update(y, q)
            self.reference.predict()

    def _sampled_consensus(self) -> None:
        """Observation samples + belief consensus (sampled) + utility field for the live robots."""
        sc = self.scenario
        idx = np.flatnonzero(self._participating)
        if len(idx) == 0:  # every robot has failed: nothing left to compute
            self.adjacency = np.zeros((sc.n_robots, sc.n_robots), dtype=np.int8)
            self.beta = np.zeros(sc.n_robots)
            self.utility_k = np.zeros(sc.n_robots)
            self.gradient_k = np.zeros((sc.n_robots, 2))
            return
        q = self.sensors.accuracy(self.positions[idx], idx)
        adj = _disk_graph(self.positions[idx], sc.comm_radius)
        if sc.sampled_estimator == "shared_draws":
            drawn = estimators.shared_state_draws(
                self.states[idx], self.log_weights[idx], adj, sc.n_obs_samples, self.np_random
            )
            y = oracle.sample_observations(drawn, q, sc.n_values, self.np_random)
        else:
            y = oracle.draw_observation_samples(
                self.states[idx], self.log_weights[idx], q, sc.n_obs_samples, sc.n_values,
                self.np_random, sc.common_random_numbers,
            )
        self.adjacency = np.zeros((sc.n_robots, sc.n_robots), dtype=np.int8)
        self.adjacency[np.ix_(idx, idx)] = adj
        l0 = oracle.observation_log_likelihood(y, q, sc.n_values)  # (n, n_w V, n_y), eq. (19)
        lpi, beta = consensus.belief_consensus(l0, adj, sc.n_consensus_rounds, sc.consensus_rule)
        field, utility, grad = information.prepare(
            self.states[idx], self.log_weights[idx], y, lpi,
            estimators.sampled_beta(beta, sc.sampled_estimator), self.positions[idx],
            self.sensors.subset(idx),
            sc.n_values, out=self._b_buffer, dtype=sc.dtype,
        )
        self.field = field
        self._field_index = np.full(sc.n_robots, -1)
        self._field_index[idx] = np.arange(len(idx))
        self.beta = np.zeros(sc.n_robots)
        self.beta[idx] = beta
        self.utility_k = np.zeros(sc.n_robots)
        self.utility_k[idx] = utility * information.LOG2E
        self.gradient_k = np.zeros((sc.n_robots, 2))
        self.gradient_k[idx] = grad * information.LOG2E

    # ------------------------------------------------------------------ outputs
    def _observations(self) -> dict[str, np.ndarray]:
        sc = self.scenario
        lay = self.layout
        nr = sc.n_robots
        obs = np.zeros((nr, lay["time"].stop), dtype=np.float32)
        obs[:, lay["position"]] = self.positions
        obs[:, lay["sensor_radius"]] = self.sensors.radii[:, None]
        obs[:, lay["max_accuracy"]] = self.sensors.max_accuracy[:, None]
        obs[:, lay["marginals"]] = self.marginals[:, :, 1:].reshape(nr, -1)
        offsets = self.partition.centers[None] - self.positions[:, None]
        obs[:, lay["cell_offsets"]] = offsets.reshape(nr, -1)
        obs[:, lay["n_neighbors"]] = self.adjacency.sum(axis=1, keepdims=True)
        obs[:, lay["beta"]] = self.beta[:, None]
        # U(c_k) is a mutual information: clip the rounding outside [0, U_max]
        obs[:, lay["utility"]] = np.clip(self.utility_k, 0.0, self._utility_max)[:, None]
        obs[:, lay["utility_gradient"]] = self.gradient_k
        obs[:, lay["time"]] = min(1.0, self.num_steps / self.max_cycles)
        return {a: obs[self._index[a]].copy() for a in self.agents}

    def _infos(self) -> dict[str, dict]:
        central = None
        if self.reference is not None:
            central = self.reference.marginal_entropy_bits()
        out = {}
        deg = self.adjacency.sum(axis=1)
        for a in self.agents:
            i = self._index[a]
            info = {
                "entropy_bits": float(self.entropy[i]),
                "utility_bits": float(self.utility_bits[i]),
                "n_neighbors": int(deg[i]),
                "beta": float(self.beta[i]),
                "position": self.positions[i].copy(),
                "released": bool(self.released[i]),
            }
            if central is not None:
                info["centralized_entropy_bits"] = central
            out[a] = info
        return out

    def state(self) -> np.ndarray:
        """Global state for centralized critics: ``state_space``-shaped float32 vector.

        Positions ``(n_r, 2)``, alive flags ``(n_r,)``, ``beta`` ``(n_r,)``, every robot's
        marginals ``(n_r, n_w (V - 1))``, the ground truth ``(n_w,)`` and ``k / max_cycles``.
        ``state_space`` bounds them slice by slice (:func:`state_bounds`): the arena per axis,
        [0, 1], [0, n_r], [0, 1], [0, V - 1] and [0, 1].
        """
        if not self._initialized:
            raise RuntimeError("state() called before reset()")
        sc = self.scenario
        parts = [
            self.positions.ravel(),
            self.active.astype(np.float64),
            self.beta,
            self.marginals[:, :, 1:].ravel(),
            self.truth.astype(np.float64),
            [min(1.0, self.num_steps / self.max_cycles)],
        ]
        out = np.concatenate([np.asarray(p, dtype=np.float64) for p in parts]).astype(np.float32)
        assert out.shape == self.state_space.shape, (out.shape, sc)
        return out
