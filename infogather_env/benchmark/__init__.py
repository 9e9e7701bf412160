"""A benchmark to cite: a versioned task suite, held-out seeds, metrics in bits with intervals.

``TASKS`` maps versioned names (``"indoor_v0"``, ...) to :class:`Task` definitions;
``run(policy, tasks=None, episodes=None, seed=None)`` scores a policy on them through the vector
engine (every task's episodes as one batch of worlds), paired with the paper's gradient controller
on the same seeds; ``infogather benchmark`` is its command line. The protocol and the reference
rows are in docs/BENCHMARK.md.

>>> from infogather_env import benchmark
>>> results = benchmark.run("lawnmower", tasks=["indoor_v0"])          # doctest: +SKIP
>>> results["tasks"]["indoor_v0"]["vs_gradient"]["final_entropy_bits"]  # doctest: +SKIP
"""

from .metrics import METRICS, EpisodeBatch, episode_metrics
from .report import REFERENCE_FILE, format_table, plot_results, reference_rows, write_reference
from .runner import rollout, run, run_many
from .tasks import HELD_OUT_FIRST_SEED, TASKS, Task, get_task

__all__ = [
    "TASKS",
    "Task",
    "HELD_OUT_FIRST_SEED",
    "METRICS",
    "EpisodeBatch",
    "episode_metrics",
    "get_task",
    "rollout",
    "run",
    "run_many",
    "REFERENCE_FILE",
    "reference_rows",
    "write_reference",
    "format_table",
    "plot_results",
]
