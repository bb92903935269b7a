"""Train and evaluate one agent configuration on a saved intent stage (a tuning tool).

    python -m benchmarks.agent_grid INTENT_STAGE_DIR EPS_T_JSON OUT_DIR [--steps N]
        [--gamma G] [--slot-reward-total T|paper] [--dqn key=value ...]

INTENT_STAGE_DIR holds ``oof_beliefs.npz`` and ``eps_c.json`` (a reproduce run's
``stages/intent-*``); EPS_T_JSON is an eps_t curve (``stages/trajectory-*/eps_t_rrmse.json`` or
``eps_t_executed.json``). Prints load reduction and P_o per policy on the held-out fold 0.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from modeswitch.completion import ErrorCurve
from modeswitch.experiments.agent_stage import AgentStageConfig, belief_table, run_agent_stage
from modeswitch.experiments.intent_stage import load_oof_beliefs


def _value(text: str) -> object:
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("intent_stage", type=Path)
    parser.add_argument("eps_t", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--gamma", type=float, default=1.0)
    parser.add_argument("--reward", choices=("constrained", "paper"), default="constrained")
    parser.add_argument("--dqn", nargs="*", default=[], metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    beliefs, labels, fold, classes = load_oof_beliefs(args.intent_stage / "oof_beliefs.npz")
    table = belief_table(beliefs, labels, classes)
    eps_c = ErrorCurve.load(args.intent_stage / "eps_c.json")
    eps_t = ErrorCurve.load(args.eps_t)
    overrides = {k: _value(v) for k, v in (item.split("=", 1) for item in args.dqn)}
    config = AgentStageConfig(
        dqn={"total_steps": args.steps, "gamma": args.gamma, **overrides}, reward=args.reward
    )
    shutil.rmtree(args.out, ignore_errors=True)
    args.out.mkdir(parents=True)
    start = time.perf_counter()
    summary = run_agent_stage(table, fold, eps_c, eps_t, config, args.out, progress=False)
    print(
        f"{eps_t.mapping} eps_t, {time.perf_counter() - start:.0f} s, "
        f"eps_f = {summary['eps_f']:.3f}"
    )
    for name, r in summary["policies"].items():
        print(
            f"  {name:13s} reduction {r['comm_load_reduction']:.3f}  "
            f"P_o {r['task_completion_probability']:.3f}  success {r['success_rate']:.3f}  "
            f"switches {r['switches']:.1f}  fallbacks {r['fallbacks']:.1f}"
        )


if __name__ == "__main__":
    main()
