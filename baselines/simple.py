"""Non-information baselines: random, static and a boustrophedon (lawnmower) sweep."""

from __future__ import annotations

import numpy as np

from infogather_env.env import observation_layout

__all__ = ["RandomPolicy", "StaticPolicy", "LawnmowerPolicy"]


class RandomPolicy:
    """Uniform random velocity commands in ``[-1, 1]^2``, seeded."""

    def __init__(self, env, seed: int | None = None):
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        """Restart the random stream from the seed."""
        self.rng = np.random.default_rng(self.seed)

    def actions(self, observations: dict) -> dict:
        """Independent uniform actions for every agent in ``observations``."""
        agents = list(observations)
        act = self.rng.uniform(-1.0, 1.0, size=(len(agents), 2)).astype(np.float32)
        return {a: act[k] for k, a in enumerate(agents)}

    def actions_batch(self, observations: np.ndarray) -> np.ndarray:
        """Uniform actions ``(..., 2) float32`` for ``(..., obs_dim)`` observations, one stream."""
        lead = np.shape(observations)[:-1]
        return self.rng.uniform(-1.0, 1.0, size=(*lead, 2)).astype(np.float32)


class StaticPolicy:
    """Every robot stays where it started (``seed`` is unused)."""

    def __init__(self, env, seed: int | None = None):
        pass

    def reset(self) -> None:
        """Stateless: nothing to reset."""

    def actions(self, observations: dict) -> dict:
        """Zero velocity for every agent."""
        return {a: np.zeros(2, dtype=np.float32) for a in observations}

    def actions_batch(self, observations: np.ndarray) -> np.ndarray:
        """Zeros ``(..., 2) float32`` for ``(..., obs_dim)`` observations."""
        return np.zeros((*np.shape(observations)[:-1], 2), dtype=np.float32)


class LawnmowerPolicy:
    """A classical boustrophedon sweep, the non-information baseline.

    The environment's bounding box is cut into one band per robot along its longer axis; each
    robot sweeps its band in lanes one sensor radius apart, back and forth, at full speed,
    whatever it believes. Waypoints are kept per robot in arrays. ``seed`` is unused (the sweep
    is deterministic).
    """

    def __init__(self, env, seed: int | None = None):
        sc = env.unwrapped.scenario
        self.agents = list(env.unwrapped.possible_agents)
        self._index = {a: i for i, a in enumerate(self.agents)}
        self.max_step = sc.max_speed * sc.sample_period
        self._pos = observation_layout(sc.n_cells, sc.n_values)["position"]
        (x0, y0), (x1, y1) = sc.partition.bounds
        n = sc.n_robots
        long_x = (x1 - x0) >= (y1 - y0)
        paths = []
        for i in range(n):
            r = sc.sensor_radii[i]
            if long_x:
                b0, b1 = x0 + (x1 - x0) * i / n, x0 + (x1 - x0) * (i + 1) / n
                lanes = np.arange(b0 + r / 2, b1, r) if b1 - b0 > r else np.array([(b0 + b1) / 2])
                pts = []
                for k, lx in enumerate(lanes):
                    ends = (y0, y1) if k % 2 == 0 else (y1, y0)
                    pts += [(lx, ends[0]), (lx, ends[1])]
            else:
                b0, b1 = y0 + (y1 - y0) * i / n, y0 + (y1 - y0) * (i + 1) / n
                lanes = np.arange(b0 + r / 2, b1, r) if b1 - b0 > r else np.array([(b0 + b1) / 2])
                pts = []
                for k, ly in enumerate(lanes):
                    ends = (x0, x1) if k % 2 == 0 else (x1, x0)
                    pts += [(ends[0], ly), (ends[1], ly)]
            pts = np.array(pts)
            paths.append(np.concatenate([pts, pts[::-1][1:-1]]) if len(pts) > 2 else pts)
        self.n_wp = np.array([len(p) for p in paths])
        self.waypoints = np.zeros((n, self.n_wp.max(), 2))
        for i, p in enumerate(paths):
            self.waypoints[i, : len(p)] = p
        self.reset()

    def reset(self) -> None:
        """Start every robot at its first waypoint."""
        self.target = np.zeros(len(self.n_wp), dtype=np.int64)
        self._batch_target = None

    def _advance(self, target: np.ndarray, robot: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """Actions toward each robot's waypoint; ``target`` (its waypoint index) advanced in place."""
        goal = self.waypoints[robot, target]
        reached = np.linalg.norm(goal - pos, axis=-1) <= 0.5 * self.max_step
        target[:] = np.where(reached, (target + 1) % self.n_wp[robot], target)
        delta = self.waypoints[robot, target] - pos
        return np.clip(delta / max(self.max_step, 1e-12), -1.0, 1.0).astype(np.float32)

    def actions(self, observations: dict) -> dict:
        """Head for the current waypoint at full speed; advance when it is reached."""
        agents = list(observations)
        if not agents:
            return {}
        idx = np.array([self._index[a] for a in agents])
        pos = np.stack([observations[a][self._pos] for a in agents]).astype(np.float64)
        target = self.target[idx]
        act = self._advance(target, idx, pos)
        self.target[idx] = target
        return {a: act[k] for k, a in enumerate(agents)}

    def actions_batch(self, observations: np.ndarray) -> np.ndarray:
        """``(W, n_r, obs_dim)`` -> ``(W, n_r, 2) float32``: every world's robots sweep their bands.

        Each world keeps its own waypoint indices (from the first call after :meth:`reset`), so
        world ``w`` follows the sweep that :meth:`actions` gives a single env.
        """
        obs = np.asarray(observations)
        w, n = obs.shape[0], obs.shape[1]
        if self._batch_target is None or self._batch_target.shape != (w, n):
            self._batch_target = np.zeros((w, n), dtype=np.int64)
        robot = np.broadcast_to(np.arange(n), (w, n))
        pos = obs[..., self._pos].astype(np.float64)
        return self._advance(self._batch_target, robot, pos)
