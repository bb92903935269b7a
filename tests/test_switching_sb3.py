"""Stable-Baselines3's DQN trains on the registered environment (a short cross-check)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import DQN

from modeswitch.completion import CompletionModel, ErrorCurve
from modeswitch.switching import ENV_ID
from modeswitch.switching.synthetic import PAPER_EPS_T, PAPER_EPS_T_PCT, SyntheticBeliefs


def test_sb3_dqn_trains_on_the_registered_env():
    table = SyntheticBeliefs(mean_length=30).table(12, seed=0)
    model = CompletionModel(
        ErrorCurve("eps_c", np.array([10.0, 60.0]), np.array([0.7, 0.02])),
        ErrorCurve("eps_t", np.array(PAPER_EPS_T_PCT), np.array(PAPER_EPS_T)),
        eps_f=0.05,
    )
    env = gym.make(ENV_ID, table=table, completion=model)
    agent = DQN(
        "MlpPolicy",
        env,
        learning_starts=100,
        buffer_size=1_000,
        batch_size=32,
        train_freq=4,
        target_update_interval=100,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [32, 32]},
    )
    agent.learn(total_timesteps=400)
    assert agent.num_timesteps == 400 and agent._n_updates > 0
    obs, _ = env.reset(seed=0)
    for _ in range(10):  # the greedy action is argmax of the trained Q network, slot by slot
        action, _ = agent.predict(obs, deterministic=True)
        with torch.no_grad():
            q_values = agent.q_net(torch.as_tensor(obs[None], dtype=torch.float32))
        assert int(action) == int(q_values.argmax(dim=1)[0])
        obs, *_ = env.step(int(action))
