"""The per-task breakdown of a run (``tasks.json``): every stage's wall time, the wall time of
each of its independent jobs (``modeswitch.parallel``), and what that projects to on N machines.

A stage is the part of it outside its jobs (run in the driver: loading, plotting, the
threshold fit) followed by its batches of jobs, one batch after the other. On N one-CPU
machines a batch takes the longest-processing-time-first schedule of its jobs; on as many
machines as jobs, its longest job: the stage's critical path is the part outside its jobs plus
the longest job of each batch. Scheduling and data transfer costs are not included.

A batch the pipeline started ahead (``ahead_s`` > 0: the trajectory stage's cross-validation
during the intent stage, the other mapping's agent units during the agent stage) ran, in part
or whole, on the workers the stages before its own left idle; its ``seconds`` are what its
stage still waited for it, its jobs are counted in its own stage.
"""

from __future__ import annotations

import heapq
from collections.abc import Sequence
from typing import Any

from modeswitch.parallel import BatchRecord, current_backend

MACHINES = (1, 2, 4, 8, 16)


def stage_tasks(seconds: float, cached: bool, batches: list[BatchRecord]) -> dict[str, Any]:
    """One stage's entry: cached stages ran in an earlier run, so they have no batches."""
    return {"seconds": seconds, "cached": cached, "batches": [b.to_dict() for b in batches]}


def makespan(durations: Sequence[float], machines: int | None) -> float:
    """Wall time of independent jobs on ``machines`` one-CPU machines (None: one per job),
    each job given, longest first, to the machine that is free first."""
    if not durations:
        return 0.0
    if machines is None or machines >= len(durations):
        return max(durations)
    loads = [0.0] * machines
    for duration in sorted(durations, reverse=True):
        heapq.heapreplace(loads, loads[0] + duration)
    return max(loads)


def projected_stage(entry: dict[str, Any], machines: int | None) -> float:
    """The stage's wall time on ``machines`` machines, from its measured jobs."""
    batches = entry["batches"]
    outside = entry["seconds"] - sum(b["seconds"] for b in batches)
    return max(outside, 0.0) + sum(
        makespan([t["seconds"] for t in b["tasks"]], machines) for b in batches
    )


def task_report(
    stages: dict[str, dict[str, Any]], total_s: float, backend_start_s: float
) -> dict[str, Any]:
    """``tasks.json``: the stages, a summary row per stage, and the projection of the run's
    wall time to N machines (the stages that ran in this run; cached ones took no time)."""
    ran = {name: entry for name, entry in stages.items() if not entry["cached"]}
    outside_stages = total_s - backend_start_s - sum(e["seconds"] for e in ran.values())

    def projected(machines: int | None) -> float:
        return outside_stages + sum(projected_stage(e, machines) for e in ran.values())

    return {
        "backend": current_backend(),
        "total_s": total_s,
        "backend_start_s": backend_start_s,
        "outside_stages_s": outside_stages,
        "summary": {name: _summary(entry) for name, entry in stages.items()},
        "projection_s": {
            **{str(n): projected(n) for n in MACHINES},
            "critical_path": projected(None),
        },
        "stages": stages,
    }


def _summary(entry: dict[str, Any]) -> dict[str, Any]:
    durations = [t["seconds"] for b in entry["batches"] for t in b["tasks"]]
    return {
        "seconds": entry["seconds"],
        "cached": entry["cached"],
        "tasks": len(durations),
        "task_seconds_sum": sum(durations),
        "longest_task_s": max(durations, default=0.0),
        "retries": sum(t["attempts"] - 1 for b in entry["batches"] for t in b["tasks"]),
        "critical_path_s": projected_stage(entry, None) if not entry["cached"] else 0.0,
    }
