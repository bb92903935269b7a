"""The UDP wire format: round trips, and every reason a datagram is dropped, never executed."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from modeswitch.runtime import wire


def test_round_trip_of_every_kind_and_the_header_layout():
    k = np.linspace(-1, 1, 14).astype(np.float32)
    d = wire.command(0xDEADBEEF, 7, 123, k, next_mode=1, intention=2)
    data = wire.encode(d)
    assert len(data) == wire.HEADER_BYTES + 4 * 14 == 78
    assert wire.command_bits(14) == 624 and wire.HEADER_BYTES == 22
    magic, version, kind, session, sequence, slot, next_mode, flags, intention, length = (
        struct.unpack_from("<2sBBIIIBBhH", data)
    )
    assert (magic, version, kind, session, sequence, slot) == (b"MS", 1, 1, 0xDEADBEEF, 7, 123)
    assert (next_mode, flags, intention, length) == (1, 0, 2, 56)
    back = wire.decode(data)
    assert back == d and np.array_equal(back.values(), k)
    for kind in (wire.HEARTBEAT, wire.TICK, wire.FEEDBACK):
        d = wire.Datagram(kind, 1, 2, 3, flags=wire.DONE, payload=b"msg")
        assert wire.decode(wire.encode(d)) == d
    hello = wire.Datagram(wire.HELLO, 1, 0, 0, payload=wire.json_payload({"q": [0.1, 1 / 3]}))
    assert wire.decode(wire.encode(hello)).document() == {"q": [0.1, 1 / 3]}


@pytest.mark.parametrize(
    "mutate, reason",
    [
        (lambda b: b[:10], "malformed"),
        (lambda b: b"XX" + b[2:], "malformed"),
        (lambda b: b[:2] + bytes([2]) + b[3:], "version"),
        (lambda b: b[:3] + bytes([99]) + b[4:], "malformed"),
        (lambda b: b + b"\x00", "malformed"),
        (lambda b: b[:-1], "malformed"),
    ],
)
def test_decode_refuses_broken_framing(mutate, reason):
    data = wire.encode(wire.command(1, 1, 1, np.zeros(3), 0, -1))
    with pytest.raises(wire.WireError) as info:
        wire.decode(mutate(data))
    assert info.value.reason == reason


def test_receiver_drops_and_counts_by_reason():
    receiver = wire.Receiver(session=5, n_channels=3, slots=100)
    ok = wire.command(5, 1, 10, np.ones(3), 0, -1)
    assert receiver.admit(ok) is None
    receiver.close_slot()
    cases = [
        (wire.command(6, 2, 11, np.ones(3), 0, -1), "foreign"),
        (wire.command(5, 1, 11, np.ones(3), 0, -1), "duplicate"),
        (wire.command(5, 3, 9, np.ones(3), 0, -1), "stale"),
        (wire.command(5, 4, 11, np.ones(4), 0, -1), "malformed"),
        (wire.command(5, 5, 11, np.array([1, np.nan, 1]), 0, -1), "malformed"),
        (wire.command(5, 6, 11, np.ones(3), 2, -1), "malformed"),
        (wire.command(5, 7, 11, np.ones(3), 0, -2), "malformed"),
        (wire.command(5, 8, 100, np.ones(3), 0, -1), "malformed"),
    ]
    for d, reason in cases:
        assert receiver.admit(d) == reason
    assert receiver.admit(wire.command(5, 9, 10, np.ones(3), 0, -1)) is None  # not older
    assert receiver.admit(wire.Datagram(wire.HEARTBEAT, 5, 10, 50)) is None
    assert receiver.admit(wire.Datagram(wire.HEARTBEAT, 5, 10, 51)) == "duplicate"
    assert dict(receiver.drops) == {
        "malformed": 5,
        "version": 0,
        "foreign": 1,
        "duplicate": 2,
        "stale": 1,
    }


def test_an_oversized_payload_is_refused():
    with pytest.raises(wire.WireError, match="payload"):
        wire.encode(wire.Datagram(wire.FEEDBACK, 1, 1, 1, payload=b"x" * 70_000))
