"""Command line: ``infogather run | sweep | train | eval | bench``.

Every subcommand takes ``--set FIELD=VALUE`` (repeatable) to override Scenario fields. Bad input
ends with a one-line message naming what was wrong and exit code 2, before anything long starts.
The command line is the one place that turns a policy's name (``baselines.POLICIES``) or a saved
model's path into the policy factory the runner, the sweep and the benchmark take.
"""

from __future__ import annotations

import argparse
import hashlib
import signal
import sys
from pathlib import Path

__all__ = ["main", "build_parser", "policy_factory", "CheckpointPolicy"]


class CheckpointPolicy:
    """A policy factory ``(env, seed=None) -> policy`` for a trained model saved on disk.

    Identified in a sweep's run keys by the SHA-256 of the files it is loaded from: a
    directory's regular files, or a model file and the ``vecnormalize.pkl`` beside it. The key
    does not depend on ``trust_pickle``, which changes what may be read, not what a run does.

    Parameters
    ----------
    path : str or Path
        A training run's directory (its ``policy.npz``, else its ``model.zip``), its
        ``policy.npz``, or its ``model.zip``.
    trust_pickle : bool
        Allow SB3's ``model.zip`` and ``vecnormalize.pkl``, whose loading unpickles (runs code
        from the files): ``--trust-pickle``.
    """

    def __init__(self, path, trust_pickle: bool = False):
        self.path = Path(path)
        if not self.path.exists():
            raise ValueError(f"policy: no saved model at {str(self.path)!r}")
        if not isinstance(trust_pickle, bool):
            raise ValueError(f"trust_pickle: must be True or False, got {trust_pickle!r}")
        self.trust_pickle = trust_pickle
        self._key = None

    def _files(self) -> list[Path]:
        if self.path.is_dir():
            return sorted(p for p in self.path.iterdir() if p.is_file())
        stats = self.path.parent / "vecnormalize.pkl"
        return [self.path] + ([stats] if stats.exists() else [])

    @property
    def policy_key(self) -> dict:
        """``{"checkpoint_sha256": ...}`` over the names and contents of the model's files."""
        if self._key is None:
            h = hashlib.sha256()
            for f in self._files():
                h.update(f.name.encode() + b"\0")
                with open(f, "rb") as fh:
                    for block in iter(lambda: fh.read(1 << 20), b""):
                        h.update(block)
            self._key = {"checkpoint_sha256": h.hexdigest()}
        return self._key

    def __call__(self, env, seed: int | None = None):
        """Load the policy and bind it to ``env`` (deterministic: ``seed`` is unused).

        ``baselines.policy_io.load_policy``, then ``check(env)``: an env whose observation
        layout or width is not the policy's is refused (``ValueError``) before the first action.
        """
        from baselines.policy_io import load_policy

        return load_policy(self.path, trust_pickle=self.trust_pickle).check(env)

    def __repr__(self) -> str:
        return f"CheckpointPolicy({str(self.path)!r})"


def policy_factory(spec: str, trust_pickle: bool = False):
    """The policy factory for ``--policy NAME|PATH``: a baseline's name, else a saved model.

    ``trust_pickle`` (``--trust-pickle``) is passed to :class:`CheckpointPolicy`.
    """
    from baselines import POLICIES

    from .paper import BaselinePolicy

    if spec in POLICIES:
        return BaselinePolicy(spec)
    if not Path(spec).exists():
        raise ValueError(f"--policy: {spec!r} is neither a baseline ({', '.join(sorted(POLICIES))}) "
                         "nor a saved model's path")
    return CheckpointPolicy(spec, trust_pickle=trust_pickle)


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

    train = sub.add_parser("train", help="train PPO with one shared policy (SB3, engine or SuperSuit)")
    _add_common(train)
    train.add_argument("--timesteps", type=int, default=100_000)
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--out", default="runs/train")
    train.add_argument("--max-cycles", type=int, default=100)
    train.add_argument("--envs", type=int, default=2, help="vectorized env copies")
    train.add_argument("--num-envs", type=int, default=None, metavar="N",
                       help="worlds stepped together by the vector engine (replaces --envs)")
    train.add_argument("--tensorboard", action="store_true")
    train.add_argument("--reward", choices=("utility", "entropy_drop"), default="utility")
    train.add_argument("--checkpoint-every", type=int, default=None, metavar="STEPS",
                       help="save a checkpoint every STEPS agent-steps (a positive integer)")
    train.add_argument("--team-reward", action="store_true",
                       help="every robot gets the team's mean reward (env option team_reward)")
    train.add_argument("--centralized-critic", action="store_true",
                       help="MAPPO-style value function on the world's state() (engine only)")

    ev = sub.add_parser("eval", help="evaluate a saved model against baselines")
    _add_common(ev, scenario=False)
    ev.add_argument("model", help="a trained policy (DIR/policy.npz, read without pickle; or "
                    "its folder; or SB3's model.zip, with --trust-pickle, for your own runs "
                    "only), or a baseline name")
    ev.add_argument("--scenario", default="indoor")
    ev.add_argument("--against", default="gradient,random,lawnmower")
    ev.add_argument("--episodes", type=int, default=5)
    ev.add_argument("--seed", type=int, default=1000)
    ev.add_argument("--max-cycles", type=int, default=100)
    ev.add_argument("--out", default=None, help="directory for the table and the plot")
    ev.add_argument("--reward", choices=("utility", "entropy_drop"), default="utility")
    _add_trust_pickle(ev)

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


def _check_int(flag: str, value, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ValueError(f"{flag}: must be an integer in [{low}, {high}], got {value!r}")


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
    from .env import MEMORY_CAP_BYTES, _available_memory_bytes, memory_estimate_bytes
    from .scenarios import get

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
            _check_int("--" + dest.replace("_", "-"), value, low, high)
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
    from .bench import _parse_int_list, _parse_spec
    from .sweep import MAX_INT

    for flag, text, low in (("--num-envs", args.num_envs, 1), ("--swarm-scaling", args.swarm_scaling, 2)):
        if text is None:
            continue
        values = _parse_int_list(text, flag, low, "integers")
        if max(values) > MAX_INT:
            raise ValueError(f"{flag}: must be integers in [{low}, {MAX_INT}], got {text!r}")
        if flag == "--num-envs":
            try:
                name, samples = _parse_spec(args.vector_scenario, args.samples)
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
        from baselines.ppo_cli import eval_command, train_command

        return train_command(args) if args.command == "train" else eval_command(args)
    except ValueError as err:
        print(f"infogather {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"infogather {args.command}: interrupted; finished runs are kept (rerun to resume)",
              file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
