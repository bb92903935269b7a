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
from modeswitch.intent import IntentRecognizer
from modeswitch.runtime import OperatorSkill, RuntimeConfig
from modeswitch.runtime.session import (
    PandaSessionExecutor,
    SessionModels,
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
    recogniser = IntentRecognizer.load(intent_model)
    models = SessionModels(
        recogniser, policy, load_predictor(predictor_dir), tuple(recogniser.classes_)
    )
    chosen = np.asarray(test_idx)[: config.episodes]
    train = np.setdiff1d(np.arange(len(dataset)), test_idx)
    slot_period = float(np.median([e.slot_period_s for e in dataset.episodes]))
    runtime = RuntimeConfig.from_agent_meta(
        meta, stall_budget_s=float("inf"), slot_period_s=slot_period
    )
    common = {
        "runtime": runtime,
        "completion": completion,
        "seed": config.seed,
        "workers": config.workers,
        "classifier": nearest_template_classifier(dataset.subset(train)),
        "letters": fit_letter_judge(dataset.subset(train)),
    }
    executor = PandaSessionExecutor(dataset.channels)
    report = run_sessions(
        dataset,
        chosen,
        models,
        executor,
        network=channel_config(config.loss),
        skill=OperatorSkill(rho=config.rho),
        progress=progress,
        **common,
    )
    plot_timeline(report, work / "session_timeline.png")
    swept = chosen[: config.sweep_episodes]
    by_loss = success_vs_loss(
        dataset,
        swept,
        models,
        executor,
        config.losses,
        rho=config.rho,
        png=work / "fig8_measured_success_vs_loss.png",
        progress=progress,
        **common,
    )
    by_rho = success_vs_rho(
        dataset,
        swept,
        models,
        executor,
        config.rhos,
        png=work / "fig9_measured_success_vs_rho.png",
        progress=progress,
        **common,
    )
    others = {}
    for name, (variant, model) in (variants or {}).items():
        run = run_sessions(
            dataset,
            chosen,
            replace(models, policy=variant),
            executor,
            network=channel_config(config.loss),
            skill=OperatorSkill(rho=config.rho),
            progress=progress,
            **{**common, "completion": model},
        )
        others[name] = run.summary["systems"]["proposed"]
    summary = {
        "summary": report.summary,
        "success_vs_loss": by_loss,
        "success_vs_rho": by_rho,
        "variants": others,
        "episodes": [int(i) for i in chosen],
    }
    write_json(work / "sessions.json", summary)
    return summary
