"""The runtime over real localhost UDP sockets: equal to the simulated loop, safe stop, restarts."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from modeswitch.errors import ModeswitchError
from modeswitch.runtime import (
    BernoulliLoss,
    ChannelConfig,
    GilbertElliottLoss,
    PacketChannel,
    run_control_loop,
    uniform_jitter,
    wire,
)
from modeswitch.runtime.udp import (
    Hello,
    RobotServer,
    compare,
    control_result,
    parse_address,
    run_operator,
)
from test_runtime_pipeline import (
    CHANNELS,
    DriftingAt40,
    K,
    LinePredictor,
    UniformRecogniser,
    always_switch,
    commands,
    config,
)

PERIOD = 0.02


class Broken(LinePredictor):
    def predict_many(self, prefixes, labels, horizons=None):
        raise RuntimeError("no plan today")


def serve_in_thread(server, sessions=1):
    out = {}
    thread = threading.Thread(
        target=lambda: out.setdefault("records", server.serve(sessions, idle_timeout_s=20)),
        daemon=True,
    )
    thread.start()
    return thread, out


def both(
    cmd,
    network,
    seed,
    predictor,
    cfg,
    *,
    lockstep=True,
    policy=always_switch,
    recogniser=UniformRecogniser,
    **kw,
):
    """(simulated ControlResult, socket ControlResult, operator record, robot record)."""
    sim = run_control_loop(
        [cmd],
        [PacketChannel(network, seed=seed)],
        recogniser(1),
        policy,
        predictor,
        CHANNELS,
        K,
        cfg,
    )[0]
    # the robot's own config keeps the default protocol: the session's HELLO carries its own
    robot_cfg = cfg.with_rules(on_detection="fallback")
    server = RobotServer(predictor, robot_cfg, silence_timeout_slots=kw.pop("silence", 50))
    thread, out = serve_in_thread(server)
    try:
        op = run_operator(
            cmd,
            recogniser(1),
            policy,
            CHANNELS,
            K,
            server.address,
            cfg,
            network=network,
            seed=seed,
            lockstep=lockstep,
            **kw,
        )
    finally:
        thread.join(30)
        server.close()
    robot = out["records"][0]
    return sim, control_result(op, robot, K), op, robot


NETWORKS = {
    "loss and latency": ChannelConfig(loss=BernoulliLoss(0.2), latency_slots=1),
    "bursts": ChannelConfig(loss=GilbertElliottLoss.from_mean(0.3, 3.0)),
    "jitter": ChannelConfig(loss=BernoulliLoss(0.1), latency_slots=1, jitter_pmf=uniform_jitter(2)),
    "perfect": ChannelConfig(loss=BernoulliLoss(0.0)),
}


@pytest.mark.parametrize("name", list(NETWORKS))
def test_lockstep_session_over_sockets_equals_the_simulated_loop(name):
    network = NETWORKS[name]
    cfg = config(slot_period_s=PERIOD)
    # Perfect network: a 12-slot silence bound with heartbeats every 10 slots, while the robot
    # executes its plan for ~60 slots with no command: autonomy is not silence.
    silence = 12 if name == "perfect" else 50
    sim, udp, op, robot = both(commands(80)[0], network, 4, LinePredictor(), cfg, silence=silence)
    assert compare(sim, udp)["equal"], compare(sim, udp)
    assert robot.ended == "done" and sum(robot.drops.values()) == 0 and robot.late == 0
    load = op.load()
    # the datagrams that left the socket are the simulated session's delivered packets
    assert sorted(op.transmitted) == np.flatnonzero(sim.sent & sim.delivered).tolist()
    assert load["command_datagrams"] == int(sim.delivered.sum())
    assert load["packets_sent"] == sim.packets_sent == op.channel["sent"]
    assert load["command_bytes"] == load["command_datagrams"] * (22 + 4 * len(CHANNELS))
    assert load["paper_bits_per_slot"] == 256 * sim.packets_sent / sim.slots
    assert load["heartbeat_datagrams"] > 0  # the autonomous stretch is kept alive
    assert any(e.kind == "switch" for e in sim.events)


@pytest.mark.parametrize("on_detection", ["fallback", "replan"])
def test_error_detection_over_sockets_equals_the_simulated_loop(on_detection):
    cfg = config(slot_period_s=PERIOD, on_detection=on_detection)
    network = NETWORKS["loss and latency"]
    sim, udp, _, _ = both(
        commands(80)[0], network, 4, LinePredictor(), cfg, recogniser=DriftingAt40
    )
    assert compare(sim, udp)["equal"], compare(sim, udp)
    expected = "replan" if on_detection == "replan" else "detection_fallback"
    assert expected in [e.kind for e in sim.events]


def test_a_failed_prediction_reaches_the_operator_as_in_simulation():
    cfg = config(slot_period_s=PERIOD)
    sim, udp, _, robot = both(commands(60)[0], NETWORKS["perfect"], 0, Broken(), cfg)
    assert "prediction_error" in [e.kind for e in sim.events]
    assert compare(sim, udp)["equal"]
    assert [e.kind for e in robot.events] == ["prediction_error"] * len(robot.events)


def test_foreign_malformed_duplicate_and_stale_datagrams_are_dropped_not_executed():
    """A second sender injects bad datagrams mid-session; the result is the simulated one."""
    cfg = config(slot_period_s=PERIOD)
    cmd = commands(60)[0]
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target, session = {}, 0x5E55
    crazy = np.full(len(CHANNELS), 9.0, dtype=np.float32)

    def policy(obs):
        policy.slot += 1
        if policy.slot == 30 and "address" in target:
            send = lambda data: junk.sendto(data, target["address"])  # noqa: E731
            send(b"\x00\x01")  # malformed
            send(wire.encode(wire.command(session, 10_000, 30, crazy, 0, -1))[:-4])  # malformed
            bad_version = bytearray(wire.encode(wire.command(session, 10_001, 30, crazy, 0, -1)))
            bad_version[2] = 9
            send(bytes(bad_version))  # version
            send(wire.encode(wire.command(session + 1, 10_002, 30, crazy, 0, -1)))  # foreign
            send(wire.encode(wire.command(session, 1, 30, crazy, 0, -1)))  # duplicate
            send(wire.encode(wire.command(session, 10_003, 5, crazy, 0, -1)))  # stale
        return np.zeros(obs.shape[0], dtype=np.int64)  # teleoperation throughout

    policy.slot = -1
    sim = run_control_loop(
        [cmd],
        [PacketChannel(NETWORKS["perfect"], 0)],
        UniformRecogniser(1),
        policy,
        None,
        CHANNELS,
        K,
        cfg,
    )[0]
    policy.slot = -1
    server = RobotServer(None, cfg)
    target["address"] = server.address
    thread, out = serve_in_thread(server)
    op = run_operator(
        cmd,
        UniformRecogniser(1),
        policy,
        CHANNELS,
        K,
        server.address,
        cfg,
        network=NETWORKS["perfect"],
        lockstep=True,
        session=session,
    )
    thread.join(30)
    server.close()
    junk.close()
    robot = out["records"][0]
    assert robot.drops == {"malformed": 2, "version": 1, "foreign": 1, "duplicate": 1, "stale": 1}
    assert compare(sim, control_result(op, robot, K))["equal"]
    assert not np.any(np.isclose(np.asarray(robot.q_targets), 9.0))


def test_a_silent_link_ends_in_a_safe_stop_and_a_fresh_hello_rearms_the_robot():
    cfg = config(slot_period_s=PERIOD)
    server = RobotServer(LinePredictor(), cfg, silence_timeout_slots=5)
    thread, out = serve_in_thread(server, sessions=2)
    dead = ChannelConfig(loss=BernoulliLoss(1.0))
    run = lambda **kw: run_operator(  # noqa: E731
        commands(40)[0],
        UniformRecogniser(1),
        always_switch,
        CHANNELS,
        K,
        server.address,
        cfg,
        lockstep=True,
        **kw,
    )
    with pytest.raises(ModeswitchError, match="do not fit the robot's silence bound of 5"):
        run(network=dead)  # heartbeats every 10 slots could never keep this robot alive
    first = run(network=dead, heartbeat_slots=3)
    second = run_operator(
        commands(40)[0],
        UniformRecogniser(1),
        always_switch,
        CHANNELS,
        K,
        server.address,
        cfg,
        network=NETWORKS["perfect"],
        lockstep=True,
        heartbeat_slots=3,
    )
    thread.join(30)
    server.close()
    stopped, fresh = out["records"]
    assert stopped.ended == "safe_stop" and first.robot_stopped
    assert [(e.slot, e.kind) for e in stopped.events] == [(5, "safe_stop")]
    assert "safe_stop" in [e.kind for e in first.events]
    q = np.asarray(stopped.q_targets)
    assert np.allclose(q, q[0]) and stopped.executed == []  # held the start posture
    assert fresh.ended == "done" and second.robot_done and len(fresh.q_targets) >= 40


def _hello(session, slots=200):
    q = commands(slots)[0][:7, 0]
    h = Hello(session, 0, CHANNELS, slots, 0, PERIOD, q, lockstep=False, heartbeat_slots=3)
    return wire.encode(wire.Datagram(wire.HELLO, session, 0, 0, payload=h.payload()))


def _read(sock, kind, timeout=3.0):
    sock.settimeout(timeout)
    while True:
        d = wire.decode(sock.recv(65_536))
        if d.kind == kind:
            return d


def test_a_dead_operator_leaves_the_robot_in_a_safe_stop_in_real_time():
    cfg = config(slot_period_s=PERIOD)
    server = RobotServer(None, cfg, silence_timeout_slots=5)
    thread, out = serve_in_thread(server, sessions=2)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect(server.address)
    sock.send(_hello(7))
    assert _read(sock, wire.READY).document()["ok"]
    cmd = commands(200)[0].astype(np.float32)
    for slot in range(5):  # five commands, then the operator "dies"
        sock.send(wire.encode(wire.command(7, slot + 1, slot, cmd[:, slot], 0, -1)))
        time.sleep(PERIOD)
    stop = _read(sock, wire.FEEDBACK)
    assert stop.flags & wire.SAFE_STOP
    # the stopped session's commands are refused (foreign, answered UNKNOWN), never executed
    sock.send(wire.encode(wire.command(7, 50, 20, cmd[:, 20], 1, 0)))
    assert _read(sock, wire.FEEDBACK).flags & wire.UNKNOWN
    sock.send(_hello(8))  # a fresh session is served
    assert _read(sock, wire.READY).document()["ok"]
    sock.close()
    thread.join(30)
    server.close()
    stopped = out["records"][0]
    assert stopped.ended == "safe_stop" and 0 < max(stopped.executed) <= 4
    assert 5 + 5 <= len(stopped.q_targets) <= 5 + 5 + 3
    assert server.drops["foreign"] >= 1
    assert out["records"][1].ended == "safe_stop"  # its operator never sent anything


def test_real_time_session_reports_its_clock_and_equals_simulation_when_on_time():
    cfg = config(slot_period_s=PERIOD)
    sim, udp, op, robot = both(
        commands(80)[0], NETWORKS["loss and latency"], 2, LinePredictor(), cfg, lockstep=False
    )
    timing = op.clock.summary()
    assert timing["lateness"]["slots"] >= 80 and timing["processing"]["budget_ms"] == 20.0
    assert robot.clock.summary()["lateness"]["slots"] == len(robot.q_targets)
    # on an overloaded machine a datagram misses the robot's deadline, or one side's slot runs
    # over its period: then the two may differ; on time they must not
    robot_timing = robot.clock.summary()
    on_time = (
        robot.late == 0
        and timing["processing"]["over_budget"] == 0
        and robot_timing["processing"].get("over_budget", 0) == 0
        and max(timing["lateness"]["max_ms"], robot_timing["lateness"]["max_ms"]) < 1e3 * PERIOD
    )
    if on_time:
        assert compare(sim, udp)["equal"]


def test_the_operator_survives_a_robot_restart():
    """The robot's socket closes mid-session and another robot binds the same port."""
    cfg = config(slot_period_s=PERIOD)
    first = RobotServer(None, cfg)
    port = first.address[1]
    thread, _ = serve_in_thread(first)
    out = {}
    never = lambda obs: np.zeros(obs.shape[0], dtype=np.int64)  # noqa: E731

    def operate():
        out["op"] = run_operator(
            commands(150)[0],
            UniformRecogniser(1),
            never,
            CHANNELS,
            K,
            first.address,
            cfg,
            network=NETWORKS["perfect"],
        )

    operator = threading.Thread(target=operate, daemon=True)
    operator.start()
    time.sleep(0.8)
    first.stop()
    thread.join(10)
    first.close()  # datagrams now meet a closed port: ICMP port unreachable
    time.sleep(0.3)
    second = RobotServer(None, cfg, port=port)
    thread, records = serve_in_thread(second)
    operator.join(30)
    thread.join(30)
    second.close()
    op, record = out["op"], records["records"][0]
    assert len(op.mode) == 150 and op.resumes == 1 and op.robot_done
    assert op.endpoint["refused"] >= 1
    assert record.ended == "done" and record.session == op.session
    assert 0 < record.start_slot < 150 and record.delivered[0] == record.start_slot
    assert record.delivered == list(range(record.start_slot, 150))


def test_addresses_are_checked():
    assert parse_address("127.0.0.1:47000") == ("127.0.0.1", 47000)
    assert parse_address("[::1]:9") == ("::1", 9)
    for bad, message in [
        ("127.0.0.1", "HOST:PORT"),
        ("host:0", "1..65535"),
        ("h:99999", "1..65535"),
        ("no.such.host.invalid:5", "cannot resolve"),
    ]:
        with pytest.raises(ModeswitchError, match=message):
            parse_address(bad)
