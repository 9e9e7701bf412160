"""``infogather bench``: the package's speed beside two floors and beside peer environments.

Every table is measured in one process, in the CPU time of the calling thread
(``time.thread_time``, BLAS single-threaded), which stays meaningful when other processes
share the cores (cache contention still shows); times are medians over repeats. Speed is
reported as the ratio to each floor and in microseconds per robot or per agent-step.

=================  ====================================================================
module             job
=================  ====================================================================
``floors``         the dense floor and the compiled floor (``information.factored_chain``)
``single``         the single-env rows: inference and whole env step of each scenario
``vector``         the ``--num-envs`` rows (``vector_env``), and ``python -m
                   infogather_env.bench_vector``: vector vs single env, per-part breakdown
``swarm``          the ``--swarm-scaling`` rows: growing swarms, same density and same radius
``contacts``       the ``--contacts`` rows: robots pressed together, the physics' share
``peers``          ``--peers``: PettingZoo pursuit, MPE2 simple_spread, VMAS transport
``timing``         thread CPU time, and the split of a step into its parts by a profiler
                   hook (cProfile; no function of the package is replaced or wrapped)
``report``         the plain-text tables
``command``        the flags, checked before any row runs, and the order of the tables
=================  ====================================================================

Rows (``infogather bench --help`` lists the flags):

* ``--scenarios a,b@N`` (default ``indoor,outdoor,swarm100,indoor@100``; ``name@N`` for
  ``n_x = n_y = N``): per scenario, the inference part of a step and a whole env step under
  the gradient controller, each over the dense and the compiled floor (:mod:`.single`);
* ``--num-envs 1,16,64,256`` on ``--vector-scenario`` (default ``indoor@100``): agent-steps
  per CPU second of ``vector_env`` and both floors per agent, over all ``num_envs * n_robots``
  robots at once (:mod:`.vector`);
* ``--swarm-scaling 100,1000``: whole steps of ``swarm100_spread`` grown to each size, as the
  ratio to the first size and split into consensus, ``information.prepare``, the reward's
  utility, sample drawing, SIR and physics (:mod:`.swarm`);
* ``--contacts [N]``: the indoor robots driven into each other and the wall, the single env and
  ``vector_env(N)`` (default 64 worlds), with the physics' share (:mod:`.contacts`);
* ``--peers``: the peer environments timed the same way, after the package's rows in the same
  run (:mod:`.peers`, the ``[bench]`` extra).
"""

from __future__ import annotations

from .command import DEFAULT_SCENARIOS, bench_command, parse_int_list, parse_spec, scenario_specs
from .contacts import contact_actions, contact_bench
from .floors import compiled_floor_time, floor_arrays, floor_kernels, floor_time, reduction_width
from .report import (
    FLOORS_NOTE,
    format_contact_table,
    format_scenario_table,
    format_swarm_table,
    format_vector_table,
)
from .single import bench_scenario
from .swarm import density_comm_radius, start_mean_degree, swarm_scaling_bench, swarm_scenario
from .timing import INFERENCE_PARTS, SPLIT_PARTS
from .vector import breakdown, single_rate, vector_bench, vector_rate

__all__ = [
    "bench_command", "bench_scenario", "vector_bench", "swarm_scaling_bench", "contact_bench",
    "floor_time", "compiled_floor_time", "floor_arrays", "floor_kernels", "reduction_width",
    "swarm_scenario", "start_mean_degree", "density_comm_radius", "contact_actions",
    "vector_rate", "single_rate", "breakdown", "scenario_specs", "parse_spec", "parse_int_list",
    "DEFAULT_SCENARIOS", "SPLIT_PARTS", "INFERENCE_PARTS", "FLOORS_NOTE", "format_scenario_table",
    "format_vector_table", "format_swarm_table", "format_contact_table",
]
