"""gymnasium.make_vec("infogather/...") served by the engine: world k is gymnasium.make reset with s + k."""

import gymnasium
import numpy as np
import pytest

import infogather_env  # noqa: F401  (registers the ids)
from infogather_env.gym_vector import CentralizedVectorEnv

TINY = dict(max_cycles=6, n_state_samples=30, n_obs_samples=30)
# the vector env equals the parallel env to float32 rounding in the consensus products
# (tests/test_vector_env.py); a reward sums five robots' rewards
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
    kw = dict(TINY, **kw)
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
    vec = gymnasium.make_vec("infogather/Indoor-v0", num_envs=2, **TINY)
    single = gymnasium.make("infogather/Indoor-v0", **TINY)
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
    vec = CentralizedVectorEnv(2, render_mode="rgb_array", **TINY)
    with pytest.raises(ValueError, match="seed"):
        vec.reset(seed=[3, 5])
    obs, _ = vec.reset(seed=[3, 4])
    ref, _ = CentralizedVectorEnv(2, **TINY).reset(seed=3)
    np.testing.assert_array_equal(obs, ref)
    with pytest.raises(ValueError, match="actions"):
        vec.step(np.zeros((2, 8)))
    with pytest.raises(ValueError, match="aggregate"):
        CentralizedVectorEnv(2, aggregate="max", **TINY)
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

    env = GymWrapper(gymnasium.make_vec("infogather/Indoor-v0", num_envs=3, **TINY))
    assert tuple(env.batch_size) == (3,)
    check_env_specs(env)
    td = env.rollout(10, break_when_any_done=False, auto_reset=False,
                     tensordict=env.reset(seed=5))
    ref = CentralizedVectorEnv(3, **TINY)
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
