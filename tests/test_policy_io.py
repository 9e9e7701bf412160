"""The data-only policy file: it acts as the SB3 model it came from, loads without pickle,
and refuses an env whose observations are laid out differently."""

import json
import pickle

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("supersuit")

from baselines import ppo  # noqa: E402
from baselines.policy_io import (  # noqa: E402
    DataOnlyPolicy,
    SharedPPOPolicy,
    load_data_policy,
    scenario_from_dict,
    scenario_to_dict,
)
from infogather_env import infogather_v0, scenarios  # noqa: E402
from infogather_env.cli import main  # noqa: E402

TINY = dict(max_cycles=8, n_state_samples=30, n_obs_samples=30, n_robots=3)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny PPO: 3 robots, 2 copies, 2 rollouts of 16 steps (192 agent-steps)."""
    out = tmp_path_factory.mktemp("policy_io")
    model = ppo.train("indoor", total_timesteps=192, seed=0, out=out, n_envs=2,
                      ppo_kwargs=dict(n_steps=16, batch_size=48, n_epochs=2), **TINY)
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
    env = infogather_v0.parallel_env(scenario="indoor", **TINY)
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
    assert policy.env_options == {"max_cycles": 8}
    vn = model.get_env()
    np.testing.assert_array_equal(policy.obs_mean, vn.obs_rms.mean)
    np.testing.assert_array_equal(policy.obs_var, vn.obs_rms.var)
    assert (policy.clip_obs, policy.epsilon) == (vn.clip_obs, vn.epsilon)
    # a folder means its data-only policy
    assert isinstance(ppo.load_policy(out), DataOnlyPolicy)
    assert isinstance(ppo.load_policy(out / "model.zip", trust_pickle=True), SharedPPOPolicy)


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
    kw = dict(scenario="indoor", episodes=2, seed=30, **TINY)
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
    with pytest.raises(AssertionError, match="pickle was called"):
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
    env = infogather_v0.parallel_env(scenario="indoor", **TINY)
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
