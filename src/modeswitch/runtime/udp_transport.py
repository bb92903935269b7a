"""What both UDP processes share: addresses, the slot clock, a counted socket end, the HELLO.

``runtime.udp`` describes the protocol; ``runtime.udp_robot`` and ``runtime.udp_operator`` are
its two processes.
"""

from __future__ import annotations

import contextlib
import select
import socket
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from modeswitch.errors import ModeswitchError
from modeswitch.runtime import wire
from modeswitch.switching.rules import ON_DETECTION

SILENCE_TIMEOUT_SLOTS = 50
HEARTBEAT_SLOTS = 10
DEADLINE_OFFSET = 0.5  # the robot executes slot s half a slot after the operator's slot s starts
RECEIVE_BUFFER_BYTES = 1 << 20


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


def udp_socket(host: str, port: int, *, connect: bool) -> socket.socket:
    """A UDP socket bound to (host, port), or connected to it; a clear error when it fails."""
    family, address = resolve(host, port)
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        if connect:
            sock.connect(address)
        else:
            sock.bind(address)
    except OSError as exc:
        sock.close()
        if connect:
            raise TransportError(f"cannot reach {host}:{port}: {exc}") from None
        raise TransportError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    return sock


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
