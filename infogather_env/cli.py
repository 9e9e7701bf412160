"""Command line: ``infogather run | sweep | train | eval | bench``.

Every subcommand takes ``--set FIELD=VALUE`` (repeatable) to override Scenario fields. Bad input
ends with a one-line message naming what was wrong and exit code 2, before anything long starts.
Policies and the ``train`` / ``eval`` commands come from the entry points that ``baselines`` (or
any other package) registers (:mod:`.registry`): this package never imports them. The command
line turns a policy's name, a saved model's path or ``module:factory`` into the policy factory
the runner, the sweep and the benchmark take.
"""

from __future__ import annotations

import argparse
import signal
import sys
from types import SimpleNamespace

from . import registry
from .registry import CheckpointPolicy
from .validation import check_int_in

__all__ = ["main", "build_parser", "policy_factory", "CheckpointPolicy"]


def policy_factory(spec: str, trust_pickle: bool = False):
    """The policy factory for ``--policy NAME|PATH|module:factory`` (:mod:`.registry`).

    ``trust_pickle`` (``--trust-pickle``) is passed to :class:`CheckpointPolicy`.
    """
    return registry.policy_factory(spec, trust_pickle=trust_pickle)


def _policy_of(args):
    """``--policy``'s factory for ``run`` and ``sweep``; a saved policy is loaded and checked early.

    A pickled file without ``--trust-pickle`` is refused before it is read, and the policy is
    bound once to an env of the command's scenario (after ``--set``), so that another
    observation layout is refused before anything runs (a sweep's grid points that change the
    layout are refused when their first run starts).
    """
    factory = policy_factory(args.policy, trust_pickle=args.trust_pickle)
    if isinstance(factory, CheckpointPolicy):
        from .env import InfoGatherEnv
        from .scenarios import parse_overrides

        env = InfoGatherEnv(scenario=args.scenario, max_cycles=1,
                            **parse_overrides(args.overrides))
        try:
            factory(env)
        finally:
            env.close()
    return factory


def _add_trust_pickle(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trust-pickle", action="store_true",
                   help="allow loading SB3's model.zip / vecnormalize.pkl, which unpickles (runs "
                   "code from the file): only for files you made yourself; policy.npz never needs it")


def _add_common(p: argparse.ArgumentParser, scenario: bool = True) -> None:
    if scenario:
        from .scenarios import names

        p.add_argument("scenario", help=f"preset name: {', '.join(names())}")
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
    run.add_argument("--policy", default="gradient",
                     help="gradient, random, static, lawnmower, or a saved policy's path "
                     "(policy.npz or its folder; SB3's model.zip with --trust-pickle)")
    run.add_argument("--steps", type=int, default=100)
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--out", default="runs/run")
    run.add_argument("--no-gif", action="store_true", help="skip the animation")
    run.add_argument("--centralized", action=argparse.BooleanOptionalAction, default=True,
                     help="track the exact centralized reference (default on)")
    _add_trust_pickle(run)

    sweep = sub.add_parser("sweep", help="Monte Carlo runs over a grid of Scenario fields")
    _add_common(sweep)
    sweep.add_argument("--grid", action="append", default=[], metavar="FIELD=V1,V2,...",
                       help="a Scenario field and its values (repeatable: the grid is the product)")
    sweep.add_argument("--rounds", default=None,
                       help="shorthand for --grid n_consensus_rounds=...; default 0,3,10 without --grid")
    sweep.add_argument("--runs", type=int, default=10)
    sweep.add_argument("--steps", type=int, default=100)
    sweep.add_argument("--jobs", type=int, default=1)
    sweep.add_argument("--backend", choices=("local", "ray"), default="local")
    sweep.add_argument("--address", default=None, help="Ray cluster address (backend ray)")
    sweep.add_argument("--policy", default="gradient",
                       help="a baseline's name or a saved policy's path (policy.npz or its folder; "
                       "SB3's model.zip with --trust-pickle)")
    sweep.add_argument("--seed", type=int, default=0, help="first seed; run r uses seed + r")
    sweep.add_argument("--centralized", action=argparse.BooleanOptionalAction, default=False,
                       help="also track and store the exact centralized reference")
    sweep.add_argument("--out", default="runs/sweep")
    _add_trust_pickle(sweep)

    common = SimpleNamespace(add_common=_add_common, add_trust_pickle=_add_trust_pickle)
    for command in registry.commands().values():  # train, eval, ...: registered by baselines
        command.add_parser(sub, common)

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
    bench.add_argument("--swarm-scaling", default=None, metavar="N,N,...",
                       help="also time whole steps of swarm100_spread grown to these sizes, e.g. "
                       "100,1000 (same density and same comm radius, vs the first size)")
    bench.add_argument("--swarm-steps", type=int, default=5, help="timed steps per --swarm-scaling size")
    bench.add_argument("--contacts", type=int, nargs="?", const=64, default=None, metavar="N",
                       help="also time the indoor robots driven into contact: the single env and "
                       "vector_env(N) (default 64 worlds), with the physics' share")
    bench.add_argument("--peers", action="store_true",
                       help="also time peer environments (PettingZoo, MPE2, VMAS: the [bench] extra)")
    bench.add_argument("--peers-seconds", type=float, default=None,
                       help="wall-clock budget per peer (default 2)")
    bench.add_argument("--repeats", type=int, default=5)
    bench.add_argument("--samples", type=int, default=None, help="override n_x = n_y")
    bench.add_argument("--env-steps", action=argparse.BooleanOptionalAction, default=True,
                       help="also time a full env step under GradientPolicy")

    from .benchmark.command import add_parser as add_benchmark_parser

    add_benchmark_parser(sub)
    return parser


def _check_bench(args) -> None:
    from .scenarios import get, parse_overrides

    if isinstance(args.repeats, bool) or args.repeats < 1:
        raise ValueError(f"--repeats: must be an integer >= 1, got {args.repeats}")
    if args.samples is not None and args.samples < 1:
        raise ValueError(f"--samples: must be an integer >= 1, got {args.samples}")
    from .bench import scenario_specs

    specs = scenario_specs(args)
    overrides = parse_overrides(args.overrides)
    for name, _ in specs:
        get(name, **overrides)  # names an unknown preset or a bad field
    _check_bench_lists(args, overrides)


def _int_bounds(args) -> dict[str, tuple[int, int]]:
    """``dest -> (low, high)`` of the integer flags of ``args.command``.

    Counts fit an int64; a sweep's runs and an evaluation's episodes are planned (and kept) up
    front, so they are bounded by ``sweep.MAX_RUNS``; every seed a command uses fits an int64
    (``--seed`` up to ``2**63 - runs``), or SB3's 32-bit seed for ``train``.
    """
    from .sweep import MAX_INT, MAX_JOBS, MAX_RUNS

    bounds = {name: (1, MAX_INT) for name in (
        "steps", "timesteps", "max_cycles", "envs", "samples", "vector_steps", "swarm_steps",
        "repeats")}
    bounds.update(runs=(1, MAX_RUNS), episodes=(1, MAX_RUNS), jobs=(1, MAX_JOBS), seed=(0, MAX_INT))
    if args.command == "train":
        bounds.update(num_envs=(1, MAX_INT), seed=(0, 2**32 - 1))
    used = getattr(args, "runs", None) or getattr(args, "episodes", None)
    if isinstance(used, int) and not isinstance(used, bool) and 1 <= used <= MAX_RUNS:
        bounds["seed"] = (0, MAX_INT - used + 1)
    return bounds


def _check_worlds(flag: str, worlds: int, scenario: str, overrides: dict) -> None:
    """Refuse more worlds of ``scenario`` than the available memory holds."""
    from .scenarios import get
    from .spec import MEMORY_CAP_BYTES, _available_memory_bytes, memory_estimate_bytes

    need = worlds * memory_estimate_bytes(get(scenario, **overrides))
    limit = _available_memory_bytes() or MEMORY_CAP_BYTES
    if need > limit:
        raise ValueError(f"{flag}: {worlds} worlds of {scenario} would allocate about "
                         f"{need / 2**30:.3g} GiB, more than the available {limit / 2**30:.3g} GiB")


def _check_args(args) -> None:
    """Refuse bad flags of any subcommand with a ValueError naming the flag, before any work."""
    from .scenarios import parse_overrides
    from .sweep import check_path

    overrides = parse_overrides(getattr(args, "overrides", None) or [])  # benchmark has no --set
    for dest, (low, high) in _int_bounds(args).items():
        value = getattr(args, dest, None)
        if value is not None:
            check_int_in(value, "--" + dest.replace("_", "-"), low, high)
    if getattr(args, "out", None) is not None:
        out = check_path("--out", args.out)
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out: {args.out} is a file, not a directory")
        if args.command == "run":
            for name in ("entropy.png", "episode.csv", "episode.npz", "episode.gif", "frame.png"):
                if (out / name).exists() and not (out / name).is_file():
                    raise ValueError(f"--out: {out / name} is not a file (run writes its "
                                     f"{name} there); remove it")
    if args.command == "train":
        worlds = args.envs if args.num_envs is None else args.num_envs
        _check_worlds("--num-envs" if args.num_envs is not None else "--envs", worlds,
                      args.scenario, overrides)
    peers = getattr(args, "peers_seconds", None)
    if peers is not None and not 0 < peers <= 3600:
        raise ValueError(f"--peers-seconds: must be in (0, 3600] seconds, got {peers}")


def _check_bench_lists(args, overrides: dict) -> None:
    """``--num-envs`` and ``--swarm-scaling``: when given, lists of integers in range."""
    from .bench import parse_int_list, parse_spec
    from .sweep import MAX_INT

    for flag, text, low in (("--num-envs", args.num_envs, 1), ("--swarm-scaling", args.swarm_scaling, 2)):
        if text is None:
            continue
        values = parse_int_list(text, flag, low, "integers")
        if max(values) > MAX_INT:
            raise ValueError(f"{flag}: must be integers in [{low}, {MAX_INT}], got {text!r}")
        if flag == "--num-envs":
            try:
                name, samples = parse_spec(args.vector_scenario, args.samples)
            except ValueError as err:
                raise ValueError(f"--vector-scenario: {err}") from None
            sized = {"n_state_samples": samples, "n_obs_samples": samples} if samples else {}
            _check_worlds(flag, max(values), name, {**sized, **overrides})


def _interrupt_on_sigterm() -> None:
    """Turn SIGTERM into KeyboardInterrupt, so that workers and claims are cleaned up."""
    def handler(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``infogather`` console script."""
    args = build_parser().parse_args(argv)
    try:
        _check_args(args)
        if args.command == "run":
            from .runner import run_command

            return run_command(args, _policy_of(args))
        if args.command == "sweep":
            from .sweep import sweep_command

            factory = _policy_of(args)
            if argv is None:  # the console script owns the process
                _interrupt_on_sigterm()
            return sweep_command(args, factory)
        if args.command == "benchmark":
            from .benchmark.command import benchmark_command

            return benchmark_command(args)
        if args.command == "bench":
            from .bench import bench_command

            _check_bench(args)
            return bench_command(args, policy_factory("gradient"))
        return registry.commands()[args.command].run(args)
    except ValueError as err:
        print(f"infogather {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"infogather {args.command}: interrupted; finished runs are kept (rerun to resume)",
              file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
