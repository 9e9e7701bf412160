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


# --------------------------------------------------------------------- every flag, every subcommand
BIG = str(2**63)  # one more than the largest int64


def _refused_before_work(capsys, argv, *words):
    """Refused as `_refused` says, and nothing printed on stdout: no work started."""
    rc = main(argv)
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert rc == 2, (argv, captured.out[-500:], err)
    assert len(err.splitlines()) == 1 and err.startswith(f"infogather {argv[0]}: error: "), err
    assert captured.out == "", captured.out[-500:]
    for w in words:
        assert w in err, (w, err)
    return err


@pytest.mark.parametrize("argv, flag", [
    (["run", "indoor", "--seed", BIG], "--seed"),
    (["run", "indoor", "--steps", BIG], "--steps"),
    (["sweep", "indoor", "--runs", BIG], "--runs"),
    (["sweep", "indoor", "--runs", "10001"], "--runs"),
    (["sweep", "indoor", "--steps", BIG], "--steps"),
    (["sweep", "indoor", "--jobs", BIG], "--jobs"),
    (["sweep", "indoor", "--jobs", "1025"], "--jobs"),
    (["sweep", "indoor", "--seed", BIG], "--seed"),
    (["sweep", "indoor", "--seed", str(2**63 - 2), "--runs", "3"], "--seed"),  # seed + 2 overflows
    (["eval", "random", "--episodes", BIG], "--episodes"),
    (["eval", "random", "--seed", str(2**63 - 1), "--episodes", "2"], "--seed"),
    (["eval", "random", "--max-cycles", BIG], "--max-cycles"),
    (["train", "indoor", "--seed", str(2**32)], "--seed"),  # SB3 seeds with 32 bits
    (["train", "indoor", "--timesteps", BIG], "--timesteps"),
    (["train", "indoor", "--max-cycles", BIG], "--max-cycles"),
    (["train", "indoor", "--envs", BIG], "--envs"),
    (["train", "indoor", "--num-envs", BIG], "--num-envs"),
    (["train", "indoor", "--num-envs", "0"], "--num-envs"),
    (["bench", "--repeats", BIG], "--repeats"),
    (["bench", "--samples", BIG], "--samples"),
    (["bench", "--vector-steps", BIG, "--num-envs", "1"], "--vector-steps"),
    (["bench", "--swarm-steps", BIG, "--swarm-scaling", "2"], "--swarm-steps"),
    (["bench", "--num-envs", BIG], "--num-envs"),
])
def test_integer_flags_out_of_range_are_refused_naming_the_flag(capsys, tmp_path, argv, flag):
    out = ["--out", str(tmp_path / "never")] if argv[0] in ("run", "sweep", "train") else []
    _refused_before_work(capsys, [*argv, *out], flag)
    assert not (tmp_path / "never").exists()


def test_the_largest_seeds_still_run(capsys, tmp_path):
    assert main(["run", "indoor", "--seed", str(2**63 - 1), "--steps", "1", "--no-gif",
                 "--no-centralized", "--out", str(tmp_path / "run"), *TINY]) == 0
    assert main(["sweep", "indoor", "--seed", str(2**63 - 2), "--runs", "2", "--steps", "1",
                 "--rounds", "0", "--out", str(tmp_path / "sweep"), *TINY]) == 0
    capsys.readouterr()


@pytest.mark.parametrize("head", [["run", "indoor"], ["sweep", "indoor"], ["train", "indoor"],
                                  ["eval", "random"], ["bench"]])
def test_a_field_set_twice_is_refused_naming_it(capsys, tmp_path, head):
    err = _refused_before_work(capsys, [*head, "--set", "comm_radius=2", "--set", "n_robots=3",
                                        "--set", " comm_radius = 3"], "comm_radius", "twice")
    assert "n_robots" not in err


@pytest.mark.parametrize("head", [["run", "indoor"], ["sweep", "indoor"], ["train", "indoor"],
                                  ["eval", "random"]])
def test_an_out_too_long_for_the_os_is_refused_and_nothing_created(capsys, tmp_path, head):
    _refused_before_work(capsys, [*head, "--out", str(tmp_path / ("d" * 5000))], "--out", "too long")
    # one component over NAME_MAX under a parent that does not exist yet: the parent is not made
    _refused_before_work(capsys, [*head, "--out", str(tmp_path / "parent" / ("d" * 300))],
                         "--out", "too long")
    deep = tmp_path / "/".join(["d" * 200] * 25)  # every name fits, the path is over PATH_MAX
    err = _refused_before_work(capsys, [*head, "--out", str(deep)], "--out", "too long")
    assert len(err) < 300  # the path is shortened in the message
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("head", [["train", "indoor"], ["eval", "random"]])
def test_train_and_eval_refuse_an_out_that_is_a_file(capsys, a_file, head):
    _refused_before_work(capsys, [*head, "--out", str(a_file)], "--out", "is a file")


def test_run_refuses_a_directory_where_it_writes_a_file(capsys, tmp_path):
    out = tmp_path / "out"
    (out / "episode.csv").mkdir(parents=True)
    _refused_before_work(capsys, ["run", "indoor", "--steps", "2", "--no-gif", "--out", str(out),
                                  *TINY], "--out", "episode.csv", "not a file")
    assert sorted(p.name for p in out.iterdir()) == ["episode.csv"]  # nothing was written


@pytest.mark.parametrize("flag, text", [("--num-envs", ""), ("--num-envs", " , "), ("--num-envs", "0"),
                                        ("--num-envs", "2,x"), ("--swarm-scaling", ""),
                                        ("--swarm-scaling", "1")])
def test_bench_refuses_empty_or_bad_lists_instead_of_running_the_default(capsys, flag, text):
    _refused_before_work(capsys, ["bench", flag, text], flag)


def test_bench_and_train_refuse_more_worlds_than_memory_holds(capsys, tmp_path):
    _refused_before_work(capsys, ["bench", "--num-envs", "1,10000000000"], "--num-envs", "GiB")
    _refused_before_work(capsys, ["train", "indoor", "--num-envs", "10000000000", "--out",
                                  str(tmp_path / "t")], "--num-envs", "GiB")
    _refused_before_work(capsys, ["train", "indoor", "--envs", "10000000000", "--out",
                                  str(tmp_path / "t")], "--envs", "GiB")
    assert not (tmp_path / "t").exists()


@pytest.mark.parametrize("value", ["inf", "nan", "0", "-1", "1e9"])
def test_bench_refuses_peer_budgets_that_never_end(capsys, value):
    _refused_before_work(capsys, ["bench", "--peers", "--peers-seconds", value], "--peers-seconds")
