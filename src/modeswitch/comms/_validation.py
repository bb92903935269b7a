"""Checks at the door of every public comms function: a bad value names itself and the domain."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from modeswitch.errors import ModeswitchError


class CommsParameterError(ModeswitchError, ValueError):
    """A communication-model parameter outside its domain (a ``ValueError`` too)."""


def _describe(values: np.ndarray, bad: np.ndarray) -> str:
    first = values[bad].flat[0] if values.ndim else values[()]
    count = int(np.count_nonzero(bad))
    return f"{first!r}" if count == 1 else f"{first!r} (and {count - 1} more bad entries)"


def as_float_array(name: str, value: ArrayLike) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise CommsParameterError(f"{name} must be numeric, got {value!r}") from exc
    bad = ~np.isfinite(array)
    if bad.any():
        raise CommsParameterError(f"{name} must be finite, got {_describe(array, bad)}")
    return array


def positive(name: str, value: ArrayLike) -> np.ndarray:
    array = as_float_array(name, value)
    bad = array <= 0
    if bad.any():
        raise CommsParameterError(f"{name} must be > 0, got {_describe(array, bad)}")
    return array


def non_negative(name: str, value: ArrayLike) -> np.ndarray:
    array = as_float_array(name, value)
    bad = array < 0
    if bad.any():
        raise CommsParameterError(f"{name} must be >= 0, got {_describe(array, bad)}")
    return array


def open_probability(name: str, value: ArrayLike) -> np.ndarray:
    array = as_float_array(name, value)
    bad = (array <= 0) | (array >= 1)
    if bad.any():
        raise CommsParameterError(
            f"{name} must lie strictly between 0 and 1, got {_describe(array, bad)}"
        )
    return array


def scalar_or_array(array: np.ndarray) -> np.ndarray | np.float64:
    """A 0-d result comes back as a numpy scalar (a ``float``), anything else as an array."""
    return array[()] if array.ndim == 0 else array
