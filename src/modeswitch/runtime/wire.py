"""The runtime's wire format, version 1: one UDP datagram per message, checked on receipt.

Every datagram is a fixed 22-byte little-endian header (``HEADER``) followed by a payload:

====== ===== ========= ==================================================================
offset bytes field     meaning
====== ===== ========= ==================================================================
0      2     magic     ``b"MS"``
2      1     version   ``VERSION`` (1); anything else is dropped as ``version``
3      1     kind      ``COMMAND``, ``HEARTBEAT``, ``HELLO``, ``READY``, ``FEEDBACK``, ``TICK``
4      4     session   u32 session id (random per session); another one is ``foreign``
8      4     sequence  u32, +1 per datagram the sender sends in the session (``duplicate``)
12     4     slot      u32 slot (operator slot of a command; the start slot of a HELLO)
16     1     next_mode u8 mode of the next slot (0 teleoperation, 1 autonomous)
17     1     flags     u8 ``COMMAND``: slots of injected delay; ``FEEDBACK``: ``FALLBACK`` etc.
18     2     intention i16, the intention switched on (-1 in teleoperation)
20     2     length    u16 payload bytes that follow; must equal the datagram's rest
====== ===== ========= ==================================================================

Payloads: ``COMMAND`` k_t as float32, one per channel (C x 4 bytes); the switch to autonomy is a
``COMMAND`` whose next_mode is 1 (it rides on the last teleoperation packet, as in the paper).
``HEARTBEAT`` and ``TICK`` have none; ``HELLO`` and ``READY`` carry UTF-8 JSON (the session's
description and the robot's answer); ``FEEDBACK`` a UTF-8 message. ``Receiver`` is the robot's
check of one session's datagrams: a malformed, wrong-version, foreign, duplicated or stale
datagram is dropped and counted by reason (``DROP_REASONS``), never executed. See
docs/runtime.md, "Over real sockets".
"""

from __future__ import annotations

import json
import math
import struct
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from modeswitch.errors import ModeswitchError

MAGIC = b"MS"
VERSION = 1
HEADER = struct.Struct("<2sBBIIIBBhH")
HEADER_BYTES = HEADER.size  # 22

COMMAND, HEARTBEAT, HELLO, READY, FEEDBACK, TICK = 1, 2, 3, 4, 5, 6
KIND_NAMES = {
    COMMAND: "command",
    HEARTBEAT: "heartbeat",
    HELLO: "hello",
    READY: "ready",
    FEEDBACK: "feedback",
    TICK: "tick",
}
# FEEDBACK flags (robot to operator)
FALLBACK, SAFE_STOP, DONE, UNKNOWN = 1, 2, 4, 8

DROP_REASONS = ("malformed", "version", "foreign", "duplicate", "stale")
MAX_PAYLOAD = 65_507 - HEADER_BYTES  # the largest UDP payload over IPv4, less the header
UDP_IPV4_OVERHEAD_BYTES = 28  # 8 bytes UDP + 20 bytes IPv4 header per datagram


class WireError(ModeswitchError, ValueError):
    """A datagram that does not follow the wire format; ``reason`` is in ``DROP_REASONS``."""

    def __init__(self, reason: str, message: str) -> None:
        self.reason = reason
        super().__init__(message)


@dataclass(frozen=True)
class Datagram:
    """One decoded datagram (the header's fields and the raw payload)."""

    kind: int
    session: int
    sequence: int
    slot: int
    next_mode: int = 0
    flags: int = 0
    intention: int = -1
    payload: bytes = b""

    @property
    def kind_name(self) -> str:
        return KIND_NAMES.get(self.kind, f"kind {self.kind}")

    def values(self) -> np.ndarray:
        """A COMMAND's k_t (float32)."""
        return np.frombuffer(self.payload, dtype="<f4").copy()

    def document(self) -> dict[str, Any]:
        """A HELLO's or READY's JSON payload."""
        try:
            value = json.loads(self.payload.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise WireError("malformed", f"{self.kind_name} payload is not JSON: {exc}") from None
        if not isinstance(value, dict):
            raise WireError("malformed", f"{self.kind_name} payload is not a JSON object")
        return value

    def text(self) -> str:
        return self.payload.decode("utf-8", errors="replace")


def encode(d: Datagram) -> bytes:
    """The datagram's bytes (header + payload)."""
    if len(d.payload) > MAX_PAYLOAD:
        raise WireError("malformed", f"payload of {len(d.payload)} bytes > {MAX_PAYLOAD}")
    header = HEADER.pack(
        MAGIC,
        VERSION,
        d.kind,
        d.session & 0xFFFFFFFF,
        d.sequence & 0xFFFFFFFF,
        d.slot,
        d.next_mode,
        d.flags,
        d.intention,
        len(d.payload),
    )
    return header + d.payload


def decode(data: bytes) -> Datagram:
    """Parse and check a datagram's framing; raises ``WireError`` (reason malformed/version)."""
    if len(data) < HEADER_BYTES:
        raise WireError(
            "malformed", f"{len(data)} bytes, shorter than the {HEADER_BYTES}-byte header"
        )
    magic, version, kind, session, sequence, slot, next_mode, flags, intention, length = (
        HEADER.unpack_from(data)
    )
    if magic != MAGIC:
        raise WireError("malformed", f"magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise WireError("version", f"wire version {version}, this side speaks {VERSION}")
    if kind not in KIND_NAMES:
        raise WireError("malformed", f"unknown kind {kind}")
    if length != len(data) - HEADER_BYTES:
        raise WireError(
            "malformed", f"header says {length} payload bytes, {len(data) - HEADER_BYTES} follow"
        )
    return Datagram(kind, session, sequence, slot, next_mode, flags, intention, data[HEADER_BYTES:])


def command(
    session: int, sequence: int, slot: int, k: np.ndarray, next_mode: int, intention: int
) -> Datagram:
    """A COMMAND datagram: k_t as float32 (exact for the runtime's float32 commands)."""
    payload = np.ascontiguousarray(k, dtype="<f4").tobytes()
    return Datagram(COMMAND, session, sequence, slot, next_mode, 0, intention, payload)


def json_payload(document: dict[str, Any]) -> bytes:
    """UTF-8 JSON (floats written so that they read back exactly)."""
    return json.dumps(document, allow_nan=False, separators=(",", ":")).encode("utf-8")


def command_bits(n_channels: int) -> int:
    """UDP payload bits of one COMMAND datagram with ``n_channels`` float32 values."""
    return 8 * (HEADER_BYTES + 4 * n_channels)


class Receiver:
    """The robot's check of one session's datagrams (operator to robot).

    ``admit(datagram)`` returns None for a datagram to act on or the drop reason (counted in
    ``drops``): another session id is ``foreign``; a sequence number seen before ``duplicate``;
    a COMMAND whose slot is older than the newest one executed in an earlier robot slot
    (``close_slot``) ``stale``; a COMMAND with the wrong number of values, a non-finite value, a
    mode outside {0, 1}, an intention below -1 or a slot outside the session ``malformed``.
    ``drop(reason)`` counts a datagram ``decode`` refused.
    """

    def __init__(self, session: int, n_channels: int, slots: int) -> None:
        self.session, self.n_channels, self.slots = int(session), int(n_channels), int(slots)
        self.drops: Counter[str] = Counter({reason: 0 for reason in DROP_REASONS})
        self._seen: set[int] = set()
        self._newest_executed = -1
        self._newest_this_slot = -1

    def drop(self, reason: str) -> str:
        self.drops[reason] += 1
        return reason

    def admit(self, d: Datagram) -> str | None:
        if d.session != self.session:
            return self.drop("foreign")
        if d.kind == COMMAND and (problem := self._command_problem(d)):
            return self.drop(problem)
        if d.sequence in self._seen:
            return self.drop("duplicate")
        self._seen.add(d.sequence)
        if d.kind == COMMAND:
            self._newest_this_slot = max(self._newest_this_slot, d.slot)
        return None

    def _command_problem(self, d: Datagram) -> str | None:
        if len(d.payload) != 4 * self.n_channels or d.next_mode not in (0, 1):
            return "malformed"
        if d.intention < -1 or not 0 <= d.slot < self.slots:
            return "malformed"
        if not all(math.isfinite(v) for v in d.values()):
            return "malformed"
        if d.slot < self._newest_executed:
            return "stale"
        return None

    def close_slot(self) -> None:
        """The robot has executed this slot: commands older than its newest are stale from now."""
        self._newest_executed = max(self._newest_executed, self._newest_this_slot)
