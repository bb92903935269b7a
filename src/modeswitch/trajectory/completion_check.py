"""Closed-loop completion: the success check of an executed completion, and its judges.

The robot executes the predicted remainder from the state where the switch happened; an injected
``Executor`` (the PyBullet testbed, or a fake in tests) returns the executed pen path. The
completion succeeds when all of these hold (docs/trajectory.md):

1. Shape: the executed pen-down path and the true remaining pen-down path, projected on the
   writing plane, are within ``relative_deviation`` of the letter's size of each other in the
   symmetric Hausdorff distance (every executed point near the true path and vice versa). The
   letter's size is the larger side of the bounding box of the whole true pen-down path.
   The executed points are those where the executed pen is in contact, so a line dragged
   between strokes counts against the shape.
2. Contact: where the true letter has the pen down, the executed pen is in contact for at least
   ``min_contact_fraction`` of those slots (optionally, where it is up, in contact for at most
   ``max_spurious_contact_fraction``; off by default, see above).
3. Recognition: an injected classifier, given the whole pen path (observed then executed),
   returns the intended label.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from modeswitch.data import Dataset, Episode
from modeswitch.errors import ModeswitchError


@dataclass(frozen=True)
class Execution:
    """What the robot did: pen-tip path (3, H) in metres; pen contact per slot (H,) or None."""

    ee: np.ndarray
    pen_contact: np.ndarray | None = None

    @classmethod
    def from_recording(cls, record: Any, contact_threshold_n: float) -> Execution:
        """A testbed ``Recording``'s pen tip (T, 3) as the path; contact is a pen-paper normal
        force above ``contact_threshold_n``."""
        return cls(
            ee=np.asarray(record.tip).T,
            pen_contact=np.asarray(record.contact_force) > contact_threshold_n,
        )


# executor(episode, switch_slot, predicted remainder (len(channels), H), channels) -> Execution
Executor = Callable[[Episode, int, np.ndarray, tuple[str, ...]], Execution]
# classifier(whole pen path (3, T)) -> label
PathClassifier = Callable[[np.ndarray], str]


@dataclass(frozen=True)
class CompletionTolerance:
    relative_deviation: float = 0.10  # of the letter's size
    min_contact_fraction: float = 0.90
    # Off by default: a pen dragged where it should be lifted draws points that the shape check
    # already measures against the true pen-down path; only a harmless drag near it passes.
    max_spurious_contact_fraction: float = 1.0
    plane_axes: tuple[int, int] = (0, 1)  # the writing plane: x, y of the table

    def __post_init__(self) -> None:
        if not 0 < self.relative_deviation < 1:
            raise ModeswitchError(
                f"relative_deviation must be in (0, 1), got {self.relative_deviation}"
            )
        for name in ("min_contact_fraction", "max_spurious_contact_fraction"):
            if not 0 <= getattr(self, name) <= 1:
                raise ModeswitchError(f"{name} must be in [0, 1], got {getattr(self, name)}")


@dataclass
class CompletionCheck:
    success: bool
    max_deviation_m: float
    letter_size_m: float
    tolerance_m: float
    contact_fraction: float | None
    spurious_contact_fraction: float | None
    recognised: str | None
    reasons: list[str] = field(default_factory=list)


def _planar(path: np.ndarray, axes: tuple[int, int], mask: np.ndarray | None) -> np.ndarray:
    points = np.asarray(path, dtype=np.float64)[list(axes)].T
    if mask is not None and np.any(mask):
        points = points[mask]
    return points


def hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Hausdorff distance between two point sets (N, 2) and (M, 2)."""
    return float(max(cKDTree(b).query(a)[0].max(), cKDTree(a).query(b)[0].max()))


def _contact(
    true_pen: np.ndarray | None, executed: np.ndarray | None
) -> tuple[float | None, float | None]:
    if true_pen is None or executed is None:
        return None, None
    down, up = true_pen, ~true_pen
    needed = float(np.mean(executed[down])) if np.any(down) else 1.0
    spurious = float(np.mean(executed[up])) if np.any(up) else 0.0
    return needed, spurious


def check_completion(
    observed_ee: np.ndarray,
    execution: Execution,
    true_ee: np.ndarray,
    label: str,
    true_pen_down: np.ndarray | None = None,
    classifier: PathClassifier | None = None,
    tolerance: CompletionTolerance | None = None,
) -> CompletionCheck:
    """Is the letter finished by ``execution`` still the intended letter? (module docstring)

    observed_ee (3, t') and true_ee (3, T) are the operator's pen path; the execution covers
    slots t'..T-1 (any length: a late or early finish is judged by shape, not timing).
    """
    tol = tolerance or CompletionTolerance()
    switch = observed_ee.shape[1]
    pen = None if true_pen_down is None else np.asarray(true_pen_down, dtype=bool)
    whole = _planar(true_ee, tol.plane_axes, pen)
    size = float(np.max(np.ptp(whole, axis=0)))
    allowed = tol.relative_deviation * size
    remaining_pen = None if pen is None else pen[switch:]
    truth = _planar(true_ee[:, switch:], tol.plane_axes, remaining_pen)
    contact = execution.pen_contact
    done = _planar(
        execution.ee, tol.plane_axes, None if contact is None else np.asarray(contact, dtype=bool)
    )
    deviation = hausdorff(done, truth)
    needed, spurious = _contact(remaining_pen, _aligned_contact(contact, remaining_pen))
    reasons = []
    if deviation > allowed:
        reasons.append(f"path deviates {deviation * 1000:.1f} mm > {allowed * 1000:.1f} mm")
    if needed is not None and needed < tol.min_contact_fraction:
        reasons.append(f"pen in contact for {needed:.0%} of the pen-down slots")
    if spurious is not None and spurious > tol.max_spurious_contact_fraction:
        reasons.append(f"pen in contact for {spurious:.0%} of the pen-up slots")
    recognised = None
    if classifier is not None:
        recognised = classifier(np.concatenate([observed_ee, execution.ee], axis=1))
        if recognised != label:
            reasons.append(f"recognised as {recognised!r}, intended {label!r}")
    return CompletionCheck(
        not reasons, deviation, size, allowed, needed, spurious, recognised, reasons
    )


def _aligned_contact(contact: np.ndarray | None, reference: np.ndarray | None) -> np.ndarray | None:
    """Executed contact resampled to the true remainder's slots (the execution may differ in
    length when the horizon was estimated)."""
    if contact is None or reference is None:
        return None
    contact = np.asarray(contact, dtype=bool)
    idx = np.linspace(0, len(contact) - 1, len(reference)).round().astype(int)
    return contact[idx]


# judge(episode, switch slot, execution) -> a check with ``success`` and ``reasons``
Judge = Callable[[Episode, int, Execution], Any]


def strict_judge(
    classifier: PathClassifier | None = None, tolerance: CompletionTolerance | None = None
) -> Judge:
    """The ``strict`` criterion: the execution reproduces the operator's own remainder."""

    def judge(episode: Episode, switch: int, execution: Execution) -> CompletionCheck:
        return check_completion(
            episode.ee[:, :switch],
            execution,
            episode.ee,
            episode.label,
            episode.pen_down,
            classifier,
            tolerance,
        )

    return judge


def task_judge(letters: Any) -> Judge:
    """The ``task`` criterion: the finished letter (the operator's ink up to the switch, then
    the executed ink) is a legible instance of the episode's letter (a fitted
    ``criteria.LetterJudge``)."""
    from modeswitch.trajectory.ink import Ink

    def judge(episode: Episode, switch: int, execution: Execution) -> Any:
        pen = None if episode.pen_down is None else episode.pen_down[:switch]
        ink = Ink.from_path(episode.ee[:, :switch], pen).then(
            Ink.from_path(execution.ee, execution.pen_contact)
        )
        return letters.judge(ink, episode.label, handover=switch)

    return judge


def nearest_template_classifier(
    dataset: Dataset, points: int = 64, plane_axes: tuple[int, int] = (0, 1)
) -> PathClassifier:
    """A path classifier for the recognition check: the class whose mean pen path (resampled to
    ``points`` on normalised time, start and size removed) is nearest in the writing plane."""
    if not dataset.has_ee:
        raise ModeswitchError("a path classifier needs a data set with end-effector paths")
    shape = _PathShape(points, plane_axes)
    means = {
        c: np.mean([shape(e.ee) for e in dataset if e.label == c], axis=0)
        for c in dataset.classes
        if any(e.label == c for e in dataset)
    }
    return _NearestTemplate(shape, means)


@dataclass(frozen=True)
class _PathShape:
    """A pen path resampled to ``points`` on normalised time, its start and size removed."""

    points: int
    plane_axes: tuple[int, int]

    def __call__(self, path: np.ndarray) -> np.ndarray:
        grid = np.linspace(0, path.shape[1] - 1, self.points)
        xy = np.stack([np.interp(grid, np.arange(path.shape[1]), path[a]) for a in self.plane_axes])
        xy = xy - xy[:, :1]
        return xy / max(float(np.max(np.ptp(xy, axis=1))), 1e-9)


@dataclass(frozen=True)
class _NearestTemplate:
    """``nearest_template_classifier``'s classifier (an object, so that it pickles to worker
    processes)."""

    shape: _PathShape
    means: dict[str, np.ndarray]

    def __call__(self, path: np.ndarray) -> str:
        s = self.shape(np.asarray(path, dtype=np.float64))
        return min(self.means, key=lambda c: float(np.sum((self.means[c] - s) ** 2)))
