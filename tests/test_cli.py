"""The command line refuses bad input with one line naming it, exit code 2, before any work."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from infogather_env.cli import main

TINY = ["--set", "n_state_samples=40", "--set", "n_obs_samples=40"]
ENV = dict(os.environ, SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg",
           PYTHONPATH=str(Path(__file__).resolve().parent.parent))


def _refused(capsys, argv, *words):
    rc = main(argv)
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert rc == 2, (argv, captured.out, err)
    assert len(err.splitlines()) == 1, err  # one line, no traceback
    assert err.startswith(f"infogather {argv[0]}: error: ")
    for w in words:
        assert w in err, (w, err)
    assert "Table" not in captured.out and "floor ms" not in captured.out  # nothing ran
    return err


@pytest.fixture
def a_file(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("not a directory")
    return f


def test_run_refuses_bad_seed_steps_and_fields(capsys, tmp_path):
    out = tmp_path / "never"
    _refused(capsys, ["run", "indoor", "--seed", "-1", "--out", str(out)], "--seed", "-1")
    _refused(capsys, ["run", "indoor", "--steps", "0", "--out", str(out)], "--steps")
    _refused(capsys, ["run", "indoor", "--set", "comm_radius=nan", "--out", str(out)], "comm_radius")
    _refused(capsys, ["run", "indoor", "--set", "n_state_samples=nan", "--out", str(out)],
             "n_state_samples")
    _refused(capsys, ["run", "indoor", "--set", "radius=2", "--out", str(out)], "radius")
    _refused(capsys, ["run", "indoor", "--policy", "greedy", "--out", str(out)], "greedy")
    assert not out.exists()


def test_run_refuses_an_out_that_is_a_file_or_under_one(capsys, a_file):
    _refused(capsys, ["run", "indoor", "--out", str(a_file)], str(a_file), "is a file")
    _refused(capsys, ["run", "indoor", "--out", str(a_file / "sub")], "cannot create", "Not a directory")


def test_bench_refuses_zero_repeats_and_no_scenarios(capsys):
    _refused(capsys, ["bench", "--repeats", "0"], "--repeats")
    _refused(capsys, ["bench", "--scenarios", ""], "--scenarios")
    _refused(capsys, ["bench", "--scenarios", " , "], "--scenarios")
    _refused(capsys, ["bench", "--scenarios", "indoor,atlantis"], "atlantis")
    _refused(capsys, ["bench", "--samples", "0"], "--samples")
    _refused(capsys, ["bench", "--set", "n_robots=nan"], "n_robots")


def test_sweep_refuses_bad_runs_grids_and_outs(capsys, tmp_path, a_file):
    out = tmp_path / "never"
    base = ["sweep", "indoor", "--steps", "2", "--out", str(out)]
    _refused(capsys, [*base, "--runs", "0"], "runs", "0")
    _refused(capsys, [*base, "--grid", "radius=1,2"], "unknown Scenario field", "radius")
    _refused(capsys, [*base, "--grid", "comm_radius="], "comm_radius", "empty")
    _refused(capsys, [*base, "--grid", "comm_radius=1,,2"], "comm_radius", "empty")
    _refused(capsys, [*base, "--grid", "comm_radius=1,-1"], "comm_radius")
    _refused(capsys, [*base, "--grid", "n_robots=2", "--grid", "n_robots=3"], "twice")
    _refused(capsys, [*base, "--rounds", "1", "--grid", "n_consensus_rounds=2"], "--rounds")
    _refused(capsys, [*base, "--set", "comm_radius=nan"], "comm_radius")
    _refused(capsys, [*base, "--seed", "-1"], "seed")
    _refused(capsys, [*base, "--policy", "greedy"], "greedy")
    assert not out.exists()
    _refused(capsys, ["sweep", "indoor", "--out", str(a_file), *TINY], "is a file")
    _refused(capsys, ["sweep", "indoor", "--out", str(a_file / "sub"), *TINY], "cannot create")


def test_run_refuses_a_read_only_out(tmp_path):
    out = tmp_path / "ro"
    out.mkdir()
    argv = [sys.executable, "-m", "infogather_env.cli", "run", "indoor", "--steps", "2", "--no-gif",
            "--out", str(out), *TINY]
    if os.geteuid() != 0:
        os.chmod(out, 0o555)
        cmd = argv
    else:  # root writes through permissions: a private read-only bind mount instead
        if shutil.which("unshare") is None or subprocess.run(
                ["unshare", "-m", "true"], capture_output=True).returncode != 0:
            pytest.skip("needs unshare -m to make a directory read-only for root")
        d = str(out)
        cmd = ["unshare", "-m", "sh", "-c", f"mount --bind {d} {d} && mount -o remount,ro,bind {d} && "
               + " ".join(f"'{a}'" for a in argv)]
    r = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=300)
    os.chmod(out, 0o755)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [
        f"infogather run: error: out: cannot write in {out}: Read-only file system"
        if os.geteuid() == 0 else f"infogather run: error: out: cannot write in {out}: Permission denied"
    ]
    assert list(out.iterdir()) == []


def test_policy_names_and_checkpoints_become_identified_factories(tmp_path):
    from infogather_env.cli import CheckpointPolicy, policy_factory
    from infogather_env.paper import BaselinePolicy
    from infogather_env.sweep import policy_identity

    assert policy_identity(policy_factory("random")) == {
        "key": {"baseline": "random", "params": {}}}
    assert isinstance(policy_factory("gradient"), BaselinePolicy)
    run = tmp_path / "train"
    run.mkdir()
    (run / "model.zip").write_bytes(b"weights v1")
    (run / "vecnormalize.pkl").write_bytes(b"stats")
    factory = policy_factory(str(run))
    assert isinstance(factory, CheckpointPolicy)
    key = policy_identity(factory)
    assert key == policy_identity(CheckpointPolicy(run))  # the content, not the object
    (run / "model.zip").write_bytes(b"weights v2")
    assert policy_identity(CheckpointPolicy(run)) != key
    by_file = policy_identity(CheckpointPolicy(run / "model.zip"))
    (run / "vecnormalize.pkl").write_bytes(b"other stats")  # read with the model: part of it
    assert policy_identity(CheckpointPolicy(run / "model.zip")) != by_file
    with pytest.raises(ValueError, match="neither a baseline"):
        policy_factory(str(tmp_path / "missing"))


@pytest.mark.parametrize("command", ["run", "sweep", "train"])
def test_help_lists_every_preset(capsys, command):
    from infogather_env import scenarios

    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps the help
    assert "preset name: " + ", ".join(scenarios.names()) in text
    assert "swarm100_staggered" in scenarios.names()
