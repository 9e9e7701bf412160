"""Many worlds at once: :class:`BatchedPhysics`, the robot motion of ``n_worlds`` worlds.

:class:`BatchedPhysics` moves ``n_worlds`` independent worlds of ``n_robots`` robots, positions
``(n_worlds, n_robots, 2)``; worlds never interact. The contact test runs over all worlds in one
compiled call; the contact-free worlds are integrated in one compiled pass; each world with
possible contacts steps its own pymunk space (a :class:`RobotPhysics`, built, kept and rebuilt
by the rule of :mod:`infogather_env.physics`) through all its substeps, each followed by one
compiled projection; with a pool of worker threads the worlds with contacts are split over them
(pymunk's C calls and the kernel release the GIL; each space is stepped by one thread).
World ``k`` of a batch therefore moves exactly (bit for bit) as a batch of one holding
world ``k`` and as a :class:`RobotPhysics` of world ``k`` (tests check both with contacts in many
worlds at once).
One shared space for all worlds (worlds kept apart by shape filters) does not give that:
pymunk solves the contacts one after another in the order its spatial index finds them, and
that order depends on the other worlds' bodies, so results drift apart from the first substeps
with contacts, and the index's pair search over overlapping worlds made it slower besides.

The single-world model, its guarantee and the contact-free rule are those of
:mod:`infogather_env.physics` (which re-exports :class:`BatchedPhysics`).
"""

from __future__ import annotations

import numpy as np

from .physics import RobotPhysics, _contact_worlds, _integrate, _substeps

__all__ = ["BatchedPhysics"]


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
    pool : streams.DrawPool, optional
        Worker threads for the worlds with contacts (default: none, the calling thread).

    Attributes
    ----------
    n_worlds, n_robots, substeps : int
    pool : streams.DrawPool or None
    safety_radius : float
    arena : (2, 2) float64
    """

    def __init__(self, positions, safety_radius, arena, substeps=10, pool=None):
        positions = np.array(positions, dtype=np.float64)
        if positions.ndim != 3 or positions.shape[2] != 2 or not np.all(np.isfinite(positions)):
            raise ValueError(
                f"positions must be finite with shape (n_worlds, n_robots, 2), got {positions.shape}"
            )
        # the single-world checks of safety_radius, arena and substeps, with their messages
        probe = RobotPhysics(np.zeros((0, 2)), safety_radius, arena, substeps)
        self.safety_radius, self.arena, self.substeps = probe.safety_radius, probe.arena, probe.substeps
        self.n_worlds, self.n_robots = positions.shape[:2]
        self.pool = pool
        self._positions = np.clip(positions, self.arena[0], self.arena[1])
        self._removed = np.zeros(positions.shape[:2], dtype=bool)
        self._spaces: list[RobotPhysics | None] = [None] * self.n_worlds
        # a world's pymunk state went stale: a contact-free step moved it since its last contact
        self._stale = np.zeros(self.n_worlds, dtype=bool)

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
        self._stale[worlds] = False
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
        contact = _contact_worlds(self._positions, velocities, duration, act, self.safety_radius,
                                  self.arena)
        moving = act & ~contact[:, None]  # contact-free worlds: all in one pass
        if moving.any():
            self._positions[moving] = _integrate(self._positions[moving], velocities[moving],
                                                 duration, self.substeps, self.arena)
        self._stale |= ~contact & act.any(axis=1)
        worlds = [self._world(k, act[k]) for k in np.flatnonzero(contact)]
        if worlds:
            _substeps(worlds, velocities[contact], duration, self.pool)
            self._positions[contact] = np.stack([w._positions for w in worlds])
        return self._positions.copy()

    def _world(self, k, active) -> RobotPhysics:
        """World ``k``'s pymunk space before a step with contacts, as its own RobotPhysics has it.

        Never built since the reset: built now from the configurations (what a RobotPhysics has
        before its first step), removals replayed; stale: built afresh by ``_prepare``.
        """
        world = self._spaces[k]
        if world is None:
            world = RobotPhysics(self._positions[k], self.safety_radius, self.arena, self.substeps)
            for i in np.flatnonzero(self._removed[k]):
                world.remove(i)
            self._spaces[k] = world
        world._positions = self._positions[k].copy()
        world._stale = bool(self._stale[k])
        world._prepare(active)
        self._stale[k] = False
        return world
