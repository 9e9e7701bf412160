import numpy as np
import pytest

from baselines import StaticPolicy
from infogather_env import infogather_v0
from infogather_env.rollout import EpisodeLog, run_episode


def small_env(**kw):
    return infogather_v0.parallel_env(
        scenario="indoor", max_cycles=7, n_state_samples=32, n_obs_samples=32, **kw
    )


def test_render_every_keeps_every_kth_frame_and_the_last():
    env = small_env(render_mode="rgb_array")
    log = run_episode(env, StaticPolicy(env), seed=0, render=True, render_every=3)
    assert log.n_steps == 7
    assert len(log.frames) == 4  # k = 0, 3, 6 and the last, 7
    assert all(f.dtype == np.uint8 and f.ndim == 3 for f in log.frames)
    with pytest.raises(ValueError, match="render_every"):
        run_episode(env, StaticPolicy(env), seed=0, render=True, render_every=0)


def test_episode_log_shapes_and_npz_round_trip(tmp_path):
    env = small_env(centralized_reference=True)
    log = run_episode(env, StaticPolicy(env), seed=1)
    assert log.entropy_bits.shape == (8, 5) and log.positions.shape == (8, 5, 2)
    assert log.rewards.shape == (7, 5) and log.centralized_entropy_bits.shape == (8,)
    back = EpisodeLog.load(log.save(tmp_path / "ep.npz"))
    np.testing.assert_array_equal(back.entropy_bits, log.entropy_bits)
    np.testing.assert_array_equal(back.centralized_entropy_bits, log.centralized_entropy_bits)
