"""PPO with one policy shared by every robot: the vector engine (or SuperSuit) + stable-baselines3.

``num_envs`` worlds are stepped together by the vector engine and shown to SB3 as one slot per
(world, robot) (:mod:`baselines.engine_vec_env`, ``backend="engine"``, the default); or the
parallel env is turned into a vector env with one slot per robot and ``num_envs`` copies by
SuperSuit (:func:`baselines.vec_env.make_vec_env`, ``backend="supersuit"``). One SB3
``PPO("MlpPolicy")`` is trained on all the slots: **parameter sharing**. Heterogeneous robots
can share one policy because every observation carries the robot's own ``sensor_radius`` and
``max_accuracy``.

Counting
    ``total_timesteps`` and every SB3 number (``num_timesteps``, ``time/fps``) count
    **agent-steps**: one env step of the 5-robot indoor scenario is 5 timesteps.
Seeds
    ``train(seed=s)`` seeds torch/numpy/the action space through ``PPO(seed=s)`` and resets the
    worlds (env copies) with seeds ``s, s + 1, ...`` (the engine's later episodes use
    ``s + k + e * num_envs``, SuperSuit's follow from the first generators), so a run is
    reproducible on one machine (with ``n_cpus=0`` for SuperSuit). ``evaluate(seed=s)`` resets
    episode ``e`` with seed ``s + e`` for every policy, so all policies meet the same worlds.
Normalization
    Observations and rewards are normalized by ``VecNormalize`` during training (the utility
    gradient is ~1e-2 bits/m next to positions of metres).
Episode ends
    Truncation at ``max_cycles`` is treated as terminal (no bootstrap): the observation holds
    ``k / max_cycles``, so the task is a finite-horizon MDP and the value at its end is zero.
Failures
    ``failures={...}`` (robots leaving mid-episode): a failed robot keeps its slot with zero
    observations and rewards. The engine ends the failed robot's SB3 episode on the step it
    fails (a true termination; the learning curve then has a row for it at that step) and
    its slot holds zeros until the world resets (:mod:`baselines.engine_vec_env`). SuperSuit
    goes through ``black_death_v3``: every slot's episode ends one step after the env's last
    (a step of zeros in every slot).

Output folder of :func:`train` (``out``): ``policy.npz`` (the data-only policy for
evaluation and sharing, :mod:`baselines.policy_io`), ``model.zip`` and ``vecnormalize.pkl``
(SB3's files, to resume training; they are unpickled when loaded, so never load them from
someone else), ``learning_curve.csv`` (a row per finished episode: ``timesteps, episode,
mean_reward, final_entropy_bits``), ``learning_curve.png``, ``checkpoints/``
(``checkpoint_every``), TensorBoard event files (``tensorboard=True``), ``train.json``
(arguments, PPO hyperparameters, wall time, fps).

The module is split by job: :mod:`baselines.engine_vec_env` (the engine as an SB3 vector env),
:mod:`baselines.vec_env` (the seeded SuperSuit/SB3 vector env),
:mod:`baselines.callbacks` (learning curve, checkpoints, progress), :mod:`baselines.policy_io`
(loading and exporting a trained policy), this module (training and evaluation) and
:mod:`baselines.ppo_plots` (tables and figures). Their public names are re-exported here.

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

from infogather_env import registry, rollout
from infogather_env.spec import ENV_OPTIONS

from . import POLICIES, callbacks
from .arguments import SB3_MAX_SEED, check_bool, check_int
from .callbacks import check_checkpoint_every, make_callbacks
from .engine_vec_env import make_engine_vec_env
from .policy_io import (  # re-exported: ppo.load_policy(...) etc.
    POLICY_FILE,
    VECNORMALIZE_FILE,
    DataOnlyPolicy,
    SharedPPOPolicy,
    export_policy,
    load_data_policy,
    load_policy,
)
from .ppo_plots import (  # re-exported: ppo.plot_learning_curve(...) etc.
    format_table,
    plot_entropy_curves,
    plot_learning_curve,
    write_curves_csv,
    write_results_csv,
)
from .vec_env import final_entropy_from_obs, make_vec_env, require_rl

__all__ = [
    "PPO_DEFAULTS",
    "BASELINES",
    "train",
    "minibatch_size",
    "evaluate",
    "compare",
    "make_vec_env",
    "make_engine_vec_env",
    "BACKENDS",
    "load_policy",
    "load_data_policy",
    "export_policy",
    "SharedPPOPolicy",
    "DataOnlyPolicy",
    "final_entropy_from_obs",
    "format_table",
    "plot_learning_curve",
    "plot_entropy_curves",
    "write_results_csv",
    "write_curves_csv",
    "VECNORMALIZE_FILE",
    "POLICY_FILE",
]

#: the scripted baselines' names (``baselines.POLICIES``)
BASELINES = tuple(POLICIES)

#: vectorization routes of :func:`train`: the batched engine, or SuperSuit over the parallel env
BACKENDS = ("engine", "supersuit")

#: PPO hyperparameters used by :func:`train` (any of them can be replaced by ``ppo_kwargs``).
#: A rollout is ``n_steps`` x ``n_envs`` x ``n_robots`` agent-steps (2560 for 2 indoor copies),
#: cut into minibatches of ``batch_size`` (``None``: 1/32 of the rollout, at least 256; with 64
#: indoor worlds that is 2560 and the update no longer caps the engine's rate, but each rollout
#: then gives a tenth of the gradient steps: see docs/TRAINING.md); episodes are ``max_cycles``
#: steps long, so ``gamma = 0.99`` reaches over most of one.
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


def minibatch_size(batch_size: int | None, rollout: int) -> int:
    """PPO's minibatch: ``batch_size``, or 1/32 of the rollout and at least 256; at most a rollout."""
    if batch_size is None:
        batch_size = max(256, rollout // 32)
    return min(int(batch_size), int(rollout))


def train(
    scenario="indoor",
    total_timesteps: int = 200_000,
    seed: int = 0,
    out: str | Path | None = None,
    n_envs: int | None = None,
    max_cycles: int = 100,
    tensorboard: bool = False,
    checkpoint_every: int | None = None,
    *,
    num_envs: int | None = None,
    backend: str = "engine",
    n_cpus: int = 0,
    ppo_kwargs: dict | None = None,
    normalize: bool = True,
    centralized_critic: bool = False,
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
        PPO's seed and the first env reset seed (world ``k`` gets ``seed + k``); in
        ``[0, 2**32 - 1]``, the range of SB3's seeding.
    out : str or Path, optional
        Folder for ``policy.npz``, ``model.zip``, ``vecnormalize.pkl``, the learning curve
        (CSV + PNG), checkpoints and TensorBoard logs. ``None``: nothing is written.
    n_envs : int, optional
        The former name of ``num_envs`` (give one of them; default 2).
    max_cycles : int
        Episode length (env steps).
    tensorboard : bool
        Write TensorBoard logs to ``out`` (needs ``tensorboard``).
    checkpoint_every : int, optional
        Save ``out/checkpoints/model_<steps>_steps.zip`` every that many agent-steps (>= 1).
    num_envs : int, optional
        Worlds stepped together (each gives ``n_r`` slots; default 2): a rollout is
        ``n_steps * num_envs * n_r`` agent-steps.
    backend : str
        ``"engine"`` (the batched vector engine, :mod:`baselines.engine_vec_env`) or
        ``"supersuit"`` (``num_envs`` parallel-env copies concatenated by SuperSuit).
    n_cpus : int
        SuperSuit ``num_cpus`` (``backend="supersuit"`` only): 0 or 1 steps the copies in this
        process (reproducible); 2 or more uses worker processes (SuperSuit then seeds worker
        ``w``'s copy ``j`` with ``seed + w + j``, so copies share seeds when
        ``num_envs > n_cpus``). On a 2-core machine the main process's PPO update competes
        with the workers; in-process was faster here.
    ppo_kwargs : dict, optional
        Replace entries of :data:`PPO_DEFAULTS` (or add any ``PPO`` argument).
    normalize : bool
        Wrap in ``VecNormalize`` (observations and rewards).
    centralized_critic : bool
        MAPPO-style: the value function also sees the world's ``state()``, the actor only the
        robot's own observation (:mod:`baselines.central_critic`; ``backend="engine"`` only).
        ``policy.npz`` holds the actor, which acts on the plain env.
    torch_threads : int, optional
        Torch threads while training (restored afterwards); ``None`` leaves torch's setting
        (every core). The env's kernels (numba) run during the rollout and torch's during the
        update, one after the other, so both may use every core without oversubscribing them;
        with the default minibatch of 256 one torch thread is faster (docs/TRAINING.md).
    progress_bar : bool
        Show a progress bar (SB3's with ``rich`` installed, else tqdm).
    verbose : int
        SB3 verbosity.
    **overrides
        Env options (``reward``, ``team_reward``, ``failures``) and Scenario fields, passed to
        ``infogather_v0.vector_env`` (or ``parallel_env``).

    Raises
    ------
    ValueError
        An argument of the wrong type (``n_envs='2'``, ``seed=1.5``, ``normalize='no'``) or out of
        its range, named, before any env is built.

    Returns
    -------
    stable_baselines3.PPO
        The trained model; ``model.learning_curve`` holds the learning-curve rows,
        ``model.get_env()`` the (open) vector env.
    """
    torch, sb3, _ = require_rl()
    from stable_baselines3.common.vec_env import VecNormalize

    n_envs, seed, n_cpus = _check_train_args(total_timesteps, seed, n_envs, num_envs, backend,
                                             n_cpus, max_cycles, torch_threads, verbose)
    tensorboard, normalize, centralized_critic, progress_bar = (
        check_bool(name, value) for name, value in (
            ("tensorboard", tensorboard), ("normalize", normalize),
            ("centralized_critic", centralized_critic), ("progress_bar", progress_bar)))
    if centralized_critic and backend != "engine":
        raise ValueError("centralized_critic: needs backend='engine' (the engine appends each "
                         f"world's state() to the observations), got backend={backend!r}")
    checkpoint_every = check_checkpoint_every(checkpoint_every)
    out = Path(out) if out is not None else None
    if tensorboard and out is None:
        raise ValueError("tensorboard: needs out= (logs go to out)")
    if checkpoint_every and out is None:
        raise ValueError("checkpoint_every: needs out= (checkpoints go to out/checkpoints)")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)

    if backend == "engine":
        # truncation counts as terminal (module docstring): no TimeLimit bootstrap
        vec = make_engine_vec_env(scenario, num_envs=int(n_envs), seed=None,
                                  max_cycles=max_cycles, bootstrap_truncation=False,
                                  critic_state=centralized_critic, **overrides)
    else:
        vec = make_vec_env(scenario, n_envs=int(n_envs), seed=None, max_cycles=max_cycles,
                           n_cpus=int(n_cpus), **overrides)
    sc = vec.scenario
    hp = {**PPO_DEFAULTS, **(ppo_kwargs or {})}
    if normalize:
        vec = VecNormalize(vec, norm_obs=True, norm_reward=True, gamma=hp["gamma"])
    num_envs = vec.num_envs
    rollout = hp["n_steps"] * num_envs
    hp["batch_size"] = minibatch_size(hp["batch_size"], rollout)
    policy = "MlpPolicy"
    if centralized_critic:
        from .central_critic import CentralCriticPolicy

        policy = CentralCriticPolicy
        actor_dim = vec.get_attr("actor_dim", [0])[0]
        hp["policy_kwargs"] = {**hp.get("policy_kwargs", {}), "actor_dim": actor_dim}
    model = sb3.PPO(
        policy, vec, seed=int(seed), verbose=verbose, device="cpu",
        tensorboard_log=str(out) if tensorboard else None, **hp,
    )
    planned = -(-int(total_timesteps) // rollout) * rollout  # SB3 learns in whole rollouts
    curve, cbs, sb3_bar = make_callbacks(
        out, checkpoint_every, num_envs, sc.n_robots, planned, progress_bar
    )
    t0 = time.perf_counter()
    with callbacks.torch_threads(torch_threads):
        model.learn(int(total_timesteps), callback=cbs, progress_bar=sb3_bar,
                    tb_log_name="ppo")
    wall = time.perf_counter() - t0
    env_options = {"max_cycles": int(max_cycles),
                   **{k: v for k, v in overrides.items() if k in ENV_OPTIONS}}
    model.learning_curve = curve.rows
    model.scenario, model.env_options = sc, env_options
    model.train_stats = _train_stats(model, scenario, seed, n_envs, backend, centralized_critic, hp,
                                     max_cycles, overrides, wall, torch_threads or torch.get_num_threads())
    if out is not None:
        model.save(out / "model.zip")
        if normalize:
            vec.save(str(out / VECNORMALIZE_FILE))
        export_policy(model, out / POLICY_FILE, sc, env_options,
                      vecnormalize=vec if normalize else None)
        _write_curve(curve.rows, out)
        (out / "train.json").write_text(json.dumps(model.train_stats, indent=2))
    return model


def _train_stats(model, scenario, seed, n_envs, backend, centralized_critic, hp, max_cycles,
                 overrides, wall, torch_threads) -> dict:
    """``model.train_stats`` (``train.json``): what the run was and how fast it went."""
    return {
        "scenario": scenario if isinstance(scenario, str) else "custom",
        "total_timesteps": int(model.num_timesteps),
        "env_steps": int(model.num_timesteps) // model.scenario.n_robots,
        "seed": int(seed),
        "n_envs": int(n_envs),
        "backend": backend,
        "centralized_critic": centralized_critic,
        "hyperparameters": {k: v if isinstance(v, (bool, int, float, str)) else repr(v)
                            for k, v in hp.items()},
        "max_cycles": int(max_cycles),
        "overrides": {k: repr(v) for k, v in overrides.items()},
        "wall_time_s": wall,
        "fps_agent_steps": model.num_timesteps / wall,
        "torch_threads": torch_threads,
    }


def _check_train_args(total_timesteps, seed, n_envs, num_envs, backend, n_cpus, max_cycles,
                      torch_threads, verbose) -> tuple[int, int, int]:
    """:func:`train`'s integer arguments checked (``ValueError`` naming one); ``(n_envs, seed, n_cpus)``."""
    check_int("total_timesteps", total_timesteps, 1)
    check_int("max_cycles", max_cycles, 1)
    check_int("verbose", verbose, 0, 2)
    if torch_threads is not None:
        check_int("torch_threads", torch_threads, 1, 4096)
    given = {k: check_int(k, v, 1) for k, v in (("n_envs", n_envs), ("num_envs", num_envs))
             if v is not None}
    if len(set(given.values())) > 1:
        raise ValueError(f"n_envs, num_envs: give one of them, got {n_envs!r} and {num_envs!r}")
    n_envs = next(iter(given.values()), 2)
    seed = check_int("seed", seed, 0, SB3_MAX_SEED)  # PPO's seed (32 bits); worlds get seed + k
    if backend not in BACKENDS:
        raise ValueError(f"backend: must be one of {BACKENDS}, got {backend!r}")
    n_cpus = check_int("n_cpus", n_cpus, 0, max(n_envs, 1))
    if backend == "engine" and n_cpus > 1:
        raise ValueError("n_cpus: worker processes are SuperSuit's (backend='supersuit'); the "
                         f"engine steps every world in this process, got n_cpus={n_cpus!r}")
    return n_envs, seed, n_cpus


def _write_curve(rows: list[dict], out: Path) -> None:
    """``learning_curve.csv`` and ``learning_curve.png`` (reward and final entropy)."""
    keys = ("timesteps", "episode", "mean_reward", "final_entropy_bits")
    with open(out / "learning_curve.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    plot_learning_curve(rows, out / "learning_curve.png")


def _policy_factory(policy, trust_pickle: bool = False):
    """``(name, make(env, episode_seed), uses_torch)`` for a policy by name or path, or in memory.

    Names and paths go through the registry (:func:`infogather_env.registry.policy_factory`: a
    registered policy, a saved policy, ``module:factory``). A saved or trained policy is bound to
    each env with ``check(env)`` before it acts, which refuses another observation layout or width.
    """
    if isinstance(policy, (str, Path)):
        factory = registry.policy_factory(str(policy), trust_pickle=trust_pickle)
        if not isinstance(factory, registry.CheckpointPolicy):
            return str(policy), factory, False
        path = Path(policy)
        return "ppo", factory, not (path.suffix == ".npz" or (path / POLICY_FILE).is_file())
    if isinstance(policy, (SharedPPOPolicy, DataOnlyPolicy)):
        loaded = policy
    elif hasattr(policy, "predict") and hasattr(policy, "policy"):
        loaded = SharedPPOPolicy.from_model(policy)
    else:
        raise ValueError(
            f"policy: must be a baseline name {BASELINES}, a saved policy's path or a PPO "
            f"model, got {policy!r}"
        )
    return "ppo", lambda env, s: loaded.check(env), not isinstance(loaded, DataOnlyPolicy)


def evaluate(
    policy,
    scenario="indoor",
    episodes: int = 5,
    seed: int = 1000,
    max_cycles: int = 100,
    *,
    trust_pickle: bool = False,
    **overrides,
) -> dict:
    """Roll out a policy on ``episodes`` seeded episodes (seeds ``seed .. seed + episodes - 1``).

    Built on :func:`infogather_env.rollout.evaluate`.

    Parameters
    ----------
    policy : str, Path, DataOnlyPolicy, SharedPPOPolicy or stable_baselines3.PPO
        A saved policy's path (``policy.npz``, read without pickle; SB3's ``model.zip``, with
        ``trust_pickle=True`` only; or their folder, whose ``policy.npz`` is preferred:
        :func:`baselines.policy_io.load_policy`), a baseline's name (``"gradient"``,
        ``"random"``, ``"static"``, ``"lawnmower"``), or a policy in memory. A saved or
        trained policy is refused (``ValueError``) by an env of another observation layout.
    scenario : str or Scenario
    episodes : int
    seed : int
        Episode ``e`` resets with ``seed + e`` (``RandomPolicy`` is seeded the same way), the
        same for every policy.
    max_cycles : int
    trust_pickle : bool
        Allow loading SB3's ``model.zip`` and ``vecnormalize.pkl``, which unpickles (runs code
        from the files): only for files you made yourself.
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
    if isinstance(episodes, bool) or int(episodes) < 1:
        raise ValueError(f"episodes: must be a positive integer, got {episodes!r}")
    name, make, uses_torch = _policy_factory(policy, trust_pickle)
    threads = callbacks.torch_threads(1) if uses_torch else contextlib.nullcontext()
    with threads:
        return rollout.evaluate(make, scenario=scenario, episodes=int(episodes), seed=int(seed),
                                name=name, max_cycles=max_cycles, **overrides)


def compare(policies: dict, **evaluate_kwargs) -> dict[str, dict]:
    """:func:`evaluate` every ``{label: policy}`` with the same arguments (and so seeds)."""
    return {label: evaluate(p, **evaluate_kwargs) for label, p in policies.items()}
