"""Channel selection, prefix resampling, remainder targets and their reconstruction.

The predictors see the observed prefix resampled to a fixed number of points and predict the
remainder at fixed phases of the remaining time, as offsets from the last observed value; the
remainder of H slots is rebuilt from those points by a cubic spline (docs/trajectory.md).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.interpolate import CubicSpline

from modeswitch.data import Dataset
from modeswitch.errors import ModeswitchError


def select_channels(all_channels: Sequence[str], wanted: Sequence[str] | None = None) -> list[str]:
    """The channels to predict: ``wanted`` by name, else those starting with 'q', else all."""
    all_channels = list(all_channels)
    if wanted is None:
        joints = [c for c in all_channels if c.startswith("q")]
        return joints or all_channels
    missing = [c for c in wanted if c not in all_channels]
    if missing:
        raise ModeswitchError(
            f"channels {missing} are not in the data set's channels {all_channels}"
        )
    if not wanted:
        raise ModeswitchError("at least one channel must be predicted")
    if repeated := sorted({c for c in wanted if list(wanted).count(c) > 1}):
        raise ModeswitchError(f"channels {repeated} are named twice; expected each once")
    return list(wanted)


def episode_arrays(dataset: Dataset, channels: Sequence[str]) -> list[np.ndarray]:
    """The selected channels of every episode, (channels, time) float64."""
    index = dataset.channel_rows(channels, "the trajectory predictor")
    return [np.asarray(e.k[index], dtype=np.float64) for e in dataset.episodes]


def gather_linear(x: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Linear interpolation of x (N, C, T) at fractional slot positions (N, P) -> (N, C, P)."""
    limit = x.shape[2] - 1
    pos = np.clip(positions, 0.0, limit)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, limit)
    w = (pos - lo)[:, None, :]
    take = np.take_along_axis
    x_lo = take(x, np.broadcast_to(lo[:, None, :], (x.shape[0], x.shape[1], lo.shape[1])), 2)
    x_hi = take(x, np.broadcast_to(hi[:, None, :], (x.shape[0], x.shape[1], hi.shape[1])), 2)
    return x_lo * (1.0 - w) + x_hi * w


def pad(arrays: Sequence[np.ndarray]) -> np.ndarray:
    """Stack (C, T_i) arrays into (N, C, max T), padding each with its last value."""
    longest = max(a.shape[1] for a in arrays)
    out = np.empty((len(arrays), arrays[0].shape[0], longest), dtype=np.float64)
    for i, a in enumerate(arrays):
        out[i, :, : a.shape[1]] = a
        out[i, :, a.shape[1] :] = a[:, -1:]
    return out


def prefix_points(padded: np.ndarray, prefix_len: np.ndarray, n_points: int) -> np.ndarray:
    """The first prefix_len slots of each case resampled to n_points (N, C, n_points)."""
    grid = np.linspace(0.0, 1.0, n_points)[None, :]
    return gather_linear(padded, grid * (prefix_len[:, None] - 1.0))


def recent_slots(padded: np.ndarray, prefix_len: np.ndarray, n_slots: int) -> np.ndarray:
    """The last n_slots observed slots at full resolution (N, C, n_slots); a prefix shorter
    than that repeats its first slot."""
    back = np.arange(n_slots - 1, -1, -1, dtype=np.float64)[None, :]
    return gather_linear(padded, np.maximum(prefix_len[:, None] - 1.0 - back, 0.0))


def remainder_phases(n_points: int) -> np.ndarray:
    """Phases of the remaining time at which the remainder is predicted: (1/R, 2/R, ..., 1)."""
    return np.arange(1, n_points + 1, dtype=np.float64) / n_points


def remainder_points(
    padded: np.ndarray, prefix_len: np.ndarray, horizon: np.ndarray, n_points: int
) -> np.ndarray:
    """The true remainder at its phases, as offsets from the last observed slot (N, C, R)."""
    last = (prefix_len - 1.0)[:, None]
    positions = last + remainder_phases(n_points)[None, :] * horizon[:, None]
    values = gather_linear(padded, positions)
    anchor = gather_linear(padded, last)
    return values - anchor


def rebuild_remainder(offsets: np.ndarray, last_value: np.ndarray, horizon: int) -> np.ndarray:
    """H slots (C, H) from offsets (C, R) at the remainder phases, starting at ``last_value``."""
    n_points = offsets.shape[1]
    knots = np.concatenate([[0.0], remainder_phases(n_points)])
    values = np.concatenate([np.zeros((offsets.shape[0], 1)), offsets], axis=1)
    spline = CubicSpline(knots, values, axis=1)
    slots = np.arange(1, horizon + 1, dtype=np.float64) / horizon
    return last_value[:, None] + spline(slots)


def derive_rates(
    observed_q: np.ndarray, predicted_q: np.ndarray, slot_period_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Velocities and accelerations (C, H) of the predicted positions by central differences.

    The last observed slots are prepended so the first predicted slot's rates are continuous
    with the observed motion.
    """
    context = min(3, observed_q.shape[1])
    joined = np.concatenate([observed_q[:, -context:], predicted_q], axis=1)
    v = np.gradient(joined, slot_period_s, axis=1)
    a = np.gradient(v, slot_period_s, axis=1)
    return v[:, context:], a[:, context:]


def rate_channel_names(
    position_channels: Sequence[str], all_channels: Sequence[str]
) -> dict[str, tuple[str, str]]:
    """For each predicted 'q<i>' whose 'v<i>' and 'a<i>' exist in the data: its rate channels."""
    out = {}
    for name in position_channels:
        if name.startswith("q"):
            suffix = name[1:]
            v, a = f"v{suffix}", f"a{suffix}"
            if v in all_channels and a in all_channels:
                out[name] = (v, a)
    return out
