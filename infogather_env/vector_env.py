"""Many worlds in one array program: ``InfoGatherVectorEnv`` (``infogather_v0.vector_env``).

``num_envs`` independent worlds of the same scenario step together through the batched engine
(``engine.py``); every array has a leading ``(num_envs, n_robots)`` shape.

| Call                  | Returns                                                              |
|-----------------------|----------------------------------------------------------------------|
| `reset(seed=None)`    | `obs (num_envs, n_robots, obs_dim) float32`, `infos`                 |
| `step(actions)`       | `obs`, `rewards`, `terminations`, `truncations` `(num_envs, n_robots)`, `infos` |
| `state()`             | `(num_envs, state_dim) float32`, each world's global state           |
| `render(world=0)`     | the chosen world's frame (``render_mode="rgb_array"``: `(H, W, 3) uint8`) |

Observations, actions, rewards and the global state have the single environment's layout and
meaning (``env.py``: ``observation_layout``); ``actions`` are ``(num_envs, n_robots, 2)``
fractions of ``max_speed``, clipped to [-1, 1]; as in the single env, any real (integer or
float) array-like is accepted, and NaN, infinite or wrongly shaped actions, strings, booleans,
complex numbers and masked arrays raise ``ValueError`` before any state changes.

Seeding: ``reset(seed=s)`` (``None`` or any integer ``>= 0``, as the single env) seeds world
``k`` with ``s + k``; world ``k`` then follows exactly
the trajectory of ``parallel_env(...)`` reset with seed ``s + k`` under the same actions. Its
``e``-th automatic reset (``e = 1, 2, ...``) seeds it with ``s + k + e * num_envs``, so the
episodes of all worlds together use the seeds ``s, s + 1, s + 2, ...`` once each.
``reset()`` without a seed (and every automatic reset after it) keeps each world's generator
going, as the single environment's ``reset()`` does.

Failed robots (``failures=``): a robot's slot is masked from the step after it failed until its
world resets: observation all zeros, reward 0, termination ``True`` (on the failing step it gets
its real last observation and reward, with termination ``True``, as in the single env), infos 0.
``infos["active"]`` marks the robots alive in the returned observations.

Autoreset (``autoreset_mode``, Gymnasium's two modes). ``"same_step"`` (default;
stable-baselines3's convention): a world whose episode ended in this step (truncated at
``max_cycles``, or every robot failed) is reset in the same call; the returned observation and
infos are the new episode's first, and the ended episode's last are kept in
``infos["final_observation"]`` ``(num_envs, n_robots, obs_dim)``, ``infos["final_info"]`` (a
dict of arrays like ``infos``) and ``infos["final_state"]`` ``(num_envs, state_dim)`` (the ended
episode's last ``state()``, for centralized critics), valid where ``infos["_final"]``
``(num_envs,)`` is ``True``. ``"next_step"`` (Gymnasium's ``SyncVectorEnv`` default): the step
that ends an episode returns its last observation and infos as they are (no ``final_*`` keys);
the world's next ``step`` ignores its actions and starts the new episode: the reset's
observation and infos, rewards 0, terminations and truncations ``False``. Both modes draw the
same random numbers and seeds, so their episodes are the same; next-step computes one discarded
step of each ended world.

Spaces: ``single_observation_space`` and ``single_action_space`` are one agent's (the single
env's); ``observation_space`` ``(num_envs, n_robots, obs_dim)`` and ``action_space``
``(num_envs, n_robots, 2)`` are the batched ones.

Infos (arrays with a leading ``(num_envs, n_robots)``): ``entropy_bits``, ``utility_bits``,
``n_neighbors`` (int64), ``beta``, ``position`` (``(..., 2)``), ``active`` (bool), ``released``
(bool), and ``centralized_entropy_bits`` with ``centralized_reference=True``.

Every Scenario option works as in the single env: the release schedule (``release_interval``:
robots not yet released are live slots with reward 0, ``beta = 0`` and
``infos["released"] = False``), ``resample_sensors`` (each world's sensors drawn anew from its
own generator at every reset) and the ``sampled_estimator`` alternatives.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from . import engine
from ._blas import check_threads, kernel_threads, single_threaded
from .env import InfoGatherEnv
from .scenarios import Scenario
from .spec import _check_memory
from .validation import check_actions, check_int, check_seed

__all__ = ["InfoGatherVectorEnv"]


class InfoGatherVectorEnv:
    """``num_envs`` worlds of one scenario, stepped together (see the module docstring).

    Parameters
    ----------
    num_envs : int
        Number of worlds, ``>= 1``.
    scenario : str or Scenario
    max_cycles : int
    render_mode : str or None
        ``"rgb_array"``, ``"human"`` or None.
    reward : str
        ``"utility"`` or ``"entropy_drop"``.
    team_reward, centralized_reference : bool
    failures : dict of str -> int, optional
        ``{"robot_2": 5}``: robot_2 fails at step 5 in every world.
    autoreset_mode : str or gymnasium.vector.AutoresetMode
        ``"same_step"`` (default) or ``"next_step"`` (module docstring); Gymnasium's
        ``AutoresetMode.SAME_STEP`` / ``NEXT_STEP`` and their values are accepted.
    threads : int, optional
        Numba threads of the compiled kernels inside ``reset`` and ``step`` (default: every
        thread numba has, ``NUMBA_NUM_THREADS`` honoured); the results do not depend on it.
    **scenario_overrides
        Any Scenario field.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 4, "autoreset_mode": "same_step"}

    def __init__(
        self,
        num_envs: int,
        scenario: str | Scenario = "indoor",
        max_cycles: int = 200,
        render_mode: str | None = None,
        reward: str = "utility",
        team_reward: bool = False,
        centralized_reference: bool = False,
        failures: dict[str, int] | None = None,
        autoreset_mode: Any = "same_step",
        threads: int | None = None,
        **scenario_overrides: Any,
    ):
        num_envs = check_int(num_envs, "num_envs", 1)
        self.autoreset_mode = check_autoreset_mode(autoreset_mode)
        # per instance: the class's dict stays the default's
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.threads = check_threads(threads)
        # the single environment checks every option and builds the spaces: one source of truth
        single = InfoGatherEnv(
            scenario=scenario, max_cycles=max_cycles, render_mode=render_mode, reward=reward,
            team_reward=team_reward, centralized_reference=centralized_reference,
            failures=failures, **scenario_overrides,
        )
        sc = single.scenario
        _check_memory(sc, num_envs)  # every world, before anything is allocated
        self.num_envs = num_envs
        self.scenario = sc
        self.max_cycles = single.max_cycles
        self.render_mode = render_mode
        self.possible_agents = list(single.possible_agents)
        fail_step = np.zeros(sc.n_robots, dtype=np.int64)
        for i, k in single.failures.items():
            fail_step[i] = k
        self.config = engine.EngineConfig(
            scenario=sc,
            n_worlds=self.num_envs,
            max_cycles=self.max_cycles,
            reward=single.reward_mode,
            team_reward=single.team_reward,
            centralized_reference=single.centralized_reference,
            fail_step=fail_step,
        )
        self.layout = self.config.layout
        self._utility_max = single.observation_space(self.possible_agents[0]).high[self.layout["utility"]][0]
        agent = self.possible_agents[0]
        self.single_observation_space = single.observation_space(agent)
        self.single_action_space = single.action_space(agent)
        self.single_state_space = single.state_space
        self.observation_space = _batched_box(self.single_observation_space, (self.num_envs, sc.n_robots))
        self.action_space = _batched_box(self.single_action_space, (self.num_envs, sc.n_robots))
        self._state: engine.EngineState | None = None
        self._next_seed: np.ndarray | None = None  # per world, or None: keep the generators
        self._restarting = np.zeros(self.num_envs, dtype=bool)  # next-step: reset in the next step
        self._renderer = None

    # ------------------------------------------------------------------ reset / step
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start every world: world ``k`` seeded with ``seed + k`` (module docstring).

        Returns
        -------
        obs : (num_envs, n_robots, obs_dim) float32
        infos : dict of arrays with a leading (num_envs, n_robots)
        """
        seed = check_seed(seed)  # the single env's rule: None or any integer >= 0
        with single_threaded(), kernel_threads(self.threads):
            if self._state is None:
                self._state = engine.make_state(self.config)
            every = np.ones(self.num_envs, dtype=bool)
            if seed is None:
                self._next_seed = None
                seeds = None
            else:
                # Python ints (object array): s + k + e * num_envs never overflows
                seeds = seed + np.arange(self.num_envs, dtype=object)
                self._next_seed = seeds + self.num_envs
            engine.reset_worlds(self.config, self._state, every, seeds)
            self._restarting[:] = False
            live = self._state.active.copy()
            return self._observations(live), self._infos(live)

    def _validate_actions(self, actions) -> np.ndarray:
        # the single env's rule: real numbers only (no bool, complex, text, mask), finite
        return check_actions(actions, (self.num_envs, len(self.possible_agents), 2))

    def step(self, actions):
        """Step every world; worlds whose episode ended are reset in the same call.

        Parameters
        ----------
        actions : (num_envs, n_robots, 2) array
            Velocity commands as fractions of ``max_speed`` (clipped to [-1, 1]).

        Returns
        -------
        obs : (num_envs, n_robots, obs_dim) float32
        rewards : (num_envs, n_robots) float64
        terminations, truncations : (num_envs, n_robots) bool
        infos : dict of arrays (module docstring); in same-step mode with ``final_observation``,
            ``final_info``, ``final_state`` and ``_final`` for the worlds that were reset.
        """
        if self._state is None:
            raise RuntimeError("step() called before reset()")
        u = self._validate_actions(actions)  # raises before any state changes
        with single_threaded(), kernel_threads(self.threads):
            return self._step(u)

    def _step(self, u: np.ndarray):
        state = self._state
        restarting = self._restarting  # next-step: worlds that ended in the last step
        dead_before = ~state.active
        state, out = self._engine_step(u, restarting)
        live = out.live
        obs = self._observations(live)
        infos = self._infos(live)
        rewards = out.rewards
        terminations = out.terminated | dead_before
        truncations = live & out.truncated[:, None]
        ended = (out.truncated | ~state.active.any(axis=1)) & ~restarting
        if self.autoreset_mode == "next_step":
            if restarting.any():  # the new episodes' first observations, rewards 0, no ends
                self._reset_ended(restarting, obs, infos)
                for flags in (rewards, terminations, truncations):
                    flags[restarting] = 0
            self._restarting = ended
        else:
            infos["_final"] = ended
        if self.autoreset_mode == "same_step" and ended.any():
            infos["final_observation"] = np.where(ended[:, None, None], obs, 0.0).astype(np.float32)
            infos["final_info"] = {
                key: np.where(ended.reshape(-1, *([1] * (val.ndim - 1))), val, np.zeros_like(val))
                for key, val in infos.items() if key != "_final"
            }
            infos["final_state"] = np.where(ended[:, None], self.state(), 0.0).astype(np.float32)
            self._reset_ended(ended, obs, infos)
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def _engine_step(self, u: np.ndarray, sitting_out: np.ndarray):
        """``engine.step`` of every world; the worlds ``sitting_out`` step with a stand-in generator.

        Their step is discarded (they are reset after it), and their own generators stay where
        the ended episode left them: the reset draws what a same-step reset would.
        """
        rngs = self._state.rngs
        own = {k: rngs[k] for k in np.flatnonzero(sitting_out)}
        for k in own:
            rngs[k] = np.random.default_rng(0)
        try:
            return engine.step(self.config, self._state, u)
        finally:
            for k, rng in own.items():
                rngs[k] = rng

    def _reset_ended(self, worlds: np.ndarray, obs: np.ndarray, infos: dict) -> None:
        """Automatic reset of ``worlds`` ``(num_envs,) bool`` with their next seeds (module docstring).

        Their rows of ``obs`` and of every array in ``infos`` become the new episode's first.
        """
        seeds = None
        if self._next_seed is not None:
            seeds = self._next_seed[worlds]
            self._next_seed = np.where(worlds, self._next_seed + self.num_envs, self._next_seed)
        engine.reset_worlds(self.config, self._state, worlds, seeds)
        fresh = self._state.active.copy()
        obs[worlds] = self._observations(fresh)[worlds]
        for key, val in self._infos(fresh).items():
            infos[key][worlds] = val[worlds]

    # ------------------------------------------------------------------ outputs
    def _observations(self, mask: np.ndarray) -> np.ndarray:
        obs = engine.observations(self.config, self._state)
        # U(c_k) is a mutual information: clip the rounding outside [0, U_max], as the single env
        u = obs[..., self.layout["utility"]]
        np.clip(u, 0.0, self._utility_max, out=u)
        obs[~mask] = 0.0
        return obs

    def _infos(self, mask: np.ndarray) -> dict[str, np.ndarray]:
        st = self._state
        infos = {
            "entropy_bits": np.where(mask, st.entropy, 0.0),
            "utility_bits": np.where(mask, st.utility_bits, 0.0),
            "n_neighbors": np.where(mask, st.adjacency.sum(axis=2), 0).astype(np.int64),
            "beta": np.where(mask, st.beta, 0.0),
            "position": np.where(mask[..., None], st.positions, 0.0),
            "active": st.active.copy(),
            "released": mask & st.released,
        }
        if self.config.centralized_reference:
            central = engine.centralized_entropy_bits(st)
            infos["centralized_entropy_bits"] = np.where(mask, central[:, None], 0.0)
        return infos

    def state(self) -> np.ndarray:
        """Every world's global state (the single env's ``state()``): ``(num_envs, state_dim)`` float32."""
        if self._state is None:
            raise RuntimeError("state() called before reset()")
        return engine.global_state(self.config, self._state)

    # ------------------------------------------------------------------ rendering
    def render(self, world: int = 0):
        """Draw world ``world`` (Fig. 10 style); ``rgb_array`` returns an (H, W, 3) uint8 array."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; nothing drawn")
            return None
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        world = check_int(world, "world", 0, self.num_envs - 1)
        from .render import Renderer

        sc, st = self.scenario, self._state
        if self._renderer is None:
            self._renderer = Renderer(
                sc.partition.polygons, sc.bounds, render_mode=self.render_mode,
                fps=self.metadata["render_fps"], n_values=sc.n_values,
            )
        marg = st.marginals[world, :, :, 1:] @ np.arange(1, sc.n_values) / (sc.n_values - 1)
        active = st.active[world]
        return self._renderer.draw(
            truth=st.truth[world],
            positions=st.positions[world],
            marginals=marg,
            sensor_radii=st.sensors.radii.reshape(self.num_envs, sc.n_robots)[world],
            adjacency=st.adjacency[world],
            active=active,
            step=int(st.num_steps[world]),
            entropy_bits=float(st.entropy[world][active].mean()) if active.any() else 0.0,
        )

    def close(self) -> None:
        """Close the renderer's window, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def check_autoreset_mode(mode: Any) -> str:
    """``"same_step"`` or ``"next_step"`` from either name or Gymnasium's ``AutoresetMode`` (or its value).

    Raises
    ------
    ValueError
        Naming ``autoreset_mode``, for any other value (Gymnasium's ``DISABLED`` included).
    """
    value = getattr(mode, "value", mode)  # AutoresetMode.NEXT_STEP.value == "NextStep"
    modes = {"same_step": "same_step", "SameStep": "same_step",
             "next_step": "next_step", "NextStep": "next_step"}
    if not isinstance(value, str) or value not in modes:
        raise ValueError(
            f"autoreset_mode: must be 'same_step' or 'next_step' (or gymnasium's AutoresetMode.SAME_STEP "
            f"/ NEXT_STEP), got {mode!r}")
    return modes[value]


def _batched_box(box: gymnasium.spaces.Box, lead: tuple[int, ...]) -> gymnasium.spaces.Box:
    """``box`` repeated over leading axes ``lead`` (shape ``lead + box.shape``)."""
    low = np.broadcast_to(box.low, lead + box.shape)
    high = np.broadcast_to(box.high, lead + box.shape)
    return gymnasium.spaces.Box(low, high, dtype=box.dtype)
