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
    "FilePolicy",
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
    """``{name: (add_parser, run)}`` of the registered extra commands (``train``, ``eval``, ...)."""
    return {name: ep.load() for name, ep in _group(COMMAND_GROUP).items()}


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


class FilePolicy:
    """A policy factory for a saved policy file, read by the registered loader.

    The loader (``infogather.policy_loaders``, entry ``file``) reads data-only files without
    unpickling; the policy it returns is checked against each env it is bound to (``check``).

    Parameters
    ----------
    path : str or Path
    """

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise ValueError(f"policy: no saved policy at {str(self.path)!r}")
        loaders = _group(LOADER_GROUP)
        if "file" not in loaders:
            raise ValueError("policy: no policy loader is registered (install the baselines package)")
        self._loaded = loaders["file"].load()(self.path)

    def __call__(self, env, seed: int | None = None):
        """The loaded policy, checked against ``env`` (``ValueError`` on a layout mismatch)."""
        check = getattr(self._loaded, "check", None)
        return check(env) if check is not None else self._loaded

    def __repr__(self) -> str:
        return f"FilePolicy({str(self.path)!r})"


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


def policy_factory(spec):
    """The policy factory for ``NAME``, ``PATH`` (a saved policy) or ``module:factory``.

    A callable is returned as it is.
    """
    if callable(spec) and not isinstance(spec, str):
        return spec
    spec = str(spec)
    if spec in _group(POLICY_GROUP):
        return NamedPolicy(spec)
    if Path(spec).exists():
        return FilePolicy(spec)
    if ":" in spec:
        return _import_factory(spec)
    raise ValueError(f"policy: {spec!r} is neither a registered policy ({', '.join(policy_names())}), "
                     "a saved policy's path nor module:factory")
