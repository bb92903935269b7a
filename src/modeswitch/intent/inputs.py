"""Checks at the door: every array that enters the recogniser is validated here."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from modeswitch.data import Dataset
from modeswitch.errors import ModeswitchError


def as_batch(X: Any, lengths: Any | None, n_channels: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate a padded batch (cases, channels, time) and its lengths; return float32 + int64.

    ``lengths`` None means every case uses the whole time axis.
    """
    if isinstance(X, Dataset):
        raise ModeswitchError("pass a Dataset on its own, not together with lengths")
    arr = np.asarray(X)
    if arr.ndim != 3:
        raise ModeswitchError(
            f"X must be (cases, channels, time), got an array with "
            f"{arr.ndim} dimension(s) and shape {arr.shape}"
        )
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ModeswitchError(f"X must hold real numbers, got dtype {arr.dtype}")
    cases, channels, time = arr.shape
    if channels != n_channels:
        raise ModeswitchError(f"X has {channels} channels (axis 1), the model expects {n_channels}")
    if cases == 0 or time == 0:
        raise ModeswitchError(f"X must have at least one case and one slot, got shape {arr.shape}")
    lens = _lengths(lengths, cases, time)
    valid = np.arange(time)[None, :] < lens[:, None]
    if not np.all(np.isfinite(arr.transpose(0, 2, 1)[valid])):
        raise ModeswitchError("X holds NaN or infinite values inside the given lengths")
    return np.ascontiguousarray(arr, dtype=np.float32), lens


def _lengths(lengths: Any | None, cases: int, time: int) -> np.ndarray:
    if lengths is None:
        return np.full(cases, time, dtype=np.int64)
    lens = np.asarray(lengths)
    if lens.shape != (cases,):
        raise ModeswitchError(f"lengths must have shape ({cases},), got {lens.shape}")
    integral = np.issubdtype(lens.dtype, np.integer) or (
        np.issubdtype(lens.dtype, np.floating) and np.all(lens == np.round(lens))
    )
    if not integral:
        raise ModeswitchError(f"lengths must be integers, got dtype {lens.dtype}")
    lens = lens.astype(np.int64)
    if np.any(lens < 1) or np.any(lens > time):
        raise ModeswitchError(
            f"lengths must lie in [1, {time}] (the time axis of X), got "
            f"min {lens.min()} and max {lens.max()}"
        )
    return lens


NON_FINITE_SLOT = (
    "a slot holds NaN or infinite values (or values beyond float32, as given or once normalised)"
)


def check_slot(x: Any, n_streams: int, n_channels: int, finite: bool = True) -> np.ndarray:
    """One slot for every stream: (n_streams, channels) reals -> float32, finite ones unless
    ``finite=False``, which leaves that test to the caller (the compiled steps make it
    themselves, on the normalised values too, before they move any state).

    Runs every slot, so the usual case is kept to a few cheap operations: one float64 sum is
    finite exactly when every value is (float32 values cannot overflow a float64 sum).
    """
    arr = x if isinstance(x, np.ndarray) else np.asarray(x)
    if arr.shape != (n_streams, n_channels):
        if arr.shape == (n_channels,) and n_streams == 1:
            arr = arr[None, :]
        else:
            raise ModeswitchError(
                f"a slot must have shape ({n_streams}, {n_channels}) "
                f"(streams, channels), got {arr.shape}"
            )
    if arr.dtype.kind not in "fiu":
        raise ModeswitchError(f"a slot must hold real numbers, got dtype {arr.dtype}")
    if arr.dtype != np.float32:
        arr = arr.astype(np.float32)
    if finite and not math.isfinite(float(arr.sum(dtype=np.float64))):
        raise ModeswitchError(NON_FINITE_SLOT)
    return arr


def step_streams(
    step: Callable[..., bool],
    k_t: Any,
    n_streams: int,
    n_channels: int,
    n_classes: int,
    state: tuple,
) -> np.ndarray:
    """One slot through a compiled step: L(t) as (n_streams, classes) float32. The step tests
    the slot's values itself, before it moves any state, and returns False to refuse them."""
    x = np.ascontiguousarray(check_slot(k_t, n_streams, n_channels, finite=False))
    out = np.empty((n_streams, n_classes), dtype=np.float32)
    if not step(x, *state, out):
        raise ModeswitchError(NON_FINITE_SLOT)
    return out


def check_dataset_matches(
    dataset: Dataset, channels: tuple[str, ...], classes: tuple[str, ...] | None = None
) -> None:
    """The data set must have the model's channels (same names, same order) and known classes."""
    if tuple(dataset.channels) != tuple(channels):
        order = " in another order" if sorted(dataset.channels) == sorted(channels) else ""
        raise ModeswitchError(
            f"the data set's channels {list(dataset.channels)} differ from the "
            f"model's {list(channels)}{order}; expected the model's channels, in its order"
        )
    if classes is not None:
        unknown = sorted(set(dataset.classes) - set(classes))
        if unknown:
            raise ModeswitchError(
                f"the data set has classes {unknown} the model does not know "
                f"(it knows {list(classes)})"
            )


def check_stream_index(stream_index: Any, n_streams: int) -> np.ndarray:
    """The streams ``stream_index`` names (an int or integers), each in [0, n_streams)."""
    index = np.atleast_1d(np.asarray(stream_index))
    if (
        not np.issubdtype(index.dtype, np.integer)
        or np.any(index < 0)
        or np.any(index >= n_streams)
    ):
        raise ModeswitchError(
            f"stream_index must be integers in [0, {n_streams}), got {stream_index!r}"
        )
    return index


def stream_selection(stream_index: Any, n_streams: int) -> slice | np.ndarray:
    """What a streaming recogniser's ``reset(stream_index)`` resets: every stream (None), or
    the checked streams ``stream_index`` names."""
    return slice(None) if stream_index is None else check_stream_index(stream_index, n_streams)
