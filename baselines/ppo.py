"""PPO with one policy shared by every robot: SuperSuit vectorization + stable-baselines3.

The parallel env is turned into a vector env with one slot per robot
(``supersuit.pettingzoo_env_to_vec_env_v1``), ``n_envs`` copies are concatenated
(``supersuit.concat_vec_envs_v1``) and one SB3 ``PPO("MlpPolicy")`` is trained on all the
slots: **parameter sharing**. Heterogeneous robots can share one policy because every
observation carries the robot's own ``sensor_radius`` and ``max_accuracy``.

Counting
    ``total_timesteps`` and every SB3 number (``num_timesteps``, ``time/fps``) count
    **agent-steps**: one env step of the 5-robot indoor scenario is 5 timesteps.
Seeds
    ``train(seed=s)`` seeds torch/numpy/the action space through ``PPO(seed=s)`` and resets the
    env copies with seeds ``s, s + 1, ...`` (the later episodes follow from those generators),
    so a run is reproducible on one machine with ``n_cpus=0``. ``evaluate(seed=s)`` resets
    episode ``e`` with seed ``s + e`` for every policy, so all policies meet the same worlds.
Normalization
    Observations and rewards are normalized by ``VecNormalize`` during training (the utility
    gradient is ~1e-2 bits/m next to positions of metres). Its statistics are saved beside the
    model as ``vecnormalize.pkl``; :func:`evaluate` and :func:`load_policy` read them from the
    model's folder, so keep the two files together.
Episode ends
    Truncation at ``max_cycles`` is treated as terminal (no bootstrap): the observation holds
    ``k / max_cycles``, so the task is a finite-horizon MDP and the value at its end is zero.
Failures
    ``failures={...}`` (robots leaving mid-episode) keeps every robot's slot: a failed robot
    gets zero observations and rewards until the episode ends (SuperSuit's ``black_death_v3``
    does this too but never ends an episode truncated at ``max_cycles``).

Output folder of :func:`train` (``out``): ``model.zip``, ``vecnormalize.pkl``,
``learning_curve.csv`` (a row per finished episode: ``timesteps, episode, mean_reward,
final_entropy_bits``), ``learning_curve.png``, ``checkpoints/`` (``checkpoint_every``),
TensorBoard event files (``tensorboard=True``), ``train.json`` (arguments, wall time, fps).

Torch, stable-baselines3 and SuperSuit are imported only inside the functions; without them a
clear ``ImportError`` says ``pip install infogather-env[rl]``.
"""

from __future__ import annotations

import contextlib
import csv
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from infogather_env import infogather_v0
from infogather_env.belief import entropy_bits
from infogather_env.env import observation_layout

from .ppo_plots import (  # re-exported: ppo.plot_learning_curve(...) etc.
    format_table,
    plot_entropy_curves,
    plot_learning_curve,
    write_curves_csv,
    write_results_csv,
)

__all__ = [
    "PPO_DEFAULTS",
    "train",
    "evaluate",
    "load_policy",
    "compare",
    "format_table",
    "plot_learning_curve",
    "plot_entropy_curves",
    "SharedPPOPolicy",
    "final_entropy_from_obs",
    "write_results_csv",
    "write_curves_csv",
]

BASELINES = ("gradient", "random", "static", "lawnmower")
VECNORMALIZE_FILE = "vecnormalize.pkl"

#: PPO hyperparameters used by :func:`train` (any of them can be replaced by ``ppo_kwargs``).
#: A rollout is ``n_steps`` x ``n_envs`` x ``n_robots`` agent-steps (2560 for 2 indoor copies),
#: cut into minibatches of 256; episodes are ``max_cycles`` steps long, so ``gamma = 0.99``
#: reaches over most of one.
PPO_DEFAULTS: dict[str, Any] = {
    "n_steps": 256,
    "batch_size": 256,
    "n_epochs": 10,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "ent_coef": 0.0,
    "vf_coef": 0.5,
    "max_grad_norm": 0.5,
    "policy_kwargs": {"net_arch": [64, 64]},
}


def _require_rl():
    """Import the RL stack, or raise an ImportError that says what to install."""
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


# --------------------------------------------------------------------------- vector env
def _make_vec_env(scenario, max_cycles: int, n_envs: int, n_cpus: int, overrides: dict):
    """Parallel env -> SuperSuit vector env (a slot per robot) -> SB3 VecEnv, seedable."""
    _, _, ss = _require_rl()
    from stable_baselines3.common.vec_env import VecMonitor
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    class SeededSB3VecEnv(SB3VecEnvWrapper):
        """SuperSuit's SB3 wrapper whose ``seed`` reaches the next ``reset``.

        SuperSuit's ``seed()`` calls a method gymnasium>=1 vector envs no longer have; this
        keeps the seed and passes it to the next reset. It also adds ``final_entropy_bits``
        (from ``terminal_observation``) to the infos of finished episodes.
        """

        def __init__(self, venv, n_cells: int, n_values: int):
            super().__init__(venv)
            self._next_seed = None
            self._cells = (n_cells, n_values)
            self._radius = observation_layout(n_cells, n_values)["sensor_radius"]

        def seed(self, seed=None):
            self._next_seed = seed
            return [None if seed is None else seed + i for i in range(self.num_envs)]

        def get_attr(self, attr_name, indices=None):
            if attr_name == "render_mode":
                return [self.render_mode] * self.num_envs
            return super().get_attr(attr_name, indices)

        def reset(self, seed=None, options=None):
            seed = self._next_seed if seed is None else seed
            self._next_seed = None
            observations, self.reset_infos = self.venv.reset(seed=seed, options=options)
            return observations

        def step_wait(self):
            obs, rewards, dones, infos = super().step_wait()
            for i in np.flatnonzero(dones):
                terminal = infos[i].get("terminal_observation")
                # a zero sensor radius marks the empty slot of a failed robot
                alive = terminal is not None and terminal[self._radius][0] > 0
                infos[i]["final_entropy_bits"] = (
                    float(final_entropy_from_obs(terminal, *self._cells)) if alive else np.nan
                )
            return obs, rewards, dones, infos

    penv = infogather_v0.parallel_env(scenario=scenario, max_cycles=max_cycles, **overrides)
    sc = penv.unwrapped.scenario
    if overrides.get("failures"):
        penv = _fixed_slots(penv)
    vec = ss.pettingzoo_env_to_vec_env_v1(penv)
    vec = ss.concat_vec_envs_v1(vec, n_envs, num_cpus=n_cpus, base_class="gymnasium")
    vec = SeededSB3VecEnv(vec, sc.n_cells, sc.n_values)
    return VecMonitor(vec, info_keywords=("final_entropy_bits",)), sc


@contextlib.contextmanager
def _torch_threads(n: int | None):
    """Run a block with ``n`` torch threads, then restore the previous count.

    A 64x64 MLP on a handful of observations is fastest on one thread; with more, a busy
    2-core machine spends milliseconds per ``predict`` in thread hand-offs.
    """
    import torch

    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _fixed_slots(penv):
    """Keep a slot for every robot: a failed one gets zero observations and rewards.

    SuperSuit's ``black_death_v3`` ends the episode only when every agent is both terminated
    *and* truncated, so at ``max_cycles`` it steps a finished env; this wrapper ends it when
    the wrapped env has no agent left.
    """
    from pettingzoo.utils.wrappers import BaseParallelWrapper

    class FixedSlots(BaseParallelWrapper):
        def reset(self, seed=None, options=None):
            obs, infos = self.env.reset(seed=seed, options=options)
            self.agents = list(self.possible_agents)
            return obs, infos

        def step(self, actions):
            live = {a: actions[a] for a in self.env.agents if a in actions}
            obs, rews, terms, truncs, infos = self.env.step(live)
            done = not self.env.agents
            truncated = done and any(truncs.values())
            zero = np.zeros(self.observation_space(self.possible_agents[0]).shape, np.float32)
            agents = list(self.possible_agents)
            self.agents = [] if done else agents
            return (
                {a: obs.get(a, zero) for a in agents},
                {a: rews.get(a, 0.0) for a in agents},
                {a: done and not truncated for a in agents},
                {a: truncated for a in agents},
                {a: infos.get(a, {}) for a in agents},
            )

    return FixedSlots(penv)


def _callbacks(out: Path | None, checkpoint_every: int | None, num_envs: int, n_agents: int,
               total: int, progress: bool):
    """Learning-curve recorder, optional checkpoints and a tqdm progress bar."""
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

    class LearningCurve(BaseCallback):
        """One row per finished episode of an env copy: mean per-robot return, final entropy."""

        def __init__(self):
            super().__init__()
            self.rows: list[dict] = []

        def _on_step(self) -> bool:
            finished: dict[int, list] = {}
            for i, info in enumerate(self.locals["infos"]):
                ep = info.get("episode")
                if ep is not None:
                    finished.setdefault(i // n_agents, []).append(ep)
            for _, eps in sorted(finished.items()):
                self.rows.append({
                    "timesteps": int(self.num_timesteps),
                    "episode": len(self.rows),
                    "mean_reward": float(np.mean([e["r"] for e in eps])),
                    "final_entropy_bits": float(
                        np.nanmean([e["final_entropy_bits"] for e in eps])
                    ),
                })
            return True

    class TqdmBar(BaseCallback):
        """A tqdm bar over agent-steps, rounded up to whole rollouts (SB3's bar needs rich)."""

        def _on_training_start(self) -> None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="step", desc="PPO", smoothing=0.05)

        def _on_step(self) -> bool:
            self.bar.update(num_envs)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    curve = LearningCurve()
    cbs = [curve]
    if checkpoint_every:
        if out is None:
            raise ValueError("checkpoint_every: needs out= (checkpoints go to out/checkpoints)")
        cbs.append(CheckpointCallback(
            save_freq=max(int(checkpoint_every) // num_envs, 1),
            save_path=str(out / "checkpoints"),
            name_prefix="model",
            save_vecnormalize=True,
        ))
    use_sb3_bar = False
    if progress:
        try:
            import rich  # noqa: F401

            use_sb3_bar = True
        except ImportError:
            cbs.append(TqdmBar())
    return curve, cbs, use_sb3_bar


def train(
    scenario="indoor",
    total_timesteps: int = 200_000,
    seed: int = 0,
    out: str | Path | None = None,
    n_envs: int = 2,
    max_cycles: int = 100,
    tensorboard: bool = False,
    checkpoint_every: int | None = None,
    *,
    n_cpus: int = 0,
    ppo_kwargs: dict | None = None,
    normalize: bool = True,
    torch_threads: int | None = 1,
    progress_bar: bool = False,
    verbose: int = 0,
    **overrides,
):
    """Train one PPO policy shared by every robot.

    Parameters
    ----------
    scenario : str or Scenario
        A preset's name or a ``Scenario``.
    total_timesteps : int
        Budget in agent-steps (one env step of ``n_r`` robots counts ``n_r``).
    seed : int
        PPO's seed and the first env reset seed (copy ``j`` gets ``seed + j``).
    out : str or Path, optional
        Folder for ``model.zip``, ``vecnormalize.pkl``, the learning curve (CSV + PNG),
        checkpoints and TensorBoard logs. ``None``: nothing is written.
    n_envs : int
        Env copies concatenated by SuperSuit (each gives ``n_r`` slots).
    max_cycles : int
        Episode length (env steps).
    tensorboard : bool
        Write TensorBoard logs to ``out`` (needs ``tensorboard``).
    checkpoint_every : int, optional
        Save ``out/checkpoints/model_<steps>_steps.zip`` every that many agent-steps.
    n_cpus : int
        SuperSuit ``num_cpus``: 0 or 1 steps the copies in this process (reproducible);
        2 or more uses worker processes (SuperSuit then seeds worker ``w``'s copy ``j`` with
        ``seed + w + j``, so copies share seeds when ``n_envs > n_cpus``). On a 2-core
        machine the main process's PPO update competes with the workers; in-process was
        faster here.
    ppo_kwargs : dict, optional
        Replace entries of :data:`PPO_DEFAULTS` (or add any ``PPO`` argument).
    normalize : bool
        Wrap in ``VecNormalize`` (observations and rewards).
    torch_threads : int, optional
        Torch threads while training (restored afterwards); ``None`` leaves torch's setting.
    progress_bar : bool
        Show a progress bar (SB3's with ``rich`` installed, else tqdm).
    verbose : int
        SB3 verbosity.
    **overrides
        Env options (``reward``, ``team_reward``, ``failures``) and Scenario fields, passed to
        ``infogather_v0.parallel_env``.

    Returns
    -------
    stable_baselines3.PPO
        The trained model; ``model.learning_curve`` holds the learning-curve rows,
        ``model.get_env()`` the (open) vector env.
    """
    torch, sb3, _ = _require_rl()
    from stable_baselines3.common.vec_env import VecNormalize

    if isinstance(total_timesteps, bool) or int(total_timesteps) < 1:
        raise ValueError(f"total_timesteps: must be a positive integer, got {total_timesteps!r}")
    if int(n_envs) < 1:
        raise ValueError(f"n_envs: must be >= 1, got {n_envs!r}")
    out = Path(out) if out is not None else None
    if tensorboard and out is None:
        raise ValueError("tensorboard: needs out= (logs go to out)")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)

    vec, sc = _make_vec_env(scenario, max_cycles, int(n_envs), int(n_cpus), overrides)
    hp = {**PPO_DEFAULTS, **(ppo_kwargs or {})}
    if normalize:
        vec = VecNormalize(vec, norm_obs=True, norm_reward=True, gamma=hp["gamma"])
    num_envs = vec.num_envs
    # batch_size must not exceed a rollout
    hp["batch_size"] = min(hp["batch_size"], hp["n_steps"] * num_envs)
    model = sb3.PPO(
        "MlpPolicy", vec, seed=int(seed), verbose=verbose, device="cpu",
        tensorboard_log=str(out) if tensorboard else None, **hp,
    )
    rollout = hp["n_steps"] * num_envs  # SB3 learns in whole rollouts
    planned = -(-int(total_timesteps) // rollout) * rollout
    curve, callbacks, sb3_bar = _callbacks(
        out, checkpoint_every, num_envs, sc.n_robots, planned, progress_bar
    )
    t0 = time.perf_counter()
    with _torch_threads(torch_threads):
        model.learn(int(total_timesteps), callback=callbacks, progress_bar=sb3_bar,
                    tb_log_name="ppo")
    wall = time.perf_counter() - t0
    model.learning_curve = curve.rows
    model.train_stats = {
        "scenario": scenario if isinstance(scenario, str) else "custom",
        "total_timesteps": int(model.num_timesteps),
        "env_steps": int(model.num_timesteps) // sc.n_robots,
        "seed": int(seed),
        "n_envs": int(n_envs),
        "max_cycles": int(max_cycles),
        "overrides": {k: repr(v) for k, v in overrides.items()},
        "wall_time_s": wall,
        "fps_agent_steps": model.num_timesteps / wall,
        "torch_threads": torch_threads or torch.get_num_threads(),
    }
    if out is not None:
        model.save(out / "model.zip")
        if normalize:
            vec.save(str(out / VECNORMALIZE_FILE))
        _write_curve(curve.rows, out)
        (out / "train.json").write_text(json.dumps(model.train_stats, indent=2))
    return model


def _write_curve(rows: list[dict], out: Path) -> None:
    """``learning_curve.csv`` and ``learning_curve.png`` (reward and final entropy)."""
    keys = ("timesteps", "episode", "mean_reward", "final_entropy_bits")
    with open(out / "learning_curve.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    plot_learning_curve(rows, out / "learning_curve.png")


class SharedPPOPolicy:
    """A trained shared PPO model acting for every robot: ``.actions(observations)``.

    All agents' observations go through one batched, deterministic ``predict`` call.

    Parameters
    ----------
    model : stable_baselines3.PPO
    obs_rms : RunningMeanStd, optional
        ``VecNormalize`` observation statistics the model was trained with.
    clip_obs, epsilon : float
        ``VecNormalize``'s clipping and epsilon.
    """

    def __init__(self, model, obs_rms=None, clip_obs: float = 10.0, epsilon: float = 1e-8):
        self.model = model
        self.obs_rms = obs_rms
        self.clip_obs = clip_obs
        self.epsilon = epsilon

    def reset(self) -> None:
        """Stateless: nothing to reset."""

    def actions(self, observations: dict) -> dict:
        """Map ``{agent: obs}`` to ``{agent: action}`` in ``[-1, 1]^2``."""
        agents = list(observations)
        if not agents:
            return {}
        obs = np.stack([observations[a] for a in agents]).astype(np.float32)
        if self.obs_rms is not None:
            obs = np.clip(
                (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon),
                -self.clip_obs, self.clip_obs,
            ).astype(np.float32)
        act, _ = self.model.predict(obs, deterministic=True)
        act = np.clip(np.asarray(act, dtype=np.float32), -1.0, 1.0)
        return {a: act[k] for k, a in enumerate(agents)}


def load_policy(path: str | Path) -> SharedPPOPolicy:
    """Load ``model.zip`` (and ``vecnormalize.pkl`` from its folder, when there).

    Parameters
    ----------
    path : str or Path
        A saved model (``.zip``) or the folder holding ``model.zip``.

    Returns
    -------
    SharedPPOPolicy
    """
    _require_rl()
    import pickle

    from stable_baselines3 import PPO

    path = Path(path)
    if path.is_dir():
        path = path / "model.zip"
    if not path.exists():
        raise ValueError(f"policy: no saved model at {str(path)!r}")
    model = PPO.load(path, device="cpu")
    stats = path.parent / VECNORMALIZE_FILE
    if stats.exists():
        with open(stats, "rb") as f:
            vn = pickle.load(f)
        if vn.norm_obs:
            return SharedPPOPolicy(model, vn.obs_rms, vn.clip_obs, vn.epsilon)
    return SharedPPOPolicy(model)


def _policy_factory(policy):
    """``(name, make(env, episode_seed))`` for a baseline name, a model path or a PPO model."""
    from baselines import make_policy

    if isinstance(policy, str) and policy in BASELINES:
        return policy, lambda env, s: make_policy(policy, env, seed=s)
    if isinstance(policy, (str, Path)):
        loaded = load_policy(policy)
        return "ppo", lambda env, s: loaded
    if isinstance(policy, SharedPPOPolicy):
        return "ppo", lambda env, s: policy
    if hasattr(policy, "predict") and hasattr(policy, "policy"):
        env = policy.get_env()
        rms = getattr(env, "obs_rms", None) if getattr(env, "norm_obs", False) else None
        wrapped = SharedPPOPolicy(policy, rms, getattr(env, "clip_obs", 10.0),
                                  getattr(env, "epsilon", 1e-8))
        return "ppo", lambda env, s: wrapped
    raise ValueError(
        f"policy: must be a baseline name {BASELINES}, a saved model's path or a PPO model, "
        f"got {policy!r}"
    )


def evaluate(
    policy,
    scenario="indoor",
    episodes: int = 5,
    seed: int = 1000,
    max_cycles: int = 100,
    **overrides,
) -> dict:
    """Roll out a policy on ``episodes`` seeded episodes (seeds ``seed .. seed + episodes - 1``).

    Parameters
    ----------
    policy : str, Path, SharedPPOPolicy or stable_baselines3.PPO
        A saved model's path (``model.zip`` or its folder), a baseline's name
        (``"gradient"``, ``"random"``, ``"static"``, ``"lawnmower"``), or a model in memory.
    scenario : str or Scenario
    episodes : int
    seed : int
        Episode ``e`` resets with ``seed + e`` (``RandomPolicy`` is seeded the same way), the
        same for every policy.
    max_cycles : int
    **overrides
        Env options and Scenario fields.

    Returns
    -------
    dict
        ``policy``, ``episodes``, ``seeds``, ``mean_reward``/``std_reward`` (per-robot episode
        return, the mean over robots, then over episodes), ``mean_final_entropy_bits`` /
        ``std_final_entropy_bits`` (the robots' mean belief entropy after the last step),
        per episode ``episode_rewards`` and ``final_entropy_bits``, ``entropy_curves``
        (episodes x (T + 1)) and their mean ``entropy_curve``, ``wall_time_s``.
    """
    from infogather_env.rollout import run_episode

    if isinstance(episodes, bool) or int(episodes) < 1:
        raise ValueError(f"episodes: must be a positive integer, got {episodes!r}")
    name, make = _policy_factory(policy)
    env = infogather_v0.parallel_env(scenario=scenario, max_cycles=max_cycles, **overrides)
    seeds = [int(seed) + e for e in range(int(episodes))]
    rewards, finals, curves = [], [], []
    t0 = time.perf_counter()
    threads = _torch_threads(1) if name == "ppo" else contextlib.nullcontext()
    with threads:
        logs = [run_episode(env, make(env, s), seed=s) for s in seeds]
    for log in logs:
        rewards.append(float(np.nanmean(np.nansum(log.rewards, axis=0))))
        curve = log.mean_entropy_bits
        curves.append(curve.tolist())
        finals.append(float(curve[-1]))
    env.close()
    return {
        "policy": name,
        "episodes": int(episodes),
        "seeds": seeds,
        "mean_reward": float(np.mean(rewards)),
        "std_reward": float(np.std(rewards)),
        "mean_final_entropy_bits": float(np.mean(finals)),
        "std_final_entropy_bits": float(np.std(finals)),
        "episode_rewards": rewards,
        "final_entropy_bits": finals,
        "entropy_curves": curves,
        "entropy_curve": np.mean(np.array(curves), axis=0).tolist(),
        "wall_time_s": time.perf_counter() - t0,
    }


def compare(policies: dict, **kwargs) -> dict[str, dict]:
    """:func:`evaluate` every ``{label: policy}`` with the same arguments (and so seeds)."""
    return {label: evaluate(p, **kwargs) for label, p in policies.items()}
