"""The per-slot runtime a deployment runs: operator side, packet channel, robot side.

Operator side (``OperatorSide``, batched over sessions): every slot it takes the operator's
command k_t, updates the streaming recogniser (L(t)), applies error detection in autonomous mode,
asks the policy for [L(t), T(t), M(t)] and sends a packet in teleoperation mode. The packet
carries k_t, the mode of the *next* slot and the intention, so the switch-to-autonomy command
rides on the last teleoperation packet. In autonomous mode nothing is sent, except that the
switch command is repeated in the first ``switch_repeats`` autonomous slots (with that slot's
k_t): a lost switch command would otherwise leave the robot holding the last command while the
operator side has stopped sending, and the task is lost.

Robot side (``RobotSide``, the teleoperator of the teleoperation literature; one per session): in
teleoperation it executes the joint angles of the newest received command, holding it (or
extrapolating it with its velocity, ``lost_packet="extrapolate"``) over lost or late packets; on a
switch command it predicts the remainder from its own received history (gaps interpolated, horizon
estimated by the predictor) and executes it slot by slot; a teleoperation packet received in
autonomous mode hands control back to the operator; a repeat of the switch command (same intention)
in autonomous mode changes nothing. Every joint target is rate-limited to the Panda's joint
velocity limits, so a fallback never jumps.

Fail-safe: a NaN, missing or misshapen command, an exception or a non-finite output from any
model, or a slot whose processing exceeds ``stall_budget_s`` (on an injectable clock) puts the
session in teleoperation from the next slot and is logged as a ``RuntimeEvent``; the loop never
raises for them. See docs/runtime.md, "Runtime pipeline and sessions".
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from modeswitch.errors import ModeswitchError
from modeswitch.runtime.network import PacketChannel
from modeswitch.switching.rules import AUTO, SWITCH_RULE_FIELDS, TELE, SwitchRules
from modeswitch.trajectory.replan import PANDA_JOINT_VELOCITY_LIMITS, own_commands
from modeswitch.trajectory.replan import channel_rows as joint_rows

LOST_PACKET_POLICIES = ("hold", "extrapolate")
EVENT_KINDS = (
    "switch",
    "switch_back",
    "detection_fallback",
    "replan",
    "bad_input",
    "model_error",
    "stall",
    "prediction_error",
)
FAILSAFE_KINDS = ("bad_input", "model_error", "stall", "prediction_error")

Policy = Callable[[np.ndarray], Any]
Clock = Callable[[], float]


class RuntimeParameterError(ModeswitchError, ValueError):
    """A runtime parameter outside its domain (a ``ValueError`` too)."""


class Recogniser(Protocol):
    """What the operator side needs from ``modeswitch.intent.StreamingRecognizer``."""

    def update(self, k_t: Any) -> np.ndarray: ...

    def reset(self, stream_index: Any = None) -> None: ...


class Predictor(Protocol):
    """What the robot side needs from ``modeswitch.trajectory.TrajectoryPredictor``."""

    channels_: tuple[str, ...]

    def predict_many(
        self, prefixes: Sequence[np.ndarray], labels: Any, horizons: Any = None
    ) -> list[np.ndarray]: ...


@dataclass(frozen=True)
class RuntimeEvent:
    """One logged event: session index, slot, kind (``EVENT_KINDS``) and a message."""

    session: int
    slot: int
    kind: str
    message: str


@dataclass(frozen=True)
class Packet:
    """Payload of one teleoperation packet: k_t, the next slot's mode and the intention."""

    slot: int
    k: np.ndarray
    next_mode: int
    intention: int


@dataclass(frozen=True)
class RuntimeConfig:
    """Runtime options (slots and seconds); the switching ones come from the agent's EnvConfig.

    reference_length: slots that T(t) = (t+1) / reference_length is relative to (the agent's
    training mean length); ``time_feature="slots"`` uses t+1 instead. stall_budget_s: a slot
    whose processing takes longer falls back to teleoperation (None: the slot period; inf: off).
    lost_packet: "hold" the newest command or "extrapolate" it with its velocity for at most
    ``max_extrapolation_slots``. max_tail_slots: how long after the operator's last slot the
    robot may go on (finishing its predicted remainder, receiving late packets); None: the
    episode's own length. switch_repeats: autonomous slots after a switch in which the switch
    command is sent again (each a packet, counted in the load); 0: once, as the paper.
    """

    reference_length: float = 340.0
    slot_period_s: float = 0.01
    time_feature: str = "mean_fraction"
    max_time_feature: float = 3.0
    error_detection: bool = True
    detection_margin: float = 0.0
    decision_interval: int = 1
    observe_fallback: bool = False
    policy_returns: bool = True  # False: only error detection leaves autonomy (switching.rules)
    on_detection: str = "fallback"  # or "replan": autonomy goes on with the new intention
    stall_budget_s: float | None = None
    lost_packet: str = "hold"
    max_extrapolation_slots: int = 10
    joint_velocity_limits: tuple[float, ...] = PANDA_JOINT_VELOCITY_LIMITS
    max_tail_slots: int | None = None
    switch_repeats: int = 2

    def __post_init__(self) -> None:
        if not (math.isfinite(self.slot_period_s) and self.slot_period_s > 0):
            raise RuntimeParameterError(
                f"RuntimeConfig.slot_period_s must be > 0, got {self.slot_period_s!r}"
            )
        try:  # the switching rules' own fields are checked where the rules live
            self.rules  # noqa: B018
        except ModeswitchError as exc:
            raise RuntimeParameterError(f"RuntimeConfig.{exc}") from None
        if self.stall_budget_s is not None and not self.stall_budget_s > 0:
            raise RuntimeParameterError(
                f"RuntimeConfig.stall_budget_s must be > 0 or None, got {self.stall_budget_s!r}"
            )
        if self.lost_packet not in LOST_PACKET_POLICIES:
            raise RuntimeParameterError(
                f"RuntimeConfig.lost_packet must be one of "
                f"{list(LOST_PACKET_POLICIES)}, got {self.lost_packet!r}"
            )
        if min(self.max_extrapolation_slots, self.max_tail_slots or 0, self.switch_repeats) < 0:
            raise RuntimeParameterError(
                "max_extrapolation_slots, max_tail_slots and switch_repeats must be >= 0"
            )
        limits = np.asarray(self.joint_velocity_limits, dtype=float)
        if limits.ndim != 1 or limits.size == 0 or not np.all(limits > 0):
            raise RuntimeParameterError("joint_velocity_limits must be positive, one per joint")
        object.__setattr__(self, "joint_velocity_limits", tuple(float(v) for v in limits))

    @property
    def rules(self) -> SwitchRules:
        """The switching rules the training environment applies (``switching.rules``)."""
        return SwitchRules(**{name: getattr(self, name) for name in SWITCH_RULE_FIELDS})

    @property
    def stall_budget(self) -> float:
        return self.slot_period_s if self.stall_budget_s is None else float(self.stall_budget_s)

    @classmethod
    def from_agent_meta(cls, meta: dict[str, Any], **overrides: Any) -> RuntimeConfig:
        """The switching options the agent was trained with (``agent.json``'s ``env``)."""
        env = dict(meta.get("env") or {})
        if env.get("observe_switch"):
            raise RuntimeParameterError(
                "the agent was trained with observe_switch=True, which "
                "the runtime does not provide; retrain it without"
            )
        keys = [name for name in SWITCH_RULE_FIELDS if name != "reference_length"]
        values: dict[str, Any] = {k: env[k] for k in keys if k in env}
        if env.get("reference_length"):
            values["reference_length"] = float(env["reference_length"])
        return cls(**{**values, **overrides})


# -------------------------------------------------------------------------------- operator side


@dataclass
class OperatorStep:
    """One slot of the operator side for every session (arrays of shape (sessions,))."""

    mode: np.ndarray  # this slot's mode
    send: np.ndarray  # a packet is sent this slot
    next_mode: np.ndarray  # the mode decided for the next slot
    intention: np.ndarray  # the intention switched on (-1 in teleoperation)
    beliefs: np.ndarray  # (sessions, K) L(t)
    commands: np.ndarray  # (sessions, C) the (validated, held) commands


class OperatorSide:
    """The operator's half of the runtime for ``n_sessions`` sessions stepping together."""

    def __init__(
        self,
        recogniser: Recogniser,
        policy: Policy,
        n_sessions: int,
        n_channels: int,
        n_classes: int,
        config: RuntimeConfig | None = None,
    ) -> None:
        if n_sessions < 1 or n_channels < 1 or n_classes < 2:
            raise RuntimeParameterError("need n_sessions >= 1, n_channels >= 1, n_classes >= 2")
        self.recogniser, self.policy = recogniser, policy
        self.n, self.n_channels, self.n_classes = int(n_sessions), int(n_channels), int(n_classes)
        self.config = config or RuntimeConfig()
        self.rules = self.config.rules
        self.events: list[RuntimeEvent] = []
        self.reset()

    def reset(self) -> None:
        self.slot = 0
        self.mode = np.full(self.n, TELE, dtype=np.int8)
        self.intention = np.full(self.n, -1, dtype=np.int64)
        self.beliefs = np.full((self.n, self.n_classes), 1.0 / self.n_classes, dtype=np.float32)
        self.last_command = np.zeros((self.n, self.n_channels), dtype=np.float32)
        self.fallbacks = np.zeros(self.n, dtype=np.int64)
        self.repeats_left = np.zeros(self.n, dtype=np.int64)
        self._forced = np.zeros(self.n, dtype=bool)
        self.recogniser.reset()

    def log(self, session: int, kind: str, message: str, slot: int | None = None) -> None:
        self.events.append(
            RuntimeEvent(int(session), self.slot if slot is None else slot, kind, message)
        )

    def force_tele(self, sessions: Any, kind: str, message: str) -> None:
        """Fail-safe from outside (a stall, a robot-side model error): teleoperation next slot."""
        for i in np.atleast_1d(np.asarray(sessions, dtype=np.int64)):
            self._forced[i] = True
            self.log(int(i), kind, message, slot=self.slot - 1)
        self.mode[self._forced] = TELE
        self.intention[self._forced] = -1
        self._forced[:] = False

    def step(self, commands: Any, active: np.ndarray | None = None) -> OperatorStep:
        """Process one slot; ``commands`` (sessions, C) or a sequence of per-session rows (None
        or anything malformed is a bad input). Never raises for bad inputs or model errors."""
        active = np.ones(self.n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        mode_now = self.mode.copy()
        k, valid = self._validated(commands, active)
        failsafe = active & ~valid
        beliefs, ok = self._recognise(k, active)
        failsafe |= active & ~ok
        self._detect_errors(beliefs, active & ok & valid & (mode_now == AUTO))
        deciding = bool(self.rules.is_decision(self.slot))
        actions = self._decide(beliefs, active & ok & valid & deciding)
        failsafe |= active & (actions < 0)
        self._apply(actions, beliefs, active & ~failsafe)
        self.mode[failsafe] = TELE
        self.intention[failsafe] = -1
        repeat = active & (mode_now == AUTO) & (self.mode == AUTO) & (self.repeats_left > 0)
        self.repeats_left[repeat] -= 1
        self.repeats_left[self.mode == TELE] = 0
        send = active & ((mode_now == TELE) | repeat) & valid
        step = OperatorStep(
            mode_now, send, self.mode.copy(), self.intention.copy(), beliefs.copy(), k.copy()
        )
        self.slot += 1
        return step

    def _validated(self, commands: Any, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        valid = np.zeros(self.n, dtype=bool)
        rows = self._rows(commands)
        for i in range(self.n):
            row, problem = rows[i], None
            if not active[i]:
                continue
            if row is None:
                problem = "missing command"
            else:
                try:
                    arr = np.asarray(row, dtype=np.float32)
                except (TypeError, ValueError):
                    arr, problem = None, f"command of type {type(row).__name__} is not numeric"
                if arr is not None and arr.shape != (self.n_channels,):
                    problem = f"command shape {arr.shape}, expected ({self.n_channels},)"
                elif arr is not None and not np.all(np.isfinite(arr)):
                    problem = "command holds NaN or infinite values"
            if problem is None:
                self.last_command[i] = arr
                valid[i] = True
            else:
                self.log(i, "bad_input", f"{problem}; holding the last command")
        return self.last_command.copy(), valid

    def _rows(self, commands: Any) -> list[Any]:
        if isinstance(commands, np.ndarray) and commands.ndim == 2 and commands.shape[0] == self.n:
            return list(commands)
        if isinstance(commands, Sequence) and len(commands) == self.n:
            return list(commands)
        return [commands if self.n == 1 else None] * self.n

    def _recognise(self, k: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        try:
            out = np.asarray(self.recogniser.update(k), dtype=np.float32)
            if out.shape != (self.n, self.n_classes):
                raise ValueError(
                    f"beliefs of shape {out.shape}, expected ({self.n}, {self.n_classes})"
                )
        except Exception as exc:  # any model failure must fall back, not crash
            for i in np.flatnonzero(active):
                self.log(int(i), "model_error", f"recogniser: {type(exc).__name__}: {exc}")
            return self.beliefs.copy(), np.zeros(self.n, dtype=bool)
        ok = np.all(np.isfinite(out), axis=1)
        for i in np.flatnonzero(active & ~ok):
            self.log(int(i), "model_error", "recogniser returned non-finite beliefs")
        self.beliefs[ok] = out[ok]
        return self.beliefs.copy(), ok

    def _detect_errors(self, beliefs: np.ndarray, auto: np.ndarray) -> None:
        if self.slot == 0 or not auto.any():
            return
        for i in np.flatnonzero(self.rules.detection_fires(beliefs, self.intention, auto)):
            moved = (
                f"belief moved from intention {int(self.intention[i])} to "
                f"{int(np.argmax(beliefs[i]))}"
            )
            if self.rules.replans:
                # this slot's packet tells the robot, and the repeats follow as after a switch
                self.log(int(i), "replan", f"{moved}; the robot re-plans")
                self.intention[i] = int(np.argmax(beliefs[i]))
                self.repeats_left[i] = self.config.switch_repeats + 1
                continue
            self.log(int(i), "detection_fallback", moved)
            self.mode[i] = TELE
            self.intention[i] = -1
            self.fallbacks[i] += 1

    def observation(self, beliefs: np.ndarray) -> np.ndarray:
        """S(t) for every session (``SwitchRules.observation``)."""
        return self.rules.observation(beliefs, self.slot + 1, self.mode, self.fallbacks)

    def _decide(self, beliefs: np.ndarray, asking: np.ndarray) -> np.ndarray:
        """Actions 0/1, -1 where the policy failed for that session."""
        actions = np.zeros(self.n, dtype=np.int64)
        if not asking.any():
            return actions
        try:
            out = np.asarray(self.policy(self.observation(beliefs))).reshape(-1)
            if out.shape != (self.n,) or not np.all(np.isin(out, (0, 1))):
                raise ValueError(f"actions {out!r} are not {self.n} values in {{0, 1}}")
        except Exception as exc:  # any model failure must fall back, not crash
            for i in np.flatnonzero(asking):
                self.log(int(i), "model_error", f"policy: {type(exc).__name__}: {exc}")
            actions[asking] = -1
            return actions
        actions[asking] = out[asking].astype(np.int64)
        return actions

    def _apply(self, actions: np.ndarray, beliefs: np.ndarray, allowed: np.ndarray) -> None:
        toggle = allowed & self.rules.toggles(actions, self.mode)
        on = toggle & (self.mode == TELE)
        off = toggle & (self.mode == AUTO)
        for i in np.flatnonzero(on):
            self.intention[i] = int(np.argmax(beliefs[i]))
            self.log(int(i), "switch", f"to autonomy on intention {int(self.intention[i])}")
        for i in np.flatnonzero(off):
            self.log(int(i), "switch_back", "policy returned to teleoperation")
        self.mode[on], self.mode[off] = AUTO, TELE
        self.intention[off] = -1
        self.repeats_left[on] = self.config.switch_repeats


# ---------------------------------------------------------------------------- robot side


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
            if self.config.on_detection == "replan":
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


# ------------------------------------------------------------------------------- control loop


@dataclass
class ControlResult:
    """What one session's control loop did.

    Operator slots (Z,): mode, sent, delivered (the packet reached the robot), beliefs (Z, K),
    intention; robot slots (S >= Z): q_targets (S, joints), robot_mode; executed_command (Z,)
    bool: the robot executed that slot's command; events: this session's ``RuntimeEvent``s.
    """

    mode: np.ndarray
    sent: np.ndarray
    delivered: np.ndarray
    beliefs: np.ndarray
    intention: np.ndarray
    q_targets: np.ndarray
    robot_mode: np.ndarray
    executed_command: np.ndarray
    events: list[RuntimeEvent] = field(default_factory=list)

    @property
    def slots(self) -> int:
        return int(self.mode.size)

    @property
    def packets_sent(self) -> int:
        return int(self.sent.sum())


@dataclass
class _Track:
    length: int
    robot: RobotSide
    channel: PacketChannel
    mode: list[int] = field(default_factory=list)
    sent: list[bool] = field(default_factory=list)
    beliefs: list[np.ndarray] = field(default_factory=list)
    intention: list[int] = field(default_factory=list)
    targets: list[np.ndarray] = field(default_factory=list)
    robot_mode: list[int] = field(default_factory=list)
    delivered_slots: list[int] = field(default_factory=list)
    done: bool = False


def run_control_loop(
    commands: Sequence[Any],
    channels: Sequence[PacketChannel],
    recogniser: Recogniser,
    policy: Policy,
    predictor: Predictor | None,
    channel_names: Sequence[str],
    n_classes: int,
    config: RuntimeConfig | None = None,
    *,
    q_start: Sequence[np.ndarray] | None = None,
    clock: Clock = time.perf_counter,
    slot_times: list[float] | None = None,
) -> list[ControlResult]:
    """Run sessions in lockstep, slot by slot, and return each session's ``ControlResult``.

    ``commands[i]`` is session i's commands: an array (C, Z_i) or a sequence of per-slot rows
    (a row may be None or malformed: a bad input). ``channels[i]`` its packet channel (fresh).
    ``recogniser`` streams len(commands) sessions. ``slot_times`` collects each slot's
    processing time (seconds on ``clock``).
    """
    config = config or RuntimeConfig()
    n = len(commands)
    if n == 0 or len(channels) != n:
        raise RuntimeParameterError(
            f"need one channel per session: {n} sessions, {len(channels)} channels"
        )
    names = tuple(channel_names)
    slot_rows = [_slot_rows(c, len(names)) for c in commands]
    q_rows = joint_rows(names, "q")
    if q_rows is None:
        raise RuntimeParameterError(f"the channels {list(names)} have no joint angles q1..")
    starts = q_start or [np.asarray(rows[0], dtype=float)[q_rows] for rows in slot_rows]
    operator = OperatorSide(recogniser, policy, n, len(names), n_classes, config)
    tail = config.max_tail_slots
    tracks = [
        _Track(
            len(rows),
            RobotSide(names, starts[i], config, 2 * len(rows) + (tail or 0) + 8),
            channels[i],
        )
        for i, rows in enumerate(slot_rows)
    ]
    horizon = max(t.length + (t.length if tail is None else tail) for t in tracks)
    for slot in range(horizon):
        if all(t.done for t in tracks):
            break
        started = clock()
        active = np.array([slot < t.length for t in tracks])
        if active.any():
            row = [slot_rows[i][slot] if active[i] else None for i in range(n)]
            step = operator.step(row, active)
            _record_operator(tracks, step, active, slot)
        _step_robots(tracks, operator, predictor, slot, config)
        elapsed = clock() - started
        if slot_times is not None:
            slot_times.append(elapsed)
        if elapsed > config.stall_budget and active.any():
            operator.force_tele(
                np.flatnonzero(active),
                "stall",
                f"slot took {elapsed * 1e3:.2f} ms > budget {config.stall_budget * 1e3:.2f} ms",
            )
    return [_result(i, t, operator.events, n_classes) for i, t in enumerate(tracks)]


def _slot_rows(commands: Any, n_channels: int) -> list[Any]:
    if isinstance(commands, np.ndarray):
        if commands.ndim != 2 or commands.shape[0] != n_channels or commands.shape[1] < 1:
            raise RuntimeParameterError(
                f"commands must be (channels={n_channels}, slots), got {commands.shape}"
            )
        return list(commands.T)
    rows = list(commands)
    if not rows or rows[0] is None:
        raise RuntimeParameterError(
            "a session needs at least one slot and a valid first command "
            "(the robot's start posture)"
        )
    return rows


def _record_operator(
    tracks: list[_Track], step: OperatorStep, active: np.ndarray, slot: int
) -> None:
    for i in np.flatnonzero(active):
        track = tracks[i]
        track.mode.append(int(step.mode[i]))
        track.sent.append(bool(step.send[i]))
        track.beliefs.append(step.beliefs[i])
        track.intention.append(int(step.intention[i]))
        if step.send[i]:
            packet = Packet(
                slot,
                step.commands[i].astype(np.float64),
                int(step.next_mode[i]),
                int(step.intention[i]),
            )
            track.channel.transmit(slot, packet)


def _step_robots(
    tracks: list[_Track],
    operator: OperatorSide,
    predictor: Predictor | None,
    slot: int,
    config: RuntimeConfig,
) -> None:
    live = [i for i, t in enumerate(tracks) if not t.done]
    for i in live:
        delivered = [p for p, _ in tracks[i].channel.deliver(slot)]
        tracks[i].delivered_slots.extend(p.slot for p in delivered)
        tracks[i].robot.receive(delivered)
    requests = {i: r for i in live if (r := tracks[i].robot.prediction_request()) is not None}
    if requests:
        _plan(tracks, operator, predictor, requests, slot)
    for i in live:
        track = tracks[i]
        track.targets.append(track.robot.target())
        track.robot_mode.append(track.robot.mode)
        in_flight = slot < track.length - 1 + track.channel.config.max_delay_slots
        cap = track.length + (
            track.length if config.max_tail_slots is None else config.max_tail_slots
        )
        track.done = (not in_flight and track.robot.plan_remaining <= 0) or len(
            track.targets
        ) >= cap


def _plan(
    tracks: list[_Track],
    operator: OperatorSide,
    predictor: Predictor | None,
    requests: dict[int, tuple[np.ndarray, int]],
    slot: int,
) -> None:
    """One batched prediction for every robot that received a switch command this slot."""
    order = list(requests)
    try:
        if predictor is None:
            raise RuntimeParameterError("no trajectory predictor was given")
        short = [i for i in order if requests[i][0].shape[1] < 2]
        if short:
            raise RuntimeParameterError("a switch after fewer than 2 slots leaves no prefix")
        remainders = predictor.predict_many(
            [requests[i][0] for i in order], [requests[i][1] for i in order]
        )
        predicted_q = [
            _joint_plan(r, predictor, tracks[i].robot)
            for i, r in zip(order, remainders, strict=True)
        ]
    except Exception as exc:  # any model failure must fall back, not crash
        for i in order:
            tracks[i].robot.abandon_plan()
            if slot < tracks[i].length:
                operator.force_tele(
                    i, "prediction_error", f"predictor: {type(exc).__name__}: {exc}"
                )
        return
    for i, q in zip(order, predicted_q, strict=True):
        tracks[i].robot.start_plan(q)


def _joint_plan(remainder: np.ndarray, predictor: Predictor, robot: RobotSide) -> np.ndarray:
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


def _result(i: int, track: _Track, events: list[RuntimeEvent], n_classes: int) -> ControlResult:
    delivered = np.zeros(track.length, dtype=bool)
    slots = [s for s in track.delivered_slots if s < track.length]
    delivered[slots] = True
    executed = np.zeros(track.length, dtype=bool)
    executed[[s for s in track.robot.used if s < track.length]] = True
    return ControlResult(
        mode=np.asarray(track.mode, dtype=np.int8),
        sent=np.asarray(track.sent, dtype=bool),
        delivered=delivered,
        beliefs=np.asarray(track.beliefs, dtype=np.float32).reshape(-1, n_classes),
        intention=np.asarray(track.intention, dtype=np.int64),
        q_targets=np.asarray(track.targets),
        robot_mode=np.asarray(track.robot_mode, np.int8),
        executed_command=executed,
        events=[e for e in events if e.session == i],
    )
