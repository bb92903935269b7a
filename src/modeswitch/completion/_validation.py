"""Checks at the door of every public completion function."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from modeswitch.errors import ModeswitchError


class CompletionParameterError(ModeswitchError, ValueError):
    """A probability or fraction outside [0, 1], or a bad count (a ``ValueError`` too)."""


def unit_interval(name: str, value: ArrayLike) -> np.ndarray:
    """``value`` as a float array, every entry a finite number in [0, 1]."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise CompletionParameterError(f"{name} must be numeric, got {value!r}") from exc
    bad = ~((array >= 0.0) & (array <= 1.0))  # also catches NaN
    if bad.any():
        first = array[bad].flat[0] if array.ndim else array[()]
        extra = int(np.count_nonzero(bad)) - 1
        more = f" (and {extra} more bad entries)" if extra else ""
        raise CompletionParameterError(f"{name} must lie in [0, 1], got {first!r}{more}")
    return array


def scalar_or_array(array: np.ndarray) -> np.ndarray | np.float64:
    return array[()] if array.ndim == 0 else array
