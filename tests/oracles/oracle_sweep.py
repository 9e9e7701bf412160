"""The sweep's single-env run, as it was before runs went through the vector env: the oracle.

``simulate(spec)`` is one run of ``spec`` (a ``sweep.RunSpec``) stepped alone in an
``InfoGatherEnv`` through ``rollout.run_episode``; ``run_key`` is the key record hashed with
its own canonical JSON. A batched run's key and stored arrays must equal these.
"""

import dataclasses
import hashlib
import json
import math
import os
import socket
from collections.abc import Mapping

import numpy as np

#: the Scenario fields of run format 2, as sweep directories written by earlier versions hold
#: them: the record of a Scenario that uses no later field must stay exactly this
FORMAT_2_FIELDS = (
    "partition", "n_robots", "sensor_radii", "max_accuracy", "min_accuracy", "n_values",
    "n_state_samples", "n_obs_samples", "n_consensus_rounds", "comm_radius", "safety_radius",
    "control_gain", "max_speed", "sample_period", "stay_probability", "truth_flip_probability",
    "start", "arena", "sensor_profile", "common_random_numbers", "resample_threshold",
    "consensus_rule", "physics_substeps", "dtype", "release_interval", "resample_sensors",
    "sampled_estimator",
)


def _canonical(value):
    from infogather_env.scenarios import Scenario
    from infogather_env.world import Partition

    if isinstance(value, Partition):
        return {"polygons": [_canonical(p) for p in value.polygons]}
    if isinstance(value, Scenario):
        return {name: _canonical(getattr(value, name)) for name in FORMAT_2_FIELDS}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _canonical(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray):
        return [_canonical(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        return _canonical(value.item())
    if isinstance(value, (bool, int, str)) or value is None:
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else repr(value)
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    raise ValueError(f"cannot serialise {value!r}")


def policy_identity(factory) -> dict:
    key = getattr(factory, "policy_key", None)
    if key is not None:
        return {"key": _canonical(key() if callable(key) else key)}
    return {"callable": f"{factory.__module__}.{factory.__qualname__}"}


def run_key(scenario, seed, steps, centralized, env_options, policy) -> str:
    from infogather_env import __version__

    record = {
        "scenario": _canonical(scenario),
        "env": {"max_cycles": int(steps), "centralized_reference": bool(centralized),
                **dict(env_options)},
        "policy": policy_identity(policy),
        "seed": int(seed),
        "steps": int(steps),
        "version": __version__,
        "format": 2,
    }
    text = json.dumps(_canonical(record), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def simulate(spec) -> dict[str, np.ndarray]:
    """One run of ``spec`` in a single env: the run file's arrays (``wall_time_s`` aside)."""
    from threadpoolctl import threadpool_limits

    from infogather_env.env import InfoGatherEnv
    from infogather_env.rollout import run_episode

    with threadpool_limits(limits=1):
        env = InfoGatherEnv(scenario=spec.scenario, max_cycles=spec.steps,
                            centralized_reference=spec.centralized, **dict(spec.env_options))
        try:
            log = run_episode(env, spec.policy(env, seed=spec.seed), seed=spec.seed)
        finally:
            env.close()
    arrays = log.arrays()
    arrays["mean_entropy_bits"] = log.mean_entropy_bits
    meta = dict(log.meta, scenario=spec.name, steps=spec.steps, seed=spec.seed, run_key=spec.key,
                point=json.dumps(_canonical(dict(spec.point))),
                policy_identity=json.dumps(policy_identity(spec.policy)),
                host=socket.gethostname(), pid=os.getpid())
    arrays["meta"] = np.array([f"{k}={v}" for k, v in meta.items()])
    return arrays
