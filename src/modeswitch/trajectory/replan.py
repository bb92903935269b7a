"""Re-planning a completion from the robot's own path (the runtime's ``on_detection="replan"``).

When the recogniser's belief moves away from the intention the robot is completing, the robot
plans the remainder again for the new intention. It cannot use the operator's commands it never
received; its prefix is what it received up to the switch followed by what it has executed
itself since (``own_commands``). ``replanned_plan`` assembles the joint plan a robot executes
under a schedule of re-plans, for the closed-loop completions that measure the protocol.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from modeswitch.data.format import joint_rows
from modeswitch.errors import ModeswitchError

# Franka Emika Panda joint velocity limits, rad/s (datasheet): the runtime's robot rate-limits
# every joint target to them, and a re-planned completion is measured the same way.
PANDA_JOINT_VELOCITY_LIMITS = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)


def own_commands(
    received: np.ndarray, q: np.ndarray, channels: Sequence[str], slot_period_s: float
) -> np.ndarray:
    """The robot's own slots as commands (channels, n): its joint targets ``q`` (joints, n) in
    q1.., their velocity and acceleration by differences in v1.. and a1.. (when present), every
    other channel held at the last received command (``received`` (channels, m >= 1))."""
    q_rows = joint_rows(channels, "q")
    if q_rows is None or q.shape[0] != len(q_rows):
        raise ModeswitchError(f"channels {list(channels)} do not carry the {q.shape[0]} joints")
    own = np.repeat(received[:, -1:], q.shape[1], axis=1)
    own[q_rows] = q
    previous, last = q, received[q_rows, -1:]
    for rows in (joint_rows(channels, "v"), joint_rows(channels, "a")):
        if rows is None or len(rows) != len(q_rows):
            break
        derivative = np.diff(np.concatenate([last, previous], axis=1), axis=1) / slot_period_s
        own[rows] = derivative
        previous, last = derivative, received[rows, -1:]
    return own


@dataclass(frozen=True)
class Replan:
    """A re-plan after ``offset`` slots of the autonomous part, on intention ``label``."""

    offset: int
    label: Any


def replanned_plan(
    predictor: Any,
    prefix: np.ndarray,
    label: Any,
    replans: Sequence[Replan],
    channels: Sequence[str],
    slot_period_s: float,
    horizon: int | None = None,
    step_limit: np.ndarray | None = None,
) -> np.ndarray:
    """The joint plan (joints, H) a robot executes when it switches after ``prefix`` (channels,
    P) on ``label`` and re-plans as ``replans`` say (offsets increasing): each plan is followed
    up to the next re-plan (the last pose held when it ends sooner), then the next one is
    predicted from the prefix and everything executed since. With ``step_limit`` (per joint and
    slot, the runtime's rate limit) the executed parts are the rate-limited targets the robot
    reached, as ``RobotSide.target`` makes them."""
    rows = joint_rows(predictor.channels_, "q")
    if rows is None:
        raise ModeswitchError(f"predictor channels {list(predictor.channels_)} hold no joints")
    horizons = None if horizon is None else [horizon]
    plan = np.asarray(predictor.predict_many([prefix], [label], horizons)[0])[rows]
    start = prefix[joint_rows(channels, "q") or [], -1]
    for replan in replans:
        if replan.offset < 0:
            raise ModeswitchError(f"a re-plan offset must be >= 0, got {replan.offset}")
        done = plan[:, : replan.offset]
        if 0 < done.shape[1] < replan.offset:
            held = np.repeat(done[:, -1:], replan.offset - done.shape[1], axis=1)
            done = np.concatenate([done, held], axis=1)
        if step_limit is not None:  # what the robot reached: the earlier parts already are
            done = rate_limited(done, start, step_limit)
        history = np.concatenate(
            [prefix, own_commands(prefix, done, channels, slot_period_s)], axis=1
        )
        left = None if horizon is None else [max(horizon - replan.offset, 1)]
        again = np.asarray(predictor.predict_many([history], [replan.label], left)[0])[rows]
        plan = np.concatenate([done, again], axis=1)
    return plan


def rate_limited(targets: np.ndarray, start: np.ndarray, step_limit: np.ndarray) -> np.ndarray:
    """The joint positions (joints, n) a robot reaches following ``targets`` from ``start``
    when each joint moves at most ``step_limit`` per slot."""
    out, q = np.empty_like(targets, dtype=np.float64), np.asarray(start, dtype=np.float64)
    limit = np.asarray(step_limit, dtype=np.float64)
    for i in range(targets.shape[1]):
        q = q + np.clip(targets[:, i] - q, -limit, limit)
        out[:, i] = q
    return out
