"""The agent recipe: one definition of the problem the DQN is trained on, shared by
``modeswitch agent train`` and the reproduce pipeline's agent stage.

The default is the constrained problem of docs/switching.md: most autonomous slots subject to
mean task success >= psi, with the corrected outcome (a wrong intention fails the task), the
recogniser's calibrated confidence in the analytic P_o, and error detection that re-plans
(``on_detection="replan"``: the task ends on the recogniser's final intention; docs/switching.md,
"Re-planning"). ``reward="paper"`` restores the paper's
reward, with the slot reward scaled so that a whole episode's slot rewards add up to at most
``PAPER_SLOT_REWARD_TOTAL`` (the paper's 1 per slot outweighs its terminal bonus of at most 100
over ~340 slots, and the agent learns to ignore P_o > psi).

Decisions every ``DECISION_INTERVAL`` slots (0.1 s at 100 Hz; the paper decides every slot)
and Monte-Carlo targets (``n_step`` longer than a decision episode) make the task's outcome,
paid only at the end, reach the first decision in one update: with one-step targets and
gamma = 1 it moves back one decision per target copy, and over 340 slot decisions the task
head had not learned anything after 120k steps (docs/switching.md, "Training").
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from modeswitch.completion import CompletionModel, ErrorCurve, IntentCalibration
from modeswitch.switching.env import EnvConfig
from modeswitch.switching.episodes import EpisodeTable
from modeswitch.switching.evaluate import detection_failure_rate

DECISION_INTERVAL = 10
# A re-plan needs the new leading belief to beat the switched-on intention's by this much: near
# the end of a letter the recogniser's belief flickers between the bowl letters, and each flicker
# re-planned onto a wrong letter fails a task already written (chosen on the training episodes,
# docs/switching.md, "The detection margin").
REPLAN_DETECTION_MARGIN = 0.4
PAPER_SLOT_REWARD_TOTAL = 10.0
CONSTRAINED_DQN: dict[str, Any] = {
    "n_step": 64,
    "num_envs": 64,
    "updates_per_step": 4,
    "explore_switch_probability": 0.05,
    "end_epsilon": 0.05,
}


def env_config(
    train_table: EpisodeTable, reward: str = "constrained", **overrides: Any
) -> EnvConfig:
    """The environment the agent trains in, for the episodes of ``train_table``."""
    return env_options(train_table.mean_length, reward, **overrides)


def env_options(length: float, reward: str = "constrained", **overrides: Any) -> EnvConfig:
    """The environment of the recipe for episodes of ``length`` slots on average."""
    base = _recipe_options(reward, length)
    return EnvConfig(**{"reward": reward, "reference_length": length, **base, **overrides})


def replans(reward: str, overrides: dict[str, Any]) -> bool:
    """Whether the recipe's environment (with ``overrides``) re-plans on error detection."""
    return env_options(1.0, reward, **overrides).on_detection == "replan"


def detection_margin(reward: str, overrides: dict[str, Any]) -> float:
    """The detection margin of the recipe's environment (with ``overrides``): the trajectory
    stage measures the re-planned completions under the same rule."""
    return env_options(1.0, reward, **overrides).detection_margin


def _recipe_options(reward: str, length: float) -> dict[str, Any]:
    if reward == "paper":
        return {"slot_reward": PAPER_SLOT_REWARD_TOTAL / length}
    return {
        "slot_reward": 1.0 / length,
        "decision_interval": DECISION_INTERVAL,
        "observe_fallback": True,
        "policy_returns": False,
        "on_detection": "replan",
        "detection_margin": REPLAN_DETECTION_MARGIN,
    }


def dqn_overrides(env: EnvConfig, **overrides: Any) -> dict[str, Any]:
    """DQNConfig fields for this environment (the constrained problem's, then ``overrides``)."""
    return {**(CONSTRAINED_DQN if env.reward == "constrained" else {}), **overrides}


def completion_model(
    eps_c: ErrorCurve,
    eps_t: ErrorCurve,
    train_table: EpisodeTable,
    env: EnvConfig,
    *,
    rho: float = 0.85,
    eps_d: float = 1e-5,
    eps_q: float = 1e-5,
    form: str = "corrected",
    eps_f: float | None = None,
) -> CompletionModel:
    """The completion model the agent is trained and judged with in ``env``: eps_f measured
    on the training beliefs under its detection rule (unless given) and, corrected, the
    recogniser's confidence calibrated on them."""
    if eps_f is None:
        measured = detection_failure_rate(train_table, env.detection_margin)
        eps_f = 0.0 if np.isnan(measured) else float(measured)
    calibration = None
    if form == "corrected":
        calibration = IntentCalibration.fit(episode_beliefs(train_table), train_table.labels)
    return CompletionModel(
        eps_c,
        eps_t,
        eps_f,
        rho=rho,
        eps_d=eps_d,
        eps_q=eps_q,
        form=form,
        calibration=calibration,
        replanning=env.on_detection == "replan",
    )


def episode_beliefs(table: EpisodeTable) -> Sequence[np.ndarray]:
    return [table.episode_beliefs(i) for i in range(table.n_episodes)]
