"""modeswitch's DQN against Stable-Baselines3's DQN on the same environment, episodes and seed.

Both train on ``modeswitch/ModeSwitch-v0`` built exactly as the pipeline's agent stage builds it:
the out-of-fold beliefs of the letters data set (episodes outside fold 0 train, fold 0 is held
out), eps_c from the intent stage, eps_t from the trajectory stage, eps_f measured, the slot
reward scaled by ``switching.recipe.PAPER_SLOT_REWARD_TOTAL`` (the paper's problem, not the
constrained one). SB3 gets our hyper-parameters wherever it has them: the same network,
learning rate, buffer, batch, gamma, epsilon schedule, the same
update-to-data ratio (one gradient step per 32 env steps), the same target interval in env steps
and the same switch-biased exploration, warm-up included (a random action switches with
probability ``explore_switch_probability``), the same Huber loss. The difference that remains:
SB3 steps one environment at a time (ours steps ``num_envs`` in numpy).

Every ``EVAL_EVERY`` env steps the greedy policy is scored on the held-out episodes with the same
evaluator (mean return; evaluation time is excluded from the training wall time). Reported: env
steps/s, final quality (mean return, load reduction, P_o), and the training wall time until each
first reaches 95 % of the lower of the two final mean returns.

Inputs: MODESWITCH_BENCH_OOF (default runs/oof40), MODESWITCH_BENCH_EPS_T (default
runs/trajectory/eps_t.json). Size: MODESWITCH_BENCH_STEPS (default 100000 env steps for both),
MODESWITCH_BENCH_EVAL_EVERY (default STEPS / 40). MODESWITCH_BENCH_DQN: "key=value,..." DQNConfig
overrides for both (for example num_envs=128: SB3 then also trains every 128 env steps).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.common import sb3_scoring_callback, write_result
from modeswitch.completion import ErrorCurve
from modeswitch.experiments.agent_stage import belief_table
from modeswitch.experiments.intent_stage import load_oof_beliefs
from modeswitch.switching import recipe
from modeswitch.switching.dqn import DQNConfig, train
from modeswitch.switching.evaluate import evaluate_policies

STEPS = int(os.environ.get("MODESWITCH_BENCH_STEPS", "100000"))
OOF = Path(os.environ.get("MODESWITCH_BENCH_OOF", "runs/oof40"))
EPS_T = Path(os.environ.get("MODESWITCH_BENCH_EPS_T", "runs/trajectory/eps_t.json"))
# "key=value,key=value" DQNConfig overrides for both (SB3 gets them wherever it has them)
OVERRIDES = dict(
    item.split("=", 1) for item in os.environ.get("MODESWITCH_BENCH_DQN", "").split(",") if item
)
EVAL_EVERY = int(os.environ.get("MODESWITCH_BENCH_EVAL_EVERY", str(max(STEPS // 40, 1000))))
QUALITY_KEYS = ("mean_return", "comm_load_reduction", "task_completion_probability")


def _setup():
    beliefs, labels, fold, classes = load_oof_beliefs(OOF / "oof_beliefs.npz")
    table = belief_table(beliefs, labels, classes)
    train_t = table.subset(np.flatnonzero(fold != 0))
    test_t = table.subset(np.flatnonzero(fold == 0))
    # The paper's reward: SB3 has no two-return Lagrangian learner to compare on the constrained
    # problem (docs/switching.md).
    env_config = recipe.env_config(train_t, "paper")
    model = recipe.completion_model(
        ErrorCurve.load(OOF / "eps_c.json"),
        ErrorCurve.load(EPS_T),
        train_t,
        env_config,
        form="paper",
    )
    return train_t, test_t, model, env_config


def _score(policy: Any, test_t, model, env_config) -> dict[str, float]:
    result = evaluate_policies({"p": policy}, test_t, model, env_config)["p"]
    return {k: result[k] for k in QUALITY_KEYS}


def _ours(config: DQNConfig, train_t, test_t, model, env_config) -> list[dict[str, float]]:
    points = []
    run = DQNConfig(**{**config.to_dict(), "eval_interval": EVAL_EVERY, "log_interval": EVAL_EVERY})
    _, log = train(run, train_t, model, env_config, eval_table=test_t, progress=False)
    for row in log:
        if "eval_mean_return" in row:
            points.append(
                {
                    "wall_s": row["wall_s"],
                    "step": row["step"],
                    **{
                        k: row[f"eval_{k}"]
                        for k in (
                            "mean_return",
                            "comm_load_reduction",
                            "task_completion_probability",
                        )
                    },
                }
            )
    return points


def _sb3(config: DQNConfig, train_t, test_t, model, env_config) -> list[dict[str, float]]:
    import gymnasium as gym
    from stable_baselines3 import DQN

    env = gym.make("modeswitch/ModeSwitch-v0", table=train_t, completion=model, config=env_config)
    points: list[dict[str, float]] = []
    switch_p = config.explore_switch_probability

    class BiasedDQN(DQN):
        """SB3's DQN with our exploration: a random action switches with probability p."""

        def predict(self, observation, state=None, episode_start=None, deterministic=False):
            actions, state = super().predict(observation, state, episode_start, True)
            if not deterministic and np.random.rand() < self.exploration_rate:
                actions = np.asarray(np.random.rand(*np.shape(actions)) < switch_p, dtype=int)
            return actions, state

        def _sample_action(self, learning_starts, action_noise=None, n_envs=1):
            if self.num_timesteps < learning_starts:  # warm-up: our exploration, not uniform
                actions = (np.random.rand(n_envs) < switch_p).astype(np.int64)
                return actions, actions
            return super()._sample_action(learning_starts, action_noise, n_envs)

    np.random.seed(config.seed)
    agent = BiasedDQN(
        "MlpPolicy",
        env,
        learning_rate=config.learning_rate,
        buffer_size=config.buffer_size,
        learning_starts=config.learning_starts,
        batch_size=config.batch_size,
        gamma=config.gamma,
        train_freq=config.num_envs,
        gradient_steps=config.updates_per_step,
        target_update_interval=config.target_update_interval * config.num_envs,
        exploration_fraction=config.exploration_fraction,
        exploration_initial_eps=config.start_epsilon,
        exploration_final_eps=config.end_epsilon,
        max_grad_norm=config.max_grad_norm or 1e9,
        seed=config.seed,
        device="cpu",
        policy_kwargs={"net_arch": list(config.hidden_sizes)},
    )
    scoring = sb3_scoring_callback(
        points, EVAL_EVERY, lambda policy: _score(policy, test_t, model, env_config)
    )
    agent.learn(total_timesteps=STEPS, callback=scoring)
    return points


def _time_to(points: list[dict[str, float]], target: float) -> float | None:
    for point in points:
        if point["mean_return"] >= target:
            return point["wall_s"]
    return None


def _summary(points: list[dict[str, float]]) -> dict[str, Any]:
    last = points[-1]
    return {
        "final": {k: last[k] for k in QUALITY_KEYS},
        "train_wall_s": last["wall_s"],
        "steps_per_s": last["step"] / last["wall_s"],
        "curve": points,
    }


def main() -> None:
    torch.set_num_threads(1)
    data = _setup()
    config = DQNConfig(
        total_steps=STEPS, **{k: type(getattr(DQNConfig, k))(v) for k, v in OVERRIDES.items()}
    )
    ours = _ours(config, *data)
    sb3 = _sb3(config, *data)
    target = 0.95 * min(ours[-1]["mean_return"], sb3[-1]["mean_return"])
    result: dict[str, Any] = {
        "env_steps": STEPS,
        "inputs": {"oof": str(OOF), "eps_t": str(EPS_T)},
        "dqn_config": config.to_dict(),
        "ours": _summary(ours),
        "sb3": _summary(sb3),
        "quality_target_mean_return": target,
        "ours_time_to_target_s": _time_to(ours, target),
        "sb3_time_to_target_s": _time_to(sb3, target),
    }
    ours_s, sb3_s = result["ours_time_to_target_s"], result["sb3_time_to_target_s"]
    if ours_s and sb3_s:
        result["speedup_to_target"] = sb3_s / ours_s
    write_result("agent", result)
    print({k: v for k, v in result.items() if k not in ("ours", "sb3", "dqn_config")})
    for name in ("ours", "sb3"):
        print(name, {k: v for k, v in result[name].items() if k != "curve"})


if __name__ == "__main__":
    main()
