"""The data-only policy file: it acts as the SB3 model it came from, loads without pickle,
and refuses an env whose observations are laid out differently."""

import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("supersuit")

from baselines import ppo  # noqa: E402
from baselines.policy_io import (  # noqa: E402
    DataOnlyPolicy,
    SharedPPOPolicy,
    _normalize,
    load_data_policy,
    scenario_from_dict,
    scenario_to_dict,
)
from infogather_env import infogather_v0, scenarios  # noqa: E402
from infogather_env.cli import CheckpointPolicy, main  # noqa: E402
from infogather_env.spec import ENV_OPTIONS, EnvSpec  # noqa: E402
from infogather_env.sweep import policy_identity  # noqa: E402
from infogather_env.world import Partition  # noqa: E402

#: the trained policy's env: its record and the --set arguments below repeat these values
THREE_ROBOTS = dict(max_cycles=8, n_state_samples=30, n_obs_samples=30, n_robots=3)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny PPO: 3 robots, 2 copies, 2 rollouts of 16 steps (192 agent-steps)."""
    out = tmp_path_factory.mktemp("policy_io")
    model = ppo.train("indoor", total_timesteps=192, seed=0, out=out, n_envs=2,
                      ppo_kwargs=dict(n_steps=16, batch_size=48, n_epochs=2), **THREE_ROBOTS)
    model.get_env().close()
    return out, model


def _no_pickle(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("pickle was called")

    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(pickle, "Unpickler", refuse)


def _observations(n_steps=8, seed=4):
    """Raw observations of a short episode under random actions, (steps * robots, obs)."""
    env = infogather_v0.parallel_env(scenario="indoor", **THREE_ROBOTS)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rows = []
    while env.agents:
        rows.append(np.stack(list(obs.values())))
        obs, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    return np.concatenate(rows[:n_steps])


def test_train_writes_the_data_only_policy_and_it_records_the_scenario(trained):
    out, model = trained
    policy = load_data_policy(out / "policy.npz")
    assert isinstance(policy, DataOnlyPolicy)
    assert policy.scenario == scenarios.get("indoor", n_state_samples=30, n_obs_samples=30,
                                            n_robots=3)
    # the environment as EnvSpec serialises it: every env option, not only those given
    assert sorted(policy.env_options) == sorted(ENV_OPTIONS)
    assert policy.spec == EnvSpec.make("indoor", max_cycles=8, n_state_samples=30,
                                       n_obs_samples=30, n_robots=3)
    vn = model.get_env()
    np.testing.assert_array_equal(policy.obs_mean, vn.obs_rms.mean)
    np.testing.assert_array_equal(policy.obs_var, vn.obs_rms.var)
    assert (policy.clip_obs, policy.epsilon) == (vn.clip_obs, vn.epsilon)
    # a folder means its data-only policy
    assert isinstance(ppo.load_policy(out), DataOnlyPolicy)
    assert isinstance(ppo.load_policy(out / "model.zip", trust_pickle=True), SharedPPOPolicy)


def test_the_shipped_policy_files_of_the_older_record_load_with_their_spec():
    import infogather_env

    files = sorted((Path(infogather_env.__file__).parent / "benchmark" / "policies").glob("*.npz"))
    assert files
    for path in files:
        policy = load_data_policy(path)
        recorded = policy.meta["env_options"]
        assert set(recorded) < set(ENV_OPTIONS)  # written before the full record
        spec = policy.spec
        assert spec.scenario == policy.scenario == scenario_from_dict(policy.meta["scenario"])
        assert {k: getattr(spec, k) for k in recorded} == recorded
        env = infogather_v0.parallel_env(scenario=spec.scenario, max_cycles=spec.max_cycles,
                                         team_reward=spec.team_reward)
        obs, _ = env.reset(seed=0)
        actions = policy.check(env).actions(obs)
        batch = policy.actions_batch(np.stack([obs[a] for a in env.agents])[None])
        np.testing.assert_array_equal(batch[0], np.stack([actions[a] for a in env.agents]))


@pytest.mark.parametrize("name", scenarios.names())
def test_scenario_json_round_trip(name):
    sc = scenarios.get(name)
    text = json.dumps(scenario_to_dict(sc))
    assert scenario_from_dict(json.loads(text)) == sc


def test_data_only_policy_acts_and_evaluates_as_the_sb3_model(trained, monkeypatch):
    out, model = trained
    sb3 = ppo.load_policy(out / "model.zip", trust_pickle=True)
    obs = _observations()
    ref = sb3.predict(obs)
    # the numbers must not all sit at the clip, or the comparison would be empty
    assert np.mean(np.abs(ref) < 1) > 0.5
    _no_pickle(monkeypatch)
    data = load_data_policy(out / "policy.npz")
    got = data.predict(obs)
    # float32 forward passes in two libraries: a 64-wide dot product rounds to ~1e-7 relative
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-5)
    kw = dict(scenario="indoor", episodes=2, seed=30, **THREE_ROBOTS)
    res_data = ppo.evaluate(out / "policy.npz", **kw)
    monkeypatch.undo()
    res_sb3 = ppo.evaluate(out / "model.zip", trust_pickle=True, **kw)
    res_mem = ppo.evaluate(model, **kw)
    # the actions differ by float rounding only (< 1e-5 above; ~1e-7 in practice), i.e. by at
    # most 1e-5 * max_speed * T_s = 2e-6 m a step, 1.6e-5 m over the 8 steps; |dU/dc| is at most
    # a few bits/m here, so rewards and entropies may differ by ~1e-5 bits at the very worst
    # (measured: 1.5e-9). 1e-5 bits is far below any difference between two policies.
    for res in (res_sb3, res_mem):
        assert res["seeds"] == res_data["seeds"]
        for key in ("final_entropy_bits", "episode_rewards", "entropy_curves"):
            np.testing.assert_allclose(res_data[key], res[key], rtol=0, atol=1e-5)


def test_loading_never_unpickles(trained, monkeypatch, capsys):
    out, _ = trained
    _no_pickle(monkeypatch)
    load_data_policy(out / "policy.npz")
    ppo.load_policy(out)  # the folder: its policy.npz
    sets = ["--set", "n_state_samples=30", "--set", "n_obs_samples=30", "--set", "n_robots=3"]
    assert main(["eval", str(out / "policy.npz"), "--against", "static", "--episodes", "1",
                 "--max-cycles", "4", "--out", str(out / "eval"), *sets]) == 0
    assert "ppo" in capsys.readouterr().out
    # the SB3 files do need pickle: the guard is live
    with pytest.raises(ValueError, match="pickle was called"):
        ppo.load_policy(out / "model.zip", trust_pickle=True)


def _rewrite(src, dst, meta_change=None, arrays_change=None):
    with np.load(src, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(str(arrays["meta_json"]))
    if meta_change:
        meta_change(meta)
    arrays["meta_json"] = np.array(json.dumps(meta))
    if arrays_change:
        arrays_change(arrays)
    np.savez(dst, **arrays)
    return dst


def test_a_foreign_or_tampered_layout_is_refused(trained, tmp_path):
    out, _ = trained
    src = out / "policy.npz"
    policy = load_data_policy(src)
    # another scenario: outdoor has more cells, so other slices and another size
    outdoor = infogather_v0.parallel_env(scenario="outdoor", n_state_samples=20,
                                         n_obs_samples=20)
    with pytest.raises(ValueError, match="observation layout does not match"):
        policy.check(outdoor)
    with pytest.raises(ValueError, match="observation layout does not match"):
        ppo.evaluate(src, scenario="outdoor", episodes=1, max_cycles=2, n_state_samples=20,
                     n_obs_samples=20)
    # the same size, slices moved: refused though every array has the right shape
    env = infogather_v0.parallel_env(scenario="indoor", **THREE_ROBOTS)
    policy.check(env)  # the matching env is accepted

    def swap(meta):
        lay = meta["observation_layout"]
        lay["position"], lay["sensor_radius"] = [0, 1], [1, 3]

    moved = load_data_policy(_rewrite(src, tmp_path / "moved.npz", meta_change=swap))
    with pytest.raises(ValueError, match="position: policy"):
        moved.check(env)
    # weights whose shape contradicts the recorded size are refused at load
    bad = _rewrite(src, tmp_path / "bad.npz", arrays_change=lambda a: a.update(
        hidden_0_weight=a["hidden_0_weight"][:, :-1]))
    with pytest.raises(ValueError, match="hidden_0_weight"):
        load_data_policy(bad)
    # an object array (which only pickle can read) is refused, not unpickled
    obj = tmp_path / "obj.npz"
    np.savez(obj, meta_json=np.array([{"format": "x"}], dtype=object))
    with pytest.raises(ValueError, match="not a data-only policy file"):
        load_data_policy(obj)
    wrong = _rewrite(src, tmp_path / "wrong.npz", meta_change=lambda m: m.update(version=99))
    with pytest.raises(ValueError, match="version"):
        load_data_policy(wrong)
    # observations of another size are refused by the forward pass itself
    with pytest.raises(ValueError, match="observations"):
        policy.predict(np.zeros((2, policy.observation_size + 1)))


# ----------------------------------------------------------------- nothing executes from a shared file
class _Poison:
    """Unpickling it writes ``marker``: a stand-in for code run from a shared file."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (self.marker, "ran"))


def _poison_model_zip(src, dst, marker):
    """``src`` (SB3's model.zip) with its observation space replaced by the poison."""
    import base64
    import zipfile

    with zipfile.ZipFile(src) as z:
        entries = {n: z.read(n) for n in z.namelist()}
    data = json.loads(entries["data"])
    data["observation_space"][":serialized:"] = base64.b64encode(
        pickle.dumps(_Poison(marker))).decode()
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(dst, "w") as z:
        for name, blob in entries.items():
            z.writestr(name, blob)


@pytest.fixture(params=["model.zip", "vecnormalize.pkl"])
def poisoned(request, trained, tmp_path):
    """A copy of the trained folder without policy.npz, one of its SB3 files poisoned."""
    out, _ = trained
    run, marker = tmp_path / "shared_run", tmp_path / "marker"
    run.mkdir()
    shutil.copy(out / "model.zip", run / "model.zip")
    shutil.copy(out / "vecnormalize.pkl", run / "vecnormalize.pkl")
    if request.param == "model.zip":
        _poison_model_zip(out / "model.zip", run / "model.zip", marker)
    else:
        (run / "vecnormalize.pkl").write_bytes(pickle.dumps(_Poison(marker)))
    return run, marker


def test_a_poisoned_sb3_file_runs_on_no_path_without_the_opt_in(poisoned, tmp_path, capsys):
    run, marker = poisoned
    env = infogather_v0.parallel_env(scenario="indoor", **THREE_ROBOTS)
    kw = dict(scenario="indoor", episodes=1, **THREE_ROBOTS)
    for load in (lambda: ppo.load_policy(run), lambda: ppo.load_policy(run / "model.zip"),
                 lambda: ppo.evaluate(run, **kw), lambda: ppo.evaluate(run / "model.zip", **kw),
                 lambda: CheckpointPolicy(run)(env)):
        with pytest.raises(ValueError, match=r"--trust-pickle \(trust_pickle=True\)"):
            load()
        assert not marker.exists()
    sets = ["--set", "n_state_samples=30", "--set", "n_obs_samples=30", "--set", "n_robots=3"]
    for argv in (["eval", str(run), "--against", "static", "--episodes", "1"],
                 ["run", "indoor", "--policy", str(run), "--steps", "2", "--no-gif",
                  "--out", str(tmp_path / "run")],
                 ["sweep", "indoor", "--policy", str(run), "--runs", "1", "--steps", "2",
                  "--rounds", "0", "--out", str(tmp_path / "sweep")]):
        assert main([*argv, *sets]) == 2
        assert "--trust-pickle" in capsys.readouterr().err
        assert not marker.exists()
    # the poison is live, so the guard is what stopped it: the opt-in runs it
    with pytest.raises(ValueError, match="could not be loaded"):
        ppo.load_policy(run, trust_pickle=True)
    assert marker.read_text() == "ran"


def test_with_the_opt_in_the_legitimate_sb3_files_load_on_every_path(trained, tmp_path):
    out, model = trained
    run = tmp_path / "own_run"
    run.mkdir()
    for name in ("model.zip", "vecnormalize.pkl"):
        shutil.copy(out / name, run / name)
    policy = ppo.load_policy(run, trust_pickle=True)  # no policy.npz: its model.zip
    assert isinstance(policy, SharedPPOPolicy) and policy.obs_rms is not None
    np.testing.assert_array_equal(policy.obs_rms.var, model.get_env().obs_rms.var)
    factory = CheckpointPolicy(run, trust_pickle=True)
    # the opt-in is not part of the sweep's run key: stored runs of the folder stay valid
    assert policy_identity(factory) == policy_identity(CheckpointPolicy(run))
    assert isinstance(factory(infogather_v0.parallel_env(scenario="indoor", **THREE_ROBOTS)),
                      SharedPPOPolicy)
    sets = ["--set", "n_state_samples=30", "--set", "n_obs_samples=30", "--set", "n_robots=3",
            "--trust-pickle"]
    assert main(["eval", str(run), "--against", "static", "--episodes", "1", "--max-cycles", "3",
                 *sets]) == 0
    assert main(["run", "indoor", "--policy", str(run), "--steps", "2", "--no-gif",
                 "--out", str(tmp_path / "run"), *sets]) == 0
    assert main(["sweep", "indoor", "--policy", str(run), "--runs", "1", "--steps", "2",
                 "--rounds", "0", "--out", str(tmp_path / "sweep"), *sets]) == 0


def test_an_sb3_model_is_refused_by_an_env_of_another_layout_of_the_same_width(trained):
    out, model = trained
    other = scenarios.get("indoor", **{k: v for k, v in THREE_ROBOTS.items() if k != "max_cycles"})
    centers = other.partition.centers
    other = other.replace(partition=Partition.voronoi(6, (tuple(centers.min(0)),
                                                          tuple(centers.max(0))), seed=0),
                          n_values=4)
    env = infogather_v0.parallel_env(scenario=other, max_cycles=8)
    assert env.observation_space("robot_0").shape == model.observation_space.shape == (40,)
    for policy in (ppo.load_policy(out / "model.zip", trust_pickle=True),
                   SharedPPOPolicy.from_model(model), load_data_policy(out / "policy.npz")):
        with pytest.raises(ValueError, match="observation layout does not match"):
            policy.check(env)
        assert policy.check(infogather_v0.parallel_env(scenario="indoor", **THREE_ROBOTS)) is policy
    with pytest.raises(ValueError, match="observation layout does not match"):
        ppo.evaluate(out / "model.zip", scenario=other, episodes=1, max_cycles=2,
                     trust_pickle=True)
    with pytest.raises(ValueError, match="observation layout does not match"):
        ppo.evaluate(model, scenario=other, episodes=1, max_cycles=2)
    # another width is refused too (outdoor: more cells)
    outdoor = infogather_v0.parallel_env(scenario="outdoor", n_state_samples=20, n_obs_samples=20)
    with pytest.raises(ValueError, match="takes 40 inputs"):
        SharedPPOPolicy.from_model(model).check(outdoor)


def _set(**fields):
    return lambda meta: meta.update(fields)


@pytest.mark.parametrize("field, meta_change, arrays_change", [
    # the case: two hidden layers, a record of one
    ("n_hidden_layers", _set(n_hidden_layers=1), None),
    ("n_hidden_layers", None, lambda a: a.update(hidden_2_weight=a["hidden_1_weight"],
                                                  hidden_2_bias=a["hidden_1_bias"])),
    ("hidden_sizes", _set(hidden_sizes=[32, 64]), None),
    # a consistent 32-wide first layer behind a record of 64
    ("hidden_sizes", None, lambda a: a.update(hidden_0_weight=a["hidden_0_weight"][:32],
                                              hidden_0_bias=a["hidden_0_bias"][:32],
                                              hidden_1_weight=a["hidden_1_weight"][:, :32])),
    ("hidden_k_weight", None, lambda a: a.update(hidden_2_weight=a.pop("hidden_1_weight"),
                                                 hidden_2_bias=a.pop("hidden_1_bias"))),
    ("hidden_1_bias", None, lambda a: a.pop("hidden_1_bias")),
    ("action_weight", None, lambda a: a.update(action_weight=a["action_weight"][:1])),
    ("obs_mean", None, lambda a: a.update(obs_mean=a["obs_mean"][:-1])),
    ("obs_var", None, lambda a: a.update(obs_var=np.append(a["obs_var"], 1.0))),
    ("obs_var", None, lambda a: a.update(obs_var=-a["obs_var"])),
    ("obs_mean", _set(normalize_observations=False, clip_obs=None, epsilon=None), None),
    ("clip_obs", _set(normalize_observations=False), lambda a: [a.pop("obs_mean"),
                                                                a.pop("obs_var")]),
    ("normalize_observations", _set(normalize_observations="yes"), None),
    ("clip_obs", _set(clip_obs=0.0), None),
    ("clip_obs", _set(clip_obs=-10.0), None),
    ("clip_obs", _set(clip_obs=float("nan")), None),
    ("clip_obs", _set(clip_obs=float("inf")), None),
    ("clip_obs", _set(clip_obs="10"), None),
    ("epsilon", _set(epsilon=0.0), None),
    ("epsilon", _set(epsilon=None), None),
    ("extra_layer", None, lambda a: a.update(extra_layer=np.zeros(3, np.float32))),
    ("observation_size", _set(observation_size="40"), None),
    ("activation", _set(activation="sigmoid"), None),
    ("scenario", _set(scenario=None), None),
    ("n_values", lambda m: m["scenario"].update(n_values=-1), None),
    ("env_options", _set(env_options=[]), None),
    ("format", _set(format="other"), None),
])
def test_a_record_that_disagrees_with_the_arrays_is_refused(trained, tmp_path, field, meta_change,
                                                            arrays_change):
    out, _ = trained
    load_data_policy(out / "policy.npz")  # the untouched file loads
    bad = _rewrite(out / "policy.npz", tmp_path / "bad.npz", meta_change, arrays_change)
    with pytest.raises(ValueError, match=field) as err:
        load_data_policy(bad)
    assert str(bad) in str(err.value)  # the error names the file too


def test_damaged_files_raise_value_errors_naming_the_file(trained, tmp_path):
    out, _ = trained
    data = (out / "policy.npz").read_bytes()
    for cut in (0, 30, len(data) // 3, len(data) // 2, len(data) - 22, len(data) - 1):
        bad = tmp_path / f"cut{cut}.npz"
        bad.write_bytes(data[:cut])
        with pytest.raises(ValueError, match="not a data-only policy file") as err:
            load_data_policy(bad)
        assert str(bad) in str(err.value)
    text = tmp_path / "text.npz"
    np.savez(text, meta_json=np.array("{not json"))
    with pytest.raises(ValueError, match="meta_json: not JSON") as err:
        load_data_policy(text)
    assert str(text) in str(err.value)
    for name in ("model.zip", "vecnormalize.pkl"):
        run = tmp_path / f"damaged_{name}"
        run.mkdir()
        for f in ("model.zip", "vecnormalize.pkl"):
            shutil.copy(out / f, run / f)
        (run / name).write_bytes((out / name).read_bytes()[:100])
        with pytest.raises(ValueError, match="could not be loaded"):
            ppo.load_policy(run / "model.zip", trust_pickle=True)


def test_normalisation_is_sb3s_vecnormalize_on_near_zero_variances(trained, tmp_path):
    """The oracle is SB3's own ``VecNormalize.normalize_obs``, epsilon inside the square root."""
    import copy

    out, model = trained
    vn = copy.copy(model.get_env())
    vn.obs_rms = copy.deepcopy(vn.obs_rms)
    size = vn.obs_rms.var.shape[0]
    vn.obs_rms.var = np.resize([0.0, 1e-14, 1e-10, 1e-8, 1e-6, 1.0], size)
    rng = np.random.default_rng(3)
    obs = (vn.obs_rms.mean + rng.uniform(-3e-3, 3e-3, (64, size))).astype(np.float32)
    want = vn.normalize_obs(obs)
    # on the zero variances, offsets below 10 sqrt(epsilon) = 1e-3 are not clipped (epsilon
    # outside the root would clip them all), the larger ones are
    zero = vn.obs_rms.var == 0
    assert 0.1 < np.mean(np.abs(want[:, zero]) < vn.clip_obs) < 0.9
    policy = load_data_policy(_rewrite(out / "policy.npz", tmp_path / "tiny_var.npz",
                                       arrays_change=lambda a: a.update(obs_var=vn.obs_rms.var)))
    got = _normalize(obs, policy.obs_mean, policy.obs_var, policy.epsilon, policy.clip_obs)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    # and the actions follow: SB3's network on SB3's normalised observations
    act, _ = model.predict(want, deterministic=True)
    np.testing.assert_allclose(policy.predict(obs), np.clip(act, -1, 1), rtol=0, atol=1e-5)


def test_the_opt_in_must_be_a_bool(trained):
    out, _ = trained
    for bad in ("yes", 1, None):
        with pytest.raises(ValueError, match="trust_pickle"):
            ppo.load_policy(out / "model.zip", trust_pickle=bad)
        with pytest.raises(ValueError, match="trust_pickle"):
            CheckpointPolicy(out, trust_pickle=bad)
