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

Failed robots (``failures=``) follow every face's slot convention (``faces``): on the failing
step a robot gets its real last observation, reward and infos, with termination ``True`` and
``infos["alive"]`` ``False``; from the next step until its world resets its slot is empty:
observation all zeros, reward 0, termination ``True``, infos 0 / ``False``. ``infos["live"]``
marks the slots that hold real values.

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

Infos (arrays with a leading ``(num_envs, n_robots)``, ``faces.infos``): ``entropy_bits``,
``utility_bits``, ``n_neighbors`` (int64), ``beta``, ``position`` (``(..., 2)``), ``alive``,
``released`` and ``live`` (bool), and ``centralized_entropy_bits`` with
``centralized_reference=True``.

Construction: ``InfoGatherVectorEnv(spec=spec)`` (``num_envs`` is the spec's), or the keywords
of ``parallel_env`` with ``num_envs``, which make the spec (``EnvSpec.make``); ``venv.spec`` is
it either way, and keywords given together with ``spec=`` are a ``ValueError`` naming them.

Every Scenario option works as in the single env: the release schedule (``release_interval``:
robots not yet released are live slots with reward 0, ``beta = 0`` and
``infos["released"] = False``), ``resample_sensors`` (each world's sensors drawn anew from its
own generator at every reset), ``random_partition`` (each world's cells drawn anew from its own
generator at every reset, before the sensors) and the ``sampled_estimator`` alternatives.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import engine, faces
from ._blas import check_threads, kernel_threads, single_threaded
from .faces import MAX_CYCLES, NUM_ENVS, SCENARIO
from .scenarios import Scenario
from .spec import EnvSpec
from .validation import check_actions, check_int, check_seed

__all__ = ["InfoGatherVectorEnv"]


class InfoGatherVectorEnv:
    """``num_envs`` worlds of one scenario, stepped together (see the module docstring).

    Parameters
    ----------
    num_envs : int
        Number of worlds, ``>= 1`` (default 1).
    scenario : str or Scenario
    max_cycles : int
    render_mode : str or None
        ``"rgb_array"``, ``"human"`` or None.
    autoreset_mode : str or gymnasium.vector.AutoresetMode
        ``"same_step"`` (default) or ``"next_step"`` (module docstring); Gymnasium's
        ``AutoresetMode.SAME_STEP`` / ``NEXT_STEP`` and their values are accepted.
    threads : int, optional
        Numba threads of the compiled kernels inside ``reset`` and ``step`` (default: every
        thread numba has, ``NUMBA_NUM_THREADS`` honoured); the results do not depend on it.
    spec : EnvSpec, optional
        The worlds' definition, in place of ``num_envs``, ``scenario``, ``max_cycles`` and
        ``**overrides``.
    **overrides
        The single env's options (``reward``, ``team_reward``, ``centralized_reference``,
        ``failures``: robot_2 fails at step 5 in every world with ``{"robot_2": 5}``) and any
        Scenario field.
    """

    metadata = {"render_modes": list(faces.RENDER_MODES), "render_fps": 4, "autoreset_mode": "same_step"}

    def __init__(
        self,
        num_envs: int = NUM_ENVS,
        scenario: str | Scenario = SCENARIO,
        max_cycles: int = MAX_CYCLES,
        render_mode: str | None = None,
        autoreset_mode: Any = "same_step",
        threads: int | None = None,
        *,
        spec: EnvSpec | None = None,
        **overrides: Any,
    ):
        self.spec = spec = faces.build_spec(spec, num_envs=num_envs, scenario=scenario,
                                            max_cycles=max_cycles, **overrides)
        self.autoreset_mode = check_autoreset_mode(autoreset_mode)
        # per instance: the class's dict stays the default's
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.render_mode = faces.check_render_mode(render_mode)
        self.threads = check_threads(threads)
        self.num_envs = spec.num_envs
        self.scenario = spec.scenario
        self.max_cycles = spec.max_cycles
        self.possible_agents = list(spec.agents)
        self.config = spec.engine_config()
        self.layout = spec.layout
        self.single_observation_space = spec.observation_space
        self.single_action_space = spec.action_space
        self.single_state_space = spec.state_space
        lead = (self.num_envs, spec.n_robots)
        self.observation_space = faces.batched_box(self.single_observation_space, lead)
        self.action_space = faces.batched_box(self.single_action_space, lead)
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
        failed_before = ~state.active
        state, out = self._engine_step(u, restarting)
        live = out.live
        obs = self._observations(live)
        infos = self._infos(live)
        rewards = out.rewards
        terminations = out.terminated | failed_before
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
    def _observations(self, live: np.ndarray) -> np.ndarray:
        return faces.observations(self.config, self._state, live, self.spec.utility_max)

    def _infos(self, live: np.ndarray) -> dict[str, np.ndarray]:
        return faces.infos(self.config, self._state, live)

    def state(self) -> np.ndarray:
        """Every world's global state (the single env's ``state()``): ``(num_envs, state_dim)`` float32."""
        if self._state is None:
            raise RuntimeError("state() called before reset()")
        return engine.global_state(self.config, self._state)

    @property
    def utility_k(self) -> np.ndarray:
        """``U[i](c_k)`` in bits, ``(num_envs, n_robots)`` float64 (a copy).

        The utility at the robots' current positions, which the observations carry in float32.
        """
        if self._state is None:
            raise RuntimeError("utility_k read before reset()")
        return self._state.utility_k.copy()

    # ------------------------------------------------------------------ rendering
    def render(self, world: int = 0):
        """Draw world ``world`` (Fig. 10 style); ``rgb_array`` returns an (H, W, 3) uint8 array."""
        if self.render_mode is not None and self._state is not None:
            world = check_int(world, "world", 0, self.num_envs - 1)
        frame, self._renderer = faces.draw(self._renderer, self.render_mode, self.config, self._state,
                                            world, self.metadata["render_fps"])
        return frame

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
