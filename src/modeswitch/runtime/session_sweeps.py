"""Sweeps of the sessions over the packet loss and over rho (the measured figs. 8 and 9), and
their plots, and one session's timeline."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from modeswitch.atomic import save_figure
from modeswitch.data import Dataset
from modeswitch.runtime.operators import OperatorSkill
from modeswitch.runtime.session_run import run_sessions
from modeswitch.runtime.session_setup import (
    SYSTEMS,
    SessionError,
    SessionExecutor,
    SessionModels,
    SessionReport,
    SessionSetup,
    channel_config,
)
from modeswitch.switching.rules import AUTO, TELE


def _sweep(
    values: Sequence[float],
    name: str,
    setup_at: Callable[[float], SessionSetup],
    sessions: tuple[Dataset, Sequence[int] | np.ndarray, SessionModels, SessionExecutor],
    progress: bool,
) -> dict[str, Any]:
    """Run the sessions at each value (``setup_at(value)``) and collect both systems' rows."""
    out: dict[str, Any] = {name: [float(v) for v in values]}
    per_system: dict[str, dict[str, list[Any]]] = {
        s: {"success": [], "ci95_low": [], "ci95_high": [], "analytic_p_o": [], "comm_load": []}
        for s in SYSTEMS
    }
    for value in tqdm(values, desc=f"sweep over {name}", unit="point", disable=not progress):
        summary = run_sessions(*sessions, setup_at(float(value))).summary
        for s in SYSTEMS:
            row = summary["systems"][s]
            per_system[s]["success"].append(row["success_rate"])
            per_system[s]["ci95_low"].append(row["success_ci95"][0])
            per_system[s]["ci95_high"].append(row["success_ci95"][1])
            per_system[s]["analytic_p_o"].append(row["analytic_p_o"])
            per_system[s]["comm_load"].append(row["comm_load"])
        out["episodes"] = summary["episodes"]
    out.update(per_system)
    return out


def success_vs_loss(
    dataset: Dataset,
    indices: Sequence[int] | np.ndarray,
    models: SessionModels,
    executor: SessionExecutor,
    losses: Sequence[float] = (0.0, 0.01, 0.1, 0.3, 0.5),
    *,
    rho: float = 0.85,
    burst: float | None = None,
    png: str | Path | None = None,
    progress: bool = True,
    setup: SessionSetup | None = None,
    **options: Any,
) -> dict[str, Any]:
    """Measured success of both systems against the packet loss probability (the measured
    counterpart of the paper's fig. 8), with 95 % Wilson intervals and the analytic P_o.
    ``setup`` and ``options`` as ``run_sessions``' (the network is the swept one)."""
    base = SessionSetup.of(setup, **options)
    skill = replace(base.skill or OperatorSkill(), rho=rho)

    def setup_at(loss: float) -> SessionSetup:
        return replace(base, network=channel_config(loss, burst), skill=skill, progress=False)

    out = _sweep(losses, "loss", setup_at, (dataset, indices, models, executor), progress)
    out["rho"] = rho
    if png is not None:
        plot_sweep(out, "loss", png, xlabel="packet loss probability")
    return out


def success_vs_rho(
    dataset: Dataset,
    indices: Sequence[int] | np.ndarray,
    models: SessionModels,
    executor: SessionExecutor,
    rhos: Sequence[float] = (0.5, 0.7, 0.85, 1.0),
    *,
    loss: float = 1e-5,
    png: str | Path | None = None,
    progress: bool = True,
    setup: SessionSetup | None = None,
    **options: Any,
) -> dict[str, Any]:
    """Measured success of both systems against the operator coefficient rho (fig. 9); the
    network is ``setup``'s, or independent loss ``loss`` when it has none."""
    base = SessionSetup.of(setup, **options)
    skill = base.skill or OperatorSkill()
    network = base.network or channel_config(loss)

    def setup_at(rho: float) -> SessionSetup:
        return replace(base, network=network, skill=replace(skill, rho=rho), progress=False)

    out = _sweep(rhos, "rho", setup_at, (dataset, indices, models, executor), progress)
    out["loss"] = float(network.loss.mean_loss_rate)
    if png is not None:
        plot_sweep(out, "rho", png, xlabel="operator coefficient rho")
    return out


def plot_sweep(sweep: dict[str, Any], key: str, path: str | Path, xlabel: str = "") -> None:
    """Measured success (points, 95 % intervals) beside the analytic P_o (lines), both systems."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    x = np.asarray(sweep[key], dtype=float)
    for system, colour in zip(SYSTEMS, ("tab:red", "tab:blue"), strict=True):
        row = sweep[system]
        y = np.asarray(row["success"])
        err = np.abs(np.stack([y - row["ci95_low"], np.asarray(row["ci95_high"]) - y]))
        ax.errorbar(
            x,
            y,
            yerr=err,
            fmt="o",
            color=colour,
            capsize=3,
            label=f"{system}, measured ({sweep['episodes']} episodes)",
        )
        analytic = [np.nan if v is None else v for v in row["analytic_p_o"]]
        ax.plot(x, analytic, "-", color=colour, alpha=0.7, label=f"{system}, analytic P_o")
    ax.set_xlabel(xlabel or key)
    ax.set_ylabel("task success")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)
    plt.close(fig)


def plot_timeline(
    report: SessionReport, path: str | Path, episode: int = 0, system: str = "proposed"
) -> None:
    """One session: mode, packets sent and lost, beliefs L(t), pen path executed vs true."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if system not in report.runs or not 0 <= episode < len(report.episodes):
        raise SessionError(
            f"no session {system!r} #{episode} in this report ({len(report.episodes)} episodes)"
        )
    run, ep = report.runs[system], report.episodes[episode]
    result, execution = run.results[episode], run.executions[episode]
    slots = np.arange(result.slots)
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), height_ratios=(1, 1, 2, 3))
    axes[0].step(slots, result.mode, where="post", label="operator side")
    axes[0].step(
        np.arange(result.robot_mode.size),
        result.robot_mode,
        where="post",
        linestyle="--",
        label="robot",
    )
    axes[0].set_yticks([TELE, AUTO], ["tele", "auto"])
    axes[0].legend(fontsize=8, loc="upper right")
    sent, lost = result.sent, result.sent & ~result.delivered
    axes[1].vlines(slots[sent & ~lost], 0, 1, color="tab:green", linewidth=0.5, label="delivered")
    axes[1].vlines(slots[lost], 0, 1, color="tab:red", linewidth=1.0, label="lost")
    axes[1].set_yticks([])
    axes[1].legend(fontsize=8, loc="upper right")
    axes[1].set_ylabel("packets")
    for k, name in enumerate(report.classes):
        axes[2].plot(slots, result.beliefs[:, k], label=f"L({name})")
    for e in result.events:
        axes[2].axvline(e.slot, color="grey", linestyle=":", linewidth=0.8)
    axes[2].set_ylabel("belief")
    axes[2].set_xlabel("slot")
    axes[2].legend(fontsize=8, ncol=len(report.classes), loc="upper left")
    pen = ep.pen_down if ep.pen_down is not None else np.ones(ep.length, dtype=bool)
    axes[3].plot(*ep.ee[:2, pen], ".", markersize=2, color="black", label="true path")
    contact = (
        execution.pen_contact
        if execution.pen_contact is not None
        else np.ones(execution.ee.shape[1], dtype=bool)
    )
    axes[3].plot(
        *execution.ee[:2, contact],
        ".",
        markersize=2,
        color="tab:orange",
        label="executed (in contact)",
    )
    axes[3].set_aspect("equal")
    axes[3].legend(fontsize=8)
    verdict = "success" if run.success[episode] else "failure"
    axes[0].set_title(
        f"{system}: episode {int(report.indices[episode])} ('{ep.label}'), "
        f"{result.packets_sent}/{result.slots} packets, {verdict}"
    )
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
