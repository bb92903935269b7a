"""modeswitch's constrained DQN against Stable-Baselines3's DQN on the constrained problem.

The problem is the pipeline's agent stage, built by ``switching.recipe``. It uses the
out-of-fold beliefs (episodes outside fold 0 train, fold 0 is held out), the executed eps_t and
the corrected completion model with the recogniser's calibration. It rewards autonomous slots
subject to mean task success >= psi.

- Ours learns Q_load and Q_task and its Lagrange multiplier.
- SB3 has no two-return learner. It trains on the scalarised reward load + lambda* x task
  success, where lambda* is the multiplier ours ends with. That gives SB3 the answer to the dual
  problem for free. It also gets our decision interval, Monte-Carlo horizon (``n_steps``),
  network, learning rate, buffer, batch, exploration schedule and update-to-data ratio.

Both are scored by the same greedy evaluation on the held-out episodes every ``EVAL_EVERY`` env
steps; evaluation time is left out of the training wall time. The quality of a policy is its
*feasible reduction*: its mean load reduction when its mean task success is at least
psi - ``TOLERANCE``, else 0. The scalarised value (load reduction + lambda* x task success) is
reported beside it. Reported: the final values of each, and the training wall time until each
first reaches 95 % of the better final feasible reduction (None: never).

Inputs: MODESWITCH_BENCH_OOF (an intent stage folder; default the one the last quick reproduce
used, from runs/quick/results.json), MODESWITCH_BENCH_EPS_T (default that run's trajectory
stage's eps_t_executed_replan.json, the curve of the recipe's re-planning agent),
MODESWITCH_BENCH_STEPS (default 120000, the steps every earlier measurement of this benchmark used;
the quick profile trains 60k since session 15).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.common import run_stage, sb3_scoring_callback, write_result
from modeswitch.completion import ErrorCurve
from modeswitch.experiments.agent_stage import AgentStageConfig, belief_table, stage_model
from modeswitch.experiments.intent_stage import load_oof_beliefs
from modeswitch.switching import recipe
from modeswitch.switching.dqn import DQNConfig, train
from modeswitch.switching.evaluate import rollout

QUICK = Path("runs/quick")
OOF = Path(os.environ.get("MODESWITCH_BENCH_OOF", str(run_stage(QUICK, "intent"))))
EPS_T = Path(
    os.environ.get(
        "MODESWITCH_BENCH_EPS_T", str(run_stage(QUICK, "trajectory") / "eps_t_executed_replan.json")
    )
)
STEPS = int(os.environ.get("MODESWITCH_BENCH_STEPS", "120000"))
EVAL_EVERY = int(os.environ.get("MODESWITCH_BENCH_EVAL_EVERY", str(max(STEPS // 24, 1000))))
# Task success this far below psi still counts as feasible: one standard error of a mean over
# the 200 held-out episodes at 0.85 (sqrt(0.85 x 0.15 / 200) = 0.025).
TOLERANCE = 0.025


def _setup():
    beliefs, labels, fold, classes = load_oof_beliefs(OOF / "oof_beliefs.npz")
    table = belief_table(beliefs, labels, classes)
    train_t = table.subset(np.flatnonzero(fold != 0))
    test_t = table.subset(np.flatnonzero(fold == 0))
    env = recipe.env_config(train_t)
    eps_c, eps_t = ErrorCurve.load(OOF / "eps_c.json"), ErrorCurve.load(EPS_T)
    model = stage_model(eps_c, eps_t, train_t, AgentStageConfig(), env)
    return train_t, test_t, model, env


def _score(policy: Any, test_t, model, env, lagrange: float) -> dict[str, float]:
    result = rollout(policy, test_t, model, env)
    reduction = float(np.mean(result["load_reduction"]))
    task = float(np.mean(result["task_success"]))
    return {
        "quality": reduction + lagrange * task,
        "comm_load_reduction": reduction,
        "task_success": task,
    }


def _ours(config: DQNConfig, train_t, test_t, model, env) -> tuple[list[dict[str, Any]], float]:
    """One training run, the greedy policy (at the multiplier of the moment) scored on the
    held-out episodes every EVAL_EVERY steps; the quality is then taken at the final lambda."""
    run = DQNConfig(**{**config.to_dict(), "eval_interval": EVAL_EVERY, "log_interval": EVAL_EVERY})
    policy, log = train(run, train_t, model, env, eval_table=test_t, progress=False)
    assert policy.lagrange is not None
    final = _score(policy, test_t, model, env, policy.lagrange)  # at the bisected lambda
    points = [
        {
            "step": row["step"],
            "wall_s": row["wall_s"],
            "comm_load_reduction": row["eval_comm_load_reduction"],
            "task_success": row["eval_task_success"],
            "quality": row["eval_comm_load_reduction"] + policy.lagrange * row["eval_task_success"],
        }
        for row in log
        if "eval_task_success" in row
    ]
    points.append({"step": config.total_steps, "wall_s": log[-1]["wall_s"], **final})
    return points, policy.lagrange


def _sb3(config: DQNConfig, lagrange: float, train_t, test_t, model, env) -> list[dict[str, Any]]:
    import gymnasium as gym
    from stable_baselines3 import DQN

    class Scalarised(gym.Wrapper):
        """Adds lambda* x task success to the reward at the end of each task."""

        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            if terminated:
                reward += lagrange * float(info["task_success"])
            return obs, reward, terminated, truncated, info

    base = gym.make("modeswitch/ModeSwitch-v0", table=train_t, completion=model, config=env)
    points: list[dict[str, Any]] = []

    agent = DQN(
        "MlpPolicy",
        Scalarised(base),
        learning_rate=config.learning_rate,
        buffer_size=config.buffer_size,
        learning_starts=config.learning_starts,
        batch_size=config.batch_size,
        gamma=config.gamma,
        train_freq=config.num_envs,
        gradient_steps=config.updates_per_step,
        n_steps=config.n_step,
        target_update_interval=config.target_update_interval
        * config.num_envs
        // config.updates_per_step,
        exploration_fraction=config.exploration_fraction,
        exploration_initial_eps=config.start_epsilon,
        exploration_final_eps=config.end_epsilon,
        seed=config.seed,
        device="cpu",
        policy_kwargs={"net_arch": list(config.hidden_sizes)},
    )
    scoring = sb3_scoring_callback(
        points, EVAL_EVERY, lambda policy: _score(policy, test_t, model, env, lagrange)
    )
    agent.learn(total_timesteps=config.total_steps, callback=scoring)
    return points


def _feasible(point: dict[str, Any], psi: float) -> float:
    return point["comm_load_reduction"] if point["task_success"] >= psi - TOLERANCE else 0.0


def _time_to(points: list[dict[str, Any]], target: float, psi: float) -> float | None:
    return next((p["wall_s"] for p in points if _feasible(p, psi) >= target), None)


def main() -> None:
    torch.set_num_threads(1)
    train_t, test_t, model, env = _setup()
    config = DQNConfig(**recipe.dqn_overrides(env, total_steps=STEPS))
    ours, lagrange = _ours(config, train_t, test_t, model, env)
    sb3 = _sb3(config, lagrange, train_t, test_t, model, env)
    psi = env.psi
    for point in (*ours, *sb3):
        point["feasible_reduction"] = _feasible(point, psi)
    target = 0.95 * max(ours[-1]["feasible_reduction"], sb3[-1]["feasible_reduction"])
    result: dict[str, Any] = {
        "env_steps": STEPS,
        "inputs": {"oof": str(OOF), "eps_t": str(EPS_T)},
        "psi": env.psi,
        "lagrange_multiplier": lagrange,
        "dqn_config": config.to_dict(),
        "ours": {"final": ours[-1], "curve": ours},
        "sb3": {"final": sb3[-1], "curve": sb3},
        "feasible_reduction_target": target,
        "tolerance": TOLERANCE,
        "ours_time_to_target_s": _time_to(ours, target, psi),
        "sb3_time_to_target_s": _time_to(sb3, target, psi),
    }
    ours_s, sb3_s = result["ours_time_to_target_s"], result["sb3_time_to_target_s"]
    if ours_s and sb3_s:
        result["speedup_to_target"] = sb3_s / ours_s
    write_result("constrained", result)
    for name in ("ours", "sb3"):
        print(name, result[name]["final"])
    print({k: v for k, v in result.items() if k.endswith("_s") or k.startswith("speed")})


if __name__ == "__main__":
    main()
