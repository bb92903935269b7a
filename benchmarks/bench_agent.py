"""modeswitch's DQN against Stable-Baselines3's DQN on the same environment, episodes and seed.

Both train on ``modeswitch/ModeSwitch-v0`` (synthetic belief table, realistic error curves); every
``EVAL_EVERY`` env steps the greedy policy is scored on the held-out episodes with the same
evaluator (mean return; evaluation time excluded). Reported: env steps/s, final quality, and the
training wall time until each reaches 95 % of SB3's final mean return.
Sizes: MODESWITCH_BENCH_STEPS (default 200000 for ours, SB3 gets the same number of env steps).
"""

from __future__ import annotations

import os
import time

import numpy as np
import torch

from benchmarks.common import write_result
from modeswitch.completion import CompletionModel, ErrorCurve
from modeswitch.switching import EnvConfig
from modeswitch.switching.dqn import DQNConfig, train
from modeswitch.switching.evaluate import evaluate_policies
from modeswitch.switching.synthetic import (
    PAPER_EPS_T,
    PAPER_EPS_T_PCT,
    REALISTIC_EPS_C,
    REALISTIC_EPS_C_PCT,
    SyntheticBeliefs,
)

STEPS = int(os.environ.get("MODESWITCH_BENCH_STEPS", "200000"))
EVAL_EVERY = max(STEPS // 10, 1000)


def _setup():
    table = SyntheticBeliefs().table(600, seed=0)
    train_t, test_t = table.split(0.2, seed=0)
    model = CompletionModel(
        ErrorCurve("eps_c", np.array(REALISTIC_EPS_C_PCT), np.array(REALISTIC_EPS_C)),
        ErrorCurve("eps_t", np.array(PAPER_EPS_T_PCT), np.array(PAPER_EPS_T)), eps_f=0.05)
    return train_t, test_t, model, EnvConfig(reference_length=train_t.mean_length)


def _ours(train_t, test_t, model, env_config):
    config = DQNConfig(total_steps=STEPS, eval_interval=EVAL_EVERY, log_interval=EVAL_EVERY)
    _, log = train(config, train_t, model, env_config, eval_table=test_t, progress=False)
    return [(row["wall_s"], row["step"], row["eval_mean_return"]) for row in log
            if "eval_mean_return" in row]


def _sb3(train_t, test_t, model, env_config):
    import gymnasium as gym
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback

    env = gym.make("modeswitch/ModeSwitch-v0", table=train_t, completion=model, config=env_config)
    points: list[tuple[float, int, float]] = []

    class Score(BaseCallback):
        def _on_training_start(self) -> None:
            self.train_s, self.mark = 0.0, time.perf_counter()

        def _on_step(self) -> bool:
            if self.num_timesteps % EVAL_EVERY == 0:
                self.train_s += time.perf_counter() - self.mark
                policy = lambda obs: self.model.predict(obs, deterministic=True)[0]  # noqa: E731
                score = evaluate_policies({"sb3": policy}, test_t, model, env_config)["sb3"]
                points.append((self.train_s, self.num_timesteps, score["mean_return"]))
                self.mark = time.perf_counter()
            return True

    agent = DQN("MlpPolicy", env, learning_rate=5e-4, buffer_size=100_000, learning_starts=10_000,
                batch_size=256, gamma=0.99, target_update_interval=1000, train_freq=4,
                exploration_fraction=0.4, exploration_final_eps=0.02, seed=0, device="cpu",
                policy_kwargs={"net_arch": [64, 64]})
    agent.learn(total_timesteps=STEPS, callback=Score())
    return points


def _time_to(points, target):
    for wall, _, score in points:
        if score >= target:
            return wall
    return None


def main() -> None:
    torch.set_num_threads(1)
    data = _setup()
    ours = _ours(*data)
    sb3 = _sb3(*data)
    target = 0.95 * sb3[-1][2]
    result = {
        "env_steps": STEPS,
        "ours": {"final_mean_return": ours[-1][2], "train_wall_s": ours[-1][0],
                 "steps_per_s": ours[-1][1] / ours[-1][0], "curve": ours},
        "sb3": {"final_mean_return": sb3[-1][2], "train_wall_s": sb3[-1][0],
                "steps_per_s": sb3[-1][1] / sb3[-1][0], "curve": sb3},
        "quality_target_mean_return": target,
        "ours_time_to_target_s": _time_to(ours, target),
        "sb3_time_to_target_s": _time_to(sb3, target),
    }
    ours_s, sb3_s = result["ours_time_to_target_s"], result["sb3_time_to_target_s"]
    if ours_s and sb3_s:
        result["speedup_to_target"] = sb3_s / ours_s
    write_result("agent", result)
    print({k: v for k, v in result.items() if k not in ("ours", "sb3")})
    print("ours", {k: v for k, v in result["ours"].items() if k != "curve"})
    print("sb3", {k: v for k, v in result["sb3"].items() if k != "curve"})


if __name__ == "__main__":
    main()
