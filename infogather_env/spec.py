"""``EnvSpec``: one validated definition of an environment, shared by every face.

An :class:`EnvSpec` is the Scenario (after overrides), the env options that change the dynamics
or the rewards (:data:`ENV_OPTIONS`) and the number of worlds. It is checked once, at
construction: every field, the failure steps, the float32 range of the observation and state
bounds, and the memory all its worlds will allocate (before anything is allocated). It holds
what every face needs and would otherwise derive again: the agents, the observation layout, the
bounds and spaces of one agent's observation and action and of the global state, and the
engine's :class:`~infogather_env.engine.EngineConfig`. ``to_dict`` / ``EnvSpec.from_dict`` are
the one serialisation of an environment (canonical JSON, :mod:`infogather_env.serialize`), used
by policy files and sweep records.

Options that do not change a trajectory (``render_mode``, ``threads``, ``autoreset_mode``) are
the faces' own and not part of the spec.

One name for the bag of keywords every face forwards here: ``overrides`` are env options
(:data:`ENV_OPTIONS`) and Scenario fields, as ``EnvSpec.make(scenario, **overrides)`` takes them;
a bag that holds only env options is ``env_options``.

Use::

    spec = EnvSpec.make("indoor", num_envs=8, max_cycles=100, n_state_samples=100)
    env = infogather_v0.parallel_env(spec=spec.replace(num_envs=1))
    venv = infogather_v0.vector_env(spec=spec)
    spec == EnvSpec.from_dict(json.loads(json.dumps(spec.to_dict())))  # True

The bounds (module functions below) are derived in the env's module docstring (``env.py``):
``U_max`` for the utility, a guaranteed ``G_max`` for the gradient of eq. (12).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import warnings
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np

from . import engine, information, procedural
from .engine import REWARDS, observation_layout
from .scenarios import Scenario, get
from .serialize import canonical, digest, scenario_from_dict, scenario_to_dict
from .validation import UnknownAgentError, check_bool, check_int

__all__ = [
    "EnvSpec",
    "ENV_OPTIONS",
    "observation_bounds",
    "state_bounds",
    "state_layout",
    "utility_bound_bits",
    "gradient_bound_bits",
    "memory_estimate_bytes",
    "MEMORY_CAP_BYTES",
]

#: the env options an :class:`EnvSpec` holds besides the Scenario and ``num_envs``: the only
#: options a face passes on to the dynamics (``infogather_v0.parallel_env``'s keywords that are
#: not Scenario fields, minus the faces' own ``render_mode`` / ``threads`` / ``autoreset_mode``)
ENV_OPTIONS = ("max_cycles", "reward", "team_reward", "centralized_reference", "failures")

#: memory limit of an env where the machine's available memory cannot be read
MEMORY_CAP_BYTES = 64 * 2**30


def utility_bound_bits(sc: Scenario) -> float:
    """``U_max = log2 min(n_x, n_y, V**n_w)``: the mutual information's bound (module docstring)."""
    return float(min(np.log2(sc.n_state_samples), np.log2(sc.n_obs_samples),
                     sc.n_cells * np.log2(sc.n_values)))


def gradient_bound_bits(sc: Scenario) -> float:
    """``G_max``: a guaranteed (loose) bound on ``|dU/dc|`` per axis, bits / m (module docstring).

    ``max_i K(r[i]) phi[i] / r[i] * (U_max + 2/e)``: ``K(r)`` bounds the cells in a footprint of
    radius ``r`` (:func:`_cells_in_reach`), ``phi[i] / r[i]`` the largest
    ``|dq/dc| / (q (1 - q))`` over it (:func:`_falloff_factor`), ``U_max + 2/e`` nats the sum in
    eq. (12) over the state and observation samples.
    """
    u_nats = utility_bound_bits(sc) / information.LOG2E
    per_robot = [
        _reach(sc, r) * _falloff_factor(p, sc.min_accuracy, sc.sensor_profile) / r
        for r, p in set(zip(sc.sensor_radii, sc.max_accuracy, strict=True))
    ]
    return float(max(per_robot) * (u_nats + 2.0 / np.e) * information.LOG2E)


def _reach(sc: Scenario, radius: float) -> int:
    """``K(r)``: :func:`_cells_in_reach` of the partition; all cells if they are redrawn at resets."""
    return sc.n_cells if sc.random_partition else _cells_in_reach(sc.partition.centers, radius)


def _cells_in_reach(centers: np.ndarray, radius: float) -> int:
    """Most cell centres a disk of ``radius`` can hold: ``max_m |{m' : |c_m' - c_m| <= 2 radius}|``.

    Centres inside one disk are within ``2 radius`` of each other, so of any one of them.
    """
    from scipy.spatial import cKDTree

    counts = cKDTree(centers).query_ball_point(centers, 2.0 * radius, return_length=True)
    return int(np.max(counts))


def _falloff_factor(p_max: float, q_0: float, profile: str) -> float:
    """``phi = max (p_max - q_0) |g'(s)| / (q (1 - q))`` over ``s`` in ``[0, 1)``, ``q = q(s)``.

    With ``q = q_0 + (p_max - q_0) g(s)`` both profiles give ``phi(q) = 2 sqrt((p_max - q_0)
    |a - q|) / (q (1 - q))`` on ``q`` in ``[q_0, p_max]``: ``a = p_max`` for ``"quadratic"``
    (``|g'| = 2 s``, ``s**2 = (p_max - q) / (p_max - q_0)``), ``a = q_0`` for ``"smooth_edge"``
    (``|g'| = 2 (1 - s)``). ``d log phi / dq = 0`` is ``3 q**2 - (1 + 4 a) q + 2 a = 0``, so the
    maximum is at an end or at a root of that quadratic inside the interval.
    """
    a = p_max if profile == "quadratic" else q_0
    disc = (1.0 + 4.0 * a) ** 2 - 24.0 * a
    roots = [((1.0 + 4.0 * a) + sign * np.sqrt(disc)) / 6.0 for sign in (-1.0, 1.0)] if disc >= 0 else []
    qs = np.array([q_0, p_max, *(q for q in roots if q_0 <= q <= p_max)])
    phi = 2.0 * np.sqrt((p_max - q_0) * np.abs(a - qs)) / (qs * (1.0 - qs))
    return float(phi.max())


def observation_bounds(sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of an agent's observation, ``(obs_size,)`` float64 each."""
    lay = observation_layout(sc.n_cells, sc.n_values)
    lo_xy, hi_xy = (np.asarray(b, dtype=np.float64) for b in sc.bounds)
    centers = sc.partition.centers
    n = lay["time"].stop
    low, high = np.zeros(n), np.zeros(n)
    low[lay["position"]], high[lay["position"]] = lo_xy, hi_xy
    high[lay["sensor_radius"]] = max(sc.sensor_radii)
    high[lay["max_accuracy"]] = 1.0
    high[lay["marginals"]] = 1.0
    if sc.random_partition:  # any cells tiling the template's box
        low_off, high_off = procedural.offset_bounds(sc.partition, sc.bounds)
    else:
        low_off, high_off = centers - hi_xy, centers - lo_xy
    low[lay["cell_offsets"]], high[lay["cell_offsets"]] = low_off.ravel(), high_off.ravel()
    high[lay["n_neighbors"]] = high[lay["beta"]] = sc.n_robots
    high[lay["utility"]] = utility_bound_bits(sc)
    g = gradient_bound_bits(sc)
    low[lay["utility_gradient"]], high[lay["utility_gradient"]] = -g, g
    high[lay["time"]] = 1.0
    return low, high


def state_bounds(sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of ``state()``, ``(state_size,)`` float64 each."""
    nr, nw, v = sc.n_robots, sc.n_cells, sc.n_values
    lo_xy, hi_xy = (np.asarray(b, dtype=np.float64) for b in sc.bounds)
    low = [np.tile(lo_xy, nr), np.zeros(nr), np.zeros(nr), np.zeros(nr * nw * (v - 1)),
           np.zeros(nw), [0.0]]
    high = [np.tile(hi_xy, nr), np.ones(nr), np.full(nr, float(nr)), np.ones(nr * nw * (v - 1)),
            np.full(nw, v - 1.0), [1.0]]
    return np.concatenate(low), np.concatenate(high)


def state_layout(sc: Scenario) -> dict[str, slice]:
    """Named slices of ``state()`` (``InfoGatherEnv.state``), in :func:`state_bounds` order."""
    nr, nw, v = sc.n_robots, sc.n_cells, sc.n_values
    sizes = {"positions": 2 * nr, "alive": nr, "beta": nr, "marginals": nr * nw * (v - 1),
             "truth": nw, "time": 1}
    stops = np.cumsum(list(sizes.values()))
    return {k: slice(int(b - n), int(b)) for (k, n), b in zip(sizes.items(), stops, strict=True)}


#: the Scenario fields behind each bound, for the message of a bound that does not fit float32
_BOUND_FIELDS = {
    "position": "arena, start, safety_radius, sensor_radii, partition",
    "positions": "arena, start, safety_radius, sensor_radii, partition",
    "cell_offsets": "arena, start, safety_radius, sensor_radii, partition",
    "sensor_radius": "sensor_radii",
    "utility_gradient": "sensor_radii, max_accuracy",
}


def _check_float32(low: np.ndarray, high: np.ndarray, layout: dict[str, slice], what: str) -> None:
    """``ValueError`` naming the slice (and its fields) whose bounds overflow float32."""
    big = np.finfo(np.float32).max
    for key, sl in layout.items():
        lo, hi = low[sl], high[sl]
        if not (np.all(np.abs(lo) <= big) and np.all(np.abs(hi) <= big)):
            fields = _BOUND_FIELDS.get(key, key)
            raise ValueError(
                f"{fields}: the {what} bound of {key!r} ({np.abs(np.r_[lo, hi]).max():.3g}) "
                f"exceeds float32's range ({big:.3g}); choose values of a smaller magnitude"
            )


def memory_estimate_bytes(sc: Scenario, n_worlds: int = 1) -> int:
    """Bytes ``n_worlds`` worlds allocate for their largest arrays (a lower estimate).

    Per world: particle states ``(n_r, n_x, n_w)`` int8 and their one-hot form
    ``(n_r, n_x, n_w V)`` float64 (eq. 21), eq. (11)'s ``B`` ``(n_r, n_x, n_y)`` float64, the
    observation samples ``(n_r, n_y, n_w)`` and their log-likelihoods before and after consensus
    ``2 x (n_r, n_w V, n_y)`` float64, per-sample weights, and the disk graph ``(n_r, n_r)`` int8
    with one ``(n_r, n_r)`` float64 of pairwise distances or consensus weights ``psi`` (eq. 17).
    """
    nr, nx, ny = sc.n_robots, sc.n_state_samples, sc.n_obs_samples
    nw, v = sc.n_cells, sc.n_values
    states = 2 * nr * nx * nw  # int8, before and after resampling
    one_hot = 8 * nr * nx * nw * v
    b = 8 * nr * nx * ny
    obs = 8 * nr * ny * nw + 2 * 8 * nr * nw * v * ny
    weights = 3 * 8 * nr * nx
    pairs = 9 * nr * nr
    return int(n_worlds) * int(states + one_hot + b + obs + weights + pairs)


def _available_memory_bytes() -> int | None:
    """``MemAvailable`` from /proc/meminfo (Linux), else None."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def _check_memory(sc: Scenario, n_worlds: int = 1) -> None:
    """``ValueError`` giving the estimate when ``n_worlds`` worlds would not fit in memory."""
    need = memory_estimate_bytes(sc, n_worlds)
    avail = _available_memory_bytes()
    limit, what = (avail, "the available memory") if avail else (MEMORY_CAP_BYTES, "MEMORY_CAP_BYTES")
    if need > limit:
        worlds = f"num_envs={n_worlds}, " if n_worlds != 1 else ""
        raise ValueError(
            f"{worlds}n_state_samples={sc.n_state_samples}, n_obs_samples={sc.n_obs_samples}, "
            f"n_robots={sc.n_robots}, n_cells={sc.n_cells}: the env would allocate about "
            f"{need / 2**30:.3g} GiB, more than {what} ({limit / 2**30:.3g} GiB)"
        )


def _warn_degenerate(sc: Scenario) -> None:
    if sc.n_state_samples == 1:
        warnings.warn(
            "n_state_samples=1: the belief is a single state, so the utility is identically 0 "
            "and the marginals carry no uncertainty", UserWarning, stacklevel=3,
        )
    if sc.stay_probability == 1.0:
        warnings.warn(
            "stay_probability=1: the transition model adds no noise, so resampled duplicate "
            "states never diversify and a belief that has lost the truth cannot recover it",
            UserWarning, stacklevel=3,
        )


def _failures(value, agents: Mapping[str, int]) -> tuple[tuple[str, int], ...]:
    """``failures`` as ``((agent, step), ...)`` in robot order; ``ValueError`` naming what is wrong."""
    if value is None:
        return ()
    if isinstance(value, Mapping):
        items = list(value.items())
    elif isinstance(value, (list, tuple)) and all(isinstance(p, (list, tuple)) and len(p) == 2
                                                  for p in value):
        items = [tuple(p) for p in value]
    else:
        raise ValueError("failures: must be a dict {agent: step}")
    out = {}
    for agent, step in items:
        if not isinstance(agent, str) or agent not in agents:
            raise UnknownAgentError(
                f"failures: unknown agent {agent!r}; agents are robot_0 .. robot_{len(agents) - 1}"
            )
        if agent in out:
            raise ValueError(f"failures: {agent!r} is given twice")
        out[agent] = check_int(step, f"failures: step for {agent!r}", 1)
    return tuple(sorted(out.items(), key=lambda kv: agents[kv[0]]))


@dataclasses.dataclass(frozen=True, eq=False)
class EnvSpec:
    """An environment's definition, validated once (see the module docstring).

    Parameters
    ----------
    scenario : Scenario or str
        A Scenario or a preset's name (overrides: :meth:`make`).
    num_envs : int
        Number of worlds, ``>= 1``.
    max_cycles : int
        Steps before truncation, in ``[1, 2**63)``.
    reward : str
        ``"utility"`` or ``"entropy_drop"``.
    team_reward, centralized_reference : bool
    failures : dict of str -> int, or pairs
        ``{"robot_2": 5}``: robot_2 fails at step 5 (in every world); held as
        ``(("robot_2", 5),)`` in robot order.

    Raises
    ------
    ValueError
        Naming the field (or Scenario field) that is wrong, or giving the memory estimate of a
        spec whose worlds would not fit in memory; nothing is allocated before.
    """

    scenario: Scenario
    num_envs: int = 1
    max_cycles: int = 200
    reward: str = "utility"
    team_reward: bool = False
    centralized_reference: bool = False
    failures: tuple = ()

    def __post_init__(self):
        sc = self.scenario
        if isinstance(sc, str):
            sc = get(sc)
        if not isinstance(sc, Scenario):
            raise ValueError("scenario: must be a preset's name or a Scenario")
        if not isinstance(self.reward, str) or self.reward not in REWARDS:
            raise ValueError(f"reward: must be one of {REWARDS}, got {self.reward!r}")
        values = {
            "scenario": sc,
            "num_envs": check_int(self.num_envs, "num_envs", 1),
            "max_cycles": check_int(self.max_cycles, "max_cycles", 1),
            "team_reward": check_bool(self.team_reward, "team_reward"),
            "centralized_reference": check_bool(self.centralized_reference, "centralized_reference"),
            "failures": _failures(self.failures, {f"robot_{i}": i for i in range(sc.n_robots)}),
        }
        for name, value in values.items():
            object.__setattr__(self, name, value)
        self.observation_bounds  # noqa: B018  (float32 range, checked once)
        self.state_bounds  # noqa: B018
        _check_memory(sc, self.num_envs)  # every world, before anything is allocated
        _warn_degenerate(sc)

    # ------------------------------------------------------------------ construction
    @classmethod
    def make(cls, scenario: str | Scenario = "indoor", num_envs: int = 1, max_cycles: int = 200,
             reward: str = "utility", team_reward: bool = False, centralized_reference: bool = False,
             failures: Mapping[str, int] | None = None, **overrides: Any) -> EnvSpec:
        """The spec of a preset (or Scenario) with Scenario field overrides, as the faces take them."""
        if not isinstance(scenario, (str, Scenario)):
            raise ValueError("scenario: must be a preset's name or a Scenario")
        return cls(get(scenario, **overrides), num_envs, max_cycles, reward, team_reward,
                   centralized_reference, failures)

    def replace(self, **changes: Any) -> EnvSpec:
        """A new spec with some of the fields (``num_envs``, ``max_cycles``, ...) changed, checked again."""
        bad = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if bad:
            raise ValueError(f"EnvSpec.replace: unknown field(s) {bad}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Canonical JSON of every field (the Scenario as :func:`serialize.scenario_to_dict`)."""
        return {
            "scenario": scenario_to_dict(self.scenario),
            "num_envs": self.num_envs,
            **{k: canonical(getattr(self, k)) for k in ENV_OPTIONS if k != "failures"},
            "failures": dict(self.failures),
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> EnvSpec:
        """The spec :meth:`to_dict` wrote; ``ValueError`` naming an unknown or malformed entry."""
        if not isinstance(d, Mapping):
            raise ValueError(f"spec: must be a mapping, got {type(d).__name__}")
        bad = sorted(set(d) - {"scenario", "num_envs", *ENV_OPTIONS})
        if bad:
            raise ValueError(f"spec: unknown entries {bad}")
        if "scenario" not in d:
            raise ValueError("spec: has no scenario")
        rest = {k: v for k, v in d.items() if k != "scenario"}
        return cls(scenario_from_dict(d["scenario"], "spec: scenario"), **rest)

    @property
    def digest(self) -> str:
        """SHA-256 of :meth:`to_dict`: equal for equal specs."""
        return digest(self.to_dict())

    def __eq__(self, other) -> bool:
        return isinstance(other, EnvSpec) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(self.digest)

    # ------------------------------------------------------------------ derived
    @functools.cached_property
    def agents(self) -> tuple[str, ...]:
        """``("robot_0", ..., "robot_{n_r - 1}")``: PettingZoo's ``possible_agents``."""
        return tuple(f"robot_{i}" for i in range(self.scenario.n_robots))

    @functools.cached_property
    def agent_index(self) -> dict[str, int]:
        """Robot index of each agent name."""
        return {a: i for i, a in enumerate(self.agents)}

    @property
    def n_robots(self) -> int:
        """Robots per world."""
        return self.scenario.n_robots

    @functools.cached_property
    def fail_step(self) -> np.ndarray:
        """``(n_robots,)`` int64: the step at which each robot fails, 0 for never (read-only)."""
        out = np.zeros(self.n_robots, dtype=np.int64)
        for agent, step in self.failures:
            out[self.agent_index[agent]] = step
        out.setflags(write=False)
        return out

    @functools.cached_property
    def layout(self) -> dict[str, slice]:
        """Named slices of one agent's observation (:func:`engine.observation_layout`)."""
        return observation_layout(self.scenario.n_cells, self.scenario.n_values)

    @functools.cached_property
    def state_layout(self) -> dict[str, slice]:
        """Named slices of one world's ``state()`` (:func:`state_layout`)."""
        return state_layout(self.scenario)

    @functools.cached_property
    def observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` float64 of one agent's observation (:func:`observation_bounds`)."""
        low, high = observation_bounds(self.scenario)
        _check_float32(low, high, self.layout, "observation")
        return low, high

    @functools.cached_property
    def state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` float64 of one world's ``state()`` (:func:`state_bounds`)."""
        low, high = state_bounds(self.scenario)
        _check_float32(low, high, self.state_layout, "state")
        return low, high

    @property
    def utility_max(self) -> float:
        """``U_max`` in bits: the observation's ``utility`` bound (rewards are clipped to it)."""
        return float(self.observation_bounds[1][self.layout["utility"]][0])

    @functools.cached_property
    def observation_space(self) -> gymnasium.spaces.Box:
        """One agent's observation space, float32."""
        low, high = self.observation_bounds
        return gymnasium.spaces.Box(low.astype(np.float32), high.astype(np.float32))

    @functools.cached_property
    def action_space(self) -> gymnasium.spaces.Box:
        """One agent's action space: ``Box(-1, 1, (2,), float32)``, fractions of ``max_speed``."""
        return gymnasium.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)

    @functools.cached_property
    def state_space(self) -> gymnasium.spaces.Box:
        """One world's global-state space, float32."""
        low, high = self.state_bounds
        return gymnasium.spaces.Box(low.astype(np.float32), high.astype(np.float32))

    @property
    def memory_bytes(self) -> int:
        """The estimate of what all ``num_envs`` worlds allocate (:func:`memory_estimate_bytes`)."""
        return memory_estimate_bytes(self.scenario, self.num_envs)

    def engine_config(self) -> engine.EngineConfig:
        """The engine's configuration of these worlds."""
        return engine.EngineConfig(
            scenario=self.scenario, n_worlds=self.num_envs, max_cycles=self.max_cycles,
            reward=self.reward, team_reward=self.team_reward,
            centralized_reference=self.centralized_reference, fail_step=self.fail_step,
        )

    def __repr__(self) -> str:
        opts = ", ".join(f"{k}={getattr(self, k)!r}" for k in ENV_OPTIONS)
        return f"EnvSpec({self.scenario.n_robots} robots, {self.scenario.n_cells} cells, " \
               f"num_envs={self.num_envs}, {opts})"
