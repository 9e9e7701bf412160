"""Robot motion: integrator dynamics with a safety radius, in a pymunk space.

Model
-----
Each robot is a velocity-controlled point with the paper's integrator dynamics
(Julian et al. 2012, eq. 8)::

    dc[i]/dt = u[i]

The velocity command ``u[i]`` is held for one sample period ``duration`` (the
paper's ``Ts``) and integrated in ``substeps`` equal substeps of length ``dt``.
Every substep:

1. the commanded velocities and the positions are written into the pymunk
   bodies (one batched write);
2. ``space.step(dt)`` integrates ``c += u dt`` (pymunk is the integrator)
   and detects and solves the contacts between the robots' circles (pymunk is
   the collision engine); its penetration bias pushes touching circles apart
   in the next substep, while the velocities its impulses leave behind are
   replaced by the next commands, as for any velocity-controlled robot;
3. positions are clamped to the arena box, and an exact projection pass pushes
   apart every pair of active robots still closer than the safety radius:
   Jacobi sweeps over the pairs closer than twice the radius (found in bins
   along ``x``), each robot of a pair taking half the overlap along the
   line between them (so robots slide along each other), over-relaxed after the
   first sweep for clusters, each sweep followed by a re-clamp to the arena;
4. should the projection not converge within its budget (a jammed crowd), the
   robots still in violation go back to where they were at the start of the
   substep, which was feasible; the guarantee never depends on convergence.

Steps 3 and 4 are one compiled kernel (numba, :mod:`infogather_env._physics_kernels`,
compiled on first use), called once per substep of each world with contacts; its plain
numpy form is the tests' oracle. A step in which no two active robots can come within the
safety radius (each pair's closest approach on its straight relative path, or, for a robot
stopped by a wall, the start distance less ``|u[i]| T + |u[j]| T``, stays above the radius)
has no contact: its robots are integrated ``c += u dt`` per substep and clamped to the arena
without pymunk, which is bit for bit what pymunk computes without contacts (a test checks it),
and the space's state (cached contacts, spatial index, bias velocities) is dropped: the next
step with possible contacts starts from a space built afresh from the current configurations.

Guarantee: after every :meth:`RobotPhysics.step`, provided the active robots
respected it at the start of the step, no two active robots are closer than
``safety_radius - 1e-9`` and every robot lies inside the arena. pymunk alone
cannot promise this: its solver lets circles overlap by ``collision_slop`` and
corrects penetration only gradually. Starts that violate the radius (robots
released at one point) are pushed apart by the projection, deterministically,
but without the guarantee until they are feasible.

A robot is a dynamic body of unit mass, with a circle's moment of inertia and a
circle of radius ``safety_radius / 2`` (two circles touch exactly at the safety
distance); friction and elasticity are zero, there is no gravity and no
damping, so without contacts the integration is ``c + u T`` up to rounding.
With ``safety_radius == 0`` the bodies have no shapes: pure integration,
clamped to the arena. Inactive (failed) robots are taken out of the space: they
neither move nor block anyone. Everything is deterministic: the same inputs
give the same outputs.

Many worlds at once
-------------------
:class:`~infogather_env.batched_physics.BatchedPhysics` (built on this module) moves
``n_worlds`` independent worlds at once, world ``k`` bit for bit as a :class:`RobotPhysics` of
world ``k``.
"""

from __future__ import annotations

import numpy as np
import pymunk
import pymunk.batch

__all__ = ["RobotPhysics"]

#: native record of a body in the batched setter: position (x, y), then velocity (x, y)
_RECORD = pymunk.batch.BodyFields.POSITION | pymunk.batch.BodyFields.VELOCITY


class RobotPhysics:
    """Integrator dynamics (eq. 8: dc/dt = u) with a safety radius, in a pymunk Space.

    Parameters
    ----------
    positions : (n_robots, 2) float64
        Initial robot configurations ``c[i]`` in metres. Positions outside the
        arena are clamped into it.
    safety_radius : float
        Minimum distance between the centres of two active robots, ``>= 0``.
        Each robot carries a circle of radius ``safety_radius / 2``; with
        ``0`` there are no shapes and no collisions.
    arena : ((float, float), (float, float))
        Bounds of the configuration space, ``((x_min, y_min), (x_max, y_max))``.
    substeps : int
        Number of integration substeps per :meth:`step`, ``>= 1``.

    Attributes
    ----------
    space : pymunk.Space
        The simulation space (bodies of active robots only). After a step without possible
        contacts (or :meth:`set_positions`) it is stale: the next step with possible contacts
        replaces it, and ``bodies``, by a fresh one built from the configurations.
    bodies : list of pymunk.Body
        One body per robot, index ``i`` for robot ``i``.
    safety_radius : float
    arena : (2, 2) float64
        ``[[x_min, y_min], [x_max, y_max]]``.
    substeps : int
    n_robots : int
    """

    def __init__(self, positions, safety_radius, arena, substeps=10):
        positions = _as_positions(positions, "positions")
        safety_radius = float(safety_radius)
        if not np.isfinite(safety_radius) or safety_radius < 0.0:
            raise ValueError(f"safety_radius must be finite and >= 0, got {safety_radius}")
        arena = np.array(arena, dtype=np.float64)
        if arena.shape != (2, 2) or not np.all(np.isfinite(arena)):
            raise ValueError(
                f"arena must be ((x_min, y_min), (x_max, y_max)), got {arena.tolist()}"
            )
        if not np.all(arena[0] < arena[1]):
            raise ValueError(f"arena needs x_min < x_max and y_min < y_max, got {arena.tolist()}")
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps}")

        self.safety_radius = safety_radius
        self.arena = arena
        self.substeps = int(substeps)
        self.n_robots = len(positions)
        self._positions = np.clip(positions, arena[0], arena[1])
        self._removed = np.zeros(self.n_robots, dtype=bool)  # left the world for good
        self._get_buffer = pymunk.batch.Buffer()
        self._set_buffer = pymunk.batch.Buffer()
        self._build(np.ones(self.n_robots, dtype=bool))

    def _build(self, wanted) -> None:
        """A fresh space from the current configurations, the robots ``wanted`` in it (index order).

        Parameters
        ----------
        wanted : (n_robots,) bool
            Active robots, none of them removed.
        """
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        self.space.damping = 1.0  # velocities are kept, not decayed
        self.space.iterations = 20  # contact solver iterations (pymunk default 10)
        if self.safety_radius > 0.0:
            self.space.collision_slop = 1e-3 * self.safety_radius
        radius = 0.5 * self.safety_radius
        moment = pymunk.moment_for_circle(1.0, 0.0, max(radius, 1e-3))
        self.bodies, self._shapes = [], []
        for i in range(self.n_robots):
            body = pymunk.Body(1.0, moment, body_type=pymunk.Body.DYNAMIC)
            body.position = tuple(self._positions[i])
            self.bodies.append(body)
            shape = None
            if radius > 0.0:
                shape = pymunk.Circle(body, radius)
                shape.friction = 0.0
                shape.elasticity = 0.0
            self._shapes.append(shape)
            if wanted[i]:
                self.space.add(body, *([shape] if shape is not None else []))
        self._id_to_index = {body.id: i for i, body in enumerate(self.bodies)}
        self._in_space = np.array(wanted, dtype=bool)
        self._stale = False  # the space holds the state of the last step's contacts
        self._refresh_order()

    @property
    def positions(self) -> np.ndarray:
        """Robot configurations, a fresh copy.

        Returns
        -------
        positions : (n_robots, 2) float64
        """
        return self._positions.copy()

    @property
    def active(self) -> np.ndarray:
        """Robots currently in the space (colliding and moving), a fresh copy.

        Returns
        -------
        active : (n_robots,) bool
        """
        return self._in_space.copy()

    def set_positions(self, positions) -> None:
        """Teleport every robot (active or not); positions are clamped to the arena.

        Parameters
        ----------
        positions : (n_robots, 2) float64
        """
        positions = _as_positions(positions, "positions")
        if len(positions) != self.n_robots:
            raise ValueError(
                f"positions must have shape ({self.n_robots}, 2), got {positions.shape}"
            )
        self._positions = np.clip(positions, self.arena[0], self.arena[1])
        for i, body in enumerate(self.bodies):
            body.position = tuple(self._positions[i])
            body.velocity = (0.0, 0.0)
        self._stale = True  # a teleport starts the contacts afresh

    def remove(self, index) -> None:
        """Take robot ``index`` out of the world for good (failure).

        It no longer collides or moves; its position stays where it was.

        Parameters
        ----------
        index : int
            Robot index in ``0 .. n_robots - 1``.
        """
        index = int(index)
        if not 0 <= index < self.n_robots:
            raise ValueError(f"index must be in 0..{self.n_robots - 1}, got {index}")
        self._removed[index] = True
        self._sync_membership(self._in_space)

    def step(self, velocities, duration, active=None) -> np.ndarray:
        """Hold ``velocities`` for ``duration`` seconds and integrate.

        Parameters
        ----------
        velocities : (n_robots, 2) float64
            Velocity commands ``u[i]`` in m/s (rows of inactive robots are ignored).
        duration : float
            Time the commands are held, ``>= 0`` (the sample period ``Ts``).
        active : (n_robots,) bool, optional
            Robots taking part in this step. Inactive robots (and robots taken
            out with :meth:`remove`) are removed from the space: they stay where
            they are and block nobody. Default: all robots not removed.

        Returns
        -------
        positions : (n_robots, 2) float64
            New configurations, a fresh array, inside the arena, active robots
            at least ``safety_radius`` apart.
        """
        velocities = _as_positions(velocities, "velocities")
        if velocities.shape != (self.n_robots, 2):
            raise ValueError(
                f"velocities must have shape ({self.n_robots}, 2), got {velocities.shape}"
            )
        duration = float(duration)
        if not np.isfinite(duration) or duration < 0.0:
            raise ValueError(f"duration must be finite and >= 0, got {duration}")
        if active is None:
            active = np.ones(self.n_robots, dtype=bool)
        else:
            active = np.asarray(active)
            if active.shape != (self.n_robots,):
                raise ValueError(f"active must have shape ({self.n_robots},), got {active.shape}")
            active = active.astype(bool)
        self._sync_membership(active)
        if duration == 0.0 or len(self._order) == 0:
            return self._positions.copy()
        moving = self._in_space
        contact = _contact_worlds(self._positions[None], velocities[None], duration, moving[None],
                                  self.safety_radius, self.arena)
        if not contact[0]:  # no pair can touch: c += u dt per substep, no pymunk state kept
            self._positions[moving] = _integrate(self._positions[moving], velocities[moving],
                                                 duration, self.substeps, self.arena)
            self._stale = True
            return self._positions.copy()
        self._prepare(moving)
        _substeps([self], velocities[None], duration)
        return self._positions.copy()

    def _prepare(self, active) -> None:
        """Before a step with contacts: a fresh space if the last step had none, else membership synced.

        Parameters
        ----------
        active : (n_robots,) bool
        """
        if self._stale:
            self._build(np.asarray(active, dtype=bool) & ~self._removed)
        else:
            self._sync_membership(active)

    def _advance(self, dt, raw) -> None:
        """One pymunk substep; ``raw (n_robots, 2)`` gets the bodies' positions, native order.

        The bodies first take their positions and the commands from the records that
        :func:`_substeps` exported into ``_set_buffer``, in one batched write.
        """
        pymunk.batch.set_space_bodies(self.space, _RECORD, self._set_buffer)
        self.space.step(dt)  # eq. (8): c += u dt, with pymunk contacts
        raw[: len(self._order)] = self._get_positions()

    def __deepcopy__(self, memo):
        """An independent copy: the pymunk space (bodies, shapes, cached contacts) included."""
        import copy

        new = object.__new__(type(self))
        memo[id(self)] = new
        native = ("_get_buffer", "_set_buffer", "_id_to_index", "_order")
        for key, value in self.__dict__.items():
            if key not in native:
                new.__dict__[key] = copy.deepcopy(value, memo)
        new._get_buffer, new._set_buffer = pymunk.batch.Buffer(), pymunk.batch.Buffer()
        new._id_to_index = {body.id: i for i, body in enumerate(new.bodies)}
        new._refresh_order()
        return new

    def _sync_membership(self, active) -> None:
        """Add/remove bodies so that the space holds exactly the active robots."""
        wanted = np.asarray(active, dtype=bool) & ~self._removed
        changed = np.flatnonzero(wanted != self._in_space)
        if len(changed) == 0:
            return
        for i in changed:
            objects = [self.bodies[i]] + ([self._shapes[i]] if self._shapes[i] is not None else [])
            if wanted[i]:
                self.bodies[i].position = tuple(self._positions[i])
                self.bodies[i].velocity = (0.0, 0.0)
                self.space.add(*objects)
            else:
                self.space.remove(*objects)
        self._in_space = wanted
        self._refresh_order()

    def _refresh_order(self) -> None:
        """Native iteration order of the bodies, used by the batched get/set."""
        self._get_buffer.clear()
        pymunk.batch.get_space_bodies(self.space, pymunk.batch.BodyFields.BODY_ID, self._get_buffer)
        ids = memoryview(self._get_buffer.int_buf()).cast("P").tolist()
        self._order = np.array([self._id_to_index[body_id] for body_id in ids], dtype=np.intp)

    def _get_positions(self):
        """Return the positions of the bodies in the space, native order: (m, 2)."""
        self._get_buffer.clear()
        fields = pymunk.batch.BodyFields.POSITION
        pymunk.batch.get_space_bodies(self.space, fields, self._get_buffer)
        return np.frombuffer(self._get_buffer.float_buf(), dtype=np.float64).reshape(-1, 2)


def _kernels():
    """The compiled physics kernels (:mod:`infogather_env._physics_kernels`), imported on first use."""
    from . import _physics_kernels

    return _physics_kernels


def _substeps(worlds, velocities, duration, pool=None) -> None:
    """Integrate the pymunk worlds, each through all its substeps (their spaces already synced).

    Per substep each world's space takes one batched write (positions and commands, from the
    records ``(n_robots, 4)`` that the kernel fills), one ``space.step`` and one batched read;
    the clamp and the projection then run in one compiled call
    (:func:`~infogather_env._physics_kernels.finish_substep`). The worlds never meet, so with a
    ``pool`` of several threads they are split into contiguous runs, one per thread: pymunk's C
    calls (cffi) and the kernel release the GIL, and each world's space is stepped by one
    thread only, with the same calls in the same order as without threads.

    Parameters
    ----------
    worlds : list of RobotPhysics
        Same safety radius, arena and substeps; each with a body in its space.
    velocities : (len(worlds), n_robots, 2) float64
    duration : float
        ``> 0``.
    pool : streams.DrawPool, optional
        Worker threads.
    """
    first = worlds[0]
    dt = duration / first.substeps
    kernels = _kernels()
    executor = pool.executor() if pool is not None and len(worlds) > 1 else None
    if executor is None:
        _world_substeps(worlds, velocities, dt, kernels)
        return
    runs = np.array_split(np.arange(len(worlds)), min(pool.workers, len(worlds)))
    done = [executor.submit(_world_substeps, [worlds[k] for k in r], velocities[r], dt, kernels)
            for r in runs]
    for future in done:
        future.result()


def _world_substeps(worlds, velocities, dt, kernels) -> None:
    """The substeps of :func:`_substeps` for ``worlds``, one world after the other."""
    args = (worlds[0].safety_radius, worlds[0].arena)
    for world, command in zip(worlds, velocities):
        m = len(world._order)
        order = np.full(world.n_robots, -1, dtype=np.int64)  # robot of each native record, then -1
        order[:m] = world._order
        current = world._positions.copy()
        records = np.zeros((world.n_robots, 4))  # native order: position, command (held for the step)
        records[:m, :2] = current[world._order]
        records[:m, 2:] = command[world._order]
        world._set_buffer.set_float_buf(records[:m])
        raw = np.zeros((world.n_robots, 2))
        for _ in range(world.substeps):
            moved = current.copy()
            world._advance(dt, raw)
            kernels.finish_substep(raw, order, moved, current, world._in_space, *args, records)
            current = moved
        world._positions = current
        pymunk.batch.set_space_bodies(world.space, _RECORD, world._set_buffer)  # the bodies too


def _contact_worlds(positions, velocities, duration, act, radius, arena) -> np.ndarray:
    """``(n_worlds,) bool``: worlds where two active robots may come within the radius.

    A robot clear of the arena's walls moves on a straight segment, so a pair's closest
    approach is the distance from the origin to ``d0 + t (u[i] - u[j])``, ``0 <= t <= T``; a
    robot clamped by a wall moves less than ``|u| T``, which bounds the approach of its pairs
    (:func:`~infogather_env._physics_kernels.contact_worlds`, parallel over worlds).

    Parameters
    ----------
    positions, velocities : (n_worlds, n_robots, 2) float64
    duration : float
    act : (n_worlds, n_robots) bool
    radius : float
    arena : (2, 2) float64
    """
    out = np.zeros(act.shape[0], dtype=bool)
    if radius > 0.0 and act.shape[1] >= 2:
        _kernels().contact_worlds(np.ascontiguousarray(positions), np.ascontiguousarray(velocities),
                                  duration, np.ascontiguousarray(act), arena, radius, out)
    return out


def _integrate(positions, velocities, duration, substeps, arena) -> np.ndarray:
    """Contact-free motion: ``c += u dt`` per substep, clamped to the arena (compiled).

    Bit for bit pymunk's arithmetic without contacts
    (:func:`~infogather_env._physics_kernels.integrate`).

    Parameters
    ----------
    positions, velocities : (m, 2) float64
    duration : float
    substeps : int
    arena : (2, 2) float64

    Returns
    -------
    positions : (m, 2) float64
        A new array.
    """
    current = np.array(positions, dtype=np.float64)  # a C-ordered copy
    _kernels().integrate(current, np.ascontiguousarray(velocities), duration / substeps, substeps, arena)
    return current


def _as_positions(values, name) -> np.ndarray:
    """Check that ``values`` is a finite (n, 2) array; return a float64 copy."""
    values = np.array(values, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n_robots, 2), got {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name} must be finite")
    return values

