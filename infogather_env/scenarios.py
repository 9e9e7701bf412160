"""Scenarios: every parameter of a run, with presets from the paper's tables.

``Scenario`` is a frozen dataclass (paper symbols in brackets); derived values are properties.
Presets:

``"indoor"``
    Tables I-II: 10 hexagons 2 m wide in a strip about 10 m long, 5 robots with sensor radii
    2.0-2.4 m and ``p_max`` 0.95 ... 0.75, ``n_x = n_y = 500``, ``n_pi = 3``, disk 3 m, safety
    1 m, gain 10, ``U = [-0.1, 0.1]^2`` m/s, ``T_s = 2`` s, stay 0.99; deployed "from the bottom
    of the environment, including one robot that started on the environment boundary and
    another outside" (Sec. V-B): start ``"bottom_boundary"``, robot 0 outside, robot 1 on the
    boundary, robots 2-4 just inside the bottom row of cells.
``"outdoor"``
    Table III: 58 Voronoi cells over a 150 m square, radii 30-40 m, disk 50 m, safety 10 m,
    gain 5, ``U = [-3, 3]^2`` m/s, ``T_s = 1`` s, stay 0.95; deployed from outside the bottom edge.
``"swarm100"``
    Sec. V-D: 100 robots with sensors drawn from the indoor set, disk 1.5 m, no safety radius,
    deployed from a single point outside the environment that sees one cell; the rest as indoor.
``"swarm100_staggered"``
    As ``swarm100`` with ``release_interval=1``: one robot leaves the release point per step
    (robot i at step i). Not stated in the paper; see docs/REPRODUCTION.md, "Fig. 13 and the
    fused start: the mechanism".
``"swarm100_spread"``
    As ``swarm100`` but started spread along the environment's bottom edge.

Release schedule: with ``release_interval = k > 0`` robot ``i`` is released at step ``i k``.
Until then it waits at its start, alive but out of the system: it neither moves (its actions
are ignored, it is out of the pymunk space) nor senses nor communicates (no links, ``beta = 0``,
utility and gradient 0, reward 0) and its belief stays at the prior. Its first sampled
consensus is the one at step ``i k``; its first move is the step from ``i k`` to ``i k + 1``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .consensus import RULES
from .estimators import ESTIMATORS
from .procedural import check_template
from .sensors import PROFILES
from .starts import NAMED_STARTS, start_positions
from .validation import INT64_MAX, as_real_array, check_bool, check_int, check_real, check_real_array
from .world import Partition

__all__ = [
    "Scenario", "UnknownOption", "get", "names", "NAMED_STARTS", "start_positions", "MAX_ROBOTS",
    "MAX_CONSENSUS_ROUNDS", "MAX_PHYSICS_SUBSTEPS",
]

_PER_ROBOT = ("sensor_radii", "max_accuracy")
#: upper limits of counts whose cost per step grows linearly with them: at 10**4 consensus rounds
#: a step of indoor (n_x = n_y = 16) took about 1 s and of swarm100 about 10 s, at 10**4 pymunk
#: substeps 0.2 s (shared machine); a million robots' per-robot tuples and starts alone are
#: about 100 MB
MAX_ROBOTS = 10**6
MAX_CONSENSUS_ROUNDS = 10**4
MAX_PHYSICS_SUBSTEPS = 10**4


class UnknownOption(TypeError, ValueError):
    """A keyword argument that is neither an env option nor a Scenario field.

    A ``TypeError`` with Python's wording ("... got an unexpected keyword argument 'x'"), as
    callers that probe optional keywords expect (TorchRL's ``GymEnv`` retries without
    ``frameskip``), and a ``ValueError`` like every other bad input of the package.
    """


@dataclass(frozen=True)
class Scenario:
    """All parameters of one information-gathering run.

    Every field is checked at construction (and by :meth:`replace`): a bad value raises a
    ``ValueError`` naming the field and its range. Numbers must be real Python or numpy integers
    (integer fields) or integers and floats (float fields) and are kept exactly; ``bool``,
    ``str``, ``complex``, ``None``, values that a float64 would change (``10**400``) and, in
    integer fields, floats such as ``5.0`` are refused, never converted. The same holds for the
    elements of ``sensor_radii``, ``max_accuracy``, ``start`` and ``arena``. Counts whose cost
    grows with them have a top: ``n_robots <= MAX_ROBOTS``, ``n_consensus_rounds <=
    MAX_CONSENSUS_ROUNDS``, ``physics_substeps <= MAX_PHYSICS_SUBSTEPS``; the last release step
    ``release_interval * (n_robots - 1)`` must be below ``2**63``.

    Parameters
    ----------
    partition : world.Partition
        The environment's cells ``W``.
    n_robots : int
        ``n_r``.
    sensor_radii : tuple of float
        Footprint radius ``r[i]`` per robot (metres).
    max_accuracy : tuple of float
        ``p_max[i]``, the cell measurement probability under the robot (Table I), in
        ``(1 / n_values, 1)``.
    min_accuracy : float or None
        ``p_min``, the accuracy at and beyond the footprint's edge. A sensor outside its footprint
        carries no information, so it must be ``1 / n_values`` (Table I: 0.5 for ``V = 2``);
        ``None`` (the default) resolves to that value, any other value raises ``ValueError``
        (see ``sensors``).
    n_values : int
        ``V = |X[m]|`` (Table I: 2).
    n_state_samples, n_obs_samples : int
        ``n_x``, ``n_y``.
    n_consensus_rounds : int
        ``n_pi``.
    comm_radius : float
        Ideal disk network radius.
    safety_radius : float
        Minimum distance between robots (0: none).
    control_gain : float
        ``gamma`` (eq. 13), applied to the gradient in nats per metre.
    max_speed : float
        ``U = [-max_speed, max_speed]^2`` (m/s).
    sample_period : float
        ``T_s`` (s).
    stay_probability : float
        The robots' transition model ``P(X[m]_{k+1} = X[m]_k)``; otherwise uniform.
    truth_flip_probability : float
        Per-step probability that a true cell changes (0: static).
    start : str or sequence of (x, y)
        A name in ``NAMED_STARTS`` or one position per robot.
    arena : ((x_min, y_min), (x_max, y_max)) or None
        Bounds of the configuration space; ``None``: the partition's box with a margin of the
        largest sensor radius, grown to hold the starts.
    sensor_profile : str
        Quadratic fall-off ``g`` (see ``sensors``).
    common_random_numbers : bool
        Draw observation-sample indices with one shared uniform per ``l``
        (docs/ARCHITECTURE.md, "Common random numbers").
    release_interval : int
        Steps between successive robots leaving their start (robot ``i`` at step
        ``i * release_interval``); 0 releases all at once (module docstring).
    resample_sensors : bool
        Draw every robot's ``(sensor_radius, max_accuracy)`` pair anew at each reset, uniformly
        from the distinct pairs of ``sensor_radii``/``max_accuracy`` ("for each run, the
        heterogeneous sensors were randomly selected from the sensor set", Sec. V-D).
    sampled_estimator : str
        How the joint observation samples and ``p̌`` of eq. (11) are formed, one of
        ``estimators.ESTIMATORS``: ``"paper"`` (Sec. III-B, IV-D) or the alternatives
        ``"shared_draws"`` and ``"tempered"`` (see ``estimators``).
    random_partition : bool
        Draw new Voronoi cells at every reset, as many as ``partition``'s, over the box they tile
        (``partition`` is then a template; see ``procedural``): each world from its own
        generator, first in the reset. Needs a partition whose cells tile their bounding box
        (``Partition.voronoi``) and a named start that does not depend on the cells
        (``"bottom_edge"``, ``"spread"``, ``"center"``) or explicit positions.
    resample_threshold : float
        Systematic resampling when ESS < threshold * ``n_x``.
    consensus_rule : str
        ``"floodmax"`` (the paper's) or ``"metropolis"``.
    physics_substeps : int
        pymunk substeps per sample period.
    dtype : str
        Compute dtype of the utility kernels' ``(n_x, n_y)`` arrays: ``"float64"`` or
        ``"float32"`` (half the memory of the ``B`` buffer, faster; see ``information``).
    """

    partition: Partition
    n_robots: int
    sensor_radii: tuple[float, ...]
    max_accuracy: tuple[float, ...]
    min_accuracy: float | None = None
    n_values: int = 2
    n_state_samples: int = 500
    n_obs_samples: int = 500
    n_consensus_rounds: int = 3
    comm_radius: float = 3.0
    safety_radius: float = 1.0
    control_gain: float = 10.0
    max_speed: float = 0.1
    sample_period: float = 2.0
    stay_probability: float = 0.99
    truth_flip_probability: float = 0.0
    start: Any = "bottom_edge"
    arena: Any = None
    sensor_profile: str = "quadratic"
    common_random_numbers: bool = False
    resample_threshold: float = 0.5
    consensus_rule: str = "floodmax"
    physics_substeps: int = 10
    dtype: str = "float64"
    release_interval: int = 0
    resample_sensors: bool = False
    sampled_estimator: str = "paper"
    random_partition: bool = False

    def __post_init__(self):
        if not isinstance(self.partition, Partition):
            raise ValueError("partition: must be a world.Partition")
        _check_counts(self)
        _check_choices(self)
        _check_sensors(self)
        _check_motion_and_rates(self)
        _check_start(self)
        _check_arena(self)
        _check_separation(self)
        _check_random_partition(self)

    # ----------------------------------------------------------------- derived
    @property
    def n_cells(self) -> int:
        """``n_w``."""
        return self.partition.n_cells

    @property
    def bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The arena in use: ``arena`` or the derived default."""
        if self.arena is not None:
            return self.arena
        (x0, y0), (x1, y1) = self.partition.bounds
        margin = max(self.sensor_radii)
        lo = np.array([x0 - margin, y0 - margin])
        hi = np.array([x1 + margin, y1 + margin])
        pts = start_positions(self)
        lo = np.minimum(lo, pts.min(axis=0) - self.safety_radius)
        hi = np.maximum(hi, pts.max(axis=0) + self.safety_radius)
        return (tuple(lo.tolist()), tuple(hi.tolist()))

    @property
    def max_step(self) -> float:
        """Largest distance per step along one axis, ``max_speed * sample_period``."""
        return self.max_speed * self.sample_period

    def replace(self, **changes) -> Scenario:
        """A copy with fields replaced (validated).

        When ``n_robots`` changes without new per-robot tuples, the tuples repeat cyclically; a
        named ``start`` adapts to the new count (explicit positions must be given anew).
        ``min_accuracy`` follows ``n_values`` (it is always ``1 / n_values``). A name that is
        not a field raises :class:`UnknownOption` (a ``TypeError`` and a ``ValueError``).
        """
        fields = [f.name for f in dataclasses.fields(self)]
        unknown = [name for name in changes if name not in fields]  # in call order, as Python
        if unknown:
            also = f"; also unknown: {', '.join(map(repr, unknown[1:]))}" if len(unknown) > 1 else ""
            # Python's wording names the first only: a caller probing one keyword sees its own name
            raise UnknownOption(
                f"Scenario.replace() got an unexpected keyword argument {unknown[0]!r} (neither an env "
                f"option nor a Scenario field{also}; the fields are {', '.join(fields)})")
        changes.setdefault("min_accuracy", None)
        if "n_robots" in changes:
            n = check_int(changes["n_robots"], "n_robots", 1, MAX_ROBOTS)
            for name in _PER_ROBOT:
                if name not in changes:
                    old = getattr(self, name)
                    changes[name] = tuple(old[i % len(old)] for i in range(int(n)))
            if "start" not in changes and not isinstance(self.start, str) and n != self.n_robots:
                raise ValueError("start: explicit start positions must be given for a new n_robots")
        return dataclasses.replace(self, **changes)


# ----------------------------------------------------------------- validation
def _set_int(sc: Scenario, name: str, low: int, high: int = INT64_MAX) -> None:
    object.__setattr__(sc, name, check_int(getattr(sc, name), name, low, high))


def _set_real(sc: Scenario, name: str, low: float, high: float = np.inf, **kind) -> None:
    object.__setattr__(sc, name, check_real(getattr(sc, name), name, low, high, **kind))


def _check_counts(sc: Scenario) -> None:
    """The integer fields; ``release_interval * (n_robots - 1)`` must fit the int64 step count."""
    _set_int(sc, "n_robots", 1, MAX_ROBOTS)
    _set_int(sc, "n_values", 2, 127)  # int8 states
    _set_int(sc, "n_state_samples", 1)
    _set_int(sc, "n_obs_samples", 1)
    _set_int(sc, "n_consensus_rounds", 0, MAX_CONSENSUS_ROUNDS)
    _set_int(sc, "physics_substeps", 1, MAX_PHYSICS_SUBSTEPS)
    _set_int(sc, "release_interval", 0, INT64_MAX // max(1, sc.n_robots - 1))


def _check_choice(sc: Scenario, name: str, choices: Sequence[str]) -> None:
    value = getattr(sc, name)
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name}: must be one of {tuple(choices)}, got {value!r}")


def _check_choices(sc: Scenario) -> None:
    """The named options and the flags."""
    _check_choice(sc, "sampled_estimator", ESTIMATORS)
    _check_choice(sc, "sensor_profile", PROFILES)
    _check_choice(sc, "consensus_rule", RULES)
    _check_choice(sc, "dtype", ("float64", "float32"))
    for name in ("common_random_numbers", "resample_sensors", "random_partition"):
        object.__setattr__(sc, name, check_bool(getattr(sc, name), name))


def _per_robot(sc: Scenario, name: str, low: float, high: float = np.inf, **kind) -> tuple:
    """A per-robot field as a tuple of ``n_robots`` floats, each finite and in the range."""
    arr = check_real_array(getattr(sc, name), name, low, high, **kind)
    if arr.ndim != 1 or len(arr) != sc.n_robots:
        raise ValueError(
            f"{name}: needs one value per robot ({sc.n_robots}), got shape {arr.shape}"
        )
    return tuple(arr.tolist())


def _check_sensors(sc: Scenario) -> None:
    """Radii in (0, inf), ``p_max`` in (1/V, 1), ``min_accuracy`` None or 1/V (Table I)."""
    radii = _per_robot(sc, "sensor_radii", 0.0, open_low=True)
    # a sensor outside its footprint is uninformative only at q = 1 / V (sensors module)
    uniform = 1.0 / sc.n_values
    try:
        p_max = _per_robot(sc, "max_accuracy", uniform, 1.0, open_low=True, open_high=True)
    except ValueError as err:
        raise ValueError(f"{err} (1/n_values = {uniform:.6g})") from None
    object.__setattr__(sc, "sensor_radii", radii)
    object.__setattr__(sc, "max_accuracy", p_max)
    if sc.min_accuracy is not None:
        p_min = check_real(sc.min_accuracy, "min_accuracy", 0.0, 1.0, open_low=True, open_high=True)
        if not np.isclose(p_min, uniform, rtol=1e-12, atol=0.0):
            raise ValueError(
                f"min_accuracy: must be 1/n_values = {uniform!r} (or None for that value), so "
                f"that a sensor outside its footprint carries no information; got "
                f"{sc.min_accuracy!r}"
            )
    object.__setattr__(sc, "min_accuracy", uniform)


def _check_motion_and_rates(sc: Scenario) -> None:
    """Radii, gain, speed and period (the step ``max_speed * sample_period`` finite), probabilities."""
    _set_real(sc, "comm_radius", 0.0, allow_inf=True)
    _set_real(sc, "safety_radius", 0.0)
    _set_real(sc, "control_gain", 0.0)
    _set_real(sc, "max_speed", 0.0, open_low=True)
    _set_real(sc, "sample_period", 0.0, open_low=True)
    if not np.isfinite(sc.max_speed * sc.sample_period):
        raise ValueError(
            f"max_speed, sample_period: the step max_speed * sample_period must be finite, got "
            f"{sc.max_speed!r} * {sc.sample_period!r}"
        )
    for name in ("stay_probability", "truth_flip_probability", "resample_threshold"):
        _set_real(sc, name, 0.0, 1.0)


def _points(value, name: str, shape: tuple[int, int]) -> np.ndarray:
    """Finite real coordinates of ``shape`` (float64), naming the bad entries."""
    try:
        pts = as_real_array(value, name)
    except ValueError as err:
        raise ValueError(f"{err} (expected coordinates of shape {shape})") from None
    if pts.shape != shape:
        raise ValueError(f"{name}: needs coordinates of shape {shape}, got {pts.shape}")
    bad = np.argwhere(~np.isfinite(pts))
    if len(bad):
        where = ", ".join(f"{name}[{i}][{k}]={pts[i, k]}" for i, k in bad[:4])
        raise ValueError(f"{name}: positions must be finite, got {where}")
    return pts


def _check_start(sc: Scenario) -> None:
    """A name in ``NAMED_STARTS`` or one finite (x, y) per robot."""
    if isinstance(sc.start, str):
        if sc.start not in NAMED_STARTS:
            raise ValueError(f"start: must be one of {NAMED_STARTS} or positions, got {sc.start!r}")
        return
    pts = _points(sc.start, "start", (sc.n_robots, 2))
    object.__setattr__(sc, "start", tuple(map(tuple, pts.tolist())))


def _check_arena(sc: Scenario) -> None:
    """``((x_min, y_min), (x_max, y_max))`` with max > min, holding the starts; or None."""
    if sc.arena is None:
        return
    arena = _points(sc.arena, "arena", (2, 2))
    if not np.all(arena[1] > arena[0]):
        raise ValueError(
            f"arena: must be ((x_min, y_min), (x_max, y_max)) with max > min, got {sc.arena}"
        )
    object.__setattr__(sc, "arena", (tuple(map(float, arena[0])), tuple(map(float, arena[1]))))
    pts = start_positions(sc)
    if np.any(pts < arena[0] - 1e-9) or np.any(pts > arena[1] + 1e-9):
        raise ValueError("arena: the start positions must lie inside the arena")


def _check_separation(sc: Scenario) -> None:
    """Robots start at least ``safety_radius`` apart (nearest neighbours: O(n_r) memory)."""
    if sc.safety_radius == 0 or sc.n_robots == 1:
        return
    from scipy.spatial import cKDTree

    pts = start_positions(sc)
    nearest = cKDTree(pts).query(pts, k=2)[0][:, 1]
    if nearest.min() < sc.safety_radius - 1e-9:
        raise ValueError(
            f"start: robots start {nearest.min():.3g} m apart, closer than "
            f"safety_radius={sc.safety_radius}"
        )


def _check_random_partition(sc: Scenario) -> None:
    """``random_partition`` needs a partition it can redraw and starts independent of the cells."""
    if not sc.random_partition:
        return
    check_template(sc.partition)
    if sc.start in ("point", "bottom_boundary"):
        raise ValueError(
            f"random_partition: the start {sc.start!r} is placed from the cells, which are drawn "
            f"anew at every reset; use 'bottom_edge', 'spread', 'center' or explicit positions"
        )


# --------------------------------------------------------------------- presets
_INDOOR_RADII = (2.0, 2.1, 2.2, 2.3, 2.4)
_INDOOR_PMAX = (0.95, 0.9, 0.85, 0.8, 0.75)


def _indoor() -> Scenario:
    return Scenario(
        partition=Partition.hexagonal(5, 2, 2.0),
        n_robots=5,
        sensor_radii=_INDOOR_RADII,
        max_accuracy=_INDOOR_PMAX,
        start="bottom_boundary",
    )


def _outdoor() -> Scenario:
    return Scenario(
        partition=Partition.voronoi(58, ((0.0, 0.0), (150.0, 150.0)), seed=2012, lloyd_iterations=1),
        n_robots=5,
        sensor_radii=(30.0, 32.5, 35.0, 37.5, 40.0),
        max_accuracy=_INDOOR_PMAX,
        comm_radius=50.0,
        safety_radius=10.0,
        control_gain=5.0,
        max_speed=3.0,
        sample_period=1.0,
        stay_probability=0.95,
    )


def _swarm(start: str, release_interval: int = 0) -> Scenario:
    rng = np.random.default_rng(100)
    pick = rng.integers(0, len(_INDOOR_RADII), size=100)
    return Scenario(
        partition=Partition.hexagonal(5, 2, 2.0),
        n_robots=100,
        sensor_radii=tuple(_INDOOR_RADII[k] for k in pick),
        max_accuracy=tuple(_INDOOR_PMAX[k] for k in pick),
        comm_radius=1.5,
        safety_radius=0.0,
        start=start,
        release_interval=release_interval,
    )


_PRESETS = {
    "indoor": _indoor,
    "outdoor": _outdoor,
    "swarm100": lambda: _swarm("point"),
    "swarm100_staggered": lambda: _swarm("point", release_interval=1),
    "swarm100_spread": lambda: _swarm("spread"),
}


def names() -> list[str]:
    """Names of the presets."""
    return list(_PRESETS)


def get(name: str, **overrides) -> Scenario:
    """A preset by name, with optional field overrides (``get("indoor", n_robots=8)``)."""
    if isinstance(name, Scenario):
        sc = name
    elif name not in _PRESETS:
        raise ValueError(f"scenario: unknown preset {name!r}; choose from {names()}")
    else:
        sc = _PRESETS[name]()
    return sc.replace(**overrides) if overrides else sc


def parse_overrides(pairs: Sequence[str]) -> dict[str, Any]:
    """Parse ``FIELD=VALUE`` strings (the CLI's ``--set``) into typed overrides.

    Raises
    ------
    ValueError
        A string without ``=``, an unknown field, or a field given twice (naming it).
    """
    import ast

    fields = {f.name for f in dataclasses.fields(Scenario)}
    out: dict[str, Any] = {}
    for pair in pairs:
        if "=" not in pair:
            raise ValueError(f"--set: expected FIELD=VALUE, got {pair!r}")
        key, raw = pair.split("=", 1)
        key = key.strip()
        if key not in fields:
            raise ValueError(f"--set: unknown Scenario field {key!r}")
        if key in out:
            raise ValueError(f"--set: {key} given twice; give each field once")
        if raw.strip().lower() in ("true", "false"):
            val = raw.strip().lower() == "true"
        elif raw.strip().lower().lstrip("+-") in ("inf", "infinity", "nan"):
            val = float(raw)  # the text of a float that Python's literals cannot spell
        else:
            try:
                val = ast.literal_eval(raw)
            except (ValueError, SyntaxError):
                val = raw
        out[key] = val
    return out
