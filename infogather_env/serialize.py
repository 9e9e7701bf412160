"""One serialisation of a run's definition: canonical JSON of Scenarios and env options.

:func:`canonical` turns a value (a Scenario, a partition, numpy arrays and scalars, mappings and
sequences of them) into a JSON-able, order-stable form: floats are kept exactly (JSON's ``repr``),
non-finite ones as their ``repr`` string, mappings sorted by key. :func:`digest` hashes it. A
sweep's run keys, the ``EnvSpec`` dictionary and policy files all use this form, so a Scenario
written by one is read by the others, and a sweep directory's keys do not change with the
package's version as long as the Scenario's fields do not.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping

import numpy as np

from .scenarios import Scenario
from .world import Partition

__all__ = ["canonical", "digest", "scenario_to_dict", "scenario_from_dict", "LATER_FIELDS"]

_NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}

#: Scenario fields added after the sweep's run format 2: written only where they differ from
#: their default, so the record (and a sweep's run keys) of a scenario that does not use them is
#: the one earlier versions wrote, and existing sweep directories stay valid. A new Scenario field
#: goes here too.
LATER_FIELDS = frozenset({"random_partition"})


def canonical(value):
    """A JSON-able, order-stable form of ``value`` (floats kept exactly by ``repr``)."""
    if isinstance(value, Partition):
        return {"polygons": [canonical(p) for p in value.polygons]}
    if isinstance(value, Scenario):
        return {f.name: canonical(getattr(value, f.name)) for f in dataclasses.fields(value)
                if not (f.name in LATER_FIELDS and getattr(value, f.name) == f.default)}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: canonical(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray):
        return [canonical(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        return canonical(value.item())
    if isinstance(value, (bool, int, str)) or value is None:
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else repr(value)
    if isinstance(value, (list, tuple)):
        return [canonical(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): canonical(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    raise ValueError(f"cannot serialise {type(value).__name__} {value!r} canonically")


def digest(record) -> str:
    """SHA-256 (hex) of the compact JSON of :func:`canonical` ``(record)``."""
    text = json.dumps(canonical(record), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def scenario_to_dict(sc: Scenario) -> dict:
    """Every field of a Scenario as canonical JSON (the partition as its cells' vertices)."""
    if not isinstance(sc, Scenario):
        raise ValueError(f"scenario: must be a Scenario, got {type(sc).__name__}")
    return canonical(sc)


def scenario_from_dict(d: Mapping, what: str = "scenario") -> Scenario:
    """The Scenario :func:`scenario_to_dict` wrote (checked by ``Scenario`` itself).

    Also reads the form older policy files used (plain lists, non-finite floats as JSON's
    ``Infinity``). ``what`` names the source in the ``ValueError`` of a malformed record.
    """
    if not isinstance(d, Mapping):
        raise ValueError(f"{what}: must be a mapping of Scenario fields, got {type(d).__name__}")
    d = dict(d)
    known = {f.name for f in dataclasses.fields(Scenario)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"{what}: unknown Scenario fields {unknown}")
    try:
        d["partition"] = Partition([np.asarray(p, dtype=np.float64) for p in d["partition"]["polygons"]])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{what}: no valid partition ({err})") from None
    for key, value in d.items():
        if isinstance(value, str) and value in _NON_FINITE:
            d[key] = _NON_FINITE[value]
    for key in ("sensor_radii", "max_accuracy"):
        if isinstance(d.get(key), list):
            d[key] = tuple(d[key])
    for key in ("start", "arena"):
        if isinstance(d.get(key), list):
            d[key] = tuple(tuple(p) for p in d[key])
    return Scenario(**d)
