"""Input checks shared by ``Scenario`` and every face of the environment.

One rule per kind of input, each raising a ``ValueError`` that names the parameter and the
allowed range before anything is allocated or any state changes:

- :func:`check_int` / :func:`check_real` / :func:`check_bool`: one scalar. The accepted kinds are
  real Python or numpy integers and floats; ``bool``, ``str``, ``complex``, ``None`` and other
  objects are refused, never coerced (``True`` is not 1, ``'3.5'`` is not 3.5, 1.7 is not an
  integer), and so are numbers that a float64 would change (``10**400`` is not a float, nor is
  ``2**63 + 1``).
- :func:`as_real_array`: an array-like of real numbers (actions, positions, per-robot tuples):
  no booleans (not even inside a list), complex numbers, text, masked arrays or objects; a
  torch tensor that requires grad is refused by name rather than with torch's ``RuntimeError``.
- :func:`check_actions`: a command array of a given shape, finite, clipped to ``[-1, 1]``.
- :func:`check_seed`: what ``gymnasium.utils.seeding.np_random`` accepts (``None`` or an
  integer ``>= 0`` of any size), numpy integers included.
- :func:`renamed_keyword`: the value of a keyword given under its new name or, with a
  ``DeprecationWarning``, its old one.
- :class:`UnknownAgentError`: an agent id that is not one of the env's (``ValueError`` and,
  for dictionary-style callers, ``KeyError``).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

__all__ = [
    "INT64_MAX",
    "UnknownAgentError",
    "as_real_array",
    "check_actions",
    "check_bool",
    "check_int",
    "check_int_in",
    "check_real",
    "check_real_array",
    "check_seed",
    "renamed_keyword",
]

#: largest integer stored in the env's int64 step counters
INT64_MAX = 2**63 - 1

_KINDS = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes", "O": "objects"}


class UnknownAgentError(ValueError, KeyError):
    """An agent id that is not one of the env's ``possible_agents``."""

    def __str__(self) -> str:
        return ValueError.__str__(self)  # KeyError would quote the message


def _describe(value) -> str:
    text = " ".join(repr(value).split())  # one line, even for an array
    return text if len(text) <= 80 else text[:77] + "..."


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _is_real(value) -> bool:
    return _is_int(value) or isinstance(value, (float, np.floating))


def check_int(value, name: str, low: int, high: int = INT64_MAX) -> int:
    """``value`` as a Python int if it is an integer in ``[low, high]``, else ``ValueError``."""
    if not _is_int(value) or not low <= value <= high:
        top = " and < 2**63" if high == INT64_MAX else f" and <= {high}"
        raise ValueError(f"{name}: must be an integer >= {low}{top}, got {_describe(value)}")
    return int(value)


def check_int_in(value, name: str, low: int, high: int = INT64_MAX) -> int:
    """:func:`check_int` with the range written ``[low, high]`` (the command line's wording)."""
    if not _is_int(value) or not low <= value <= high:
        raise ValueError(f"{name}: must be an integer in [{low}, {high}], got {value!r}")
    return int(value)


def check_real(
    value, name: str, low: float = -math.inf, high: float = math.inf, *, open_low: bool = False,
    open_high: bool = False, allow_inf: bool = False,
) -> float:
    """``value`` as a Python float if it is a real number in the range, else ``ValueError``.

    The range is ``[low, high]`` (``open_low`` / ``open_high``: excluding the end); ``inf``
    passes only with ``allow_inf`` (and ``high = inf``), NaN never.
    """
    where = _range_text(low, high, open_low, open_high, allow_inf)
    if not _is_real(value):
        raise ValueError(f"{name}: must be {where}, got {type(value).__name__} {_describe(value)}")
    try:
        f = float(value)
    except OverflowError:  # an integer beyond every float
        raise ValueError(f"{name}: must be {where}, got {_describe(value)}") from None
    if math.isfinite(f) and f != value:  # a long double or an integer that float64 rounds
        raise ValueError(f"{name}: {_describe(value)} is not exactly representable as a float64")
    ok = math.isfinite(f) or (allow_inf and f == math.inf)
    ok = ok and (f > low if open_low else f >= low) and (f < high if open_high else f <= high)
    if not ok:
        raise ValueError(f"{name}: must be {where}, got {_describe(value)}")
    return f


def _range_text(low: float, high: float, open_low: bool, open_high: bool, allow_inf=False) -> str:
    """``"a number >= 0.0, finite"``, ``"a number in (0.5, 1.0)"``, ..."""
    if high == math.inf:
        where = f"a number {'>' if open_low else '>='} {low}"
        return where + (" (inf allowed)" if allow_inf else ", finite")
    lb, ub = "(" if open_low else "[", ")" if open_high else "]"
    return f"a number in {lb}{low}, {high}{ub}"


def check_bool(value, name: str) -> bool:
    """``value`` as a Python bool if it is ``True`` or ``False`` (numpy's too), else ``ValueError``."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name}: must be True or False, got {_describe(value)}")
    return bool(value)


def as_real_array(value, name: str) -> np.ndarray:
    """``value`` as a float64 array if it holds real numbers (no bool, complex, text, mask)."""
    if isinstance(value, np.ma.MaskedArray):
        raise ValueError(f"{name}: masked arrays are not accepted, got {_describe(value)}")
    if getattr(value, "requires_grad", False):
        raise ValueError(f"{name}: a tensor that requires grad is not accepted; pass .detach()")
    if isinstance(value, (list, tuple)):
        try:
            leaves = np.array(value, dtype=object).ravel()
        except (TypeError, ValueError):  # ragged
            raise ValueError(f"{name}: must be a regular array of real numbers") from None
        if any(isinstance(v, (bool, np.bool_)) for v in leaves):
            raise ValueError(f"{name}: must be real numbers, not booleans, got {_describe(value)}")
        # numpy would round a Python int beyond 2**53 among floats without a word
        big = next((v for v in leaves if _is_int(v) and abs(v) > 2**53 and not _exact(v)), None)
        if big is not None:
            raise ValueError(f"{name}: {_describe(big)} is not exactly representable as a float64")
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError, RuntimeError, OverflowError):
        raise ValueError(f"{name}: must be real numbers, got {_describe(value)}") from None
    if raw.dtype.kind not in "iuf":
        kind = _KINDS.get(raw.dtype.kind, f"dtype {raw.dtype}")
        raise ValueError(f"{name}: must be real numbers (int or float), got {kind}: {_describe(value)}")
    out = raw.astype(np.float64)
    k = _first_inexact(raw, out)
    if k is not None:
        raise ValueError(f"{name}: {raw.flat[k]!r} is not exactly representable as a float64")
    return out


def _exact(value) -> bool:
    """An integer that float64 holds exactly."""
    try:
        return float(value) == value
    except OverflowError:
        return False


def _first_inexact(raw: np.ndarray, out: np.ndarray) -> int | None:
    """Flat index of the first element that the float64 ``out`` does not hold exactly, or None."""
    if raw.dtype.kind in "iu":  # integers beyond 2**53 may round: compare them as Python ints
        big = np.flatnonzero(np.abs(out) > 2.0**53)
        return next((int(k) for k in big if int(out.flat[k]) != int(raw.flat[k])), None)
    if raw.dtype.itemsize > 8:  # long double
        bad = np.flatnonzero((out != raw) & ~np.isnan(raw))
        return int(bad[0]) if len(bad) else None
    return None


def check_real_array(
    value, name: str, low: float = -math.inf, high: float = math.inf, *, open_low: bool = False,
    open_high: bool = False,
) -> np.ndarray:
    """:func:`as_real_array` with every element finite and in the range (float64).

    The range is ``[low, high]`` (``open_low`` / ``open_high``: excluding the end); the first
    element outside it is named, ``name[i]``.
    """
    a = as_real_array(value, name)
    ok = np.isfinite(a) & (a > low if open_low else a >= low) & (a < high if open_high else a <= high)
    if not ok.all():
        k = np.unravel_index(int(np.argmin(ok)), a.shape)
        where = "".join(f"[{i}]" for i in k)
        raise ValueError(f"{name}{where}: must be {_range_text(low, high, open_low, open_high)}, "
                         f"got {float(a[k])!r}")
    return a


def check_actions(value, shape: tuple[int, ...], name: str = "actions") -> np.ndarray:
    """Velocity commands of ``shape``, validated and clipped to ``[-1, 1]``: float64.

    Raises
    ------
    ValueError
        Naming ``name`` when ``value`` is not a finite real array-like of ``shape``.
    """
    a = as_real_array(value, name)
    if a.shape != tuple(shape):
        raise ValueError(f"{name}: must have shape {tuple(shape)}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be finite (no NaN or infinity), got {_describe(value)}")
    return np.clip(a, -1.0, 1.0)


def check_seed(seed, name: str = "seed") -> int | None:
    """``seed`` as a Python int (an integer >= 0 of any size, numpy's too), or None."""
    if seed is None:
        return None
    if not _is_int(seed) or seed < 0:
        raise ValueError(f"{name}: must be None or an integer >= 0, got {_describe(seed)}")
    return int(seed)


def renamed_keyword(new_name: str, new, old_name: str, old, where: str):
    """The value of a renamed keyword: ``new``, or ``old`` (not ``None``) with a ``DeprecationWarning``.

    Parameters
    ----------
    new_name, old_name : str
        The keyword's name now and before.
    new, old
        What the caller passed under each (``None``: not given).
    where : str
        The function taking it, for the messages.

    Raises
    ------
    ValueError
        Both names given (before anything else happens).
    """
    if old is None:
        return new
    if new is not None:
        raise ValueError(f"{old_name}: the old name of {new_name}; give {new_name} alone")
    warnings.warn(f"{where}: {old_name}= is deprecated, use {new_name}=", DeprecationWarning,
                  stacklevel=3)
    return old
