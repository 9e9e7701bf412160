"""baselines.ppo: SuperSuit + SB3 PPO with one shared policy, evaluation and the CLI."""

import csv
import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("supersuit")

from baselines import ppo  # noqa: E402
from infogather_env import infogather_v0  # noqa: E402
from infogather_env.cli import main  # noqa: E402
from tests.configs import TINY  # noqa: E402

# a tiny world: few samples, short episodes, one short rollout (2 envs x 5 robots x 32 steps)
TRAIN_TINY = {**TINY, "max_cycles": 10}
TINY_PPO = dict(n_steps=32, batch_size=80, n_epochs=2)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo")
    model = ppo.train(
        "indoor", total_timesteps=640, seed=0, out=out, n_envs=2, checkpoint_every=320,
        ppo_kwargs=TINY_PPO, **TRAIN_TINY,
    )
    model.get_env().close()
    return out, model


def test_train_writes_model_curve_and_checkpoints(trained):
    out, model = trained
    assert model.num_timesteps == 640
    for name in ("model.zip", "vecnormalize.pkl", "learning_curve.csv", "learning_curve.png",
                 "train.json"):
        assert (out / name).stat().st_size > 0, name
    with open(out / "learning_curve.csv") as f:
        rows = list(csv.DictReader(f))
    # 64 env steps per copy = 6 finished 10-step episodes per copy, 2 copies
    assert len(rows) == 12
    # an entropy lies in [0, n_w log2 V] = [0, 10] bits for indoor's 10 binary cells
    assert all(0 <= float(r["final_entropy_bits"]) <= 10 for r in rows)
    assert [int(r["timesteps"]) for r in rows] == sorted(int(r["timesteps"]) for r in rows)
    assert sorted(p.name for p in (out / "checkpoints").glob("model_*_steps.zip")) == [
        "model_320_steps.zip", "model_640_steps.zip"]
    stats = json.loads((out / "train.json").read_text())
    assert stats["total_timesteps"] == 640 and stats["env_steps"] == 128
    assert stats["fps_agent_steps"] > 0


def test_learning_curve_entropy_matches_the_env_infos():
    """final_entropy_bits (from the terminal observation's marginals) equals the env's info."""
    env = infogather_v0.parallel_env(scenario="indoor", **TRAIN_TINY)
    obs, _ = env.reset(seed=5)
    infos = {}
    while env.agents:
        obs, _, _, _, infos = env.step({a: np.ones(2, np.float32) for a in env.agents})
    sc = env.unwrapped.scenario
    for a, o in obs.items():
        got = ppo.final_entropy_from_obs(o, sc.n_cells, sc.n_values)
        # the observation holds the marginals in float32 (relative error <= 2**-24 = 6e-8); a
        # binary entropy's slope |log2((1 - p) / p)| is < 24 bits for p > 6e-8, so each cell
        # errs by < 24 * 6e-8 = 1.4e-6 bits and 10 cells by < 1.4e-5: 1e-4 is a safe bound
        assert got == pytest.approx(infos[a]["entropy_bits"], abs=1e-4)


def test_saved_model_loads_and_acts_within_the_action_space(trained):
    out, _ = trained
    policy = ppo.load_policy(out / "model.zip", trust_pickle=True)
    assert policy.obs_rms is not None  # the VecNormalize statistics came along
    env = infogather_v0.parallel_env(scenario="indoor", **TRAIN_TINY)
    obs, _ = env.reset(seed=1)
    space = env.action_space("robot_0")
    for _ in range(3):
        act = policy.actions(obs)
        assert set(act) == set(obs)
        assert all(space.contains(a) for a in act.values())
        again = policy.actions(obs)  # deterministic
        assert all(np.array_equal(act[a], again[a]) for a in act)
        obs, *_ = env.step(act)
    assert policy.actions({}) == {}


def test_training_is_reproducible_with_a_seed():
    kw = dict(total_timesteps=320, n_envs=2, ppo_kwargs=TINY_PPO, **TRAIN_TINY)
    a = ppo.train("indoor", seed=3, **kw)
    b = ppo.train("indoor", seed=3, **kw)
    c = ppo.train("indoor", seed=4, **kw)
    pa, pb, pc = (m.policy.parameters_to_vector() for m in (a, b, c))
    np.testing.assert_array_equal(pa, pb)
    assert a.learning_curve == b.learning_curve
    assert not np.array_equal(pa, pc)
    for m in (a, b, c):
        m.get_env().close()


def test_train_with_failures_keeps_every_robots_slot():
    model = ppo.train("indoor", total_timesteps=320, n_envs=1, ppo_kwargs=TINY_PPO,
                      failures={"robot_2": 4}, backend="supersuit", **TRAIN_TINY)
    assert model.num_timesteps == 320
    rows = model.learning_curve
    # black_death_v3 ends an episode one step after max_cycles: 64 env steps hold five
    # 11-step episodes (ended at 11, 22, ..., 55)
    assert [r["timesteps"] for r in rows] == [5 * 11 * k for k in range(1, 6)]
    # the four robots alive at the end report their entropy (taken from the step before the
    # closing step of zeros); at most 10 cells x log2(2) = 10 bits
    assert all(0 <= r["final_entropy_bits"] <= 10 for r in rows)
    model.get_env().close()


def _step_all(env, actions):
    return env.step({a: actions[a] for a in env.agents})


@pytest.mark.parametrize("failures", [None, {"robot_2": 4}, {f"robot_{i}": 3 for i in range(5)}])
def test_black_death_wraps_plain_and_failing_episodes(failures):
    """SuperSuit's black_death_v3 on the env: the unwrapped env is the oracle for live slots."""
    import supersuit as ss

    kw = dict(scenario="indoor", max_cycles=6, failures=failures, **{
        k: v for k, v in TRAIN_TINY.items() if k != "max_cycles"})
    plain = infogather_v0.parallel_env(**kw)
    wrapped = ss.black_death_v3(infogather_v0.parallel_env(**kw))
    agents = wrapped.unwrapped.possible_agents
    zero = np.zeros(wrapped.observation_space(agents[0]).shape, np.float32)
    rng = np.random.default_rng(0)
    plain.reset(seed=3)
    wrapped.reset(seed=3)
    steps = 0
    while wrapped.agents:
        act = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in agents}
        obs, rew, term, trunc, _ = wrapped.step({a: act[a] for a in wrapped.agents})
        ref = _step_all(plain, act) if plain.agents else ({}, {}, {}, {}, {})
        steps += 1
        assert set(obs) == set(rew) == set(term) == set(agents)  # every slot, every step
        for a in agents:
            if a in ref[0]:
                np.testing.assert_array_equal(obs[a], ref[0][a])
                assert rew[a] == ref[1][a]
            else:  # a failed robot, or the closing step: zeros
                np.testing.assert_array_equal(obs[a], zero)
                assert rew[a] == 0.0
        done = not plain.agents and not ref[0]
        assert all(term.values()) == done and all(trunc.values()) == done
    last = 3 if failures and len(failures) == 5 else 6
    assert steps == last + 1  # the env's last step, then black death's closing step


def test_make_vec_env_seeds_sb3_ppo_and_the_same_seed_gives_the_same_rollout():
    """PPO(seed=...) on the public vec env: the same seed, the same first rollout."""
    from stable_baselines3 import PPO

    def first_rollout(seed):
        venv = ppo.make_vec_env("indoor", n_envs=2, **TRAIN_TINY)
        model = PPO("MlpPolicy", venv, seed=seed, n_steps=8, batch_size=40, n_epochs=1,
                    device="cpu")
        model.learn(8 * venv.num_envs)
        buf = model.rollout_buffer
        venv.close()
        return buf.observations.copy(), buf.actions.copy(), buf.rewards.copy()

    a, b, c = first_rollout(0), first_rollout(0), first_rollout(1)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])
    # the seed reaches the env copies: copy j resets as the parallel env with seed s + j
    venv = ppo.make_vec_env("indoor", n_envs=2, seed=7, **TRAIN_TINY)
    assert venv.seed(7) == list(range(7, 7 + venv.num_envs))
    obs = venv.reset()
    for j in range(2):
        ref, _ = infogather_v0.parallel_env(scenario="indoor", **TRAIN_TINY).reset(seed=7 + j)
        np.testing.assert_array_equal(obs[5 * j: 5 * (j + 1)], np.stack(list(ref.values())))
    venv.close()


def test_train_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="total_timesteps"):
        ppo.train("indoor", total_timesteps=0)
    with pytest.raises(ValueError, match="checkpoint_every"):
        ppo.train("indoor", total_timesteps=320, checkpoint_every=10, ppo_kwargs=TINY_PPO,
                  **TRAIN_TINY)
    with pytest.raises(ValueError, match="scenario"):
        ppo.train("nowhere", total_timesteps=320)
    for bad in (0, -5, 2.5, True):
        with pytest.raises(ValueError, match="checkpoint_every"):
            ppo.train("indoor", total_timesteps=320, out=tmp_path / "x", checkpoint_every=bad)
    assert not (tmp_path / "x").exists()  # refused before anything was written


@pytest.mark.parametrize("every", ["0", "-3"])
def test_cli_train_refuses_a_non_positive_checkpoint_interval(tmp_path, capsys, every):
    out = tmp_path / "run"
    assert main(["train", "indoor", "--checkpoint-every", every, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "checkpoint_every" in err[0] and every in err[0]
    assert "Traceback" not in captured.err and "training PPO" not in captured.out
    assert not out.exists()


def test_evaluate_reports_and_uses_the_same_seeds_for_every_policy(trained):
    out, model = trained
    kw = dict(scenario="indoor", episodes=2, seed=50, **TRAIN_TINY)
    res = {p: ppo.evaluate(p, trust_pickle=True, **kw)
           for p in (str(out / "model.zip"), "random", "static")}
    for r in res.values():
        for key in ("mean_reward", "std_reward", "mean_final_entropy_bits",
                    "std_final_entropy_bits", "episodes", "episode_rewards", "final_entropy_bits"):
            assert key in r
        assert r["episodes"] == 2 and r["seeds"] == [50, 51]
        assert len(r["final_entropy_bits"]) == 2 and len(r["entropy_curve"]) == 11
        assert r["mean_final_entropy_bits"] == pytest.approx(np.mean(r["final_entropy_bits"]))
    # same seeds -> the same worlds: every policy starts from the same entropy
    starts = {round(r["entropy_curves"][0][0], 9) for r in res.values()}
    assert len(starts) == 1
    # reproducible, and a model in memory acts as the saved one
    again = ppo.evaluate("random", **kw)
    assert again["final_entropy_bits"] == res["random"]["final_entropy_bits"]
    assert again["episode_rewards"] == res["random"]["episode_rewards"]
    mem = ppo.evaluate(model, **kw)
    assert mem["final_entropy_bits"] == res[str(out / "model.zip")]["final_entropy_bits"]
    with pytest.raises(ValueError, match="policy"):
        ppo.evaluate("nonexistent-baseline", **kw)


def test_cli_train_and_eval(tmp_path, capsys):
    out = tmp_path / "run"
    sets = ["--set", "n_state_samples=30", "--set", "n_obs_samples=30"]
    assert main(["train", "indoor", "--timesteps", "2560", "--out", str(out), "--envs", "1",
                 "--max-cycles", "10", "--seed", "1", *sets]) == 0
    assert (out / "model.zip").exists() and (out / "learning_curve.png").exists()
    assert (out / "policy.npz").exists()  # the folder's data-only policy is what eval reads
    assert main(["eval", str(out), "--against", "gradient,random",
                 "--episodes", "2", "--max-cycles", "10", *sets]) == 0
    text = capsys.readouterr().out
    assert "ppo" in text and "gradient" in text and "random" in text and "±" in text
    with open(out / "eval.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["policy"] for r in rows] == ["ppo", "gradient", "random"]
    assert (out / "eval_entropy.png").stat().st_size > 0
    with open(out / "eval_curves.csv") as f:
        curves = list(csv.DictReader(f))
    assert len(curves) == 11 and float(curves[0]["ppo_mean"]) == pytest.approx(
        float(curves[0]["random_mean"]))  # the same seeds: the same start
    assert main(["eval", "static", "--against", "lawnmower", "--episodes", "1",
                 "--max-cycles", "5", "--out", str(tmp_path / "ev"), *sets]) == 0
    assert (tmp_path / "ev" / "eval.csv").exists()
    assert main(["eval", "static", "--against", "bogus", "--out", str(tmp_path / "x")]) == 2


def test_tensorboard_logs(tmp_path):
    pytest.importorskip("tensorboard")
    model = ppo.train("indoor", total_timesteps=320, out=tmp_path, n_envs=1, tensorboard=True,
                      ppo_kwargs=TINY_PPO, **TRAIN_TINY)
    model.get_env().close()
    assert list(tmp_path.glob("ppo_*/events.out.tfevents.*"))


#: the learning test's world: indoor with n_x = n_y = 100 and 50-step episodes, the paper's
#: utility reward; 20480 agent-steps = 8 PPO rollouts of 2 copies x 5 robots x 256 steps
#: (20-40 s on 2 quiet cores, 150 s under a load of 8). Measured on seeds 1000-1004 (training
#: seed 0): PPO ends at 4.25 bits (sd 0.40 over the 5 episodes), random at 8.42 (sd 0.67);
#: per-robot returns 10.7 (sd 1.1) and 2.7 (sd 1.1) bits.
LEARN = dict(max_cycles=50, n_state_samples=100, n_obs_samples=100, reward="utility")


@pytest.mark.slow
def test_ppo_learns_to_beat_random_on_held_out_seeds():
    """LEARNING TEST: after a small budget PPO ends with less entropy than RandomPolicy."""
    model = ppo.train("indoor", total_timesteps=20480, seed=0, n_envs=2, **LEARN)
    model.get_env().close()
    # held out: training resets used seeds 0 and 1 (and the streams they started)
    kw = dict(scenario="indoor", episodes=5, seed=1000, **LEARN)
    trained = ppo.evaluate(model, **kw)
    random = ppo.evaluate("random", **kw)
    assert trained["seeds"] == random["seeds"]
    # Thresholds: the standard error of a difference of two 5-episode means is
    # sqrt(0.40**2 / 5 + 0.67**2 / 5) = 0.35 bits for the final entropy and
    # sqrt(1.1**2 / 5 + 1.1**2 / 5) = 0.70 bits for the return. The measured gaps (4.2 and
    # 8.0 bits) clear the 1-bit and 3-bit margins by 9 and 7 standard errors, while a policy no
    # better than random would pass them only at 1.0 / 0.35 = 2.9 and 3.0 / 0.70 = 4.3 standard
    # errors out (p < 0.002 and p < 1e-5, one-sided normal).
    assert trained["mean_final_entropy_bits"] < random["mean_final_entropy_bits"] - 1.0, (
        trained["final_entropy_bits"], random["final_entropy_bits"])
    # and it learned from the robots' own utility: more reward than random too
    assert trained["mean_reward"] > random["mean_reward"] + 3.0, (
        trained["episode_rewards"], random["episode_rewards"])


# --------------------------------------------------------------------- argument checks of the helpers
def _no_env(monkeypatch):
    """Make building any env fail loudly: a refused argument must be refused before that."""
    def built(*args, **kwargs):
        raise AssertionError("an env was built before the arguments were checked")

    from baselines import engine_vec_env, vec_env

    monkeypatch.setattr(vec_env.infogather_v0, "parallel_env", built)
    monkeypatch.setattr(engine_vec_env.infogather_v0, "vector_env", built)


@pytest.mark.parametrize("kwargs, name", [
    (dict(n_envs="2"), "n_envs"), (dict(n_envs=1.7), "n_envs"), (dict(n_envs=True), "n_envs"),
    (dict(n_envs=2.0), "n_envs"), (dict(n_envs=0), "n_envs"),
    (dict(seed="5"), "seed"), (dict(seed=5.0), "seed"), (dict(seed=False), "seed"),
    (dict(seed=-1), "seed"), (dict(seed=2**63), "seed"),
    (dict(n_envs=2, seed=2**63 - 1), "seed"),  # copy 1 would get 2**63
    (dict(max_cycles="10"), "max_cycles"), (dict(max_cycles=0), "max_cycles"),
    (dict(n_cpus="0"), "n_cpus"), (dict(n_cpus=-1), "n_cpus"), (dict(n_envs=2, n_cpus=3), "n_cpus"),
    (dict(monitor="no"), "monitor"), (dict(monitor=1), "monitor"),
])
def test_make_vec_env_refuses_coerced_arguments(monkeypatch, kwargs, name):
    _no_env(monkeypatch)
    with pytest.raises(ValueError, match=f"^{name}: "):
        ppo.make_vec_env("indoor", **kwargs)


@pytest.mark.parametrize("kwargs, name", [
    (dict(num_envs="2"), "num_envs"), (dict(num_envs=1.7), "num_envs"), (dict(num_envs=False), "num_envs"),
    (dict(seed="5"), "seed"), (dict(seed=np.float64(5)), "seed"), (dict(seed=True), "seed"),
    (dict(num_envs=3, seed=2**63 - 2), "seed"),  # world 2 would get 2**63
    (dict(max_cycles=2.5), "max_cycles"),
    (dict(bootstrap_truncation="no"), "bootstrap_truncation"),
    (dict(bootstrap_truncation=0), "bootstrap_truncation"),
    (dict(bootstrap_truncation=None), "bootstrap_truncation"),
    (dict(critic_state="yes"), "critic_state"), (dict(monitor="no"), "monitor"),
])
def test_engine_vec_env_refuses_coerced_arguments(monkeypatch, kwargs, name):
    _no_env(monkeypatch)
    with pytest.raises(ValueError, match=f"^{name}: "):
        ppo.make_engine_vec_env("indoor", **kwargs)


@pytest.mark.parametrize("kwargs, name", [
    (dict(n_envs="2"), "n_envs"), (dict(num_envs=1.7), "num_envs"), (dict(num_envs=True), "num_envs"),
    (dict(seed="5"), "seed"), (dict(seed=1.0), "seed"), (dict(seed=None), "seed"),
    (dict(seed=2**32), "seed"),  # SB3's set_random_seed takes 32 bits
    (dict(total_timesteps="100"), "total_timesteps"), (dict(total_timesteps=1e3), "total_timesteps"),
    (dict(max_cycles="10"), "max_cycles"), (dict(n_cpus="0"), "n_cpus"),
    (dict(backend="supersuit", n_envs=2, n_cpus=3), "n_cpus"),
    (dict(normalize="no"), "normalize"), (dict(tensorboard=1), "tensorboard"),
    (dict(progress_bar="yes"), "progress_bar"), (dict(centralized_critic="no"), "centralized_critic"),
    (dict(torch_threads=0), "torch_threads"), (dict(torch_threads=True), "torch_threads"),
    (dict(verbose="1"), "verbose"),
])
def test_train_refuses_coerced_arguments_before_building_anything(monkeypatch, tmp_path, kwargs, name):
    _no_env(monkeypatch)
    with pytest.raises(ValueError, match=f"^{name}: "):
        ppo.train("indoor", total_timesteps=kwargs.pop("total_timesteps", 100),
                  out=tmp_path / "never", **kwargs)
    assert not (tmp_path / "never").exists()


def test_the_helpers_take_numpy_integers_and_booleans_and_the_largest_seeds():
    vec = ppo.make_engine_vec_env("indoor", num_envs=np.int64(2), seed=np.int64(2**63 - 2),
                                  max_cycles=np.int32(5), bootstrap_truncation=np.bool_(False),
                                  **{k: v for k, v in TRAIN_TINY.items() if k != "max_cycles"})
    try:
        assert vec.seed(np.int64(7)) == [7] * 5 + [8] * 5
        with pytest.raises(ValueError, match="^seed: "):
            vec.seed("7")
        with pytest.raises(ValueError, match="^seed: "):
            vec.seed(2**63 - 1)  # world 1 would get 2**63
    finally:
        vec.close()
    vec = ppo.make_vec_env("indoor", n_envs=np.int64(2), seed=np.int64(3), monitor=np.bool_(False),
                           **TRAIN_TINY)
    try:
        assert vec.seed(np.int64(4))[:2] == [4, 5]
        with pytest.raises(ValueError, match="^seed: "):
            vec.seed(4.0)
    finally:
        vec.close()


def test_the_minibatch_scales_with_the_rollout():
    from baselines.ppo import minibatch_size

    assert minibatch_size(None, 2 * 5 * 256) == 256  # two indoor copies: as before
    assert minibatch_size(None, 64 * 5 * 256) == 2560  # 64 worlds: 1/32 of the rollout
    assert minibatch_size(None, 40) == 40 and minibatch_size(100, 50) == 50
    assert minibatch_size(512, 81920) == 512
