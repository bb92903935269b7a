"""How the re-planning agent fares with each error-detection margin, judged on training episodes.

``python -m benchmarks.detection_margin [--run runs/quick] [--margins 0,0.1,0.2,0.3,0.4,0.5]``.
Writes ``runs/bench/detection_margin.json``.

It takes a reproduce run's agent stage: its seed-0 Q network, its out-of-fold beliefs (fold 0
held out) and its curves. For each margin it builds the agent stage's completion model, refits
the Lagrange multiplier on the training episodes exactly as training ends (``fit_multiplier``,
the recipe's confidence) and scores the greedy policy on the training episodes (the numbers the
margin is chosen by: the largest feasible load reduction) and on the held-out ones (shown, not
used). The threshold rule fitted on the training episodes and the hindsight oracle are given
beside it. The Q network stays the one trained at the run's own margin, so the rows for other
margins tell how the rule changes the outcome of the same decisions, not what an agent trained
at that margin would learn.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import agent_run, float_list, write_result
from modeswitch.experiments.agent_stage import stage_model
from modeswitch.switching import recipe
from modeswitch.switching.baselines import ThresholdPolicy, fit_threshold, oracle_results
from modeswitch.switching.dqn import fit_multiplier, greedy_task_success
from modeswitch.switching.evaluate import rollout


def _row(policy: Any, table: Any, model: Any, env: Any) -> dict[str, float]:
    result = rollout(policy, table, model, env)
    return {
        "task_success": float(np.mean(result["task_success"])),
        "comm_load_reduction": float(np.mean(result["load_reduction"])),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    profile, table, fold, eps_c, eps_t_path, eps_t, policy, meta = agent_run(args.run, args.profile)
    train_t = table.subset(np.flatnonzero(fold != 0))
    test_t = table.subset(np.flatnonzero(fold == 0))
    dqn = meta["dqn"]
    rows = []
    for margin in args.margins:
        env = recipe.env_config(train_t, profile.agent.reward, detection_margin=margin)
        model = stage_model(eps_c, eps_t, train_t, profile.agent, env)
        lagrange = fit_multiplier(
            policy.q_network,
            train_t,
            model,
            env,
            env.psi + dqn["constraint_margin"],
            dqn["lagrange_max"],
            confidence=dqn["constraint_confidence"],
        )
        train = greedy_task_success(policy.q_network, lagrange, train_t, model, env)
        held = greedy_task_success(policy.q_network, lagrange, test_t, model, env)
        fit = fit_threshold(train_t, model, env)
        threshold = ThresholdPolicy(fit.tau, fit.min_time, table.n_classes)
        oracle = oracle_results(test_t, model, env)
        rows.append(
            {
                "margin": margin,
                "lagrange_multiplier": lagrange,
                "dqn_train": {
                    "task_success": train.success,
                    "success_bound": train.success_bound(dqn["constraint_confidence"]),
                    "comm_load_reduction": train.reduction,
                    "feasible": train.success_bound(dqn["constraint_confidence"]) >= env.psi,
                },
                "dqn_held_out": {
                    "task_success": held.success,
                    "comm_load_reduction": held.reduction,
                },
                "threshold_train": _row(threshold, train_t, model, env),
                "threshold_held_out": _row(threshold, test_t, model, env),
                "oracle_held_out": {
                    "task_success": float(np.mean(oracle["task_success"])),
                    "comm_load_reduction": float(np.mean(oracle["load_reduction"])),
                },
            }
        )
        print(json.dumps(rows[-1]))
    return {
        "run": str(args.run),
        "eps_t": str(eps_t_path),
        "agent_margin": meta["env"]["detection_margin"],
        "psi": float(meta["env"]["psi"]),
        "rows": rows,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=Path("runs/quick"))
    parser.add_argument("--profile", default="quick")
    parser.add_argument("--margins", type=float_list, default=[0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    write_result("detection_margin", run(parser.parse_args()))


if __name__ == "__main__":
    main()
