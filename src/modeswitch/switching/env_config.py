"""The environment's options (``EnvConfig``) and what it needs from a completion model."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Protocol

from numpy.typing import ArrayLike

from modeswitch.errors import ModeswitchError
from modeswitch.switching.rules import SWITCH_RULE_FIELDS, SwitchRules

OUTCOMES = ("analytic", "sampled")
REWARDS = ("paper", "constrained")
NETWORK_ERRORS = ("task", "packet")
EPISODE_ORDERS = ("random", "sequential")


class CompletionLike(Protocol):
    """What the environment needs from ``modeswitch.completion.CompletionModel``."""

    rho: float
    eps_d: float
    eps_q: float
    form: str

    @property
    def teleoperation_success(self) -> float: ...

    def eps_t(self, observation_fraction: ArrayLike) -> Any: ...

    def success_probability(
        self, p_tele: ArrayLike, switch_fraction: ArrayLike, confidence: ArrayLike | None = None
    ) -> Any: ...


_MOST_REWARD = 1e6  # a reward scale beyond this overflows a return summed over an episode


@dataclass(frozen=True)
class EnvConfig:
    """Environment options; defaults follow the paper where it says something."""

    psi: float = 0.85  # the required task completion probability
    # "paper": 1 per autonomous slot (times slot_reward) and the bonus when the outcome says
    # the task completed; "constrained": the slot rewards only, with the episode's task success
    # in info["task_success"] for a learner that keeps mean task success >= psi (dqn.py).
    reward: str = "paper"
    # what earns the paper reward's bonus: "analytic" (P_o) or "sampled" (a draw of it)
    outcome: str = "analytic"
    slot_reward: float = 1.0  # reward per autonomous slot
    bonus_scale: float = 100.0  # the paper's terminal bonus: this times P_o when the task completes
    # Paid (negative) at the end when the task is judged not completed; 0: the paper's reward,
    # under which a policy that misses psi on most episodes can out-earn one that meets it.
    miss_penalty: float = 0.0
    # fall back (or re-plan) when the belief changes in autonomy
    error_detection: bool = SwitchRules.error_detection
    # ... when the new leading belief beats the switched-on intention's by more than this
    detection_margin: float = SwitchRules.detection_margin
    # S(t)'s time: "mean_fraction" (slots over reference_length) or "slots"
    time_feature: str = SwitchRules.time_feature
    reference_length: float | None = None  # slots the time divides by (None: the mean length)
    max_time_feature: float = SwitchRules.max_time_feature  # the time feature's clip
    # teleoperated success: "task" (P_mu) or "packet" (rho times the link's success per packet)
    network_errors: str = "task"
    episode_order: str = "random"  # the episodes at reset: "random" or "sequential"
    # slots per agent decision; 1: every slot, as the paper
    decision_interval: int = SwitchRules.decision_interval
    # Append T at the judged switch (the first switch to autonomy since the last fallback; 0 when
    # there is none) to S(t). The outcome depends on it and the paper's S(t) cannot tell it.
    observe_switch: bool = False
    # Append F(t): 1 once error detection has fallen back in this task (switching.rules).
    observe_fallback: bool = SwitchRules.observe_fallback
    # False: only error detection leaves autonomy (switching.rules)
    policy_returns: bool = SwitchRules.policy_returns
    # on detection: "fallback" to the operator, or "replan" (autonomy goes on, re-planned)
    on_detection: str = SwitchRules.on_detection

    def __post_init__(self) -> None:
        _check_choice("reward", self.reward, REWARDS)
        _check_choice("outcome", self.outcome, OUTCOMES)
        _check_choice("network_errors", self.network_errors, NETWORK_ERRORS)
        _check_choice("episode_order", self.episode_order, EPISODE_ORDERS)
        if not 0.0 <= self.psi <= 1.0:
            raise ModeswitchError(f"EnvConfig.psi must be in [0, 1], got {self.psi}")
        try:  # the switching rules' own fields are checked where the rules live
            self.rules(self.reference_length if self.reference_length is not None else 1.0)
        except ModeswitchError as exc:
            raise ModeswitchError(f"EnvConfig.{exc}") from None
        rewards = (self.bonus_scale, self.slot_reward, self.miss_penalty)
        if not all(0 <= r <= _MOST_REWARD for r in rewards):
            raise ModeswitchError(
                f"EnvConfig.bonus_scale, slot_reward and miss_penalty must be in [0, "
                f"{_MOST_REWARD:g}], got {list(rewards)}"
            )

    def rules(self, reference_length: float) -> SwitchRules:
        """The switching rules these options describe, for a time feature relative to
        ``reference_length`` slots."""
        own = {name: getattr(self, name) for name in SWITCH_RULE_FIELDS}
        return SwitchRules(**{**own, "reference_length": reference_length})

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EnvConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ModeswitchError(
                f"unknown environment option(s) {sorted(unknown)}; known: {sorted(known)}"
            )
        return cls(**data)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ModeswitchError(f"EnvConfig.{name} must be one of {list(choices)}, got {value!r}")
