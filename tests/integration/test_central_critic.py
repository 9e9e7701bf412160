"""The centralized critic (MAPPO-style): slots [obs, state()], an actor that reads only obs,
a data-only export of that actor, and the training options that build it."""

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from baselines import ppo  # noqa: E402
from baselines.engine_vec_env import engine_vec_env_class  # noqa: E402
from infogather_env import infogather_v0  # noqa: E402
from infogather_env.cli import main  # noqa: E402
from tests.configs import SHORT  # noqa: E402

TRAIN_PPO = dict(n_steps=32, batch_size=80, n_epochs=2)


def test_vector_env_final_state_is_the_single_envs_last_state():
    """The oracle: world k's ended-episode state() equals parallel_env(seed s + k)'s last."""
    vec = infogather_v0.vector_env(2, **SHORT)
    vec.reset(seed=5)
    singles = [infogather_v0.parallel_env(**SHORT) for _ in range(2)]
    for k, env in enumerate(singles):
        env.reset(seed=5 + k)
    rng = np.random.default_rng(1)
    for step in range(SHORT["max_cycles"]):
        a = rng.uniform(-1, 1, (2, 5, 2))
        _, _, _, _, infos = vec.step(a)
        for k, env in enumerate(singles):
            env.step({ag: a[k, i] for i, ag in enumerate(env.possible_agents)})
        if step < SHORT["max_cycles"] - 1:
            assert "final_state" not in infos
    assert infos["_final"].all()
    for k, env in enumerate(singles):
        np.testing.assert_allclose(infos["final_state"][k], env.state(), rtol=0, atol=1e-6)
    # the returned state is the new episode's (k = 0), not the ended one's
    assert not np.array_equal(vec.state(), infos["final_state"])


@pytest.mark.parametrize("failures", [None, {"robot_2": 3}])
def test_critic_slots_are_obs_then_their_worlds_state(failures):
    """Every slot row is [the plain adapter's row, its world's state()], across two episodes."""
    kw = dict(SHORT, failures=failures)
    vec = engine_vec_env_class()("indoor", num_envs=3, seed=11, critic_state=True, **kw)
    plain = engine_vec_env_class()("indoor", num_envs=3, seed=11, **kw)
    ref = infogather_v0.vector_env(3, **kw)
    ref.reset(seed=11)
    d = vec.actor_dim
    assert d == plain.observation_space.shape[0]
    assert vec.observation_space.shape == (d + vec.vector_env.single_state_space.shape[0],)
    obs, obs_plain = vec.reset(), plain.reset()
    np.testing.assert_array_equal(obs[:, :d], obs_plain)
    np.testing.assert_array_equal(obs[:, d:], np.repeat(vec.vector_env.state(), 5, axis=0))
    rng = np.random.default_rng(0)
    for _ in range(14):
        a = rng.uniform(-1, 1, (15, 2)).astype(np.float32)
        obs, rew, done, infos = vec.step(a)
        o2, r2, d2, i2 = plain.step(a)
        *_, r_inf = ref.step(a.reshape(3, 5, 2))
        np.testing.assert_array_equal(ref.state(), vec.vector_env.state())
        np.testing.assert_array_equal(obs[:, :d], o2)
        np.testing.assert_array_equal(rew, r2)
        np.testing.assert_array_equal(done, d2)
        zero = ~o2.any(axis=1)  # a failed robot's slot: zero in both parts
        assert not obs[zero].any()
        np.testing.assert_array_equal(obs[~zero, d:],
                                      np.repeat(vec.vector_env.state(), 5, axis=0)[~zero])
        for j in np.flatnonzero(done):
            k = j // 5
            term = infos[j]["terminal_observation"]
            np.testing.assert_array_equal(term[:d], i2[j]["terminal_observation"])
            # an ended world's slot: its last state (time 1.0); a robot failing mid-episode:
            # the current state
            last = r_inf["final_state"][k] if r_inf["_final"][k] else ref.state()[k]
            np.testing.assert_array_equal(term[d:], last)
            assert term[-1] == (1.0 if r_inf["_final"][k] else ref.state()[k, -1])
        assert vec.observation_space.contains(obs[0])


def test_critic_state_and_centralized_critic_refuse_bad_values():
    with pytest.raises(ValueError, match="critic_state"):
        engine_vec_env_class()("indoor", num_envs=1, critic_state="yes", **SHORT)
    with pytest.raises(ValueError, match="centralized_critic"):
        ppo.train("indoor", total_timesteps=10, backend="supersuit", centralized_critic=True,
                  **SHORT)
    with pytest.raises(ValueError, match="centralized_critic"):
        ppo.train("indoor", total_timesteps=10, centralized_critic=1, **SHORT)


def test_the_actor_reads_only_obs_and_the_critic_reads_the_state():
    import torch
    from stable_baselines3 import PPO

    from baselines.central_critic import CentralCriticPolicy

    venv = engine_vec_env_class()("indoor", num_envs=2, seed=0, critic_state=True, **SHORT)
    d = venv.actor_dim
    model = PPO(CentralCriticPolicy, venv, seed=0, n_steps=8, batch_size=40, device="cpu",
                policy_kwargs={"actor_dim": d, "net_arch": [16, 16]})
    pol = model.policy
    assert pol.mlp_extractor.policy_net[0].in_features == d
    assert pol.mlp_extractor.value_net[0].in_features == venv.observation_space.shape[0]
    x = torch.as_tensor(venv.reset())
    y = x.clone()
    y[:, d:] += torch.randn_like(y[:, d:])  # another global state
    z = x.clone()
    z[:, :d] += torch.randn_like(z[:, :d])  # other own observations
    with torch.no_grad():
        act = [pol.get_distribution(v).distribution.mean for v in (x, y, z)]
        val = [pol.predict_values(v) for v in (x, y, z)]
    torch.testing.assert_close(act[0], act[1], rtol=0, atol=0)
    assert not torch.allclose(act[0], act[2])
    assert not torch.allclose(val[0], val[1])
    with pytest.raises(ValueError, match="actor_dim"):
        PPO(CentralCriticPolicy, venv, device="cpu",
            policy_kwargs={"actor_dim": venv.observation_space.shape[0] + 1})
    venv.close()


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("central_critic")
    model = ppo.train("indoor", total_timesteps=640, seed=0, out=out, num_envs=2,
                      centralized_critic=True, team_reward=True, ppo_kwargs=TRAIN_PPO,
                      max_cycles=10, n_state_samples=30, n_obs_samples=30)
    return out, model


def test_training_writes_an_actor_that_acts_as_the_model_on_the_plain_env(trained):
    out, model = trained
    stats = json.loads((out / "train.json").read_text())
    assert stats["centralized_critic"] is True and stats["total_timesteps"] == 640
    data = ppo.load_data_policy(out / "policy.npz")
    kw = dict(max_cycles=10, n_state_samples=30, n_obs_samples=30, team_reward=True)
    env = infogather_v0.parallel_env(**kw)
    obs, _ = env.reset(seed=3)
    o = np.stack(list(obs.values()))
    # the oracle: SB3's own forward pass on the normalized [obs, state()] rows
    full = np.concatenate([o, np.tile(env.state(), (len(o), 1))], axis=1)
    want, _ = model.predict(model.get_env().normalize_obs(full), deterministic=True)
    want = np.clip(want, -1, 1)
    assert np.mean(np.abs(want) < 1) > 0.5  # not all at the clip
    np.testing.assert_allclose(data.predict(o), want, rtol=0, atol=1e-5)
    for loaded in (ppo.load_policy(out / "model.zip", trust_pickle=True),
                   ppo.SharedPPOPolicy.from_model(model)):
        np.testing.assert_allclose(loaded.predict(o), want, rtol=0, atol=1e-5)
    res = ppo.evaluate(out / "policy.npz", episodes=1, seed=40, **kw)
    res_zip = ppo.evaluate(out / "model.zip", episodes=1, seed=40, trust_pickle=True, **kw)
    np.testing.assert_allclose(res["entropy_curves"], res_zip["entropy_curves"], atol=1e-5)


def test_cli_train_centralized_critic_and_team_reward(tmp_path, capsys):
    out = tmp_path / "run"
    main(["train", "indoor", "--timesteps", "320", "--num-envs", "1", "--max-cycles", "8",
          "--team-reward", "--centralized-critic", "--out", str(out),
          "--set", "n_state_samples=30", "--set", "n_obs_samples=30"])
    stats = json.loads((out / "train.json").read_text())
    assert stats["centralized_critic"] is True
    assert stats["overrides"]["team_reward"] == "True"
    assert ppo.load_data_policy(out / "policy.npz").env_options["team_reward"] is True
