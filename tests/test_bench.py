import numpy as np

from infogather_env import bench, cli
from infogather_env.paper import BaselinePolicy


def test_bench_command_runs_with_tiny_sizes(capsys):
    rc = cli.main(["bench", "--scenarios", "indoor,swarm100", "--samples", "24", "--repeats", "1",
                   "--set", "n_robots=6"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "floor ms" in out and "x floor" in out
    lines = [ln for ln in out.splitlines() if ln.startswith(("indoor", "swarm100"))]
    assert len(lines) == 2


def test_bench_scenario_reports_times_and_ratios():
    r = bench.bench_scenario("outdoor", repeats=1, samples=16, env_steps=True, warmup=1,
                             policy_factory=BaselinePolicy("gradient"))
    assert r["nx"] == r["ny"] == 16 and r["n_cells"] == 58
    for key in ("floor_s", "inference_s", "env_step_s", "inference_ratio", "env_step_ratio"):
        assert np.isfinite(r[key]) and r[key] > 0
    assert r["inference_ratio"] == r["inference_s"] / r["floor_s"]
