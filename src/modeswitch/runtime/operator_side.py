"""The operator's half of the runtime (``OperatorSide``, batched over sessions).

Every slot it takes the operator's command k_t, updates the streaming recogniser (L(t)),
applies error detection in autonomous mode, asks the policy for [L(t), T(t), M(t)] and sends a
packet in teleoperation mode (and in the first ``switch_repeats`` autonomous slots, the switch
command again). See ``runtime.pipeline`` for the whole loop.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from modeswitch.runtime.config import (
    Packet,
    Policy,
    Recogniser,
    RuntimeConfig,
    RuntimeEvent,
    RuntimeParameterError,
)
from modeswitch.switching.rules import AUTO, TELE


@dataclass
class OperatorStep:
    """One slot of the operator side for every session (arrays of shape (sessions,))."""

    mode: np.ndarray  # this slot's mode
    send: np.ndarray  # a packet is sent this slot
    next_mode: np.ndarray  # the mode decided for the next slot
    intention: np.ndarray  # the intention switched on (-1 in teleoperation)
    beliefs: np.ndarray  # (sessions, K) L(t)
    commands: np.ndarray  # (sessions, C) the (validated, held) commands

    def packet(self, session: int, slot: int) -> Packet:
        """The packet session ``session`` sends in ``slot`` (when ``send[session]``)."""
        return Packet(
            slot,
            self.commands[session].astype(np.float64),
            int(self.next_mode[session]),
            int(self.intention[session]),
        )


@dataclass(kw_only=True)
class OperatorTrace:
    """One session's operator side slot by slot: mode, packet sent, beliefs L(t), intention."""

    mode: list[int] = field(default_factory=list)
    sent: list[bool] = field(default_factory=list)
    beliefs: list[np.ndarray] = field(default_factory=list)
    intention: list[int] = field(default_factory=list)

    def append(self, step: OperatorStep, session: int) -> None:
        """Record session ``session``'s part of one slot's ``OperatorStep``."""
        self.mode.append(int(step.mode[session]))
        self.sent.append(bool(step.send[session]))
        self.beliefs.append(step.beliefs[session])
        self.intention.append(int(step.intention[session]))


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


def slot_rows(commands: Any, n_channels: int) -> list[Any]:
    """One session's commands as per-slot rows: an array (channels, Z) or a row sequence whose
    first row is valid (it gives the robot's start posture)."""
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
