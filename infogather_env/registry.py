"""Policies and commands by name, through Python entry points (the package never imports them).

The lower package declares the groups, the upper ones fill them (as pytest plugins and flake8
checkers do): ``baselines`` registers the paper's controller and the simple references in
``infogather.policies``, its loader of saved policies in ``infogather.policy_loaders`` and its
``train`` / ``eval`` commands in ``infogather.commands`` (its ``pyproject.toml`` entries). A
package of your own plugs in the same way::

    [project.entry-points."infogather.policies"]
    mine = "my_package.policies:MyPolicy"      # MyPolicy(env, seed=None)

Every policy factory is called as ``factory(env, seed=None)`` and returns an object with
``actions(observations: dict) -> dict`` and, for the batched drivers, optionally
``actions_batch(observations: (W, n_r, obs_dim)) -> (W, n_r, 2)``.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import inspect
from importlib.metadata import entry_points
from pathlib import Path

__all__ = [
    "POLICY_GROUP",
    "LOADER_GROUP",
    "COMMAND_GROUP",
    "policies",
    "policy_names",
    "commands",
    "NamedPolicy",
    "CheckpointPolicy",
    "policy_factory",
]

POLICY_GROUP = "infogather.policies"
LOADER_GROUP = "infogather.policy_loaders"
COMMAND_GROUP = "infogather.commands"


@functools.cache
def _group(group: str) -> dict:
    return {ep.name: ep for ep in entry_points(group=group)}


def policies() -> dict:
    """``{name: policy class or factory}`` of every registered policy (loaded on call)."""
    return {name: ep.load() for name, ep in _group(POLICY_GROUP).items()}


def policy_names() -> list[str]:
    """The registered policies' names, sorted (nothing is imported)."""
    return sorted(_group(POLICY_GROUP))


def commands() -> dict:
    """``{name: command}`` of the registered extra subcommands (``train``, ``eval``, ...).

    A command has ``add_parser(subparsers, common)`` (``common.add_common(parser, scenario=True)``
    adds ``--set``, ``common.add_trust_pickle(parser)`` the pickle opt-in) and ``run(args) -> int``.
    """
    return {name: ep.load() for name, ep in sorted(_group(COMMAND_GROUP).items())}


class NamedPolicy:
    """A policy factory ``(env, seed=None) -> policy`` for a registered policy's name.

    Picklable (it holds only the name and parameters) and identified in a sweep's run keys by
    ``policy_key``: the name and the parameters.

    Parameters
    ----------
    name : str
        A name of the ``infogather.policies`` group, e.g. ``"gradient"``.
    **params
        Keyword arguments of the policy's constructor (e.g. ``gain`` of the gradient policy).
    """

    def __init__(self, name: str, **params):
        if name not in _group(POLICY_GROUP):
            known = ", ".join(policy_names()) or "none registered: is the package installed?"
            raise ValueError(f"policy: unknown policy {name!r}; choose from {known}")
        self.name = name
        self.params = dict(params)

    @property
    def policy_key(self) -> dict:
        """What identifies the policy: ``{"baseline": name, "params": {...}}``."""
        return {"baseline": self.name, "params": self.params}

    def __call__(self, env, seed: int | None = None):
        """The policy for ``env``; ``seed`` seeds the policies that draw random numbers."""
        cls = _group(POLICY_GROUP)[self.name].load()
        if "seed" in inspect.signature(cls).parameters:
            return cls(env, seed=seed, **self.params)
        return cls(env, **self.params)

    def __repr__(self) -> str:
        params = "".join(f", {k}={v!r}" for k, v in self.params.items())
        return f"NamedPolicy({self.name!r}{params})"


class CheckpointPolicy:
    """A policy factory ``(env, seed=None) -> policy`` for a policy saved on disk.

    The registered loader (``infogather.policy_loaders``, entry ``file``) reads it: data-only
    ``policy.npz`` files without unpickling; SB3's ``model.zip`` / ``vecnormalize.pkl`` only with
    ``trust_pickle=True`` (``--trust-pickle``), since loading them runs code from the files. The
    policy is bound to each env with ``check(env)``, which refuses another observation layout.

    Identified in a sweep's run keys by the SHA-256 of the files it is loaded from: a
    directory's regular files, or a model file and the ``vecnormalize.pkl`` beside it. The key
    does not depend on ``trust_pickle``, which changes what may be read, not what a run does.

    Parameters
    ----------
    path : str or Path
        A training run's directory (its ``policy.npz``, else its ``model.zip``), its
        ``policy.npz``, or its ``model.zip``.
    trust_pickle : bool
    """

    def __init__(self, path, trust_pickle: bool = False):
        self.path = Path(path)
        if not self.path.exists():
            raise ValueError(f"policy: no saved model at {str(self.path)!r}")
        if not isinstance(trust_pickle, bool):
            raise ValueError(f"trust_pickle: must be True or False, got {trust_pickle!r}")
        self.trust_pickle = trust_pickle
        self._key = None

    def _files(self) -> list[Path]:
        if self.path.is_dir():
            return sorted(p for p in self.path.iterdir() if p.is_file())
        stats = self.path.parent / "vecnormalize.pkl"
        return [self.path] + ([stats] if stats.exists() else [])

    @property
    def policy_key(self) -> dict:
        """``{"checkpoint_sha256": ...}`` over the names and contents of the model's files."""
        if self._key is None:
            h = hashlib.sha256()
            for f in self._files():
                h.update(f.name.encode() + b"\0")
                with open(f, "rb") as fh:
                    for block in iter(lambda: fh.read(1 << 20), b""):
                        h.update(block)
            self._key = {"checkpoint_sha256": h.hexdigest()}
        return self._key

    def __call__(self, env, seed: int | None = None):
        """Load the policy and bind it to ``env`` (deterministic: ``seed`` is unused)."""
        loaders = _group(LOADER_GROUP)
        if "file" not in loaders:
            raise ValueError("policy: no policy loader is registered (install the baselines package)")
        return loaders["file"].load()(self.path, trust_pickle=self.trust_pickle).check(env)

    def __repr__(self) -> str:
        return f"CheckpointPolicy({str(self.path)!r})"


def _import_factory(spec: str):
    module, _, attr = spec.partition(":")
    try:
        obj = importlib.import_module(module)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"policy: cannot import {spec!r} ({err})") from None
    if not callable(obj):
        raise ValueError(f"policy: {spec!r} is not callable")
    return obj


def policy_factory(spec, trust_pickle: bool = False):
    """The policy factory for ``NAME``, ``PATH`` (a saved policy) or ``module:factory``.

    A callable is returned as it is; ``trust_pickle`` is passed to :class:`CheckpointPolicy`.
    """
    if callable(spec) and not isinstance(spec, str):
        return spec
    spec = str(spec)
    if spec in _group(POLICY_GROUP):
        return NamedPolicy(spec)
    if spec and Path(spec).exists():
        return CheckpointPolicy(spec, trust_pickle=trust_pickle)
    if ":" in spec:
        return _import_factory(spec)
    raise ValueError(f"--policy: {spec!r} is neither a baseline or other registered policy "
                     f"({', '.join(policy_names())}), a saved model's path nor module:factory")
