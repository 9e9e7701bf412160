import numpy as np
import pytest

from infogather_env import bench, cli, information
from infogather_env.env import InfoGatherEnv
from infogather_env.paper import BaselinePolicy


def test_bench_command_runs_with_tiny_sizes(capsys):
    rc = cli.main(["bench", "--scenarios", "indoor,swarm100,indoor@12", "--samples", "24",
                   "--repeats", "1", "--set", "n_robots=6"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "floor ms" in out and "x floor" in out and "us/robot" in out
    lines = [ln.split() for ln in out.splitlines() if ln.startswith(("indoor", "swarm100"))]
    assert [ln[0] for ln in lines] == ["indoor@24", "swarm100@24", "indoor@12"]
    assert [ln[4] for ln in lines] == ["24", "24", "12"]  # n_x = n_y of each row


@pytest.mark.parametrize("argv", [["--repeats", "0"], ["--scenarios", ""], ["--scenarios", "indoor@x"]])
def test_bench_command_refuses_bad_arguments(argv, capsys):
    assert cli.main(["bench", *argv]) == 2
    assert "error" in capsys.readouterr().err


def test_bench_scenario_reports_times_and_ratios():
    r = bench.bench_scenario("outdoor", repeats=1, samples=16, env_steps=True, warmup=1,
                             policy_factory=BaselinePolicy("gradient"))
    assert r["nx"] == r["ny"] == 16 and r["n_cells"] == 58
    for key in ("floor_s", "inference_s", "env_step_s", "inference_ratio", "env_step_ratio",
                "inference_us_per_robot", "floor_us_per_robot"):
        assert np.isfinite(r[key]) and r[key] > 0
    assert r["inference_ratio"] == r["inference_s"] / r["floor_s"]
    assert r["inference_us_per_robot"] == pytest.approx(1e6 * r["inference_s"] / 5)


@pytest.mark.parametrize("V", [2, 3])
def test_floor_does_the_shapes_of_work_prepare_does(V, monkeypatch):
    """The floor's products have the shapes of prepare's dense product and of its reduction,
    write into preallocated outputs, and compute what they claim."""
    # the floor is the dense formulation's: without the compiled factored chain (numba)
    monkeypatch.setitem(information._KERNELS, "factored", None)
    env = InfoGatherEnv("indoor", n_state_samples=40, n_obs_samples=30, n_values=V)
    env.reset(seed=0)
    sc = env.scenario
    seen = []
    real = np.matmul

    def spy(a, b, *args, **kw):
        seen.append((a.shape[-2:], b.shape[-2:]))
        return real(a, b, *args, **kw)

    monkeypatch.setattr(information.np, "matmul", spy)
    env._sampled_consensus()
    monkeypatch.setattr(information.np, "matmul", real)
    width = bench._reduction_width(env)
    inner = sc.n_cells * (V - 1) + 1
    # prepare: the (n_x, inner + shift column) @ (.., n_y) product and the (n_x, n_y) @ (n_y, width)
    # reduction onto the footprint's observations
    assert ((40, inner + 1), (inner + 1, 30)) in seen
    assert ((40, 30), (30, width)) in seen
    arrays = bench.floor_arrays(sc.n_robots, 40, 30, sc.n_cells, V, width, np.random.default_rng(1))
    assert arrays["h"].shape == (sc.n_robots, 40, inner)
    assert arrays["d"].shape == (sc.n_robots, inner, 30)
    assert arrays["y"].shape == (sc.n_robots, 30, width)
    for batch in (None, 2):
        ids = {k: id(v) for k, v in arrays.items()}
        bench.floor_kernels(arrays, batch)
        assert {k: id(v) for k, v in arrays.items()} == ids  # outputs preallocated, reused
        last = np.exp(arrays["h"][-1] @ arrays["d"][-1])
        x = arrays["buffer"][0] if batch is None else arrays["buffer"][-1]
        np.testing.assert_allclose(x, last)
        red = arrays["reduced"][0] if batch is None else arrays["reduced"][-1]
        np.testing.assert_allclose(red, last @ arrays["y"][-1])


# --------------------------------------------------------------------------- vector engine rows
def test_bench_num_envs_prints_vector_rows_beside_the_floor_per_agent(capsys, monkeypatch):
    seen = []
    real = bench.floor_time
    monkeypatch.setattr(bench, "floor_time", lambda n, *a, **k: seen.append(n) or real(n, *a, **k))
    rc = cli.main(["bench", "--num-envs", "1,3", "--vector-scenario", "indoor@12",
                   "--vector-steps", "2", "--repeats", "1", "--set", "n_robots=4"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "agent-steps/s" in out and "floor us/a" in out and "x floor" in out
    assert "load average" in out
    rows = [ln.split() for ln in out.splitlines() if ln.startswith("indoor@12")]
    assert [(r[2], r[3], r[4]) for r in rows] == [("1", "4", "12"), ("3", "12", "12")]
    assert seen == [4, 12]  # the floor is measured for every robot of every world
    assert not any(ln.startswith("indoor ") for ln in out.splitlines())  # no single-env table


def test_vector_bench_reports_consistent_rates():
    r = bench.vector_bench(2, "indoor", samples=10, steps=2, repeats=1, overrides={"n_robots": 3})
    assert (r["num_envs"], r["n_robots"], r["nx"], r["dtype"]) == (2, 3, 10, "float64")
    for key in ("step_s", "agent_steps_per_s", "us_per_agent_step", "floor_us_per_agent", "ratio"):
        assert np.isfinite(r[key]) and r[key] > 0
    assert r["agent_steps_per_s"] == pytest.approx(6 / r["step_s"])
    assert r["us_per_agent_step"] == pytest.approx(1e6 / r["agent_steps_per_s"])
    assert r["ratio"] == pytest.approx(r["us_per_agent_step"] / r["floor_us_per_agent"])
    r32 = bench.vector_bench(1, "indoor", samples=10, steps=1, repeats=1,
                             overrides={"n_robots": 2, "dtype": "float32"})
    assert r32["dtype"] == "float32"


def test_bench_peers_rows_are_printed(capsys, monkeypatch):
    from infogather_env import bench_peers

    budgets = []
    row = {"peer": "pursuit", "env": "sisl.pursuit", "status": "not installed (pettingzoo)"}
    monkeypatch.setattr(bench_peers, "peer_rows", lambda seconds: budgets.append(seconds) or [row])
    assert cli.main(["bench", "--num-envs", "1", "--vector-scenario", "indoor@8", "--vector-steps",
                     "1", "--repeats", "1", "--set", "n_robots=2", "--peers",
                     "--peers-seconds", "0.5"]) == 0
    out = capsys.readouterr().out
    assert budgets == [0.5]
    assert "pursuit" in out and "not installed (pettingzoo)" in out and "indoor@8" in out


@pytest.mark.parametrize("argv", [["--num-envs", "0"], ["--num-envs", "a,2"], ["--num-envs", ","],
                                  ["--num-envs", "2", "--vector-steps", "0"],
                                  ["--num-envs", "2", "--vector-scenario", "indoor@x"],
                                  ["--num-envs", "2", "--peers", "--peers-seconds", "0"]])
def test_bench_refuses_bad_vector_arguments(argv, capsys):
    assert cli.main(["bench", *argv]) == 2
    assert "error" in capsys.readouterr().err
