"""``infogather benchmark``: score policies on the task suite, print the table, write the results."""

from __future__ import annotations

import json
import re
from pathlib import Path

from .report import REFERENCE_FILE, format_table, plot_results, reference_rows, write_reference
from .runner import run_many
from .tasks import TASKS, get_task

__all__ = ["add_parser", "benchmark_command"]


def add_parser(sub) -> None:
    """The ``benchmark`` subcommand's arguments."""
    p = sub.add_parser("benchmark", help="score a policy on the versioned task suite against the "
                       "paper's gradient controller (held-out seeds, 95 %% intervals)")
    p.add_argument("--tasks", default=None, metavar="TASK,TASK",
                   help=f"versioned task names (default: all: {', '.join(TASKS)})")
    p.add_argument("--policy", default="gradient", metavar="NAME|PATH|module:factory",
                   help="a registered policy's name, a policy.npz, or module:factory; several "
                   "separated by commas")
    p.add_argument("--episodes", type=int, default=None,
                   help="episodes per task (default: the task's held-out seeds)")
    p.add_argument("--seed", type=int, default=None,
                   help="first seed (default: the task's held-out first seed)")
    p.add_argument("--out", default="runs/benchmark", help="directory for results.json and the figure")
    p.add_argument("--update-reference", action="store_true",
                   help="write the rows into the package's reference file (held-out seeds only)")
    p.add_argument("--list", action="store_true", help="list the tasks and exit")


def _label_dir(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(label).stem if "/" in label else label)


def benchmark_command(args) -> int:
    """Run the benchmark for every ``--policy``; one ``results.json`` and figure per policy."""
    if args.list:
        for key, task in TASKS.items():
            print(f"{key:<24}{task.episodes:>4} episodes x {task.steps:>3} steps  {task.description}")
        return 0
    tasks = None if args.tasks is None else [t.strip() for t in args.tasks.split(",") if t.strip()]
    if tasks is not None:
        if not tasks:
            raise ValueError("--tasks: give at least one task name")
        for t in tasks:
            get_task(t)
    specs = [p.strip() for p in args.policy.split(",") if p.strip()]
    if not specs:
        raise ValueError("--policy: give at least one policy")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out: {str(out)!r} exists and is not a directory")
    if args.update_reference and (args.episodes is not None or args.seed is not None):
        raise ValueError("--update-reference: the reference rows use the held-out seeds: drop "
                         "--episodes and --seed")
    reference = reference_rows(REFERENCE_FILE) if REFERENCE_FILE.exists() else None
    all_results = run_many(specs, tasks=tasks, episodes=args.episodes, seed=args.seed, progress=True)
    for spec, results in zip(specs, all_results):
        where = out if len(specs) == 1 else out / _label_dir(spec)
        where.mkdir(parents=True, exist_ok=True)
        (where / "results.json").write_text(json.dumps(results, indent=1) + "\n")
        plot_results(results, where / "entropy.png")
        print(format_table(results, reference))
        print(f"wrote {where / 'results.json'} and {where / 'entropy.png'}")
    if args.update_reference:
        print(f"updated {write_reference(all_results)}")
    return 0
