"""``infogather sweep``: backends agree, interrupted sweeps resume, reruns do no work."""

import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from infogather_env.cli import main
from infogather_env.rollout import EpisodeLog
from infogather_env.sweep import SUMMARY_COLUMNS, run_path, run_sweep, summarize

TINY = {"n_state_samples": 60, "n_obs_samples": 60}
TINY_ARGS = ["--set", "n_state_samples=60", "--set", "n_obs_samples=60"]


def _csv_rows(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def _mtimes(out):
    return {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.npz")}


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    rc = main(["sweep", "indoor", "--rounds", "0,3", "--runs", "2", "--steps", "6", "--jobs", "2",
               "--backend", "local", "--out", str(out), *TINY_ARGS])
    assert rc == 0
    return out


def test_summary_columns_and_rows(local_sweep):
    rows = _csv_rows(local_sweep / "summary.csv")
    assert tuple(rows[0]) == SUMMARY_COLUMNS
    body = rows[1:]
    assert len(body) == 2 * (6 + 1)
    assert sorted({int(r[0]) for r in body}) == [0, 3]
    for r in body:
        lo, m, hi = float(r[3]), float(r[2]), float(r[4])
        assert lo <= m <= hi
    assert (local_sweep / "sweep.png").stat().st_size > 0
    config = json.loads((local_sweep / "config.json").read_text())
    assert config["rounds"] == [0, 3] and config["runs"] == 2 and config["steps"] == 6
    log = EpisodeLog.load(run_path(local_sweep, 3, 1))
    assert log.entropy_bits.shape == (7, 5)


def test_summary_is_the_mean_and_normal_ci_over_runs(local_sweep):
    curves = {}
    for nr in (0, 3):
        curves[nr] = np.stack([
            np.load(run_path(local_sweep, nr, s))["mean_entropy_bits"] for s in (0, 1)
        ])
    rows = summarize(curves)
    m = curves[3].mean(axis=0)
    half = 1.96 * curves[3].std(axis=0, ddof=1) / np.sqrt(2)
    r3 = [r for r in rows if r["n_consensus_rounds"] == 3]
    assert np.allclose([r["mean_entropy_bits"] for r in r3], m)
    assert np.allclose([r["ci_high"] for r in r3], m + half)
    single = summarize({0: curves[0][:1]})
    assert all(r["ci_low"] == r["mean_entropy_bits"] == r["ci_high"] for r in single)
    # the file holds the same numbers as the function returns
    body = _csv_rows(local_sweep / "summary.csv")[1:]
    assert np.allclose([float(r[2]) for r in body], [r["mean_entropy_bits"] for r in rows])


def test_ray_backend_gives_identical_summary(local_sweep, tmp_path):
    pytest.importorskip("ray")
    rc = main(["sweep", "indoor", "--rounds", "0,3", "--runs", "2", "--steps", "6", "--jobs", "2",
               "--backend", "ray", "--out", str(tmp_path), *TINY_ARGS])
    assert rc == 0
    assert (tmp_path / "summary.csv").read_bytes() == (local_sweep / "summary.csv").read_bytes()


def test_serial_gives_identical_summary(local_sweep, tmp_path):
    run_sweep("indoor", [3, 0], 2, 6, tmp_path, jobs=1, overrides=TINY, progress=False)
    assert (tmp_path / "summary.csv").read_bytes() == (local_sweep / "summary.csv").read_bytes()


def test_second_identical_command_does_no_work(local_sweep, capsys):
    before = _mtimes(local_sweep)
    t0 = time.perf_counter()
    rc = main(["sweep", "indoor", "--rounds", "0,3", "--runs", "2", "--steps", "6", "--jobs", "1",
               "--out", str(local_sweep), *TINY_ARGS])
    assert rc == 0
    assert "all 4 runs already done" in capsys.readouterr().out
    assert _mtimes(local_sweep) == before
    assert time.perf_counter() - t0 < 10


def test_other_parameters_are_refused(local_sweep, capsys):
    with pytest.raises(ValueError, match="steps"):
        run_sweep("indoor", [0, 3], 2, 7, local_sweep, overrides=TINY, progress=False)
    rc = main(["sweep", "indoor", "--rounds", "0,3", "--runs", "2", "--steps", "6",
               "--out", str(local_sweep), "--set", "n_state_samples=61",
               "--set", "n_obs_samples=60"])
    assert rc == 2
    assert "overrides" in capsys.readouterr().err


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="rounds"):
        run_sweep("indoor", [], 1, 2, tmp_path, progress=False)
    with pytest.raises(ValueError, match="n_consensus_rounds"):
        run_sweep("indoor", [0], 1, 2, tmp_path, overrides={"n_consensus_rounds": 2},
                  progress=False)
    with pytest.raises(ValueError, match="backend"):
        run_sweep("indoor", [0], 1, 2, tmp_path, backend="dask", progress=False)
    with pytest.raises(ValueError, match="n_robots"):
        run_sweep("indoor", [0], 1, 2, tmp_path, overrides={"n_robots": 0}, progress=False)


def test_interrupted_sweep_resumes_without_redoing_runs(tmp_path):
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "infogather_env.cli", "sweep", "indoor", "--rounds", "0,2",
           "--runs", "6", "--steps", "25", "--jobs", "1", "--out", str(out), *TINY_ARGS]
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if list((out / "runs").glob("*.npz")) if (out / "runs").exists() else []:
                break
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    done = _mtimes(out)
    assert 1 <= len(done) < 12, "the sweep should have been killed midway"
    # a run killed while writing leaves a temporary file, never a corrupt run file
    stray = out / "runs" / ".nr2_seed5.npz.123.abcd.tmp"
    stray.write_bytes(b"half a zip")
    time.sleep(0.01)
    rows = run_sweep("indoor", [0, 2], 6, 25, out, jobs=1, overrides=TINY, progress=False)
    after = _mtimes(out)
    assert len(after) == 12
    assert all(after[name] == t for name, t in done.items())  # finished runs were not redone
    assert not stray.exists()
    for nr in (0, 2):
        for s in range(6):
            with np.load(run_path(out, nr, s)) as data:
                assert data["mean_entropy_bits"].shape == (26,)
    assert len(rows) == 2 * 26
    # a corrupt run file (written by something else) is detected and redone
    bad = run_path(out, 0, 3)
    bad.write_bytes(b"not a zip")
    with pytest.warns(UserWarning, match="unreadable"):
        run_sweep("indoor", [0, 2], 6, 25, out, jobs=1, overrides=TINY, progress=False)
    assert np.load(bad)["mean_entropy_bits"].shape == (26,)
