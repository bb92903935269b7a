"""Operators for simulated sessions: replay of recorded episodes and an operator-skill model.

``EpisodeOperator`` replays one episode's commands k_t slot by slot. ``OperatorSkill`` emulates
the paper's operator coefficient rho: each episode is, independently with probability 1 - rho, a
failed operation in which the operator's hand *slips* from a random error slot onwards: the pen
tip drifts, along a minimum-jerk profile over ``slip_slots`` slots, by ``slip_fraction`` of the
letter's size in a random direction of the writing plane, and stays displaced for the rest of the
task (a wrong stroke). The displacement is mapped to the joints through the episode's own
linearised kinematics (a least-squares Jacobian from its joint angles to its pen path), and the
joint velocity and acceleration channels get the slip's exact first and second derivatives, so
k_t stays physically consistent. The failure flag is authoritative: a session counts a task as
failed by the operator when ``error_reaches_robot`` says the robot followed the operator at or
after the error slot (autonomous mode from before the error shields the robot). See
docs/runtime.md.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from modeswitch.data import Episode, joint_rows
from modeswitch.errors import ModeswitchError

JOINTS = 7
PLANE_AXES = (0, 1)
# Singular values of the joint motion below this fraction of the largest are treated as 0 when
# the Jacobian is fitted: directions the episode barely moves along say nothing about kinematics
# (with 1e-3 the executed slip missed its target by up to 100 %, with 0.05 by 3-7 %: docs).
JACOBIAN_RCOND = 0.05


class OperatorParameterError(ModeswitchError, ValueError):
    """An operator-model parameter or episode that does not fit (a ``ValueError`` too)."""


@dataclass(frozen=True)
class OperatorErrors:
    """Per-episode draws of the skill model, arrays of shape (episodes,).

    failed: the operator makes a task-failing error; error_slot: the slot the slip starts (-1
    where not failed); direction_rad: the slip's direction in the writing plane.
    """

    failed: np.ndarray
    error_slot: np.ndarray
    direction_rad: np.ndarray

    def __len__(self) -> int:
        return int(self.failed.size)

    def __getitem__(self, index: int) -> OperatorError:
        return OperatorError(
            bool(self.failed[index]), int(self.error_slot[index]), float(self.direction_rad[index])
        )


@dataclass(frozen=True)
class OperatorError:
    """One episode's draw: see ``OperatorErrors``."""

    failed: bool
    error_slot: int
    direction_rad: float = 0.0


NO_ERROR = OperatorError(False, -1, 0.0)


@dataclass(frozen=True)
class OperatorSkill:
    """Operator coefficient rho as occasional slips; see the module docstring.

    rho:            probability that an episode is operated without a task-failing error.
    slip_fraction:  the slip's size as a fraction of the letter's size (the larger side of the
                    bounding box of the pen-down path in the writing plane), well above the
                    completion tolerance (10 % of the letter's size by default).
    slip_slots:     slots over which the slip builds up (minimum-jerk), then it persists.
    window:         the error slot is uniform over this part (fractions) of the episode's
                    writing span (``writing_span``: first pen-down slot to ``slip_slots``
                    before the last, where a slip changes the letter).
    joint_slip_rad: the slip's size in joint space (along the episode's main joint motion) for
                    episodes recorded without a pen path.
    """

    rho: float = 0.85
    slip_fraction: float = 0.3
    slip_slots: int = 20
    window: tuple[float, float] = (0.0, 1.0)
    joint_slip_rad: float = 0.05

    def __post_init__(self) -> None:
        if not 0.0 <= self.rho <= 1.0:
            raise OperatorParameterError(f"OperatorSkill.rho must lie in [0, 1], got {self.rho!r}")
        for name in ("slip_fraction", "joint_slip_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise OperatorParameterError(f"OperatorSkill.{name} must be > 0, got {value!r}")
        if (
            isinstance(self.slip_slots, bool)
            or not isinstance(self.slip_slots, int)
            or (self.slip_slots < 1)
        ):
            raise OperatorParameterError(
                f"OperatorSkill.slip_slots must be an integer >= 1, got {self.slip_slots!r}"
            )
        low, high = self.window
        if not 0.0 <= low < high <= 1.0:
            raise OperatorParameterError(
                f"OperatorSkill.window must satisfy 0 <= start < end <= 1, got {self.window!r}"
            )

    def writing_span(self, episode: Episode) -> tuple[int, int]:
        """Slots [start, end) where a slip can fail the task: from the first pen-down slot to
        ``slip_slots`` before the last one (the whole episode when there is no pen state)."""
        pen = episode.pen_down
        down = np.flatnonzero(pen) if pen is not None else np.zeros(0, dtype=np.int64)
        if down.size == 0:
            return 0, episode.length
        start = int(down[0])
        return start, max(start + 1, int(down[-1]) + 1 - self.slip_slots)

    def draw(self, episodes: Sequence[Episode], rng: np.random.Generator) -> OperatorErrors:
        """Independent draws for these episodes (see ``draw_spans``)."""
        spans = np.array([self.writing_span(e) for e in episodes], dtype=np.int64).reshape(-1, 2)
        return self.draw_spans(spans[:, 0], spans[:, 1], rng)

    def draw_spans(
        self, start: ArrayLike, end: ArrayLike, rng: np.random.Generator
    ) -> OperatorErrors:
        """Draws with the error slot uniform over [start + w0 (end - start), start + w1 (end -
        start)) per episode, w = ``window``. Three uniforms per episode always, so the same rng
        gives the same operators whatever the outcomes."""
        start = np.asarray(start, dtype=np.int64).reshape(-1)
        end = np.asarray(end, dtype=np.int64).reshape(-1)
        if start.shape != end.shape or np.any(start < 0) or np.any(end <= start):
            raise OperatorParameterError(
                "error spans need 0 <= start < end for every episode, with as many starts as ends"
            )
        u = rng.random((start.size, 3))
        failed = u[:, 0] >= self.rho
        width = end - start
        low = start + np.floor(self.window[0] * width).astype(np.int64)
        high = np.maximum(low + 1, start + np.ceil(self.window[1] * width).astype(np.int64))
        slot = np.minimum(low + np.floor(u[:, 1] * (high - low)).astype(np.int64), end - 1)
        return OperatorErrors(failed, np.where(failed, slot, -1), 2.0 * np.pi * u[:, 2])

    def operator(
        self, episode: Episode, channels: Sequence[str], rng: np.random.Generator
    ) -> EpisodeOperator:
        """An operator replaying ``episode`` with one draw of this skill model."""
        return EpisodeOperator(episode, channels, self.draw([episode], rng)[0], self)


@dataclass(frozen=True)
class OperatorSlot:
    """What the operator produces in one slot: the command k_t and the intended pen state."""

    slot: int
    k: np.ndarray
    ee: np.ndarray | None
    pen_down: bool | None


class EpisodeOperator:
    """Replays an episode's commands one slot at a time, with an optional operator error.

    ``commands`` (channels, T) are what the operator sends (the episode's own k with no error,
    the slipped k after ``error_slot`` with one); ``ee`` is the pen path those commands aim at
    (the recorded path plus the slip) and ``true_ee`` the recorded one, for success checks.
    """

    def __init__(
        self,
        episode: Episode,
        channels: Sequence[str],
        error: OperatorError = NO_ERROR,
        skill: OperatorSkill | None = None,
    ) -> None:
        self.episode = episode
        self.channels = tuple(channels)
        if len(self.channels) != episode.k.shape[0]:
            raise OperatorParameterError(
                f"channels has {len(self.channels)} names but the episode's k has "
                f"{episode.k.shape[0]} channels"
            )
        if error.failed and not 0 <= error.error_slot < episode.length:
            raise OperatorParameterError(
                f"error_slot {error.error_slot} is outside the episode's 0..{episode.length - 1}"
            )
        self.error = error
        self.skill = skill or OperatorSkill()
        if error.failed:
            self.commands, self.ee = slip(episode, self.channels, error, self.skill)
        else:
            self.commands, self.ee = episode.k, episode.ee

    @property
    def failed(self) -> bool:
        return self.error.failed

    @property
    def error_slot(self) -> int:
        """The first slot whose command carries the error; -1 when the operator does not fail."""
        return self.error.error_slot if self.error.failed else -1

    @property
    def true_ee(self) -> np.ndarray | None:
        return self.episode.ee

    @property
    def pen_down(self) -> np.ndarray | None:
        return self.episode.pen_down

    def __len__(self) -> int:
        return self.episode.length

    def command(self, slot: int) -> np.ndarray:
        """k_t of ``slot``, shape (channels,)."""
        if not 0 <= slot < self.episode.length:
            raise OperatorParameterError(
                f"slot {slot} is outside the episode's 0..{self.episode.length - 1}"
            )
        return self.commands[:, slot]

    def __iter__(self) -> Iterator[OperatorSlot]:
        pen = self.episode.pen_down
        for t in range(self.episode.length):
            yield OperatorSlot(
                t,
                self.commands[:, t],
                None if self.ee is None else self.ee[:, t],
                None if pen is None else bool(pen[t]),
            )

    def error_reaches_robot(self, teleoperated: ArrayLike) -> bool:
        """Did the robot follow the operator in any slot at or after the error slot?

        ``teleoperated`` (T,) bool: the slots in which the robot executed the operator's
        commands (teleoperation mode). False whenever the operator did not fail.
        """
        mask = np.asarray(teleoperated, dtype=bool)
        if mask.shape != (self.episode.length,):
            raise OperatorParameterError(
                f"teleoperated must have shape ({self.episode.length},), got {mask.shape}"
            )
        return bool(self.failed and mask[self.error_slot :].any())


def errors_reach_robot(errors: OperatorErrors, teleoperated: ArrayLike) -> np.ndarray:
    """Vectorised ``error_reaches_robot``: ``teleoperated`` (episodes, T) bool, padded with
    False after each episode's end; returns (episodes,) bool."""
    mask = np.asarray(teleoperated, dtype=bool)
    if mask.ndim != 2 or mask.shape[0] != len(errors):
        raise OperatorParameterError(
            f"teleoperated must have shape ({len(errors)}, slots), got {mask.shape}"
        )
    if np.any(errors.error_slot >= mask.shape[1]):
        raise OperatorParameterError("an error slot lies beyond the teleoperated mask's slots")
    any_from = np.flip(np.logical_or.accumulate(np.flip(mask, axis=1), axis=1), axis=1)
    slot = np.maximum(errors.error_slot, 0)
    return errors.failed & any_from[np.arange(mask.shape[0]), slot]


def min_jerk(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """s(u) = 10u^3 - 15u^4 + 6u^5 on [0, 1] (0 before, 1 after) and its first two
    derivatives with respect to u."""
    u = np.clip(u, 0.0, 1.0)
    inside = (u > 0.0) & (u < 1.0)
    s = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    ds = np.where(inside, 30.0 * u**2 * (1.0 - u) ** 2, 0.0)
    dds = np.where(inside, 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u), 0.0)
    return s, ds, dds


def letter_size(ee: np.ndarray, pen_down: np.ndarray | None) -> float:
    """The larger side of the pen-down path's bounding box in the writing plane, metres."""
    points = ee[list(PLANE_AXES)]
    if pen_down is not None and np.any(pen_down):
        points = points[:, np.asarray(pen_down, dtype=bool)]
    return float(np.max(np.ptp(points, axis=1)))


def episode_jacobian(q: np.ndarray, ee: np.ndarray) -> np.ndarray:
    """Least-squares (3, 7) map from joint-angle deviations to pen-tip deviations over an
    episode: its own linearised forward kinematics around the mean posture."""
    dq = q - q.mean(axis=1, keepdims=True)
    de = ee - ee.mean(axis=1, keepdims=True)
    return de @ np.linalg.pinv(dq, rcond=JACOBIAN_RCOND)


def slip(
    episode: Episode, channels: tuple[str, ...], error: OperatorError, skill: OperatorSkill
) -> tuple[np.ndarray, np.ndarray | None]:
    """The slipped commands (channels, T) and intended pen path (3, T) (module docstring)."""
    q_rows = joint_rows(channels, "q", JOINTS)
    if q_rows is None:
        raise OperatorParameterError(
            f"the operator-skill model perturbs the joint angles q1..q7, but the channels are "
            f"{list(channels)}"
        )
    dt = episode.slot_period_s
    ramp_s = skill.slip_slots * dt
    u = (np.arange(episode.length) - error.error_slot) / skill.slip_slots
    s, ds, dds = min_jerk(u)
    q = episode.k[q_rows]
    if episode.ee is not None:
        step_ee = (
            skill.slip_fraction
            * letter_size(episode.ee, episode.pen_down)
            * np.array([math.cos(error.direction_rad), math.sin(error.direction_rad), 0.0])
        )
        step_q = np.linalg.pinv(episode_jacobian(q, episode.ee)) @ step_ee
        ee = episode.ee + step_ee[:, None] * s[None, :]
    else:
        step_q = (
            skill.joint_slip_rad
            * _main_joint_direction(q)
            * math.copysign(1.0, math.cos(error.direction_rad))
        )
        ee = None
    k = episode.k.copy()
    k[q_rows] += step_q[:, None] * s[None, :]
    for prefix, profile in (("v", ds / ramp_s), ("a", dds / ramp_s**2)):
        rows = joint_rows(channels, prefix, JOINTS)
        if rows is not None:
            k[rows] += step_q[:, None] * profile[None, :]
    return k, ee


def _main_joint_direction(q: np.ndarray) -> np.ndarray:
    dq = q - q.mean(axis=1, keepdims=True)
    direction = np.linalg.svd(dq, full_matrices=False)[0][:, 0]
    return direction if np.any(direction) else np.eye(JOINTS)[0]
