"""The switching rules, written once: what the agent observes, when it decides, when error
detection falls back, and which switch an episode is judged by.

The training environments (``ModeSwitchEnv``, ``ModeSwitchVectorEnv``), the runtime's operator
side (``runtime.pipeline.OperatorSide``) and the sessions' analytic P_o all call these, so a
policy meets in deployment exactly the problem it was trained on (tested slot by slot in
tests/test_switching_rules.py).

Timing, in slots: after observing slots 0..t the belief is L(t); when the mode of slot t is
autonomous, error detection reads L(t) first; then, on a decision slot (t a multiple of
``decision_interval``), the policy sees S(t) = [L(t), T(t), M(t)] and its action (0 stay,
1 toggle) sets the mode of slot t+1. Switching on, the robot takes argmax L(t) as the intention.
With ``policy_returns=False`` a toggle in autonomous mode does nothing: only error detection
(or a fail-safe) hands control back, and the policy's problem is when to switch.

What error detection does is ``on_detection``: "fallback" (the paper) hands control back to the
operator; "replan" keeps the task autonomous and tells the robot the new leading intention, and
the robot re-plans the remainder from what it has itself executed. The second suits letters that
share their beginning (a, c and d share the bowl): the robot draws the common part on the early,
ambiguous belief, and a later belief finishes it as the letter the operator is writing.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, fields

import numpy as np

from modeswitch.errors import ModeswitchError

TELE, AUTO = 0, 1
TIME_FEATURES = ("mean_fraction", "slots")
ON_DETECTION = ("fallback", "replan")
# Runtime events after which control is back with the operator and the judged switch restarts.
FALLBACK_EVENTS = ("detection_fallback", "bad_input", "model_error", "stall", "prediction_error")


@dataclass(frozen=True)
class SwitchRules:
    """reference_length: slots that T(t) = (t + 1) / reference_length is relative to
    (``time_feature="slots"``: T(t) = t + 1), capped at ``max_time_feature``; error detection
    falls back when the leading belief beats the switched-on intention's by more than
    ``detection_margin``. ``observe_fallback`` appends F(t), 1 once error detection has fallen
    back in this task (the system's own history, known on both sides): after a wrong switch the
    task is lost, and without F(t) a later confident belief looks the same as in a task still
    to be won. ``policy_returns``: the policy's toggle in autonomous mode returns control to
    the operator (the paper); False: it is ignored there, and only error detection falls back.
    ``on_detection``: "fallback" to the operator or "replan" on the new leading intention
    (module docstring)."""

    reference_length: float
    time_feature: str = "mean_fraction"
    max_time_feature: float = 3.0
    error_detection: bool = True
    detection_margin: float = 0.0
    decision_interval: int = 1
    observe_fallback: bool = False
    policy_returns: bool = True
    on_detection: str = "fallback"

    def __post_init__(self) -> None:
        if self.time_feature not in TIME_FEATURES:
            raise ModeswitchError(
                f"time_feature must be one of {list(TIME_FEATURES)}, got {self.time_feature!r}"
            )
        if self.on_detection not in ON_DETECTION:
            raise ModeswitchError(
                f"on_detection must be one of {list(ON_DETECTION)}, got {self.on_detection!r}"
            )
        if not (np.isfinite(self.reference_length) and self.reference_length > 0):
            raise ModeswitchError(f"reference_length must be > 0, got {self.reference_length!r}")
        if not self.max_time_feature > 0:
            raise ModeswitchError(f"max_time_feature must be > 0, got {self.max_time_feature!r}")
        if not 0.0 <= self.detection_margin < 1.0:
            raise ModeswitchError(
                f"detection_margin must be in [0, 1), got {self.detection_margin!r}"
            )
        if not (isinstance(self.decision_interval, int) and self.decision_interval >= 1):
            raise ModeswitchError(
                f"decision_interval must be an integer >= 1, got {self.decision_interval!r}"
            )

    def time(self, observed_slots: np.ndarray | int) -> np.ndarray:
        """T for ``observed_slots`` = t + 1 slots seen so far."""
        seen = np.asarray(observed_slots, dtype=np.float64)
        if self.time_feature == "slots":
            return seen.astype(np.float32)
        return np.minimum(seen / self.reference_length, self.max_time_feature).astype(np.float32)

    def observation(
        self,
        beliefs: np.ndarray,
        observed_slots: np.ndarray | int,
        mode: np.ndarray,
        fallbacks: np.ndarray | None = None,
    ) -> np.ndarray:
        """Rows S(t) = [L(t) (K), T(t), M(t)] (and F(t) with ``observe_fallback``) for a
        batch: beliefs (n, K), modes (n,), fallbacks so far (n,)."""
        n = beliefs.shape[0]
        t = np.broadcast_to(self.time(observed_slots), (n,))
        columns = [
            np.asarray(beliefs, dtype=np.float32),
            t[:, None],
            np.asarray(mode, dtype=np.float32).reshape(n, 1),
        ]
        if self.observe_fallback:
            seen = np.zeros(n) if fallbacks is None else np.asarray(fallbacks).reshape(n)
            columns.append((seen > 0).astype(np.float32)[:, None])
        return np.concatenate(columns, axis=1)

    def toggles(self, actions: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """Where actions (n,) change the mode (n,): every 1, or with ``policy_returns=False``
        only a 1 in teleoperation."""
        toggle = np.asarray(actions) == 1
        return toggle if self.policy_returns else toggle & (np.asarray(mode) == TELE)

    @property
    def replans(self) -> bool:
        """Error detection re-plans autonomously instead of falling back."""
        return self.on_detection == "replan"

    def is_decision(self, slot: np.ndarray | int) -> np.ndarray:
        return np.asarray(slot) % self.decision_interval == 0

    def detection_fires(
        self,
        beliefs: np.ndarray,
        intention: np.ndarray,
        autonomous: np.ndarray,
        leading: np.ndarray | None = None,
    ) -> np.ndarray:
        """Where autonomous mode on ``intention`` must fall back (or re-plan) given beliefs
        (n, K); ``leading``: their row maxima, when the caller has them already."""
        if not self.error_detection:
            return np.zeros(beliefs.shape[0], dtype=bool)
        rows = np.arange(beliefs.shape[0])
        held = beliefs[rows, np.maximum(intention, 0)]
        top = beliefs.max(axis=1) if leading is None else leading
        return np.asarray(autonomous, dtype=bool) & (top - held > self.detection_margin)


# The settings a training environment's EnvConfig carries and hands to SwitchRules by name (the
# runtime's RuntimeConfig holds a SwitchRules): a new rule is added here and in EnvConfig.
SWITCH_RULE_FIELDS = tuple(f.name for f in fields(SwitchRules))


def judged_switch(events: Iterable[tuple[int, str]]) -> int:
    """The slot of the switch an episode is judged by, from its (slot, kind) events in order:
    the first switch to autonomy since the last fallback to the operator, else the last switch;
    -1 when it never switched. The training environment keeps the same anchor as it steps."""
    anchor, last = -1, -1
    for slot, kind in events:
        if kind == "switch":
            last = slot
            if anchor < 0:
                anchor = slot
        elif kind in FALLBACK_EVENTS:
            anchor = -1
    return anchor if anchor >= 0 else last
