"""The robot's half of the runtime (``RobotSide``, one per session).

In teleoperation it executes the joint angles of the newest received command, holding it (or
extrapolating it with its velocity) over lost or late packets; on a switch command it predicts
the remainder from its own received history and executes it slot by slot; every joint target
is rate-limited to the joint velocity limits. See ``runtime.pipeline`` for the whole loop.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from modeswitch.data.format import joint_rows
from modeswitch.runtime.config import Packet, Predictor, RuntimeConfig, RuntimeParameterError
from modeswitch.switching.rules import AUTO, TELE
from modeswitch.trajectory.replan import own_commands


class RobotSide:
    """The robot's half of the runtime for one session (see the module docstring)."""

    def __init__(
        self,
        channels: Sequence[str],
        q_start: np.ndarray,
        config: RuntimeConfig | None = None,
        max_slots: int = 100_000,
    ) -> None:
        self.config = config or RuntimeConfig()
        self.channels = tuple(channels)
        q_rows = joint_rows(self.channels, "q")
        if q_rows is None:
            raise RuntimeParameterError(f"the channels {list(self.channels)} have no q1..")
        self.q_rows, self.v_rows = q_rows, joint_rows(self.channels, "v")
        if len(self.config.joint_velocity_limits) != len(q_rows):
            raise RuntimeParameterError(
                f"joint_velocity_limits has {len(self.config.joint_velocity_limits)} values for "
                f"{len(q_rows)} joints"
            )
        self._step_limit = np.asarray(self.config.joint_velocity_limits) * self.config.slot_period_s
        self.q = np.asarray(q_start, dtype=np.float64).copy()
        self.mode = TELE
        self.history = np.zeros((len(self.channels), max_slots))
        self.received = np.zeros(max_slots, dtype=bool)
        self.latest: Packet | None = None
        self._age = 0
        self.plan: np.ndarray | None = None
        self.intention = -1  # the intention of the plan in execution
        self._plan_index = 0
        self.pending: Packet | None = None
        self.used: list[int] = []  # operator slots whose commands the robot executed
        self.clock = 0  # robot slots run so far (the control loop's slot)
        self._executed = np.zeros((len(q_rows), max_slots))  # its joint target, per slot
        self._replanning = False  # the pending command re-plans the running task
        self._task_from = -1  # operator slot of the switch command the task's first plan used
        self._task_clock = -1  # robot slot that executed that command

    def receive(self, packets: Sequence[Packet]) -> None:
        """Packets delivered this slot, oldest first (the newest one counts)."""
        self._age += 1
        for packet in packets:
            if 0 <= packet.slot < self.received.size:
                self.history[:, packet.slot] = packet.k
                self.received[packet.slot] = True
            if self.latest is None or packet.slot > self.latest.slot:
                self.latest, self._age = packet, 0
        if self._age == 0 and self.latest is not None:
            self._on_new_command(self.latest)

    def _on_new_command(self, packet: Packet) -> None:
        if self.mode == AUTO and packet.next_mode == AUTO:
            if packet.intention == self.intention:
                return  # a repeat of the switch command this plan came from
            if self.config.rules.on_detection == "replan":
                self.pending, self._replanning = packet, True
                return
        if self.mode == AUTO:
            self.mode, self.plan = TELE, None
        self.pending = packet if packet.next_mode == AUTO else None
        self._replanning = False

    def prediction_request(self) -> tuple[np.ndarray, int] | None:
        """(received history up to the switch packet, gaps interpolated; intention) or None."""
        if self.pending is None:
            return None
        end = (self._task_from if self._replanning else self.pending.slot) + 1
        got = np.flatnonzero(self.received[:end])
        grid = np.arange(end)
        prefix = np.stack([np.interp(grid, got, row[got]) for row in self.history[:, :end]])
        if self._replanning:  # then what it has executed itself since the switch
            q = self._executed[:, self._task_clock + 1 : self.clock]
            own = own_commands(prefix, q, self.channels, self.config.slot_period_s)
            prefix = np.concatenate([prefix, own], axis=1)
        return prefix, int(self.pending.intention)

    def start_plan(self, predicted_q: np.ndarray) -> None:
        """Execute the switch packet's own command now, then this predicted remainder (joints,
        H) slot by slot."""
        assert self.latest is not None and self.pending is not None
        if self._replanning:  # on from where the robot is: the operator's k_t is not its own
            self.plan, self._replanning = predicted_q, False
        else:
            own = self.latest.k[self.q_rows].astype(np.float64)[:, None]
            self.used.append(self.latest.slot)
            self.plan = np.concatenate([own, predicted_q], axis=1)
            self._task_from, self._task_clock = self.pending.slot, self.clock
        self.intention = self.pending.intention
        self._plan_index, self.mode, self.pending = 0, AUTO, None

    def abandon_plan(self) -> None:
        """The prediction failed: stay in (or, for a re-plan, return to) teleoperation, holding
        where the robot is until the operator's next command (the operator side is told to)."""
        if self._replanning:
            self.mode, self.plan = TELE, None
            self.latest = None  # not the re-plan packet's k_t: the operator's hand is elsewhere
        self.pending, self._replanning = None, False

    @property
    def plan_remaining(self) -> int:
        if self.mode != AUTO or self.plan is None:
            return 0
        return int(self.plan.shape[1] - self._plan_index)

    def target(self) -> np.ndarray:
        """This slot's joint target, rate-limited from the last one."""
        if self.mode == AUTO and self.plan is not None:
            index = min(self._plan_index, self.plan.shape[1] - 1)
            wanted = self.plan[:, index]
            self._plan_index += 1
        elif self.latest is not None:
            wanted = self.latest.k[self.q_rows].astype(np.float64)
            if self._age == 0:
                self.used.append(self.latest.slot)
            if self.config.lost_packet == "extrapolate" and self.v_rows is not None:
                steps = min(self._age, self.config.max_extrapolation_slots)
                wanted = wanted + self.latest.k[self.v_rows] * self.config.slot_period_s * steps
        else:
            wanted = self.q
        self.q = self.q + np.clip(wanted - self.q, -self._step_limit, self._step_limit)
        if self.clock < self._executed.shape[1]:
            self._executed[:, self.clock] = self.q
        self.clock += 1
        return self.q.copy()


def joint_plan(remainder: np.ndarray, predictor: Predictor, robot: RobotSide) -> np.ndarray:
    """The joint rows of a predicted remainder, checked: the plan ``robot`` executes."""
    rows = joint_rows(predictor.channels_, "q")
    q = np.asarray(remainder, dtype=np.float64)
    if rows is None or len(rows) != len(robot.q_rows) or q.ndim != 2 or q.shape[1] < 1:
        raise RuntimeParameterError(
            f"predicted remainder of shape {q.shape} with channels "
            f"{list(predictor.channels_)} gives no joint plan"
        )
    q = q[rows]
    if not np.all(np.isfinite(q)):
        raise RuntimeParameterError("predicted remainder holds non-finite values")
    return q


def predict_plans(
    predictor: Predictor | None,
    requests: Sequence[tuple[np.ndarray, int]],
    robots: Sequence[RobotSide],
) -> list[np.ndarray]:
    """One batched prediction for robots with a pending switch (``prediction_request``): each
    one's joint plan; raises on any failure (no predictor, too short a prefix, a bad output)."""
    if predictor is None:
        raise RuntimeParameterError("no trajectory predictor was given")
    if any(prefix.shape[1] < 2 for prefix, _ in requests):
        raise RuntimeParameterError("a switch after fewer than 2 slots leaves no prefix")
    remainders = predictor.predict_many(
        [prefix for prefix, _ in requests], [intention for _, intention in requests]
    )
    return [joint_plan(r, predictor, robot) for r, robot in zip(remainders, robots, strict=True)]


def robot_finished(robot: RobotSide, slot: int, length: int, max_delay_slots: int) -> bool:
    """The session's end on the robot after ``slot``: nothing more in flight and the plan done,
    or the slot cap (``RuntimeConfig.slot_cap``)."""
    in_flight = slot < length - 1 + max_delay_slots
    capped = slot + 1 >= robot.config.slot_cap(length)
    return (not in_flight and robot.plan_remaining <= 0) or capped
