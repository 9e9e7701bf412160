"""The benchmark's task suite: fixed scenarios, horizons, sample sizes and held-out seeds.

A task is everything that determines an evaluation except the policy: the Scenario preset and
the fields it overrides (``n_x``, ``n_y``, ``n_pi`` among them, written out even where they equal
the preset's, so a change of preset cannot change a task silently), the episode length, the
robot failures, whether the exact centralized filter is tracked, and the held-out evaluation
seeds. Tasks are versioned like PettingZoo's environments (``indoor_v0``): a change to any of
these bumps the version, and :attr:`Task.digest` (a hash of the definition) is stored with every
result and reference row, so numbers of different definitions are never compared.

Held-out seeds: episode ``e`` of a task resets with ``first_seed + e``; every task's seeds are
``>= HELD_OUT_FIRST_SEED``. Training runs must stay below it: an env reset with seed ``s`` whose
vector env autoresets uses ``s, s + 1, ...`` once each, so a training run of ``N`` episodes with
seed ``s`` uses ``s .. s + N - 1`` (docs/BENCHMARK.md).

The procedurally generated family (``procedural_v0``, ``Scenario.random_partition``): every
episode draws its own cells from its seed, so the held-out seeds are held-out maps; a policy
trained on seeds below ``HELD_OUT_FIRST_SEED`` has never seen one of them.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

__all__ = ["HELD_OUT_FIRST_SEED", "Task", "TASKS", "get_task"]

#: first held-out evaluation seed; training seeds stay below it
HELD_OUT_FIRST_SEED = 1_000_000


@dataclass(frozen=True)
class Task:
    """One benchmark task (see the module docstring).

    Attributes
    ----------
    name : str
        Without the version, e.g. ``"indoor"``.
    version : int
    scenario : str
        A preset of :mod:`infogather_env.scenarios`.
    overrides : tuple of (str, value)
        Scenario fields, including ``n_state_samples``, ``n_obs_samples``, ``n_consensus_rounds``.
    steps : int
        Episode length (``max_cycles``).
    failures : tuple of (str, int)
        ``(agent, step)``: the robot fails at that step (env option ``failures``).
    centralized : bool
        Track the exact centralized filter (the ``centralized_gap_bits`` metric).
    first_seed : int
        Seed of episode 0.
    episodes : int
        Held-out episodes (seeds ``first_seed .. first_seed + episodes - 1``).
    description : str
    """

    name: str
    version: int
    scenario: str
    overrides: tuple
    steps: int
    failures: tuple = ()
    centralized: bool = False
    first_seed: int = HELD_OUT_FIRST_SEED
    episodes: int = 20
    description: str = ""

    @property
    def key(self) -> str:
        """The versioned name, e.g. ``"indoor_v0"``."""
        return f"{self.name}_v{self.version}"

    @property
    def seeds(self) -> list[int]:
        """The held-out evaluation seeds."""
        return list(range(self.first_seed, self.first_seed + self.episodes))

    def definition(self) -> dict:
        """Every field but the description, JSON-ready."""
        d = asdict(self)
        d.pop("description")
        d["overrides"] = {k: v for k, v in self.overrides}
        d["failures"] = {k: v for k, v in self.failures}
        return d

    @property
    def digest(self) -> str:
        """SHA-256 (first 16 hex digits) of :meth:`definition`."""
        text = json.dumps(self.definition(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def env_options(self) -> dict:
        """The keyword arguments of ``infogather_v0.vector_env`` / ``parallel_env`` (scenario too)."""
        opts = {"scenario": self.scenario, "max_cycles": self.steps, **dict(self.overrides)}
        if self.failures:
            opts["failures"] = dict(self.failures)
        if self.centralized:
            opts["centralized_reference"] = True
        return opts


_SAMPLES = (("n_state_samples", 100), ("n_obs_samples", 100))

TASKS: dict[str, Task] = {
    t.key: t
    for t in (
        Task("indoor", 0, "indoor", (*_SAMPLES, ("n_consensus_rounds", 3)), steps=100,
             centralized=True, first_seed=HELD_OUT_FIRST_SEED,
             description="Sec. V-B: 5 robots from the bottom edge over 10 hexagons (Tables I-II)"),
        Task("indoor_failure", 0, "indoor", (*_SAMPLES, ("n_consensus_rounds", 3)), steps=100,
             failures=(("robot_2", 50),), centralized=True, first_seed=HELD_OUT_FIRST_SEED + 10_000,
             description="indoor with robot_2 failing at step 50 (the robustness claim)"),
        Task("outdoor", 0, "outdoor", (*_SAMPLES, ("n_consensus_rounds", 3)), steps=150,
             centralized=True, first_seed=HELD_OUT_FIRST_SEED + 20_000,
             description="Table III: 5 robots over 58 Voronoi cells of a 150 m square"),
        Task("swarm100_staggered", 0, "swarm100_staggered", (*_SAMPLES, ("n_consensus_rounds", 10)),
             steps=200, episodes=10, first_seed=HELD_OUT_FIRST_SEED + 30_000,
             description="Sec. V-D: 100 robots released one per step from one point"),
        Task("swarm100_spread", 0, "swarm100_spread", (*_SAMPLES, ("n_consensus_rounds", 10)),
             steps=200, episodes=10, first_seed=HELD_OUT_FIRST_SEED + 40_000,
             description="100 robots started along the bottom edge"),
        Task("procedural", 0, "outdoor",
             (*_SAMPLES, ("n_consensus_rounds", 3), ("random_partition", True)), steps=150,
             centralized=True, first_seed=HELD_OUT_FIRST_SEED + 50_000,
             description="outdoor's 58 Voronoi cells of the 150 m square drawn anew at every reset "
                         "(geometry, truth, samples; generalisation to unseen maps)"),
    )
}


def get_task(key: str) -> Task:
    """A task by its versioned name (``ValueError`` naming the known ones otherwise)."""
    if key not in TASKS:
        raise ValueError(f"tasks: unknown task {key!r}; choose from {', '.join(TASKS)}")
    return TASKS[key]
