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

import numpy as np

from modeswitch.runtime.pipeline import ControlResult
from modeswitch.runtime.udp_operator import OperatorProcess, OperatorRecord, run_operator
from modeswitch.runtime.udp_robot import RobotRecord, RobotServer, RobotSession, plan_robot
from modeswitch.runtime.udp_transport import (
    DEADLINE_OFFSET,
    HEARTBEAT_SLOTS,
    RECEIVE_BUFFER_BYTES,
    SILENCE_TIMEOUT_SLOTS,
    Endpoint,
    Hello,
    SlotClock,
    TransportError,
    parse_address,
    resolve,
    timing_summary,
    udp_socket,
)

__all__ = [
    "DEADLINE_OFFSET",
    "HEARTBEAT_SLOTS",
    "RECEIVE_BUFFER_BYTES",
    "SILENCE_TIMEOUT_SLOTS",
    "Endpoint",
    "Hello",
    "OperatorProcess",
    "OperatorRecord",
    "RobotRecord",
    "RobotServer",
    "RobotSession",
    "SlotClock",
    "TransportError",
    "compare",
    "control_result",
    "parse_address",
    "plan_robot",
    "resolve",
    "run_operator",
    "timing_summary",
    "udp_socket",
]


def control_result(op: OperatorRecord, robot: RobotRecord, n_classes: int) -> ControlResult:
    """The socket session as the simulated loop's ``ControlResult`` (robot slots from 0)."""
    return ControlResult.from_slots(
        op.slots,
        n_classes,
        operator=op,
        delivered_slots=robot.delivered,
        executed_slots=robot.executed,
        q_targets=robot.q_targets,
        robot_mode=robot.robot_mode,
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
