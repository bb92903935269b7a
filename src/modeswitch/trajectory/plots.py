"""PNG of predictions: the observed, predicted (and executed) and true parts of a few episodes."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from modeswitch.atomic import save_figure
from modeswitch.data import Dataset
from modeswitch.trajectory.evaluate import Predictor, prefix_length

ForwardKinematics = Callable[[np.ndarray], np.ndarray]


def plot_predictions(
    predictor: Predictor,
    dataset: Dataset,
    indices: Sequence[int],
    fraction: float,
    out: str | Path,
    fk: ForwardKinematics | None = None,
    oracle_horizon: bool = True,
    executed: dict[int, np.ndarray] | None = None,
) -> None:
    """One row per episode: predicted channels over time and, when the data has a pen path, the
    pen plane (predicted path by ``fk`` of the predicted joints; ``executed`` paths (3, H) by
    episode index where a closed-loop run exists)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = 2 if dataset.has_ee else 1
    fig, axes = plt.subplots(
        len(indices), columns, figsize=(6 * columns, 3.2 * len(indices)), squeeze=False
    )
    rows = dataset.channel_rows(predictor.channels_, "the trajectory model")
    for row, index in enumerate(indices):
        episode = dataset.episodes[index]
        switch = prefix_length(episode.length, fraction)
        horizon = [episode.length - switch] if oracle_horizon else None
        predicted = predictor.predict_many([episode.k[:, :switch]], [episode.label], horizon)[0]
        _joint_panel(axes[row, 0], episode.k[rows], switch, predicted, predictor.channels_)
        axes[row, 0].set_title(
            f"episode {index} ({episode.label!r}), {fraction:.0%} observed", fontsize=9
        )
        if dataset.has_ee:
            predicted_ee = fk(predicted) if fk is not None else None
            done = None if executed is None else executed.get(index)
            _pen_panel(axes[row, 1], episode.ee, switch, predicted_ee, done)
    axes[0, 0].legend(loc="upper right", fontsize=7)
    if dataset.has_ee:
        axes[0, 1].legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    save_figure(fig, out)
    plt.close(fig)


def _joint_panel(
    ax, true: np.ndarray, switch: int, predicted: np.ndarray, channels: Sequence[str]
) -> None:
    slots = np.arange(true.shape[1])
    future = switch + np.arange(predicted.shape[1])
    # Relative to the first slot: the joints sit at very different angles and move little.
    start = true[:, :1]
    true, predicted = true - start, predicted - start
    for c in range(len(channels)):
        color = f"C{c % 10}"
        ax.plot(
            slots[:switch],
            true[c, :switch],
            color=color,
            lw=1.5,
            label="observed" if c == 0 else None,
        )
        ax.plot(
            slots[switch:],
            true[c, switch:],
            color=color,
            lw=1,
            ls=":",
            label="true" if c == 0 else None,
        )
        ax.plot(
            future,
            predicted[c],
            color=color,
            lw=1.2,
            ls="--",
            label="predicted" if c == 0 else None,
        )
    ax.axvline(switch, color="k", lw=0.6)
    ax.set_xlabel("slot")
    names = ", ".join(channels[:3]) + (" ..." if len(channels) > 3 else "")
    ax.set_ylabel(f"{names} minus value at slot 0")


def _pen_panel(
    ax, ee: np.ndarray, switch: int, predicted: np.ndarray | None, executed: np.ndarray | None
) -> None:
    ax.plot(ee[0, switch:] * 1000, ee[1, switch:] * 1000, color="0.6", lw=1, ls=":", label="true")
    ax.plot(ee[0, :switch] * 1000, ee[1, :switch] * 1000, color="k", lw=1.5, label="observed")
    if executed is not None:
        ax.plot(executed[0] * 1000, executed[1] * 1000, color="C2", lw=1.2, label="executed")
    if predicted is not None:
        ax.plot(
            predicted[0] * 1000,
            predicted[1] * 1000,
            color="C3",
            lw=1.2,
            ls="--",
            label="predicted (FK)",
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
