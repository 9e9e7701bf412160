"""Robot motion: integrator dynamics with a safety radius, in a pymunk space.

Model
-----
Each robot is a velocity-controlled point with the paper's integrator dynamics
(Julian et al. 2012, eq. 8)::

    dc[i]/dt = u[i]

The velocity command ``u[i]`` is held for one sample period ``duration`` (the
paper's ``Ts``) and integrated in ``substeps`` equal substeps of length ``dt``.
Every substep:

1. the commanded velocities are written into the pymunk bodies (batched API);
2. ``space.step(dt)`` integrates ``c += u dt`` (pymunk is the integrator)
   and detects and solves the contacts between the robots' circles (pymunk is
   the collision engine); its penetration bias pushes touching circles apart
   in the next substep, while the velocities its impulses leave behind are
   replaced by the next commands, as for any velocity-controlled robot;
3. positions are clamped to the arena box, and an exact projection pass pushes
   apart every pair of active robots still closer than the safety radius:
   Jacobi sweeps over pairs, vectorised in numpy, each robot of a pair taking
   half the overlap along the line between them (so robots slide along each
   other), over-relaxed after the first sweep for clusters, each sweep
   followed by a re-clamp to the arena;
4. should the projection not converge within its budget (a jammed crowd), the
   robots still in violation go back to where they were at the start of the
   substep, which was feasible; the guarantee never depends on convergence.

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
:class:`BatchedPhysics` moves ``n_worlds`` independent worlds of ``n_robots`` robots, positions
``(n_worlds, n_robots, 2)``; worlds never interact. A world in which no two active robots can
come within the safety radius during the step (each pair's closest approach on its straight
relative path, or, for a robot stopped by a wall, the start distance less ``|u[i]| T + |u[j]| T``,
stays above the radius) has no contact in the step: its robots are integrated ``c += u dt`` per
substep and clamped to the arena, in one numpy pass over all such worlds, which is bit for bit
what pymunk computes without contacts (a test checks it). Only the other worlds step a pymunk
space, each its own :class:`RobotPhysics`, so their contacts are solved as in a single world.
A world's space lives while its steps have possible contacts and is built afresh from the
current positions when contacts resume after a contact-free step (pymunk's contact cache has
emptied by then when ``substeps >= 3``). World ``k`` of a batch therefore moves exactly as a
batch of one holding world ``k``.
"""

from __future__ import annotations

import numpy as np
import pymunk
import pymunk.batch

__all__ = ["RobotPhysics", "BatchedPhysics"]

_GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))
_TOLERANCE = 1e-10  # a pair closer than radius - _TOLERANCE is a violation
_PUSH_MARGIN = 1e-7  # relative: pairs are pushed to radius * (1 + _PUSH_MARGIN)
_SWEEPS = 20  # projection sweeps per candidate list
_OVER_RELAXATION = 1.7  # after the first sweep: clusters converge in a few sweeps
_CANDIDATE_LISTS = 2  # candidate pair lists rebuilt before reverting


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
        The simulation space (bodies of active robots only).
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

        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        self.space.damping = 1.0  # velocities are kept, not decayed
        self.space.iterations = 20  # contact solver iterations (pymunk default 10)
        if safety_radius > 0.0:
            self.space.collision_slop = 1e-3 * safety_radius

        radius = 0.5 * safety_radius
        moment = pymunk.moment_for_circle(1.0, 0.0, max(radius, 1e-3))
        self.bodies = []
        self._shapes = []
        for _ in range(self.n_robots):
            body = pymunk.Body(1.0, moment, body_type=pymunk.Body.DYNAMIC)
            self.bodies.append(body)
            if safety_radius > 0.0:
                shape = pymunk.Circle(body, radius)
                shape.friction = 0.0
                shape.elasticity = 0.0
                self._shapes.append(shape)
            else:
                self._shapes.append(None)
        self._id_to_index = {body.id: i for i, body in enumerate(self.bodies)}

        self._positions = np.clip(positions, arena[0], arena[1])
        self._removed = np.zeros(self.n_robots, dtype=bool)  # left the world for good
        self._in_space = np.zeros(self.n_robots, dtype=bool)
        self._order = np.zeros(0, dtype=np.intp)  # robot index of each native body record
        self._get_buffer = pymunk.batch.Buffer()
        self._set_buffer = pymunk.batch.Buffer()
        for i, body in enumerate(self.bodies):
            body.position = tuple(self._positions[i])
        self._sync_membership(np.ones(self.n_robots, dtype=bool))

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
        _substeps([self], velocities[None], duration)
        return self._positions.copy()

    def _advance(self, velocities, dt) -> np.ndarray:
        """One pymunk substep: ``(n_robots, 2)`` positions, robots in the space moved and clamped."""
        command = np.ascontiguousarray(velocities[self._order]).ravel()
        self._set_bodies(pymunk.batch.BodyFields.VELOCITY, command)
        self.space.step(dt)  # eq. (8): c += u dt, with pymunk contacts
        moved = self._positions.copy()
        moved[self._order] = np.clip(self._get_positions(), self.arena[0], self.arena[1])
        return moved

    def _settle(self, positions) -> None:
        """Write the substep's final positions ``(n_robots, 2)`` into the bodies."""
        self._positions = positions
        self._set_bodies(
            pymunk.batch.BodyFields.POSITION, np.ascontiguousarray(positions[self._order]).ravel()
        )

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
        buffer = self._get_buffer.float_buf()
        return np.frombuffer(buffer, dtype=np.float64).reshape(-1, 2).copy()

    def _set_bodies(self, field, values) -> None:
        """Write one vector field of every body in the space, values (2 m,) natively."""
        self._set_buffer.set_float_buf(values)
        pymunk.batch.set_space_bodies(self.space, field, self._set_buffer)


def _substeps(worlds, velocities, duration) -> None:
    """Integrate the pymunk worlds together, substep by substep (their spaces already synced).

    Parameters
    ----------
    worlds : list of RobotPhysics
        Same safety radius, arena and substeps.
    velocities : (len(worlds), n_robots, 2) float64
    duration : float
        ``> 0``.
    """
    first = worlds[0]
    dt = duration / first.substeps
    current = np.stack([w._positions for w in worlds])
    member = np.stack([w._in_space for w in worlds])
    for _ in range(first.substeps):
        moved = np.stack([w._advance(v, dt) for w, v in zip(worlds, velocities)])
        if first.safety_radius > 0.0:
            moved = _enforce_radius(moved, current, member, first.safety_radius, first.arena)
        for w, m in zip(worlds, moved):
            w._settle(m.copy())
        current = moved


def _as_positions(values, name) -> np.ndarray:
    """Check that ``values`` is a finite (n, 2) array; return a float64 copy."""
    values = np.array(values, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n_robots, 2), got {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name} must be finite")
    return values


def _pair_directions(delta, dist, i, j, n):
    """Return unit vectors from robot j to robot i: (n_pairs, 2) float64.

    Coincident robots get a deterministic direction from their indices in their world
    (antisymmetric in i and j, so the two pushes stay opposite).
    """
    tiny = dist <= 1e-300
    safe = np.where(tiny, 1.0, dist)
    unit = delta / safe[:, None]
    if np.any(tiny):
        lo, hi = np.minimum(i[tiny], j[tiny]), np.maximum(i[tiny], j[tiny])
        angle = _GOLDEN_ANGLE * (lo * n + hi)
        sign = np.where(i[tiny] < j[tiny], 1.0, -1.0)
        unit[tiny] = sign[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return unit


def _square_distances(points, pair):
    """Squared distances within each world, ``inf`` off ``pair``: (n_worlds, n, n) float64."""
    dx = points[:, :, None, 0] - points[:, None, :, 0]
    dy = points[:, :, None, 1] - points[:, None, :, 1]
    dx *= dx
    dy *= dy
    dx += dy
    dx[~pair] = np.inf
    return dx


def _pairs_below(square_distances, threshold):
    """Return the pairs ``i < j`` of a world closer than ``threshold``: three (n_pairs,) intp."""
    w, i, j = np.nonzero(square_distances < threshold * threshold)
    upper = i < j
    return w[upper], i[upper], j[upper]


def _enforce_radius(points, previous, member, radius, arena):
    """Project ``points`` so that no two members of a world are closer than ``radius``.

    Every world is projected on its own (pairs never cross worlds); a world's result does not
    depend on the others': a world without violations is left as it is by every pass.

    Parameters
    ----------
    points : (n_worlds, n, 2) float64
        Positions after the pymunk substep, already clamped to the arena.
    previous : (n_worlds, n, 2) float64
        Positions at the start of the substep (feasible by induction); robots
        the projection cannot place return there.
    member : (n_worlds, n) bool
        Robots taking part (in the space); the others neither move nor block.
    radius : float
        Safety radius, ``> 0``.
    arena : (2, 2) float64

    Returns
    -------
    points : (n_worlds, n, 2) float64
        A new array.
    """
    n_worlds, n, _ = points.shape
    points = points.copy()
    if n < 2:
        return points
    pair = member[:, :, None] & member[:, None, :] & ~np.eye(n, dtype=bool)
    limit = radius - _TOLERANCE  # closer than this is a violation
    push_to = radius * (1.0 + _PUSH_MARGIN)
    for _ in range(_CANDIDATE_LISTS):
        square = _square_distances(points, pair)
        if square.min() >= limit * limit:
            return points
        # candidate pairs: every pair this projection may bring into contact
        cw, ci, cj = _pairs_below(square, 2.0 * radius)
        for sweep in range(_SWEEPS):
            delta = points[cw, ci] - points[cw, cj]
            dist = np.sqrt(np.einsum("pk,pk->p", delta, delta))
            hit = dist < limit
            if not np.any(hit):
                break
            hi, hj = ci[hit], cj[hit]
            unit = _pair_directions(delta[hit], dist[hit], hi, hj, n)
            # each robot takes half the overlap (first sweep: exactly, so an
            # isolated pair ends at the radius), then over-relaxed
            factor = 0.5 if sweep == 0 else 0.5 * _OVER_RELAXATION
            push = unit * (factor * (push_to - dist[hit]))[:, None]
            fi, fj = cw[hit] * n + hi, cw[hit] * n + hj
            shift = np.empty((n_worlds * n, 2))
            for k in range(2):
                shift[:, k] = np.bincount(fi, push[:, k], n_worlds * n) - np.bincount(
                    fj, push[:, k], n_worlds * n
                )
            np.clip(points + shift.reshape(n_worlds, n, 2), arena[0], arena[1], out=points)
    # fallback: robots still in a violating pair that was feasible go back
    was_close = _square_distances(previous, pair) < limit * limit
    while True:
        bw, bi, bj = _pairs_below(_square_distances(points, pair), limit)
        keep = ~was_close[bw, bi, bj]
        if not np.any(keep):
            return points
        back = np.zeros((n_worlds, n), dtype=bool)
        back[bw[keep], bi[keep]] = True
        back[bw[keep], bj[keep]] = True
        points[back] = previous[back]


_CONTACT_MARGIN = 1e-6  # relative: a pair that may come this close to the radius uses pymunk


class BatchedPhysics:
    """Integrator dynamics (eq. 8) with a safety radius for ``n_worlds`` independent worlds.

    See the module docstring ("Many worlds at once"): contact-free worlds are integrated in one
    numpy pass, worlds with possible contacts in their own pymunk space.

    Parameters
    ----------
    positions : (n_worlds, n_robots, 2) float64
        Initial configurations; clamped to the arena.
    safety_radius : float
    arena : ((float, float), (float, float))
    substeps : int

    Attributes
    ----------
    n_worlds, n_robots, substeps : int
    safety_radius : float
    arena : (2, 2) float64
    """

    def __init__(self, positions, safety_radius, arena, substeps=10):
        positions = np.array(positions, dtype=np.float64)
        if positions.ndim != 3 or positions.shape[2] != 2 or not np.all(np.isfinite(positions)):
            raise ValueError(
                f"positions must be finite with shape (n_worlds, n_robots, 2), got {positions.shape}"
            )
        # the single-world checks of safety_radius, arena and substeps, with their messages
        probe = RobotPhysics(np.zeros((0, 2)), safety_radius, arena, substeps)
        self.safety_radius, self.arena, self.substeps = probe.safety_radius, probe.arena, probe.substeps
        self.n_worlds, self.n_robots = positions.shape[:2]
        self._positions = np.clip(positions, self.arena[0], self.arena[1])
        self._removed = np.zeros(positions.shape[:2], dtype=bool)
        self._spaces: list[RobotPhysics | None] = [None] * self.n_worlds

    @property
    def positions(self) -> np.ndarray:
        """Configurations, a fresh ``(n_worlds, n_robots, 2)`` float64 array."""
        return self._positions.copy()

    @property
    def removed(self) -> np.ndarray:
        """Robots taken out for good, a fresh ``(n_worlds, n_robots)`` bool array."""
        return self._removed.copy()

    def reset_worlds(self, worlds, positions) -> None:
        """Start ``worlds`` afresh: new configurations, every robot back, no pymunk state.

        Parameters
        ----------
        worlds : (n_worlds,) bool
        positions : (n_robots, 2) or (count, n_robots, 2) float64
            Clamped to the arena.
        """
        worlds = np.asarray(worlds, dtype=bool)
        self._positions[worlds] = np.clip(positions, self.arena[0], self.arena[1])
        self._removed[worlds] = False
        for k in np.flatnonzero(worlds):
            self._spaces[k] = None

    def remove(self, robots) -> None:
        """Take robots out of their worlds for good (failures).

        Parameters
        ----------
        robots : (n_worlds, n_robots) bool
        """
        robots = np.asarray(robots, dtype=bool)
        self._removed |= robots
        for k, i in zip(*np.nonzero(robots)):
            if self._spaces[k] is not None:
                self._spaces[k].remove(i)

    def step(self, velocities, duration, active=None) -> np.ndarray:
        """Hold ``velocities`` for ``duration`` seconds and integrate every world.

        Parameters
        ----------
        velocities : (n_worlds, n_robots, 2) float64
            Commands in m/s; rows of inactive robots are ignored.
        duration : float
        active : (n_worlds, n_robots) bool, optional
            Robots taking part (default: all not removed); the others stay and block nobody.

        Returns
        -------
        positions : (n_worlds, n_robots, 2) float64
            A fresh array.
        """
        shape = (self.n_worlds, self.n_robots)
        velocities = np.asarray(velocities, dtype=np.float64)
        if velocities.shape != (*shape, 2) or not np.all(np.isfinite(velocities)):
            raise ValueError(
                f"velocities must be finite with shape {(*shape, 2)}, got {velocities.shape}"
            )
        duration = float(duration)
        if not np.isfinite(duration) or duration < 0.0:
            raise ValueError(f"duration must be finite and >= 0, got {duration}")
        act = np.ones(shape, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        if act.shape != shape:
            raise ValueError(f"active must have shape {shape}, got {act.shape}")
        act = act & ~self._removed
        if duration == 0.0:
            return self._positions.copy()
        contact = self._contact_worlds(velocities, duration, act)
        # contact-free worlds: c += u dt per substep, clamped to the arena (pymunk's arithmetic)
        moving = act & ~contact[:, None]
        if moving.any():
            dt = duration / self.substeps
            current = self._positions[moving]
            step = velocities[moving] * dt
            for _ in range(self.substeps):
                np.clip(current + step, self.arena[0], self.arena[1], out=current)
            self._positions[moving] = current
        for k in np.flatnonzero(~contact):
            self._spaces[k] = None
        worlds = []
        for k in np.flatnonzero(contact):  # only worlds with possible contacts
            if self._spaces[k] is None:
                world = RobotPhysics(self._positions[k], self.safety_radius, self.arena, self.substeps)
                for i in np.flatnonzero(self._removed[k]):
                    world.remove(i)
                self._spaces[k] = world
            self._spaces[k]._sync_membership(act[k])
            worlds.append(self._spaces[k])
        if worlds:
            _substeps(worlds, velocities[contact], duration)  # one projection for all of them
            self._positions[contact] = np.stack([w._positions for w in worlds])
        return self._positions.copy()

    def _contact_worlds(self, velocities, duration, act) -> np.ndarray:
        """``(n_worlds,) bool``: worlds where two active robots may come within the radius.

        Without contacts a robot that stays clear of the arena's walls moves on a straight
        segment, so a pair's closest approach is the distance from the origin to the segment
        ``d0 + t (u[i] - u[j])``, ``0 <= t <= T``; a robot clamped by a wall moves less than
        ``|u| T``, which bounds the approach of its pairs.
        """
        if self.safety_radius == 0.0 or self.n_robots < 2:
            return np.zeros(self.n_worlds, dtype=bool)
        pos = self._positions
        end = pos + velocities * duration
        free = np.all((end >= self.arena[0]) & (end <= self.arena[1]), axis=-1)  # (W, n)
        d0 = pos[:, :, None, :] - pos[:, None, :, :]
        rel = velocities[:, :, None, :] - velocities[:, None, :, :]
        vv = np.einsum("wijk,wijk->wij", rel, rel)
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.clip(-np.einsum("wijk,wijk->wij", d0, rel) / vv, 0.0, duration)
        t = np.where(vv > 0, t, 0.0)
        closest = d0 + rel * t[..., None]
        segment = np.sqrt(np.einsum("wijk,wijk->wij", closest, closest))
        reach = np.sqrt(np.einsum("wik,wik->wi", velocities, velocities)) * duration
        bound = np.sqrt(np.einsum("wijk,wijk->wij", d0, d0)) - reach[:, :, None] - reach[:, None, :]
        approach = np.where(free[:, :, None] & free[:, None, :], segment, bound)
        pair = act[:, :, None] & act[:, None, :] & ~np.eye(self.n_robots, dtype=bool)
        close = approach < self.safety_radius * (1.0 + _CONTACT_MARGIN)
        return np.any(close & pair, axis=(1, 2))
