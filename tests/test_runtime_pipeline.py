"""The per-slot runtime: fail-safe fallbacks, hold/extrapolate, rate limits, the real Panda."""

from __future__ import annotations

import numpy as np
import pytest

from modeswitch.runtime import (
    AUTO,
    TELE,
    BernoulliLoss,
    ChannelConfig,
    PacketChannel,
    RuntimeConfig,
    RuntimeParameterError,
    run_control_loop,
)
from modeswitch.runtime.pipeline import Packet, RobotSide
from modeswitch.switching.rules import SWITCH_RULE_FIELDS, SwitchRules
from modeswitch.trajectory.replan import (
    PANDA_JOINT_VELOCITY_LIMITS,
    Replan,
    rate_limited,
    replanned_plan,
)

CHANNELS = tuple(f"{p}{i}" for p in "qv" for i in range(1, 8))
K = 3
LIMITS = (50.0,) * 7


class UniformRecogniser:
    """Beliefs favouring class 0 with a fixed confidence; raises at chosen slots."""

    def __init__(self, n, raise_at=(), lead=0):
        self.n, self.raise_at, self.lead, self.slot = n, set(raise_at), lead, 0

    def reset(self, stream_index=None):
        self.slot = 0

    def update(self, k_t):
        self.slot += 1
        if self.slot - 1 in self.raise_at:
            raise RuntimeError("boom")
        out = np.full((self.n, K), 0.1, dtype=np.float32)
        out[:, self.lead if np.isscalar(self.lead) else 0] = 0.8
        return out


class LinePredictor:
    """Continues each joint at its last rate: a smooth, valid plan."""

    channels_ = tuple(f"q{i}" for i in range(1, 8))

    def __init__(self, horizon=20):
        self.horizon = horizon

    def predict_many(self, prefixes, labels, horizons=None):
        return [
            p[:7, -1:] + (p[:7, -1:] - p[:7, -2:-1]) * np.arange(1, self.horizon + 1)
            for p in prefixes
        ]


def commands(length=60, n=1):
    t = np.arange(length) * 0.01
    q = 0.1 * np.sin(t[None, :] * np.arange(1, 8)[:, None]) + 0.3
    v = np.gradient(q, 0.01, axis=1)
    return [np.concatenate([q, v]) for _ in range(n)]


def channels(n=1, loss=0.0, **kw):
    return [PacketChannel(ChannelConfig(loss=BernoulliLoss(loss), **kw), seed=i) for i in range(n)]


def config(**kw):
    """The runtime's settings, its switching rules given among them by name."""
    rules = {k: kw.pop(k) for k in list(kw) if k in SWITCH_RULE_FIELDS}
    base = dict(joint_velocity_limits=LIMITS, stall_budget_s=float("inf"))
    return RuntimeConfig(rules=SwitchRules(**{"reference_length": 60.0, **rules}), **{**base, **kw})


def always_switch(obs):
    return ((obs[:, -1] == TELE) & (obs[:, -2] >= 0.2)).astype(np.int64)


def kinds(result):
    return [e.kind for e in result.events]


def test_bad_inputs_mid_stream_are_logged_and_fall_back():
    rows = list(commands()[0].T)
    rows[20] = rows[20].copy()
    rows[20][3] = np.nan
    rows[30] = None
    rows[40] = np.zeros(5)
    rows[45] = "not a command"
    result = run_control_loop(
        [rows],
        channels(),
        UniformRecogniser(1),
        always_switch,
        LinePredictor(),
        CHANNELS,
        K,
        config(),
    )[0]
    bad = [(e.slot, e.message) for e in result.events if e.kind == "bad_input"]
    assert [s for s, _ in bad] == [20, 30, 40, 45]
    assert "NaN" in bad[0][1] and "missing" in bad[1][1] and "shape" in bad[2][1]
    assert result.slots == 60
    for slot in (21, 31, 41, 46):  # the slot after a bad input is teleoperated
        assert result.mode[slot] == TELE
    assert not result.sent[[20, 30, 40, 45]].any()  # nothing valid to send
    assert np.all(np.isfinite(result.q_targets))


def test_model_errors_fall_back_and_the_loop_goes_on():
    def flaky_policy(obs):
        flaky_policy.calls += 1
        if flaky_policy.calls == 30:
            raise ValueError("policy exploded")
        return always_switch(obs)

    flaky_policy.calls = 0
    result = run_control_loop(
        commands(),
        channels(),
        UniformRecogniser(1, raise_at=(25,)),
        flaky_policy,
        LinePredictor(),
        CHANNELS,
        K,
        config(),
    )[0]
    errors = [(e.slot, e.message) for e in result.events if e.kind == "model_error"]
    assert [m.split(":")[0] for _, m in errors] == ["recogniser", "policy"]
    assert result.mode[26] == TELE
    assert result.slots == 60


def test_predictor_failure_returns_the_operator_to_teleoperation():
    class Broken(LinePredictor):
        def predict_many(self, prefixes, labels, horizons=None):
            return [np.full((7, 5), np.nan)]

    result = run_control_loop(
        commands(), channels(), UniformRecogniser(1), always_switch, Broken(), CHANNELS, K, config()
    )[0]
    assert "prediction_error" in kinds(result)
    first = next(e for e in result.events if e.kind == "prediction_error")
    assert result.mode[first.slot + 1] == TELE and result.sent[first.slot + 1]
    assert np.all(result.robot_mode == TELE)


def test_stall_falls_back_with_an_injected_clock():
    ticks = iter(np.cumsum([0.0] + [0.001, 0.0] * 200).tolist())
    stalled = {"slot": 0}

    def clock():
        value = next(ticks)
        stalled["slot"] += 1
        return value + (1.0 if stalled["slot"] == 2 * 35 else 0.0)

    result = run_control_loop(
        commands(),
        channels(),
        UniformRecogniser(1),
        always_switch,
        LinePredictor(),
        CHANNELS,
        K,
        config(stall_budget_s=0.01),
        clock=clock,
    )[0]
    stall = [e.slot for e in result.events if e.kind == "stall"]
    assert stall == [34]
    assert result.mode[35] == TELE


class DriftingAt40(UniformRecogniser):
    """Leads with class 0, then with class 1 from slot 40 on."""

    def update(self, k_t):
        out = super().update(k_t)
        if self.slot > 40:
            out[:] = [0.1, 0.8, 0.1]
        return out


def test_switch_stops_packets_and_error_detection_falls_back():
    once = {"done": False}

    def switch_once(obs):
        go = (obs[:, -1] == TELE) & (obs[:, -2] >= 0.2) & (not once["done"])
        once["done"] |= bool(go.any())
        return go.astype(np.int64)

    result = run_control_loop(
        commands(), channels(), DriftingAt40(1), switch_once, LinePredictor(), CHANNELS, K, config()
    )[0]
    switch = next(e.slot for e in result.events if e.kind == "switch")
    fallback = next(e.slot for e in result.events if e.kind == "detection_fallback")
    assert fallback == 40  # the first slot whose belief moved away from intention 0
    # the switch command is repeated in the first two autonomous slots, then nothing is sent
    assert result.sent[switch + 1 : switch + 3].all()
    assert not result.sent[switch + 3 : fallback + 1].any()
    assert result.sent[fallback + 1 :].all()
    assert result.robot_mode[switch] == AUTO and result.robot_mode[fallback + 1] == TELE


class RecordingPredictor(LinePredictor):
    """A LinePredictor that keeps every request (prefix, intention)."""

    def __init__(self, horizon=20):
        super().__init__(horizon)
        self.requests = []

    def predict_many(self, prefixes, labels, horizons=None):
        self.requests.extend(zip([p.copy() for p in prefixes], list(labels), strict=True))
        return super().predict_many(prefixes, labels, horizons)


def test_replanning_keeps_autonomy_and_plans_on_from_the_robots_own_path():
    def run(on_detection):
        predictor = RecordingPredictor()
        result = run_control_loop(
            commands(),
            channels(),
            DriftingAt40(1),
            switch_at(12),
            predictor,
            CHANNELS,
            K,
            config(on_detection=on_detection),
        )[0]
        return result, predictor.requests

    result, requests = run("replan")
    replan = next(e.slot for e in result.events if e.kind == "replan")
    assert replan == 40 and "detection_fallback" not in kinds(result)
    # autonomy throughout; the re-plan command goes out once and is repeated twice, like a switch
    assert np.all(result.mode[12:] == AUTO) and np.all(result.robot_mode[11:] == AUTO)
    assert result.sent[replan : replan + 3].all() and not result.sent[replan + 3 :].any()
    assert result.intention[replan:].tolist() == [1] * (result.slots - replan)
    (first, first_label), (second, second_label) = requests
    assert (first_label, second_label) == (0, 1)
    # the second plan's prefix: what was received up to the switch, then the robot's own joint
    # targets (slots 12..39: the first plan, not the operator's commands it never received)
    assert first.shape[1] == 12 and second.shape[1] == replan
    assert np.array_equal(second[:, :12], first)
    assert np.allclose(second[:7, 12:], result.q_targets[12:replan].T)
    assert np.allclose(second[7:, 12:], np.diff(result.q_targets[11:replan], axis=0).T / 0.01)
    # from the re-plan on the robot follows the second plan, which starts where it is
    assert np.allclose(result.q_targets[replan], requests[1][0][:7, -1] * 2 - second[:7, -2])
    # the closed-loop completions measure the protocol with the same plan the robot executed
    plan = replanned_plan(
        LinePredictor(), commands()[0][:, :12], 0, [Replan(replan - 12, 1)], CHANNELS, 0.01
    )
    assert np.allclose(result.q_targets[12 : 12 + plan.shape[1]], plan.T)
    fallback, _ = run("fallback")
    assert "detection_fallback" in kinds(fallback) and "replan" not in kinds(fallback)


class JumpingPredictor(LinePredictor):
    """A LinePredictor whose plans start 0.3 rad away: the rate limit binds."""

    def predict_many(self, prefixes, labels, horizons=None):
        return [p + 0.3 for p in super().predict_many(prefixes, labels, horizons)]


def test_a_replanned_plan_is_what_the_rate_limited_robot_executes():
    panda = config(on_detection="replan", joint_velocity_limits=PANDA_JOINT_VELOCITY_LIMITS)
    result = run_control_loop(
        commands(),
        channels(),
        DriftingAt40(1),
        switch_at(12),
        JumpingPredictor(),
        CHANNELS,
        K,
        panda,
    )[0]
    limit = np.asarray(PANDA_JOINT_VELOCITY_LIMITS) * 0.01
    plan = replanned_plan(
        JumpingPredictor(),
        commands()[0][:, :12],
        0,
        [Replan(28, 1)],
        CHANNELS,
        0.01,
        step_limit=limit,
    )
    start = result.q_targets[11]
    reached = rate_limited(plan, start, limit)
    assert np.abs(np.diff(result.q_targets[11:], axis=0)).max() <= limit.max() + 1e-12
    assert np.allclose(result.q_targets[12 : 12 + plan.shape[1]], reached.T)
    # the unlimited plan would not be: the limit binds
    assert not np.allclose(plan, reached)


def test_a_failed_replan_returns_the_robot_to_the_operator():
    class FailsOnOne(LinePredictor):
        def predict_many(self, prefixes, labels, horizons=None):
            if 1 in list(labels):
                raise RuntimeError("no plan for intention 1")
            return super().predict_many(prefixes, labels, horizons)

    result = run_control_loop(
        commands(),
        channels(),
        DriftingAt40(1),
        switch_at(12),
        FailsOnOne(),
        CHANNELS,
        K,
        config(on_detection="replan"),
    )[0]
    assert kinds(result)[:3] == ["switch", "replan", "prediction_error"]
    # the robot leaves autonomy with the operator side and executes its commands again
    assert np.all(result.robot_mode[41:60] == TELE) and np.all(result.mode[41:60] == TELE)
    assert result.executed_command[42:60].all()


def test_hold_and_extrapolate_over_lost_packets_and_rate_limit():
    q0 = np.zeros(7)
    limits = (1.0,) * 7
    robot = RobotSide(CHANNELS, q0, config(lost_packet="extrapolate", joint_velocity_limits=limits))
    k = np.concatenate([np.full(7, 0.005), np.full(7, 0.5)])
    robot.receive([Packet(0, k, TELE, -1)])
    first = robot.target()
    assert np.allclose(first, 0.005)
    robot.receive([])
    assert np.allclose(robot.target(), 0.005 + 0.5 * 0.01)  # extrapolated one slot
    far = np.concatenate([np.full(7, 1.0), np.zeros(7)])
    robot.receive([Packet(2, far, TELE, -1)])
    jump = robot.target()
    assert np.allclose(jump - (0.005 + 0.005), 0.01)  # at most 1 rad/s x 10 ms
    hold = RobotSide(CHANNELS, q0, config())
    hold.receive([Packet(0, k, TELE, -1)])
    hold.target()
    hold.receive([])
    assert np.allclose(hold.target(), 0.005)


def test_lost_switch_command_leaves_the_robot_holding():
    lossy = channels(loss=1.0)
    result = run_control_loop(
        commands(),
        lossy,
        UniformRecogniser(1),
        always_switch,
        LinePredictor(),
        CHANNELS,
        K,
        config(),
    )[0]
    assert np.all(result.robot_mode == TELE)  # the switch command and its repeats are lost
    assert lossy[0].stats.sent == result.packets_sent == int(result.sent.sum())
    assert lossy[0].stats.lost == result.packets_sent


class LosingSlots:
    """A lossless channel that loses the packets of chosen slots."""

    def __init__(self, lost):
        self.inner, self.lost = PacketChannel(ChannelConfig()), set(lost)
        self.config = self.inner.config

    def transmit(self, slot, packet):
        if slot not in self.lost:
            self.inner.transmit(slot, packet)

    def deliver(self, slot):
        return self.inner.deliver(slot)


def switch_at(slot):
    def policy(obs):
        return ((obs[:, -1] == TELE) & (obs[:, -2] >= slot / 60.0)).astype(np.int64)

    return policy


@pytest.mark.parametrize("repeats", [0, 1, 2])
def test_a_lost_switch_command_is_recovered_from_its_repeats(repeats):
    # the policy switches after observing 12 slots (decision at slot 11); its packet is lost
    def run(lost):
        return run_control_loop(
            commands(),
            [LosingSlots(lost)],
            UniformRecogniser(1),
            switch_at(12),
            LinePredictor(),
            CHANNELS,
            K,
            config(switch_repeats=repeats),
        )[0]

    clean = run(())
    switch = next(e.slot for e in clean.events if e.kind == "switch")
    assert switch == 11
    assert clean.packets_sent == switch + 1 + repeats
    assert clean.robot_mode[switch] == AUTO and np.all(clean.robot_mode[switch:] == AUTO)
    # the repeats never take the robot out of its plan: same targets as with one packet
    once = run_control_loop(
        commands(),
        [LosingSlots(())],
        UniformRecogniser(1),
        switch_at(12),
        LinePredictor(),
        CHANNELS,
        K,
        config(switch_repeats=0),
    )[0]
    assert np.array_equal(clean.q_targets, once.q_targets)
    lossy = run({switch})
    if repeats == 0:
        assert np.all(lossy.robot_mode == TELE)  # holding the last command: the task is lost
    else:  # the first repeat switches the robot one slot later, from one more slot of history
        assert lossy.robot_mode[switch] == TELE and lossy.robot_mode[switch + 1] == AUTO
        assert np.all(lossy.robot_mode[switch + 1 :] == AUTO)


def test_sessions_in_lockstep_match_sessions_alone():
    cmds = commands(n=3)
    cmds[1] = cmds[1][:, :45]
    together = run_control_loop(
        cmds,
        channels(3, loss=0.3, latency_slots=1),
        UniformRecogniser(3),
        always_switch,
        LinePredictor(),
        CHANNELS,
        K,
        config(),
    )
    for i in range(3):
        alone = run_control_loop(
            [cmds[i]],
            [channels(3, loss=0.3, latency_slots=1)[i]],
            UniformRecogniser(1),
            always_switch,
            LinePredictor(),
            CHANNELS,
            K,
            config(),
        )[0]
        assert np.array_equal(together[i].sent, alone.sent)
        assert np.array_equal(together[i].delivered, alone.delivered)
        assert np.allclose(together[i].q_targets, alone.q_targets)


def test_bad_configuration_is_a_clear_error():
    with pytest.raises(RuntimeParameterError, match="lost_packet"):
        RuntimeConfig(lost_packet="guess")
    with pytest.raises(RuntimeParameterError, match="one channel per session"):
        run_control_loop(
            commands(n=2),
            channels(1),
            UniformRecogniser(2),
            always_switch,
            None,
            CHANNELS,
            K,
            config(),
        )
    with pytest.raises(RuntimeParameterError, match="joint_velocity_limits"):
        RobotSide(CHANNELS, np.zeros(7), config(joint_velocity_limits=(1.0, 1.0)))


def test_real_panda_executes_a_short_teleoperated_session():
    pytest.importorskip("pybullet")
    from modeswitch.data import Episode
    from modeswitch.data.format import PANDA_CHANNELS as names
    from modeswitch.runtime import PandaSessionExecutor
    from modeswitch.testbed.panda import REST_POSE

    length = 40
    q = np.asarray(REST_POSE)[:, None] + 0.05 * np.sin(np.linspace(0, 1, length))[None, :]
    v = np.gradient(q, 0.01, axis=1)
    k = np.concatenate([q, v, np.zeros((13, length))])
    episode = Episode(
        "a",
        k,
        np.arange(length) * 0.01,
        0.01,
        ee=np.zeros((3, length)),
        pen_down=np.ones(length, dtype=bool),
    )
    result = run_control_loop(
        [k], channels(), UniformRecogniser(1), lambda o: np.zeros(1, int), None, names, K, config()
    )[0]
    execution = PandaSessionExecutor(names)(episode, result.q_targets)
    assert execution.ee.shape == (3, length)
    assert np.all(np.isfinite(execution.ee))
    assert np.ptp(execution.ee, axis=1).max() > 0.01  # the arm followed the commands


def test_the_session_executor_runs_on_the_testbed_that_recorded_the_data_set():
    pytest.importorskip("pybullet")
    from modeswitch.data import Dataset, Episode
    from modeswitch.data.format import PANDA_CHANNELS as names
    from modeswitch.errors import ModeswitchError
    from modeswitch.runtime import PandaSessionExecutor
    from modeswitch.testbed.panda import REST_POSE, TestbedConfig

    length = 12
    q = np.repeat(np.asarray(REST_POSE)[:, None], length, axis=1)
    k = np.concatenate([q, np.zeros((20, length))])
    episode = Episode("a", k, np.arange(length) * 0.01, 0.01)
    recorded = {"press_depth_m": 0.001, "pen_preload_m": 0.003, "substeps": 4}
    dataset = Dataset([episode], names, ("a",), {"testbed": recorded})
    executor = PandaSessionExecutor.for_dataset(dataset)
    assert executor.testbed == TestbedConfig(**recorded)
    executor(episode, q.T)
    assert executor._writer.config == TestbedConfig(**recorded)
    with pytest.raises(ModeswitchError, match=r"testbed\.substeps"):
        PandaSessionExecutor.for_dataset(
            Dataset([episode], names, ("a",), {"testbed": {"substeps": 2.5}})
        )


def test_agent_meta_with_a_feature_the_runtime_lacks_is_rejected():
    from modeswitch.runtime.pipeline import RuntimeConfig, RuntimeParameterError

    with pytest.raises(RuntimeParameterError, match="observe_switch"):
        RuntimeConfig.from_agent_meta({"env": {"observe_switch": True}})
    meta = {"env": {"decision_interval": 3}}
    assert RuntimeConfig.from_agent_meta(meta).rules.decision_interval == 3
    assert RuntimeConfig.from_agent_meta(meta, decision_interval=5).rules.decision_interval == 5
    with pytest.raises(RuntimeParameterError, match=r"RuntimeConfig\.rules\.detection_margin"):
        RuntimeConfig.from_agent_meta(meta, detection_margin=2.0)
