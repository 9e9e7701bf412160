"""Every face from one EnvSpec: the spec form equals the keyword form; one slot convention."""

from __future__ import annotations

import json

import numpy as np
import pytest

from infogather_env import EnvSpec, faces, infogather_v0
from infogather_env.gym_vector import CentralizedVectorEnv
from infogather_env.gym_view import CentralizedGymEnv

KW = {"max_cycles": 5, "n_state_samples": 16, "n_obs_samples": 16, "failures": {"robot_1": 2}}
SEED = 3
FAIL = 2  # robot_1 fails at step 2


def _rng_actions(shape=(2, 5, 2)):
    """The steps' actions of two worlds, ``(2, 5, 2)``, as ``shape`` (one world's when it holds 10)."""
    rng = np.random.default_rng(0)
    steps = [rng.uniform(-1.0, 1.0, (2, 5, 2)).astype(np.float32) for _ in range(KW["max_cycles"] - 1)]
    return [a.reshape(-1)[:int(np.prod(shape))].reshape(shape) for a in steps]


# ------------------------------------------------------------------ runners: a face's whole output
def _run_parallel(env):
    out = [env.reset(seed=SEED)]
    for a in _rng_actions((5, 2)):  # world 0's
        out.append(env.step({ag: a[env.possible_agents.index(ag)] for ag in env.agents}))
    return out


def _run_aec(env):
    env.reset(seed=SEED)
    out, actions = [], iter(np.concatenate(_rng_actions((5, 2)) * 2))
    for agent in env.agent_iter(max_iter=40):
        obs, reward, term, trunc, info = env.last()
        out.append((agent, obs, reward, term, trunc, info))
        env.step(None if term or trunc else next(actions))
    return out


def _run_batched(env, shape):
    out = [env.reset(seed=SEED)]
    out += [env.step(a) for a in _rng_actions(shape)]
    return out


def _run_torchrl(env):
    import torch
    from tensordict import TensorDict

    env.set_seed(SEED)
    out = [env.reset().to_dict()]
    for a in _rng_actions((2, 5, 2)):
        td = TensorDict({"robots": TensorDict({"action": torch.as_tensor(a)}, batch_size=(2, 5))},
                        batch_size=(2,))
        out.append(env.step(td)["next"].to_dict())
    return [{k: (v.numpy() if hasattr(v, "numpy") else v) for k, v in _flat_td(d).items()} for d in out]


def _flat_td(d, prefix=""):
    flat = {}
    for k, v in d.items():
        if isinstance(v, dict):
            flat.update(_flat_td(v, f"{prefix}{k}/"))
        else:
            flat[prefix + k] = v
    return flat


def _run_sb3(vec):
    vec.seed(SEED)
    out = [vec.reset()]
    for a in _rng_actions((10, 2)):
        vec.step_async(a)
        out.append(vec.step_wait())
    return out


def _torchrl_env(**kw):
    pytest.importorskip("torchrl")
    from infogather_env.torchrl_env import InfoGatherTorchEnv

    return InfoGatherTorchEnv(**kw)


def _sb3_engine(**kw):
    pytest.importorskip("stable_baselines3")
    from baselines.engine_vec_env import make_engine_vec_env

    return make_engine_vec_env(monitor=False, **kw)


def _sb3_supersuit(**kw):
    pytest.importorskip("supersuit")
    from baselines.vec_env import make_vec_env

    return make_vec_env(monitor=False, **kw)


S1 = EnvSpec.make("indoor", **KW)
S2 = S1.replace(num_envs=2)
#: face -> (keyword form, spec form, runner, the attribute holding its spec)
FACES = {
    "parallel": (lambda: infogather_v0.parallel_env(**KW), lambda: infogather_v0.parallel_env(spec=S1),
                 _run_parallel, "spec"),
    "aec": (lambda: infogather_v0.env(**KW), lambda: infogather_v0.env(spec=S1), _run_aec, "spec"),
    "vector": (lambda: infogather_v0.vector_env(2, **KW), lambda: infogather_v0.vector_env(spec=S2),
               lambda e: _run_batched(e, (2, 5, 2)), "spec"),
    "gym": (lambda: CentralizedGymEnv(**KW), lambda: CentralizedGymEnv(spec=S1),
            lambda e: _run_batched(e, (10,)), "env_spec"),
    "gym_vector": (lambda: CentralizedVectorEnv(2, **KW), lambda: CentralizedVectorEnv(spec=S2),
                   lambda e: _run_batched(e, (2, 10)), "env_spec"),
    "torchrl": (lambda: _torchrl_env(num_envs=2, **KW), lambda: _torchrl_env(spec=S2), _run_torchrl, "spec"),
    "sb3_engine": (lambda: _sb3_engine(num_envs=2, **KW), lambda: _sb3_engine(spec=S2), _run_sb3,
                   "env_spec"),
    "sb3_supersuit": (lambda: _sb3_supersuit(n_envs=2, **KW), lambda: _sb3_supersuit(spec=S2), _run_sb3,
                      "env_spec"),
}


@pytest.mark.parametrize("face", sorted(FACES))
def test_each_face_from_a_spec_equals_its_keyword_form(face):
    by_keywords, by_spec, run, attr = FACES[face]
    a, b = by_keywords(), by_spec()
    assert getattr(a, attr) == getattr(b, attr) == (S1 if face in ("parallel", "aec", "gym") else S2)
    np.testing.assert_equal(run(a), run(b))


@pytest.mark.parametrize("face", ["parallel", "vector", "gym_vector"])
def test_a_faces_spec_round_trips_through_json_to_the_same_trajectory(face):
    by_keywords, _, run, attr = FACES[face]
    env = by_keywords()
    back = EnvSpec.from_dict(json.loads(json.dumps(getattr(env, attr).to_dict())))
    assert back == getattr(env, attr)
    again = {"parallel": infogather_v0.parallel_env, "vector": infogather_v0.vector_env,
             "gym_vector": CentralizedVectorEnv}[face](spec=back)
    np.testing.assert_equal(run(env), run(again))


SPEC_FACES = {
    "parallel": lambda **kw: infogather_v0.parallel_env(spec=S1, **kw),
    "aec": lambda **kw: infogather_v0.env(spec=S1, **kw),
    "vector": lambda **kw: infogather_v0.vector_env(spec=S2, **kw),
    "gym": lambda **kw: CentralizedGymEnv(spec=S1, **kw),
    "gym_vector": lambda **kw: CentralizedVectorEnv(spec=S2, **kw),
    "torchrl": lambda **kw: _torchrl_env(spec=S2, **kw),
    "sb3_engine": lambda **kw: _sb3_engine(spec=S2, **kw),
    "sb3_supersuit": lambda **kw: _sb3_supersuit(spec=S2, **kw),
}


@pytest.mark.parametrize("face", sorted(SPEC_FACES))
@pytest.mark.parametrize("given", [{"max_cycles": 200}, {"n_robots": 3}, {"reward": "entropy_drop"},
                                   {"scenario": "outdoor"}, {"max_cycles": 9, "team_reward": True}])
def test_a_spec_with_dynamics_options_is_refused_naming_them(face, given):
    with pytest.raises(ValueError, match="^spec: given together with " + ", ".join(sorted(given))):
        SPEC_FACES[face](**given)


def test_what_is_not_a_one_world_spec_is_refused_by_the_one_world_faces():
    for make in (lambda: infogather_v0.parallel_env(spec=S2), lambda: CentralizedGymEnv(spec=S2)):
        with pytest.raises(ValueError, match="^num_envs: "):
            make()
    for make in (lambda: infogather_v0.parallel_env(spec=S1.to_dict()),
                 lambda: infogather_v0.vector_env(spec="indoor")):
        with pytest.raises(ValueError, match="^spec: must be an EnvSpec"):
            make()
    with pytest.raises(ValueError, match="^spec: given together with num_envs"):
        infogather_v0.vector_env(2, spec=S2)


def test_a_default_is_shown_as_its_value_and_told_apart_from_it():
    assert repr(faces.MAX_CYCLES) == "200" and faces.MAX_CYCLES.value == S1.replace(max_cycles=200).max_cycles
    assert faces.build_spec(None, scenario=faces.SCENARIO, max_cycles=faces.MAX_CYCLES) == EnvSpec.make()
    assert faces.build_spec(S1, max_cycles=faces.MAX_CYCLES) is S1


# ------------------------------------------------------------------ the slot convention on every face
def _reference():
    """World 0 of the vector env, per step: ``(obs (5, obs_dim), rewards (5,))``."""
    venv = infogather_v0.vector_env(spec=S2)
    obs, _ = venv.reset(seed=SEED)
    out = [(obs[0], np.zeros(5))]
    for a in _rng_actions((2, 5, 2)):
        obs, rewards, *_ = venv.step(a)
        out.append((obs[0], rewards[0]))
    return out


def _check_slots(obs1, rewards1=None):
    """Robot 1's slot: real (the live robot's, the reference's) through its failing step, then empty."""
    ref = _reference()
    radius = S1.layout["sensor_radius"]
    for t, o in enumerate(obs1):
        if t <= FAIL:
            assert o[radius][0] > 0, t
            np.testing.assert_array_equal(o, ref[t][0][1])
        else:
            assert not np.any(o), t
        if rewards1 is not None:
            assert rewards1[t] == (pytest.approx(ref[t][1][1], rel=1e-6, abs=0) if t <= FAIL else 0), t


def test_the_vector_env_shows_a_failed_robots_slot_real_on_its_failing_step_then_empty():
    venv = infogather_v0.vector_env(spec=S2)
    venv.reset(seed=SEED)
    for step, a in enumerate(_rng_actions((2, 5, 2)), start=1):
        obs, rewards, terms, _, infos = venv.step(a)
        live = step <= FAIL
        assert infos["live"][0, 1] == live and infos["alive"][0, 1] == (step < FAIL)
        assert terms[0, 1] == (step >= FAIL)
        if live:
            assert obs[0, 1][S1.layout["sensor_radius"]][0] > 0 and infos["entropy_bits"][0, 1] > 0
            assert np.all(infos["position"][0, 1] != 0) and infos["released"][0, 1]
        else:
            assert not any(np.any(val[0, 1]) for key, val in infos.items() if key != "_final")
            assert not np.any(obs[0, 1]) and rewards[0, 1] == 0
        assert infos["live"][0, [0, 2, 3, 4]].all()  # the others carry on


@pytest.mark.parametrize("face", ["parallel", "aec", "gym", "gym_vector", "torchrl", "sb3_engine"])
def test_every_face_keeps_the_slot_convention(face):
    _, by_spec, _, _ = FACES[face]
    env = by_spec()
    if face == "parallel":
        run = _run_parallel(env)
        obs1 = [run[0][0]["robot_1"]] + [s[0]["robot_1"] for s in run[1:FAIL + 1]]
        rewards1 = [0.0] + [s[1]["robot_1"] for s in run[1:FAIL + 1]]
        assert run[FAIL][2]["robot_1"] and "robot_1" not in run[FAIL + 1][0]  # then it leaves
        assert run[FAIL][4]["robot_1"]["live"] and not run[FAIL][4]["robot_1"]["alive"]
    elif face == "aec":
        env.reset(seed=SEED)
        seen = []
        for agent in env.agent_iter(max_iter=40):
            obs, _, term, trunc, _ = env.last()
            seen += [(obs, term)] if agent == "robot_1" else []
            env.step(None if term or trunc else np.zeros(2, np.float32))
        assert [s[1] for s in seen] == [False, False, True]  # its last turn: the failing step's
        assert seen[-1][0][S1.layout["sensor_radius"]][0] > 0
        return
    elif face in ("gym", "gym_vector"):
        run = _run_batched(env, (10,) if face == "gym" else (2, 10))
        obs1 = [np.reshape(s[0], (-1, 5, 40))[0, 1] for s in run]
        infos = [s[-1] for s in run]
        assert [np.reshape(i["alive"], (-1, 5))[0, 1] for i in infos] == [True, True, False, False, False]
        assert [np.reshape(i["entropy_bits"], (-1, 5))[0, 1] > 0 for i in infos] == [True] * 3 + [False] * 2
        ref = _reference()
        world0 = [np.reshape(s[1], (-1,))[0] for s in run[1:]]
        np.testing.assert_allclose(world0, [r.sum() for _, r in ref[1:]], rtol=1e-12)  # "sum"
        rewards1 = None
    elif face == "torchrl":
        run = _run_torchrl(env)
        obs1 = [s["robots/observation"][0, 1] for s in run]
        rewards1 = [0.0] + [s["robots/reward"][0, 1, 0] for s in run[1:]]
        assert [bool(s["robots/terminated"][0, 1, 0]) for s in run] == [False, False, True, True, True]
    else:
        run = _run_sb3(env)
        terminal = run[FAIL][3][1]["terminal_observation"]
        assert [bool(s[2][1]) for s in run[1:]] == [False, True, False, False]  # done once, at its failure
        assert not np.any(run[FAIL][0][1])  # the slot's next episode starts empty
        obs1 = [run[0][1], run[1][0][1], terminal] + [s[0][1] for s in run[FAIL + 1:]]
        rewards1 = [0.0] + [s[1][1] for s in run[1:]]
    _check_slots(obs1, rewards1)


def test_a_robot_not_yet_released_is_live_with_reward_zero_on_every_face():
    kw = {"max_cycles": 3, "n_state_samples": 16, "n_obs_samples": 16, "release_interval": 2}
    spec = EnvSpec.make("indoor", num_envs=2, **kw)
    venv = infogather_v0.vector_env(spec=spec)
    obs, infos = venv.reset(seed=SEED)
    obs, rewards, _, _, infos = venv.step(np.zeros((2, 5, 2)))
    beta = spec.layout["beta"]
    assert infos["live"].all() and not infos["released"][:, 2:].any()
    assert np.all(rewards[:, 2:] == 0) and np.all(obs[:, 2:, beta] == 0) and np.all(obs[:, 2:, 2] > 0)
    single = infogather_v0.parallel_env(spec=spec.replace(num_envs=1))
    single.reset(seed=SEED)
    s_obs, s_rewards, _, _, s_infos = single.step({a: np.zeros(2) for a in single.agents})
    for i in range(2, 5):
        a = f"robot_{i}"
        np.testing.assert_array_equal(s_obs[a], obs[0, i])
        assert s_rewards[a] == 0 and not s_infos[a]["released"] and s_infos[a]["live"]
    gym = CentralizedVectorEnv(spec=spec)
    gym.reset(seed=SEED)
    g_obs, g_reward, *_ = gym.step(np.zeros((2, 10)))
    np.testing.assert_array_equal(g_obs, obs.reshape(2, -1))
    np.testing.assert_allclose(g_reward, rewards.sum(axis=1), rtol=1e-12)


@pytest.mark.parametrize("mode", ["same_step", "next_step"])
def test_the_gym_views_mean_reward_is_over_the_robots_live_in_the_step(mode):
    """Through the failure and the truncation step (whose world is reset in the same call)."""
    venv = infogather_v0.vector_env(spec=S2)
    venv.reset(seed=SEED)
    view = CentralizedVectorEnv(spec=S2, aggregate="mean", autoreset_mode=mode)
    view.reset(seed=SEED)
    single = CentralizedGymEnv(spec=S1, aggregate="mean")
    single.reset(seed=SEED)
    for t, a in enumerate([*_rng_actions(), np.zeros((2, 5, 2), np.float32)], start=1):
        _, rewards, *_ = venv.step(a)
        _, mean, _, truncated, _ = view.step(a.reshape(2, 10))
        n = 5 if t <= FAIL else 4  # robot_1 is live through its failing step
        np.testing.assert_allclose(mean, rewards.sum(axis=1) / n, rtol=1e-12)
        assert single.step(a[0].reshape(10))[1] == pytest.approx(mean[0], rel=1e-12)
    assert truncated.all()
