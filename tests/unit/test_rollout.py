import warnings
from pathlib import Path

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


# --------------------------------------------------------------------------- evaluate as one batch
def _evaluate_one_world_at_a_time(policy_factory, scenario, episodes, seed, **overrides):
    """The oracle: evaluate() as it was, one single env episode after the other (run_episode)."""
    env = infogather_v0.parallel_env(scenario=scenario, **overrides)
    logs = []
    for s in range(seed, seed + episodes):
        logs.append(run_episode(env, policy_factory(env, s), seed=s))
    env.close()
    curves = [log.mean_entropy_bits for log in logs]
    return {
        "episode_rewards": [float(np.nanmean(np.nansum(log.rewards, axis=0))) for log in logs],
        "final_entropy_bits": [float(c[-1]) for c in curves],
        "episode_lengths": [log.n_steps for log in logs],
        "entropy_curves": [c.tolist() for c in curves],
    }


class _DictOnly:
    """The gradient controller at half gain through ``actions(dict)`` only."""

    def __init__(self, env, seed=None):
        from baselines import GradientPolicy

        self.grad = GradientPolicy(env)

    def actions(self, obs):
        return {a: 0.5 * u for a, u in self.grad.actions(obs).items()}


def _plain_callable(env, seed):
    rng = np.random.default_rng(seed)
    return lambda obs: {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in obs}


TINY_EVAL = dict(max_cycles=6, n_state_samples=16, n_obs_samples=16)


@pytest.mark.parametrize("name", ["gradient", "lawnmower", "static", "random", "dict_only", "callable"])
@pytest.mark.parametrize("options", [{}, {"failures": {"robot_1": 2, "robot_3": 4}}],
                         ids=["no_failures", "failures"])
def test_batched_evaluate_equals_the_single_env_loop_episode_by_episode(name, options):
    from baselines import POLICIES
    from infogather_env.rollout import evaluate

    factory = {"dict_only": _DictOnly, "callable": _plain_callable}.get(name) or POLICIES.get(name)
    kw = {**TINY_EVAL, **options}
    got = evaluate(factory, "indoor", episodes=3, seed=21, **kw)
    want = _evaluate_one_world_at_a_time(factory, "indoor", 3, 21, **kw)
    for key, value in want.items():
        assert got[key] == value, key  # exactly: world k is the single env of seed 21 + k
    assert got["seeds"] == [21, 22, 23]
    assert got["mean_final_entropy_bits"] == float(np.mean(want["final_entropy_bits"]))


def test_batched_evaluate_with_a_release_schedule_and_episodes_that_end_early():
    from baselines import POLICIES
    from infogather_env.rollout import evaluate

    every_robot_fails = {f"robot_{i}": 2 + i % 2 for i in range(5)}  # the episodes end at step 3
    for factory, kw in ((POLICIES["random"], {"release_interval": 2}),
                        (POLICIES["gradient"], {"failures": every_robot_fails})):
        kw = {**TINY_EVAL, **kw}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the mean over no robot left
            got = evaluate(factory, "indoor", episodes=2, seed=5, **kw)
            want = _evaluate_one_world_at_a_time(factory, "indoor", 2, 5, **kw)
        assert got["episode_lengths"] == want["episode_lengths"]
        np.testing.assert_array_equal(got["entropy_curves"], want["entropy_curves"])
        assert got["episode_rewards"] == want["episode_rewards"]
    assert got["episode_lengths"] == [3, 3]


def test_a_saved_policy_is_evaluated_as_one_batch_through_ppo_evaluate():
    from baselines import ppo
    from baselines.policy_io import load_policy
    from infogather_env import benchmark

    path = next((Path(benchmark.__file__).parent / "policies").glob("ppo_team_indoor_*_s0.npz"))
    kw = {**TINY_EVAL, "failures": {"robot_2": 3}}
    got = ppo.evaluate(str(path), episodes=3, seed=40, **kw)
    loaded = load_policy(path)
    want = _evaluate_one_world_at_a_time(lambda env, s: loaded.check(env), "indoor", 3, 40, **kw)
    # a float32 network: BLAS orders a product's sums by the number of rows (15 here, 5 or 4 in
    # the single env), so the actions agree to float32 rounding, not bit for bit
    assert got["episode_lengths"] == want["episode_lengths"]
    for key in ("episode_rewards", "final_entropy_bits", "entropy_curves"):
        np.testing.assert_allclose(got[key], want[key], rtol=1e-5, err_msg=key)
    assert got["policy"] == "ppo"


def test_batch_policy_calls_a_seedless_policy_once_per_step_for_every_world():
    from baselines import GradientPolicy, RandomPolicy
    from infogather_env.rollout import BatchView, PerWorldPolicy, batch_policy

    venv = infogather_v0.vector_env(3, **TINY_EVAL)
    view = BatchView(venv)
    made, shapes, blas = [], [], []

    from threadpoolctl import threadpool_info

    class Counting(GradientPolicy):
        def actions_batch(self, obs):
            shapes.append(np.shape(obs))
            blas.append({lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"})
            return super().actions_batch(obs)

    def factory(env, seed):
        made.append(seed)
        return Counting(env)

    shared = batch_policy(factory, view, [7, 8, 9])
    assert made == [7, 8, 9] and isinstance(shared, Counting)
    from infogather_env.rollout import rollout_batch

    log = rollout_batch(venv, shared, 7)
    assert shapes == [(3, 5, venv.single_observation_space.shape[0])] * 6
    assert blas and all(n == {1} for n in blas)  # one BLAS thread: a network's sums the same on any machine
    assert log.seeds == [7, 8, 9] and list(log.lengths) == [6, 6, 6]
    seeded = batch_policy(lambda env, s: RandomPolicy(env, seed=s), view, [7, 8, 9])
    assert isinstance(seeded, PerWorldPolicy) and [p.seed for p in seeded.policies] == [7, 8, 9]
    venv.close()
    nxt = infogather_v0.vector_env(1, autoreset_mode="next_step", **TINY_EVAL)
    with pytest.raises(ValueError, match="autoreset_mode"):
        rollout_batch(nxt, shared, 7)
    nxt.close()
