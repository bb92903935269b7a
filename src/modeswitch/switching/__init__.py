"""The mode-switching agent: the paper's MDP as a Gymnasium environment, its DQN and baselines.

Importing this package registers ``modeswitch/ModeSwitch-v0``; make it with
``gymnasium.make("modeswitch/ModeSwitch-v0", table=..., completion=...)``.
"""

import gymnasium as gym

from modeswitch.switching.env import EnvArrays, EnvConfig, ModeSwitchEnv, episode_summary
from modeswitch.switching.episodes import EpisodeTable, split_indices
from modeswitch.switching.vector_env import ModeSwitchVectorEnv

ENV_ID = "modeswitch/ModeSwitch-v0"

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="modeswitch.switching.env:ModeSwitchEnv")

__all__ = [
    "ENV_ID",
    "EnvArrays",
    "EnvConfig",
    "EpisodeTable",
    "ModeSwitchEnv",
    "ModeSwitchVectorEnv",
    "episode_summary",
    "split_indices",
]
