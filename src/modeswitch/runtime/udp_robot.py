"""The robot process over UDP (``RobotServer``): one ``RobotSide`` per session on its slot clock.

Slot s is executed at its deadline with the commands of slots <= s that have arrived by then;
silence beyond ``silence_timeout_slots`` is a safe stop. See ``runtime.udp`` for the protocol.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from modeswitch.data.format import joint_rows
from modeswitch.runtime import wire
from modeswitch.runtime.config import (
    Clock,
    Packet,
    Predictor,
    RuntimeConfig,
    RuntimeEvent,
    RuntimeParameterError,
)
from modeswitch.runtime.robot_side import RobotSide, predict_plans, robot_finished
from modeswitch.runtime.udp_transport import (
    DEADLINE_OFFSET,
    SILENCE_TIMEOUT_SLOTS,
    Endpoint,
    Hello,
    SlotClock,
    udp_socket,
)


def plan_robot(robot: RobotSide, predictor: Predictor | None) -> str | None:
    """The simulated loop's prediction for one robot with a pending switch (``_plan``): start
    the plan, or abandon it and return the fail-safe message."""
    request = robot.prediction_request()
    if request is None:
        return None
    try:
        (predicted_q,) = predict_plans(predictor, [request], [robot])
    except Exception as exc:  # any model failure must fall back, not crash
        robot.abandon_plan()
        return f"predictor: {type(exc).__name__}: {exc}"
    robot.start_plan(predicted_q)
    return None


# ------------------------------------------------------------------------------- robot side


@dataclass
class RobotRecord:
    """What the robot did in one session (robot slots from ``start_slot``)."""

    session: int
    start_slot: int
    slots: int
    q_targets: list[np.ndarray] = field(default_factory=list)
    robot_mode: list[int] = field(default_factory=list)
    delivered: list[int] = field(default_factory=list)
    executed: list[int] = field(default_factory=list)
    events: list[RuntimeEvent] = field(default_factory=list)
    drops: dict[str, int] = field(default_factory=dict)
    ended: str = "running"
    late: int = 0  # commands that arrived after the deadline of the slot they were sent for
    clock: SlotClock | None = None

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> RobotRecord:
        """Read back ``to_dict`` (without the timing)."""
        return cls(
            int(doc["session"]),
            int(doc["start_slot"]),
            int(doc["slots"]),
            q_targets=list(np.asarray(doc["q_targets"], dtype=np.float64)),
            robot_mode=list(doc["robot_mode"]),
            delivered=list(doc["delivered"]),
            executed=list(doc["executed"]),
            events=[RuntimeEvent(**e) for e in doc["events"]],
            drops=dict(doc["drops"]),
            ended=str(doc["ended"]),
            late=int(doc.get("late_datagrams", 0)),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "session": self.session,
            "start_slot": self.start_slot,
            "slots": self.slots,
            "robot_slots": len(self.q_targets),
            "ended": self.ended,
            "late_datagrams": self.late,
            "drops": dict(self.drops),
            "events": [e.__dict__ for e in self.events],
            "timing": self.clock.summary() if self.clock else None,
            "q_targets": np.asarray(self.q_targets).tolist(),
            "robot_mode": list(self.robot_mode),
            "delivered": list(self.delivered),
            "executed": list(self.executed),
        }


class RobotServer:
    """The robot process: waits for a HELLO, runs that session on its slot clock, repeats.

    ``config`` is the robot's runtime (lost-packet policy, joint limits, tail, slot period: a
    HELLO with another period is refused). ``serve(sessions)`` returns each session's
    ``RobotRecord``; ``address`` is where it listens (port 0 picks a free one).
    """

    def __init__(
        self,
        predictor: Predictor | None,
        config: RuntimeConfig | None = None,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        silence_timeout_slots: int = SILENCE_TIMEOUT_SLOTS,
        tick_timeout_s: float = 5.0,
        warm_up: bool = True,
        clock: Clock = time.monotonic,
    ) -> None:
        if silence_timeout_slots < 1:
            raise RuntimeParameterError("silence_timeout_slots must be >= 1")
        self.predictor, self.config = predictor, config or RuntimeConfig()
        self.silence_timeout_slots, self.tick_timeout_s = int(silence_timeout_slots), tick_timeout_s
        self.clock, self.warm_up = clock, warm_up
        sock = udp_socket(host, port, connect=False)
        self.endpoint = Endpoint(sock)
        self.address: tuple[str, int] = sock.getsockname()[:2]
        self.drops: Counter[str] = Counter()  # datagrams outside any session
        self.records: list[RobotRecord] = []
        self.stopping = threading.Event()  # ``stop()``: leave at the next slot, from any thread
        self._last_unknown = -math.inf

    def serve(
        self, sessions: int | None = None, idle_timeout_s: float | None = None
    ) -> list[RobotRecord]:
        """Serve ``sessions`` sessions (None: until idle for ``idle_timeout_s``, or forever)."""
        while (sessions is None or len(self.records) < sessions) and not self.stopping.is_set():
            accepted = self._wait_hello(idle_timeout_s)
            if accepted is None:
                break
            hello, sender = accepted
            self._warm_up(hello)
            session = RobotSession(self, hello, sender)
            self.reply(
                wire.READY,
                hello.session,
                hello.start_slot,
                sender,
                payload=wire.json_payload({"ok": True, "session": hello.session}),
            )
            self.records.append(session.run(self.clock()))
        return self.records

    def _warm_up(self, hello: Hello) -> None:
        """One prediction before the clock starts: a model's first call (lazy set-up, the
        PyBullet IK of the task-space completion: 0.8 s) would otherwise cost slot deadlines."""
        if self.predictor is None or not self.warm_up:
            return
        prefix = np.zeros((len(hello.channels), 4))
        rows = joint_rows(hello.channels, "q") or []
        prefix[rows] = hello.q_start[:, None]
        with contextlib.suppress(Exception):
            self.predictor.predict_many([prefix], [0])

    def stop(self) -> None:
        """Make ``serve`` return at the next slot without a word to the operator (a crash, for
        the operator; a signal handler's way out)."""
        self.stopping.set()

    def close(self) -> None:
        self.endpoint.close()

    def _wait_hello(self, idle_timeout_s: float | None) -> tuple[Hello, Any] | None:
        until = math.inf if idle_timeout_s is None else self.clock() + idle_timeout_s
        while self.clock() < until and not self.stopping.is_set():
            d, sender, reason = self.endpoint.receive(min(0.2, max(until - self.clock(), 0.0)))
            if reason is not None:
                self.drops[reason] += 1
            if d is None:
                continue
            if d.kind != wire.HELLO:
                self.drops["foreign"] += 1
                self.answer_unknown(d, sender)
                continue
            hello = self.accept(d, sender)
            if hello is not None:
                return hello, sender
        return None

    def accept(self, d: wire.Datagram, sender: Any) -> Hello | None:
        """Check a HELLO; a refused one is answered READY with the reason."""
        try:
            hello = Hello.read(d)
            problem = self._refusal(hello)
        except wire.WireError as exc:
            self.drops[exc.reason] += 1
            hello, problem = None, str(exc)
        if problem is None:
            return hello
        document = {"ok": False, "session": d.session, "error": problem}
        self.reply(wire.READY, d.session, d.slot, sender, payload=wire.json_payload(document))
        return None

    def _refusal(self, hello: Hello) -> str | None:
        if not math.isclose(hello.slot_period_s, self.config.slot_period_s, rel_tol=1e-9):
            return (
                f"the robot runs {self.config.slot_period_s * 1e3:g} ms slots, the operator "
                f"{hello.slot_period_s * 1e3:g} ms"
            )
        if hello.heartbeat_slots >= self.silence_timeout_slots:
            return (
                f"heartbeats every {hello.heartbeat_slots} slots do not fit the robot's "
                f"silence bound of {self.silence_timeout_slots} slots"
            )
        rows = joint_rows(hello.channels, "q")
        if rows is None or len(rows) != hello.q_start.size:
            return f"channels {list(hello.channels)} have no q1.. matching the start posture"
        if len(rows) != len(self.config.joint_velocity_limits):
            return f"{len(rows)} joints, the robot has {len(self.config.joint_velocity_limits)}"
        return None

    def reply(
        self, kind: int, session: int, slot: int, to: Any, flags: int = 0, payload: bytes = b""
    ) -> None:
        sequence = sum(self.endpoint.sent.values())
        d = wire.Datagram(kind, session, sequence, max(slot, 0), 0, flags, -1, payload)
        self.endpoint.send(d, to)

    def answer_unknown(self, d: wire.Datagram, sender: Any) -> None:
        """Tell a sender whose session this robot does not serve (at most one per slot)."""
        now = self.clock()
        if sender is not None and now - self._last_unknown >= self.config.slot_period_s:
            self._last_unknown = now
            self.reply(wire.FEEDBACK, d.session, d.slot, sender, wire.UNKNOWN, b"unknown session")


class RobotSession:
    """One session on the robot (see the module docstring)."""

    def __init__(self, server: RobotServer, hello: Hello, operator: Any) -> None:
        self.server, self.hello, self.operator = server, hello, operator
        config = server.config.with_rules(on_detection=hello.on_detection)
        self.cap = config.slot_cap(hello.slots)
        self.robot = RobotSide(hello.channels, hello.q_start, config, 2 * self.cap + 8)
        self.receiver = wire.Receiver(hello.session, len(hello.channels), hello.slots)
        self.record = RobotRecord(hello.session, hello.start_slot, hello.slots)
        self.record.clock = SlotClock(
            config.slot_period_s,
            0.0,
            hello.start_slot,
            0.0 if hello.lockstep else DEADLINE_OFFSET,
        )
        self.pending: list[Packet] = []
        # the newest operator slot of a command or heartbeat (slots, not arrivals: a late robot
        # catching up on buffered datagrams is not a silent link)
        self.heard, self.tick = hello.start_slot - 1, hello.start_slot - 1
        self.waiting = hello.start_slot  # the slot whose deadline the robot waits for

    def run(self, started: float) -> RobotRecord:
        """Execute slots from the HELLO's start slot; ``started``: when slot 0 of the clock
        began (the READY was sent)."""
        assert self.record.clock is not None
        self.record.clock.start = started
        slot = self.hello.start_slot
        while self.record.ended == "running":
            if self.server.stopping.is_set():
                self.record.ended = "stopped"  # the process is going away, as on a crash
                break
            if not self._wait(slot):
                self._safe_stop(slot, "the operator stopped ticking")
                break
            self._process(slot)
            slot += 1
        self.record.executed = list(self.robot.used)
        self.record.drops = dict(self.receiver.drops)
        return self.record

    def _wait(self, slot: int) -> bool:
        """Receive until this slot's deadline (lockstep: its TICK); False on a tick timeout."""
        clock = self.record.clock
        assert clock is not None
        now, self.waiting = self.server.clock, slot
        if self.hello.lockstep:
            until = now() + self.server.tick_timeout_s
            while self.tick < slot and not self.server.stopping.is_set():
                if now() > until:
                    return False
                self._receive(min(until - now(), 0.2))
        else:
            deadline = clock.deadline(slot)
            while (left := deadline - now()) > 0:
                self._receive(left)
        while self._receive(0.0):  # whatever is already there counts for this slot
            pass
        if not self.hello.lockstep:
            clock.lateness.append(now() - clock.deadline(slot))
        return True

    def _receive(self, timeout: float) -> bool:
        d, sender, reason = self.server.endpoint.receive(timeout)
        if reason is not None:
            self.receiver.drop(reason)
        if d is None:
            return reason is not None
        if d.kind == wire.HELLO:
            self._on_hello(d, sender)
        elif d.kind in (wire.COMMAND, wire.HEARTBEAT, wire.TICK):
            if self.receiver.admit(d) is not None:
                if d.session != self.hello.session:
                    self.server.answer_unknown(d, sender)
            elif d.kind == wire.TICK:
                self.tick = max(self.tick, d.slot)
            else:
                self.heard = max(self.heard, d.slot)
                if d.kind == wire.COMMAND:
                    self.record.late += d.slot + d.flags < self.waiting
                    self.pending.append(
                        Packet(d.slot, d.values().astype(np.float64), d.next_mode, d.intention)
                    )
        else:
            self.receiver.drop("foreign")  # robot-to-operator kinds have no business here
        return True

    def _on_hello(self, d: wire.Datagram, sender: Any) -> None:
        if d.session == self.hello.session:  # the operator missed our READY: answer again
            self.server.reply(
                wire.READY,
                d.session,
                d.slot,
                sender,
                payload=wire.json_payload({"ok": True, "session": d.session}),
            )
            return
        self.receiver.drop("foreign")
        error = f"busy with session {self.hello.session}"
        self.server.reply(
            wire.READY,
            d.session,
            d.slot,
            sender,
            payload=wire.json_payload({"ok": False, "error": error}),
        )

    def _process(self, slot: int) -> None:
        started = self.server.clock()
        arrived = sorted((p for p in self.pending if p.slot <= slot), key=lambda p: p.slot)
        self.pending = [p for p in self.pending if p.slot > slot]
        if (silent := slot - self.heard) > self.server.silence_timeout_slots:
            self._safe_stop(slot, f"no command or heartbeat for {silent} slots")
            return
        self.robot.receive(arrived)
        self.record.delivered.extend(p.slot for p in arrived)
        flags, message = 0, b""
        if (problem := plan_robot(self.robot, self.server.predictor)) is not None:
            self._log(slot, "prediction_error", problem)
            flags, message = wire.FALLBACK, problem.encode("utf-8")[:1000]
        self.record.q_targets.append(self.robot.target())
        self.record.robot_mode.append(self.robot.mode)
        self.receiver.close_slot()
        if self._finished(slot):
            flags |= wire.DONE
            self.record.ended = "done"
        if flags or self.hello.lockstep:
            self._feedback(slot, flags, message)
        assert self.record.clock is not None
        self.record.clock.processing.append(self.server.clock() - started)

    def _finished(self, slot: int) -> bool:
        """The simulated loop's end (``robot_finished``)."""
        return robot_finished(self.robot, slot, self.hello.slots, self.hello.max_delay_slots)

    def _safe_stop(self, slot: int, why: str) -> None:
        """Hold the position, end the session, tell the operator."""
        self.record.q_targets.append(self.robot.q.copy())
        self.record.robot_mode.append(self.robot.mode)
        self._log(slot, "safe_stop", f"{why}: holding position until a new hello")
        self.record.ended = "safe_stop"
        self._feedback(slot, wire.SAFE_STOP | wire.DONE, why.encode("utf-8"))

    def _feedback(self, slot: int, flags: int, message: bytes) -> None:
        self.server.reply(wire.FEEDBACK, self.hello.session, slot, self.operator, flags, message)

    def _log(self, slot: int, kind: str, message: str) -> None:
        self.record.events.append(RuntimeEvent(0, slot, kind, message))
