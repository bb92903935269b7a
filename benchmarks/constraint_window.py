"""How much room the held-out fold leaves between psi and 95 % of the oracle's load reduction.

``python -m benchmarks.constraint_window [--run runs/quick] [--lambdas 0.3,...]``.
Writes ``runs/bench/constraint_window.json``.

It takes a reproduce run's agent (seed 0, the one the sessions use) and, for each Lagrange
multiplier of a grid, scores its greedy policy on each training fold and on the held-out fold
(task success and load reduction), beside the hindsight oracle on the same episodes. The rows
show the window of multipliers whose held-out policy meets both goals of issue 13 (task success
>= psi and >= 95 % of the oracle's reduction), and how far the training folds' success is from
the held-out one at the same multiplier: the sampling gap any rule fitted on training episodes
has to clear.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import agent_run, float_list, write_result
from modeswitch.experiments.agent_stage import stage_model
from modeswitch.switching import recipe
from modeswitch.switching.baselines import oracle_results
from modeswitch.switching.dqn import greedy_task_success


def run(args: argparse.Namespace) -> dict[str, Any]:
    profile, table, fold, eps_c, _, eps_t, policy, meta = agent_run(args.run, args.profile)
    held_out = profile.agent.test_fold
    train_t = table.subset(np.flatnonzero(fold != held_out))
    folds = {int(f): table.subset(np.flatnonzero(fold == f)) for f in np.unique(fold)}
    env = recipe.env_config(train_t, profile.agent.reward)
    model = stage_model(eps_c, eps_t, train_t, profile.agent, env)
    oracle = oracle_results(folds[held_out], model, env)
    oracle_reduction = float(np.mean(oracle["load_reduction"]))
    rows = []
    for lagrange in args.lambdas:
        row: dict[str, Any] = {"lagrange_multiplier": lagrange}
        for f, episodes in folds.items():
            result = greedy_task_success(policy.q_network, lagrange, episodes, model, env)
            row[f"fold{f}"] = {
                "task_success": result.success,
                "comm_load_reduction": result.reduction,
            }
        held = row[f"fold{held_out}"]
        held["meets_psi"] = held["task_success"] >= env.psi
        held["vs_oracle_reduction"] = held["comm_load_reduction"] / oracle_reduction
        rows.append(row)
        print(row, flush=True)
    return {
        "run": str(args.run),
        "psi": env.psi,
        "held_out_fold": held_out,
        "fitted_lagrange_multiplier": meta.get("lagrange_multiplier"),
        "oracle_held_out": {
            "task_success": float(np.mean(oracle["task_success"])),
            "comm_load_reduction": oracle_reduction,
        },
        "rows": rows,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=Path("runs/quick"))
    parser.add_argument("--profile", default="quick")
    parser.add_argument(
        "--lambdas", type=float_list, default=[0.5, 0.77, 1.0, 1.15, 1.3, 1.5, 1.73, 2.6]
    )
    write_result("constraint_window", run(parser.parse_args()))


if __name__ == "__main__":
    main()
