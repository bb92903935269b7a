"""Figures of the switching agent: the training curve and one task example (paper figs 4, 5)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.atomic import save_figure


def plot_training_curve(log: list[dict[str, float]], path: str | Path, psi: float = 0.85) -> None:
    """Task completion probability of finished training episodes against env steps."""
    import matplotlib.pyplot as plt

    log = [{k: np.nan if v is None else v for k, v in row.items()} for row in log]  # JSON null
    steps = np.array([row["step"] for row in log], dtype=float)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(6.5, 5.5), sharex=True)
    ax.plot(steps, [row["P_o"] for row in log], label="training episodes (mean $P^o$)")
    if any("task_success" in row for row in log):
        ax.plot(
            steps,
            [row.get("task_success", np.nan) for row in log],
            label="training episodes (task success)",
        )
    greedy = [row for row in log if np.isfinite(row.get("greedy_task_success", np.nan))]
    if greedy:
        ax.plot(
            [r["step"] for r in greedy],
            [r["greedy_task_success"] for r in greedy],
            "s-",
            label="greedy, training episodes (task success)",
        )
    if any("eval_task_completion_probability" in row for row in log):
        rows = [row for row in log if "eval_task_completion_probability" in row]
        ax.plot(
            [r["step"] for r in rows],
            [r["eval_task_completion_probability"] for r in rows],
            "o-",
            label="greedy, held-out (mean $P^o$)",
        )
    ax.axhline(psi, color="k", ls="--", lw=1, label=rf"$\psi$ = {psi}")
    ax.set_ylabel("task completion probability")
    ax.legend(loc="lower right", fontsize=8)
    ax2.plot(
        steps,
        [row["load_reduction"] for row in log],
        color="tab:green",
        label="load reduction 1 - d/Z",
    )
    ax2.plot(steps, [row["epsilon"] for row in log], color="tab:gray", ls=":", label="epsilon")
    ax2.set_xlabel("environment steps")
    ax2.legend(loc="lower right", fontsize=8)
    fig.suptitle("DQN training")
    save_figure(fig, path)
    plt.close(fig)


def plot_task_example(trace: dict[str, Any], path: str | Path, slot_period_s: float = 0.01) -> None:
    """Mode over time with switches and error-detection fallbacks, the beliefs below."""
    import matplotlib.pyplot as plt

    mode = trace["mode"]
    z = mode.size
    pct = 100 * (np.arange(z) + 1) / z
    fig, (ax, ax2) = plt.subplots(
        2, 1, figsize=(7, 5), sharex=True, gridspec_kw={"height_ratios": [1, 2]}
    )
    ax.step(pct, mode, where="post", color="tab:blue")
    falls = np.flatnonzero(trace["fallback"])
    ax.plot(pct[falls], np.ones(falls.size), "rv", ms=6, label="error-detection fallback")
    ax.set_yticks([0, 1], ["tele", "auto"])
    summary = trace["summary"]
    ax.set_title(
        f"task '{trace['classes'][trace['label']]}': load reduction "
        f"{summary['load_reduction']:.0%}, P_o {summary['P_o']:.3f}, "
        f"{summary['switches']} switches, {summary['fallbacks']} fallbacks",
        fontsize=9,
    )
    if falls.size:
        ax.legend(loc="upper left", fontsize=8)
    beliefs = trace["beliefs"]
    for c in range(beliefs.shape[1]):
        lw = 2.2 if c == trace["label"] else 1.0
        ax2.plot(pct, beliefs[:, c], lw=lw, label=f"L: {trace['classes'][c]}")
    ax2.set_xlabel(f"observation length (% of the task, {z} slots of {slot_period_s * 1e3:g} ms)")
    ax2.set_ylabel("belief")
    ax2.legend(loc="center right", fontsize=8)
    save_figure(fig, path)
    plt.close(fig)
