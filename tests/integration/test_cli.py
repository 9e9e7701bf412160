"""The command line refuses bad input with one line naming it, exit code 2, before any work."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from infogather_env.cli import main
from infogather_env.scenarios import parse_overrides
from tests.configs import TINY, cli_args

TINY_ARGS = cli_args(TINY)
ENV = dict(os.environ, SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg",
           PYTHONPATH=str(Path(__file__).resolve().parents[2]))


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


def test_the_shared_sizes_reach_the_command_line_as_given():
    # the commands below run with TINY_ARGS: its --set pairs parse back to exactly the shared sizes
    assert TINY_ARGS[::2] == ["--set"] * len(TINY)
    assert parse_overrides(TINY_ARGS[1::2]) == dict(TINY)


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
    _refused(capsys, ["sweep", "indoor", "--out", str(a_file), *TINY_ARGS], "is a file")
    _refused(capsys, ["sweep", "indoor", "--out", str(a_file / "sub"), *TINY_ARGS], "cannot create")


def test_run_refuses_a_read_only_out(tmp_path):
    out = tmp_path / "ro"
    out.mkdir()
    argv = [sys.executable, "-m", "infogather_env.cli", "run", "indoor", "--steps", "2", "--no-gif",
            "--out", str(out), *TINY_ARGS]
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


# ----------------------------------------------------------------- nothing executes from a shared file
class _Poison:
    """Unpickling it writes ``marker``: a stand-in for code run from a shared file."""

    def __init__(self, marker):
        self.marker = Path(marker)

    def __reduce__(self):
        return (Path.write_text, (self.marker, "ran"))


def _poisoned_model_zip(path, marker):
    """A zip laid out as SB3's ``model.zip`` whose ``data`` record deserializes the poison."""
    import base64
    import json
    import pickle
    import zipfile

    blob = base64.b64encode(pickle.dumps(_Poison(marker))).decode()
    data = {"observation_space": {":type:": "<class 'gymnasium.spaces.box.Box'>",
                                  ":serialized:": blob}}
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps(data))


@pytest.fixture(params=["model.zip", "vecnormalize.pkl"])
def poisoned(request, tmp_path):
    """A training folder without policy.npz, one of whose SB3 files runs code when unpickled."""
    import pickle

    run, marker = tmp_path / "shared_run", tmp_path / "marker"
    run.mkdir()
    if request.param == "model.zip":
        _poisoned_model_zip(run / "model.zip", marker)
    else:
        (run / "model.zip").write_bytes(b"not read without the opt-in")
        (run / "vecnormalize.pkl").write_bytes(pickle.dumps(_Poison(marker)))
    return run, marker


def test_a_poisoned_pickle_never_runs_without_the_opt_in(capsys, tmp_path, poisoned):
    run, marker = poisoned
    out = str(tmp_path / "out")
    for argv in (["eval", str(run), "--against", "static", "--out", out],
                 ["eval", str(run / "model.zip"), "--against", "static", "--out", out],
                 ["run", "indoor", "--policy", str(run), "--steps", "2", "--no-gif", "--out", out,
                  *TINY_ARGS],
                 ["sweep", "indoor", "--policy", str(run), "--runs", "1", "--steps", "2",
                  "--rounds", "0", "--out", out, *TINY_ARGS]):
        _refused(capsys, argv, "--trust-pickle", "trust_pickle=True", str(run))
        assert not marker.exists(), argv
    assert not (tmp_path / "out").exists()  # refused before anything was made


def test_the_poison_is_live_with_the_opt_in(tmp_path):
    """The guard above is what stops it: with --trust-pickle the poisoned model.zip runs."""
    pytest.importorskip("stable_baselines3")
    run, marker = tmp_path / "shared_run", tmp_path / "marker"
    run.mkdir()
    _poisoned_model_zip(run / "model.zip", marker)
    rc = main(["run", "indoor", "--policy", str(run), "--trust-pickle", "--steps", "2", "--no-gif",
               "--out", str(tmp_path / "out"), *TINY_ARGS])
    assert rc == 2 and marker.read_text() == "ran"  # ran, then SB3 found no model in it


def _data_policy_file(path, sc, hidden=(8,), seed=0):
    """A hand-built data-only policy for Scenario ``sc`` (random weights, no normalisation)."""
    import json

    import numpy as np

    from baselines.policy_io import scenario_to_dict
    from infogather_env.env import observation_layout

    lay = observation_layout(sc.n_cells, sc.n_values)
    size = lay["time"].stop
    rng = np.random.default_rng(seed)
    arrays, n_in = {}, size
    for k, n_out in enumerate(hidden):
        arrays[f"hidden_{k}_weight"] = rng.normal(size=(n_out, n_in)).astype(np.float32)
        arrays[f"hidden_{k}_bias"] = np.zeros(n_out, np.float32)
        n_in = n_out
    arrays["action_weight"] = rng.normal(size=(2, n_in)).astype(np.float32)
    arrays["action_bias"] = np.zeros(2, np.float32)
    meta = {"format": "infogather-policy", "version": 1, "observation_size": size,
            "observation_layout": {k: [s.start, s.stop] for k, s in lay.items()},
            "n_hidden_layers": len(hidden), "hidden_sizes": list(hidden), "activation": "tanh",
            "normalize_observations": False, "clip_obs": None, "epsilon": None,
            "scenario": scenario_to_dict(sc), "env_options": {}}
    np.savez(path, meta_json=np.array(json.dumps(meta)), **arrays)
    return path


def _six_cells_four_values():
    """indoor with 6 cells and V = 4: 40 inputs, as indoor's 10 cells and V = 2."""
    from infogather_env import scenarios
    from infogather_env.world import Partition

    sc = scenarios.get("indoor")
    centers = sc.partition.centers
    part = Partition.voronoi(6, (tuple(centers.min(0)), tuple(centers.max(0))), seed=0)
    return sc.replace(partition=part, n_values=4)


def test_run_and_sweep_refuse_a_policy_of_another_layout_of_the_same_width(capsys, tmp_path):
    from infogather_env import scenarios
    from infogather_env.env import observation_layout

    other = _six_cells_four_values()
    indoor = scenarios.get("indoor")
    width = observation_layout(indoor.n_cells, indoor.n_values)["time"].stop
    assert observation_layout(other.n_cells, other.n_values)["time"].stop == width == 40
    foreign = _data_policy_file(tmp_path / "six_cells.npz", other)
    out = tmp_path / "out"
    for argv in (["run", "indoor", "--policy", str(foreign), "--steps", "2", "--no-gif",
                  "--out", str(out), *TINY_ARGS],
                 ["sweep", "indoor", "--policy", str(foreign), "--runs", "1", "--steps", "2",
                  "--rounds", "0", "--out", str(out), *TINY_ARGS]):
        _refused(capsys, argv, "observation layout does not match", "marginals: policy")
    assert not list(out.glob("*.png")) and not list(out.glob("runs/*.npz"))  # nothing ran
    # the same kind of file with the env's own layout runs on both paths
    own = _data_policy_file(tmp_path / "indoor.npz", indoor)
    assert main(["run", "indoor", "--policy", str(own), "--steps", "2", "--no-gif",
                 "--out", str(out), *TINY_ARGS]) == 0
    assert main(["sweep", "indoor", "--policy", str(own), "--runs", "1", "--steps", "2",
                 "--rounds", "0", "--out", str(out / "sweep"), *TINY_ARGS]) == 0


def test_train_and_eval_refuse_an_out_that_is_a_file(capsys, a_file):
    _refused(capsys, ["train", "indoor", "--timesteps", "64", "--out", str(a_file)],
             str(a_file), "is a file")
    _refused(capsys, ["train", "indoor", "--out", str(a_file / "sub")], "cannot create")
    _refused(capsys, ["eval", "static", "--against", "random", "--out", str(a_file)],
             str(a_file), "is a file")
    assert "training PPO" not in capsys.readouterr().out


def test_a_damaged_data_only_file_or_sweep_record_is_refused_by_name(capsys, tmp_path):
    from infogather_env import scenarios, sweep

    good = _data_policy_file(tmp_path / "good.npz", scenarios.get("indoor"))
    data = good.read_bytes()
    for cut in (10, len(data) // 2, len(data) - 10):
        bad = tmp_path / f"cut{cut}.npz"
        bad.write_bytes(data[:cut])
        _refused(capsys, ["eval", str(bad), "--against", "static", "--out", str(tmp_path / "o")],
                 str(bad), "not a data-only policy file")
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="config.json"):
        sweep.load_runs(tmp_path)
    (tmp_path / "config.json").write_text('{"cells": [{"point": {}, "seeds": [0]}]}')
    with pytest.raises(ValueError, match=r"config.json.*cells\[0\]\.files"):
        sweep.load_runs(tmp_path)


def test_the_console_script_refuses_a_poisoned_folder_too(tmp_path, poisoned):
    run, marker = poisoned
    for argv in (["eval", str(run), "--against", "static"],
                 ["sweep", "indoor", "--policy", str(run), "--runs", "1", "--steps", "2",
                  "--out", str(tmp_path / "out"), *TINY_ARGS]):
        r = subprocess.run([sys.executable, "-m", "infogather_env.cli", *argv], env=ENV,
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 2 and "--trust-pickle" in r.stderr, r.stderr
        assert "Traceback" not in r.stderr and not marker.exists()


@pytest.mark.parametrize("command", ["run", "sweep", "train"])
def test_help_lists_every_preset(capsys, command):
    from infogather_env import scenarios

    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps the help
    assert "preset name: " + ", ".join(scenarios.names()) in text
    assert "swarm100_staggered" in scenarios.names()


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
                 "--no-centralized", "--out", str(tmp_path / "run"), *TINY_ARGS]) == 0
    assert main(["sweep", "indoor", "--seed", str(2**63 - 2), "--runs", "2", "--steps", "1",
                 "--rounds", "0", "--out", str(tmp_path / "sweep"), *TINY_ARGS]) == 0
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
def test_train_and_eval_refuse_an_out_file_before_any_work(capsys, a_file, head):
    _refused_before_work(capsys, [*head, "--out", str(a_file)], "--out", "is a file")


def test_run_refuses_a_directory_where_it_writes_a_file(capsys, tmp_path):
    out = tmp_path / "out"
    (out / "episode.csv").mkdir(parents=True)
    _refused_before_work(capsys, ["run", "indoor", "--steps", "2", "--no-gif", "--out", str(out),
                                  *TINY_ARGS], "--out", "episode.csv", "not a file")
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
