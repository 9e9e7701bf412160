"""gymnasium.make_vec("infogather/...") served by the engine: world k is gymnasium.make reset with s + k."""

import gymnasium
import numpy as np
import pytest

import infogather_env  # noqa: F401  (registers the ids)
from infogather_env.gym_vector import CentralizedVectorEnv
from tests.configs import SHORT

# the vector env equals the parallel env to float32 rounding in the consensus products
# (tests/unit/test_vector_env.py); a reward sums five robots' rewards
RTOL, ATOL = 2e-6, 1e-6


def _compare_info(vec_info, single_info, k):
    for key, val in single_info.items():
        got = vec_info[key][k]
        np.testing.assert_allclose(np.asarray(got, float), np.asarray(val, float), rtol=1e-6,
                                   atol=1e-9, err_msg=key)
        assert vec_info["_" + key][k]


@pytest.mark.parametrize("kw", [
    {},
    {"failures": {"robot_1": 2, "robot_3": 4}, "aggregate": "mean"},
    # every robot fails, robot_0 first
    {"failures": {f"robot_{i}": 2 if i == 0 else 3 for i in range(5)}, "centralized_reference": True},
    {"reward": "entropy_drop", "team_reward": True, "n_consensus_rounds": 0},
])
def test_world_k_is_gymnasium_make_reset_with_seed_s_plus_k(kw):
    n, seed = 3, 20
    kw = dict(SHORT, **kw)
    vec = gymnasium.make_vec("infogather/Indoor-v0", num_envs=n, **kw)
    assert isinstance(vec, CentralizedVectorEnv)
    singles = [gymnasium.make("infogather/Indoor-v0", **kw) for _ in range(n)]
    obs, infos = vec.reset(seed=seed)
    assert obs.shape == (n, 5 * 40) and obs.dtype == np.float32 and obs in vec.observation_space
    for k, env in enumerate(singles):
        s_obs, s_info = env.reset(seed=seed + k)
        np.testing.assert_allclose(obs[k], s_obs, rtol=RTOL, atol=ATOL)
        _compare_info(infos, s_info, k)
    rng = np.random.default_rng(1)
    episode = np.zeros(n, int)
    n_ended = 0
    for _ in range(13):  # two episode boundaries (6-step episodes, or 3 when all fail)
        a = rng.uniform(-1.2, 1.2, (n, 10)).astype(np.float32)
        obs, rew, term, trunc, infos = vec.step(a)
        assert obs in vec.observation_space
        for k, env in enumerate(singles):
            s_obs, s_rew, s_term, s_trunc, s_info = env.step(np.clip(a[k], -1, 1))
            assert (term[k], trunc[k]) == (s_term, s_trunc)
            np.testing.assert_allclose(rew[k], s_rew, rtol=1e-6, atol=1e-8)
            if s_term or s_trunc:
                assert infos["_final_obs"][k] and infos["_final_info"][k]
                np.testing.assert_allclose(infos["final_obs"][k], s_obs, rtol=RTOL, atol=ATOL)
                _compare_info(infos["final_info"], s_info, k)
                # the next episode: the single env reset with the vector env's next seed
                episode[k] += 1
                s_obs, s_info = env.reset(seed=int(seed + k + episode[k] * n))
                n_ended += 1
            else:
                assert "_final_obs" not in infos or not infos["_final_obs"][k]
            np.testing.assert_allclose(obs[k], s_obs, rtol=RTOL, atol=ATOL)
            _compare_info(infos, s_info, k)
    assert n_ended >= 2 * n
    vec.close()


def test_spaces_metadata_and_gymnasiums_vector_wrappers():
    vec = gymnasium.make_vec("infogather/Indoor-v0", num_envs=2, **SHORT)
    single = gymnasium.make("infogather/Indoor-v0", **SHORT)
    assert vec.single_observation_space == single.observation_space
    assert vec.single_action_space == single.action_space
    assert vec.action_space.shape == (2, 10) and vec.observation_space.shape == (2, 200)
    mode = vec.metadata["autoreset_mode"]
    assert getattr(mode, "value", mode) in ("SameStep", "same_step")
    # RecordEpisodeStatistics reads the autoreset mode and counts same-step episode ends
    stats = gymnasium.wrappers.vector.RecordEpisodeStatistics(vec)
    stats.reset(seed=0)
    stats.action_space.seed(0)
    lengths = []
    for _ in range(7):
        *_, infos = stats.step(stats.action_space.sample())
        if "episode" in infos:
            lengths += list(infos["episode"]["l"][infos["_episode"]])
    assert lengths == [6, 6]
    stats.close()


def test_bad_input_and_render():
    vec = CentralizedVectorEnv(2, render_mode="rgb_array", **SHORT)
    with pytest.raises(ValueError, match="seed"):
        vec.reset(seed=[3, 5])
    obs, _ = vec.reset(seed=[3, 4])
    ref, _ = CentralizedVectorEnv(2, **SHORT).reset(seed=3)
    np.testing.assert_array_equal(obs, ref)
    with pytest.raises(ValueError, match="actions"):
        vec.step(np.zeros((2, 8)))
    with pytest.raises(ValueError, match="aggregate"):
        CentralizedVectorEnv(2, aggregate="max", **SHORT)
    frames = vec.render()
    assert len(frames) == 2 and frames[0].dtype == np.uint8 and frames[0].ndim == 3
    vec.close()
    assert vec.closed


def test_torchrl_wraps_it_as_a_batched_env():
    """TorchRL's GymWrapper over make_vec: the direct vector env, driven by the rollout's
    actions, is the oracle for every observation, reward and done flag."""
    pytest.importorskip("torchrl")
    from torchrl.envs import GymWrapper
    from torchrl.envs.utils import check_env_specs

    env = GymWrapper(gymnasium.make_vec("infogather/Indoor-v0", num_envs=3, **SHORT))
    assert tuple(env.batch_size) == (3,)
    check_env_specs(env)
    td = env.rollout(10, break_when_any_done=False, auto_reset=False,
                     tensordict=env.reset(seed=5))
    ref = CentralizedVectorEnv(3, **SHORT)
    obs, _ = ref.reset(seed=5)
    np.testing.assert_array_equal(td["observation"][:, 0].numpy(), obs)
    for t in range(10):
        obs, rew, term, trunc, infos = ref.step(td["action"][:, t].numpy())
        done = term | trunc
        nxt = np.stack([infos["final_obs"][k] if done[k] else obs[k] for k in range(3)])
        np.testing.assert_array_equal(td["next", "observation"][:, t].numpy(), nxt)
        np.testing.assert_allclose(td["next", "reward"][:, t, 0].numpy(), rew, rtol=1e-6)
        np.testing.assert_array_equal(td["next", "done"][:, t, 0].numpy(), done)
        if done.all():  # TorchRL resets every world itself (unseeded) when all are done
            obs, _ = ref.reset()
        if t < 9:
            np.testing.assert_array_equal(td["observation"][:, t + 1].numpy(), obs)


# ------------------------------------------------------------------ next-step autoreset
FAIL_ALL = {f"robot_{i}": 2 if i == 0 else 3 for i in range(5)}


@pytest.mark.parametrize("kw", [
    {},
    {"failures": {"robot_1": 2, "robot_3": 4}, "aggregate": "mean"},
    {"failures": FAIL_ALL, "centralized_reference": True},
])
def test_next_step_world_k_is_gymnasium_make_reset_with_seed_s_plus_k(kw):
    """Next-step: the ending step returns the single env's last step; the next one ignores the
    action and returns the single env reset with the vector env's next seed, reward 0."""
    n, seed = 3, 40
    kw = dict(SHORT, **kw)
    vec = gymnasium.make_vec("infogather/Indoor-v0", num_envs=n, autoreset_mode="next_step", **kw)
    assert vec.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    assert CentralizedVectorEnv.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    singles = [gymnasium.make("infogather/Indoor-v0", **kw) for _ in range(n)]
    obs, infos = vec.reset(seed=seed)
    for k, env in enumerate(singles):
        np.testing.assert_allclose(obs[k], env.reset(seed=seed + k)[0], rtol=RTOL, atol=ATOL)
    rng = np.random.default_rng(2)
    episode = np.zeros(n, int)
    restarting = np.zeros(n, bool)
    n_restarts = 0
    for _ in range(15):
        a = rng.uniform(-1.2, 1.2, (n, 10)).astype(np.float32)
        obs, rew, term, trunc, infos = vec.step(a)
        assert obs in vec.observation_space and "final_obs" not in infos
        for k, env in enumerate(singles):
            if restarting[k]:  # the action is ignored: the new episode's first observation
                episode[k] += 1
                s_obs, s_info = env.reset(seed=int(seed + k + episode[k] * n))
                s_rew, s_term, s_trunc = 0.0, False, False
                n_restarts += 1
            else:
                s_obs, s_rew, s_term, s_trunc, s_info = env.step(np.clip(a[k], -1, 1))
            assert (term[k], trunc[k]) == (s_term, s_trunc)
            np.testing.assert_allclose(rew[k], s_rew, rtol=1e-6, atol=1e-8)
            np.testing.assert_allclose(obs[k], s_obs, rtol=RTOL, atol=ATOL)
            _compare_info(infos, s_info, k)
        restarting = term | trunc
    assert n_restarts >= 2 * n
    vec.close()


def _stream(vec, actions):
    """Observations, rewards, terminations and truncations of ``vec`` under ``actions``."""
    out = [vec.reset(seed=11)[0]]
    out.append(vec.reset()[0])  # unseeded: every generator goes on, in every episode after it
    for a in actions:
        obs, rew, term, trunc, _ = vec.step(a)
        out += [obs, rew, term, trunc]
    return out


@pytest.mark.parametrize("kw", [{}, {"failures": FAIL_ALL}])
def test_next_step_equals_gymnasiums_sync_vector_env_of_single_views(kw):
    """Gymnasium's own next-step vectorizer over ``gymnasium.make`` is the oracle, across
    unseeded automatic resets (the ended worlds' generators sit out their discarded step)."""
    n, kw = 2, dict(SHORT, **kw)
    actions = np.random.default_rng(3).uniform(-1, 1, (15, n, 10)).astype(np.float32)
    ours = _stream(gymnasium.make_vec("infogather/Indoor-v0", num_envs=n,
                                      autoreset_mode=gymnasium.vector.AutoresetMode.NEXT_STEP, **kw),
                   actions)
    sync = gymnasium.make_vec("infogather/Indoor-v0", num_envs=n, vectorization_mode="sync", **kw)
    assert sync.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    ref = _stream(sync, actions)
    ends = [(term | trunc).all() for term, trunc in zip(ref[4::4], ref[5::4], strict=True)]
    assert sum(ends) >= 2  # two episode ends at least
    for got, want in zip(ours, ref, strict=True):
        np.testing.assert_allclose(got, want, rtol=RTOL, atol=ATOL)


def test_next_step_takes_gymnasiums_vector_observation_wrappers():
    vec = gymnasium.make_vec("infogather/Indoor-v0", num_envs=2, autoreset_mode="next_step", **SHORT)
    raw = []
    record = gymnasium.wrappers.vector.TransformObservation(
        vec, lambda o: raw.append(o.copy()) or o)  # a VectorObservationWrapper: sees every observation
    norm = gymnasium.wrappers.vector.NormalizeObservation(record)
    stats = gymnasium.wrappers.vector.RecordEpisodeStatistics(norm)
    obs, _ = stats.reset(seed=0)
    stats.action_space.seed(0)
    lengths = []
    for _ in range(13):
        obs, *_, infos = stats.step(stats.action_space.sample())
        if "episode" in infos:
            lengths += list(infos["episode"]["l"][infos["_episode"]])
    assert lengths == [6, 6, 6, 6]
    seen = np.concatenate(raw)
    assert seen.shape == (14 * 2, 200)
    # NormalizeObservation's running moments: every observation it saw, pooled with its prior
    # (mean 0, variance 1, weight 1e-4) by the parallel-variance formula
    c0, c = norm.obs_rms.count - len(seen), norm.obs_rms.count
    mean = seen.mean(axis=0) * len(seen) / c
    var = (c0 + len(seen) * seen.var(axis=0) + seen.mean(axis=0) ** 2 * c0 * len(seen) / c) / c
    np.testing.assert_allclose(norm.obs_rms.mean, mean, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(norm.obs_rms.var, var, rtol=1e-4, atol=1e-7)
    expect = (raw[-1] - norm.obs_rms.mean) / np.sqrt(norm.obs_rms.var + norm.epsilon)
    np.testing.assert_allclose(obs, expect, rtol=1e-5, atol=1e-5)
    stats.close()


@pytest.mark.parametrize("mode", ["Disabled", "never", 1, None])
def test_bad_autoreset_mode_is_refused(mode):
    with pytest.raises(ValueError, match="autoreset_mode"):
        CentralizedVectorEnv(2, autoreset_mode=mode, **SHORT)
    with pytest.raises(ValueError, match="autoreset_mode"):
        infogather_env.infogather_v0.vector_env(2, autoreset_mode=mode, **SHORT)


@pytest.mark.parametrize("kw", [{}, {"failures": FAIL_ALL, "centralized_reference": True}])
@pytest.mark.parametrize("seeded", [True, False])
def test_engine_vector_env_next_step_is_same_step_one_step_later(kw, seeded):
    """``infogather_v0.vector_env``: same-step is the oracle of next-step, bit for bit. The ending
    step returns same-step's final observation and infos; the next one, whatever its actions,
    returns the observation and infos same-step's reset gave."""
    n, kw = 2, dict(SHORT, **kw)
    same = infogather_env.infogather_v0.vector_env(n, **kw)
    nxt = infogather_env.infogather_v0.vector_env(n, autoreset_mode="next_step", **kw)
    assert nxt.metadata["autoreset_mode"] == "next_step" and same.metadata["autoreset_mode"] == "same_step"
    for env in (same, nxt):
        env.reset(seed=7)
        if not seeded:
            env.reset()  # every automatic reset after it keeps the generators going
    rng = np.random.default_rng(4)
    n_restarts = 0
    for _ in range(14):
        a = rng.uniform(-1, 1, (n, 5, 2))
        obs, rew, term, trunc, infos = same.step(a)
        n_obs, n_rew, n_term, n_trunc, n_infos = nxt.step(a)
        ended = infos["_final"]
        final_obs = np.where(ended[:, None, None], infos.get("final_observation", obs), obs)
        np.testing.assert_array_equal(n_obs, final_obs)
        for got, want in ((n_rew, rew), (n_term, term), (n_trunc, trunc)):
            np.testing.assert_array_equal(got, want)
        assert "_final" not in n_infos and "final_observation" not in n_infos
        for key, val in n_infos.items():
            want = infos["final_info"][key] if ended.any() else infos[key]
            np.testing.assert_array_equal(val, want, err_msg=key)
        if ended.any():
            assert ended.all()  # the worlds' episodes end together here
            r_obs, r_rew, r_term, r_trunc, r_infos = nxt.step(np.full((n, 5, 2), 9.0))  # ignored
            np.testing.assert_array_equal(r_obs, obs)
            assert not (r_rew.any() or r_term.any() or r_trunc.any())
            for key, val in r_infos.items():
                np.testing.assert_array_equal(val, infos[key], err_msg=key)
            np.testing.assert_array_equal(nxt.state(), same.state())
            n_restarts += 1
    assert n_restarts >= 2
