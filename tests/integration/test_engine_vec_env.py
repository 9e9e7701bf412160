"""baselines.engine_vec_env: the vector engine as an SB3 VecEnv, one slot per (world, robot)."""

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from baselines.engine_vec_env import engine_vec_env_class, make_engine_vec_env  # noqa: E402
from infogather_env import infogather_v0  # noqa: E402
from tests.configs import SHORT, TINY  # noqa: E402


def _actions(rng, n):
    return rng.uniform(-1, 1, (n, 2)).astype(np.float32)


@pytest.mark.parametrize("failures", [None, {"robot_2": 3}, {f"robot_{i}": 4 for i in range(5)}])
def test_slots_are_the_vector_envs_arrays_with_sb3s_episode_ends(failures):
    """The vector env is the oracle: every slot, every step, across two episode boundaries."""
    kw = dict(SHORT, failures=failures)
    vec = engine_vec_env_class()("indoor", num_envs=3, seed=11, **kw)
    ref = infogather_v0.vector_env(3, **kw)
    assert vec.num_envs == 15 and vec.observation_space == ref.single_observation_space
    obs = vec.reset()
    ref_obs, _ = ref.reset(seed=11)
    np.testing.assert_array_equal(obs, ref_obs.reshape(15, -1))
    rng = np.random.default_rng(0)
    dead = np.zeros((3, 5), bool)
    n_done = np.zeros(15, int)
    for _ in range(14):
        a = _actions(rng, 15)
        obs, rew, done, infos = vec.step(a)
        r_obs, r_rew, r_term, r_trunc, r_inf = ref.step(a.reshape(3, 5, 2))
        ended = r_inf["_final"]
        want_done = ((r_term | r_trunc) & ~dead).reshape(-1)
        np.testing.assert_array_equal(done, want_done)
        np.testing.assert_array_equal(rew, r_rew.reshape(-1).astype(np.float32))
        failed_now = (want_done.reshape(3, 5) & ~ended[:, None]).reshape(-1)
        np.testing.assert_array_equal(obs[~failed_now], r_obs.reshape(15, -1)[~failed_now])
        assert not obs[failed_now].any()  # a failed slot holds zeros from the next observation
        for j in range(15):
            k, i = divmod(j, 5)
            if not done[j]:
                assert "terminal_observation" not in infos[j]
                continue
            src = r_inf["final_observation"] if ended[k] else r_obs
            np.testing.assert_array_equal(infos[j]["terminal_observation"], src[k, i])
            assert infos[j]["terminal_observation"].any()  # a real observation, never zeros
            ent = (r_inf["final_info"] if ended[k] else r_inf)["entropy_bits"][k, i]
            assert infos[j]["final_entropy_bits"] == ent
            assert infos[j].get("TimeLimit.truncated", False) == bool(r_trunc[k, i] and not r_term[k, i])
        dead = r_term & ~ended[:, None]
        n_done += done
    # every slot is done exactly once per episode (a failed robot on its failure, not again at
    # its world's end): 14 steps hold episodes ending at 6 and 12, or at 4, 8, 12 when every
    # robot fails at step 4
    np.testing.assert_array_equal(n_done, 3 if failures and len(failures) == 5 else 2)


def test_seed_reaches_the_worlds_and_truncation_bootstrap_can_be_off():
    vec = engine_vec_env_class()("indoor", num_envs=2, bootstrap_truncation=False, **SHORT)
    assert vec.seed(7) == [7] * 5 + [8] * 5
    obs = vec.reset()
    for k in range(2):
        single, _ = infogather_v0.parallel_env(scenario="indoor", **SHORT).reset(seed=7 + k)
        np.testing.assert_array_equal(obs[5 * k:5 * (k + 1)], np.stack(list(single.values())))
    for _ in range(SHORT["max_cycles"]):
        _, _, done, infos = vec.step(np.zeros((10, 2), np.float32))
    assert done.all() and not any("TimeLimit.truncated" in info for info in infos)
    with pytest.raises(ValueError, match="actions"):
        vec.step(np.zeros((5, 2), np.float32))
    with pytest.raises(ValueError, match="actions"):
        vec.step(np.full((10, 2), np.nan, np.float32))  # the vector env refuses NaN
    with pytest.raises(ValueError, match="seed"):
        engine_vec_env_class()("indoor", num_envs=1, seed=-1, **SHORT)
    with pytest.raises(ValueError, match="num_envs"):
        engine_vec_env_class()("indoor", num_envs=0, **SHORT)


def test_sb3_wrappers_run_on_it_and_attributes_render_close():
    from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor, VecNormalize

    base = engine_vec_env_class()("indoor", num_envs=2, seed=0, render_mode="rgb_array",
                                  failures={"robot_1": 2}, **SHORT)
    vec = VecNormalize(VecMonitor(VecCheckNan(base, raise_exception=True),
                                  info_keywords=("final_entropy_bits",)))
    vec.seed(0)
    obs = vec.reset()
    assert obs.shape == (10, 40)
    episodes = []
    for _ in range(8):
        obs, rew, done, infos = vec.step(np.ones((10, 2), np.float32))
        episodes += [info["episode"] for info in infos if "episode" in info]
        assert np.isfinite(obs).all() and np.isfinite(rew).all()
    # the failing slots (1 of each world) end at step 2, every slot at 6
    assert len(episodes) == 2 + 10
    assert vec.get_attr("max_cycles") == [6] * 10 and vec.get_attr("render_mode", [0, 3]) == [
        "rgb_array"] * 2
    assert vec.env_method("state")[0].shape == (2, base.vector_env.single_state_space.shape[0])
    vec.set_attr("max_cycles", 6)
    assert vec.env_is_wrapped(VecMonitor) == [False] * 10
    frames = base.get_images()
    assert len(frames) == 2 and frames[0].ndim == 3 and frames[0].dtype == np.uint8
    assert vec.render(mode="rgb_array").ndim == 3
    vec.close()


def _first_rollout(seed):
    from stable_baselines3 import PPO

    venv = make_engine_vec_env("indoor", num_envs=2, **SHORT)
    model = PPO("MlpPolicy", venv, seed=seed, n_steps=8, batch_size=40, n_epochs=1, device="cpu")
    model.learn(8 * venv.num_envs)
    buf = model.rollout_buffer
    venv.close()
    return buf.observations.copy(), buf.actions.copy(), buf.rewards.copy()


def test_ppo_same_seed_same_first_rollout():
    a, b, c = _first_rollout(0), _first_rollout(0), _first_rollout(1)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])


def test_ppo_runs_a_few_hundred_steps_through_the_adapter():
    from stable_baselines3 import PPO

    venv = make_engine_vec_env("indoor", num_envs=2, seed=0, **SHORT)
    model = PPO("MlpPolicy", venv, seed=0, n_steps=16, batch_size=80, n_epochs=2, device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(480)
    assert model.num_timesteps == 480
    # two updates changed the weights (an update that never runs leaves them as they were)
    assert any(not np.array_equal(p0.numpy(), p.detach().numpy())
               for p0, p in zip(before, model.policy.parameters()))
    # 48 env steps of 6-step episodes: 8 per slot, every one recorded by VecMonitor
    assert not venv.episode_returns.any() and venv.episode_count == 8 * 10
    venv.close()


# ---------------------------------------------------------------- baselines.ppo.train through it
TRAIN_TINY = {**TINY, "max_cycles": 10}
TRAIN_PPO = dict(n_steps=32, batch_size=80, n_epochs=2)


def test_train_through_the_engine_writes_everything(tmp_path):
    import json

    from baselines import ppo

    model = ppo.train("indoor", total_timesteps=640, seed=0, out=tmp_path, num_envs=2,
                      checkpoint_every=320, ppo_kwargs=TRAIN_PPO, **TRAIN_TINY)
    base = model.get_env().unwrapped
    assert type(base).__name__ == "EngineVecEnv" and base.n_worlds == 2
    assert not base.bootstrap_truncation  # truncation is terminal in train (ppo docstring)
    assert model.num_timesteps == 640
    for name in ("model.zip", "vecnormalize.pkl", "policy.npz", "learning_curve.csv",
                 "learning_curve.png", "train.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert sorted(p.name for p in (tmp_path / "checkpoints").glob("model_*_steps.zip")) == [
        "model_320_steps.zip", "model_640_steps.zip"]
    stats = json.loads((tmp_path / "train.json").read_text())
    assert stats["backend"] == "engine" and stats["n_envs"] == 2 and stats["env_steps"] == 128
    # 64 env steps per world = 6 finished 10-step episodes per world, 2 worlds
    assert len(model.learning_curve) == 12
    # an entropy lies in [0, n_w log2 V] = [0, 10] bits for indoor's 10 binary cells
    assert all(0 <= r["final_entropy_bits"] <= 10 for r in model.learning_curve)
    policy = ppo.load_data_policy(tmp_path / "policy.npz")
    env = infogather_v0.parallel_env(scenario="indoor", **TRAIN_TINY)
    obs, _ = env.reset(seed=1)
    assert set(policy.actions(obs)) == set(obs)
    model.get_env().close()


def test_train_engine_with_failures_ends_the_failed_robots_episode_when_it_fails():
    from baselines import ppo

    model = ppo.train("indoor", total_timesteps=320, num_envs=1, ppo_kwargs=TRAIN_PPO,
                      failures={"robot_2": 4}, **TRAIN_TINY)
    # robot_2's episode ends at its failure (env step 4 of each 10, agent-step 4 * 5 = 20),
    # the other robots' at step 10: rows at 20, 50, 70, 100, ... within 64 env steps
    want = sorted([50 * e + 20 for e in range(7) if 10 * e + 4 <= 64]
                  + [50 * e for e in range(1, 7)])
    assert [r["timesteps"] for r in model.learning_curve] == want
    assert all(0 <= r["final_entropy_bits"] <= 10 for r in model.learning_curve)
    model.get_env().close()


def test_train_engine_and_supersuit_agree_on_the_first_rollout():
    """Both backends seed world/copy k with s + k: PPO's first rollout (inside the first
    episode) sees the same observations, to the vector env's float32 rounding."""
    from baselines import ppo

    def rollout(backend):
        kw = dict(n_steps=8, batch_size=80, n_epochs=1)
        m = ppo.train("indoor", total_timesteps=80, seed=2, num_envs=2, ppo_kwargs=kw,
                      backend=backend, normalize=False, **TRAIN_TINY)
        m.get_env().close()
        return m.rollout_buffer.observations.copy(), m.rollout_buffer.rewards.copy()

    (eo, er), (so, sr) = rollout("engine"), rollout("supersuit")
    np.testing.assert_allclose(eo, so, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(er, sr, rtol=1e-5, atol=1e-6)


def test_train_rejects_bad_backend_arguments():
    from baselines import ppo

    with pytest.raises(ValueError, match="backend"):
        ppo.train("indoor", total_timesteps=80, backend="ray")
    with pytest.raises(ValueError, match="num_envs"):
        ppo.train("indoor", total_timesteps=80, num_envs=0)
    with pytest.raises(ValueError, match="n_envs, num_envs"):
        ppo.train("indoor", total_timesteps=80, n_envs=2, num_envs=3)
    with pytest.raises(ValueError, match="n_cpus"):
        ppo.train("indoor", total_timesteps=80, n_cpus=2)


def test_cli_train_num_envs(tmp_path):
    import json

    from infogather_env.cli import main

    out = tmp_path / "run"
    sets = ["--set", "n_state_samples=30", "--set", "n_obs_samples=30"]
    assert main(["train", "indoor", "--timesteps", "960", "--out", str(out), "--num-envs", "3",
                 "--max-cycles", "10", *sets]) == 0
    stats = json.loads((out / "train.json").read_text())
    assert stats["n_envs"] == 3 and stats["backend"] == "engine"
    assert (out / "policy.npz").exists()
    assert main(["train", "indoor", "--num-envs", "0", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()


def test_a_robot_failing_on_the_truncation_step_is_terminated_not_truncated():
    """SB3 bootstraps a slot marked ``TimeLimit.truncated``: a real failure must not be one."""
    from baselines.vec_env import make_vec_env

    kw = dict(SHORT, failures={"robot_1": SHORT["max_cycles"]})
    vec = engine_vec_env_class()("indoor", num_envs=2, seed=3, **kw)
    vec.reset()
    for step in range(1, SHORT["max_cycles"] + 1):
        _, _, done, infos = vec.step(np.zeros((10, 2), np.float32))
        assert done.all() == (step == SHORT["max_cycles"])
    for j, info in enumerate(infos):
        failed = j % 5 == 1  # robot_1 of each world
        assert info.get("TimeLimit.truncated", False) is not failed, (j, info)
        assert info["terminal_observation"].any()
    # SuperSuit's route never bootstraps: truncation counts as terminal (baselines.ppo)
    ss = make_vec_env("indoor", n_envs=1, seed=3, **kw)
    ss.reset()
    for _ in range(SHORT["max_cycles"] + 1):  # black death adds a step of zeros at the end
        _, _, done, infos = ss.step(np.zeros((5, 2), np.float32))
        assert not any("TimeLimit.truncated" in info for info in infos)
    assert done.all()
    ss.close()
