"""The parallel env as a seeded stable-baselines3 ``VecEnv``: SuperSuit, one slot per robot.

``make_vec_env(scenario, n_envs, seed, **overrides)`` is the recipe every shared-policy
trainer needs: ``supersuit.pettingzoo_env_to_vec_env_v1`` gives each robot a slot,
``supersuit.concat_vec_envs_v1`` concatenates ``n_envs`` copies, and a small SB3 wrapper makes
``seed()`` work (SuperSuit's calls a method gymnasium >= 1 vector envs no longer have, so
``PPO(seed=...)`` on a bare SuperSuit env crashes). With ``failures`` the env is first wrapped in
SuperSuit's ``black_death_v3``: a failed robot keeps its slot with zero observations and rewards.

Torch, stable-baselines3 and SuperSuit are imported only inside the functions.
"""

from __future__ import annotations

import numpy as np

from infogather_env import infogather_v0
from infogather_env.belief import entropy_bits
from infogather_env.env import observation_layout
from infogather_env.faces import NUM_ENVS, SCENARIO, Default, build_spec

from .arguments import check_bool, check_int, check_seed
from .engine_vec_env import MAX_CYCLES

__all__ = ["make_vec_env", "final_entropy_from_obs", "require_rl"]


def require_rl():
    """Import the RL stack, or raise an ImportError that says what to install.

    Returns
    -------
    (torch, stable_baselines3, supersuit)
    """
    try:
        import stable_baselines3
        import supersuit
        import torch
    except ImportError as err:  # pragma: no cover - depends on the installation
        raise ImportError(
            f"baselines.ppo needs torch, stable-baselines3 and supersuit ({err.name} is missing): "
            "pip install infogather-env[rl]"
        ) from err
    return torch, stable_baselines3, supersuit


def final_entropy_from_obs(obs: np.ndarray, n_cells: int, n_values: int) -> np.ndarray:
    """Belief entropy (bits) from observations' ``marginals`` slice.

    Parameters
    ----------
    obs : (..., obs_size) array
        Raw (not normalized) observations.
    n_cells, n_values : int

    Returns
    -------
    (...,) float64
        Sum over cells of the marginal entropies, as the env's ``entropy_bits`` info.
    """
    sl = observation_layout(n_cells, n_values)["marginals"]
    rest = np.asarray(obs, dtype=np.float64)[..., sl].reshape(*np.shape(obs)[:-1], n_cells, -1)
    rest = np.clip(rest, 0.0, 1.0)
    first = np.clip(1.0 - rest.sum(axis=-1, keepdims=True), 0.0, 1.0)
    return entropy_bits(np.concatenate([first, rest], axis=-1))


def _seeded_wrapper_class():
    """:class:`baselines.sb3_vec_envs.SeededSB3VecEnv`, imported on first use (after the RL stack)."""
    from .sb3_vec_envs import SeededSB3VecEnv

    return SeededSB3VecEnv


def make_vec_env(
    scenario=SCENARIO,
    n_envs: int = NUM_ENVS,
    seed: int | None = None,
    max_cycles: int = MAX_CYCLES,
    n_cpus: int = 0,
    monitor: bool = True,
    *,
    spec=None,
    **overrides,
):
    """A seeded SB3 ``VecEnv`` with one slot per robot and ``n_envs`` env copies.

    ``PPO("MlpPolicy", make_vec_env("indoor", n_envs=2), seed=0)`` trains one policy shared
    by every robot; the same seed gives the same rollouts.

    Parameters
    ----------
    scenario : str or Scenario
        A preset's name or a ``Scenario``.
    n_envs : int
        Env copies concatenated by SuperSuit; the VecEnv has ``n_envs * n_robots`` slots.
    seed : int, optional
        Seed of the next ``reset`` (copy ``j`` gets ``seed + j``, at most ``2**63 - 1``);
        ``venv.seed(s)`` sets it again, as ``PPO(seed=s)`` does.
    max_cycles : int
        Episode length (env steps).
    n_cpus : int
        SuperSuit ``num_cpus``, at most ``n_envs``: 0 or 1 steps the copies in this process
        (reproducible).
    monitor : bool
        Wrap in SB3's ``VecMonitor`` (episode returns and ``final_entropy_bits`` in the infos).
    **overrides
        Env options (``reward``, ``team_reward``, ``failures``) and Scenario fields, passed to
        ``infogather_v0.parallel_env``. With ``failures`` the env goes through SuperSuit's
        ``black_death_v3``, which ends an episode one step after its last real step (a step
        with zero observations and rewards in every slot).
    spec : EnvSpec, optional
        In place of ``scenario``, ``max_cycles`` and ``**overrides``; its ``num_envs`` worlds
        are the ``n_envs`` copies.

    Returns
    -------
    stable_baselines3.common.vec_env.VecEnv
        Observations ``(n_envs * n_robots, obs_size) float32``; ``.scenario`` is the Scenario,
        ``.env_spec`` the spec.
    """
    _, _, ss = require_rl()
    from stable_baselines3.common.vec_env import VecMonitor

    if not isinstance(n_envs, Default):
        n_envs = check_int("n_envs", n_envs, 1)
        if spec is not None:
            raise ValueError("spec: given together with n_envs, which the spec holds (its num_envs)")
    # one world per copy: the spec's num_envs worlds are the n_envs copies
    spec = build_spec(spec, scenario=scenario, num_envs=n_envs, max_cycles=max_cycles, **overrides)
    n_envs = spec.num_envs
    seed = check_seed("seed", seed, n=n_envs)  # copy j is reset with seed + j
    n_cpus = check_int("n_cpus", n_cpus, 0, max(n_envs, 1))  # a worker process per copy at most
    monitor = check_bool("monitor", monitor)
    penv = infogather_v0.parallel_env(spec=spec.replace(num_envs=1))
    sc = spec.scenario
    if spec.failures:
        penv = ss.black_death_v3(penv)
    vec = ss.pettingzoo_env_to_vec_env_v1(penv)
    vec = ss.concat_vec_envs_v1(vec, n_envs, num_cpus=n_cpus, base_class="gymnasium")
    vec = _seeded_wrapper_class()(vec, sc.n_cells, sc.n_values)
    if seed is not None:
        vec.seed(seed)
    if monitor:
        vec = VecMonitor(vec, info_keywords=("final_entropy_bits",))
    vec.scenario, vec.env_spec = sc, spec
    return vec
