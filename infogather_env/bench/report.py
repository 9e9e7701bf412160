"""The plain-text tables ``infogather bench`` prints, one per kind of row."""

from __future__ import annotations

from .timing import SPLIT_PARTS, load_average

__all__ = ["FLOORS_NOTE", "format_table", "format_scenario_table", "format_vector_table",
           "format_swarm_table", "format_contact_table"]

FLOORS_NOTE = ("dense: the dense floor (one-hot product, exp, footprint reduction); comp: the "
               "compiled floor (information.factored_chain over the same robots)")


def format_table(header: str, lines: list[str], notes: list[str], load_prefix: str | None = None) -> str:
    """``header``, a rule, the ``lines``, the ``notes``, then the load average line.

    Parameters
    ----------
    header : str
        The column names.
    lines : list of str
        One formatted row each.
    notes : list of str
        Lines below the rows.
    load_prefix : str, optional
        Text before ``"load average a, b, c"`` on the last line; None leaves the line out.
    """
    out = [header, "-" * len(header), *lines, *notes]
    if load_prefix is not None:
        out += load_average(load_prefix)
    return "\n".join(out)


def format_scenario_table(rows: list[dict]) -> str:
    """The rows of :func:`~infogather_env.bench.single.bench_scenario` as a plain-text table."""
    header = (
        f"{'scenario':<16}{'dtype':>8}{'n_r':>5}{'n_w':>5}{'n_x=n_y':>9}{'dense ms':>10}{'comp ms':>9}"
        f"{'infer ms':>10}{'x dense':>9}{'x comp':>8}{'us/robot':>10}{'dense us/r':>11}{'env ms':>10}"
        f"{'x dense':>9}{'x comp':>8}"
    )
    lines = [
        f"{r['scenario']:<16}{r['dtype']:>8}{r['n_robots']:>5}{r['n_cells']:>5}{r['nx']:>9}"
        f"{1e3 * r['floor_s']:>10.2f}{1e3 * r['compiled_floor_s']:>9.2f}"
        f"{1e3 * r['inference_s']:>10.2f}{r['inference_ratio']:>9.2f}"
        f"{r['inference_compiled_ratio']:>8.2f}"
        f"{r['inference_us_per_robot']:>10.0f}{r['floor_us_per_robot']:>11.0f}"
        f"{1e3 * r['env_step_s']:>10.2f}{r['env_step_ratio']:>9.2f}{r['env_step_compiled_ratio']:>8.2f}"
        for r in rows
    ]
    return format_table(header, lines, [
        FLOORS_NOTE, "infer: the inference parts of a profiled env step (consensus, samples, SIR, "
        "prepare; the profiler's per-call cost included); env: a whole env step, unprofiled"])


def format_vector_table(scenario: str, rows: list[dict]) -> str:
    """The rows of :func:`~infogather_env.bench.vector.vector_bench` as a plain-text table."""
    header = (f"{'vector_env':<16}{'dtype':>8}{'worlds':>7}{'agents':>7}{'n_x=n_y':>9}"
              f"{'step ms':>10}{'agent-steps/s':>15}{'us/agent':>10}{'dense us/a':>11}{'x dense':>9}"
              f"{'comp us/a':>10}{'x comp':>8}")
    lines = [
        f"{scenario:<16}{r['dtype']:>8}{r['num_envs']:>7}{r['num_envs'] * r['n_robots']:>7}"
        f"{r['nx']:>9}{1e3 * r['step_s']:>10.2f}{r['agent_steps_per_s']:>15,.0f}"
        f"{r['us_per_agent_step']:>10.1f}{r['floor_us_per_agent']:>11.1f}{r['ratio']:>9.2f}"
        f"{r['compiled_floor_us_per_agent']:>10.1f}{r['compiled_ratio']:>8.2f}"
        for r in rows
    ]
    return format_table(header, lines, [FLOORS_NOTE], "CPU time of one thread, random actions; ")


def format_swarm_table(rows: list[dict]) -> str:
    """The rows of :func:`~infogather_env.bench.swarm.swarm_scaling_bench` (one or more variants)."""
    parts = list(SPLIT_PARTS) + ["other"]
    header = (f"{'swarm':<14}{'n_r':>6}{'comm m':>8}{'deg0':>7}{'deg':>7}{'comps':>6}{'form':>7}"
              f"{'step ms':>10}{'x ref':>7}  " + " ".join(f"{p[:9]:>9}" for p in parts))
    lines = []
    for r in rows:
        variant = "same density" if r["same_density"] else "same radius"
        prof = r["profile_s"] or 1.0
        lines.append(
            f"{variant:<14}{r['n_robots']:>6}{r['comm_radius']:>8.4f}{r['start_degree']:>7.2f}"
            f"{r['timed_degree']:>7.2f}{r['components']:>6}{r['consensus_form']:>7}"
            f"{1e3 * r['step_s']:>10.1f}{r['ratio']:>7.2f}  "
            + " ".join(f"{100 * r['split_s'][p] / prof:>8.0f}%" for p in parts)
        )
    return format_table(header, lines, [
        "step: gradient actions + env.step, median CPU time of one thread; x ref: over the first "
        "size; deg0/deg: mean disk-graph degree at the start / at the last timed step; split: "
        "share of the profiled step (cProfile)"], "")


def format_contact_table(rows: list[dict]) -> str:
    """The rows of :func:`~infogather_env.bench.contacts.contact_bench` as a plain-text table."""
    header = (f"{'robots in contact':<18}{'worlds':>7}{'agents':>7}{'n_x=n_y':>9}{'us/agent':>10}"
              f"{'agent-steps/s':>15}{'physics':>9}{'touching':>10}")
    lines = [
        f"{r['setting']:<18}{r['num_envs']:>7}{r['num_envs'] * r['n_robots']:>7}{r['nx']:>9}"
        f"{r['us_per_agent_step']:>10.1f}{r['agent_steps_per_s']:>15,.0f}"
        f"{100 * r['physics_share']:>8.0f}%{100 * r['touching']:>9.0f}%"
        for r in rows
    ]
    return format_table(header, lines, [
        "constant actions into the bottom wall and each other; CPU time of one thread; physics: "
        "BatchedPhysics.step of the same worlds timed alone, over the step; touching: timed "
        "world-steps ending in contact"], "")
