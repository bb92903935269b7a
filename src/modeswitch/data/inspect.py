"""Summaries and pictures of a data set."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.atomic import save_figure
from modeswitch.data.format import Dataset
from modeswitch.errors import renamed

FORCE_CHANNELS = ("fx", "fy", "fz")


def summarise(dataset: Dataset) -> dict[str, Any]:
    """The ``dataset inspect --json`` object."""
    lengths = dataset.lengths
    counts = Counter(e.label for e in dataset)
    periods = sorted({round(e.slot_period_s, 9) for e in dataset})
    summary: dict[str, Any] = {
        "episodes": len(dataset),
        "classes": {name: counts[name] for name in dataset.classes},
        "channels": list(dataset.channels),
        "slot_period_s": periods[0] if len(periods) == 1 else periods,
        "length": {
            "mean": float(lengths.mean()),
            "min": int(lengths.min()),
            "max": int(lengths.max()),
            "total": int(lengths.sum()),
        },
        "has_ee": dataset.has_ee,
        "task_set": dataset.metadata.get("task_set"),
        "operators": dict(Counter(e.operator for e in dataset).most_common(10)),
    }
    force = pen_force_summary(dataset)
    if force is not None:
        summary["force_n"] = force
    return summary


summarize = renamed(summarise, "summarize")  # the spelling before #18


def pen_force_summary(dataset: Dataset) -> dict[str, float] | None:
    """Range of the wrist force magnitude while the pen is down (None without force channels)."""
    if not all(c in dataset.channels for c in FORCE_CHANNELS):
        return None
    rows = [dataset.channels.index(c) for c in FORCE_CHANNELS]
    magnitudes = []
    for e in dataset:
        mask = e.pen_down if e.pen_down is not None else np.ones(e.length, dtype=bool)
        magnitudes.append(np.linalg.norm(e.k[rows][:, mask], axis=0))
    f = np.concatenate(magnitudes)
    if f.size == 0:
        return None
    p5, p50, p95 = np.percentile(f, [5, 50, 95])
    return {
        "min": float(f.min()),
        "p5": float(p5),
        "median": float(p50),
        "p95": float(p95),
        "max": float(f.max()),
    }


def format_summary(summary: dict[str, Any]) -> str:
    lines = [
        f"episodes: {summary['episodes']}",
        "classes:  " + ", ".join(f"{k} ({v})" for k, v in summary["classes"].items()),
        f"channels: {len(summary['channels'])} ({', '.join(summary['channels'][:8])}"
        f"{', ...' if len(summary['channels']) > 8 else ''})",
        f"slot:     {summary['slot_period_s']} s",
        "length:   mean {mean:.1f}, min {min}, max {max}, total {total} slots".format(
            **summary["length"]
        ),
    ]
    if "force_n" in summary:
        lines.append(
            "pen force (N, pen down): median {median:.2f}, p5-p95 {p5:.2f}-{p95:.2f}, "
            "max {max:.2f}".format(**summary["force_n"])
        )
    return "\n".join(lines)


def plot_dataset(
    dataset: Dataset, out_dir: str | Path, per_class: int = 8, episode: int = 0
) -> list[Path]:
    """Write letters.png (paths as drawn, per class) and channels.png (one episode over time)."""
    import matplotlib

    matplotlib.use("Agg")
    out_dir = Path(out_dir)
    written = []
    if dataset.has_ee:
        written.append(_plot_paths(dataset, out_dir / "letters.png", per_class))
    written.append(_plot_channels(dataset, out_dir / "channels.png", episode))
    return written


def _plot_paths(dataset: Dataset, target: Path, per_class: int) -> Path:
    import matplotlib.pyplot as plt

    classes = dataset.classes
    fig, axes = plt.subplots(
        len(classes), per_class, figsize=(1.4 * per_class, 1.5 * len(classes)), squeeze=False
    )
    shown = {name: [e for e in dataset if e.label == name][:per_class] for name in classes}
    episodes = [e for members in shown.values() for e in members]
    half = 100 * max(np.abs(e.ee[:2] - _centre(e)[:, None]).max() for e in episodes)
    for row, name in enumerate(classes):
        for col in range(per_class):
            ax = axes[row, col]
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_aspect("equal")
            ax.set_xlim(-half, half)
            ax.set_ylim(-half, half)
            if col < len(shown[name]):
                _draw_path(ax, shown[name][col])
            else:
                ax.axis("off")
            if col == 0:
                ax.set_ylabel(name, rotation=0, labelpad=14, fontsize=12)
    fig.suptitle(
        f"Paths drawn by the end effector, common scale: each box is {2 * half:.1f} cm "
        "wide (ink: pen down; grey: pen lifted)",
        fontsize=9,
    )
    save_figure(fig, target)
    plt.close(fig)
    return target


def _centre(episode: Any) -> np.ndarray:
    """Centre of the episode's bounding box in the paper plane."""
    return (episode.ee[:2].min(axis=1) + episode.ee[:2].max(axis=1)) / 2


def _draw_path(ax: Any, episode: Any) -> None:
    x, y = episode.ee[:2] - _centre(episode)[:, None]
    down = episode.pen_down if episode.pen_down is not None else np.ones(episode.length, bool)
    ax.plot(x * 100, y * 100, color="0.8", lw=0.6)
    ink_x, ink_y = np.where(down, x, np.nan) * 100, np.where(down, y, np.nan) * 100
    ax.plot(ink_x, ink_y, color="navy", lw=1.2)


def _channel_groups(channels: tuple[str, ...]) -> list[tuple[str, list[int]]]:
    groups: dict[str, list[int]] = {}
    for i, name in enumerate(channels):
        prefix = name.rstrip("0123456789xyz") or name
        groups.setdefault(prefix, []).append(i)
    return list(groups.items())[:8]


def _plot_channels(dataset: Dataset, target: Path, index: int) -> Path:
    import matplotlib.pyplot as plt

    episode = dataset[index]
    groups = _channel_groups(dataset.channels)
    units = dataset.metadata.get("units", {})
    fig, axes = plt.subplots(
        len(groups), 1, figsize=(9, 1.7 * len(groups)), sharex=True, squeeze=False
    )
    for ax, (prefix, rows) in zip(axes[:, 0], groups, strict=True):
        for r in rows:
            ax.plot(episode.t, episode.k[r], lw=0.9, label=dataset.channels[r])
        unit = units.get(dataset.channels[rows[0]], "")
        ax.set_ylabel(f"{prefix}" + (f" [{unit}]" if unit else ""))
        ax.legend(fontsize=6, ncol=min(len(rows), 7), loc="upper right")
        if episode.pen_down is not None:
            ax.fill_between(
                episode.t,
                0,
                1,
                where=~episode.pen_down,
                color="0.9",
                transform=ax.get_xaxis_transform(),
                zorder=-1,
            )
    axes[-1, 0].set_xlabel("time [s] (shaded: pen lifted)")
    fig.suptitle(f"Episode {index}: task {episode.label!r}, operator {episode.operator}")
    save_figure(fig, target)
    plt.close(fig)
    return target
