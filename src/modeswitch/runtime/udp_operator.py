"""The operator process over UDP (``run_operator``): one session's ``OperatorSide`` on its clock.

It sends exactly the packets the simulated loop would send, as COMMAND datagrams, through the
session's own ``PacketChannel``, and heartbeats when the link would be quiet. See
``runtime.udp`` for the protocol.
"""

from __future__ import annotations

import secrets
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from modeswitch.data.format import joint_rows
from modeswitch.runtime import wire
from modeswitch.runtime.config import (
    Clock,
    Packet,
    Policy,
    Recogniser,
    RuntimeConfig,
    RuntimeEvent,
    RuntimeParameterError,
)
from modeswitch.runtime.network import ChannelConfig, PacketChannel
from modeswitch.runtime.operator_side import OperatorSide, OperatorTrace, slot_rows
from modeswitch.runtime.udp_transport import (
    HEARTBEAT_SLOTS,
    Endpoint,
    Hello,
    SlotClock,
    TransportError,
    udp_socket,
)
from modeswitch.switching.rules import AUTO


@dataclass
class OperatorRecord(OperatorTrace):
    """What the operator side did in one session over the socket (operator slots)."""

    session: int
    slots: int
    n_channels: int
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
        self.endpoint = Endpoint(udp_socket(*address, connect=True))
        self.q_rows = joint_rows(channel_names, "q") or []
        self.length = len(rows)
        self.cap = self.config.slot_cap(self.length)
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
            on_detection=self.config.rules.on_detection,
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
        self.record.append(step, 0)
        if step.send[0]:
            self.channel.transmit(slot, step.packet(0, slot))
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
    rows = slot_rows(commands, len(names))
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
