"""The sessions stage: closed-loop sessions on the held-out fold, measured beside analytic.

The recogniser and the trajectory predictor are the fold-0 models (trained without the fold-0
episodes) and the agent is the one the agent stage trained; the robot is the simulated Panda.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.atomic import write_json
from modeswitch.completion import CompletionModel
from modeswitch.data import Dataset
from modeswitch.experiments.completions import fit_letter_judge
from modeswitch.intent import IntentRecogniser
from modeswitch.parallel import map_jobs, out_of_process
from modeswitch.runtime import OperatorSkill, RuntimeConfig
from modeswitch.runtime.session import (
    SYSTEMS,
    PandaSessionExecutor,
    SessionModels,
    SessionSetup,
    channel_config,
    plot_timeline,
    run_sessions,
    success_vs_loss,
    success_vs_rho,
)
from modeswitch.switching.dqn import load_agent
from modeswitch.trajectory import load_predictor, nearest_template_classifier


@dataclass(frozen=True)
class SessionStageConfig:
    episodes: int = 40
    sweep_episodes: int | None = None  # the first of them run the sweeps; None: all
    losses: tuple[float, ...] = (1e-5, 0.05, 0.2, 0.4)
    rhos: tuple[float, ...] = (0.6, 0.85, 1.0)
    rho: float = 0.85
    loss: float = 0.05
    seed: int = 0
    workers: int = 2


def run_session_stage(
    dataset: Dataset,
    test_idx: np.ndarray,
    intent_model: Path,
    predictor_dir: Path,
    agent_dir: Path,
    completion: CompletionModel,
    config: SessionStageConfig,
    work: Path,
    progress: bool = True,
    variants: dict[str, tuple[Any, CompletionModel]] | None = None,
) -> dict[str, Any]:
    """``variants``: more proposed systems, name -> (policy, the completion model its analytic
    P_o is computed with), each run on the same operators and network draws (no sweeps)."""
    policy, meta = load_agent(agent_dir)
    recogniser = IntentRecogniser.load(intent_model)
    models = SessionModels(
        recogniser, policy, load_predictor(predictor_dir), tuple(recogniser.classes_)
    )
    chosen = np.asarray(test_idx)[: config.episodes]
    train = np.setdiff1d(np.arange(len(dataset)), test_idx)
    slot_period = float(np.median([e.slot_period_s for e in dataset.episodes]))
    runtime = RuntimeConfig.from_agent_meta(
        meta, stall_budget_s=float("inf"), slot_period_s=slot_period
    )
    # The stage's session runs are independent: one job each, on the stage's workers (one
    # process and one CPU each, or one Ray task each), runtime.session's own pool then left at
    # one process; the longest (by the number of sessions they run) go first.
    apart = out_of_process(config.workers)
    common = SessionSetup(
        runtime=runtime,
        completion=completion,
        seed=config.seed,
        workers=1 if apart else config.workers,
        classifier=nearest_template_classifier(dataset.subset(train)),
        letters=fit_letter_judge(dataset.subset(train)),
    )
    inputs = _SessionInputs(
        dataset,
        chosen,
        chosen[: config.sweep_episodes],
        models,
        PandaSessionExecutor.for_dataset(dataset),
        common,
        config,
        work,
        progress and not apart,
    )
    swept = len(inputs.swept)
    # each weighed by the sessions it runs: a variant runs only the proposed system
    units = [("main", None, 2 * len(chosen))]
    units += [("variant", v, len(chosen)) for v in (variants or {}).values()]
    units += [
        ("loss", None, 2 * swept * len(config.losses)),
        ("rho", None, 2 * swept * len(config.rhos)),
    ]
    order = sorted(range(len(units)), key=lambda i: -units[i][2])  # stable: ties keep order
    done_in_order = map_jobs(
        _run_unit,
        [_SessionUnit(units[i][0], units[i][1], inputs) for i in order],
        config.workers,
        "session runs",
        "run",
        progress,
    )
    done = [done_in_order[order.index(i)] for i in range(len(units))]
    main, by_loss, by_rho = done[0], done[-2], done[-1]
    others = dict(zip((variants or {}), done[1:-2], strict=True))
    summary = {
        "summary": main,
        "success_vs_loss": by_loss,
        "success_vs_rho": by_rho,
        "variants": others,
        "episodes": [int(i) for i in chosen],
    }
    write_json(work / "sessions.json", summary)
    return summary


@dataclass(frozen=True)
class _SessionInputs:
    dataset: Dataset
    chosen: np.ndarray
    swept: np.ndarray
    models: SessionModels
    executor: PandaSessionExecutor
    common: SessionSetup
    config: SessionStageConfig
    work: Path
    progress: bool


@dataclass(frozen=True)
class _SessionUnit:
    """One independent run of the stage: the main sessions (``main``), the sweep over the
    packet loss (``loss``) or over rho (``rho``), or a proposed ``variant``'s sessions."""

    kind: str
    variant: tuple[Any, CompletionModel] | None
    inputs: _SessionInputs


def _run_unit(unit: _SessionUnit) -> dict[str, Any]:
    i, config = unit.inputs, unit.inputs.config
    if unit.kind == "loss":
        return success_vs_loss(
            i.dataset,
            i.swept,
            i.models,
            i.executor,
            config.losses,
            rho=config.rho,
            png=i.work / "fig8_measured_success_vs_loss.png",
            progress=i.progress,
            setup=i.common,
        )
    if unit.kind == "rho":
        return success_vs_rho(
            i.dataset,
            i.swept,
            i.models,
            i.executor,
            config.rhos,
            png=i.work / "fig9_measured_success_vs_rho.png",
            progress=i.progress,
            setup=i.common,
        )
    models, common = i.models, i.common
    if unit.variant is not None:
        models = replace(models, policy=unit.variant[0])
        common = replace(common, completion=unit.variant[1])
    report = run_sessions(
        i.dataset,
        i.chosen,
        models,
        i.executor,
        replace(
            common,
            network=channel_config(config.loss),
            skill=OperatorSkill(rho=config.rho),
            progress=i.progress,
        ),
        # a variant's conventional sessions are the main run's (the same operators and draws)
        systems=("proposed",) if unit.variant is not None else SYSTEMS,
    )
    if unit.variant is not None:
        return report.summary["systems"]["proposed"]
    plot_timeline(report, i.work / "session_timeline.png")
    return report.summary
