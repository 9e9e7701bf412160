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
                  *TINY],
                 ["sweep", "indoor", "--policy", str(run), "--runs", "1", "--steps", "2",
                  "--rounds", "0", "--out", out, *TINY]):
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
               "--out", str(tmp_path / "out"), *TINY])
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
                  "--out", str(out), *TINY],
                 ["sweep", "indoor", "--policy", str(foreign), "--runs", "1", "--steps", "2",
                  "--rounds", "0", "--out", str(out), *TINY]):
        _refused(capsys, argv, "observation layout does not match", "marginals: policy")
    assert not list(out.glob("*.png")) and not list(out.glob("runs/*.npz"))  # nothing ran
    # the same kind of file with the env's own layout runs on both paths
    own = _data_policy_file(tmp_path / "indoor.npz", indoor)
    assert main(["run", "indoor", "--policy", str(own), "--steps", "2", "--no-gif",
                 "--out", str(out), *TINY]) == 0
    assert main(["sweep", "indoor", "--policy", str(own), "--runs", "1", "--steps", "2",
                 "--rounds", "0", "--out", str(out / "sweep"), *TINY]) == 0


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
                  "--out", str(tmp_path / "out"), *TINY]):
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
