"""Command line: ``infogather run | sweep | train | eval | bench``.

Every subcommand takes ``--set FIELD=VALUE`` (repeatable) to override Scenario fields.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["main", "build_parser"]


def _add_common(p: argparse.ArgumentParser, scenario: bool = True) -> None:
    if scenario:
        p.add_argument("scenario", help="preset name: indoor, outdoor, swarm100, swarm100_spread")
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
        help="override a Scenario field (repeatable), e.g. --set n_consensus_rounds=10",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="infogather", description="Distributed robotic sensor networks (Julian et al. 2012)."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run one episode: entropy plot, GIF, CSV")
    _add_common(run)
    run.add_argument("--policy", default="gradient", help="gradient, random, static, lawnmower")
    run.add_argument("--steps", type=int, default=100)
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--out", default="runs/run")
    run.add_argument("--no-gif", action="store_true", help="skip the animation")
    run.add_argument("--centralized", action=argparse.BooleanOptionalAction, default=True,
                     help="track the exact centralized reference (default on)")

    sweep = sub.add_parser("sweep", help="Monte Carlo runs over consensus round sizes")
    _add_common(sweep)
    sweep.add_argument("--rounds", default="0,3,10", help="comma-separated n_consensus_rounds")
    sweep.add_argument("--runs", type=int, default=10)
    sweep.add_argument("--steps", type=int, default=100)
    sweep.add_argument("--jobs", type=int, default=1)
    sweep.add_argument("--backend", choices=("local", "ray"), default="local")
    sweep.add_argument("--address", default=None, help="Ray cluster address (backend ray)")
    sweep.add_argument("--policy", default="gradient")
    sweep.add_argument("--seed", type=int, default=0, help="first seed; run r uses seed + r")
    sweep.add_argument("--centralized", action=argparse.BooleanOptionalAction, default=False,
                       help="also track and store the exact centralized reference")
    sweep.add_argument("--out", default="runs/sweep")

    train = sub.add_parser("train", help="train PPO with one shared policy (SuperSuit + SB3)")
    _add_common(train)
    train.add_argument("--timesteps", type=int, default=100_000)
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--out", default="runs/train")
    train.add_argument("--max-cycles", type=int, default=100)
    train.add_argument("--envs", type=int, default=2, help="vectorized env copies")
    train.add_argument("--tensorboard", action="store_true")
    train.add_argument("--reward", choices=("utility", "entropy_drop"), default="utility")
    train.add_argument("--checkpoint-every", type=int, default=None, metavar="STEPS",
                       help="save a checkpoint every STEPS agent-steps (a positive integer)")

    ev = sub.add_parser("eval", help="evaluate a saved model against baselines")
    _add_common(ev, scenario=False)
    ev.add_argument("model", help="a trained policy (DIR/policy.npz, read without pickle; or "
                    "its folder; or SB3's model.zip, for your own runs only), or a baseline name")
    ev.add_argument("--scenario", default="indoor")
    ev.add_argument("--against", default="gradient,random,lawnmower")
    ev.add_argument("--episodes", type=int, default=5)
    ev.add_argument("--seed", type=int, default=1000)
    ev.add_argument("--max-cycles", type=int, default=100)
    ev.add_argument("--out", default=None, help="directory for the table and the plot")
    ev.add_argument("--reward", choices=("utility", "entropy_drop"), default="utility")

    bench = sub.add_parser("bench", help="time the inference step and the env step vs the floor")
    _add_common(bench, scenario=False)
    bench.add_argument("--scenarios", default=None,
                       help="single-env rows, e.g. indoor,outdoor,swarm100,indoor@100 (the default "
                       "unless --num-envs is given)")
    bench.add_argument("--num-envs", default=None, metavar="N,N,...",
                       help="also time vector_env with these numbers of worlds, e.g. 1,16,64,256")
    bench.add_argument("--vector-scenario", default="indoor@100", metavar="NAME[@N]",
                       help="the scenario of the --num-envs rows")
    bench.add_argument("--vector-steps", type=int, default=10, help="timed steps per --num-envs row")
    bench.add_argument("--peers", action="store_true",
                       help="also time peer environments (PettingZoo, MPE2, VMAS: the [bench] extra)")
    bench.add_argument("--peers-seconds", type=float, default=None,
                       help="wall-clock budget per peer (default 2)")
    bench.add_argument("--repeats", type=int, default=5)
    bench.add_argument("--samples", type=int, default=None, help="override n_x = n_y")
    bench.add_argument("--env-steps", action=argparse.BooleanOptionalAction, default=True,
                       help="also time a full env step under GradientPolicy")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``infogather`` console script."""
    args = build_parser().parse_args(argv)
    try:
        if args.command == "run":
            from .runner import run_command

            return run_command(args)
        if args.command == "sweep":
            from .sweep import sweep_command

            return sweep_command(args)
        if args.command == "bench":
            from .bench import bench_command

            return bench_command(args)
        from baselines.ppo_cli import eval_command, train_command

        return train_command(args) if args.command == "train" else eval_command(args)
    except ValueError as err:
        print(f"infogather {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
