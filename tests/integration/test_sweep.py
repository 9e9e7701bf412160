"""``infogather sweep``: grids over any field, content-addressed runs, races, kills and resumes."""

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from infogather_env import scenarios, sweep
from infogather_env.cli import main
from infogather_env.paper import BaselinePolicy
from infogather_env.sweep import METRIC_COLUMNS, SUMMARY_COLUMNS, run_sweep, summarize
from tests.configs import SMALL, cli_args
from tests.oracles import oracle_sweep

SMALL_ARGS = cli_args(SMALL)
GRADIENT = BaselinePolicy("gradient")
RANDOM = BaselinePolicy("random")
ENV = dict(os.environ, SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg",
           PYTHONPATH=str(Path(__file__).resolve().parents[2]))
CLI = [sys.executable, "-m", "infogather_env.cli"]


def _csv_rows(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def _mtimes(out):
    return {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.npz")}


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def _survivors(procs, timeout):
    """The processes still running (not gone, not zombies) after waiting up to ``timeout`` s."""
    import psutil

    def running(p):
        try:
            return p.status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return False

    deadline = time.monotonic() + timeout
    alive = [p for p in procs if running(p)]
    while alive and time.monotonic() < deadline:
        time.sleep(0.1)
        alive = [p for p in alive if running(p)]
    return alive


_SIMULATE_BATCH = sweep.runs.simulate_batch


def _single(spec):
    """One run through the sweep's own batch simulation (a batch of one)."""
    return _SIMULATE_BATCH([spec])[0]


def _per_run(fn):
    """A stand-in for ``sweep.runs.simulate_batch`` that calls ``fn(spec)`` for each run of a batch."""
    return lambda batch: [fn(spec) for spec in batch]


def _dead_pid():
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    rc = main(["sweep", "indoor", "--rounds", "0,3", "--runs", "2", "--steps", "6", "--jobs", "2",
               "--backend", "local", "--out", str(out), *SMALL_ARGS])
    assert rc == 0
    return out


# --------------------------------------------------------------------- the summary
def test_summary_columns_and_rows(local_sweep):
    rows = _csv_rows(local_sweep / "summary.csv")
    assert tuple(rows[0]) == ("n_consensus_rounds", *SUMMARY_COLUMNS, *METRIC_COLUMNS)
    body = rows[1:]
    assert len(body) == 2 * (6 + 1)
    assert sorted({int(r[0]) for r in body}) == [0, 3]
    for r in body:
        lo, m, hi = float(r[3]), float(r[2]), float(r[4])
        assert lo <= m <= hi
    assert (local_sweep / "sweep.png").stat().st_size > 0
    config = json.loads((local_sweep / "config.json").read_text())
    assert config["grid"] == {"n_consensus_rounds": [0, 3]} and config["runs"] == 2
    assert config["policy"] == {"key": {"baseline": "gradient", "params": {}}}
    logs = sweep.load_runs(local_sweep)
    assert sorted(logs) == [0, 3] and [lg.meta["seed"] for lg in logs[3]] == ["0", "1"]
    assert logs[3][1].entropy_bits.shape == (7, 5)


def test_summary_is_the_mean_and_ci_over_runs_and_metrics_match_the_logs(local_sweep):
    from infogather_env.plots import load_summary

    logs = sweep.load_runs(local_sweep)
    rows = load_summary(local_sweep / "summary.csv")
    for nr in (0, 3):
        runs = logs[nr]
        r_nr = [r for r in rows if r["n_consensus_rounds"] == nr]
        m = np.stack([lg.mean_entropy_bits for lg in runs])
        half = 1.96 * m.std(axis=0, ddof=1) / np.sqrt(2)
        assert np.allclose([r["mean_entropy_bits"] for r in r_nr], m.mean(axis=0))
        assert np.allclose([r["ci_high"] for r in r_nr], m.mean(axis=0) + half)
        # the further metrics, recomputed step by step with plain loops
        for k in (0, 3, 6):
            dist, moved, util, deg = [], [], [], []
            for lg in runs:
                d = [sum(np.linalg.norm(lg.positions[j + 1, i] - lg.positions[j, i]) for j in range(k))
                     for i in range(5)]
                dist.append(np.mean(d))
                moved.append(sum(x <= 0.01 * 0.2 for x in d))  # 1 % of max_step = 0.1 m/s * 2 s
                util.append(np.mean(lg.utilities[k]))
                deg.append(np.mean(lg.n_neighbors[k]))
            row = r_nr[k]
            assert row["distance_m"] == pytest.approx(np.mean(dist))
            assert row["never_moved"] == pytest.approx(np.mean(moved))
            assert row["mean_utility_bits"] == pytest.approx(np.mean(util))
            assert row["mean_degree"] == pytest.approx(np.mean(deg))
        assert r_nr[0]["never_moved"] == 5 and r_nr[0]["distance_m"] == 0
    single = summarize({0: m[:1]})
    assert all(r["ci_low"] == r["mean_entropy_bits"] == r["ci_high"] for r in single)


def test_two_field_grid_gives_every_combination(tmp_path, capsys):
    rc = main(["sweep", "indoor", "--grid", "comm_radius=1.5,4", "--grid", "n_robots=3,5",
               "--runs", "1", "--steps", "3", "--centralized", "--out", str(tmp_path), *SMALL_ARGS])
    assert rc == 0
    rows = _csv_rows(tmp_path / "summary.csv")
    assert tuple(rows[0]) == ("comm_radius", "n_robots", *SUMMARY_COLUMNS, *METRIC_COLUMNS,
                              "centralized_gap_bits")
    cells = {(float(r[0]), int(r[1])) for r in rows[1:]}
    assert cells == {(1.5, 3), (1.5, 5), (4.0, 3), (4.0, 5)}
    assert len(rows) - 1 == 4 * 4
    logs = sweep.load_runs(tmp_path)
    assert logs[(1.5, 3)][0].entropy_bits.shape == (4, 3)
    assert logs[(4, 5)][0].entropy_bits.shape == (4, 5)
    for r in rows[1:]:  # the gap is the robots' mean minus the centralized reference
        lg = logs[(float(r[0]), int(r[1]))][0]
        k = int(r[2])
        assert float(r[-1]) == pytest.approx(lg.mean_entropy_bits[k] - lg.centralized_entropy_bits[k])
    assert "comm_radius, n_robots" in capsys.readouterr().out


def test_any_field_can_be_swept_from_python(tmp_path):
    rows = run_sweep("indoor", grid={"consensus_rule": ["floodmax", "metropolis"]}, runs=1, steps=2,
                     out=tmp_path, policy_factory=RANDOM, overrides=SMALL, progress=False)
    assert [r["consensus_rule"] for r in rows if r["step"] == 0] == ["floodmax", "metropolis"]
    assert list(rows[0])[:2] == ["consensus_rule", "step"]


# --------------------------------------------------------------------- backends agree
def test_ray_backend_gives_identical_summary_on_two_workers(local_sweep, tmp_path, monkeypatch):
    pytest.importorskip("ray")
    # without --address the instance is a new local one, even when the environment names a
    # cluster (RAY_ADDRESS, or `ray start` on this machine); nothing listens on port 1
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:1")
    rc = main(["sweep", "indoor", "--rounds", "0,3", "--runs", "2", "--steps", "6", "--jobs", "2",
               "--backend", "ray", "--out", str(tmp_path), *SMALL_ARGS])
    assert rc == 0
    assert (tmp_path / "summary.csv").read_bytes() == (local_sweep / "summary.csv").read_bytes()
    pids = {lg.meta["pid"] for logs in sweep.load_runs(tmp_path).values() for lg in logs}
    assert len(pids) >= 2, "the runs should have been spread over two Ray workers"


def test_serial_gives_identical_summary(local_sweep, tmp_path):
    run_sweep("indoor", [3, 0], 2, 6, tmp_path, jobs=1, overrides=SMALL, progress=False,
              policy_factory=GRADIENT)
    assert (tmp_path / "summary.csv").read_bytes() == (local_sweep / "summary.csv").read_bytes()


# --------------------------------------------------------------------- reuse and its guards
def test_second_identical_command_does_no_work(local_sweep, capsys):
    before = _mtimes(local_sweep)
    rc = main(["sweep", "indoor", "--rounds", "0,3", "--runs", "2", "--steps", "6", "--jobs", "1",
               "--out", str(local_sweep), *SMALL_ARGS])
    assert rc == 0
    assert "all 4 runs already done" in capsys.readouterr().out
    assert _mtimes(local_sweep) == before


def test_a_sweep_with_more_runs_reuses_the_shared_ones(local_sweep, tmp_path, capsys):
    out = _copy(local_sweep, tmp_path / "more")
    before = _mtimes(out)
    run_sweep("indoor", [0, 3], 3, 6, out, overrides=SMALL, policy_factory=GRADIENT)
    assert "4 of 6 runs already done" in capsys.readouterr().out
    after = _mtimes(out)
    assert len(after) == 6 and all(after[n] == t for n, t in before.items())


def test_deleted_config_never_reuses_another_sweeps_runs(local_sweep, tmp_path):
    out = _copy(local_sweep, tmp_path / "deleted")
    (out / "config.json").unlink()
    before = _mtimes(out)
    other = {"n_state_samples": 61, "n_obs_samples": 60}
    rows = run_sweep("indoor", [0, 3], 2, 6, out, overrides=other, policy_factory=GRADIENT, progress=False)
    fresh = run_sweep("indoor", [0, 3], 2, 6, tmp_path / "fresh", overrides=other, policy_factory=GRADIENT,
                      progress=False)
    assert rows == fresh
    after = _mtimes(out)
    assert len(after) == 8 and all(after[n] == t for n, t in before.items())
    # and the original sweep, its config gone, still finds its own runs
    again = run_sweep("indoor", [0, 3], 2, 6, out, overrides=SMALL, policy_factory=GRADIENT, progress=False)
    assert again == run_sweep("indoor", [0, 3], 2, 6, local_sweep, overrides=SMALL, policy_factory=GRADIENT,
                              progress=False)
    assert _mtimes(out) == after


def _spec_path(out, rounds, seed):
    config = json.loads((out / "config.json").read_text())
    for cell in config["cells"]:
        if cell["point"] == {"n_consensus_rounds": rounds}:
            return out / cell["files"][cell["seeds"].index(seed)]
    raise KeyError((rounds, seed))


def test_foreign_and_corrupt_run_files_are_redone(local_sweep, tmp_path):
    out = _copy(local_sweep, tmp_path / "foreign")
    expected = (local_sweep / "summary.csv").read_bytes()
    seed0, seed1 = _spec_path(out, 3, 0), _spec_path(out, 3, 1)
    shutil.copyfile(seed0, seed1)  # another seed's run under this seed's name
    with pytest.warns(UserWarning, match="another run"):
        run_sweep("indoor", [0, 3], 2, 6, out, overrides=SMALL, policy_factory=GRADIENT, progress=False)
    assert (out / "summary.csv").read_bytes() == expected
    shutil.copyfile(_spec_path(out, 0, 1), seed1)  # same seed and shapes, another cell's run
    with pytest.warns(UserWarning, match="another run"):
        run_sweep("indoor", [0, 3], 2, 6, out, overrides=SMALL, policy_factory=GRADIENT, progress=False)
    assert (out / "summary.csv").read_bytes() == expected
    # all-NaN entropies behind a valid key and seed
    with np.load(seed1) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["entropy_bits"] = np.full_like(arrays["entropy_bits"], np.nan)
    arrays["mean_entropy_bits"] = np.full_like(arrays["mean_entropy_bits"], np.nan)
    np.savez_compressed(seed1, **arrays)
    with pytest.warns(UserWarning, match="not finite"):
        run_sweep("indoor", [0, 3], 2, 6, out, overrides=SMALL, policy_factory=GRADIENT, progress=False)
    assert (out / "summary.csv").read_bytes() == expected
    # entropies edited so that they no longer match their mean, and a file that is not a zip
    with np.load(seed1) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["entropy_bits"] = arrays["entropy_bits"] - 1.0
    np.savez_compressed(seed1, **arrays)
    seed0.write_bytes(b"not a zip")
    with pytest.warns(UserWarning) as record:
        run_sweep("indoor", [0, 3], 2, 6, out, overrides=SMALL, policy_factory=GRADIENT, progress=False)
    messages = " ".join(str(w.message) for w in record)
    assert "does not match" in messages and "unreadable" in messages
    assert (out / "summary.csv").read_bytes() == expected


def test_run_keys_cover_what_determines_a_run():
    sc = scenarios.get("indoor", **SMALL)
    base = sweep.run_key(sc, 0, 6, False, (), GRADIENT)
    assert base == sweep.run_key(scenarios.get("indoor", **SMALL), 0, 6, False, (), GRADIENT)
    moved = [p.copy() for p in sc.partition.polygons]
    moved[3][0] += 1e-9  # the geometry, not only the field values
    variants = [
        sweep.run_key(sc.replace(partition=type(sc.partition)(moved)), 0, 6, False, (), GRADIENT),
        sweep.run_key(sc.replace(stay_probability=0.98), 0, 6, False, (), GRADIENT),
        sweep.run_key(sc, 1, 6, False, (), GRADIENT),
        sweep.run_key(sc, 0, 7, False, (), GRADIENT),
        sweep.run_key(sc, 0, 6, True, (), GRADIENT),
        sweep.run_key(sc, 0, 6, False, (("reward", "entropy_drop"),), GRADIENT),
        sweep.run_key(sc, 0, 6, False, (), RANDOM),
        sweep.run_key(sc, 0, 6, False, (), BaselinePolicy("gradient", gain=5.0)),
    ]
    assert len({base, *variants}) == len(variants) + 1


def test_run_keys_include_the_package_version(monkeypatch):
    import infogather_env

    sc = scenarios.get("indoor")
    before = sweep.run_key(sc, 0, 6, False, (), GRADIENT)
    monkeypatch.setattr(infogather_env, "__version__", "9.9.9")
    assert sweep.run_key(sc, 0, 6, False, (), GRADIENT) != before


def test_policy_identity_refuses_what_it_cannot_name():
    with pytest.raises(ValueError, match="policy"):
        sweep.policy_identity(lambda env, seed=None: None)
    import functools

    from baselines import make_policy

    ident = sweep.policy_identity(functools.partial(make_policy, "random"))
    assert ident == {"partial": {"callable": "baselines.make_policy"}, "args": ["random"], "kwargs": {}}


# --------------------------------------------------------------------- arguments
def test_bad_arguments(tmp_path):
    def sweep_(**kw):
        args = dict(scenario="indoor", rounds=[0], runs=1, steps=2, out=tmp_path / "x",
                    policy_factory=GRADIENT, progress=False)
        args.update(kw)
        return run_sweep(**args)

    for kw, match in [
        (dict(rounds=[]), "n_consensus_rounds needs at least one value"),
        (dict(overrides={"n_consensus_rounds": 2}), "n_consensus_rounds"),
        (dict(backend="dask"), "backend"),
        (dict(overrides={"n_robots": 0}), "n_robots"),
        (dict(runs=0), "runs"),
        (dict(rounds=None, grid={"radius": [1]}), "unknown Scenario field"),
        (dict(rounds=None, grid={"comm_radius": []}), "comm_radius needs at least one value"),
        (dict(rounds=None, grid={"comm_radius": [1.0, -2.0]}), "comm_radius"),
        (dict(policy_factory="gradient"), "policy_factory"),
        (dict(policy_factory=None), "policy"),
        (dict(env_options={"rewards": "utility"}), "env_options"),
    ]:
        with pytest.raises(ValueError, match=match):
            sweep_(**kw)
    assert not (tmp_path / "x").exists(), "a refused sweep must not create its directory"


def test_parse_grid():
    grid = sweep.parse_grid(["comm_radius=1.5,4", "consensus_rule=floodmax,metropolis",
                             "start=((0, 0), (1, 1)),point", "common_random_numbers=True,false"])
    assert grid == {"comm_radius": [1.5, 4], "consensus_rule": ["floodmax", "metropolis"],
                    "start": [((0, 0), (1, 1)), "point"], "common_random_numbers": [True, False]}
    for bad, match in [(["n_robots=3,,5"], "empty"), (["n_robots="], "empty"),
                       (["radius=1"], "unknown"), (["n_robots"], "FIELD="),
                       (["n_robots=3", "n_robots=5"], "twice")]:
        with pytest.raises(ValueError, match=match):
            sweep.parse_grid(bad)


# --------------------------------------------------------------------- concurrency
def test_two_sweeps_differing_only_in_policy_never_mix(tmp_path):
    out = tmp_path / "shared"
    args = ["sweep", "indoor", "--rounds", "0", "--runs", "2", "--steps", "6", "--out", str(out),
            *SMALL_ARGS]
    procs = [subprocess.Popen([*CLI, *args, "--policy", p], env=ENV, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE) for p in ("random", "gradient")]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err.decode()[-2000:]
    assert len(_mtimes(out)) == 4  # each policy's own two runs
    assert not list((out / "runs").glob("*.claim"))
    for name, policy in (("random", RANDOM), ("gradient", GRADIENT)):
        fresh = run_sweep("indoor", [0], 2, 6, tmp_path / f"fresh_{name}", overrides=SMALL,
                          policy_factory=policy, progress=False)
        before = _mtimes(out)
        again = run_sweep("indoor", [0], 2, 6, out, overrides=SMALL, policy_factory=policy, progress=False)
        assert again == fresh, name
        assert _mtimes(out) == before  # found, not redone
        assert json.loads((out / "config.json").read_text())["policy"]["key"]["baseline"] == name
    other = run_sweep("indoor", [0], 2, 6, out, overrides=SMALL, policy_factory=RANDOM, progress=False)
    assert fresh[-1]["mean_entropy_bits"] != other[-1]["mean_entropy_bits"]


def test_a_live_claim_is_waited_for_and_a_dead_one_taken_over(local_sweep, tmp_path):
    out = _copy(local_sweep, tmp_path / "claims")
    path = _spec_path(out, 3, 1)
    data = path.read_bytes()
    path.unlink()
    claim = path.with_suffix(".claim")
    claim.write_text(json.dumps({"pid": _dead_pid(), "host": sweep.claims._HOST, "time": 0}))
    run_sweep("indoor", [0, 3], 2, 6, out, overrides=SMALL, policy_factory=GRADIENT, progress=False)
    assert path.exists() and not claim.exists()
    # a live pid that started after the claim was written: the claimant died, its pid was reused
    path.unlink()
    claim.write_text(json.dumps({"pid": os.getppid(), "host": sweep.claims._HOST, "time": 0, "start": "1"}))
    run_sweep("indoor", [0, 3], 2, 6, out, overrides=SMALL, policy_factory=GRADIENT, progress=False)
    assert path.exists() and not claim.exists()
    # a claim held by a live process: the sweep waits until that process writes the file
    path.unlink()
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        claim.write_text(json.dumps({"pid": holder.pid, "host": sweep.claims._HOST, "time": 0}))
        import threading

        def finish():
            time.sleep(1.0)
            path.write_bytes(data)
            claim.unlink()

        ran = []

        def counting(spec):
            ran.append(spec.stem)
            return _single(spec)

        t = threading.Thread(target=finish)
        t.start()
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(sweep.runs, "simulate_batch", _per_run(counting))
            rows = run_sweep("indoor", [0, 3], 2, 6, out, overrides=SMALL, policy_factory=GRADIENT,
                             progress=False)
        t.join()
    finally:
        holder.kill()
        holder.wait()
    assert ran == [] and path.read_bytes() == data  # taken from the holder, not redone
    assert rows == run_sweep("indoor", [0, 3], 2, 6, local_sweep, overrides=SMALL, policy_factory=GRADIENT,
                             progress=False)


# --------------------------------------------------------------------- shutdown and resume
@pytest.mark.parametrize("sig, backend", [
    (signal.SIGKILL, "local"),
    (signal.SIGTERM, "local"),
    pytest.param(signal.SIGINT, "local", marks=pytest.mark.slow),  # the SIGTERM path, as Ctrl-C
    pytest.param(signal.SIGTERM, "ray", marks=pytest.mark.slow),  # tasks cancelled, Ray shut down
    pytest.param(signal.SIGKILL, "ray", marks=pytest.mark.slow),  # the reaper stops Ray's agents
], ids=["SIGKILL", "SIGTERM", "SIGINT", "ray-SIGTERM", "ray-SIGKILL"])
def test_killed_sweep_leaves_no_process_and_resumes(tmp_path, sig, backend):
    psutil = pytest.importorskip("psutil")
    if backend == "ray":
        pytest.importorskip("ray")
    out = tmp_path / "sweep"
    # 16 runs: enough that the signal lands mid-sweep even when the machine is busy
    cmd = [*CLI, "sweep", "indoor", "--rounds", "0,2", "--runs", "8", "--steps", "15", "--jobs", "2",
           "--backend", backend, "--out", str(out), *SMALL_ARGS]
    log = open(tmp_path / "stderr.txt", "wb")  # noqa: SIM115 - closed below
    # a process started in the background inherits SIGINT ignored, and Python then keeps it
    # ignored: give the sweep the default disposition, as a terminal's foreground job has
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=log,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    parent = psutil.Process(proc.pid)
    children = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            children = parent.children(recursive=True) or children
            if (out / "runs").exists() and list((out / "runs").glob("*.npz")):
                break
            time.sleep(0.05)
        children = parent.children(recursive=True) or children
        proc.send_signal(sig)
    finally:
        proc.wait(timeout=60)
    assert len(children) >= 2, "the sweep should have been running its two workers"
    alive = _survivors(children, timeout=15)  # workers poll their parent every 0.25 s
    assert not alive, f"left behind: {[p.pid for p in alive]}"
    done = _mtimes(out)
    assert 1 <= len(done) < 16, "the sweep should have been killed midway"
    log.close()
    if sig != signal.SIGKILL:
        assert proc.returncode == 130, (tmp_path / "stderr.txt").read_text()[-3000:]
        assert not list((out / "runs").glob("*.claim")), "an interrupted sweep releases its claims"
    # a run killed while writing leaves a temporary file of a dead process: removed at start
    stray = out / "runs" / f".seed3_0123456789abcdef.npz.{_dead_pid()}.abcd1234.tmp"
    stray.write_bytes(b"half a zip")
    rows = run_sweep("indoor", [0, 2], 8, 15, out, jobs=1, overrides=SMALL, policy_factory=GRADIENT,
                     progress=False)
    after = _mtimes(out)
    assert len(after) == 16
    assert all(after[name] == t for name, t in done.items())  # finished runs were not redone
    assert not stray.exists()
    assert len(rows) == 2 * 16


def test_workers_exit_when_their_parent_is_killed_mid_task():
    psutil = pytest.importorskip("psutil")
    script = (
        "import multiprocessing as mp, os, sys, time\n"
        "from infogather_env.sweep.backends import _watch_parent\n"
        "pool = mp.get_context('spawn').Pool(2, initializer=_watch_parent, initargs=(os.getpid(),))\n"
        "tasks = [pool.apply_async(time.sleep, (120,)) for _ in range(2)]\n"
        "print('ready', flush=True)\n"
        "time.sleep(120)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], env=ENV, stdout=subprocess.PIPE)
    try:
        assert proc.stdout.readline().strip() == b"ready"
        parent = psutil.Process(proc.pid)
        deadline = time.monotonic() + 60
        while len(parent.children()) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        workers = parent.children()
        assert len(workers) >= 2
        proc.kill()  # SIGKILL: no handler, no cleanup in the parent
    finally:
        proc.wait()
    alive = _survivors(workers, timeout=10)  # each polls its parent every 0.25 s
    for p in alive:
        p.kill()
    assert not alive, f"outlived their killed parent: {[p.cmdline()[-3:] for p in alive]}"


# --------------------------------------------------------------------- read-only directories
def _read_only_cmd(directory, argv):
    """``argv`` run with ``directory`` read-only: a private read-only bind mount as root."""
    if os.geteuid() != 0:
        return argv, lambda: os.chmod(directory, 0o555)
    if shutil.which("unshare") is None or subprocess.run(
            ["unshare", "-m", "true"], capture_output=True).returncode != 0:
        pytest.skip("needs unshare -m to make a directory read-only for root")
    d = str(directory)
    script = (f"mount --bind {d} {d} && mount -o remount,ro,bind {d} && "
              + " ".join(f"'{a}'" for a in argv))
    return ["unshare", "-m", "sh", "-c", script], lambda: None


def test_read_only_finished_sweep_still_prints_its_summary(local_sweep, tmp_path):
    out = _copy(local_sweep, tmp_path / "ro")
    (out / "summary.csv").unlink()
    before = sorted((p.name, p.stat().st_mtime_ns) for p in out.rglob("*"))
    def argv(runs):
        return [*CLI, "sweep", "indoor", "--rounds", "0,3", "--runs", str(runs), "--steps", "6",
                "--out", str(out), *SMALL_ARGS]

    cmd, make_read_only = _read_only_cmd(out, argv(2))
    make_read_only()
    r = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "read-only" in r.stderr
    assert "n_pi | H(k=0)" in r.stdout and "H(k=6)" in r.stdout
    final = [ln for ln in r.stdout.splitlines() if ln.startswith("3 ")][0]
    expected = np.mean([lg.mean_entropy_bits[-1] for lg in sweep.load_runs(local_sweep)[3]])
    assert f"{expected:6.3f}" in final
    assert sorted((p.name, p.stat().st_mtime_ns) for p in out.rglob("*")) == before
    # with a run missing it refuses, naming the directory, before running anything
    cmd, _ = _read_only_cmd(out, argv(3))
    r = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "read-only" in r.stderr and "missing" in r.stderr
    assert "Traceback" not in r.stderr
    os.chmod(out, 0o755)


# --------------------------------------------------------------------- equal grid values
def test_grid_values_equal_after_validation_are_one_cell_in_summary_and_config(tmp_path, capsys):
    out = tmp_path / "dup"
    assert main(["sweep", "indoor", "--grid", "comm_radius=2,2.0,3,3.00", "--runs", "1", "--steps",
                 "2", "--out", str(out), *SMALL_ARGS]) == 0
    capsys.readouterr()
    config = json.loads((out / "config.json").read_text())
    assert [c["point"] for c in config["cells"]] == [{"comm_radius": 2}, {"comm_radius": 3}]
    assert config["grid"] == {"comm_radius": [2, 3]}
    rows = _csv_rows(out / "summary.csv")
    assert sorted({r[0] for r in rows[1:]}) == ["2", "3"] and len(rows) == 1 + 2 * 3
    assert len(list((out / "runs").glob("*.npz"))) == 2
    # the same runs as the grid written once: the stored names do not depend on the spelling
    again = run_sweep("indoor", grid={"comm_radius": [2.0, 3.0]}, runs=1, steps=2, out=out,
                      overrides=SMALL, policy_factory=GRADIENT, progress=False)
    assert len(list((out / "runs").glob("*.npz"))) == 2 and len(again) == 2 * 3
    # a two-field grid: the duplicate spelling drops out of the product
    rows = run_sweep("indoor", grid={"comm_radius": [2, 2.0], "n_consensus_rounds": [0, 1]}, runs=1,
                     steps=2, out=out, overrides=SMALL, policy_factory=GRADIENT, progress=False)
    cells = json.loads((out / "config.json").read_text())["cells"]
    assert len(cells) == 2 == len({(r["comm_radius"], r["n_consensus_rounds"]) for r in rows})


def test_sweep_limits_are_checked_before_anything_is_planned(tmp_path):
    for kw, match in [
        (dict(runs=sweep.MAX_RUNS, rounds=[0, 1]), "runs: .* 2 grid cells"),
        (dict(runs=sweep.MAX_RUNS + 1), r"runs: must be an integer in \[1, 10000\]"),
        (dict(runs=2, seed=2**63 - 1), r"seed: must be an integer in \[0, 9223372036854775806\]"),
        (dict(jobs=sweep.MAX_JOBS + 1), "jobs"),
        (dict(steps=2**63), "steps"),
        (dict(runs=2.0), "runs"),
    ]:
        args = dict(scenario="indoor", rounds=[0], runs=1, steps=2, out=tmp_path / "x",
                    policy_factory=GRADIENT, progress=False)
        args.update(kw)
        with pytest.raises(ValueError, match=match):
            run_sweep(**args)
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match="out: .* too long"):
        run_sweep("indoor", [0], 1, 2, tmp_path / ("x" * 300), policy_factory=GRADIENT, progress=False)
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------- files where they belong
@pytest.mark.parametrize("where", ["run", "claim", "summary.csv", "config.json", ".lock",
                                   "run-fifo"])
def test_a_directory_or_fifo_where_a_file_belongs_is_refused_before_any_run(local_sweep, tmp_path,
                                                                            monkeypatch, where):
    out = _copy(local_sweep, tmp_path / "odd")
    target = {"run": _spec_path(out, 3, 1), "claim": _spec_path(out, 3, 1).with_suffix(".claim"),
              "run-fifo": _spec_path(out, 3, 1)}.get(where, out / where)
    if target.exists():
        target.unlink()
    if where == "run-fifo":
        os.mkfifo(target)  # reading it would block forever
    else:
        target.mkdir()
        (target / "inside").write_text("kept")
    ran = []
    monkeypatch.setattr(sweep.runs, "simulate_batch", _per_run(lambda spec: ran.append(spec) or {}))
    with pytest.raises(ValueError, match=f"out: .*{target.name}.* (a directory|not a regular file)"):
        run_sweep("indoor", [0, 3], 2, 6, out, overrides=SMALL, policy_factory=GRADIENT, progress=False)
    assert ran == []
    assert where == "run-fifo" or (target / "inside").read_text() == "kept"


# --------------------------------------------------------------------- claims across hosts
def _foreign_claim(path, age_s, host="elsewhere.invalid", pid=4242):
    claim = path.with_suffix(".claim")
    claim.write_text(json.dumps({"pid": pid, "host": host, "time": time.time() - age_s,
                                 "start": "17", "token": "theirs"}))
    old = time.time() - age_s
    os.utime(claim, (old, old))
    return claim


def test_a_dead_hosts_claim_expires_and_the_sweep_takes_the_run_over(local_sweep, tmp_path, monkeypatch):
    out = _copy(local_sweep, tmp_path / "expired")
    path = _spec_path(out, 3, 1)
    data = path.read_bytes()
    path.unlink()
    claim = _foreign_claim(path, age_s=sweep.CLAIM_EXPIRY_S + 60)
    ran = []
    monkeypatch.setattr(sweep.runs, "simulate_batch",
                        _per_run(lambda spec: ran.append(spec.stem) or _single(spec)))
    rows = run_sweep("indoor", [0, 3], 2, 6, out, overrides=SMALL, policy_factory=GRADIENT, progress=False)
    assert ran == [path.stem] and not claim.exists()
    assert rows == run_sweep("indoor", [0, 3], 2, 6, local_sweep, overrides=SMALL, policy_factory=GRADIENT,
                             progress=False)
    import io

    with np.load(path) as new, np.load(io.BytesIO(data)) as before:
        np.testing.assert_array_equal(new["mean_entropy_bits"], before["mean_entropy_bits"])


def test_a_fresh_claim_of_another_host_is_waited_for(local_sweep, tmp_path, monkeypatch):
    out = _copy(local_sweep, tmp_path / "fresh")
    path = _spec_path(out, 3, 1)
    data = path.read_bytes()
    path.unlink()
    # younger than the expiry: a live sweep elsewhere whose heartbeat has not come yet
    claim = _foreign_claim(path, age_s=sweep.CLAIM_EXPIRY_S - 60)
    import threading

    def finish():
        time.sleep(1.5)
        path.write_bytes(data)
        claim.unlink()

    ran = []
    monkeypatch.setattr(sweep.runs, "simulate_batch", _per_run(lambda spec: ran.append(spec.stem) or {}))
    t = threading.Thread(target=finish)
    t.start()
    try:
        rows = run_sweep("indoor", [0, 3], 2, 6, out, overrides=SMALL, policy_factory=GRADIENT,
                         progress=False)
    finally:
        t.join()
    assert ran == [] and path.read_bytes() == data
    assert rows == run_sweep("indoor", [0, 3], 2, 6, local_sweep, overrides=SMALL, policy_factory=GRADIENT,
                             progress=False)


def test_claim_age_is_read_on_the_directory_clock(tmp_path):
    out = tmp_path
    (out / ".lock").touch()
    os.utime(out / ".lock", (5.0, 5.0))
    path = out / "x.claim"
    _foreign_claim(path.with_suffix(".npz"), age_s=0)
    now = sweep.claims._fs_now(out)  # touches the lock: its new mtime is the directory's now
    assert now == (out / ".lock").stat().st_mtime and now > 5.0
    assert sweep.claims._claim_owner(path, now)["host"] == "elsewhere.invalid"
    later = now + sweep.CLAIM_EXPIRY_S + 1
    assert sweep.claims._claim_owner(path, later) is None  # untouched past the expiry: stale
    os.utime(path, (later, later))  # a heartbeat
    assert sweep.claims._claim_owner(path, later)["host"] == "elsewhere.invalid"


def test_a_running_sweep_heartbeats_its_claims_and_removes_only_its_own(local_sweep, tmp_path,
                                                                       monkeypatch):
    out = _copy(local_sweep, tmp_path / "beat")
    paths = [_spec_path(out, 3, 1), _spec_path(out, 0, 1)]
    for p in paths:
        p.unlink()
    monkeypatch.setattr(sweep.claims, "CLAIM_HEARTBEAT_S", 0.05)
    seen = {}

    def slow(spec):
        claim = out / "runs" / f"{spec.stem}.claim"
        mine = json.loads(claim.read_text())
        assert mine["host"] == sweep.claims._HOST and mine["pid"] == os.getpid()
        os.utime(claim, (1.0, 1.0))  # as if its last touch were long ago
        deadline = time.monotonic() + 30
        while claim.stat().st_mtime == 1.0 and time.monotonic() < deadline:
            time.sleep(0.02)
        seen[spec.stem] = claim.stat().st_mtime
        if spec.stem == paths[1].stem:  # meanwhile another sweep took this run over
            claim.write_text(json.dumps({**mine, "token": "another sweep's"}))
        return _single(spec)

    monkeypatch.setattr(sweep.runs, "simulate_batch", _per_run(slow))
    run_sweep("indoor", [0, 3], 2, 6, out, overrides=SMALL, policy_factory=GRADIENT, progress=False)
    assert sorted(seen) == sorted(p.stem for p in paths)
    assert all(t > 1.0 for t in seen.values()), "the heartbeat touched the claims"
    assert not paths[0].with_suffix(".claim").exists()  # its own claim: removed when done
    taken = paths[1].with_suffix(".claim")
    assert json.loads(taken.read_text())["token"] == "another sweep's"  # not its own: left alone


# --------------------------------------------------------------------- Ray addresses
def _free_loopback_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_ray_address_where_nothing_listens_is_refused_before_ray_init(tmp_path, capsys,
                                                                       monkeypatch):
    ray = pytest.importorskip("ray")

    def init(*args, **kwargs):
        raise AssertionError("ray.init was called")

    monkeypatch.setattr(ray, "init", init)
    port = _free_loopback_port()
    for address in (f"127.0.0.1:{port}", f"ray://127.0.0.1:{port}", "127.0.0.1",
                    "127.0.0.1:0", "127.0.0.1:65536", "http://127.0.0.1:80", ""):
        rc = main(["sweep", "indoor", "--runs", "1", "--steps", "2", "--backend", "ray",
                   "--address", address, "--out", str(tmp_path / "never"), *SMALL_ARGS])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1, err
        assert err.startswith("infogather sweep: error: --address: "), err
    with pytest.raises(ValueError, match=f"address: no Ray cluster answers at 127.0.0.1:{port}"):
        run_sweep("indoor", [0], 1, 2, tmp_path / "never", backend="ray",
                  address=f"127.0.0.1:{port}", policy_factory=GRADIENT, progress=False)
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{port}")
    with pytest.raises(ValueError, match="address: no Ray cluster"):
        sweep.check_ray_address("auto")
    assert not (tmp_path / "never").exists()


def test_a_ray_address_that_listens_but_never_answers_is_refused_in_bounded_time(tmp_path,
                                                                                monkeypatch):
    import socket

    monkeypatch.setattr(sweep.backends, "RAY_CONNECT_TIMEOUT_S", 0.5)
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        address = f"127.0.0.1:{silent.getsockname()[1]}"
        with pytest.raises(ValueError, match="address: no Ray cluster answers .*no answer within 0.5 s"):
            sweep.check_ray_address(address)


def test_the_address_probe_accepts_a_grpc_server_and_refuses_other_servers(monkeypatch):
    import socket
    import threading

    def serve(listener, reply):
        conn, _ = listener.accept()
        with conn:
            conn.recv(64)
            conn.sendall(reply)

    settings = bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])  # an HTTP/2 server's first frame: SETTINGS
    for reply, ok in ((settings, True), (b"HTTP/1.1 400 Bad Request\r\n\r\n", False), (b"", False)):
        with socket.socket() as listener:
            listener.bind(("127.0.0.1", 0))
            listener.listen()
            t = threading.Thread(target=serve, args=(listener, reply))
            t.start()
            address = f"127.0.0.1:{listener.getsockname()[1]}"
            try:
                if ok:
                    sweep.check_ray_address(address)
                else:
                    with pytest.raises(ValueError, match="does not answer as a Ray cluster"):
                        sweep.check_ray_address(address, "--address")
            finally:
                t.join()


def test_workers_share_the_cores_without_oversubscribing_them():
    import multiprocessing
    import os

    import numba

    assert sweep.worker_threads(2, cores=2) == 1 and sweep.worker_threads(1, cores=8) == 8
    assert sweep.worker_threads(3, cores=8) == 2 and sweep.worker_threads(16, cores=2) == 1
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(1, initializer=sweep.backends._watch_parent, initargs=(os.getpid(), 1)) as pool:
        assert pool.apply(numba.get_num_threads) == 1


# --------------------------------------------------------------------- batches of worlds
class DictOnlyRandom:
    """A seeded random policy without ``actions_batch``: it draws for the robots it is given."""

    def __init__(self, env, seed=None):
        self.rng = np.random.default_rng(seed)

    def actions(self, observations):
        act = self.rng.uniform(-1.0, 1.0, size=(len(observations), 2)).astype(np.float32)
        return {a: act[k] for k, a in enumerate(observations)}


BATCHED_CASES = {
    "gradient": (GRADIENT, {}, {}, False),
    "gradient-failure-release-central": (
        GRADIENT, {"release_interval": 1}, {"failures": {"robot_1": 2}, "team_reward": True}, True),
    "random": (RANDOM, {"n_robots": 3}, {"reward": "entropy_drop"}, False),
    "lawnmower-failure": (BaselinePolicy("lawnmower"), {}, {"failures": {"robot_0": 3}}, False),
    "dict-only-failure": (DictOnlyRandom, {}, {"failures": {"robot_2": 2}}, False),
}


def _cell_specs(policy, overrides, env_options, centralized, seeds, steps=5):
    from infogather_env.sweep.keys import _spec

    sc = scenarios.get("indoor", **SMALL, **overrides)
    return [_spec(sc, "indoor", s, steps, centralized, env_options, policy, sorted(overrides.items()))
            for s in seeds]


@pytest.mark.parametrize("case", list(BATCHED_CASES))
def test_a_batched_run_has_the_single_runs_key_and_arrays(case):
    policy, overrides, env_options, centralized = BATCHED_CASES[case]
    specs = _cell_specs(policy, overrides, env_options, centralized, seeds=[4, 5, 6])
    batched = sweep.simulate_batch(specs)
    for spec, arrays in zip(specs, batched):
        assert spec.key == oracle_sweep.run_key(spec.scenario, spec.seed, spec.steps, centralized,
                                                spec.env_options, policy)
        single = oracle_sweep.simulate(spec)
        assert sorted(arrays) == sorted([*single, "wall_time_s"])
        for name, value in single.items():
            assert arrays[name].dtype == value.dtype and arrays[name].shape == value.shape, name
            np.testing.assert_array_equal(arrays[name], value, err_msg=name)
    for agent, step in env_options.get("failures", {}).items():  # NaN in both from its step on
        assert np.isnan(batched[0]["entropy_bits"][step:, int(agent[-1])]).all()


def test_a_sweep_directory_of_single_runs_is_reused_and_summarised_alike(tmp_path, monkeypatch):
    import dataclasses

    old, new = tmp_path / "single", tmp_path / "batched"
    args = dict(scenario="indoor", rounds=[0, 2], runs=3, steps=4, overrides=SMALL, policy_factory=GRADIENT,
                progress=False)
    (old / "runs").mkdir(parents=True)
    for n_pi in (0, 2):  # the directory the single-run sweep wrote: its keys, names and arrays
        for s in range(3):
            spec = _cell_specs(GRADIENT, {"n_consensus_rounds": n_pi}, {}, False, [s], steps=4)[0]
            key = oracle_sweep.run_key(spec.scenario, s, 4, False, (), GRADIENT)
            spec = dataclasses.replace(spec, key=key)
            np.savez_compressed(old / "runs" / f"{spec.stem}.npz", wall_time_s=np.float64(1.0),
                                **oracle_sweep.simulate(spec))
    fresh = run_sweep(out=new, **args)
    assert sorted(p.name for p in (new / "runs").glob("*.npz")) == sorted(
        p.name for p in (old / "runs").glob("*.npz"))
    monkeypatch.setattr(sweep.runs, "simulate_batch", _per_run(lambda spec: pytest.fail("redone")))
    assert run_sweep(out=old, **args) == fresh
    assert (old / "summary.csv").read_bytes() == (new / "summary.csv").read_bytes()


def test_runs_are_batched_by_cell_and_consecutive_seeds():
    from infogather_env.sweep.runs import batches

    a = _cell_specs(GRADIENT, {}, {}, False, seeds=[0, 1, 2, 4, 5])
    b = _cell_specs(GRADIENT, {"comm_radius": 2.0}, {}, False, seeds=[0, 1])
    seeds = [[(s.scenario is a[0].scenario, s.seed) for s in batch] for batch in batches(a + b)]
    assert seeds == [[(True, 0), (True, 1), (True, 2)], [(True, 4), (True, 5)],
                     [(False, 0), (False, 1)]]
    assert [len(x) for x in batches(a[:3] + b, jobs=2)] == [3, 2]  # at most ceil(5 / 2) a batch
    assert [len(x) for x in batches(a[:3] + b, jobs=3)] == [2, 1, 2]
    with pytest.raises(ValueError, match="consecutive seeds"):
        sweep.simulate_batch([a[0], a[2]])


def test_a_sweep_where_every_robot_fails_is_refused_before_it_runs(tmp_path):
    fail_all = {f"robot_{i}": 2 for i in range(5)}
    with pytest.raises(ValueError, match="env_options: failures: every robot fails"):
        run_sweep("indoor", [0], 1, 3, tmp_path / "x", policy_factory=GRADIENT, progress=False,
                  env_options={"failures": fail_all})
    with pytest.raises(ValueError, match="env_options: unknown option.*max_cycles"):
        run_sweep("indoor", [0], 1, 3, tmp_path / "x", policy_factory=GRADIENT, progress=False,
                  env_options={"max_cycles": 4})
    assert not (tmp_path / "x").exists()
