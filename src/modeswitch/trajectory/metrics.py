"""Trajectory errors: the relative RMSE (RRMSE) of docs/metrics.md and the duration error."""

from __future__ import annotations

import numpy as np

from modeswitch.errors import ModeswitchError

NORMALISERS = ("episode_range", "episode_std")


def channel_scale(true_episode: np.ndarray, normaliser: str = "episode_range") -> np.ndarray:
    """Per-channel scale (C,) of the whole true episode (C, T): its range or its std."""
    if normaliser == "episode_range":
        return np.ptp(true_episode, axis=1)
    if normaliser == "episode_std":
        return np.std(true_episode, axis=1)
    raise ModeswitchError(f"normaliser must be one of {NORMALISERS}, got {normaliser!r}")


def align_to_horizon(predicted: np.ndarray, horizon: int) -> np.ndarray:
    """A prediction of any length compared slot by slot with a true remainder of ``horizon``
    slots: a longer one is cut, a shorter one holds its final value (the robot stops there)."""
    if predicted.shape[1] >= horizon:
        return predicted[:, :horizon]
    hold = np.repeat(predicted[:, -1:], horizon - predicted.shape[1], axis=1)
    return np.concatenate([predicted, hold], axis=1)


def rrmse(predicted: np.ndarray, true_remainder: np.ndarray, scale: np.ndarray) -> float:
    """RRMSE in %: mean over channels of RMSE_c / scale_c over the predicted horizon.

    Channels whose scale is zero (they never move in the episode) are left out; if every channel
    is constant the error is relative to 1.
    """
    predicted = align_to_horizon(np.asarray(predicted, dtype=np.float64), true_remainder.shape[1])
    rmse = np.sqrt(np.mean((predicted - true_remainder) ** 2, axis=1))
    moving = scale > 0
    if not np.any(moving):
        return float(100.0 * np.mean(rmse))
    return float(100.0 * np.mean(rmse[moving] / scale[moving]))


def duration_error(
    predicted_horizon: np.ndarray, true_horizon: np.ndarray, total_length: np.ndarray
) -> dict[str, float]:
    """Mean absolute error of the remaining duration: slots, % of the true remaining duration
    and % of the task's length; and the mean signed error (bias) in slots."""
    true_horizon = np.asarray(true_horizon, dtype=np.float64)
    diff = np.abs(np.asarray(predicted_horizon, dtype=np.float64) - true_horizon)
    return {
        "mae_slots": float(np.mean(diff)),
        "mae_pct_of_remaining": float(100.0 * np.mean(diff / true_horizon)),
        "mae_pct_of_task": float(100.0 * np.mean(diff / total_length)),
        "bias_slots": float(np.mean(np.asarray(predicted_horizon, float) - true_horizon)),
    }
