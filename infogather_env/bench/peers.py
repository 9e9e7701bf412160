"""Peer environments timed the same way, for ``infogather bench --peers``.

Three multi-agent environments that RL researchers know, each stepped with random actions on
one thread, so that infogather's agent-steps per second have a familiar scale beside them:

=================  ==========================================  ======  ======  ===========
peer               environment                                 agents  worlds  actions
=================  ==========================================  ======  ======  ===========
``pursuit``        PettingZoo ``sisl.pursuit_vN`` (parallel)   8       1       Discrete(5)
``simple_spread``  MPE2 ``simple_spread_vN`` (parallel, N=3)   3       1       Discrete(5)
``transport``      VMAS ``transport``, CPU, batched            4       32      Box(2)
=================  ==========================================  ======  ======  ===========

``_vN`` is the newest version the installed package ships (the PettingZoo convention: a module per
version, the old ones removed): ``pursuit_v6`` in PettingZoo 1.28, ``simple_spread_v4`` in MPE2
1.2; the row's ``env`` names the one timed. All three use their default arguments.

An **agent-step** is one agent acting once in one world: a parallel step of pursuit is 8
agent-steps, one batched step of VMAS transport over 32 worlds is 32 x 4 = 128. Random actions
are drawn inside the timed loop: ``action_space(agent).sample()`` for the PettingZoo API, and
for VMAS one ``torch.rand`` over ``(n_agents, num_envs, 2)`` scaled to the action box (as a
batched policy would hand them over; VMAS's own ``get_random_actions``, a loop over agents and
action components, would add about 40 % to the step). The resets when episodes end are timed too
(simple_spread every 25 steps, pursuit every 500).

Method. After ``warmup_steps`` untimed steps, the loop runs until ``seconds`` of wall time have
passed or ``max_steps`` steps are done, whichever comes first. The rate is agent-steps divided
by the thread's CPU time (``time.thread_time``), which stays meaningful when other processes share
the cores, as in ``infogather bench``; the wall-clock rate is reported beside it. BLAS is limited
to one thread (threadpoolctl) and so is torch (``torch.set_num_threads(1)``, restored afterwards).

The peers are optional (``pip install "infogather-env[bench]"``); each is imported only inside
its function, and a peer that cannot be imported gives a row whose ``status`` says
``"not installed"`` instead of an error.

>>> from infogather_env.bench.peers import peer_rows, format_table
>>> print(format_table(peer_rows(seconds=1.0)))  # doctest: +SKIP
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import os
import pkgutil
import re
import time
from collections.abc import Callable

from .._blas import single_threaded
from .report import format_table as plain_table
from .timing import load_average

__all__ = [
    "PEERS",
    "newest_module",
    "bench_pursuit",
    "bench_simple_spread",
    "bench_transport",
    "peer_rows",
    "format_table",
    "main",
]


def _check_budget(seconds: float, max_steps: int | None, warmup_steps: int) -> None:
    if not (isinstance(seconds, int | float) and math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be a positive finite number, got {seconds!r}")
    if max_steps is not None and (not isinstance(max_steps, int) or max_steps < 1):
        raise ValueError(f"max_steps must be a positive int or None, got {max_steps!r}")
    if not isinstance(warmup_steps, int) or warmup_steps < 0:
        raise ValueError(f"warmup_steps must be a non-negative int, got {warmup_steps!r}")


def _row(peer: str, env: str, **fields) -> dict:
    row = {
        "peer": peer, "env": env, "version": None, "n_agents": None, "num_envs": None,
        "actions": None, "steps": 0, "agent_steps": 0, "cpu_s": None, "wall_s": None,
        "agent_steps_per_s": None, "us_per_agent_step": None, "wall_agent_steps_per_s": None,
        "status": "ok",
    }
    row.update(fields)
    return row


def _missing(peer: str, env: str, exc: ImportError, package: str) -> dict:
    return _row(peer, env, status=f"not installed ({package}: {exc})")


def newest_module(package: str, stem: str) -> str:
    """Name of the newest versioned module ``package.stem_vN`` (largest ``N``) that is installed.

    Parameters
    ----------
    package : str
        A package holding versioned environment modules, e.g. ``"pettingzoo.sisl"``.
    stem : str
        The environment's name without its version, e.g. ``"pursuit"``.

    Raises
    ------
    ImportError
        If ``package`` cannot be imported or holds no ``stem_v<N>`` module.
    """
    path = importlib.import_module(package).__path__  # lists the modules without importing them
    pattern = re.compile(rf"{re.escape(stem)}_v(\d+)")
    versions = [int(m.group(1)) for info in pkgutil.iter_modules(path)
                if (m := pattern.fullmatch(info.name))]
    if not versions:
        raise ImportError(f"no module {package}.{stem}_v<N>")
    return f"{package}.{stem}_v{max(versions)}"


def _import_newest(package: str, stem: str):
    """``(name, module)`` of :func:`newest_module` (``ImportError`` as it raises)."""
    name = newest_module(package, stem)
    return name, importlib.import_module(name)


def _measure(step: Callable[[], int], seconds: float, max_steps: int | None, warmup_steps: int) -> dict:
    """Time ``step`` (one env step, returning the agent-steps it made) under the given budget."""
    for _ in range(warmup_steps):
        step()
    steps = agent_steps = 0
    wall0, cpu0 = time.perf_counter(), time.thread_time()
    while True:
        agent_steps += step()
        steps += 1
        wall = time.perf_counter() - wall0
        if wall >= seconds or (max_steps is not None and steps >= max_steps):
            break
    cpu = time.thread_time() - cpu0
    # thread_time ticks coarsely on some systems: never divide by a zero CPU time.
    cpu = max(cpu, 1e-9)
    rate = agent_steps / cpu
    return {
        "steps": steps, "agent_steps": agent_steps, "cpu_s": cpu, "wall_s": wall,
        "agent_steps_per_s": rate, "us_per_agent_step": 1e6 / rate,
        "wall_agent_steps_per_s": agent_steps / wall,
    }


def _parallel_stepper(env, seed: int) -> Callable[[], int]:
    """One parallel step of a PettingZoo ParallelEnv with random actions; resets when all are done."""
    env.reset(seed=seed)
    for i, agent in enumerate(env.possible_agents):
        env.action_space(agent).seed(seed + i)

    def step() -> int:
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        env.step(actions)
        if not env.agents:
            env.reset()
        return len(actions)

    return step


def _parallel_row(peer: str, env_name: str, version: str, env, seconds, max_steps, warmup_steps,
                  seed) -> dict:
    """Time a PettingZoo parallel ``env`` under random actions on one thread; its row."""
    try:
        with single_threaded():
            timing = _measure(_parallel_stepper(env, seed), seconds, max_steps, warmup_steps)
    finally:
        env.close()
    agent = env.possible_agents[0]
    return _row(peer, env_name, version=version, n_agents=len(env.possible_agents), num_envs=1,
                actions=str(env.action_space(agent)), **timing)


def bench_pursuit(seconds: float = 2.0, max_steps: int | None = None, warmup_steps: int = 20,
                  seed: int = 0) -> dict:
    """Agent-steps/s of PettingZoo pursuit (the newest ``sisl.pursuit_vN``).

    Parameters
    ----------
    seconds : float
        Wall-clock budget of the timed loop, after the warm-up.
    max_steps : int or None
        Stop after this many parallel steps if the time budget has not run out first.
    warmup_steps : int
        Untimed parallel steps before the timed loop.
    seed : int
        Seed of ``reset`` and of the action spaces.

    Returns
    -------
    dict
        One row (see ``peer_rows``).
    """
    _check_budget(seconds, max_steps, warmup_steps)
    try:
        env_name, module = _import_newest("pettingzoo.sisl", "pursuit")
    except ImportError as exc:
        return _missing("pursuit", "pettingzoo.sisl.pursuit_vN", exc, "pettingzoo")
    import pettingzoo

    return _parallel_row("pursuit", env_name, f"pettingzoo {pettingzoo.__version__}",
                         module.parallel_env(), seconds, max_steps, warmup_steps, seed)


def bench_simple_spread(seconds: float = 2.0, max_steps: int | None = None, warmup_steps: int = 20,
                        seed: int = 0) -> dict:
    """Agent-steps/s of MPE2's newest ``simple_spread_vN`` (parallel API, default N = 3, discrete actions).

    Parameters and return value as in ``bench_pursuit``.
    """
    _check_budget(seconds, max_steps, warmup_steps)
    try:
        env_name, module = _import_newest("mpe2", "simple_spread")
        mpe2 = importlib.import_module("mpe2")
    except ImportError as exc:
        return _missing("simple_spread", "mpe2.simple_spread_vN", exc, "mpe2")
    from importlib.metadata import PackageNotFoundError, version

    try:
        mpe2_version = version("mpe2")
    except PackageNotFoundError:  # pragma: no cover - importable but without metadata
        mpe2_version = getattr(mpe2, "__version__", "?")
    return _parallel_row("simple_spread", env_name, f"mpe2 {mpe2_version}", module.parallel_env(),
                         seconds, max_steps, warmup_steps, seed)


@contextlib.contextmanager
def _torch_single_thread(torch):
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def bench_transport(seconds: float = 2.0, max_steps: int | None = None, warmup_steps: int = 20,
                    seed: int = 0, num_envs: int = 32) -> dict:
    """Agent-steps/s of VMAS ``transport`` with ``num_envs`` batched worlds on the CPU.

    One batched step is ``num_envs * n_agents`` agent-steps. Worlds whose episode is done (the
    package reached its goal) are reset one by one with ``reset_at``, as a trainer would.

    Parameters
    ----------
    num_envs : int
        Worlds stepped together (VMAS's batch dimension).

    Other parameters and the return value as in ``bench_pursuit``.
    """
    _check_budget(seconds, max_steps, warmup_steps)
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
    env_name = "vmas.transport"
    try:
        vmas = importlib.import_module("vmas")
        torch = importlib.import_module("torch")
    except ImportError as exc:
        return _missing("transport", env_name, exc, "vmas")
    import numpy as np

    with _torch_single_thread(torch), single_threaded():
        env = vmas.make_env("transport", num_envs=num_envs, device="cpu", seed=seed)
        env.reset()
        n_agents = env.n_agents
        # uniform actions in each agent's box, drawn in one call: (n_agents, 1, action_size)
        low = torch.as_tensor(np.stack([space.low for space in env.action_space]))[:, None, :]
        high = torch.as_tensor(np.stack([space.high for space in env.action_space]))[:, None, :]
        generator = torch.Generator().manual_seed(seed)

        def step() -> int:
            u = low + (high - low) * torch.rand((n_agents, num_envs, low.shape[-1]), generator=generator)
            _, _, dones, _ = env.step(list(u.unbind(0)))
            for index in torch.nonzero(dones).flatten().tolist():  # rare: the task was solved
                env.reset_at(index)
            return num_envs * n_agents

        timing = _measure(step, seconds, max_steps, warmup_steps)
    return _row("transport", env_name, version=f"vmas {vmas.__version__}", n_agents=n_agents,
                num_envs=num_envs, actions=str(env.action_space[0]), **timing)


PEERS: dict[str, Callable[..., dict]] = {
    "pursuit": bench_pursuit,
    "simple_spread": bench_simple_spread,
    "transport": bench_transport,
}


def peer_rows(seconds: float = 2.0, max_steps: int | None = None, warmup_steps: int = 20) -> list[dict]:
    """Time every peer in ``PEERS``, one after the other, on one thread.

    Parameters
    ----------
    seconds : float
        Wall-clock budget of each peer's timed loop.
    max_steps : int or None
        Optional cap on each peer's timed steps.
    warmup_steps : int
        Untimed steps before each timed loop.

    Returns
    -------
    list of dict
        One row per peer with keys ``peer``, ``env``, ``version``, ``n_agents``, ``num_envs``,
        ``actions``, ``steps``, ``agent_steps``, ``cpu_s``, ``wall_s``, ``agent_steps_per_s``
        (per CPU second of this thread), ``us_per_agent_step``, ``wall_agent_steps_per_s`` and
        ``status`` (``"ok"``, or ``"not installed (...)"`` with the rates ``None``).
    """
    _check_budget(seconds, max_steps, warmup_steps)
    return [bench(seconds=seconds, max_steps=max_steps, warmup_steps=warmup_steps)
            for bench in PEERS.values()]


def format_table(rows: list[dict]) -> str:
    """The rows as a plain-text table, with the load average of the machine when it was made."""
    header = (f"{'peer':<15}{'agents':>7}{'worlds':>7}{'agent-steps/s':>15}{'us/agent-step':>15}"
              f"{'wall a-s/s':>12}  version")
    lines = [
        f"{r['peer']:<15}{'':>7}{'':>7}  {r['status']}" if r["status"] != "ok" else
        f"{r['peer']:<15}{r['n_agents']:>7}{r['num_envs']:>7}{r['agent_steps_per_s']:>15,.0f}"
        f"{r['us_per_agent_step']:>15.1f}{r['wall_agent_steps_per_s']:>12,.0f}  {r['version']}"
        for r in rows
    ]
    load = load_average("rates per CPU second of one thread; ")  # [] where there is none
    return plain_table(header, lines, [f"{line} on {os.cpu_count()} cores" for line in load])


def main(argv: list[str] | None = None) -> int:
    """``python -m infogather_env.bench_peers [--seconds S] [--max-steps N] [--warmup-steps W]``."""
    parser = argparse.ArgumentParser(prog="python -m infogather_env.bench_peers",
                                     description="agent-steps/s of peer environments, one thread")
    parser.add_argument("--seconds", type=float, default=2.0, help="wall-clock budget per peer")
    parser.add_argument("--max-steps", type=int, default=None, help="cap on timed steps per peer")
    parser.add_argument("--warmup-steps", type=int, default=20)
    args = parser.parse_args(argv)
    try:
        rows = peer_rows(args.seconds, args.max_steps, args.warmup_steps)
    except ValueError as exc:
        parser.error(str(exc))
    print(format_table(rows))
    return 0
