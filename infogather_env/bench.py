"""``infogather bench``: the inference step and the env step against the dense-kernel floor.

For each scenario the benchmark warms an environment up with the gradient controller (so beliefs
are no longer uniform), then times, in the same process and with the same single-threaded BLAS:

* **inference**: one full inference step for every robot -- observed consensus and SIR, then
  the next step's observation samples, sampled consensus, and ``U`` with its gradient
  (``InfoGatherEnv._observed_update`` + ``_sampled_consensus``);
* **env step**: ``env.step`` with ``GradientPolicy`` actions (physics, reward, everything);
* **floor**: the dense kernels any implementation must run for these shapes, per robot, each
  written into a preallocated output (no allocation is timed): the
  ``(n_x x (n_w (V - 1) + 1)) @ ((n_w (V - 1) + 1) x n_y)`` product giving ``log pi`` (eq. 20,
  reduced one-hot), one in-place ``exp`` over ``n_x x n_y``, and the
  ``(n_x x n_y) @ (n_y x (K (V - 1) + 1))`` reduction onto the observations of the ``K``
  footprint cells (``K`` the largest footprint at the timed step) that the gradient (eq. 12)
  needs. The floor is the faster of a loop over robots on one reused buffer and chunks of
  robots in batched products, in the scenario's compute dtype. It is the minimum of the dense
  formulation: with numba installed (the ``[fast]`` extra), scenarios with few cells (indoor and
  the swarms: 10 cells) build eq. (11)'s ``B`` from code tables of cell groups instead of the
  dense product and ``exp`` (``information._factored_chain_loops``), and that part runs below it.

With ``--num-envs 1,16,64,256`` the benchmark also times ``vector_env`` (the world-batched
engine) on one scenario (``--vector-scenario``, default ``indoor@100``): agent-steps per CPU
second and microseconds per agent-step, beside the same floor per agent, measured in the same
run over all ``num_envs * n_robots`` robots at once (``vector_bench``). ``--peers`` adds other
environments timed in the same process (``bench_peers``; the ``[bench]`` extra).

Speed is reported as the ratio to that floor and in microseconds per robot. Times are medians
over ``repeats`` of the thread's CPU time (``time.thread_time``; BLAS runs single-threaded),
which stays meaningful when other processes share the cores (cache contention still shows).
A scenario may be written ``name@N`` for ``n_x = n_y = N`` (the default list includes the
RL-size row ``indoor@100``).
"""

from __future__ import annotations

import contextlib
import os
import time

import numpy as np

from ._blas import single_threaded

__all__ = ["bench_scenario", "bench_command", "floor_time", "vector_bench"]


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.thread_time()
        fn()
        times.append(time.thread_time() - t0)
    return float(np.median(times))


def floor_arrays(n_robots: int, nx: int, ny: int, n_cells: int, n_values: int, n_reduce: int,
                 rng, dtype=np.float64) -> dict:
    """The floor's inputs and preallocated outputs (shapes in the module docstring).

    ``n_reduce`` is the reduction width ``K (V - 1) + 1``.
    """
    inner = n_cells * (n_values - 1) + 1
    states = rng.integers(0, n_values, size=(n_robots, nx, n_cells))
    h = np.empty((n_robots, nx, inner), dtype=dtype)
    hot = states[..., None] == np.arange(1, n_values)
    h[:, :, :-1] = hot.reshape(n_robots, nx, -1)
    h[:, :, -1] = 1.0
    d = -rng.random((n_robots, inner, ny)).astype(dtype)
    y = rng.integers(0, 2, size=(n_robots, ny, n_reduce)).astype(dtype)
    return {
        "h": h, "d": d, "y": y,
        "buffer": np.empty((n_robots, nx, ny), dtype=dtype),
        "reduced": np.empty((n_robots, nx, n_reduce), dtype=dtype),
    }


def floor_kernels(arrays: dict, batch: int | None = None) -> None:
    """Run the floor's kernels once: per robot (``batch=None``) or in chunks of ``batch`` robots."""
    h, d, y, buf, red = (arrays[k] for k in ("h", "d", "y", "buffer", "reduced"))
    n = len(h)
    if batch is None:
        x, r = buf[0], red[0]  # one reused buffer: the cache-friendliest form
        for i in range(n):
            np.matmul(h[i], d[i], out=x)
            np.exp(x, out=x)
            np.matmul(x, y[i], out=r)
        return
    for s in range(0, n, batch):
        sl = slice(s, min(n, s + batch))
        x = buf[sl]
        np.matmul(h[sl], d[sl], out=x)
        np.exp(x, out=x)
        np.matmul(x, y[sl], out=red[sl])


def floor_time(n_robots: int, nx: int, ny: int, n_cells: int, n_values: int, repeats: int, rng,
               n_reduce: int | None = None, dtype=np.float64) -> float:
    """Median seconds of the dense per-robot kernels (module docstring): the faster form."""
    from .information import _chunks

    n_reduce = n_cells * (n_values - 1) + 1 if n_reduce is None else n_reduce
    arrays = floor_arrays(n_robots, nx, ny, n_cells, n_values, n_reduce, rng, dtype)
    chunk = len(range(*next(_chunks(n_robots, nx, ny)).indices(n_robots)))
    best = np.inf
    with single_threaded():
        for batch in (None, chunk) if chunk > 1 else (None,):
            floor_kernels(arrays, batch)
            best = min(best, _median_time(lambda b=batch: floor_kernels(arrays, b), repeats))
    return float(best)


def _reduction_width(env) -> int:
    """``K (V - 1) + 1`` for the largest footprint ``K`` among the live robots right now."""
    sc = env.scenario
    idx = np.flatnonzero(env.active)
    q = env.sensors.accuracy(env.positions[idx], idx)
    k = int((q != 1.0 / sc.n_values).sum(axis=1).max()) if len(idx) else 0
    return k * (sc.n_values - 1) + 1


def bench_scenario(name: str, repeats: int = 5, samples: int | None = None, env_steps: bool = True,
                   overrides: dict | None = None, warmup: int = 3, seed: int = 0,
                   policy_factory=None) -> dict:
    """Time one scenario; returns a dict of seconds and ratios to the floor.

    ``policy_factory`` ``(env, seed=None) -> policy`` drives the warm-up and the timed env steps
    (the command line passes the paper's gradient controller).
    """
    from .env import InfoGatherEnv

    if policy_factory is None:
        raise ValueError("policy_factory: needed to warm up and step the env, e.g. "
                         "baselines.POLICIES['gradient']")

    kw = dict(overrides or {})
    if samples is not None:
        kw.setdefault("n_state_samples", samples)
        kw.setdefault("n_obs_samples", samples)
    env = InfoGatherEnv(scenario=name, max_cycles=10_000, **kw)
    sc = env.scenario
    policy = policy_factory(env, seed=seed)
    obs, _ = env.reset(seed=seed)
    for _ in range(warmup):
        obs, *_ = env.step(policy.actions(obs))

    def inference():
        with single_threaded():
            env._observed_update()
            env._sampled_consensus()

    inference()
    t_inf = _median_time(inference, repeats)
    t_env = float("nan")
    if env_steps:
        state = {"obs": obs}

        def step():
            state["obs"], *_ = env.step(policy.actions(state["obs"]))

        step()
        t_env = _median_time(step, repeats)
    t_floor = floor_time(
        sc.n_robots, sc.n_state_samples, sc.n_obs_samples, sc.n_cells, sc.n_values, repeats,
        np.random.default_rng(seed), n_reduce=_reduction_width(env), dtype=sc.dtype,
    )
    return {
        "scenario": name if samples is None else f"{name}@{samples}",
        "dtype": sc.dtype,
        "n_robots": sc.n_robots,
        "n_cells": sc.n_cells,
        "nx": sc.n_state_samples,
        "ny": sc.n_obs_samples,
        "n_rounds": sc.n_consensus_rounds,
        "floor_s": t_floor,
        "inference_s": t_inf,
        "env_step_s": t_env,
        "inference_ratio": t_inf / t_floor,
        "inference_us_per_robot": 1e6 * t_inf / sc.n_robots,
        "floor_us_per_robot": 1e6 * t_floor / sc.n_robots,
        "env_step_ratio": t_env / t_floor,
    }


def scenario_specs(args) -> list[tuple[str, int | None]]:
    """The single-env rows ``bench`` was asked for: ``[(name, n_x = n_y or None), ...]``.

    ``--scenarios "indoor,swarm100@200"`` (``NAME[@N]``); by default :data:`DEFAULT_SCENARIOS`,
    or none when only ``--num-envs`` rows are asked for.
    """
    num_envs = getattr(args, "num_envs", None)
    text = args.scenarios
    if text is None:  # the single-env table by default, the vector one alone if asked
        text = "" if num_envs else DEFAULT_SCENARIOS
    specs = []
    for spec in (s.strip() for s in text.split(",")):
        if spec:
            try:
                specs.append(_parse_spec(spec, args.samples))
            except ValueError as err:
                raise ValueError(f"--scenarios: {err}") from None
    if not specs and not num_envs:
        raise ValueError(f"--scenarios: give at least one scenario name, got {text!r}")
    return specs


def _vector_actions(venv, rng) -> np.ndarray:
    """Velocity commands for every robot of every world: uniform in [-1, 1]."""
    return rng.uniform(-1.0, 1.0, venv.action_space.shape)


def _parse_spec(spec: str, samples: int | None) -> tuple[str, int | None]:
    name, _, n = spec.partition("@")
    if n:
        try:
            samples = int(n)
        except ValueError:
            raise ValueError(f"{spec!r}: expected NAME or NAME@N_SAMPLES") from None
    if samples is not None and samples < 1:
        raise ValueError(f"{spec!r}: the sample count must be >= 1")
    return name, samples


def vector_bench(num_envs: int, scenario: str = "indoor", samples: int | None = 100, steps: int = 10,
                 repeats: int = 3, overrides: dict | None = None, warmup: int = 2, seed: int = 0) -> dict:
    """Time ``vector_env(num_envs, ...)`` steps and the dense floor per agent, in this run.

    Each step's CPU time (``time.thread_time``, BLAS single-threaded) is measured under random
    actions after ``warmup`` untimed steps; the median step is reported. The floor is
    :func:`floor_time` for all ``num_envs * n_robots`` robots at once (the shapes of the
    world-batched engine), divided per agent.

    Returns
    -------
    dict
        ``num_envs``, ``n_robots``, ``nx``, ``dtype``, ``step_s`` (median seconds per step),
        ``agent_steps_per_s``, ``us_per_agent_step``, ``floor_us_per_agent`` and ``ratio``
        (``us_per_agent_step / floor_us_per_agent``).
    """
    from . import infogather_v0

    if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
        raise ValueError(f"num_envs: must be an integer >= 1, got {num_envs!r}")
    if steps < 1:
        raise ValueError(f"steps: must be >= 1, got {steps}")
    kw = dict(overrides or {})
    if samples is not None:
        kw.setdefault("n_state_samples", samples)
        kw.setdefault("n_obs_samples", samples)
    venv = infogather_v0.vector_env(int(num_envs), scenario=scenario, max_cycles=10**9, **kw)
    sc = venv.scenario
    rng = np.random.default_rng(seed)
    venv.reset(seed=seed)
    for _ in range(warmup):
        venv.step(_vector_actions(venv, rng))
    times = []
    for _ in range(steps):
        actions = _vector_actions(venv, rng)
        t0 = time.thread_time()
        venv.step(actions)
        times.append(time.thread_time() - t0)
    t_step = float(np.median(times))
    st = venv._state
    n_agents = venv.num_envs * sc.n_robots
    flat = np.flatnonzero(st.active.ravel())
    q = venv.config.sensors.accuracy(st.positions.reshape(-1, 2)[flat], flat)
    k = int((q != 1.0 / sc.n_values).sum(axis=1).max()) if len(flat) else 0
    t_floor = floor_time(
        n_agents, sc.n_state_samples, sc.n_obs_samples, sc.n_cells, sc.n_values, repeats,
        np.random.default_rng(seed), n_reduce=k * (sc.n_values - 1) + 1, dtype=sc.dtype,
    )
    us_agent = 1e6 * t_step / n_agents
    floor_agent = 1e6 * t_floor / n_agents
    return {
        "num_envs": venv.num_envs,
        "n_robots": sc.n_robots,
        "nx": sc.n_state_samples,
        "dtype": sc.dtype,
        "step_s": t_step,
        "agent_steps_per_s": n_agents / t_step,
        "us_per_agent_step": us_agent,
        "floor_us_per_agent": floor_agent,
        "ratio": us_agent / floor_agent,
    }


def format_vector_table(scenario: str, rows: list[dict]) -> str:
    """The rows of :func:`vector_bench` as a plain-text table."""
    header = (f"{'vector_env':<16}{'dtype':>8}{'worlds':>7}{'agents':>7}{'n_x=n_y':>9}"
              f"{'step ms':>10}{'agent-steps/s':>15}{'us/agent':>10}{'floor us/a':>11}{'x floor':>9}")
    lines = [header, "-" * len(header)]
    for r in rows:
        lines.append(
            f"{scenario:<16}{r['dtype']:>8}{r['num_envs']:>7}{r['num_envs'] * r['n_robots']:>7}"
            f"{r['nx']:>9}{1e3 * r['step_s']:>10.2f}{r['agent_steps_per_s']:>15,.0f}"
            f"{r['us_per_agent_step']:>10.1f}{r['floor_us_per_agent']:>11.1f}{r['ratio']:>9.2f}"
        )
    with contextlib.suppress(OSError, AttributeError):  # getloadavg is Unix-only
        load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
        lines.append(f"CPU time of one thread, random actions; load average {load}")
    return "\n".join(lines)


def _parse_num_envs(text: str) -> list[int]:
    try:
        counts = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--num-envs: expected comma-separated integers, got {text!r}") from None
    if not counts or min(counts) < 1:
        raise ValueError(f"--num-envs: expected integers >= 1, got {text!r}")
    return counts


def bench_command(args, policy_factory) -> int:
    """CLI entry: ``infogather bench [--scenarios a,b] [--num-envs 1,16] [--peers] [--set F=V]``.

    ``policy_factory`` as in :func:`bench_scenario`.
    """
    from tqdm import tqdm

    from .scenarios import parse_overrides

    overrides = parse_overrides(args.overrides)
    num_envs = getattr(args, "num_envs", None)
    parsed = scenario_specs(args)
    if args.repeats < 1:
        raise ValueError(f"--repeats: must be >= 1, got {args.repeats}")
    counts = _parse_num_envs(num_envs) if num_envs else []
    vector_steps = getattr(args, "vector_steps", 10)
    if vector_steps < 1:
        raise ValueError(f"--vector-steps: must be >= 1, got {vector_steps}")
    vector_spec = getattr(args, "vector_scenario", "indoor@100")
    try:
        vector_name, vector_samples = _parse_spec(vector_spec, args.samples)
    except ValueError as err:
        raise ValueError(f"--vector-scenario: {err}") from None
    if args.peers_seconds is not None and not args.peers_seconds > 0:
        raise ValueError(f"--peers-seconds: must be > 0, got {args.peers_seconds}")
    rows = []
    for name, samples in tqdm(parsed, desc="bench", unit="scenario", disable=not parsed):
        rows.append(bench_scenario(name, args.repeats, samples, args.env_steps, overrides,
                                   policy_factory=policy_factory))
    vector_rows = [
        vector_bench(w, vector_name, vector_samples, vector_steps, args.repeats, overrides)
        for w in tqdm(counts, desc="vector_env", unit="setting", disable=not counts)
    ]
    if rows:
        _print_scenario_table(rows)
    if vector_rows:
        if rows:
            print()
        print(format_vector_table(vector_spec, vector_rows))
    if args.peers:
        from .bench_peers import format_table, peer_rows

        print()
        print(format_table(peer_rows(2.0 if args.peers_seconds is None else args.peers_seconds)))
    return 0


DEFAULT_SCENARIOS = "indoor,outdoor,swarm100,indoor@100"


def _print_scenario_table(rows: list[dict]) -> None:
    header = (
        f"{'scenario':<16}{'dtype':>8}{'n_r':>5}{'n_w':>5}{'n_x=n_y':>9}{'floor ms':>10}"
        f"{'infer ms':>10}{'x floor':>9}{'us/robot':>10}{'floor us/r':>11}{'env ms':>10}{'x floor':>9}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r['scenario']:<16}{r['dtype']:>8}{r['n_robots']:>5}{r['n_cells']:>5}{r['nx']:>9}"
            f"{1e3 * r['floor_s']:>10.2f}{1e3 * r['inference_s']:>10.2f}{r['inference_ratio']:>9.2f}"
            f"{r['inference_us_per_robot']:>10.0f}{r['floor_us_per_robot']:>11.0f}"
            f"{1e3 * r['env_step_s']:>10.2f}{r['env_step_ratio']:>9.2f}"
        )
