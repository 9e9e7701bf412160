"""The single-agent (centralized) view, batched: a Gymnasium ``VectorEnv`` served by the engine.

``gymnasium.make_vec("infogather/Indoor-v0", num_envs=N)`` returns a ``CentralizedVectorEnv``:
``N`` worlds stepped together by the vector engine (``vector_env.py``), each seen as
``gym_view.CentralizedGymEnv`` sees one world.

| Array        | Shape                          | Meaning                                           |
|--------------|--------------------------------|---------------------------------------------------|
| actions      | ``(N, 2 n_r)``                 | world k, robot i: ``actions[k, 2i:2i+2]``         |
| observations | ``(N, n_r * obs_dim) float32`` | world k, robot i: ``obs[k, i*obs_dim:(i+1)*obs_dim]`` |
| rewards      | ``(N,) float64``               | sum (``aggregate="sum"``) or mean of robots' rewards |
| terminations | ``(N,) bool``                  | every robot failed before ``max_cycles``          |
| truncations  | ``(N,) bool``                  | ``max_cycles`` reached                            |

Slots follow every face's convention (``faces``): a failing robot's slot holds its real last
observation on the step it fails and zeros from the next step until its world resets. Infos are
a dict of arrays with a leading ``N`` (and Gymnasium's ``_key`` masks): ``entropy_bits``
``(N, n_r)`` and ``utility_bits`` ``(N, n_r)`` (0 in an empty slot), ``mean_entropy_bits``
``(N,)`` (over the live robots; NaN when there is none), ``alive`` ``(N, n_r)`` bool and, with
``centralized_reference=True``, ``centralized_entropy_bits`` ``(N,)``.

Construction: ``CentralizedVectorEnv(spec=spec)`` (``num_envs`` is the spec's) or the keywords,
which make the spec (``EnvSpec.make``). ``env.env_spec`` is it (Gymnasium's ``env.spec`` is the
registry's ``gymnasium.envs.registration.EnvSpec``, set by ``make_vec``).

Autoreset (``autoreset_mode``, in ``metadata["autoreset_mode"]``): ``"same_step"`` (default): a
world whose episode ended is reset in the same call; ``infos["final_obs"]`` (an object array, an
observation where ``infos["_final_obs"]``) and ``infos["final_info"]`` keep the ended episode's
last. ``"next_step"`` (``gymnasium.make_vec(id, num_envs=N, autoreset_mode="next_step")``, as
Gymnasium's ``SyncVectorEnv``): the ended episode's last observation is returned as it is, and the
world's next step ignores its action and returns the reset's observation with reward 0. Gymnasium's
``VectorObservationWrapper`` family (``NormalizeObservation``, ``TransformObservation``, ...)
accepts only next-step. ``make_vec``'s ``wrappers=`` and ``vector_kwargs=`` are refused by
Gymnasium for any vector entry point: with ``vectorization_mode="sync"`` they work on a
``SyncVectorEnv`` of single views, one world at a time.

Seeding: ``reset(seed=s)`` seeds world ``k`` with ``s + k``: world ``k`` then follows
``gymnasium.make(id)`` reset with ``s + k``; its ``e``-th automatic reset is seeded with
``s + k + e * N`` (``vector_env.py``).

TorchRL: ``torchrl.envs.GymWrapper(gymnasium.make_vec(id, num_envs=N))`` is a batched TorchRL
env of batch size ``(N,)`` (it reads ``autoreset_mode`` and ``final_obs``, and refuses next-step).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector.utils import batch_space

from . import faces
from .faces import MAX_CYCLES, NUM_ENVS, SCENARIO
from .scenarios import Scenario
from .spec import EnvSpec
from .validation import check_actions, check_seed
from .vector_env import InfoGatherVectorEnv, check_autoreset_mode

__all__ = ["CentralizedVectorEnv", "joint_observation_space"]

# gymnasium >= 1.1 names the autoreset modes with an enum; 1.0 has only the strings
_ENUM = getattr(gymnasium.vector, "AutoresetMode", None)
_MODES = {"same_step": getattr(_ENUM, "SAME_STEP", "same_step"),
          "next_step": getattr(_ENUM, "NEXT_STEP", "next_step")}


def joint_observation_space(spec: EnvSpec) -> gymnasium.spaces.Box:
    """Every robot's observation side by side, ``(n_r * obs_dim,)`` float32, bounds widened to 0."""
    box, n = spec.observation_space, spec.n_robots
    low = np.minimum(np.tile(box.low, n), 0.0).astype(np.float32)
    high = np.maximum(np.tile(box.high, n), 0.0).astype(np.float32)
    return gymnasium.spaces.Box(low, high, dtype=np.float32)


def _view_infos(infos: dict, centralized: bool) -> dict[str, np.ndarray]:
    """The view's infos of the vector env's ``infos``, with Gymnasium's ``_key`` masks (all True)."""
    live = infos["live"]
    n = live.sum(axis=1)
    out = {
        "entropy_bits": infos["entropy_bits"].copy(),
        "mean_entropy_bits": np.where(n > 0, infos["entropy_bits"].sum(axis=1) / np.maximum(n, 1), np.nan),
        "utility_bits": infos["utility_bits"].copy(),
        "alive": infos["alive"].copy(),
    }
    if centralized:
        # the same value in every live robot's slot (0 in an empty one; an entropy is >= 0)
        out["centralized_entropy_bits"] = infos["centralized_entropy_bits"].max(axis=1)
    every = np.ones(len(live), dtype=bool)
    for key in list(out):
        out["_" + key] = every
    return out


class CentralizedVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` worlds of the centralized Gymnasium view (see the module docstring).

    Parameters
    ----------
    num_envs : int
    scenario : str or Scenario
    max_cycles : int
    render_mode : str or None
    aggregate : str
        ``"sum"`` or ``"mean"`` of the live robots' rewards.
    autoreset_mode : str or gymnasium.vector.AutoresetMode
        ``"same_step"`` (default) or ``"next_step"`` (module docstring).
    spec : EnvSpec, optional
        The worlds' definition, in place of ``num_envs``, ``scenario`` and ``**overrides``.
    **overrides
        The parallel env's options (``reward``, ``team_reward``, ``failures``,
        ``centralized_reference``) and Scenario fields.
    """

    metadata = {"render_modes": list(faces.RENDER_MODES), "render_fps": 4,
                "autoreset_mode": _MODES["same_step"]}

    def __init__(self, num_envs: int = NUM_ENVS, scenario: str | Scenario = SCENARIO,
                 max_cycles: int = MAX_CYCLES, render_mode: str | None = None, aggregate: str = "sum",
                 autoreset_mode: Any = _MODES["same_step"], *, spec: EnvSpec | None = None,
                 **overrides: Any):
        self.aggregate = faces.check_aggregate(aggregate)
        mode = check_autoreset_mode(autoreset_mode)
        self.env_spec = spec = faces.build_spec(spec, num_envs=num_envs, scenario=scenario,
                                                 max_cycles=max_cycles, **overrides)
        self.vector_env = InfoGatherVectorEnv(spec=spec, render_mode=render_mode, autoreset_mode=mode)
        self.num_envs = spec.num_envs
        self.render_mode = render_mode
        self.autoreset_mode = _MODES[mode]  # as gymnasium's SyncVectorEnv (TorchRL reads it)
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.n_robots = spec.n_robots
        self.single_observation_space = joint_observation_space(spec)
        self.single_action_space = gymnasium.spaces.Box(-1.0, 1.0, (2 * spec.n_robots,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.centralized_reference = spec.centralized_reference

    @property
    def scenario(self) -> Scenario:
        """The ``Scenario`` in use (after overrides)."""
        return self.env_spec.scenario

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        """Reset every world: world ``k`` with ``seed + k`` (a list must be ``s, s + 1, ...``).

        Returns
        -------
        obs : (num_envs, n_robots * obs_dim) float32
        infos : dict of arrays with a leading num_envs
        """
        if isinstance(seed, (list, tuple)) or (isinstance(seed, np.ndarray) and seed.ndim > 0):
            seeds = [check_seed(s, f"seed[{k}]") for k, s in enumerate(list(seed))]
            if len(seeds) != self.num_envs or None in seeds or any(
                    s != seeds[0] + k for k, s in enumerate(seeds)):
                raise ValueError(
                    f"seed: a list must hold {self.num_envs} consecutive seeds s, s + 1, ... "
                    f"(world k is seeded with s + k), got {seed!r}")
            seed = seeds[0]
        seed = check_seed(seed)  # None or any integer >= 0, as the single view
        if seed is not None:
            self._np_random, self._np_random_seed = gymnasium.utils.seeding.np_random(seed)
        obs, infos = self.vector_env.reset(seed=seed, options=options)
        return obs.reshape(self.num_envs, -1), _view_infos(infos, self.centralized_reference)

    def step(self, actions):
        """Step every world with ``actions`` ``(num_envs, 2 n_robots)``; ended worlds reset."""
        # the single view's rule: finite reals only (no text, bool, complex or masked arrays)
        a = check_actions(actions, self.action_space.shape, "actions")
        obs, rewards, terms, truncs, infos = self.vector_env.step(
            a.reshape(self.num_envs, self.n_robots, 2))
        truncated = truncs.any(axis=1)
        final = infos.get("final_info")
        if self.vector_env.autoreset_mode == "same_step":
            ended = infos["_final"]
        else:  # a world reset in this step has every robot alive again, and no truncation
            ended = truncated | ~infos["alive"].any(axis=1)
        live = infos["live"] if final is None else np.where(ended[:, None], final["live"], infos["live"])
        reward = faces.aggregate_rewards(rewards, live, self.aggregate)
        out_infos = _view_infos(infos, self.centralized_reference)
        if final is not None:
            out_infos.update(self._finals(infos, ended))
        return obs.reshape(self.num_envs, -1), reward, ended & ~truncated, truncated, out_infos

    def _finals(self, infos: dict, ended: np.ndarray) -> dict:
        """Gymnasium's ``final_obs`` / ``final_info`` (and masks) of the worlds reset in this step."""
        final_obs = np.full(self.num_envs, None, dtype=object)
        for k in np.flatnonzero(ended):
            final_obs[k] = infos["final_observation"][k].reshape(-1).astype(np.float32)
        fin = _view_infos(infos["final_info"], self.centralized_reference)
        final_info = {key: val for key, val in fin.items() if not key.startswith("_")}
        for key in list(final_info):
            final_info["_" + key] = ended.copy()
        return {"final_obs": final_obs, "_final_obs": ended.copy(), "final_info": final_info,
                "_final_info": ended.copy()}

    def render(self):
        """Every world's frame (``rgb_array``: a tuple of (H, W, 3) uint8 arrays)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; nothing drawn")
            return None
        return tuple(self.vector_env.render(world=k) for k in range(self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:
        """Close the renderer's window, if any."""
        if getattr(self, "vector_env", None) is not None:  # None if __init__ raised
            self.vector_env.close()
