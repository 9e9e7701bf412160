"""Fig. 13 at scale: three releases x seven consensus round sizes, sensors drawn anew per run.

Runs ``infogather_env.sweep.run_sweep`` (cached, resumable; ``--backend ray`` for Ray) for
``swarm100`` (all robots released at one point), ``swarm100_staggered`` (one robot per step) and
``swarm100_spread`` (spread along the bottom edge), ``n_pi = 0, 1, 2, 5, 10, 20, 50``, with
``resample_sensors=True`` (Sec. V-D: "for each run, the heterogeneous sensors were randomly
selected"), and prints the mean entropy with 95 % intervals at the paper's snapshots
``k = 100, 150, 200``; the sweeps' ``summary.csv`` and ``sweep.png`` are in ``OUT/<preset>``.

    python examples/fig13_at_scale.py --runs 20 --jobs 2 --out runs/fig13_at_scale
    python examples/fig13_at_scale.py --runs 20 --samples 200 --backend ray --jobs 8   # n_x = n_y = 200
    python examples/fig13_at_scale.py --runs 5 --samples 500                          # full size
"""

from __future__ import annotations

import argparse
from pathlib import Path

from baselines import POLICIES
from infogather_env.sweep import run_sweep

PRESETS = ("swarm100", "swarm100_staggered", "swarm100_spread")
ROUNDS = (0, 1, 2, 5, 10, 20, 50)
SNAPSHOTS = (100, 150, 200)


def main(argv=None) -> None:
    """Run the three sweeps and print the snapshot table (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--samples", type=int, default=None, help="n_x = n_y (default: the preset's 500)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--backend", default="local", choices=("local", "ray"))
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--rounds", default=",".join(map(str, ROUNDS)))
    ap.add_argument("--out", default="runs/fig13_at_scale")
    args = ap.parse_args(argv)
    overrides = {"resample_sensors": True}
    if args.samples is not None:
        overrides.update(n_state_samples=args.samples, n_obs_samples=args.samples)
    rounds = [int(r) for r in args.rounds.split(",")]
    for preset in args.presets.split(","):
        rows = run_sweep(preset, rounds, args.runs, args.steps, Path(args.out) / preset,
                         jobs=args.jobs, backend=args.backend, overrides=overrides,
                         policy_factory=POLICIES["gradient"])
        print(f"\n{preset}: mean entropy [bits] (95 % interval) over {args.runs} runs")
        print("n_pi  " + "  ".join(f"k={k:<18}" for k in SNAPSHOTS if k <= args.steps))
        for nr in rounds:
            cells = []
            for k in SNAPSHOTS:
                row = next((r for r in rows if r["n_consensus_rounds"] == nr and r["step"] == k), None)
                if row is not None:
                    lo, hi = row["ci_low"], row["ci_high"]
                    cells.append(f"{row['mean_entropy_bits']:5.2f} [{lo:.2f}, {hi:.2f}]")
            print(f"{nr:<5} " + "  ".join(f"{c:<20}" for c in cells))


if __name__ == "__main__":
    main()
