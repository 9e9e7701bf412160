import importlib.metadata
import math
import subprocess
import sys

import pytest

from infogather_env.bench import peers as bench_peers

# Tiny budgets: a few timed steps after a short warm-up; the wall budget is only a safety net.
BUDGET = dict(seconds=30.0, max_steps=5, warmup_steps=2)


def _check_ok_row(row, peer, n_agents, num_envs):
    assert row["status"] == "ok"
    assert row["peer"] == peer
    assert row["n_agents"] == n_agents
    assert row["num_envs"] == num_envs
    assert row["steps"] == BUDGET["max_steps"]
    # the accounting: one step is every agent of every world acting once
    assert row["agent_steps"] == row["steps"] * n_agents * num_envs
    for key in ("agent_steps_per_s", "us_per_agent_step", "wall_agent_steps_per_s"):
        assert math.isfinite(row[key]) and row[key] > 0, key
    assert row["us_per_agent_step"] == pytest.approx(1e6 / row["agent_steps_per_s"])
    assert row["agent_steps_per_s"] == pytest.approx(row["agent_steps"] / row["cpu_s"])
    assert row["wall_agent_steps_per_s"] == pytest.approx(row["agent_steps"] / row["wall_s"])


def _require(distribution):
    """Skip only when ``distribution`` is not installed: installed but not benchmarkable is a failure
    (a peer renamed its module), which ``importorskip`` would hide."""
    try:
        importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        pytest.skip(f"{distribution} is not installed (the [bench] extra)")


def test_pursuit_rate():  # PettingZoo is a core dependency: never skipped
    row = bench_peers.bench_pursuit(**BUDGET)
    _check_ok_row(row, "pursuit", n_agents=8, num_envs=1)
    assert row["env"] == bench_peers.newest_module("pettingzoo.sisl", "pursuit")


def test_simple_spread_rate():
    _require("mpe2")
    row = bench_peers.bench_simple_spread(**BUDGET)
    _check_ok_row(row, "simple_spread", n_agents=3, num_envs=1)
    assert row["env"] == bench_peers.newest_module("mpe2", "simple_spread")


def test_simple_spread_resets_between_episodes():
    _require("mpe2")
    # simple_spread ends every 25 cycles: 60 steps cross two resets and every step still counts 3
    row = bench_peers.bench_simple_spread(seconds=30.0, max_steps=60, warmup_steps=0)
    assert row["status"] == "ok"
    assert row["steps"] == 60 and row["agent_steps"] == 60 * 3


def test_transport_rate_and_torch_threads_restored():
    _require("vmas")
    import torch
    before = torch.get_num_threads()
    _check_ok_row(bench_peers.bench_transport(**BUDGET, num_envs=32), "transport", n_agents=4, num_envs=32)
    assert torch.get_num_threads() == before


@pytest.mark.parametrize("bench, modules", [
    (bench_peers.bench_pursuit, ["pettingzoo.sisl"]),
    (bench_peers.bench_simple_spread, ["mpe2"]),
    (bench_peers.bench_transport, ["vmas"]),
])
def test_missing_peer_gives_a_row(monkeypatch, bench, modules):
    for name in modules:  # None in sys.modules makes `import name` raise ImportError
        monkeypatch.setitem(sys.modules, name, None)
    row = bench(**BUDGET)
    assert row["status"].startswith("not installed")
    assert row["agent_steps_per_s"] is None and row["steps"] == 0


def test_peer_rows_one_per_peer_and_table(monkeypatch):
    for name in ("pettingzoo.sisl", "mpe2", "vmas"):
        monkeypatch.setitem(sys.modules, name, None)
    rows = bench_peers.peer_rows(seconds=1.0)
    assert [r["peer"] for r in rows] == list(bench_peers.PEERS)
    table = bench_peers.format_table(rows)
    assert table.count("not installed") == len(bench_peers.PEERS)


def test_table_of_a_measured_row():
    row = bench_peers._row("transport", "vmas.transport", version="vmas 9", n_agents=4, num_envs=32,
                           agent_steps_per_s=20_000.0, us_per_agent_step=50.0,
                           wall_agent_steps_per_s=4_000.0)
    line = bench_peers.format_table([row]).splitlines()[2]
    assert line.split() == ["transport", "4", "32", "20,000", "50.0", "4,000", "vmas", "9"]


@pytest.mark.parametrize("kw, word", [
    (dict(seconds=0), "seconds"), (dict(seconds=float("nan")), "seconds"),
    (dict(max_steps=0), "max_steps"), (dict(max_steps=2.5), "max_steps"),
    (dict(warmup_steps=-1), "warmup_steps"),
])
def test_bad_budget_raises(kw, word):
    for bench in (*bench_peers.PEERS.values(), bench_peers.peer_rows):
        with pytest.raises(ValueError, match=word):
            bench(**kw)


def test_bad_num_envs_raises():
    with pytest.raises(ValueError, match="num_envs"):
        bench_peers.bench_transport(num_envs=0)


def test_import_is_light():
    code = ("import sys, infogather_env.bench.peers; "
            "print([m for m in ('torch', 'vmas', 'mpe2', 'pettingzoo.sisl') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_main_prints_table(monkeypatch, capsys):
    for name in ("mpe2", "vmas"):
        monkeypatch.setitem(sys.modules, name, None)
    assert bench_peers.main(["--seconds", "30", "--max-steps", "2", "--warmup-steps", "0"]) == 0
    out = capsys.readouterr().out
    assert "pursuit" in out and out.count("not installed") == 2


def test_newest_module_takes_the_largest_version_number(tmp_path, monkeypatch):
    pkg = tmp_path / "peerpkg"
    pkg.mkdir()
    for name in ("__init__", "spread_v2", "spread_v10", "spread_v9", "spread_vx", "spreads_v99",
                 "other_v50"):
        (pkg / f"{name}.py").write_text("")
    (pkg / "spread_v11").mkdir()  # a package directory without __init__.py is no module
    monkeypatch.syspath_prepend(str(tmp_path))
    assert bench_peers.newest_module("peerpkg", "spread") == "peerpkg.spread_v10"  # 10 > 9 > 2
    assert bench_peers.newest_module("peerpkg", "other") == "peerpkg.other_v50"
    with pytest.raises(ImportError, match="peerpkg.missing_v<N>"):
        bench_peers.newest_module("peerpkg", "missing")
    with pytest.raises(ImportError):
        bench_peers.newest_module("no_such_peer_package", "spread")


def test_old_module_names_are_the_bench_package_s():
    from infogather_env import bench_peers as old_peers
    from infogather_env import bench_vector
    from infogather_env.bench import vector

    assert all(getattr(old_peers, name) is getattr(bench_peers, name) for name in old_peers.__all__)
    assert all(getattr(bench_vector, name) is getattr(vector, name) for name in bench_vector.__all__)
