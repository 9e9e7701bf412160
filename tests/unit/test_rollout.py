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


def test_evaluate_summarises_seeded_episodes_as_run_episode_does():
    """evaluate() against the oracle: run_episode by hand on the same seeds."""
    from infogather_env.rollout import evaluate

    kw = dict(max_cycles=5, n_state_samples=32, n_obs_samples=32)
    made = []

    def factory(env, seed):
        made.append(seed)
        return StaticPolicy(env)

    res = evaluate(factory, "indoor", episodes=3, seed=11, **kw)
    assert made == res["seeds"] == [11, 12, 13]
    env = infogather_v0.parallel_env(scenario="indoor", **kw)
    logs = [run_episode(env, StaticPolicy(env), seed=s) for s in (11, 12, 13)]
    rewards = [float(np.mean(log.rewards.sum(axis=0))) for log in logs]
    finals = [float(log.mean_entropy_bits[-1]) for log in logs]
    assert res["episode_rewards"] == pytest.approx(rewards, abs=1e-12)
    assert res["final_entropy_bits"] == pytest.approx(finals, abs=1e-12)
    assert res["mean_reward"] == pytest.approx(np.mean(rewards), abs=1e-12)
    assert res["std_reward"] == pytest.approx(np.std(rewards), abs=1e-12)
    assert res["mean_final_entropy_bits"] == pytest.approx(np.mean(finals), abs=1e-12)
    assert res["std_final_entropy_bits"] == pytest.approx(np.std(finals), abs=1e-12)
    assert res["episode_lengths"] == [5, 5, 5] and len(res["entropy_curve"]) == 6
    assert res["policy"] == "StaticPolicy"
    np.testing.assert_allclose(res["entropy_curves"][1], logs[1].mean_entropy_bits)
    for bad in (dict(episodes=0), dict(episodes=True), dict(seed=-1), dict(seed=1.5)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            evaluate(factory, "indoor", **{"episodes": 1, "seed": 0, **bad, **kw})
    with pytest.raises(ValueError, match="policy_factory"):
        evaluate("static", "indoor", episodes=1, **kw)


def test_rollout_does_not_import_baselines():
    import subprocess
    import sys

    code = ("import sys, numpy as np, infogather_env.rollout as r; "
            "still = lambda env, seed: (lambda obs: {a: np.zeros(2) for a in obs}); "
            "res = r.evaluate(still, 'indoor', episodes=1, seed=0, max_cycles=2, "
            "n_state_samples=8, n_obs_samples=8); "
            "assert res['episode_lengths'] == [2]; "
            "assert not [m for m in sys.modules if m.split('.')[0] == 'baselines'], 'baselines'")
    subprocess.run([sys.executable, "-c", code], check=True)
