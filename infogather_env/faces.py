"""What every face reports, written once over the engine's batched arrays.

The faces (``InfoGatherEnv`` and its AEC form, ``InfoGatherVectorEnv``, the Gymnasium view and
vector env, the stable-baselines3 adapters in ``baselines``, ``torchrl_env``) are translations
of the engine's ``(W, n_r, ...)`` arrays: each is built from one :class:`~infogather_env.spec.EnvSpec`
(:func:`build_spec`), and the observations, infos, reward aggregation, action checks and
drawing below are the only code that makes them. The single env is the case ``W = 1``.

Words (one per concept; the engine's ``EngineState.active`` is *alive*)

alive
    The robot has not failed (at the time the array describes: after the step).
released
    The release schedule has let the robot go (robot ``i`` at step ``i * release_interval``).
participating
    Alive and released: the robot moves, senses and communicates.
live
    Alive when the step began: the robot took the step (``engine.StepOutputs.live``); a robot
    failing at a step is live in it and not alive after it. After a reset every robot is live.
slot
    A robot's place in a face's arrays (row ``i`` of world ``k``; SB3's slot ``k n_r + i``).

Slot convention (every face)

* Every robot keeps its slot for the whole episode, so shapes never change.
* A *live* robot's slot holds its real values: observation, reward and infos. On the step it
  fails that is its last observation and reward, with its termination ``True`` and
  ``alive = False``. A robot not yet released is live: its real observation (``beta = 0``,
  no links, utility and gradient 0, the prior marginals), reward 0, ``released = False``.
* A robot that failed in an earlier step is not live: observation all zeros (its zero
  ``sensor_radius`` marks the slot: a live robot's is positive), reward 0, every info 0 or
  ``False``, until its world resets.
* Faces with agent dicts (PettingZoo's parallel and AEC forms) drop the agent after its last
  step instead of showing an empty slot. Faces whose returned observation starts the slot's
  next episode (SB3, same-step autoreset) report the failing step's real observation as
  ``terminal_observation`` and show the empty slot from that step on.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any

import gymnasium
import numpy as np

from . import engine
from .spec import EnvSpec
from .validation import UnknownAgentError, check_actions

__all__ = [
    "Default", "SCENARIO", "NUM_ENVS", "MAX_CYCLES", "REWARD", "TEAM_REWARD",
    "CENTRALIZED_REFERENCE", "FAILURES", "RENDER_MODES", "build_spec", "check_render_mode",
    "observations", "infos", "per_agent", "aggregate_rewards", "check_aggregate", "AGGREGATES",
    "actions_from_dict", "agent_index", "check_action", "draw", "batched_box",
]


@dataclasses.dataclass(frozen=True)
class Default:
    """A face keyword's default value, told apart from the same value given explicitly.

    Shown as the value in signatures; :func:`build_spec` reads it as "not given", so a keyword
    given together with ``spec=`` is refused even when it equals the default.
    """

    value: Any

    def __repr__(self) -> str:
        return repr(self.value)


_MAKE = inspect.signature(EnvSpec.make).parameters
SCENARIO = Default(_MAKE["scenario"].default)
NUM_ENVS = Default(_MAKE["num_envs"].default)
MAX_CYCLES = Default(_MAKE["max_cycles"].default)
REWARD = Default(_MAKE["reward"].default)
TEAM_REWARD = Default(_MAKE["team_reward"].default)
CENTRALIZED_REFERENCE = Default(_MAKE["centralized_reference"].default)
FAILURES = Default(_MAKE["failures"].default)

#: the render modes of every face
RENDER_MODES = ("human", "rgb_array")
#: how the Gymnasium views combine the robots' rewards
AGGREGATES = ("sum", "mean")


def build_spec(spec: EnvSpec | None, **overrides: Any) -> EnvSpec:
    """The face's spec: ``spec`` itself, or ``EnvSpec.make(**overrides)`` (the keyword form).

    Parameters
    ----------
    spec : EnvSpec or None
    **overrides
        ``scenario``, ``num_envs``, the env options and Scenario fields as the face got them;
        values that are :class:`Default` were not given.

    Raises
    ------
    ValueError
        ``spec`` is not an ``EnvSpec``; overrides given together with it (naming them); or any
        bad override (:class:`EnvSpec` names it).
    """
    given = sorted(k for k, v in overrides.items() if not isinstance(v, Default))
    if spec is None:
        return EnvSpec.make(**{k: v.value if isinstance(v, Default) else v for k, v in overrides.items()})
    if not isinstance(spec, EnvSpec):
        raise ValueError(f"spec: must be an EnvSpec, got {type(spec).__name__}")
    if given:
        raise ValueError(
            f"spec: given together with {', '.join(given)}, which the spec holds; "
            "change them with spec.replace(...) or EnvSpec.make(...)"
        )
    return spec


def check_render_mode(render_mode: str | None) -> str | None:
    """``render_mode`` if it is None or one of :data:`RENDER_MODES`, else ``ValueError``."""
    if render_mode is not None and (not isinstance(render_mode, str) or render_mode not in RENDER_MODES):
        raise ValueError(f"render_mode: must be None or one of {list(RENDER_MODES)}, got {render_mode!r}")
    return render_mode


# ------------------------------------------------------------------ outputs
def observations(config: engine.EngineConfig, state: engine.EngineState, live: np.ndarray,
                 utility_max: float) -> np.ndarray:
    """Every slot's observation: ``(W, n_r, obs_dim)`` float32, zeros where not ``live``.

    Parameters
    ----------
    live : (W, n_r) bool
        The slots that hold real values (module docstring).
    utility_max : float
        ``U_max`` (``EnvSpec.utility_max``).
    """
    obs = engine.observations(config, state)
    # U(c_k) is a mutual information: clip the rounding outside [0, U_max]
    u = obs[..., config.layout["utility"]]
    np.clip(u, 0.0, utility_max, out=u)
    obs[~live] = 0.0
    return obs


def infos(config: engine.EngineConfig, state: engine.EngineState, live: np.ndarray) -> dict:
    """Every slot's infos, arrays with a leading ``(W, n_r)``, 0 / ``False`` where not ``live``.

    Keys: ``entropy_bits``, ``utility_bits``, ``n_neighbors`` (int64), ``beta``, ``position``
    ``(W, n_r, 2)``, ``alive``, ``released``, ``live`` (bool), and
    ``centralized_entropy_bits`` with ``centralized_reference=True``.
    """
    st = state
    out = {
        "entropy_bits": np.where(live, st.entropy, 0.0),
        "utility_bits": np.where(live, st.utility_bits, 0.0),
        "n_neighbors": np.where(live, st.adjacency.sum(axis=2), 0).astype(np.int64),
        "beta": np.where(live, st.beta, 0.0),
        "position": np.where(live[..., None], st.positions, 0.0),
        "alive": live & st.active,
        "released": live & st.released,
        "live": live.copy(),
    }
    if config.centralized_reference:
        out["centralized_entropy_bits"] = np.where(live, engine.centralized_entropy_bits(st)[:, None], 0.0)
    return out


def per_agent(arrays: dict, agents: list[str], index: dict[str, int], world: int = 0) -> dict:
    """``{agent: {key: value}}`` of one world's :func:`infos` (Python scalars, copied arrays)."""
    # per-robot scalars as Python lists once (``tolist``), per-robot vectors copied per agent
    rows = {key: val[world].tolist() if val.ndim == 2 else val[world] for key, val in arrays.items()}
    vectors = {key for key, val in arrays.items() if val.ndim > 2}
    return {a: {key: (val[index[a]].copy() if key in vectors else val[index[a]]) for key, val in rows.items()}
            for a in agents}


def aggregate_rewards(rewards: np.ndarray, live: np.ndarray, how: str) -> np.ndarray:
    """``(W,)`` float64: the sum or the mean of the ``live`` robots' rewards (0 when none)."""
    total = np.where(live, rewards, 0.0).sum(axis=1)
    if how == "sum":
        return total
    n = live.sum(axis=1)
    return np.where(n > 0, total / np.maximum(n, 1), 0.0)


def check_aggregate(value) -> str:
    """``value`` if it is one of :data:`AGGREGATES`, else ``ValueError`` naming ``aggregate``."""
    if not isinstance(value, str) or value not in AGGREGATES:
        raise ValueError(f"aggregate: must be one of {AGGREGATES}, got {value!r}")
    return value


# ------------------------------------------------------------------ actions
def check_action(action, name: str = "action") -> np.ndarray:
    """One robot's command, validated and clipped to ``[-1, 1]``: ``(2,)`` float64.

    Raises
    ------
    ValueError
        Naming ``name`` when ``action`` is not a finite real array-like of shape ``(2,)``.
    """
    return check_actions(action, (2,), name)


def agent_index(agent, index: dict[str, int], name: str = "agent") -> int:
    """Robot index of ``agent``; :class:`UnknownAgentError` naming it if it is not one of ``index``."""
    if not isinstance(agent, str) or agent not in index:
        raise UnknownAgentError(
            f"{name}: unknown agent {agent!r}; agents are robot_0 .. robot_{len(index) - 1}"
        )
    return index[agent]


def actions_from_dict(actions, index: dict[str, int]) -> np.ndarray:
    """``{agent: (2,)}`` as the ``(n_r, 2)`` float64 commands, clipped; absent agents stand still.

    Raises
    ------
    ValueError
        Naming the agent whose action is bad, or :class:`UnknownAgentError` for an unknown one,
        before anything else happens.
    """
    if not isinstance(actions, dict):
        raise ValueError("actions: must be a dict {agent: action}")
    u = np.zeros((len(index), 2))
    fast = _stack_plain_actions(actions, index)
    if fast is not None:  # every action a finite real (2,) ndarray: no per-agent checks
        rows, values = fast
        u[rows] = np.clip(values, -1.0, 1.0)
        return u
    for agent, act in actions.items():
        u[agent_index(agent, index, "actions")] = check_action(act, f"actions[{agent!r}]")
    return u


def _stack_plain_actions(actions: dict, index: dict):
    """``(rows, (n, 2) float64)`` when every action is a finite real ``(2,)`` ndarray, else None.

    The fast path of the action check: plain (unmasked) numpy arrays of float16/32/64 (which
    float64 holds exactly) of the right shape, for known agents, all finite. Anything else goes
    through :func:`check_action` one agent at a time, which names what is wrong.
    """
    values = list(actions.values())
    if not values or not all(type(v) is np.ndarray and v.shape == (2,) and v.dtype.kind == "f"
                             and v.dtype.itemsize <= 8 for v in values):
        return None
    try:
        rows = [index[a] for a in actions]
    except (KeyError, TypeError):
        return None
    stacked = np.array(values, dtype=np.float64)
    if not np.isfinite(stacked).all():
        return None
    return np.asarray(rows, dtype=np.intp), stacked


# ------------------------------------------------------------------ rendering
def draw(renderer, render_mode: str | None, config: engine.EngineConfig, state: engine.EngineState | None,
         world: int = 0, fps: int = 4):
    """World ``world``'s frame (Fig. 10 style) and the renderer, created on first use.

    Returns
    -------
    frame : (H, W, 3) uint8 or None
        ``rgb_array``: the frame; ``human``: None (drawn in the window); no ``render_mode``:
        None with Gymnasium's warning.
    renderer : render.Renderer or None
        Keep it for the next call.
    """
    if render_mode is None:
        gymnasium.logger.warn("render() called without a render_mode; nothing drawn")
        return None, renderer
    if state is None:
        raise RuntimeError("call reset() before render()")
    from .render import Renderer

    sc = config.scenario
    if renderer is None:
        renderer = Renderer(sc.partition.polygons, sc.bounds, render_mode=render_mode, fps=fps,
                            n_values=sc.n_values)
    if sc.random_partition:  # this episode's cells
        renderer.set_polygons(state.partitions[world].polygons)
    alive = state.active[world]
    marg = state.marginals[world, :, :, 1:] @ np.arange(1, sc.n_values) / (sc.n_values - 1)
    frame = renderer.draw(
        truth=state.truth[world],
        positions=state.positions[world],
        marginals=marg,
        sensor_radii=state.sensors.radii.reshape(config.n_worlds, sc.n_robots)[world],
        adjacency=state.adjacency[world],
        active=alive,
        step=int(state.num_steps[world]),
        entropy_bits=float(state.entropy[world][alive].mean()) if alive.any() else 0.0,
    )
    return frame, renderer


def batched_box(box: gymnasium.spaces.Box, lead: tuple[int, ...]) -> gymnasium.spaces.Box:
    """``box`` repeated over leading axes ``lead`` (shape ``lead + box.shape``)."""
    low = np.broadcast_to(box.low, lead + box.shape)
    high = np.broadcast_to(box.high, lead + box.shape)
    return gymnasium.spaces.Box(low, high, dtype=box.dtype)
