"""Argument checks of the SB3 helpers (:func:`baselines.ppo.train`, the vector envs).

Integers must be integers (``int`` or a numpy integer, never ``bool``, ``float`` or ``str``)
inside a stated range, and flags must be booleans: ``n_envs='2'``, ``n_envs=1.7`` or
``bootstrap_truncation='no'`` raise a ``ValueError`` naming the argument instead of being
coerced. Seeds are ``None`` or integers ``>= 0`` such that every seed derived from them
(``seed + k`` for ``n`` worlds or copies) still fits an int64; PPO's own seed is a 32-bit one
(SB3 seeds numpy's legacy generator with it).
"""

from __future__ import annotations

import numpy as np

from infogather_env.validation import check_int_in

__all__ = ["MAX_INT", "SB3_MAX_SEED", "check_int", "check_bool", "check_seed"]

#: largest int64: counts and seeds beyond it overflow numpy's integers
MAX_INT = 2**63 - 1
#: largest seed ``stable_baselines3.common.utils.set_random_seed`` takes
SB3_MAX_SEED = 2**32 - 1


def check_int(name: str, value, low: int, high: int = MAX_INT) -> int:
    """``value`` as a Python int in ``[low, high]``; else a ``ValueError`` naming ``name``."""
    return check_int_in(value, name, low, high)


def check_bool(name: str, value) -> bool:
    """``value`` as a Python bool (``bool`` or ``numpy.bool_`` only); else a ``ValueError``."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name}: must be True or False, got {value!r}")
    return bool(value)


def check_seed(name: str, value, n: int = 1, high: int = MAX_INT) -> int | None:
    """``None``, or an integer seed ``s >= 0`` with ``s + n - 1 <= high`` (its ``n`` derived seeds)."""
    if value is None:
        return None
    return check_int(name, value, 0, high - n + 1)
