"""Evaluate switching policies on held-out episodes: load reduction, P_o, success, switches.

A policy is any callable mapping a batch of observations (N, K+2) to actions (N,). Every
episode of the table is played once (sequential order, environment i plays episode i, seeded
``seed + i`` so every policy faces the same per-episode random draws).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from modeswitch.errors import renamed
from modeswitch.switching.env import CompletionLike, EnvArrays, EnvConfig, ModeSwitchEnv
from modeswitch.switching.episodes import EpisodeTable
from modeswitch.switching.vector_env import ModeSwitchVectorEnv

Policy = Callable[[np.ndarray], np.ndarray]
SUMMARY_KEYS = (
    "episode",
    "d",
    "Z",
    "load_reduction",
    "switches",
    "fallbacks",
    "P_o",
    "success",
    "final_mode",
    "switch_fraction",
    "wrong_switches",
    "caught_wrong_switches",
    "bonus",
    "task_success",
)


def rollout(
    policy: Policy,
    table: EpisodeTable,
    completion: CompletionLike,
    env_config: EnvConfig | None = None,
    *,
    copies: int = 1,
    seed: int = 0,
    arrays: EnvArrays | None = None,
) -> dict[str, np.ndarray]:
    """Play every episode ``copies`` times at once; per-episode results shaped (copies, n).

    Copy c of episode i runs in environment c * n + i, so a policy can hold per-copy parameters
    (the threshold grid search evaluates all its candidates in one pass).
    """
    config = replace(env_config or EnvConfig(), episode_order="sequential")
    if arrays is not None and arrays.config != config:
        arrays = None
    n = table.n_episodes
    # Without auto-reset a finished environment stops: it reports its episode once and earns
    # nothing after, and no environment plays the episodes after its own.
    envs = ModeSwitchVectorEnv(
        table, completion, n * copies, config, arrays=arrays, autoreset=False
    )
    obs, _ = envs.reset(seed=seed)
    returns = np.zeros(n * copies)
    results = {
        key: np.zeros(n * copies, dtype=bool if key == "success" else np.float64)
        for key in SUMMARY_KEYS
    }
    while not envs.finished.all():
        obs, rewards, terminated, _, infos = envs.step(policy(obs))
        returns += rewards
        if terminated.any():
            for key in SUMMARY_KEYS:
                results[key][terminated] = infos[key][terminated]
    results["return"] = returns
    return {k: v.reshape(copies, n) if copies > 1 else v for k, v in results.items()}


def summarise(per_episode: dict[str, np.ndarray], psi: float = 0.85) -> dict[str, float]:
    """The headline numbers over episodes (means per episode unless named otherwise)."""
    wrong = int(np.sum(per_episode["wrong_switches"]))
    caught = int(np.sum(per_episode["caught_wrong_switches"]))
    return {
        "episodes": int(np.size(per_episode["d"])),
        "comm_load_reduction": float(np.mean(per_episode["load_reduction"])),
        "task_completion_probability": float(np.mean(per_episode["P_o"])),
        "p_o_above_psi": float(np.mean(per_episode["P_o"] > psi)),
        "success_rate": float(np.mean(per_episode["success"])),
        "task_success": float(np.mean(per_episode["task_success"])),
        "switches": float(np.mean(per_episode["switches"])),
        "fallbacks": float(np.mean(per_episode["fallbacks"])),
        "switch_fraction": float(np.mean(per_episode["switch_fraction"])),
        "mean_return": float(np.mean(per_episode["return"]))
        if "return" in per_episode
        else float("nan"),
        "wrong_switches": wrong,
        "eps_f_measured": (wrong - caught) / wrong if wrong else float("nan"),
    }


summarize = renamed(summarise, "summarize")  # the spelling before #18


def evaluate_policies(
    policies: dict[str, Policy | dict[str, np.ndarray]],
    table: EpisodeTable,
    completion: CompletionLike,
    env_config: EnvConfig | None = None,
    *,
    seed: int = 0,
) -> dict[str, dict[str, float]]:
    """Summaries per policy; a value may also be precomputed per-episode results (the oracle)."""
    config = env_config or EnvConfig()
    out = {}
    for name, policy in policies.items():
        per_episode = (
            policy
            if isinstance(policy, dict)
            else rollout(policy, table, completion, config, seed=seed)
        )
        out[name] = summarise(per_episode, config.psi)
    return out


def trace_episode(
    policy: Policy,
    table: EpisodeTable,
    completion: CompletionLike,
    env_config: EnvConfig | None,
    episode: int,
    seed: int = 0,
) -> dict[str, Any]:
    """Slot by slot record of one episode (mode, actions, fallbacks, beliefs) for the plots."""
    env = ModeSwitchEnv(table, completion, env_config or EnvConfig())
    obs, _ = env.reset(seed=seed, options={"episode": episode})
    modes, actions, fallbacks = [0], [], []
    while True:
        a = int(policy(obs[None, :])[0])
        obs, _, terminated, _, info = env.step(a)
        covered = len(info["slot_modes"])
        actions.extend([a] + [0] * (covered - 1))
        fallbacks.extend(info["slot_fallbacks"])
        modes.extend(info["slot_modes"])
        if terminated:
            break
    return {
        "beliefs": table.episode_beliefs(episode),
        "label": int(table.labels[episode]),
        "classes": table.classes,
        "mode": np.array(modes),
        "actions": np.array(actions),
        "fallback": np.array([False, *fallbacks]),
        "summary": info,
    }


def detection_failure_rate(table: EpisodeTable, margin: float = 0.0) -> float:
    """eps_f of the error-detection mechanism itself, independent of any policy.

    Over every slot of every episode where the belief's leader is wrong: the fraction from which
    a switch to autonomy on that wrong intention would never be caught (the belief never moves
    away from it by more than ``margin`` before the last decision). NaN if no slot is wrong.
    """
    wrong_total, missed = 0, 0
    for i in range(table.n_episodes):
        beliefs = table.episode_beliefs(i)
        leader = beliefs.argmax(axis=1)
        beaten = beliefs.max(axis=1, keepdims=True) - beliefs > margin
        checkable = beaten[1:-1]  # detection reads L(t+1) for decisions t = 0 .. Z-3
        caught_after = np.flip(np.logical_or.accumulate(np.flip(checkable, 0), axis=0), 0)
        caught_after = np.vstack([caught_after, np.zeros((2, beliefs.shape[1]), bool)])
        wrong = np.flatnonzero(leader[:-1] != table.labels[i])
        wrong_total += wrong.size
        missed += int(np.sum(~caught_after[wrong, leader[wrong]]))
    return missed / wrong_total if wrong_total else float("nan")
