"""A session run's JSON summary: measured load and success per system, the analytic P_o beside
them (the completion model at the run's network and rho), detection delays, the cell analysis.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from modeswitch.completion import CompletionModel, teleoperation_success
from modeswitch.runtime.cell import TracePool, analyse_cell
from modeswitch.runtime.config import FAILSAFE_KINDS
from modeswitch.runtime.pipeline import ControlResult
from modeswitch.runtime.session_setup import SessionReport, SessionSetup, SystemRun
from modeswitch.stats import binomial_interval
from modeswitch.switching.rules import AUTO, FALLBACK_EVENTS, TELE, judged_switch


def summarise(report: SessionReport, setup: SessionSetup) -> dict[str, Any]:
    """The run's summary; ``setup`` as ``SessionSetup.resolved`` made it."""
    network, skill, completion = setup.network, setup.skill, setup.completion
    assert network is not None and skill is not None
    eps_d = float(network.loss.mean_loss_rate)
    eps_q = float(network.delay_violation_probability)
    systems = {}
    for name, run in report.runs.items():
        systems[name] = _system_summary(report, run, setup.bits_per_slot)
        systems[name]["analytic_p_o"] = _analytic(name, run, completion, skill.rho, eps_d, eps_q)
    summary = {
        "episodes": len(report.episodes),
        "indices": report.indices.tolist(),
        "seed": setup.seed,
        "criterion": next(iter(report.runs.values())).criterion,
        "rho": skill.rho,
        "operator_failures": int(report.errors.failed.sum()),
        "network": {
            "loss_model": type(network.loss).__name__,
            "mean_loss_rate": eps_d,
            "latency_slots": network.latency_slots,
            "max_jitter_slots": len(network.jitter_pmf) - 1,
            "delay_bound_slots": network.delay_bound_slots,
            "eps_q": eps_q,
        },
        "systems": systems,
    }
    if set(systems) == {"conventional", "proposed"}:
        summary.update(_comparison(report, setup, systems["conventional"], systems["proposed"]))
    return summary


def _comparison(
    report: SessionReport, setup: SessionSetup, conv: dict[str, Any], prop: dict[str, Any]
) -> dict[str, Any]:
    """The proposed system against the conventional one: the load saved and the cell."""
    pools = {name: _trace_pool(run.results) for name, run in report.runs.items()}
    cell = analyse_cell(
        pools["proposed"], pools["conventional"], total_bandwidth_hz=setup.cell_bandwidth_hz
    ).to_dict()
    cell.update(_successful_operators(cell, conv["success_rate"], prop["success_rate"]))
    return {
        "load_reduction": 1.0 - prop["comm_load"] / conv["comm_load"] if conv["comm_load"] else 0.0,
        "cell": cell,
    }


def _successful_operators(
    cell: dict[str, Any], conventional_success: float, proposed_success: float
) -> dict[str, Any]:
    """Operators a cell sustains whose tasks also succeed: sustained operators times each
    system's measured success rate (a cell full of failing tasks serves no one)."""
    conv = cell["conventional"]["max_operators"] * conventional_success
    prop = cell["switching"]["max_operators"] * proposed_success
    return {
        "successful_operators": {"conventional": conv, "switching": prop},
        "successful_gain": prop / conv if conv > 0 else None,
    }


def _system_summary(report: SessionReport, run: SystemRun, bits_per_slot: int) -> dict[str, Any]:
    n = len(run.results)
    sent = sum(r.packets_sent for r in run.results)
    slots = sum(r.slots for r in run.results)
    delivered = sum(int((r.sent & r.delivered).sum()) for r in run.results)
    successes = int(run.success.sum())
    low, high = binomial_interval(successes, n, z=1.96)
    delays, undetected, wrong = detection_delays(report, run)
    counts = {
        kind: sum(1 for r in run.results for e in r.events if e.kind == kind)
        for kind in ("switch", "switch_back", "detection_fallback", *FAILSAFE_KINDS)
    }
    return {
        "packets_sent": int(sent),
        "slots": int(slots),
        "comm_load": sent / slots,
        "bits_per_slot": sent / slots * bits_per_slot,
        "packets_delivered": int(delivered),
        "measured_loss_rate": 1 - delivered / sent if sent else 0.0,
        "criterion": run.criterion,
        "success_rate": successes / n,
        "success_ci95": [low, high],
        "successes": successes,
        "success_rate_strict": float(np.mean(run.success_strict))
        if run.success_strict is not None
        else successes / n,
        "path_failures": int(sum(not c.success for c in run.checks)),
        "letter_failures": None
        if run.task_checks is None
        else int(sum(not c.success for c in run.task_checks)),
        "operator_errors_reaching_robot": int(run.operator_error_reached.sum()),
        "switches_per_episode": counts["switch"] / n,
        "fallbacks_per_episode": (counts["detection_fallback"] + counts["switch_back"]) / n,
        "failsafe_events": {k: counts[k] for k in FAILSAFE_KINDS},
        "lost_switch_commands": _lost_switches(run.results),
        "wrong_switches": wrong,
        "wrong_switches_undetected": undetected,
        "detection_delay_slots_mean": float(np.mean(delays)) if delays else None,
        "detection_delay_slots_median": float(np.median(delays)) if delays else None,
        "teleoperated_fraction": float(np.mean([np.mean(r.mode == TELE) for r in run.results])),
    }


def detection_delays(report: SessionReport, run: SystemRun) -> tuple[list[int], int, int]:
    """Slots from each switch (or re-plan) on a wrong intention to the next return to
    teleoperation or re-plan; a re-plan commits to an intention as a switch does."""
    back = {"switch_back", "detection_fallback", *FAILSAFE_KINDS}
    delays, undetected, wrong = [], 0, 0
    for episode, result in zip(report.episodes, run.results, strict=True):
        label = report.classes.index(episode.label)
        pending: int | None = None
        for event in result.events:
            if event.kind in back | {"replan"} and pending is not None:
                delays.append(event.slot - pending)
                pending = None
            if event.kind in ("switch", "replan"):
                intention = int(result.intention[event.slot])
                pending = event.slot if intention != label else None
                wrong += intention != label
        undetected += pending is not None
    return delays, undetected, wrong


def _lost_switches(results: list[ControlResult]) -> int:
    """Switch commands lost with every repeat of them (the packets sent in autonomous mode
    right after the switch)."""
    lost = 0
    for r in results:
        for e in r.events:
            if e.kind != "switch" or not r.sent[e.slot]:
                continue
            end = e.slot + 1
            while end < r.slots and r.mode[end] == AUTO and r.sent[end]:
                end += 1
            lost += not r.delivered[e.slot : end].any()
    return lost


def _analytic(
    name: str,
    run: SystemRun,
    completion: CompletionModel | None,
    rho: float,
    eps_d: float,
    eps_q: float,
) -> float | None:
    """The completion model's P_o at this network and rho, from each session's teleoperated
    share and judged switch (``switching.rules.judged_switch``: the slot and the leading belief
    there), the same rule the agent was trained with."""
    if name == "conventional":
        return float(teleoperation_success(eps_q, eps_d, rho))
    if completion is None:
        return None
    model = replace(completion, rho=rho, eps_d=eps_d, eps_q=eps_q)
    values = []
    for r in run.results:
        # A fail-safe event while already teleoperated hands nothing back (training never sees
        # one), so only those that ended autonomy restart the judged switch.
        switch = judged_switch(
            (e.slot, e.kind)
            for e in r.events
            if e.kind not in FALLBACK_EVENTS or (e.slot < r.slots and r.mode[e.slot] == AUTO)
        )
        if switch < 0 or switch >= r.slots:
            values.append(model.teleoperation_success)
            continue
        p_tele = float(np.mean(r.mode == TELE))
        x = (switch + 1) / r.slots
        values.append(float(model.success_probability(p_tele, x, float(r.beliefs[switch].max()))))
    return float(np.mean(values))


def _trace_pool(results: list[ControlResult]) -> TracePool:
    return TracePool.from_traces([r.sent for r in results])
