"""``infogather bench``: the inference step and the env step against the dense-kernel floor.

For each scenario the benchmark warms an environment up with the gradient controller (so beliefs
are no longer uniform), then times, in the same process and with the same single-threaded BLAS:

* **inference**: one full inference step for every robot -- observed consensus and SIR, then
  the next step's observation samples, sampled consensus, and ``U`` with its gradient
  (``InfoGatherEnv._observed_update`` + ``_sampled_consensus``);
* **env step**: ``env.step`` with ``GradientPolicy`` actions (physics, reward, everything);
* **dense floor**: the dense kernels any implementation of the dense formulation must run for
  these shapes, per robot, each written into a preallocated output (no allocation is timed): the
  ``(n_x x (n_w (V - 1) + 1)) @ ((n_w (V - 1) + 1) x n_y)`` product giving ``log pi`` (eq. 20,
  reduced one-hot), one in-place ``exp`` over ``n_x x n_y``, and the
  ``(n_x x n_y) @ (n_y x (K (V - 1) + 1))`` reduction onto the observations of the ``K``
  footprint cells (``K`` the largest footprint at the timed step) that the gradient (eq. 12)
  needs. It is the faster of a loop over robots on one reused buffer and chunks of robots in
  batched products, in the scenario's compute dtype;
* **compiled floor**: the eq. (20)/(11) arithmetic per robot in the factored form that
  ``information.prepare`` runs first -- group code tables and the ``B'`` rows written out into
  preallocated buffers (:func:`infogather_env.information.factored_chain`) -- over the same
  robots' state samples and weights, with a log belief drawn uniformly in ``[log 0.05, 0]``.

With ``--num-envs 1,16,64,256`` the benchmark also times ``vector_env`` (the world-batched
engine) on one scenario (``--vector-scenario``, default ``indoor@100``): agent-steps per CPU
second and microseconds per agent-step, beside both floors per agent, measured in the same run
over all ``num_envs * n_robots`` robots at once (``vector_bench``). ``--peers`` adds other
environments timed in the same process (``bench_peers``; the ``[bench]`` extra).

With ``--swarm-scaling 100,1000`` it times whole env steps (gradient actions + ``env.step``) of
``swarm100_spread`` grown to each size (``swarm_scaling_bench``): once with the disk radius
scaled so that the mean number of neighbours at the start stays the first size's ("same
density"), once with the preset's 1.5 m ("same radius", the degree grows with ``n_r``), each as
the ratio to the first size and split (cProfile) into consensus, ``information.prepare``, the
reward's utility, sample drawing, SIR and physics.

With ``--contacts [N]`` it times the indoor robots in contact (``contact_bench``): constant
actions drive every robot towards the middle of the bottom wall, so that after the untimed
warm-up steps they press against each other and the wall; the single env and ``vector_env(N)``
(default 64 worlds) are timed over the following steps, in CPU time per agent-step, with the
share of the physics (``BatchedPhysics.step``) in it.

Speed is reported as the ratio to each floor and in microseconds per robot. Times are medians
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

__all__ = ["bench_scenario", "bench_command", "floor_time", "compiled_floor_time", "vector_bench",
           "swarm_scaling_bench", "swarm_scenario", "contact_bench"]

_CHUNK_ELEMENTS = 262_144  # robots per batched chunk * n_x * n_y: the chunk stays in cache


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
    n_reduce = n_cells * (n_values - 1) + 1 if n_reduce is None else n_reduce
    arrays = floor_arrays(n_robots, nx, ny, n_cells, n_values, n_reduce, rng, dtype)
    chunk = min(n_robots, max(1, _CHUNK_ELEMENTS // max(1, nx * ny)))
    best = np.inf
    with single_threaded():
        for batch in (None, chunk) if chunk > 1 else (None,):
            floor_kernels(arrays, batch)
            best = min(best, _median_time(lambda b=batch: floor_kernels(arrays, b), repeats))
    return float(best)


def compiled_floor_time(states: np.ndarray, log_weights: np.ndarray, n_values: int, ny: int,
                        repeats: int, rng, dtype=np.float64) -> float:
    """Median seconds of :func:`information.factored_chain` over these robots (the compiled floor).

    Parameters
    ----------
    states : (n_robots, n_x, n_w) int8
        The robots' state samples.
    log_weights : (n_robots, n_x)
    ny : int
        ``n_y``.
    rng : numpy.random.Generator
        Draws the log belief ``(n_robots, n_w V, n_y)``, uniform in ``[log 0.05, 0]``.
    """
    from .information import factored_chain

    n, nx, nw = states.shape
    log_belief = np.log(rng.uniform(0.05, 1.0, size=(n, nw * n_values, ny)))
    beta = np.ones(n)
    out = np.empty((n, nx, ny), dtype=dtype)
    row_scale = np.empty((n, nx))

    def chain():
        factored_chain(states, log_weights, log_belief, beta, n_values, out, row_scale)

    chain()  # compiled (or loaded from the cache) before timing
    return _median_time(chain, repeats)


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
    t_compiled = compiled_floor_time(env.states, env.log_weights, sc.n_values, sc.n_obs_samples,
                                     repeats, np.random.default_rng(seed), dtype=sc.dtype)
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
        "compiled_floor_s": t_compiled,
        "inference_compiled_ratio": t_inf / t_compiled,
        "env_step_compiled_ratio": t_env / t_compiled,
    }


def scenario_specs(args) -> list[tuple[str, int | None]]:
    """The single-env rows ``bench`` was asked for: ``[(name, n_x = n_y or None), ...]``.

    ``--scenarios "indoor,swarm100@200"`` (``NAME[@N]``); by default :data:`DEFAULT_SCENARIOS`,
    or none when only ``--num-envs`` or ``--swarm-scaling`` rows are asked for.
    """
    others = (getattr(args, "num_envs", None) or getattr(args, "swarm_scaling", None)
              or getattr(args, "contacts", None))
    text = args.scenarios
    if text is None:  # the single-env table by default, the other tables alone if asked
        text = "" if others else DEFAULT_SCENARIOS
    specs = []
    for spec in (s.strip() for s in text.split(",")):
        if spec:
            try:
                specs.append(_parse_spec(spec, args.samples))
            except ValueError as err:
                raise ValueError(f"--scenarios: {err}") from None
    if not specs and not others:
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
    """Time ``vector_env(num_envs, ...)`` steps and both floors per agent, in this run.

    Each step's CPU time (``time.thread_time``, BLAS single-threaded) is measured under random
    actions after ``warmup`` untimed steps; the median step is reported. The dense floor is
    :func:`floor_time` for all ``num_envs * n_robots`` robots at once (the shapes of the
    world-batched engine), the compiled floor :func:`compiled_floor_time` over the same robots'
    samples after the last step, each divided per agent.

    Returns
    -------
    dict
        ``num_envs``, ``n_robots``, ``nx``, ``dtype``, ``step_s`` (median seconds per step),
        ``agent_steps_per_s``, ``us_per_agent_step``, ``floor_us_per_agent`` (dense) and ``ratio``
        (``us_per_agent_step / floor_us_per_agent``), ``compiled_floor_us_per_agent`` and
        ``compiled_ratio`` (``us_per_agent_step / compiled_floor_us_per_agent``).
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
    nx, nw = sc.n_state_samples, sc.n_cells
    with single_threaded():
        t_compiled = compiled_floor_time(
            st.states.reshape(n_agents, nx, nw), st.log_weights.reshape(n_agents, nx), sc.n_values,
            sc.n_obs_samples, repeats, np.random.default_rng(seed), dtype=sc.dtype,
        )
    us_agent = 1e6 * t_step / n_agents
    floor_agent = 1e6 * t_floor / n_agents
    compiled_agent = 1e6 * t_compiled / n_agents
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
        "compiled_floor_us_per_agent": compiled_agent,
        "compiled_ratio": us_agent / compiled_agent,
    }


def format_vector_table(scenario: str, rows: list[dict]) -> str:
    """The rows of :func:`vector_bench` as a plain-text table."""
    header = (f"{'vector_env':<16}{'dtype':>8}{'worlds':>7}{'agents':>7}{'n_x=n_y':>9}"
              f"{'step ms':>10}{'agent-steps/s':>15}{'us/agent':>10}{'dense us/a':>11}{'x dense':>9}"
              f"{'comp us/a':>10}{'x comp':>8}")
    lines = [header, "-" * len(header)]
    for r in rows:
        lines.append(
            f"{scenario:<16}{r['dtype']:>8}{r['num_envs']:>7}{r['num_envs'] * r['n_robots']:>7}"
            f"{r['nx']:>9}{1e3 * r['step_s']:>10.2f}{r['agent_steps_per_s']:>15,.0f}"
            f"{r['us_per_agent_step']:>10.1f}{r['floor_us_per_agent']:>11.1f}{r['ratio']:>9.2f}"
            f"{r['compiled_floor_us_per_agent']:>10.1f}{r['compiled_ratio']:>8.2f}"
        )
    lines.append(_FLOORS_NOTE)
    with contextlib.suppress(OSError, AttributeError):  # getloadavg is Unix-only
        load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
        lines.append(f"CPU time of one thread, random actions; load average {load}")
    return "\n".join(lines)


def _parse_int_list(text: str, flag: str, minimum: int, what: str) -> list[int]:
    """``"1,16,64"`` -> ``[1, 16, 64]``, each ``>= minimum``; else a ValueError naming ``flag``."""
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{flag}: expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < minimum:
        raise ValueError(f"{flag}: expected {what} >= {minimum}, got {text!r}")
    return values


def bench_command(args, policy_factory) -> int:
    """CLI entry: ``infogather bench [--scenarios a,b] [--num-envs 1,16] [--swarm-scaling N,N]``.

    Also ``[--contacts [N]] [--peers] [--set F=V]``.

    ``policy_factory`` as in :func:`bench_scenario`.
    """
    from tqdm import tqdm

    from .scenarios import parse_overrides

    overrides = parse_overrides(args.overrides)
    num_envs = getattr(args, "num_envs", None)
    parsed = scenario_specs(args)
    if args.repeats < 1:
        raise ValueError(f"--repeats: must be >= 1, got {args.repeats}")
    counts = _parse_int_list(num_envs, "--num-envs", 1, "integers") if num_envs else []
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
    swarm = getattr(args, "swarm_scaling", None)
    sizes = _parse_int_list(swarm, "--swarm-scaling", 2, "swarm sizes") if swarm else []
    swarm_steps = getattr(args, "swarm_steps", 5)
    if swarm_steps < 1:
        raise ValueError(f"--swarm-steps: must be >= 1, got {swarm_steps}")
    contacts = getattr(args, "contacts", None)
    if contacts is not None and (isinstance(contacts, bool) or contacts < 1):
        raise ValueError(f"--contacts: the number of worlds must be >= 1, got {contacts}")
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
    if sizes:
        swarm_rows = [
            row
            for same_density in tqdm((True, False), desc="swarm scaling", unit="variant")
            for row in swarm_scaling_bench(sizes, args.samples or 100, swarm_steps, same_density,
                                           overrides=overrides, policy_factory=policy_factory)
        ]
        if rows or vector_rows:
            print()
        print(format_swarm_table(swarm_rows))
    if contacts is not None:
        if rows or vector_rows or sizes:
            print()
        print(format_contact_table(contact_bench(contacts, args.samples or 100, overrides=overrides)))
    if args.peers:
        from .bench_peers import format_table, peer_rows

        print()
        print(format_table(peer_rows(2.0 if args.peers_seconds is None else args.peers_seconds)))
    return 0


DEFAULT_SCENARIOS = "indoor,outdoor,swarm100,indoor@100"


_FLOORS_NOTE = ("dense: the dense floor (one-hot product, exp, footprint reduction); comp: the "
                "compiled floor (information.factored_chain over the same robots)")


def _print_scenario_table(rows: list[dict]) -> None:
    header = (
        f"{'scenario':<16}{'dtype':>8}{'n_r':>5}{'n_w':>5}{'n_x=n_y':>9}{'dense ms':>10}{'comp ms':>9}"
        f"{'infer ms':>10}{'x dense':>9}{'x comp':>8}{'us/robot':>10}{'dense us/r':>11}{'env ms':>10}"
        f"{'x dense':>9}{'x comp':>8}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r['scenario']:<16}{r['dtype']:>8}{r['n_robots']:>5}{r['n_cells']:>5}{r['nx']:>9}"
            f"{1e3 * r['floor_s']:>10.2f}{1e3 * r['compiled_floor_s']:>9.2f}"
            f"{1e3 * r['inference_s']:>10.2f}{r['inference_ratio']:>9.2f}"
            f"{r['inference_compiled_ratio']:>8.2f}"
            f"{r['inference_us_per_robot']:>10.0f}{r['floor_us_per_robot']:>11.0f}"
            f"{1e3 * r['env_step_s']:>10.2f}{r['env_step_ratio']:>9.2f}{r['env_step_compiled_ratio']:>8.2f}"
        )
    print(_FLOORS_NOTE)


# --------------------------------------------------------------------------- swarm scaling
#: the step's parts in the ``--swarm-scaling`` split: name -> ((module file, function), ...);
#: each function's cumulative CPU time under cProfile, summed (none calls another)
SPLIT_PARTS = {
    "consensus": tuple(("consensus.py", f) for f in (
        "disk_graphs", "block_adjacency", "world_weights", "apply_world_weights", "sparse_weights",
        "apply_sparse_weights")),
    "prepare": (("information.py", "prepare"),),
    "reward": (("information.py", "evaluate"),),
    "samples": (("belief.py", "observation_samples"), ("sensors.py", "read")),
    "sir": (("belief.py", "observed_sir_update"),),
    "physics": (("physics.py", "step"),),
}


def _start_distances2(sc) -> np.ndarray:
    """Squared distances of every pair ``i < j`` at the start, computed as ``disk_graph`` does."""
    from .scenarios import start_positions

    p = start_positions(sc)
    i, j = np.triu_indices(len(p), 1)
    dx, dy = p[i, 0] - p[j, 0], p[i, 1] - p[j, 1]
    return dx * dx + dy * dy


def start_mean_degree(sc) -> float:
    """Mean number of disk-graph neighbours (``comm_radius``) at the scenario's start positions."""
    from .consensus import disk_graph
    from .scenarios import start_positions

    return float(disk_graph(start_positions(sc), sc.comm_radius).sum(axis=1).mean())


def density_comm_radius(sc, target_degree: float) -> float:
    """The ``comm_radius`` whose mean start degree in ``sc`` is nearest ``target_degree``.

    The mean degree ``2 K(r) / n_r`` (``K(r)`` pairs within ``r``) is a step function of the
    radius; the radius returned lies in the middle of the gap between the sorted pair distances
    where the nearest step is reached, so float rounding cannot move a pair across it.
    """
    n = sc.n_robots
    d2 = np.sort(_start_distances2(sc))
    d = np.sqrt(d2)
    # cuts between distances that differ by more than rounding: below cut k lie k + 1 pairs
    cut = np.flatnonzero(np.diff(d) > 1e-9 * np.maximum(d[1:], 1e-300))
    if len(cut) == 0:  # all pairs at one distance: everyone is linked or no one is
        return float(2.0 * d[-1] if target_degree >= (n - 1) / 2 else 0.5 * d[0])
    degree = np.r_[0.0, 2.0 * (cut + 1) / n, n - 1.0]  # at radii below d[0], in each gap, above all
    radius = np.r_[0.5 * d[0], 0.5 * (d[cut] + d[cut + 1]), 2.0 * d[-1]]
    return float(radius[np.argmin(np.abs(degree - target_degree))])


def swarm_scenario(n_robots: int, same_density: bool = True, reference=None, samples: int = 100,
                   overrides: dict | None = None, base: str = "swarm100_spread"):
    """``base`` (with ``overrides``) grown to ``n_robots``, for the swarm scaling rows.

    Each robot's sensor is drawn, as the preset's are (``scenarios._swarm``, generator seed 100),
    uniformly from the preset's distinct ``(sensor_radius, max_accuracy)`` pairs; a swarm of the
    preset's size is the preset itself. With ``same_density`` the ``comm_radius`` is chosen so
    that the mean number of disk-graph neighbours at the start is the nearest to that of the
    ``reference`` scenario (default: the preset); otherwise the preset's radius is kept.
    """
    from .scenarios import get

    kw = dict(overrides or {})
    kw.update(n_state_samples=samples, n_obs_samples=samples)
    sc = get(base, **kw)
    reference = sc if reference is None else reference
    if n_robots != sc.n_robots:
        pairs = sorted(set(zip(sc.sensor_radii, sc.max_accuracy)))
        pick = np.random.default_rng(100).integers(0, len(pairs), size=n_robots)
        sc = sc.replace(n_robots=n_robots, sensor_radii=tuple(pairs[k][0] for k in pick),
                        max_accuracy=tuple(pairs[k][1] for k in pick))
    if same_density and n_robots != reference.n_robots:
        sc = sc.replace(comm_radius=density_comm_radius(sc, start_mean_degree(reference)))
    return sc


def _split(stats, total: float) -> dict:
    """Seconds per part of :data:`SPLIT_PARTS` from ``pstats`` data, and ``other``."""
    cum: dict = {}
    for (filename, _, func), (_, _, _, ct, _) in stats.stats.items():
        key = (os.path.basename(filename), func)
        cum[key] = cum.get(key, 0.0) + ct
    out = {part: sum(cum.get(f, 0.0) for f in funcs) for part, funcs in SPLIT_PARTS.items()}
    out["other"] = total - sum(out.values())
    return out


def swarm_scaling_bench(sizes, samples: int = 100, steps: int = 5, same_density: bool = True,
                        warmup: int = 3, seed: int = 0, profile_steps: int = 2,
                        overrides: dict | None = None, policy_factory=None) -> list[dict]:
    """Whole ``InfoGatherEnv.step`` of ``swarm100_spread``-like swarms of several sizes.

    Every size's env is built from :func:`swarm_scenario` (the first size is the reference of
    the density and of the ratios), reset with ``seed`` and stepped ``warmup`` times under the
    policy; then ``steps`` timed rounds step every env once in turn (interleaved, so a change of
    the machine's load reaches all sizes alike). A step is the policy's actions plus
    ``env.step``, timed as the thread's CPU time with single-threaded BLAS; the median is
    reported. ``profile_steps`` further steps under cProfile (thread CPU time) give the split
    into :data:`SPLIT_PARTS` (cProfile's overhead inflates Python-heavy parts).

    Parameters
    ----------
    sizes : sequence of int
        Swarm sizes ``n_r`` (each >= 2); ``sizes[0]`` is the reference.
    samples : int
        ``n_x = n_y``.
    steps : int
        Timed steps per size.
    same_density : bool
        Scale ``comm_radius`` to the reference's mean start degree, or keep the preset's.
    policy_factory : callable
        ``(env, seed=None) -> policy`` (the command line passes the gradient controller).

    Returns
    -------
    list of dict
        One per size: ``n_robots``, ``same_density``, ``comm_radius``, ``start_degree`` (mean
        disk-graph degree at the start), ``timed_degree`` and ``components`` (of the disk graph
        at the last timed step), ``consensus_form`` (``"sparse"``/``"dense"``: which form of
        ``consensus`` ran), ``nx``, ``step_s`` (median seconds), ``ratio`` (``step_s`` over the
        reference's), ``split_s`` (seconds per part, per step) and ``profile_s`` (profiled
        seconds per step).
    """
    import cProfile
    import pstats

    from scipy.sparse.csgraph import connected_components

    from .env import InfoGatherEnv

    if policy_factory is None:
        raise ValueError("policy_factory: needed to step the envs, e.g. baselines.POLICIES['gradient']")
    sizes = [int(n) for n in sizes]
    if not sizes or min(sizes) < 2:
        raise ValueError(f"sizes: need swarm sizes >= 2, got {sizes}")
    if steps < 1:
        raise ValueError(f"steps: must be >= 1, got {steps}")
    reference = swarm_scenario(sizes[0], False, samples=samples, overrides=overrides)
    runs = []
    for n in sizes:
        sc = swarm_scenario(n, same_density, reference, samples, overrides)
        env = InfoGatherEnv(scenario=sc, max_cycles=10**9)
        policy = policy_factory(env, seed=seed)
        obs, _ = env.reset(seed=seed)
        for _ in range(warmup):
            obs, *_ = env.step(policy.actions(obs))
        runs.append({"sc": sc, "env": env, "policy": policy, "obs": obs, "times": []})

    def step(run):
        run["obs"], *_ = run["env"].step(run["policy"].actions(run["obs"]))

    for _ in range(steps):
        for run in runs:
            with single_threaded():
                t0 = time.thread_time()
                step(run)
                run["times"].append(time.thread_time() - t0)
    rows = []
    for run in runs:
        sc, env = run["sc"], run["env"]
        live = np.flatnonzero(env.active)
        adj = env.adjacency[np.ix_(live, live)]
        timed_degree = float(adj.sum(axis=1).mean()) if len(live) else 0.0
        components = connected_components(adj, directed=False)[0] if len(live) else 0
        profile = cProfile.Profile(time.thread_time)
        with single_threaded():
            profile.enable()
            for _ in range(profile_steps):
                step(run)
            profile.disable()
        stats = pstats.Stats(profile)
        per_step = max(1, profile_steps)
        split = {k: v / per_step for k, v in _split(stats, stats.total_tt).items()}
        called = {func for (_, _, func) in stats.stats}
        # the engine's dense form is world_weights (compiled, over worlds), its sparse one the
        # per-component path
        forms = [f for f, fn in (("sparse", "_sparse_weights"), ("dense", "world_weights"))
                 if fn in called]
        rows.append({
            "n_robots": sc.n_robots,
            "same_density": bool(same_density),
            "comm_radius": sc.comm_radius,
            "start_degree": start_mean_degree(sc),
            "timed_degree": timed_degree,
            "components": int(components),
            "consensus_form": "+".join(forms) or "none",
            "nx": sc.n_state_samples,
            "step_s": float(np.median(run["times"])),
            "split_s": split,
            "profile_s": stats.total_tt / per_step,
        })
    for r in rows:
        r["ratio"] = r["step_s"] / rows[0]["step_s"]
    return rows


def format_swarm_table(rows: list[dict]) -> str:
    """The rows of :func:`swarm_scaling_bench` (one or more variants) as a plain-text table."""
    parts = list(SPLIT_PARTS) + ["other"]
    header = (f"{'swarm':<14}{'n_r':>6}{'comm m':>8}{'deg0':>7}{'deg':>7}{'comps':>6}{'form':>7}"
              f"{'step ms':>10}{'x ref':>7}  " + " ".join(f"{p[:9]:>9}" for p in parts))
    lines = [header, "-" * len(header)]
    for r in rows:
        variant = "same density" if r["same_density"] else "same radius"
        prof = r["profile_s"] or 1.0
        lines.append(
            f"{variant:<14}{r['n_robots']:>6}{r['comm_radius']:>8.4f}{r['start_degree']:>7.2f}"
            f"{r['timed_degree']:>7.2f}{r['components']:>6}{r['consensus_form']:>7}"
            f"{1e3 * r['step_s']:>10.1f}{r['ratio']:>7.2f}  "
            + " ".join(f"{100 * r['split_s'][p] / prof:>8.0f}%" for p in parts)
        )
    lines.append("step: gradient actions + env.step, median CPU time of one thread; x ref: over the "
                 "first size; deg0/deg: mean disk-graph degree at the start / at the last timed "
                 "step; split: share of the profiled step (cProfile)")
    with contextlib.suppress(OSError, AttributeError):
        lines.append("load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    return "\n".join(lines)


# --------------------------------------------------------------------------- robots in contact
def contact_actions(positions, bounds) -> np.ndarray:
    """Constant actions towards the middle of the arena's bottom wall, largest component 1.

    Parameters
    ----------
    positions : (..., n_robots, 2) float64
    bounds : ((x_min, y_min), (x_max, y_max))

    Returns
    -------
    actions : (..., n_robots, 2) float64
        In ``[-1, 1]``: fractions of ``max_speed``.
    """
    (x_min, y_min), (x_max, _) = bounds
    towards = np.array([0.5 * (x_min + x_max), y_min]) - positions
    return towards / np.maximum(np.abs(towards).max(axis=-1, keepdims=True), 1e-12)


def _timed_contact_steps(step, physics, positions, radius, warmup, steps) -> dict:
    """Run ``warmup`` untimed and ``steps`` timed calls of ``step()``; the physics timed apart."""
    spent = [0.0]
    original = physics.step

    def timed(*args, **kwargs):
        t0 = time.thread_time()
        try:
            return original(*args, **kwargs)
        finally:
            spent[0] += time.thread_time() - t0

    for _ in range(warmup):
        step()
    touching, total = 0, 0.0
    physics.step = timed  # this instance only, removed below
    try:
        for _ in range(steps):
            t0 = time.thread_time()
            step()
            total += time.thread_time() - t0
            p = positions()  # (W, n, 2): two robots within 1 % of the radius are touching
            d = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1)
            d[:, np.eye(p.shape[1], dtype=bool)] = np.inf
            touching += int((d.min(axis=(1, 2)) <= radius * 1.01).sum())
    finally:
        del physics.step
    return {"total_s": total, "physics_s": spent[0], "touching": touching}


def contact_bench(num_envs: int = 64, samples: int = 100, steps: int = 20, warmup: int = 10,
                  overrides: dict | None = None, seed: int = 0, scenario: str = "indoor") -> list[dict]:
    """Time the single env and ``vector_env(num_envs)`` with the robots driven into contact.

    Every robot gets the constant action of :func:`contact_actions` (computed at the reset);
    after ``warmup`` untimed steps, ``steps`` steps are timed in thread CPU time, the physics
    (``BatchedPhysics.step``) apart, with BLAS single-threaded.

    Returns
    -------
    list of dict
        One row for the single env, one for ``vector_env``: ``setting``, ``num_envs``,
        ``n_robots``, ``nx``, ``us_per_agent_step``, ``agent_steps_per_s``, ``physics_share``
        (of the timed CPU time) and ``touching`` (share of the timed world-steps that ended with
        two robots within 1 % of the safety radius).
    """
    from . import infogather_v0

    if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
        raise ValueError(f"num_envs: must be an integer >= 1, got {num_envs!r}")
    if steps < 1 or warmup < 0:
        raise ValueError(f"steps, warmup: need steps >= 1 and warmup >= 0, got {steps}, {warmup}")
    kw = {**(overrides or {}), "n_state_samples": samples, "n_obs_samples": samples}
    env = infogather_v0.parallel_env(scenario=scenario, max_cycles=10**9, **kw)
    env.reset(seed=seed)
    action = contact_actions(env.positions, env.scenario.bounds)
    actions = {agent: action[env._index[agent]] for agent in env.agents}
    venv = infogather_v0.vector_env(int(num_envs), scenario=scenario, max_cycles=10**9, **kw)
    venv.reset(seed=seed)
    vector_actions = contact_actions(venv._state.positions, venv.scenario.bounds)
    sc = env.scenario
    runs = [("single env", 1, lambda: env.step(actions), env.physics, lambda: env.positions[None]),
            ("vector_env", venv.num_envs, lambda: venv.step(vector_actions), venv._state.physics,
             lambda: venv._state.positions)]
    rows = []
    with single_threaded():
        for setting, worlds, step, physics, positions in runs:
            t = _timed_contact_steps(step, physics, positions, sc.safety_radius, warmup, steps)
            agent_steps = steps * worlds * sc.n_robots
            rows.append({
                "setting": setting, "num_envs": worlds, "n_robots": sc.n_robots,
                "nx": sc.n_state_samples,
                "us_per_agent_step": 1e6 * t["total_s"] / agent_steps,
                "agent_steps_per_s": agent_steps / t["total_s"],
                "physics_share": t["physics_s"] / t["total_s"],
                "touching": t["touching"] / (steps * worlds),
            })
    return rows


def format_contact_table(rows: list[dict]) -> str:
    """The rows of :func:`contact_bench` as a plain-text table."""
    header = (f"{'robots in contact':<18}{'worlds':>7}{'agents':>7}{'n_x=n_y':>9}{'us/agent':>10}"
              f"{'agent-steps/s':>15}{'physics':>9}{'touching':>10}")
    lines = [header, "-" * len(header)]
    for r in rows:
        lines.append(
            f"{r['setting']:<18}{r['num_envs']:>7}{r['num_envs'] * r['n_robots']:>7}{r['nx']:>9}"
            f"{r['us_per_agent_step']:>10.1f}{r['agent_steps_per_s']:>15,.0f}"
            f"{100 * r['physics_share']:>8.0f}%{100 * r['touching']:>9.0f}%"
        )
    lines.append("constant actions into the bottom wall and each other; CPU time of one thread; "
                 "physics: share of BatchedPhysics.step; touching: timed world-steps ending in contact")
    with contextlib.suppress(OSError, AttributeError):
        lines.append("load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    return "\n".join(lines)
