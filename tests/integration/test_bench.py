import numpy as np
import pytest

from infogather_env import bench, cli, information
from infogather_env.env import InfoGatherEnv
from infogather_env.paper import BaselinePolicy


def test_bench_command_runs_with_tiny_sizes(capsys):
    rc = cli.main(["bench", "--scenarios", "indoor,swarm100,indoor@12", "--samples", "24",
                   "--repeats", "1", "--set", "n_robots=6"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "dense ms" in out and "comp ms" in out and "x dense" in out and "x comp" in out
    assert "us/robot" in out and "compiled floor" in out
    lines = [ln.split() for ln in out.splitlines() if ln.startswith(("indoor", "swarm100"))]
    assert [ln[0] for ln in lines] == ["indoor@24", "swarm100@24", "indoor@12"]
    assert [ln[4] for ln in lines] == ["24", "24", "12"]  # n_x = n_y of each row


@pytest.mark.parametrize("argv", [["--repeats", "0"], ["--scenarios", ""], ["--scenarios", "indoor@x"]])
def test_bench_command_refuses_bad_arguments(argv, capsys):
    assert cli.main(["bench", *argv]) == 2
    assert "error" in capsys.readouterr().err


def test_bench_scenario_reports_times_and_ratios():
    r = bench.bench_scenario("outdoor", repeats=1, samples=16, env_steps=True, warmup=1,
                             policy_factory=BaselinePolicy("gradient"))
    assert r["nx"] == r["ny"] == 16 and r["n_cells"] == 58
    for key in ("floor_s", "inference_s", "env_step_s", "inference_ratio", "env_step_ratio",
                "inference_us_per_robot", "floor_us_per_robot", "compiled_floor_s",
                "inference_compiled_ratio", "env_step_compiled_ratio"):
        assert np.isfinite(r[key]) and r[key] > 0
    assert r["inference_ratio"] == r["inference_s"] / r["floor_s"]
    assert r["inference_compiled_ratio"] == r["inference_s"] / r["compiled_floor_s"]
    assert r["env_step_compiled_ratio"] == r["env_step_s"] / r["compiled_floor_s"]
    assert r["inference_us_per_robot"] == pytest.approx(1e6 * r["inference_s"] / 5)


@pytest.mark.parametrize("V", [2, 3])
def test_dense_floor_does_the_dense_formulation_s_work(V):
    """The dense floor's products have the shapes of the dense chain (reduced one-hot product)
    and of the footprint reduction, write into preallocated outputs, and compute what they claim."""
    env = InfoGatherEnv("indoor", n_state_samples=40, n_obs_samples=30, n_values=V)
    env.reset(seed=0)
    sc = env.scenario
    width = bench.reduction_width(env.positions, np.arange(sc.n_robots), env.sensors, V)
    inner = sc.n_cells * (V - 1) + 1
    arrays = bench.floor_arrays(sc.n_robots, 40, 30, sc.n_cells, V, width, np.random.default_rng(1))
    assert arrays["h"].shape == (sc.n_robots, 40, inner)
    assert arrays["d"].shape == (sc.n_robots, inner, 30)
    assert arrays["y"].shape == (sc.n_robots, 30, width)
    for batch in (None, 2):
        ids = {k: id(v) for k, v in arrays.items()}
        bench.floor_kernels(arrays, batch)
        assert {k: id(v) for k, v in arrays.items()} == ids  # outputs preallocated, reused
        last = np.exp(arrays["h"][-1] @ arrays["d"][-1])
        x = arrays["buffer"][0] if batch is None else arrays["buffer"][-1]
        np.testing.assert_allclose(x, last)
        red = arrays["reduced"][0] if batch is None else arrays["reduced"][-1]
        np.testing.assert_allclose(red, last @ arrays["y"][-1])


def test_compiled_floor_runs_the_factored_chain_on_the_given_robots(monkeypatch):
    env = InfoGatherEnv("indoor", n_state_samples=20, n_obs_samples=16)
    env.reset(seed=0)
    seen = []
    real = information.factored_chain

    def spy(states, log_weights, log_belief, beta, n_values, out, row_scale):
        seen.append((states, log_weights, log_belief.shape, out.shape, out.dtype, row_scale.shape))
        real(states, log_weights, log_belief, beta, n_values, out, row_scale)
        assert np.all(np.isfinite(out)) and np.all(row_scale > 0)

    monkeypatch.setattr(information, "factored_chain", spy)
    t = bench.compiled_floor_time(env.states, env.log_weights, 2, 16, 2, np.random.default_rng(0),
                                  dtype=np.float32)
    assert np.isfinite(t) and t >= 0
    assert len(seen) == 3  # one untimed call, then the repeats
    states, lw, lb_shape, out_shape, out_dtype, r_shape = seen[0]
    assert np.array_equal(states, env.states) and np.array_equal(lw, env.log_weights)
    n, nw = env.scenario.n_robots, env.scenario.n_cells
    assert lb_shape == (n, 2 * nw, 16) and out_shape == (n, 20, 16) and r_shape == (n, 20)
    assert out_dtype == np.float32


# --------------------------------------------------------------------------- vector engine rows
def test_bench_num_envs_prints_vector_rows_beside_the_floor_per_agent(capsys, monkeypatch):
    seen = []
    real = bench.floors.floor_time
    monkeypatch.setattr(bench.floors, "floor_time", lambda n, *a, **k: seen.append(n) or real(n, *a, **k))
    compiled = []
    real_compiled = bench.floors.compiled_floor_time
    monkeypatch.setattr(bench.floors, "compiled_floor_time",
                        lambda st, *a, **k: compiled.append(len(st)) or real_compiled(st, *a, **k))
    rc = cli.main(["bench", "--num-envs", "1,3", "--vector-scenario", "indoor@12",
                   "--vector-steps", "2", "--repeats", "1", "--set", "n_robots=4"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "agent-steps/s" in out and "dense us/a" in out and "x dense" in out
    assert "comp us/a" in out and "x comp" in out
    assert "load average" in out
    rows = [ln.split() for ln in out.splitlines() if ln.startswith("indoor@12")]
    assert [(r[2], r[3], r[4]) for r in rows] == [("1", "4", "12"), ("3", "12", "12")]
    assert seen == [4, 12]  # the floor is measured for every robot of every world
    assert compiled == [4, 12]  # and so is the compiled floor
    assert not any(ln.startswith("indoor ") for ln in out.splitlines())  # no single-env table


def test_vector_bench_reports_consistent_rates():
    r = bench.vector_bench(2, "indoor", samples=10, steps=2, repeats=1, overrides={"n_robots": 3})
    assert (r["num_envs"], r["n_robots"], r["nx"], r["dtype"]) == (2, 3, 10, "float64")
    for key in ("step_s", "agent_steps_per_s", "us_per_agent_step", "floor_us_per_agent", "ratio",
                "compiled_floor_us_per_agent", "compiled_ratio"):
        assert np.isfinite(r[key]) and r[key] > 0
    assert r["agent_steps_per_s"] == pytest.approx(6 / r["step_s"])
    assert r["us_per_agent_step"] == pytest.approx(1e6 / r["agent_steps_per_s"])
    assert r["ratio"] == pytest.approx(r["us_per_agent_step"] / r["floor_us_per_agent"])
    assert r["compiled_ratio"] == pytest.approx(r["us_per_agent_step"] / r["compiled_floor_us_per_agent"])
    r32 = bench.vector_bench(1, "indoor", samples=10, steps=1, repeats=1,
                             overrides={"n_robots": 2, "dtype": "float32"})
    assert r32["dtype"] == "float32"


def test_bench_peers_rows_are_printed(capsys, monkeypatch):
    from infogather_env.bench import peers

    budgets = []
    row = {"peer": "pursuit", "env": "sisl.pursuit", "status": "not installed (pettingzoo)"}
    monkeypatch.setattr(peers, "peer_rows", lambda seconds: budgets.append(seconds) or [row])
    assert cli.main(["bench", "--num-envs", "1", "--vector-scenario", "indoor@8", "--vector-steps",
                     "1", "--repeats", "1", "--set", "n_robots=2", "--peers",
                     "--peers-seconds", "0.5"]) == 0
    out = capsys.readouterr().out
    assert budgets == [0.5]
    assert "pursuit" in out and "not installed (pettingzoo)" in out and "indoor@8" in out
    assert out.index("indoor@8") < out.index("pursuit")  # the peers after the package's rows


@pytest.mark.parametrize("argv", [["--num-envs", "0"], ["--num-envs", "a,2"], ["--num-envs", ","],
                                  ["--num-envs", "2", "--vector-steps", "0"],
                                  ["--num-envs", "2", "--vector-scenario", "indoor@x"],
                                  ["--num-envs", "2", "--peers", "--peers-seconds", "0"]])
def test_bench_refuses_bad_vector_arguments(argv, capsys):
    assert cli.main(["bench", *argv]) == 2
    assert "error" in capsys.readouterr().err


# --------------------------------------------------------------------------- swarm scaling rows
def test_swarm_scenario_grows_the_preset_with_its_sensor_types():
    from infogather_env import scenarios

    preset = scenarios.get("swarm100_spread")
    same = bench.swarm_scenario(100, samples=preset.n_state_samples)
    assert same == preset  # the preset's size is the preset itself
    sc = bench.swarm_scenario(1000, same_density=False, samples=30)
    assert sc.n_robots == len(sc.sensor_radii) == len(sc.max_accuracy) == 1000
    assert (sc.n_state_samples, sc.n_obs_samples, sc.start) == (30, 30, "spread")
    assert sc.comm_radius == preset.comm_radius
    types = set(zip(preset.sensor_radii, preset.max_accuracy))
    assert set(zip(sc.sensor_radii, sc.max_accuracy)) == types  # all five, nothing else
    # drawn uniformly, not tiled: each of the 5 types has 200 expected robots, sd sqrt(1000 .2 .8)
    # = 12.6; 5 sd either side holds every count with probability > 1 - 5 * 6e-7
    counts = np.unique(sc.sensor_radii, return_counts=True)[1]
    assert np.all(np.abs(counts - 200) < 5 * 12.6)
    assert sc.sensor_radii[100:200] != sc.sensor_radii[:100]  # not the preset's 100 repeated


def test_same_density_swarm_keeps_the_mean_start_degree():
    """Robots spread evenly on a line, ``k`` neighbours within the radius on each side: the
    mean degree is ``2k - k(k+1)/n_r``, so the reachable values are less than 2 apart and the
    nearest is within 1 of any target (here 24.18 at 100 robots; k = 12 gives 23.84 at 1000,
    while the guessed radius 1.5 / 10 gives k = 13 and 25.82)."""
    ref = bench.swarm_scenario(100, same_density=False, samples=10)
    target = bench.start_mean_degree(ref)
    assert target == pytest.approx(2 * 13 - 13 * 14 / 100)  # k = floor(1.5 / 0.11) = 13
    for n in (300, 1000):
        sc = bench.swarm_scenario(n, same_density=True, reference=ref, samples=10)
        assert sc.n_robots == n
        degree = bench.start_mean_degree(sc)
        assert abs(degree - target) <= 1.0, (n, sc.comm_radius, degree)
        # the radius sits in a gap between distances: a little more or less changes nothing
        for r in (sc.comm_radius * (1 - 1e-6), sc.comm_radius * (1 + 1e-6)):
            assert bench.start_mean_degree(sc.replace(comm_radius=r)) == degree
    wide = bench.swarm_scenario(1000, same_density=False, samples=10)
    assert bench.start_mean_degree(wide) > 9 * target  # same radius: the degree grows ~10x


def test_density_radius_is_the_nearest_step_of_the_degree():
    from infogather_env import scenarios

    # five robots at 0, 1, 3, 6, 10 on a line: pair distances 1 2 3 3 4 5 6 7 9 10, so 3 pairs
    # (degree 1.2) cannot be had: 1.25 is nearest 4 pairs (1.6), not 2 (0.8)
    sc = scenarios.get("swarm100_spread", n_robots=5,
                       start=[(0.0, 0.0), (1.0, 0.0), (3.0, 0.0), (6.0, 0.0), (10.0, 0.0)])
    for target, pairs in ((0.0, 0), (0.3, 1), (1.25, 4), (1.7, 4), (1.9, 5), (2.35, 6), (4.0, 10),
                          (9.0, 10)):
        r = bench.density_comm_radius(sc, target)
        assert bench.start_mean_degree(sc.replace(comm_radius=r)) == 2 * pairs / 5, target


def test_swarm_scaling_rows_have_their_fields():
    calls = []
    factory = BaselinePolicy("gradient")
    rows = bench.swarm_scaling_bench([20, 40], samples=8, steps=2, same_density=True, warmup=1,
                                     profile_steps=1,
                                     policy_factory=lambda env, seed=None: calls.append(env)
                                     or factory(env, seed))
    assert len(calls) == 2 and [env.scenario.n_robots for env in calls] == [20, 40]
    assert [r["n_robots"] for r in rows] == [20, 40]
    ref = bench.start_mean_degree(calls[0].scenario)
    for r, env in zip(rows, calls):
        assert r["same_density"] is True and r["nx"] == 8
        assert r["comm_radius"] == env.scenario.comm_radius
        assert r["start_degree"] == bench.start_mean_degree(env.scenario)
        assert abs(r["start_degree"] - ref) <= 1.0
        assert r["consensus_form"] == "dense"  # below consensus.AUTO_SPARSE_MIN robots
        assert r["components"] >= 1 and r["timed_degree"] >= 0
        assert np.isfinite(r["step_s"]) and r["step_s"] > 0
        assert set(r["split_s"]) == {*bench.SPLIT_PARTS, "other"}
        assert sum(r["split_s"].values()) == pytest.approx(r["profile_s"])
        assert r["split_s"]["consensus"] > 0 and r["split_s"]["prepare"] > 0 and r["split_s"]["samples"] > 0
    assert rows[0]["ratio"] == 1.0
    assert rows[1]["ratio"] == pytest.approx(rows[1]["step_s"] / rows[0]["step_s"])
    assert rows[0]["comm_radius"] == 1.5 and rows[1]["comm_radius"] < 1.5
    table = bench.format_swarm_table(rows)
    assert "same density" in table and "x ref" in table and "consensus" in table


def test_swarm_scaling_uses_the_sparse_consensus_from_its_threshold(monkeypatch):
    from infogather_env import consensus

    monkeypatch.setattr(consensus, "AUTO_SPARSE_MIN", 30)
    rows = bench.swarm_scaling_bench([20, 40], samples=6, steps=1, same_density=False, warmup=0,
                                     profile_steps=1, policy_factory=BaselinePolicy("gradient"))
    assert [r["consensus_form"] for r in rows] == ["dense", "sparse"]
    assert [r["comm_radius"] for r in rows] == [1.5, 1.5]


def test_bench_swarm_scaling_prints_both_variants(capsys):
    rc = cli.main(["bench", "--swarm-scaling", "20,30", "--samples", "6", "--swarm-steps", "1"])
    assert rc == 0
    out = capsys.readouterr().out
    rows = [ln.split() for ln in out.splitlines() if ln.startswith(("same density", "same radius"))]
    assert [(r[0], r[1], r[2]) for r in rows] == [("same", "density", "20"), ("same", "density", "30"),
                                                  ("same", "radius", "20"), ("same", "radius", "30")]
    assert "dense ms" not in out  # no single-env table unless asked for


@pytest.mark.parametrize("argv, word", [(["--swarm-scaling", "1,100"], "--swarm-scaling"),
                                        (["--swarm-scaling", "100,x"], "--swarm-scaling"),
                                        (["--swarm-scaling", ","], "--swarm-scaling"),
                                        (["--swarm-scaling", "10,20", "--swarm-steps", "0"],
                                         "--swarm-steps")])
def test_bench_refuses_bad_swarm_scaling_arguments(argv, word, capsys):
    assert cli.main(["bench", *argv]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("infogather bench: error: ")
    assert word in err and "same density" not in captured.out  # nothing ran


# --------------------------------------------------------------------------- robots in contact
def test_contact_actions_point_at_the_middle_of_the_bottom_wall():
    bounds = ((0.0, 0.0), (10.0, 4.0))
    a = bench.contact_actions(np.array([[1.0, 2.0], [5.0, 4.0], [9.0, 1.0], [5.0, 0.0]]), bounds)
    np.testing.assert_allclose(a, [[1.0, -0.5], [0.0, -1.0], [-1.0, -0.25], [0.0, 0.0]])


def test_contact_rows_time_robots_that_touch():
    rows = bench.contact_bench(3, samples=6, steps=4, warmup=10)
    assert [(r["setting"], r["num_envs"], r["n_robots"], r["nx"]) for r in rows] == [
        ("single env", 1, 5, 6), ("vector_env", 3, 5, 6)]
    for r in rows:
        assert np.isfinite(r["us_per_agent_step"]) and r["us_per_agent_step"] > 0
        assert r["agent_steps_per_s"] == pytest.approx(1e6 / r["us_per_agent_step"])
        assert np.isfinite(r["physics_share"]) and r["physics_share"] > 0
        assert r["touching"] == 1.0  # the warm-up brought them into contact


def test_the_contact_physics_is_timed_on_a_copy_under_the_env_s_commands():
    """The physics timed alone is a copy of the worlds': the env's own is left as it was, and
    the copy moves as the env's physics would under the same commands (robots still pressed)."""
    import copy

    from infogather_env import infogather_v0

    env = infogather_v0.parallel_env(n_state_samples=6, n_obs_samples=6)
    env.reset(seed=0)
    sc = env.scenario
    action = bench.contact_actions(env.positions, sc.bounds)
    for _ in range(10):
        env.step(dict(zip(env.possible_agents, action)))
    before = env.positions.copy()
    twin = copy.deepcopy(env.physics)
    t = bench.contacts._physics_time(env.physics, action[None] * sc.max_speed, sc.sample_period, 3)
    assert np.isfinite(t) and t > 0
    np.testing.assert_array_equal(env.physics.positions[0], before)
    for _ in range(3):
        moved = twin.step(action[None] * sc.max_speed, sc.sample_period)
    assert bench.contacts._touching(moved, sc.safety_radius) == 1


def test_bench_contacts_prints_the_contact_rows(capsys):
    rc = cli.main(["bench", "--contacts", "2", "--samples", "6"])
    assert rc == 0
    out = capsys.readouterr().out
    rows = [(ln[:18].strip(), *ln[18:].split()[:2]) for ln in out.splitlines()
            if ln.startswith(("single env", "vector_env"))]
    assert rows == [("single env", "1", "5"), ("vector_env", "2", "10")]  # worlds, agents
    assert "floor ms" not in out and "physics" in out  # the contact table alone
    assert cli.main(["bench", "--contacts", "0", "--scenarios", "indoor"]) == 2
    captured = capsys.readouterr()
    assert "--contacts" in captured.err and "floor ms" not in captured.out  # refused before any row


# --------------------------------------------------------------------------- timing, without patching
def test_phase_seconds_counts_a_nested_listed_call_once():
    """``floor_time`` calls ``floor_arrays`` itself: listed together, the inner call counts for the
    outer part only; listed alone, it has time of its own. Parts never exceed the total."""
    from infogather_env.bench import floors, timing

    def call():
        floors.floor_time(3, 8, 6, 4, 2, 2, np.random.default_rng(0))

    stats = timing.profile_call(call)
    both = timing.phase_seconds(stats, {"time": ("bench.floors:floor_time",),
                                        "arrays": ("bench.floors:floor_arrays",)})
    alone = timing.phase_seconds(stats, {"arrays": ("bench.floors:floor_arrays",)})
    assert both["arrays"] == 0.0 and alone["arrays"] > 0
    assert 0 < both["time"] <= stats.total_tt
    assert both["other"] == pytest.approx(stats.total_tt - both["time"])
    assert timing.was_called(stats, ["bench.floors:floor_kernels"])
    assert not timing.was_called(stats, ["bench.floors:compiled_floor_time"])
    assert timing.phase_seconds(stats, {"none": ("bench.floors:compiled_floor_time",)})["none"] == 0.0


def test_every_split_part_names_a_function_a_step_calls():
    """Each part of SPLIT_PARTS resolves to the package's functions, and a step of a vector env
    (failures off, dense consensus) calls every part's functions."""
    from infogather_env import infogather_v0
    from infogather_env.bench import timing

    venv = infogather_v0.vector_env(2, n_state_samples=8, n_obs_samples=8)
    venv.reset(seed=0)
    stats = timing.profile_call(lambda: venv.step(np.zeros((2, 5, 2))))
    split = timing.phase_seconds(stats)
    assert set(split) == {*timing.SPLIT_PARTS, "other"}
    assert all(split[part] > 0 for part in timing.SPLIT_PARTS), split
    assert set(timing.INFERENCE_PARTS) <= set(timing.SPLIT_PARTS)


def test_vector_breakdown_splits_the_step_into_its_parts():
    parts = bench.breakdown(2, 3, n_state_samples=20, n_obs_samples=20)
    assert list(parts) == [*bench.vector.BREAKDOWN_PARTS, "rest (engine, sampling, SIR, outputs)"]
    assert all(np.isfinite(v) for v in parts.values())
    assert all(parts[name] > 0 for name in bench.vector.BREAKDOWN_PARTS)  # the profiler saw them
    assert bench.vector_rate(2, 3, n_state_samples=20, n_obs_samples=20) > 0
    assert bench.single_rate(3, n_state_samples=20, n_obs_samples=20) > 0


def test_the_engine_beside_the_vector_env_holds_its_worlds():
    """The floors of the vector rows read an engine state stepped beside the vector env through
    the public engine API: by the seeding guarantee it equals the vector env's worlds."""
    from infogather_env import engine, infogather_v0

    venv = infogather_v0.vector_env(3, n_robots=3, n_state_samples=10, n_obs_samples=10)
    venv.reset(seed=5)
    config, state = bench.vector.engine_beside(venv, 5)
    rng = np.random.default_rng(1)
    for _ in range(3):
        actions = bench.vector.random_actions(3, 3, rng)
        _, _, _, _, infos = venv.step(actions)
        engine.step(config, state, actions)
    np.testing.assert_array_equal(state.positions, infos["position"])
    np.testing.assert_array_equal(engine.global_state(config, state), venv.state())
    single = infogather_v0.parallel_env(n_robots=3, n_state_samples=10, n_obs_samples=10)
    single.reset(seed=5 + 2)  # world 2 is the single env seeded 7
    rng = np.random.default_rng(1)
    for _ in range(3):
        single.step(dict(zip(single.possible_agents, bench.vector.random_actions(3, 3, rng)[2])))
    np.testing.assert_array_equal(state.states[2], single.states)
    np.testing.assert_array_equal(state.log_weights[2], single.log_weights)


def test_single_inference_times_the_engines_public_phases(monkeypatch):
    """The inference column calls ``engine.observed_update`` and ``engine.sampled_consensus``
    directly, once each per repeat, on a state whose robots have moved (an engine beside the env)."""
    from infogather_env import engine

    calls = []
    for name in ("observed_update", "sampled_consensus"):
        real = getattr(engine, name)

        def counted(config, state, rows, _real=real, _name=name):
            calls.append((_name, int(state.num_steps[0])))
            return _real(config, state, rows)

        monkeypatch.setattr(engine, name, counted)
    r = bench.bench_scenario("indoor", repeats=3, samples=12, env_steps=False, warmup=2,
                             policy_factory=BaselinePolicy("gradient"))
    timed = [call for call in calls if call[1] == 3]  # the resets' consensus at step 0 aside
    assert timed == [("observed_update", 3), ("sampled_consensus", 3)] * 3
    assert r["inference_s"] > 0
