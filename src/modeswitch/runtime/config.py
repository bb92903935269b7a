"""The runtime's options and what its two sides exchange: ``RuntimeConfig``, packets, events.

Also the protocols the runtime needs from its models (``Recogniser``, ``Predictor``) and the
policy's and clock's types. ``runtime.pipeline`` puts the operator side
(``runtime.operator_side``) and the robot side (``runtime.robot_side``) together.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from modeswitch.errors import ModeswitchError
from modeswitch.switching.rules import SWITCH_RULE_FIELDS, SwitchRules
from modeswitch.trajectory.replan import PANDA_JOINT_VELOCITY_LIMITS

LOST_PACKET_POLICIES = ("hold", "extrapolate")
# T(t)'s reference when no agent says otherwise: about the mean length of our letters, in slots
DEFAULT_REFERENCE_LENGTH = 340.0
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
    """Runtime options (slots and seconds).

    rules: the switching rules, the same block the training environment builds from its
    ``EnvConfig`` (``from_agent_meta`` reads them from the agent's ``agent.json``).
    stall_budget_s: a slot whose processing takes longer falls back to teleoperation (None: the
    slot period; inf: off). lost_packet: "hold" the newest command or "extrapolate" it with its
    velocity for at most ``max_extrapolation_slots``. max_tail_slots: how long after the
    operator's last slot the robot may go on (finishing its predicted remainder, receiving late
    packets); None: the episode's own length. switch_repeats: autonomous slots after a switch in
    which the switch command is sent again (each a packet, counted in the load); 0: once, as
    the paper.
    """

    rules: SwitchRules = field(
        default_factory=lambda: SwitchRules(reference_length=DEFAULT_REFERENCE_LENGTH)
    )
    slot_period_s: float = 0.01  # seconds per slot
    stall_budget_s: float | None = None  # a slower slot falls back (None: the slot period)
    lost_packet: str = "hold"  # or "extrapolate" a lost command with its velocity
    max_extrapolation_slots: int = 10  # at most this many slots extrapolated
    joint_velocity_limits: tuple[float, ...] = PANDA_JOINT_VELOCITY_LIMITS  # rad/s per joint
    max_tail_slots: int | None = None  # after the operator's last slot (None: its length)
    switch_repeats: int = 2  # autonomous slots after a switch that resend the command

    def __post_init__(self) -> None:
        if not (math.isfinite(self.slot_period_s) and self.slot_period_s > 0):
            raise RuntimeParameterError(
                f"RuntimeConfig.slot_period_s must be > 0, got {self.slot_period_s!r}"
            )
        if not isinstance(self.rules, SwitchRules):
            raise RuntimeParameterError(
                f"RuntimeConfig.rules must be a SwitchRules, got {type(self.rules).__name__}"
            )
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

    def with_rules(self, **changes: Any) -> RuntimeConfig:
        """This configuration with some switching rules changed."""
        try:
            return replace(self, rules=replace(self.rules, **changes))
        except ModeswitchError as exc:
            raise RuntimeParameterError(f"RuntimeConfig.rules.{exc}") from None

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
        values["reference_length"] = float(env.get("reference_length") or DEFAULT_REFERENCE_LENGTH)
        values.update({k: overrides.pop(k) for k in list(overrides) if k in SWITCH_RULE_FIELDS})
        try:
            rules = SwitchRules(**values)
        except ModeswitchError as exc:
            raise RuntimeParameterError(f"RuntimeConfig.rules.{exc}") from None
        return cls(rules=rules, **overrides)
