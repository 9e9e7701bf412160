"""The benchmark: task definitions, metrics on exact cases, batched rollouts against single envs,
the shipped reference rows, the command line."""

import json
import math

import numpy as np
import pytest
from scipy import stats

from infogather_env import benchmark, infogather_v0, registry
from infogather_env.benchmark import metrics, runner
from infogather_env.benchmark.tasks import HELD_OUT_FIRST_SEED, TASKS, Task

TINY = Task("tiny", 0, "indoor", (("n_state_samples", 16), ("n_obs_samples", 16), ("n_consensus_rounds", 3)),
            steps=6, failures=(("robot_2", 3),), centralized=True, first_seed=123, episodes=3)


# --------------------------------------------------------------------------- tasks
def test_tasks_are_versioned_with_disjoint_held_out_seeds():
    seen = set()
    for key, task in TASKS.items():
        assert key == f"{task.name}_v{task.version}"
        assert min(task.seeds) >= HELD_OUT_FIRST_SEED and len(task.seeds) == task.episodes
        assert seen.isdisjoint(task.seeds)
        seen.update(task.seeds)
        overrides = dict(task.overrides)
        assert {"n_state_samples", "n_obs_samples", "n_consensus_rounds"} <= set(overrides)
    expected = {"indoor", "indoor_failure", "outdoor", "swarm100_staggered", "swarm100_spread",
                "procedural"}
    assert {t.name for t in TASKS.values()} >= expected


def test_the_digest_follows_every_field_but_the_description():
    from dataclasses import replace

    base = TINY.digest
    for change in ({"steps": 7}, {"first_seed": 124}, {"episodes": 4}, {"centralized": False},
                   {"failures": ()}, {"overrides": (("n_state_samples", 16),)}, {"version": 1}):
        assert replace(TINY, **change).digest != base, change
    assert replace(TINY, description="other words").digest == base


def test_every_task_builds_its_env():
    for task in TASKS.values():
        venv = infogather_v0.vector_env(1, **task.env_options())
        assert venv.max_cycles == task.steps
        for field, value in task.overrides:
            assert getattr(venv.scenario, field) == value


def test_the_procedural_family_draws_one_map_per_held_out_seed():
    """Episode e's cells are those of parallel_env reset with first_seed + e, new per episode."""
    task = TASKS["procedural_v0"]
    assert task.first_seed == HELD_OUT_FIRST_SEED + 50_000
    venv = infogather_v0.vector_env(2, **task.env_options())
    venv.reset(seed=task.first_seed)
    centers = venv._state.cell_centers
    for e in range(2):
        env = infogather_v0.parallel_env(**task.env_options())
        env.reset(seed=task.first_seed + e)
        np.testing.assert_array_equal(env._state.cell_centers[0], centers[e])
    assert not np.allclose(centers[0], centers[1])
    assert not np.allclose(centers[0], venv.scenario.partition.centers)


def test_unknown_task_names_the_known_ones():
    with pytest.raises(ValueError, match="indoor_v0"):
        benchmark.get_task("indoor_v9")


# --------------------------------------------------------------------------- metrics
def test_intervals_are_student_t():
    v = np.array([1.0, 2.0, 4.0])
    out = metrics.interval(v)
    half = stats.t.ppf(0.975, 2) * np.std(v, ddof=1) / math.sqrt(3)
    assert out["mean"] == pytest.approx(7 / 3)
    assert out["ci_low"] == pytest.approx(7 / 3 - half) and out["ci_high"] == pytest.approx(7 / 3 + half)
    assert math.isnan(metrics.interval(np.array([1.0]))["ci_low"])


def test_metrics_on_a_hand_made_batch():
    team = np.array([[10.0, 8.0, 6.0, 4.0], [10.0, 10.0, 10.0, 10.0]])
    central = np.array([[10.0, 7.0, 5.0, 3.5], [10.0, 9.0, 9.0, 9.0]])
    out = metrics.episode_metrics(metrics.EpisodeBatch(team, central, np.array([1.5, 0.0]), [0, 1]))
    np.testing.assert_allclose(out["final_entropy_bits"], [4.0, 10.0])
    np.testing.assert_allclose(out["information_bits"], [(2 + 4 + 6) / 3, 0.0])
    np.testing.assert_allclose(out["centralized_gap_bits"], [0.5, 1.0])
    np.testing.assert_allclose(out["distance_m"], [1.5, 0.0])
    diff = metrics.paired(out, {k: v - 1.0 for k, v in out.items()})
    for stat in diff.values():
        assert stat["mean"] == pytest.approx(1.0) and stat["ci_low"] == pytest.approx(1.0)


# --------------------------------------------------------------------------- rollouts
def _single_env_oracle(task, name, seed):
    """Team entropy, centralized entropy and mean path length of one single-env episode."""
    env = infogather_v0.parallel_env(**task.env_options())
    policy = registry.NamedPolicy(name)(env, seed=seed)
    obs, infos = env.reset(seed=seed)
    team = [np.mean([i["entropy_bits"] for i in infos.values()])]
    central = [next(iter(infos.values()))["centralized_entropy_bits"]]
    pos = {a: infos[a]["position"] for a in infos}
    path = 0.0
    while env.agents:
        obs, _, term, _, infos = env.step(policy.actions(obs))
        alive = [a for a in infos if not term[a]]
        team.append(np.mean([infos[a]["entropy_bits"] for a in alive]))
        central.append(next(iter(infos.values()))["centralized_entropy_bits"])
        path += sum(np.linalg.norm(infos[a]["position"] - pos[a]) for a in alive if a in pos)
        pos = {a: infos[a]["position"] for a in alive}
    return np.array(team), np.array(central), path / env.unwrapped.scenario.n_robots


@pytest.mark.parametrize("name", ["gradient", "lawnmower", "static"])
def test_a_batched_rollout_equals_the_single_envs(name):
    batch = runner.rollout(TINY, registry.NamedPolicy(name))
    assert batch.seeds == TINY.seeds
    for e, seed in enumerate(TINY.seeds):
        team, central, path = _single_env_oracle(TINY, name, seed)
        np.testing.assert_allclose(batch.team_entropy[e], team, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(batch.centralized_entropy[e], central, rtol=1e-9, atol=1e-9)
        assert batch.distance[e] == pytest.approx(path, rel=1e-9, abs=1e-12)
    assert np.all(np.diff(batch.team_entropy[:, :1], axis=0) == 0)  # the same prior in every world


def test_a_dict_only_policy_runs_once_per_world():
    class Halfway:  # no actions_batch: the runner feeds each world's dict
        def __init__(self, env, seed=None):
            self.grad = registry.NamedPolicy("gradient")(env)

        def actions(self, obs):
            return {a: 0.5 * u for a, u in self.grad.actions(obs).items()}

    batch = runner.rollout(TINY, Halfway)
    full = runner.rollout(TINY, registry.NamedPolicy("gradient"))
    assert batch.distance.mean() < full.distance.mean()
    assert np.all(np.isfinite(batch.team_entropy))


def test_run_reports_every_metric_paired_with_the_gradient(monkeypatch):
    monkeypatch.setitem(TASKS, TINY.key, TINY)
    res = benchmark.run("static", tasks=[TINY.key])
    task = res["tasks"][TINY.key]
    assert res["policy"] == "static" and res["protocol"] == "held-out"
    assert task["digest"] == TINY.digest and task["seeds"] == TINY.seeds
    assert set(task["metrics"]) == set(benchmark.METRICS)
    assert set(task["vs_gradient"]) == set(benchmark.METRICS)
    assert task["metrics"]["distance_m"]["mean"] == 0.0
    grad = benchmark.run("gradient", tasks=[TINY.key])["tasks"][TINY.key]
    for m, stat in task["vs_gradient"].items():  # paired: the mean difference of the per-episode values
        want = np.mean(np.subtract(task["metrics"][m]["per_episode"], grad["metrics"][m]["per_episode"]))
        assert stat["mean"] == pytest.approx(want)
    assert all(s["mean"] == 0.0 for s in grad["vs_gradient"].values())
    custom = benchmark.run("static", tasks=[TINY.key], episodes=2, seed=7)
    assert custom["protocol"] == "custom" and custom["tasks"][TINY.key]["seeds"] == [7, 8]


def test_module_factory_specs_load(monkeypatch):
    monkeypatch.setitem(TASKS, TINY.key, TINY)
    res = benchmark.run("baselines.simple:StaticPolicy", tasks=[TINY.key], episodes=2)
    assert res["tasks"][TINY.key]["metrics"]["distance_m"]["mean"] == 0.0


@pytest.mark.parametrize("kwargs, match", [
    ({"tasks": ["nope_v0"]}, "tasks"), ({"episodes": 0}, "episodes"), ({"episodes": True}, "episodes"),
    ({"seed": -1}, "seed"), ({"seed": 1.5}, "seed"),
])
def test_bad_arguments_name_the_parameter(kwargs, match):
    with pytest.raises(ValueError, match=match):
        benchmark.run("static", **kwargs)


@pytest.mark.parametrize("spec", ["no_such_policy", "no.such.module:factory", "baselines.simple:NOPE"])
def test_bad_policies_are_refused(spec):
    with pytest.raises(ValueError, match="policy"):
        benchmark.run(spec, tasks=["indoor_v0"])


# --------------------------------------------------------------------------- reference rows
def test_the_shipped_reference_rows_are_current():
    ref = benchmark.reference_rows()
    assert set(ref["tasks"]) == set(TASKS)
    for key, entry in ref["tasks"].items():
        assert entry["digest"] == TASKS[key].digest, f"{key}: rerun the reference command (docs/BENCHMARK.md)"
        assert {"gradient", "lawnmower", "random", "static"} <= set(entry["rows"])
        for row in entry["rows"].values():
            assert row["episodes"] == TASKS[key].episodes
            assert set(row["metrics"]) >= {"final_entropy_bits", "information_bits", "distance_m"}


def test_reference_rows_keep_other_policies_and_drop_stale_digests(tmp_path, monkeypatch):
    monkeypatch.setitem(TASKS, TINY.key, TINY)
    path = tmp_path / "ref.json"
    static = benchmark.run("static", tasks=[TINY.key])
    benchmark.write_reference([static], path)
    benchmark.write_reference([benchmark.run("gradient", tasks=[TINY.key])], path)
    assert set(json.loads(path.read_text())["tasks"][TINY.key]["rows"]) == {"static", "gradient"}
    stale = json.loads(path.read_text())
    stale["tasks"][TINY.key]["digest"] = "0" * 16
    path.write_text(json.dumps(stale))
    benchmark.write_reference([static], path)
    assert set(json.loads(path.read_text())["tasks"][TINY.key]["rows"]) == {"static"}
    with pytest.raises(ValueError, match="held-out"):
        benchmark.write_reference([benchmark.run("static", tasks=[TINY.key], episodes=1)], path)


def test_the_table_shows_the_reference_rows_of_the_same_digest(monkeypatch):
    monkeypatch.setitem(TASKS, TINY.key, TINY)
    res = benchmark.run("static", tasks=[TINY.key], episodes=2)
    ref = {"tasks": {TINY.key: {"digest": TINY.digest, "rows": {"lawnmower": {"metrics": {
        "final_entropy_bits": {"mean": 1.25, "ci_low": 1.0, "ci_high": 1.5}}}}}}}
    table = benchmark.format_table(res, ref)
    assert "ref:lawnmower" in table and "1.25 [1.00, 1.50]" in table and "- gradient" in table
    ref["tasks"][TINY.key]["digest"] = "other"
    assert "ref:lawnmower" not in benchmark.format_table(res, ref)


# --------------------------------------------------------------------------- command line
def test_the_command_writes_results_and_a_figure(tmp_path, monkeypatch, capsys):
    from infogather_env.cli import main

    monkeypatch.setitem(TASKS, TINY.key, TINY)
    code = main(["benchmark", "--tasks", TINY.key, "--policy", "static,lawnmower", "--episodes", "2",
                 "--out", str(tmp_path)])
    assert code == 0
    for label in ("static", "lawnmower"):
        res = json.loads((tmp_path / label / "results.json").read_text())
        assert res["policy"] == label
        assert res["tasks"][TINY.key]["seeds"] == [TINY.first_seed, TINY.first_seed + 1]
        assert (tmp_path / label / "entropy.png").stat().st_size > 0
    assert "- gradient" in capsys.readouterr().out


@pytest.mark.parametrize("argv, match", [
    (["--tasks", "nope_v0"], "nope_v0"), (["--tasks", ","], "--tasks"), (["--policy", "nope"], "policy"),
    (["--update-reference", "--episodes", "2"], "held-out"),
])
def test_the_command_refuses_bad_arguments(argv, match, capsys, tmp_path):
    from infogather_env.cli import main

    assert main(["benchmark", "--out", str(tmp_path / "o"), *argv]) == 2
    assert match in capsys.readouterr().err


def test_saved_policies_are_labelled_by_their_file(tmp_path):
    (tmp_path / "run7").mkdir()
    assert runner.policy_label(str(tmp_path / "run7" / "policy.npz")) == "run7"
    assert runner.policy_label(str(tmp_path / "ppo_team_s1.npz")) == "ppo_team_s1"
    assert runner.policy_label(str(tmp_path / "run7")) == "run7"
    assert runner.policy_label("lawnmower") == "lawnmower"
    assert runner.policy_label("pkg.mod:make") == "pkg.mod:make"
