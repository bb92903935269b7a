"""The accuracy-vs-observation-length figure (the paper's Fig. 3) with the std band."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.atomic import save_figure
from modeswitch.errors import ModeswitchError

# what each field holds: fractions, and observation lengths in per cent of the task
_RANGES = {"observation_pct": (0.0, 100.0), "accuracy_mean": (0.0, 1.0), "error_mean": (0.0, 1.0)}


def _numbers(data: dict[str, Any], key: str, path: Path) -> np.ndarray:
    low, high = _RANGES.get(key, (0.0, 1.0))
    values = data[key]
    if not isinstance(values, list) or not values or not all(_within(v, low, high) for v in values):
        raise ModeswitchError(
            f"{path}: field {key!r} must be a non-empty list of numbers in [{low:g}, {high:g}]"
        )
    return np.asarray(values, dtype=float)


def _within(value: Any, low: float, high: float) -> bool:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return low <= float(value) <= high  # NaN fails; an integer beyond float overflows
    except OverflowError:
        return False


def read_accuracy_json(path: str | Path) -> dict[str, Any]:
    """Read an ``intent eval`` result (accuracy_*) or an eps_c curve (error_*) as accuracy."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ModeswitchError(f"{path}: no such results file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModeswitchError(f"{path}: not valid JSON ({exc})") from None
    except RecursionError:
        raise ModeswitchError(f"{path}: not valid JSON (nested too deeply)") from None
    if not isinstance(data, dict) or "observation_pct" not in data:
        raise ModeswitchError(
            f"{path}: field 'observation_pct' is missing; expected the output "
            "of 'modeswitch intent eval --out' or an eps_c curve"
        )
    if "accuracy_mean" in data:
        mean = _numbers(data, "accuracy_mean", path)
    elif "error_mean" in data:
        mean = 1.0 - _numbers(data, "error_mean", path)
    else:
        raise ModeswitchError(f"{path}: needs field 'accuracy_mean' or 'error_mean'")
    std_key = "accuracy_std" if "accuracy_std" in data else "error_std"
    std = _numbers(data, std_key, path) if std_key in data else np.zeros_like(mean)
    pct = _numbers(data, "observation_pct", path)
    if not (pct.shape == mean.shape == std.shape) or pct.ndim != 1:
        raise ModeswitchError(f"{path}: observation_pct, mean and std must be lists of one length")
    return {
        "observation_pct": pct,
        "accuracy_mean": mean,
        "accuracy_std": std,
        "label": str(data.get("source", path.stem)),
    }


def plot_accuracy(curves: list[dict[str, Any]], out: str | Path, paper_line: bool = True) -> None:
    """Accuracy (%) against observation length (% of task), one line and band per curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for curve in curves:
        x = curve["observation_pct"]
        m, s = 100 * curve["accuracy_mean"], 100 * curve["accuracy_std"]
        ax.plot(x, m, marker="o", label=curve["label"])
        ax.fill_between(x, np.clip(m - s, 0, 100), np.clip(m + s, 0, 100), alpha=0.25)
    if paper_line:
        ax.axhline(90, color="grey", linestyle=":", linewidth=1, label="90 % (paper, from 60 %)")
    ax.set_xlabel("observation length (% of task)")
    ax.set_ylabel("accuracy (%)")
    ax.set_ylim(0, 101)
    ax.set_xlim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("User intention recognition accuracy")
    save_figure(fig, out)
    plt.close(fig)
