"""The paper's analytic evaluation (its figs. 6-9) from the measured error curves.

A task that spends the fraction P_t of its slots in teleoperation and then finishes in autonomous
mode switches at observation fraction x = P_t, so

    P_o(P_t) = P_t P_mu + (1 - P_t) P_sigma(x = P_t),   D(P_t) = P_t b  (bits/slot),

with P_mu = (1 - eps_q)(1 - eps_d) rho and P_sigma(x) = ((1 - eps_c(x)) + eps_c(x)(1 - eps_f))
(1 - eps_t(x)). Conventional teleoperation is P_t = 1: P_o = P_mu, D = b.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.atomic import save_figure
from modeswitch.completion import CompletionModel

P_TELE_GRID = np.round(np.linspace(0.05, 1.0, 20), 4)
RHO_VALUES = (0.7, 0.8, 0.85, 0.9, 0.95)
LOSS_GRID = np.logspace(-5, -0.5, 19)
RHO_GRID = np.round(np.linspace(0.5, 1.0, 11), 4)


def proposed_success(model: CompletionModel, p_tele: np.ndarray | float) -> np.ndarray:
    """P_o of a task teleoperated for the first fraction ``p_tele`` and autonomous after it."""
    p = np.asarray(p_tele, dtype=float)
    return np.asarray(model.success_probability(p, p), dtype=float)


def sweep_p_tele(model: CompletionModel, bits_per_slot: float = 256.0) -> dict[str, Any]:
    """Fig. 6: P_o and communication load against P_t."""
    p_o = proposed_success(model, P_TELE_GRID)
    best = int(np.argmax(p_o))
    return {
        "p_tele": P_TELE_GRID.tolist(),
        "task_completion_probability": p_o.tolist(),
        "communication_load_bits_per_slot": (P_TELE_GRID * bits_per_slot).tolist(),
        "conventional_task_completion_probability": model.conventional_success_probability(),
        "conventional_load_bits_per_slot": bits_per_slot,
        "best_p_tele": float(P_TELE_GRID[best]),
        "best_task_completion_probability": float(p_o[best]),
        "rho": model.rho,
        "eps_d": model.eps_d,
        "eps_q": model.eps_q,
        "bits_per_slot": bits_per_slot,
    }


def sweep_rho_curves(model: CompletionModel) -> dict[str, Any]:
    """Fig. 7: P_o against P_t for several operator coefficients."""
    curves = {
        f"{rho:g}": proposed_success(replace(model, rho=rho), P_TELE_GRID).tolist()
        for rho in RHO_VALUES
    }
    return {
        "p_tele": P_TELE_GRID.tolist(),
        "rho_values": list(RHO_VALUES),
        "task_completion_probability": curves,
    }


def sweep_packet_loss(model: CompletionModel, p_tele: float = 0.7) -> dict[str, Any]:
    """Fig. 8: P_o against the packet loss (decoding error) probability."""
    proposed = [float(proposed_success(replace(model, eps_d=e), p_tele)) for e in LOSS_GRID]
    conventional = [replace(model, eps_d=e).conventional_success_probability() for e in LOSS_GRID]
    return {
        "packet_loss_probability": LOSS_GRID.tolist(),
        "p_tele": p_tele,
        "proposed": proposed,
        "conventional": conventional,
        "rho": model.rho,
    }


def sweep_operator(model: CompletionModel, p_tele: float = 0.7) -> dict[str, Any]:
    """Fig. 9: P_o against the operator coefficient rho."""
    proposed = [float(proposed_success(replace(model, rho=r), p_tele)) for r in RHO_GRID]
    conventional = [replace(model, rho=r).conventional_success_probability() for r in RHO_GRID]
    return {
        "rho": RHO_GRID.tolist(),
        "p_tele": p_tele,
        "proposed": proposed,
        "conventional": conventional,
        "eps_d": model.eps_d,
    }


def analytic_results(model: CompletionModel, bits_per_slot: float = 256.0) -> dict[str, Any]:
    return {
        "fig6": sweep_p_tele(model, bits_per_slot),
        "fig7": sweep_rho_curves(model),
        "fig8": sweep_packet_loss(model),
        "fig9": sweep_operator(model),
    }


def plot_analytic(
    variants: dict[str, dict[str, Any]], out_dir: Path, psi: float = 0.85
) -> dict[str, Path]:
    """Figs. 6-9, one line style per variant (e.g. the eps_t mappings ``rrmse`` and
    ``executed``), each the output of ``analytic_results``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = next(iter(variants.values()))
    styles = ("-", "--", ":", "-.")
    paths = {}
    fig, ax = plt.subplots(figsize=(6, 4))
    for (name, res), ls in zip(variants.items(), styles, strict=False):
        ax.plot(
            res["fig6"]["p_tele"],
            res["fig6"]["task_completion_probability"],
            "o",
            ls=ls,
            color="C0",
            ms=4,
            label=f"P_o, proposed (eps_t: {name})",
        )
    ax.axhline(
        first["fig6"]["conventional_task_completion_probability"],
        color="C2",
        ls=":",
        label="P_o, conventional teleoperation",
    )
    ax.axhline(psi, color="0.5", ls="--", lw=0.8, label=f"ψ = {psi}")
    ax.set_xlabel("P_t, probability of teleoperation mode")
    ax.set_ylabel("task completion probability P_o")
    load_ax = ax.twinx()
    load_ax.plot(
        first["fig6"]["p_tele"],
        first["fig6"]["communication_load_bits_per_slot"],
        "s-",
        color="C3",
        ms=3,
        label="communication load",
    )
    load_ax.set_ylabel("communication load D [bits/slot]", color="C3")
    lines = ax.get_legend_handles_labels()[0] + load_ax.get_legend_handles_labels()[0]
    ax.legend(lines, [h.get_label() for h in lines], fontsize=7, loc="lower right")
    f6 = first["fig6"]
    ax.set_title(
        f"ρ = {f6['rho']}, b = {f6['bits_per_slot']:g} bits/slot, ε_d = ε_q = {f6['eps_d']:g}",
        fontsize=9,
    )
    paths["fig6"] = _save(fig, out_dir / "fig6_completion_and_load_vs_pt.png")

    fig, ax = plt.subplots(figsize=(6, 4))
    for (name, res), ls in zip(variants.items(), styles, strict=False):
        for c, (rho, values) in enumerate(res["fig7"]["task_completion_probability"].items()):
            ax.plot(
                res["fig7"]["p_tele"],
                values,
                "o",
                ls=ls,
                ms=3,
                color=f"C{c}",
                label=f"ρ = {rho} ({name})",
            )
    ax.set_xlabel("P_t, probability of teleoperation mode")
    ax.set_ylabel("task completion probability P_o")
    ax.legend(fontsize=6, ncol=2)
    ax.set_title("Task completion vs P_t for several operator coefficients", fontsize=9)
    paths["fig7"] = _save(fig, out_dir / "fig7_completion_vs_pt_rho.png")

    for key, xkey, xlabel, log, filename in (
        (
            "fig8",
            "packet_loss_probability",
            "packet loss probability ε_d",
            True,
            "fig8_completion_vs_loss.png",
        ),
        ("fig9", "rho", "operator experience coefficient ρ", False, "fig9_completion_vs_rho.png"),
    ):
        fig, ax = plt.subplots(figsize=(6, 4))
        for (name, res), ls in zip(variants.items(), styles, strict=False):
            ax.plot(
                res[key][xkey],
                res[key]["proposed"],
                "o",
                ls=ls,
                color="C0",
                ms=4,
                label=f"proposed (eps_t: {name})",
            )
        ax.plot(
            first[key][xkey],
            first[key]["conventional"],
            "s--",
            color="C2",
            ms=4,
            label="conventional teleoperation",
        )
        if log:
            ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("task completion probability P_o")
        ax.set_title(f"P_t = {first[key]['p_tele']}", fontsize=9)
        ax.legend(fontsize=8)
        paths[key] = _save(fig, out_dir / filename)
    return paths


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    save_figure(fig, path)
    plt.close(fig)
    return path
