"""The example scripts run end to end on tiny settings (their arguments, imports and outputs)."""

import csv
import importlib.util
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_fig13_at_scale_writes_one_summary_per_release(tmp_path, capsys):
    fig13 = load("fig13_at_scale")
    fig13.main(["--runs", "2", "--steps", "2", "--samples", "8", "--rounds", "0,2",
                "--presets", "swarm100,swarm100_staggered", "--out", str(tmp_path)])
    for preset in ("swarm100", "swarm100_staggered"):
        with open(tmp_path / preset / "summary.csv") as f:
            rows = list(csv.DictReader(f))
        # one row per (n_pi, step) with the step-0 prior: 10 cells of 1 bit
        assert sorted({(r["n_consensus_rounds"], r["step"]) for r in rows}) == [
            (n, k) for n in ("0", "2") for k in ("0", "1", "2")
        ]
        assert all(abs(float(r["mean_entropy_bits"]) - 10.0) < 1e-9 for r in rows if r["step"] == "0")
    assert "swarm100_staggered: mean entropy" in capsys.readouterr().out
