"""Gymnasium view: one agent commanding every robot, for single-agent algorithms.

Importing ``infogather_env`` registers (once) the ids

| id                         | scenario   | robots | cells | action shape | observation shape |
|----------------------------|------------|--------|-------|--------------|-------------------|
| ``infogather/Indoor-v0``   | indoor     | 5      | 10    | ``(10,)``    | ``(200,)``        |
| ``infogather/Outdoor-v0``  | outdoor    | 5      | 58    | ``(10,)``    | ``(920,)``        |
| ``infogather/Swarm100-v0`` | swarm100   | 100    | 10    | ``(200,)``   | ``(4000,)``       |

(``n_r * (10 + 3 n_w)`` with the presets' binary cells: ``n_r`` times the parallel env's
observation size.)

>>> import gymnasium, infogather_env
>>> env = gymnasium.make("infogather/Indoor-v0", max_cycles=100, n_consensus_rounds=10)

### Actions

``Box(-1, 1, (2 n_r,), float32)``: robot ``i``'s velocity command (fraction of ``max_speed``)
is ``action[2 i : 2 i + 2]``; commands to failed robots are ignored, values outside [-1, 1]
clipped. Wrong shapes, NaN or infinite values, strings, booleans, complex numbers and masked
arrays raise ``ValueError`` before any state changes.

### Observations

``Box(float32)`` of shape ``(n_r * obs_size,)``: robot ``i``'s own observation (the parallel
env's layout, ``observation_layout``) in ``obs[i * obs_size : (i + 1) * obs_size]``. The
robots' observations are used rather than ``state()``, which holds the ground truth that no
robot can see. Slots follow every face's convention (``faces``): a failing robot's slot holds
its real last observation on the step it fails, then zeros (its zero ``sensor_radius`` marks
the empty slot: a live robot's radius is positive), so the shape never changes; the bounds are
the parallel env's finite per-slice bounds (see ``infogather_env.env``), widened to contain 0.

### Rewards

``aggregate="sum"`` (default): the sum of the live robots' rewards (the parallel env's
``reward`` option: ``"utility"`` or ``"entropy_drop"``); ``aggregate="mean"``: their mean.

### Episode end

``truncated`` at ``max_cycles``; ``terminated`` when every robot has failed before that.

### Infos

``entropy_bits`` ``(n_r,)`` and ``utility_bits`` ``(n_r,)`` (0 in an empty slot),
``mean_entropy_bits`` (over the live robots), ``alive`` ``(n_r,)`` bool, and
``centralized_entropy_bits`` when the env is made with ``centralized_reference=True``.

### Arguments

``CentralizedGymEnv(scenario="indoor", max_cycles=200, render_mode=None, aggregate="sum", *,
spec=None, **overrides)``: ``overrides`` are the parallel env's options (``reward``, ``team_reward``,
``failures``, ``centralized_reference``) and Scenario fields; they make the view's
:class:`~infogather_env.spec.EnvSpec`, or ``spec=`` (one world) gives it. ``env.env_spec`` is
it (Gymnasium's ``env.spec`` is the registry's, set by ``gymnasium.make``).

The view is the one-world case of the batched view (``gym_vector.CentralizedVectorEnv``, in
next-step autoreset mode, so that a ``reset()`` after an episode continues the world's
generator as the parallel env's does): world 0 of its arrays.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from . import faces
from .faces import MAX_CYCLES, SCENARIO
from .gym_vector import CentralizedVectorEnv
from .scenarios import Scenario
from .spec import EnvSpec
from .validation import check_actions, check_seed

__all__ = ["CentralizedGymEnv", "GYM_IDS", "register_envs"]

#: Registered ids and their scenario preset.
GYM_IDS = {
    "infogather/Indoor-v0": "indoor",
    "infogather/Outdoor-v0": "outdoor",
    "infogather/Swarm100-v0": "swarm100",
}
AGGREGATES = faces.AGGREGATES


def _world(infos: dict, k: int = 0) -> dict:
    """World ``k`` of the batched view's infos: arrays per robot, Python floats per world."""
    return {key: (val[k].copy() if val.ndim > 1 else float(val[k]))
            for key, val in infos.items() if not key.startswith("_")}


class CentralizedGymEnv(gymnasium.Env):
    """Every robot of one world driven by one Gymnasium agent.

    See the module docstring for the spaces, the reward and the arguments.
    """

    metadata = {"render_modes": list(faces.RENDER_MODES), "render_fps": 4}

    def __init__(
        self,
        scenario: str | Scenario = SCENARIO,
        max_cycles: int = MAX_CYCLES,
        render_mode: str | None = None,
        aggregate: str = "sum",
        *,
        spec: EnvSpec | None = None,
        **overrides: Any,
    ):
        faces.check_aggregate(aggregate)
        self.env_spec = faces.build_spec(spec, scenario=scenario, max_cycles=max_cycles, **overrides)
        if self.env_spec.num_envs != 1:
            raise ValueError(f"num_envs: the Gymnasium view has one world, got {self.env_spec.num_envs}; "
                             "use gymnasium.make_vec, or spec.replace(num_envs=1)")
        self.vector_env = CentralizedVectorEnv(spec=self.env_spec, render_mode=render_mode,
                                               aggregate=aggregate, autoreset_mode="next_step")
        self.render_mode = render_mode
        self.aggregate = aggregate
        self.agents = list(self.env_spec.agents)
        self.observation_space = self.vector_env.single_observation_space
        self.action_space = self.vector_env.single_action_space

    @property
    def scenario(self) -> Scenario:
        """The ``Scenario`` in use (after overrides)."""
        return self.env_spec.scenario

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset the world (seeded like the parallel env) and return the joint observation."""
        seed = check_seed(seed)  # numpy integers too; negative or non-integer: ValueError
        super().reset(seed=seed)
        obs, infos = self.vector_env.reset(seed=seed, options=options)
        return obs[0], _world(infos)

    def step(self, action):
        """Split ``action`` into per-robot commands and step every live robot at once."""
        # the parallel env's rule: finite reals only (no text, bool, complex or masked arrays)
        a = check_actions(action, self.action_space.shape, "action")
        obs, reward, terminated, truncated, infos = self.vector_env.step(a[None])
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), _world(infos)

    def state(self) -> np.ndarray:
        """The world's global state (the parallel env's ``state()``), ``(state_dim,)`` float32."""
        return self.vector_env.vector_env.state()[0]

    def render(self):
        """The world's drawing (``rgb_array``: an (H, W, 3) uint8 array)."""
        frames = self.vector_env.render()
        return None if frames is None else frames[0]

    def close(self) -> None:
        """Close the renderer."""
        self.vector_env.close()


def register_envs() -> None:
    """Register :data:`GYM_IDS` with Gymnasium; ids already registered are left alone."""
    for env_id, preset in GYM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="infogather_env.gym_view:CentralizedGymEnv",
                vector_entry_point="infogather_env.gym_vector:CentralizedVectorEnv",
                kwargs={"scenario": preset},
            )


register_envs()
