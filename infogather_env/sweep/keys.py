"""What identifies a run of a sweep: its :class:`RunSpec`, :func:`run_key` and file name.

A run's key is the SHA-256 of the canonical JSON (:mod:`infogather_env.serialize`) of everything
that determines it: every Scenario field (the partition's vertices included), the env options,
the policy's identity, the seed, the number of steps, the package version and the run-file
format (:data:`RUN_FORMAT`).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from pathlib import Path

from ..serialize import canonical, digest, scenario_to_dict
from ..spec import ENV_OPTIONS as SPEC_OPTIONS

__all__ = ["ENV_OPTIONS", "RUN_FORMAT", "RunSpec", "run_key", "run_path", "policy_identity",
           "scenario_record"]

#: the env options a sweep passes to every run: :data:`infogather_env.spec.ENV_OPTIONS` but
#: ``max_cycles`` (the sweep's ``steps``) and ``centralized_reference`` (its ``centralized``)
ENV_OPTIONS = tuple(k for k in SPEC_OPTIONS if k not in ("max_cycles", "centralized_reference"))
RUN_FORMAT = 2  # bump when the run file's layout or the meaning of its arrays changes


def scenario_record(scenario) -> dict:
    """Every field of a Scenario as canonical JSON (the partition as its cells' vertices)."""
    return scenario_to_dict(scenario)


def policy_identity(factory) -> dict:
    """What identifies a policy factory ``(env, seed=None) -> policy`` in a run's key.

    Parameters
    ----------
    factory : callable
        One of: an object with a ``policy_key`` attribute (a JSON-able value, or a method
        returning one: a baseline's name and parameters, a checkpoint's content hash); a
        ``functools.partial`` (its function's identity, arguments and keywords); a class or a
        module-level function (its import path).

    Returns
    -------
    dict

    Raises
    ------
    ValueError
        For a factory that cannot be identified (a lambda or a local function without
        ``policy_key``): a stored run could not be told from another policy's.
    """
    key = getattr(factory, "policy_key", None)
    if key is not None:
        return {"key": canonical(key() if callable(key) else key)}
    if isinstance(factory, functools.partial):
        return {"partial": policy_identity(factory.func), "args": canonical(list(factory.args)),
                "kwargs": canonical(dict(factory.keywords))}
    qual, mod = getattr(factory, "__qualname__", None), getattr(factory, "__module__", None)
    if not callable(factory) or not qual or not mod or "<" in qual:
        raise ValueError(
            f"policy: must be a factory (env, seed=None) -> policy that can be identified (a class, "
            f"a module-level function, a functools.partial of one, or an object with a "
            f"policy_key attribute), got {factory!r}"
        )
    return {"callable": f"{mod}.{qual}"}


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: everything that determines it, and its key.

    Attributes
    ----------
    scenario : Scenario
        After overrides and the grid point.
    seed, steps : int
    centralized : bool
        Track the exact centralized reference.
    env_options : tuple of (str, value)
        Further ``InfoGatherEnv`` options (``reward``, ``team_reward``, ``failures``).
    policy : callable
        ``(env, seed=None) -> policy``.
    point : tuple of (str, value)
        The grid point (for records and the summary).
    name : str
        The preset's name, or ``"custom"``.
    key : str
        :func:`run_key` of the above.
    """

    scenario: object
    seed: int
    steps: int
    centralized: bool
    env_options: tuple
    policy: Callable
    point: tuple
    name: str
    key: str = ""

    @property
    def stem(self) -> str:
        """File name without suffix: ``seed{seed}_{key[:16]}``."""
        return f"seed{self.seed}_{self.key[:16]}"


def run_key(scenario, seed: int, steps: int, centralized: bool, env_options, policy) -> str:
    """SHA-256 of the canonical record of one run (see the module docstring)."""
    from .. import __version__

    record = {
        "scenario": scenario_record(scenario),
        "env": {"max_cycles": int(steps), "centralized_reference": bool(centralized),
                **dict(env_options)},
        "policy": policy_identity(policy),
        "seed": int(seed),
        "steps": int(steps),
        "version": __version__,
        "format": RUN_FORMAT,
    }
    return digest(record)


def _spec(scenario, name, seed, steps, centralized, env_options, policy, point) -> RunSpec:
    env_options = tuple(sorted(dict(env_options).items()))
    key = run_key(scenario, seed, steps, centralized, env_options, policy)
    return RunSpec(scenario, int(seed), int(steps), bool(centralized), env_options, policy,
                   tuple(point), name, key)


def run_path(out, spec: RunSpec) -> Path:
    """``out/runs/seed{seed}_{key[:16]}.npz``."""
    return Path(out) / "runs" / f"{spec.stem}.npz"


def _claim_path(out: Path, spec: RunSpec) -> Path:
    """``out/runs/seed{seed}_{key[:16]}.claim``: the run in progress."""
    return out / "runs" / f"{spec.stem}.claim"
