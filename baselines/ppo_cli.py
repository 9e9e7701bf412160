"""``infogather train`` and ``infogather eval``: the command line of :mod:`baselines.ppo`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from infogather_env.runner import prepare_out

from . import ppo
from .callbacks import check_checkpoint_every
from .ppo_plots import format_table, plot_entropy_curves, write_curves_csv, write_results_csv

__all__ = ["train_command", "eval_command"]


def _overrides(args) -> dict:
    from infogather_env.scenarios import parse_overrides

    return parse_overrides(getattr(args, "overrides", None) or [])


def train_command(args) -> int:
    """``infogather train SCENARIO --timesteps N --out DIR [...]``.

    Reads ``args.reward``, ``args.checkpoint_every``, ``args.num_envs`` (worlds of the vector
    engine; ``args.envs`` when it is None), ``args.team_reward`` and ``args.centralized_critic``
    too when the parser defines them.
    """
    # refuse bad arguments before anything is built or trained
    checkpoint_every = check_checkpoint_every(getattr(args, "checkpoint_every", None))
    overrides = _overrides(args)
    reward = getattr(args, "reward", None)
    if reward:
        overrides["reward"] = reward
    if getattr(args, "team_reward", False):
        overrides["team_reward"] = True
    num_envs = getattr(args, "num_envs", None)
    num_envs = args.envs if num_envs is None else num_envs
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"--num-envs: must be a positive integer, got {num_envs!r}")
    out = Path(args.out)
    prepare_out(out)  # a file, or a folder that cannot be written: refused before training
    print(f"training PPO (shared policy) on {args.scenario}: {args.timesteps} agent-steps, "
          f"{num_envs} worlds, seed {args.seed} -> {out}")
    model = ppo.train(
        args.scenario, total_timesteps=args.timesteps, seed=args.seed, out=out,
        num_envs=num_envs, max_cycles=args.max_cycles, tensorboard=args.tensorboard,
        checkpoint_every=checkpoint_every, progress_bar=True,
        centralized_critic=bool(getattr(args, "centralized_critic", False)), **overrides,
    )
    st = model.train_stats
    rows = model.learning_curve
    tail = rows[-max(len(rows) // 10, 1):] if rows else []
    print(f"done in {st['wall_time_s']:.1f} s ({st['fps_agent_steps']:.0f} agent-steps/s)")
    if tail:
        print(f"last {len(tail)} episodes: reward {np.mean([r['mean_reward'] for r in tail]):.4f}, "
              f"final entropy {np.mean([r['final_entropy_bits'] for r in tail]):.3f} bits")
    print(f"policy (data only, to evaluate and share): {out / ppo.POLICY_FILE}; SB3 model (to "
          f"resume training): {out / 'model.zip'}; learning curve: {out / 'learning_curve.png'}")
    model.get_env().close()
    return 0


def eval_command(args) -> int:
    """``infogather eval DIR/policy.npz --against gradient,random,lawnmower [...]``.

    ``DIR/policy.npz`` (or ``DIR``, whose ``policy.npz`` is preferred) is read without pickle;
    SB3's ``model.zip`` is accepted too, for your own runs, with ``--trust-pickle`` only
    (``args.trust_pickle``). The policy is loaded, and ``--out`` made, before any episode runs.
    Reads ``args.reward`` too when the parser defines it.
    """
    overrides = _overrides(args)
    if getattr(args, "reward", None):
        overrides["reward"] = args.reward
    against = [a.strip() for a in args.against.split(",") if a.strip()]
    for a in against:
        if a not in ppo.BASELINES:
            raise ValueError(f"--against: unknown baseline {a!r}; choose from {list(ppo.BASELINES)}")
    model = args.model
    is_baseline = model in ppo.BASELINES
    label = model if is_baseline else "ppo"
    if not is_baseline:  # the one loader: refuses a pickled file without --trust-pickle
        model = ppo.load_policy(model, trust_pickle=bool(getattr(args, "trust_pickle", False)))
    policies = {label: model, **{a: a for a in against if a != label}}
    if args.out is not None:
        out = Path(args.out)
    elif not is_baseline:
        p = Path(args.model)
        out = p if p.is_dir() else p.parent
    else:
        out = Path("runs/eval")
    prepare_out(out)
    kw = dict(scenario=args.scenario, episodes=args.episodes, seed=args.seed,
              max_cycles=args.max_cycles, **overrides)
    results = {}
    from tqdm import tqdm

    for lab, pol in tqdm(policies.items(), desc="eval", unit="policy"):
        results[lab] = ppo.evaluate(pol, **kw)
    print(f"{args.scenario}: {args.episodes} episodes, seeds {args.seed}..."
          f"{args.seed + args.episodes - 1}, {args.max_cycles} steps")
    print(format_table(results))
    write_results_csv(results, out / "eval.csv")
    write_curves_csv(results, out / "eval_curves.csv")
    plot_entropy_curves(results, out / "eval_entropy.png")
    print(f"wrote {out / 'eval.csv'}, {out / 'eval_curves.csv'} and {out / 'eval_entropy.png'}")
    return 0

