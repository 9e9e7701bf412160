"""``infogather bench``: its flags read into rows, the rows run and printed table by table."""

from __future__ import annotations

from . import peers
from .contacts import contact_bench
from .report import format_contact_table, format_scenario_table, format_swarm_table, format_vector_table
from .single import bench_scenario
from .swarm import swarm_scaling_bench
from .vector import vector_bench

__all__ = ["DEFAULT_SCENARIOS", "bench_command", "scenario_specs", "parse_spec", "parse_int_list"]

#: the single-env rows by default (``NAME[@N]``: ``n_x = n_y = N``), the RL-size row included
DEFAULT_SCENARIOS = "indoor,outdoor,swarm100,indoor@100"


def parse_spec(spec: str, samples: int | None) -> tuple[str, int | None]:
    """``"NAME[@N]"`` -> ``(NAME, N)``, ``N`` defaulting to ``samples``; ValueError if ``N`` is bad."""
    name, _, n = spec.partition("@")
    if n:
        try:
            samples = int(n)
        except ValueError:
            raise ValueError(f"{spec!r}: expected NAME or NAME@N_SAMPLES") from None
    if samples is not None and samples < 1:
        raise ValueError(f"{spec!r}: the sample count must be >= 1")
    return name, samples


def parse_int_list(text: str, flag: str, minimum: int, what: str) -> list[int]:
    """``"1,16,64"`` -> ``[1, 16, 64]``, each ``>= minimum``; else a ValueError naming ``flag``."""
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{flag}: expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < minimum:
        raise ValueError(f"{flag}: expected {what} >= {minimum}, got {text!r}")
    return values


def scenario_specs(args) -> list[tuple[str, int | None]]:
    """The single-env rows ``bench`` was asked for: ``[(name, n_x = n_y or None), ...]``.

    ``--scenarios "indoor,swarm100@200"`` (``NAME[@N]``); by default :data:`DEFAULT_SCENARIOS`,
    or none when only ``--num-envs``, ``--swarm-scaling`` or ``--contacts`` rows are asked for.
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
                specs.append(parse_spec(spec, args.samples))
            except ValueError as err:
                raise ValueError(f"--scenarios: {err}") from None
    if not specs and not others:
        raise ValueError(f"--scenarios: give at least one scenario name, got {text!r}")
    return specs


def _plan(args) -> dict:
    """Every flag of ``args`` checked and parsed, before any row runs (ValueError naming the flag)."""
    num_envs, swarm = getattr(args, "num_envs", None), getattr(args, "swarm_scaling", None)
    plan = {
        "specs": scenario_specs(args),
        "counts": parse_int_list(num_envs, "--num-envs", 1, "integers") if num_envs else [],
        "vector_steps": getattr(args, "vector_steps", 10),
        "vector_spec": getattr(args, "vector_scenario", "indoor@100"),
        "sizes": parse_int_list(swarm, "--swarm-scaling", 2, "swarm sizes") if swarm else [],
        "swarm_steps": getattr(args, "swarm_steps", 5),
        "contacts": getattr(args, "contacts", None),
    }
    if args.repeats < 1:
        raise ValueError(f"--repeats: must be >= 1, got {args.repeats}")
    if plan["vector_steps"] < 1:
        raise ValueError(f"--vector-steps: must be >= 1, got {plan['vector_steps']}")
    try:
        plan["vector"] = parse_spec(plan["vector_spec"], args.samples)
    except ValueError as err:
        raise ValueError(f"--vector-scenario: {err}") from None
    if args.peers_seconds is not None and not args.peers_seconds > 0:
        raise ValueError(f"--peers-seconds: must be > 0, got {args.peers_seconds}")
    if plan["swarm_steps"] < 1:
        raise ValueError(f"--swarm-steps: must be >= 1, got {plan['swarm_steps']}")
    contacts = plan["contacts"]
    if contacts is not None and (isinstance(contacts, bool) or contacts < 1):
        raise ValueError(f"--contacts: the number of worlds must be >= 1, got {contacts}")
    return plan


def _tables(args, plan: dict, overrides: dict, policy_factory):
    """The tables asked for, each made (all its rows run) when the previous one is printed."""
    from tqdm import tqdm

    specs, counts, sizes = plan["specs"], plan["counts"], plan["sizes"]
    rows = [bench_scenario(name, args.repeats, samples, args.env_steps, overrides,
                           policy_factory=policy_factory)
            for name, samples in tqdm(specs, desc="bench", unit="scenario", disable=not specs)]
    vector_rows = [vector_bench(w, *plan["vector"], plan["vector_steps"], args.repeats, overrides)
                   for w in tqdm(counts, desc="vector_env", unit="setting", disable=not counts)]
    if rows:
        yield format_scenario_table(rows)
    if vector_rows:
        yield format_vector_table(plan["vector_spec"], vector_rows)
    if sizes:
        yield format_swarm_table([
            row for same_density in tqdm((True, False), desc="swarm scaling", unit="variant")
            for row in swarm_scaling_bench(sizes, args.samples or 100, plan["swarm_steps"], same_density,
                                           overrides=overrides, policy_factory=policy_factory)])
    if plan["contacts"] is not None:
        yield format_contact_table(contact_bench(plan["contacts"], args.samples or 100, overrides=overrides))
    if args.peers:
        yield peers.format_table(peers.peer_rows(2.0 if args.peers_seconds is None else args.peers_seconds))


def bench_command(args, policy_factory) -> int:
    """CLI entry: ``infogather bench [--scenarios a,b] [--num-envs 1,16] [--swarm-scaling N,N]``.

    Also ``[--contacts [N]] [--peers] [--set F=V]``. Every flag is checked before any row runs;
    the tables are printed one after the other, a blank line between them, the peers' last (in
    the same process, so their rates sit beside the package's measured in the same run).

    ``policy_factory`` as in :func:`~infogather_env.bench.single.bench_scenario`.
    """
    from ..scenarios import parse_overrides

    overrides = parse_overrides(args.overrides)
    plan = _plan(args)
    for i, table in enumerate(_tables(args, plan, overrides, policy_factory)):
        if i:
            print()
        print(table)
    return 0
