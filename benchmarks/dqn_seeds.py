"""Train one DQN variant on several seeds and print its held-out evaluations (a tuning tool).

    python -m benchmarks.dqn_seeds '{"loss": "mse", "reward_scale": 0.01}' --seeds 0,1,2
        [--steps 300000] [--evaluations 10]

The JSON holds ``DQNConfig`` overrides and, under "env", ``EnvConfig`` overrides. Inputs are
``benchmarks.bench_agent``'s (MODESWITCH_BENCH_OOF, MODESWITCH_BENCH_EPS_T): the out-of-fold
beliefs, fold 0 held out. Prints, per seed, the training wall time and (load reduction, P_o)
of the greedy policy at each evaluation; this made the variant table in docs/switching.md.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import torch

from benchmarks.bench_agent import _setup
from modeswitch.switching.dqn import DQNConfig, train


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("overrides", nargs="?", default="{}")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--evaluations", type=int, default=10)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    overrides = json.loads(args.overrides)
    train_t, test_t, model, env_config = _setup()
    env_config = replace(env_config, **overrides.pop("env", {}))
    every = max(args.steps // args.evaluations, 1)
    for seed in (int(s) for s in args.seeds.split(",")):
        config = DQNConfig(
            **{
                "total_steps": args.steps,
                "seed": seed,
                "eval_interval": every,
                "log_interval": every,
                **overrides,
            }
        )
        _, log = train(config, train_t, model, env_config, eval_table=test_t, progress=False)
        curve = [
            (
                round(r["eval_comm_load_reduction"], 3),
                round(r["eval_task_completion_probability"], 3),
            )
            for r in log
            if "eval_comm_load_reduction" in r
        ]
        print(
            f"seed {seed}: {log[-1]['wall_s']:.1f} s, (reduction, P_o) per evaluation: {curve}",
            flush=True,
        )


if __name__ == "__main__":
    main()
