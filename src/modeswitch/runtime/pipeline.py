"""The per-slot runtime a deployment runs: operator side, packet channel, robot side.

Operator side (``OperatorSide``, batched over sessions): every slot it takes the operator's
command k_t, updates the streaming recogniser (L(t)), applies error detection in autonomous mode,
asks the policy for [L(t), T(t), M(t)] and sends a packet in teleoperation mode. The packet
carries k_t, the mode of the *next* slot and the intention, so the switch-to-autonomy command
rides on the last teleoperation packet. In autonomous mode nothing is sent, except that the
switch command is repeated in the first ``switch_repeats`` autonomous slots (with that slot's
k_t): a lost switch command would otherwise leave the robot holding the last command while the
operator side has stopped sending, and the task is lost.

Robot side (``RobotSide``, the teleoperator of the teleoperation literature; one per session): in
teleoperation it executes the joint angles of the newest received command, holding it (or
extrapolating it with its velocity, ``lost_packet="extrapolate"``) over lost or late packets; on a
switch command it predicts the remainder from its own received history (gaps interpolated, horizon
estimated by the predictor) and executes it slot by slot; a teleoperation packet received in
autonomous mode hands control back to the operator; a repeat of the switch command (same intention)
in autonomous mode changes nothing. Every joint target is rate-limited to the Panda's joint
velocity limits, so a fallback never jumps.

Fail-safe: a NaN, missing or misshapen command, an exception or a non-finite output from any
model, or a slot whose processing exceeds ``stall_budget_s`` (on an injectable clock) puts the
session in teleoperation from the next slot and is logged as a ``RuntimeEvent``; the loop never
raises for them. See docs/runtime.md, "Runtime pipeline and sessions".
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from modeswitch.data.format import joint_rows
from modeswitch.runtime.config import (
    EVENT_KINDS,
    FAILSAFE_KINDS,
    LOST_PACKET_POLICIES,
    Clock,
    Packet,
    Policy,
    Predictor,
    Recogniser,
    RuntimeConfig,
    RuntimeEvent,
    RuntimeParameterError,
)
from modeswitch.runtime.network import PacketChannel
from modeswitch.runtime.operator_side import OperatorSide, OperatorStep, OperatorTrace, slot_rows
from modeswitch.runtime.robot_side import RobotSide, joint_plan, predict_plans, robot_finished
from modeswitch.switching.rules import AUTO, TELE
from modeswitch.trajectory.replan import PANDA_JOINT_VELOCITY_LIMITS

__all__ = [
    "AUTO",
    "EVENT_KINDS",
    "FAILSAFE_KINDS",
    "LOST_PACKET_POLICIES",
    "PANDA_JOINT_VELOCITY_LIMITS",
    "TELE",
    "Clock",
    "ControlResult",
    "OperatorSide",
    "OperatorStep",
    "OperatorTrace",
    "Packet",
    "Policy",
    "Predictor",
    "Recogniser",
    "RobotSide",
    "RuntimeConfig",
    "RuntimeEvent",
    "RuntimeParameterError",
    "joint_plan",
    "joint_rows",
    "run_control_loop",
    "slot_rows",
]


@dataclass
class ControlResult:
    """What one session's control loop did.

    Operator slots (Z,): mode, sent, delivered (the packet reached the robot), beliefs (Z, K),
    intention; robot slots (S >= Z): q_targets (S, joints), robot_mode; executed_command (Z,)
    bool: the robot executed that slot's command; events: this session's ``RuntimeEvent``s.
    """

    mode: np.ndarray
    sent: np.ndarray
    delivered: np.ndarray
    beliefs: np.ndarray
    intention: np.ndarray
    q_targets: np.ndarray
    robot_mode: np.ndarray
    executed_command: np.ndarray
    events: list[RuntimeEvent] = field(default_factory=list)

    @property
    def slots(self) -> int:
        return int(self.mode.size)

    @property
    def packets_sent(self) -> int:
        return int(self.sent.sum())

    @classmethod
    def from_slots(
        cls,
        length: int,
        n_classes: int,
        *,
        operator: OperatorTrace,
        delivered_slots: Sequence[int],
        executed_slots: Sequence[int],
        q_targets: Sequence[np.ndarray],
        robot_mode: Sequence[int],
        events: list[RuntimeEvent],
    ) -> ControlResult:
        """The result from per-slot records: ``operator`` (an ``OperatorTrace``) of its
        ``length`` operator slots; the robot's delivered and executed operator slots may reach
        past them (the tail)."""
        delivered = np.zeros(length, dtype=bool)
        delivered[[s for s in delivered_slots if s < length]] = True
        executed = np.zeros(length, dtype=bool)
        executed[[s for s in executed_slots if s < length]] = True
        return cls(
            mode=np.asarray(operator.mode, dtype=np.int8),
            sent=np.asarray(operator.sent, dtype=bool),
            delivered=delivered,
            beliefs=np.asarray(operator.beliefs, dtype=np.float32).reshape(-1, n_classes),
            intention=np.asarray(operator.intention, dtype=np.int64),
            q_targets=np.asarray(q_targets),
            robot_mode=np.asarray(robot_mode, np.int8),
            executed_command=executed,
            events=events,
        )


@dataclass
class _Track(OperatorTrace):
    length: int
    robot: RobotSide
    channel: PacketChannel
    targets: list[np.ndarray] = field(default_factory=list)
    robot_mode: list[int] = field(default_factory=list)
    delivered_slots: list[int] = field(default_factory=list)
    done: bool = False


def run_control_loop(
    commands: Sequence[Any],
    channels: Sequence[PacketChannel],
    recogniser: Recogniser,
    policy: Policy,
    predictor: Predictor | None,
    channel_names: Sequence[str],
    n_classes: int,
    config: RuntimeConfig | None = None,
    *,
    q_start: Sequence[np.ndarray] | None = None,
    clock: Clock = time.perf_counter,
    slot_times: list[float] | None = None,
) -> list[ControlResult]:
    """Run sessions in lockstep, slot by slot, and return each session's ``ControlResult``.

    ``commands[i]`` is session i's commands: an array (C, Z_i) or a sequence of per-slot rows
    (a row may be None or malformed: a bad input). ``channels[i]`` its packet channel (fresh).
    ``recogniser`` streams len(commands) sessions. ``slot_times`` collects each slot's
    processing time (seconds on ``clock``).
    """
    config = config or RuntimeConfig()
    n = len(commands)
    if n == 0 or len(channels) != n:
        raise RuntimeParameterError(
            f"need one channel per session: {n} sessions, {len(channels)} channels"
        )
    names = tuple(channel_names)
    rows_of = [slot_rows(c, len(names)) for c in commands]
    q_rows = joint_rows(names, "q")
    if q_rows is None:
        raise RuntimeParameterError(f"the channels {list(names)} have no joint angles q1..")
    starts = q_start or [np.asarray(rows[0], dtype=float)[q_rows] for rows in rows_of]
    operator = OperatorSide(recogniser, policy, n, len(names), n_classes, config)
    tail = config.max_tail_slots
    tracks = [
        _Track(
            len(rows),
            RobotSide(names, starts[i], config, 2 * len(rows) + (tail or 0) + 8),
            channels[i],
        )
        for i, rows in enumerate(rows_of)
    ]
    horizon = max(config.slot_cap(t.length) for t in tracks)
    for slot in range(horizon):
        if all(t.done for t in tracks):
            break
        started = clock()
        active = np.array([slot < t.length for t in tracks])
        if active.any():
            row = [rows_of[i][slot] if active[i] else None for i in range(n)]
            step = operator.step(row, active)
            _record_operator(tracks, step, active, slot)
        _step_robots(tracks, operator, predictor, slot)
        elapsed = clock() - started
        if slot_times is not None:
            slot_times.append(elapsed)
        if elapsed > config.stall_budget and active.any():
            operator.force_tele(
                np.flatnonzero(active),
                "stall",
                f"slot took {elapsed * 1e3:.2f} ms > budget {config.stall_budget * 1e3:.2f} ms",
            )
    return [_result(i, t, operator.events, n_classes) for i, t in enumerate(tracks)]


def _record_operator(
    tracks: list[_Track], step: OperatorStep, active: np.ndarray, slot: int
) -> None:
    for i in np.flatnonzero(active):
        track = tracks[i]
        track.append(step, i)
        if step.send[i]:
            track.channel.transmit(slot, step.packet(i, slot))


def _step_robots(
    tracks: list[_Track],
    operator: OperatorSide,
    predictor: Predictor | None,
    slot: int,
) -> None:
    live = [i for i, t in enumerate(tracks) if not t.done]
    for i in live:
        delivered = [p for p, _ in tracks[i].channel.deliver(slot)]
        tracks[i].delivered_slots.extend(p.slot for p in delivered)
        tracks[i].robot.receive(delivered)
    requests = {i: r for i in live if (r := tracks[i].robot.prediction_request()) is not None}
    if requests:
        _plan(tracks, operator, predictor, requests, slot)
    for i in live:
        track = tracks[i]
        track.targets.append(track.robot.target())
        track.robot_mode.append(track.robot.mode)
        delay = track.channel.config.max_delay_slots
        track.done = robot_finished(track.robot, slot, track.length, delay)


def _plan(
    tracks: list[_Track],
    operator: OperatorSide,
    predictor: Predictor | None,
    requests: dict[int, tuple[np.ndarray, int]],
    slot: int,
) -> None:
    """One batched prediction for every robot that received a switch command this slot."""
    order = list(requests)
    try:
        robots = [tracks[i].robot for i in order]
        predicted_q = predict_plans(predictor, [requests[i] for i in order], robots)
    except Exception as exc:  # any model failure must fall back, not crash
        for i in order:
            tracks[i].robot.abandon_plan()
            if slot < tracks[i].length:
                operator.force_tele(
                    i, "prediction_error", f"predictor: {type(exc).__name__}: {exc}"
                )
        return
    for i, q in zip(order, predicted_q, strict=True):
        tracks[i].robot.start_plan(q)


def _result(i: int, track: _Track, events: list[RuntimeEvent], n_classes: int) -> ControlResult:
    return ControlResult.from_slots(
        track.length,
        n_classes,
        operator=track,
        delivered_slots=track.delivered_slots,
        executed_slots=track.robot.used,
        q_targets=track.targets,
        robot_mode=track.robot_mode,
        events=[e for e in events if e.session == i],
    )
