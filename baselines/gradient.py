"""The paper's controller: gradient ascent on each robot's own utility (Corollary 1, eq. 13)."""

from __future__ import annotations

import numpy as np

from infogather_env.env import observation_layout

__all__ = ["GradientPolicy"]

LN2 = float(np.log(2.0))


class GradientPolicy:
    """``u[i] = gamma * dU[i]/dc[i]`` (eq. 13), clipped to ``U = [-max_speed, max_speed]^2``.

    Each robot uses only its own observation: the gradient of its own approximate mutual
    information at its current configuration (eq. 12, from its own samples and its consensus
    ``p̌[i]``). The gain ``gamma`` applies to the gradient in nats per metre, the paper's natural
    logarithm; the observation carries it in bits per metre.

    Parameters
    ----------
    env : InfoGatherEnv or a wrapper of it
    seed : int, optional
        Unused (the controller is deterministic); every baseline takes ``(env, seed=None)``.
    gain : float, optional
        Overrides the scenario's ``control_gain``.
    """

    def __init__(self, env, seed: int | None = None, *, gain: float | None = None):
        sc = env.unwrapped.scenario
        self.gain = sc.control_gain if gain is None else float(gain)
        self.max_speed = sc.max_speed
        self._grad = observation_layout(sc.n_cells, sc.n_values)["utility_gradient"]

    def reset(self) -> None:
        """Stateless: nothing to reset."""

    def actions(self, observations: dict) -> dict:
        """Map ``{agent: obs}`` to ``{agent: action}`` (fractions of ``max_speed``)."""
        if not observations:
            return {}
        agents = list(observations)
        act = self.actions_batch(np.stack([observations[a] for a in agents]))
        return {a: act[k] for k, a in enumerate(agents)}

    def actions_batch(self, observations: np.ndarray) -> np.ndarray:
        """``(..., obs_dim)`` observations (e.g. ``(W, n_r, obs_dim)``) -> ``(..., 2) float32`` actions."""
        # eq. (13): u = gamma dU/dc, the gradient carried in bits per metre
        grads = np.asarray(observations)[..., self._grad].astype(np.float64) * LN2
        return np.clip(self.gain * grads / self.max_speed, -1.0, 1.0).astype(np.float32)
