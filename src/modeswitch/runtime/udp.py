"""The runtime over real sockets: an operator process and a robot process exchanging UDP datagrams.

The operator process (``run_operator``) runs ``OperatorSide`` for one session on its own slot
clock and sends exactly the packets the simulated loop (``pipeline.run_control_loop``) would
send, as ``wire`` COMMAND datagrams. Loss, bursts and latency are decided at the sender by the
session's own ``PacketChannel`` (same model, same seed, so the same drops): a lost packet is not
sent, a delayed one is sent in the slot the channel delivers it. In slots without a command it
sends a HEARTBEAT every ``heartbeat_slots`` slots (through a second channel with the same model
and seed, so it meets the same per-slot fate; counted apart from the load).

The robot process (``RobotServer``) runs ``RobotSide`` on its slot clock: slot s is executed at
its deadline, half a slot after the operator's slot s begins (absolute deadlines on a monotonic
clock, aligned on the HELLO), with the commands of slots <= s that have arrived by then. Every
datagram is checked (``wire.Receiver``); a dropped one is counted, never executed. When no
command or heartbeat has arrived for more than ``silence_timeout_slots`` slots (in any mode:
heartbeats keep an autonomous session alive) the robot goes to a **safe stop**: it holds its
position, ends the session, tells the operator, and refuses further commands and autonomy until
a fresh HELLO. The robot reports a failed prediction (FEEDBACK ``FALLBACK``, the simulated
loop's reliable feedback link), a safe stop and the session's end (``DONE``).

``lockstep=True`` (tests and comparisons on a loaded machine): the operator sends a TICK after
each slot's datagrams and waits for the robot's FEEDBACK of that slot before the next one, so
the result does not depend on scheduling. Ticks and feedback are clock datagrams, never part of
the measured load.

The operator survives a robot restart: a refused send or receive (ICMP port unreachable on the
connected socket) is counted, and it keeps its slot clock; it announces itself again (a HELLO
resuming at the current slot) until a robot answers, and a robot that does not know the session
answers any datagram with FEEDBACK ``UNKNOWN``, which also starts a re-announcement. A resumed
robot starts in teleoperation, so an operator side in autonomous mode falls back
(``robot_restart`` event). See docs/runtime.md, "Over real sockets".
"""

from __future__ import annotations

import contextlib
import math
import secrets
import select
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from modeswitch.errors import ModeswitchError
from modeswitch.runtime import wire
from modeswitch.runtime.network import ChannelConfig, PacketChannel
from modeswitch.runtime.pipeline import (
    AUTO,
    ControlResult,
    OperatorSide,
    Packet,
    Policy,
    Predictor,
    Recogniser,
    RobotSide,
    RuntimeConfig,
    RuntimeEvent,
    RuntimeParameterError,
    _joint_plan,
    _slot_rows,
    joint_rows,
)
from modeswitch.switching.rules import ON_DETECTION

SILENCE_TIMEOUT_SLOTS = 50
HEARTBEAT_SLOTS = 10
DEADLINE_OFFSET = 0.5  # the robot executes slot s half a slot after the operator's slot s starts
RECEIVE_BUFFER_BYTES = 1 << 20
Clock = Callable[[], float]


class TransportError(ModeswitchError):
    """A socket-level problem the user can fix: a bad address, a port in use, no robot."""


# ------------------------------------------------------------------------------- addresses


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[v6]:PORT`` for IPv6) as (host, port), checked and resolved."""
    host, sep, port_text = text.strip().rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not host or not port_text.isdigit():
        raise TransportError(f"robot address {text!r} is not HOST:PORT (e.g. 127.0.0.1:47000)")
    port = int(port_text)
    if not 1 <= port <= 65535:
        raise TransportError(f"port {port} in {text!r} is outside 1..65535")
    resolve(host, port)
    return host, port


def resolve(host: str, port: int) -> tuple[int, tuple[Any, ...]]:
    """(address family, socket address) of a UDP host; a clear error when it does not resolve."""
    try:
        family, _, _, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    except (socket.gaierror, UnicodeError) as exc:
        raise TransportError(f"cannot resolve host {host!r}: {exc}") from None
    return family, address


# ------------------------------------------------------------------------------- slot clock


@dataclass
class SlotClock:
    """Absolute deadlines, ``deadline(s) = start + (s - first + offset) * period``: a late slot
    never shifts the next one (no drift accumulates). Records each slot's lateness (how long
    after its deadline it began) and processing time."""

    period: float
    start: float
    first: int = 0
    offset: float = 0.0
    lateness: list[float] = field(default_factory=list)
    processing: list[float] = field(default_factory=list)

    def deadline(self, slot: int) -> float:
        return self.start + (slot - self.first + self.offset) * self.period

    def summary(self) -> dict[str, Any]:
        return {
            "period_ms": self.period * 1e3,
            "lateness": timing_summary(self.lateness),
            "processing": timing_summary(self.processing, self.period),
        }


def timing_summary(values: Sequence[float], budget: float | None = None) -> dict[str, Any]:
    """p50/p99/max/mean in ms, and how many slots exceeded ``budget`` seconds."""
    arr = np.asarray(values, dtype=float)
    if arr.size == 0:
        return {"slots": 0}
    out: dict[str, Any] = {
        "slots": int(arr.size),
        "p50_ms": float(np.percentile(arr, 50) * 1e3),
        "p99_ms": float(np.percentile(arr, 99) * 1e3),
        "max_ms": float(arr.max() * 1e3),
        "mean_ms": float(arr.mean() * 1e3),
    }
    if budget is not None:
        out["budget_ms"] = budget * 1e3
        out["over_budget"] = int((arr > budget).sum())
    return out


# ------------------------------------------------------------------------------- a socket end


class Endpoint:
    """One UDP socket with per-kind counts of what it sent and received."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        sock.setblocking(False)
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        self.sent: Counter[str] = Counter()
        self.sent_bytes: Counter[str] = Counter()
        self.received: Counter[str] = Counter()
        self.received_bytes = 0
        self.refused = 0  # sends or receives refused (ICMP port unreachable: no one listening)
        self.undecodable: Counter[str] = Counter()

    def send(self, d: wire.Datagram, address: Any = None) -> bool:
        data = wire.encode(d)
        try:
            if address is None:
                self.sock.send(data)
            else:
                self.sock.sendto(data, address)
        except OSError:  # refused (no one listening), unreachable, or a full send buffer
            self.refused += 1
            return False
        self.sent[d.kind_name] += 1
        self.sent_bytes[d.kind_name] += len(data)
        return True

    def receive(self, timeout: float) -> tuple[wire.Datagram | None, Any, str | None]:
        """(datagram, sender, None), (None, sender, drop reason) or (None, None, None) when
        nothing arrived within ``timeout`` seconds."""
        if timeout > 0:
            ready, _, _ = select.select([self.sock], [], [], timeout)
            if not ready:
                return None, None, None
        try:
            data, sender = self.sock.recvfrom(65_536)
        except (BlockingIOError, InterruptedError):
            return None, None, None
        except ConnectionRefusedError:
            self.refused += 1
            return None, None, None
        self.received_bytes += len(data)
        try:
            d = wire.decode(data)
        except wire.WireError as exc:
            self.undecodable[exc.reason] += 1
            return None, sender, exc.reason
        self.received[d.kind_name] += 1
        return d, sender, None

    def close(self) -> None:
        self.sock.close()

    def counts(self) -> dict[str, Any]:
        return {
            "sent": dict(self.sent),
            "sent_bytes": dict(self.sent_bytes),
            "received": dict(self.received),
            "received_bytes": self.received_bytes,
            "refused": self.refused,
        }


def plan_robot(robot: RobotSide, predictor: Predictor | None) -> str | None:
    """The simulated loop's prediction for one robot with a pending switch (``_plan``): start
    the plan, or abandon it and return the fail-safe message."""
    request = robot.prediction_request()
    if request is None:
        return None
    prefix, intention = request
    try:
        if predictor is None:
            raise RuntimeParameterError("no trajectory predictor was given")
        if prefix.shape[1] < 2:
            raise RuntimeParameterError("a switch after fewer than 2 slots leaves no prefix")
        (remainder,) = predictor.predict_many([prefix], [intention])
        predicted_q = _joint_plan(remainder, predictor, robot)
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


@dataclass(frozen=True)
class Hello:
    """A HELLO's session description (``wire`` HELLO payload)."""

    session: int
    start_slot: int
    channels: tuple[str, ...]
    slots: int
    max_delay_slots: int
    slot_period_s: float
    q_start: np.ndarray
    lockstep: bool
    resume: bool = False  # the operator's clock runs already: align on this HELLO's arrival
    heartbeat_slots: int = HEARTBEAT_SLOTS
    on_detection: str = "fallback"  # the session's protocol: a re-plan command re-plans

    @classmethod
    def read(cls, d: wire.Datagram) -> Hello:
        doc = d.document()
        try:
            hello = cls(
                d.session,
                d.slot,
                tuple(str(c) for c in doc["channels"]),
                int(doc["slots"]),
                int(doc["max_delay_slots"]),
                float(doc["slot_period_s"]),
                np.asarray(doc["q_start"], dtype=np.float64),
                bool(doc.get("lockstep", False)),
                bool(doc.get("resume", False)),
                int(doc.get("heartbeat_slots", HEARTBEAT_SLOTS)),
                str(doc.get("on_detection", "fallback")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise wire.WireError("malformed", f"hello: missing or bad field {exc}") from None
        if hello.slots < 1 or hello.max_delay_slots < 0 or not 0 <= hello.start_slot < hello.slots:
            raise wire.WireError("malformed", "hello: slots, max_delay_slots or start slot")
        if hello.on_detection not in ON_DETECTION:
            raise wire.WireError("malformed", f"hello: on_detection {hello.on_detection!r}")
        return hello

    def payload(self) -> bytes:
        return wire.json_payload(
            {
                "channels": list(self.channels),
                "slots": self.slots,
                "max_delay_slots": self.max_delay_slots,
                "slot_period_s": self.slot_period_s,
                "q_start": [float(v) for v in self.q_start],
                "lockstep": self.lockstep,
                "resume": self.resume,
                "heartbeat_slots": self.heartbeat_slots,
                "on_detection": self.on_detection,
            }
        )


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
        family, address = resolve(host, port)
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.bind(address)
        except OSError as exc:
            sock.close()
            raise TransportError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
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
        config = replace(server.config, on_detection=hello.on_detection)
        tail = config.max_tail_slots
        self.cap = hello.slots + (hello.slots if tail is None else tail)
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
        """The simulated loop's end: nothing more in flight and the plan done, or the cap."""
        in_flight = slot < self.hello.slots - 1 + self.hello.max_delay_slots
        return (not in_flight and self.robot.plan_remaining <= 0) or slot + 1 >= self.cap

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


# ---------------------------------------------------------------------------- operator side


@dataclass
class OperatorRecord:
    """What the operator side did in one session over the socket (operator slots)."""

    session: int
    slots: int
    n_channels: int
    mode: list[int] = field(default_factory=list)
    sent: list[bool] = field(default_factory=list)
    beliefs: list[np.ndarray] = field(default_factory=list)
    intention: list[int] = field(default_factory=list)
    events: list[RuntimeEvent] = field(default_factory=list)
    transmitted: list[int] = field(default_factory=list)  # slots of the COMMAND datagrams sent
    resumes: int = 0
    robot_done: bool = False
    robot_stopped: bool = False
    endpoint: dict[str, Any] = field(default_factory=dict)
    channel: dict[str, int] = field(default_factory=dict)
    clock: SlotClock | None = None

    @property
    def packets_sent(self) -> int:
        return int(np.sum(self.sent))

    def load(self) -> dict[str, Any]:
        """Measured load (datagrams and bytes actually sent) beside the paper's b = 256 bits."""
        sent, sent_bytes = self.endpoint.get("sent", {}), self.endpoint.get("sent_bytes", {})
        commands, command_bytes = sent.get("command", 0), sent_bytes.get("command", 0)
        beats, beat_bytes = sent.get("heartbeat", 0), sent_bytes.get("heartbeat", 0)
        overhead = wire.UDP_IPV4_OVERHEAD_BYTES
        return {
            "slots": self.slots,
            "packets_sent": self.packets_sent,
            "command_datagrams": commands,
            "command_bytes": command_bytes,
            "command_datagram_bits": wire.command_bits(self.n_channels),
            "datagrams_per_slot": commands / self.slots,
            "bits_per_slot": 8 * command_bytes / self.slots,
            "bits_per_slot_with_udp_ipv4": 8 * (command_bytes + overhead * commands) / self.slots,
            "paper_bits_per_slot": 256 * self.packets_sent / self.slots,
            "paper_bits_per_packet": 256,
            "heartbeat_datagrams": beats,
            "heartbeat_bytes": beat_bytes,
            "control_datagrams": {
                k: v for k, v in sent.items() if k not in ("command", "heartbeat")
            },
            "control_bytes": sum(
                v for k, v in sent_bytes.items() if k not in ("command", "heartbeat")
            ),
        }

    def to_dict(self) -> dict[str, Any]:
        return {
            "session": self.session,
            "slots": self.slots,
            "load": self.load(),
            "resumes": self.resumes,
            "robot_done": self.robot_done,
            "robot_stopped": self.robot_stopped,
            "socket": self.endpoint,
            "channel": self.channel,
            "timing": self.clock.summary() if self.clock else None,
            "events": [e.__dict__ for e in self.events],
        }


class OperatorProcess:
    """The operator side of one session over a connected UDP socket (``run_operator``)."""

    def __init__(
        self,
        rows: list[Any],
        operator: OperatorSide,
        channel_names: tuple[str, ...],
        address: tuple[str, int],
        network: ChannelConfig,
        seed: int | None,
        *,
        lockstep: bool,
        heartbeat_slots: int,
        session: int,
        clock: Clock,
        ack_timeout_s: float,
    ) -> None:
        self.rows, self.operator, self.names = rows, operator, channel_names
        self.config = operator.config
        self.lockstep, self.heartbeat_slots, self.clock = lockstep, heartbeat_slots, clock
        self.ack_timeout_s = ack_timeout_s
        self.channel = PacketChannel(network, seed=seed)
        self.beats = PacketChannel(network, seed=seed)  # the same per-slot fate
        family, sockaddr = resolve(*address)
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.connect(sockaddr)
        except OSError as exc:
            sock.close()
            raise TransportError(f"cannot reach {address[0]}:{address[1]}: {exc}") from None
        self.endpoint = Endpoint(sock)
        self.q_rows = joint_rows(channel_names, "q") or []
        tail = self.config.max_tail_slots
        self.length = len(rows)
        self.cap = self.length + (self.length if tail is None else tail)
        self.record = OperatorRecord(session, self.length, len(channel_names))
        self.sequence, self.last_transmit, self.announcing = 0, -1, False
        self.resuming = False  # set once connected: later HELLOs resume the session
        self.refused_seen = 0

    # -- datagrams --------------------------------------------------------------------------

    def _send(self, kind: int, slot: int, **fields: Any) -> None:
        d = wire.Datagram(kind, self.record.session, self.sequence, slot, **fields)
        self.sequence += 1
        self.endpoint.send(d)
        self._check_refused()

    def _check_refused(self) -> None:
        """A refused send or receive: the robot went away; announce the session again."""
        if self.endpoint.refused > self.refused_seen:
            self.refused_seen = self.endpoint.refused
            self.announcing = True

    def _hello(self, slot: int) -> None:
        q = (
            np.asarray(self.rows[0], dtype=np.float64)[self.q_rows]
            if slot == 0
            else (self.operator.last_command[0, self.q_rows].astype(np.float64))
        )
        hello = Hello(
            self.record.session,
            slot,
            self.names,
            self.length,
            self.channel.config.max_delay_slots,
            self.config.slot_period_s,
            q,
            self.lockstep,
            resume=self.resuming,
            heartbeat_slots=self.heartbeat_slots,
            on_detection=self.config.on_detection,
        )
        self._send(wire.HELLO, slot, payload=hello.payload())

    def connect(self, timeout_s: float) -> None:
        """Announce the session until the robot answers READY; a clear error otherwise."""
        until = self.clock() + timeout_s
        while self.clock() < until:
            self._hello(0)
            answer_by = min(until, self.clock() + 0.2)
            while (left := answer_by - self.clock()) > 0:
                d, _, _ = self.endpoint.receive(left)
                if d is not None and d.kind == wire.READY and d.session == self.record.session:
                    doc = d.document()
                    if not doc.get("ok"):
                        raise TransportError(f"the robot refused the session: {doc.get('error')}")
                    self.refused_seen = self.endpoint.refused
                    self.announcing, self.resuming = False, True
                    return
        raise TransportError(
            f"no robot answered at {self.endpoint.sock.getpeername()[0]}:"
            f"{self.endpoint.sock.getpeername()[1]} within {timeout_s:g} s"
        )

    # -- the slot loop ----------------------------------------------------------------------

    def run(self) -> OperatorRecord:
        clock = SlotClock(self.config.slot_period_s, self.clock())
        self.record.clock = clock
        for slot in range(self.cap):
            if not self.lockstep:
                while (left := clock.deadline(slot) - self.clock()) > 0:
                    self._handle(self.endpoint.receive(left)[0], slot)
                clock.lateness.append(self.clock() - clock.deadline(slot))
            started = self.clock()
            self._feedback(slot)
            if self.record.robot_done:
                break
            self._slot(slot, started)
            clock.processing.append(self.clock() - started)
            if self.lockstep and not self._await_ack(slot):
                break
        self.record.endpoint = self.endpoint.counts()
        stats = self.channel.stats
        self.record.channel = {
            "sent": stats.sent,
            "lost": stats.lost,
            "late": stats.late,
            "stale": stats.stale,
            "delivered": stats.delivered,
        }
        self.endpoint.close()
        return self.record

    def _slot(self, slot: int, started: float) -> None:
        active = slot < self.length
        if self.announcing and active:
            self._hello(slot)
        if active:
            step = self.operator.step(self.rows[slot])
            self._record(step, slot)
        self._transmit(slot)
        elapsed, budget = self.clock() - started, self.config.stall_budget
        if active and elapsed > budget:
            message = f"slot took {elapsed * 1e3:.2f} ms > budget {budget * 1e3:.2f} ms"
            self.operator.force_tele(0, "stall", message)
        if self.lockstep:
            self._send(wire.TICK, slot)

    def _record(self, step: Any, slot: int) -> None:
        r = self.record
        r.mode.append(int(step.mode[0]))
        r.sent.append(bool(step.send[0]))
        r.beliefs.append(step.beliefs[0])
        r.intention.append(int(step.intention[0]))
        if step.send[0]:
            packet = Packet(
                slot,
                step.commands[0].astype(np.float64),
                int(step.next_mode[0]),
                int(step.intention[0]),
            )
            self.channel.transmit(slot, packet)
            self.last_transmit = slot

    def _transmit(self, slot: int) -> None:
        """Send what the channel delivers this slot; a heartbeat when the link would be quiet."""
        if slot != self.last_transmit and slot - self.last_transmit >= self.heartbeat_slots:
            self.beats.transmit(slot, slot)
            self.last_transmit = slot
        for packet, _ in self.channel.deliver(slot):
            assert isinstance(packet, Packet)
            self._send(
                wire.COMMAND,
                packet.slot,
                flags=min(slot - packet.slot, 255),  # the delay the channel model gave it
                next_mode=packet.next_mode,
                intention=packet.intention,
                payload=np.ascontiguousarray(packet.k, dtype="<f4").tobytes(),
            )
            self.record.transmitted.append(packet.slot)
        for _, sent_slot in self.beats.deliver(slot):
            self._send(wire.HEARTBEAT, sent_slot, next_mode=int(self.operator.mode[0]))

    def _feedback(self, slot: int) -> None:
        while True:
            d, _, reason = self.endpoint.receive(0.0)
            if d is None and reason is None:
                return
            self._handle(d, slot)

    def _handle(self, d: wire.Datagram | None, slot: int) -> None:
        self._check_refused()
        if d is None or d.session != self.record.session:
            return
        if d.kind == wire.READY:
            self._on_ready(d)
        elif d.kind == wire.FEEDBACK:
            self._on_feedback(d, slot)

    def _on_ready(self, d: wire.Datagram) -> None:
        if not self.announcing or not d.document().get("ok"):
            return
        self.announcing = False
        self.refused_seen = self.endpoint.refused
        self.record.resumes += 1
        self.record.robot_stopped = False
        if self.operator.mode[0] == AUTO and self.operator.slot < self.length:
            self.operator.force_tele(
                0, "robot_restart", "a robot resumed the session; teleoperation"
            )

    def _on_feedback(self, d: wire.Datagram, slot: int) -> None:
        if d.flags & wire.UNKNOWN:
            self.announcing = True
            return
        if d.flags & wire.FALLBACK and d.slot < self.length:
            self.operator.force_tele(0, "prediction_error", d.text())
        if d.flags & wire.SAFE_STOP:
            self.operator.log(0, "safe_stop", f"robot: {d.text()}", slot=d.slot)
            self.record.robot_stopped = True
            if slot < self.length:
                self.announcing = True  # a fresh hello re-arms the robot
            return
        if d.flags & wire.DONE:
            self.record.robot_done = True

    def _await_ack(self, slot: int) -> bool:
        """Lockstep: the robot's FEEDBACK of this slot, applied before the next slot."""
        until = self.clock() + self.ack_timeout_s
        while (left := until - self.clock()) > 0:
            d, _, _ = self.endpoint.receive(left)
            if d is None or d.session != self.record.session:
                continue
            self._handle(d, slot + 1)
            if d.kind == wire.FEEDBACK and d.slot >= slot:
                return not self.record.robot_done and not self.record.robot_stopped
        raise TransportError(
            f"the robot did not acknowledge slot {slot} within {self.ack_timeout_s:g} s"
        )


def run_operator(
    commands: Any,
    recogniser: Recogniser,
    policy: Policy,
    channel_names: Sequence[str],
    n_classes: int,
    address: tuple[str, int],
    config: RuntimeConfig | None = None,
    *,
    network: ChannelConfig | None = None,
    seed: int | None = 0,
    lockstep: bool = False,
    heartbeat_slots: int = HEARTBEAT_SLOTS,
    session: int | None = None,
    connect_timeout_s: float = 5.0,
    ack_timeout_s: float = 5.0,
    clock: Clock = time.monotonic,
) -> OperatorRecord:
    """Run one session's operator side against the robot at ``address``.

    ``commands`` (C, Z) or per-slot rows as ``run_control_loop``; ``recogniser`` streams one
    session; the packet channel is ``PacketChannel(network, seed)``, as the simulated session's.
    """
    config = config or RuntimeConfig()
    if heartbeat_slots < 1:
        raise RuntimeParameterError("heartbeat_slots must be >= 1")
    names = tuple(channel_names)
    rows = _slot_rows(commands, len(names))
    operator = OperatorSide(recogniser, policy, 1, len(names), n_classes, config)
    process = OperatorProcess(
        rows,
        operator,
        names,
        address,
        network or ChannelConfig(),
        seed,
        lockstep=lockstep,
        heartbeat_slots=heartbeat_slots,
        session=secrets.randbits(32) if session is None else int(session),
        clock=clock,
        ack_timeout_s=ack_timeout_s,
    )
    try:
        process.connect(connect_timeout_s)
        record = process.run()
    finally:
        process.endpoint.close()
    record.events = list(operator.events)
    return record


# ------------------------------------------------------------------------------- comparison


def control_result(op: OperatorRecord, robot: RobotRecord, n_classes: int) -> ControlResult:
    """The socket session as the simulated loop's ``ControlResult`` (robot slots from 0)."""
    delivered = np.zeros(op.slots, dtype=bool)
    delivered[[s for s in robot.delivered if s < op.slots]] = True
    executed = np.zeros(op.slots, dtype=bool)
    executed[[s for s in robot.executed if s < op.slots]] = True
    return ControlResult(
        mode=np.asarray(op.mode, dtype=np.int8),
        sent=np.asarray(op.sent, dtype=bool),
        delivered=delivered,
        beliefs=np.asarray(op.beliefs, dtype=np.float32).reshape(-1, n_classes),
        intention=np.asarray(op.intention, dtype=np.int64),
        q_targets=np.asarray(robot.q_targets),
        robot_mode=np.asarray(robot.robot_mode, np.int8),
        executed_command=executed,
        events=list(op.events),
    )


def compare(simulated: ControlResult, socket_run: ControlResult) -> dict[str, bool]:
    """Field by field: does the socket session equal the simulated one (exactly)?"""
    names = (
        "mode",
        "sent",
        "delivered",
        "intention",
        "beliefs",
        "executed_command",
        "robot_mode",
        "q_targets",
    )
    out = {n: bool(np.array_equal(getattr(simulated, n), getattr(socket_run, n))) for n in names}
    key = [(e.slot, e.kind) for e in simulated.events]
    out["events"] = key == [(e.slot, e.kind) for e in socket_run.events]
    out["equal"] = all(out.values())
    return out
