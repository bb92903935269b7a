"""The threshold rule in closed loop, with error detection falling back or re-planning.

``python -m benchmarks.replan_rule --run runs/quick --tau 0.4 --min-time 0.25
[--on-detection replan|fallback] [--loss 0.05] [--rho 0.85]``. Writes
runs/bench/replan_rule_<on_detection>_<tau>_<min_time>.json.

It runs ``runtime.session.run_sessions`` on the held-out episodes of a reproduce run's sessions
stage (its recogniser, task-space completion and agent's switching settings), with
``ThresholdPolicy(tau, min_time)`` in place of the DQN: how the same causal rule fares when
error detection hands back to the operator and when it re-plans (docs/runtime.md, "Why
re-plan"). Per episode: letter, success, packets per slot, the switch and re-plan events.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import write_result
from modeswitch.data import load_dataset
from modeswitch.experiments.completions import fit_letter_judge
from modeswitch.intent import IntentRecogniser
from modeswitch.runtime.operators import OperatorSkill
from modeswitch.runtime.pipeline import RuntimeConfig
from modeswitch.runtime.session import (
    PandaSessionExecutor,
    SessionModels,
    SessionSetup,
    channel_config,
    run_sessions,
)
from modeswitch.switching.baselines import ThresholdPolicy
from modeswitch.switching.dqn import load_agent
from modeswitch.trajectory import nearest_template_classifier
from modeswitch.trajectory.io import load_predictor


def newest(stages: Path, name: str) -> Path:
    found = sorted(stages.glob(f"{name}-*"), key=lambda p: p.stat().st_mtime)
    if not found:
        raise SystemExit(f"{stages}: no {name} stage; run make reproduce first")
    return found[-1]


def run(args: argparse.Namespace) -> dict[str, Any]:
    stages = args.run / "stages"
    dataset = load_dataset(next(newest(stages, "dataset").glob("dataset.npz")))
    recogniser = IntentRecogniser.load(newest(stages, "intent") / "intent_fold0.safetensors")
    predictor = load_predictor(newest(stages, "trajectory") / "task_space_fold0")
    _, meta = load_agent(newest(stages, "agent") / "agent")
    episodes = json.loads((newest(stages, "sessions") / "sessions.json").read_text())["episodes"]
    train = np.setdiff1d(np.arange(len(dataset)), meta["split"]["test_episodes"])
    runtime = RuntimeConfig.from_agent_meta(
        meta,
        stall_budget_s=float("inf"),
        slot_period_s=float(dataset[0].slot_period_s),
        on_detection=args.on_detection,
    )
    policy = ThresholdPolicy(args.tau, args.min_time, len(dataset.classes))
    models = SessionModels(recogniser, policy, predictor, tuple(recogniser.classes_))
    report = run_sessions(
        dataset,
        episodes,
        models,
        PandaSessionExecutor(dataset.channels),
        SessionSetup(
            network=channel_config(args.loss),
            skill=OperatorSkill(rho=args.rho),
            runtime=runtime,
            classifier=nearest_template_classifier(dataset.subset(train)),
            letters=fit_letter_judge(dataset.subset(train)),
            seed=0,
            workers=2,
            progress=True,
        ),
    )
    systems = report.summary["systems"]
    proposed = report.runs["proposed"]
    rows = [
        {
            "letter": dataset.episodes[int(i)].label,
            "success": bool(proposed.success[j]),
            "packets_per_slot": float(np.mean(proposed.results[j].sent)),
            "events": [
                [e.slot, e.kind]
                for e in proposed.results[j].events
                if e.kind in ("switch", "replan", "detection_fallback")
            ],
        }
        for j, i in enumerate(episodes)
    ]
    return {
        "rule": {"tau": args.tau, "min_time": args.min_time},
        "on_detection": args.on_detection,
        "loss": args.loss,
        "rho": args.rho,
        "episodes": len(episodes),
        "conventional": {k: systems["conventional"][k] for k in ("comm_load", "success_rate")},
        "proposed": {
            k: systems["proposed"][k] for k in ("comm_load", "success_rate", "success_ci95")
        },
        "per_episode": rows,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=Path("runs/quick"))
    parser.add_argument("--tau", type=float, default=0.4)
    parser.add_argument("--min-time", type=float, default=0.25)
    parser.add_argument("--on-detection", choices=("replan", "fallback"), default="replan")
    parser.add_argument("--loss", type=float, default=0.05)
    parser.add_argument("--rho", type=float, default=0.85)
    args = parser.parse_args()
    result = run(args)
    name = f"replan_rule_{args.on_detection}_{args.tau:g}_{args.min_time:g}"
    write_result(name, result)
    conv, prop = result["conventional"], result["proposed"]
    print(
        f"{args.on_detection}: proposed {prop['success_rate']:.3f} at {prop['comm_load']:.3f} "
        f"packets/slot; conventional {conv['success_rate']:.3f} at {conv['comm_load']:.3f}"
    )


if __name__ == "__main__":
    main()
