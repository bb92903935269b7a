"""The runtime's options and what its two sides exchange: ``RuntimeConfig``, packets, events.

Also the protocols the runtime needs from its models (``Recogniser``, ``Predictor``) and the
policy's and clock's types. ``runtime.pipeline`` puts the operator side
(``runtime.operator_side``) and the robot side (``runtime.robot_side``) together.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from modeswitch.errors import ModeswitchError
from modeswitch.switching.rules import SWITCH_RULE_FIELDS, SwitchRules
from modeswitch.trajectory.replan import PANDA_JOINT_VELOCITY_LIMITS

LOST_PACKET_POLICIES = ("hold", "extrapolate")
EVENT_KINDS = (
    "switch",
    "switch_back",
    "detection_fallback",
    "replan",
    "bad_input",
    "model_error",
    "stall",
    "prediction_error",
)
FAILSAFE_KINDS = ("bad_input", "model_error", "stall", "prediction_error")

Policy = Callable[[np.ndarray], Any]
Clock = Callable[[], float]


class RuntimeParameterError(ModeswitchError, ValueError):
    """A runtime parameter outside its domain (a ``ValueError`` too)."""


class Recogniser(Protocol):
    """What the operator side needs from ``modeswitch.intent.StreamingRecogniser``."""

    def update(self, k_t: Any) -> np.ndarray: ...

    def reset(self, stream_index: Any = None) -> None: ...


class Predictor(Protocol):
    """What the robot side needs from ``modeswitch.trajectory.TrajectoryPredictor``."""

    channels_: tuple[str, ...]

    def predict_many(
        self, prefixes: Sequence[np.ndarray], labels: Any, horizons: Any = None
    ) -> list[np.ndarray]: ...


@dataclass(frozen=True)
class RuntimeEvent:
    """One logged event: session index, slot, kind (``EVENT_KINDS``) and a message."""

    session: int
    slot: int
    kind: str
    message: str


@dataclass(frozen=True)
class Packet:
    """Payload of one teleoperation packet: k_t, the next slot's mode and the intention."""

    slot: int
    k: np.ndarray
    next_mode: int
    intention: int


@dataclass(frozen=True)
class RuntimeConfig:
    """Runtime options (slots and seconds); the switching ones come from the agent's EnvConfig.

    reference_length: slots that T(t) = (t+1) / reference_length is relative to (the agent's
    training mean length); ``time_feature="slots"`` uses t+1 instead. stall_budget_s: a slot
    whose processing takes longer falls back to teleoperation (None: the slot period; inf: off).
    lost_packet: "hold" the newest command or "extrapolate" it with its velocity for at most
    ``max_extrapolation_slots``. max_tail_slots: how long after the operator's last slot the
    robot may go on (finishing its predicted remainder, receiving late packets); None: the
    episode's own length. switch_repeats: autonomous slots after a switch in which the switch
    command is sent again (each a packet, counted in the load); 0: once, as the paper.
    """

    reference_length: float = 340.0
    slot_period_s: float = 0.01
    time_feature: str = "mean_fraction"
    max_time_feature: float = 3.0
    error_detection: bool = True
    detection_margin: float = 0.0
    decision_interval: int = 1
    observe_fallback: bool = False
    policy_returns: bool = True  # False: only error detection leaves autonomy (switching.rules)
    on_detection: str = "fallback"  # or "replan": autonomy goes on with the new intention
    stall_budget_s: float | None = None
    lost_packet: str = "hold"
    max_extrapolation_slots: int = 10
    joint_velocity_limits: tuple[float, ...] = PANDA_JOINT_VELOCITY_LIMITS
    max_tail_slots: int | None = None
    switch_repeats: int = 2

    def __post_init__(self) -> None:
        if not (math.isfinite(self.slot_period_s) and self.slot_period_s > 0):
            raise RuntimeParameterError(
                f"RuntimeConfig.slot_period_s must be > 0, got {self.slot_period_s!r}"
            )
        try:  # the switching rules' own fields are checked where the rules live
            self.rules  # noqa: B018
        except ModeswitchError as exc:
            raise RuntimeParameterError(f"RuntimeConfig.{exc}") from None
        if self.stall_budget_s is not None and not self.stall_budget_s > 0:
            raise RuntimeParameterError(
                f"RuntimeConfig.stall_budget_s must be > 0 or None, got {self.stall_budget_s!r}"
            )
        if self.lost_packet not in LOST_PACKET_POLICIES:
            raise RuntimeParameterError(
                f"RuntimeConfig.lost_packet must be one of "
                f"{list(LOST_PACKET_POLICIES)}, got {self.lost_packet!r}"
            )
        if min(self.max_extrapolation_slots, self.max_tail_slots or 0, self.switch_repeats) < 0:
            raise RuntimeParameterError(
                "max_extrapolation_slots, max_tail_slots and switch_repeats must be >= 0"
            )
        limits = np.asarray(self.joint_velocity_limits, dtype=float)
        if limits.ndim != 1 or limits.size == 0 or not np.all(limits > 0):
            raise RuntimeParameterError("joint_velocity_limits must be positive, one per joint")
        object.__setattr__(self, "joint_velocity_limits", tuple(float(v) for v in limits))

    @property
    def rules(self) -> SwitchRules:
        """The switching rules the training environment applies (``switching.rules``)."""
        return SwitchRules(**{name: getattr(self, name) for name in SWITCH_RULE_FIELDS})

    @property
    def stall_budget(self) -> float:
        return self.slot_period_s if self.stall_budget_s is None else float(self.stall_budget_s)

    def slot_cap(self, length: int) -> int:
        """Robot slots a session of ``length`` operator slots may run (with the tail)."""
        return length + (length if self.max_tail_slots is None else self.max_tail_slots)

    @classmethod
    def from_agent_meta(cls, meta: dict[str, Any], **overrides: Any) -> RuntimeConfig:
        """The switching options the agent was trained with (``agent.json``'s ``env``)."""
        env = dict(meta.get("env") or {})
        if env.get("observe_switch"):
            raise RuntimeParameterError(
                "the agent was trained with observe_switch=True, which "
                "the runtime does not provide; retrain it without"
            )
        keys = [name for name in SWITCH_RULE_FIELDS if name != "reference_length"]
        values: dict[str, Any] = {k: env[k] for k in keys if k in env}
        if env.get("reference_length"):
            values["reference_length"] = float(env["reference_length"])
        return cls(**{**values, **overrides})
