"""The ``task`` success criterion: is the finished letter a legible instance of the intended one?

``strict`` (``execution.check_completion``) asks whether the robot reproduced the operator's own
future hand motion. ``task`` asks what a reader of the page would: the finished letter (the
operator's ink, then the robot's) is judged by a ``LetterJudge`` fitted on complete human
letters of the training episodes only:

1. Named: a k-nearest-neighbour vote over the training letters' shapes (``ink.letter_shape``)
   names the intended letter. This classifier sees complete pen paths; it is not the intention
   recogniser.
2. Human range: the mean shape distance to the ``shape_neighbours`` nearest training letters of
   the intended class is at most that class's threshold, the ``percentile`` of the same
   statistic over the training letters themselves (each left out of its own neighbours).
3. In its place: the ink's box on the page (left, bottom, right and top edges) lies inside the
   region that holds ``placement_level`` of the class's training letters' boxes, under a
   Gaussian fitted to them (Mahalanobis distance against the chi-square quantile with 4 degrees
   of freedom). A slip that carries the rest of the letter away stretches the letter past its
   line: its box moves by the whole slip where its centroid moves by part of it. Set
   ``placement_level`` to None for recordings whose letters lie anywhere on the page.
4. No slip: part of the letter is not shifted against its nearest genuine letters. The
   statistic is how much of the mean squared point-wise residual against each of the
   ``shape_neighbours`` nearest training letters of the class one change point explains (a
   constant offset of the points after it against those before it); the smallest over the
   neighbours must be at most the ``slip_percentile`` of the same statistic over the training
   letters (left out, all classes pooled). ``slip_percentile`` None switches it off.
5. Continuous at the hand-over: the robot's first pen position is within ``max_gap_fraction``
   of the letter's size of the operator's last one, and no step of the robot's path jumps by
   more than that.
6. Pen in contact where it writes: ink is where the pen touched the paper (the executed pen-paper
   force), so a floating pen leaves a letter without its strokes and a dragged one adds a line;
   both fail 1 to 4.

``calibration_table`` reports how the judge treats held-out genuine letters, letters carrying an
operator slip and letters finished as another class. See docs/trajectory.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from modeswitch.errors import ModeswitchError
from modeswitch.trajectory.ink import Ink, letter_shape, shape_distance

MIN_PLACEMENT_LETTERS = 5


@dataclass(frozen=True)
class TaskCriterion:
    """Settings of the ``task`` criterion (module docstring)."""

    points: int = 64
    vote_neighbours: int = 5
    shape_neighbours: int = 3
    percentile: float = 99.0
    placement_level: float | None = 0.999
    slip_percentile: float | None = 99.0
    max_gap_fraction: float = 0.1
    smoothing_slots: float = 2.0

    def __post_init__(self) -> None:
        if self.points < 8 or self.vote_neighbours < 1 or self.shape_neighbours < 1:
            raise ModeswitchError("TaskCriterion needs points >= 8 and neighbours >= 1")
        if not 50.0 <= self.percentile <= 100.0:
            raise ModeswitchError(
                f"TaskCriterion.percentile must be in [50, 100], got {self.percentile}"
            )
        if self.slip_percentile is not None and not 50.0 <= self.slip_percentile <= 100.0:
            raise ModeswitchError(
                f"TaskCriterion.slip_percentile must be in [50, 100] or None, "
                f"got {self.slip_percentile}"
            )
        if self.placement_level is not None and not 0.5 <= self.placement_level < 1.0:
            raise ModeswitchError(
                f"TaskCriterion.placement_level must be in [0.5, 1) or None, "
                f"got {self.placement_level}"
            )
        if not 0.0 < self.max_gap_fraction < 1.0:
            raise ModeswitchError(
                f"TaskCriterion.max_gap_fraction must be in (0, 1), got {self.max_gap_fraction}"
            )


@dataclass
class TaskCheck:
    """The verdict of the ``task`` criterion on one finished letter."""

    success: bool
    recognised: str | None
    shape_distance: float
    threshold: float
    gap_m: float
    displacement_m: float
    reasons: list[str] = field(default_factory=list)


class LetterJudge:
    """The ``task`` criterion, fitted on complete genuine letters (module docstring)."""

    def __init__(self, criterion: TaskCriterion | None = None) -> None:
        self.criterion = criterion or TaskCriterion()

    def shape(self, ink: Ink) -> np.ndarray | None:
        c = self.criterion
        return letter_shape(ink, c.points, c.smoothing_slots)

    def fit(self, inks: Sequence[Ink], labels: Sequence[str]) -> LetterJudge:
        shapes, kept, boxes = [], [], []
        for ink, label in zip(inks, labels, strict=True):
            s = self.shape(ink)
            if s is not None:
                shapes.append(s)
                kept.append(str(label))
                boxes.append(letter_box(ink))
        if not shapes:
            raise ModeswitchError(
                "the task criterion needs genuine letters with ink to fit on; got none"
            )
        self.labels_ = np.asarray(kept)
        self.classes_ = tuple(sorted(set(kept)))
        need = 2  # one left out, one to compare with; fewer neighbours than asked when few
        for name in self.classes_:
            if np.sum(self.labels_ == name) < need:
                raise ModeswitchError(
                    f"the task criterion needs at least {need} genuine letters "
                    f"of class {name!r}, got {int(np.sum(self.labels_ == name))}"
                )
        self.shapes_ = np.stack(shapes)
        # one letter of each class is left out of its own neighbours: at most n - 1 of them
        self.neighbours_ = {
            name: min(self.criterion.shape_neighbours, int(np.sum(self.labels_ == name)) - 1)
            for name in self.classes_
        }
        self.thresholds_ = {
            name: float(np.percentile(self._left_out_distances(name), self.criterion.percentile))
            for name in self.classes_
        }
        self._fit_placement(np.asarray(boxes))
        level = self.criterion.slip_percentile
        self.slip_threshold_ = (
            float("inf")
            if level is None
            else float(np.percentile(self._left_out_slip_scores(), level))
        )
        return self

    def _fit_placement(self, boxes: np.ndarray) -> None:
        self.boxes_ = {name: boxes[self.labels_ == name].mean(axis=0) for name in self.classes_}
        # fewer letters than this cannot estimate the boxes' spread: the place is then not judged
        self.precisions_ = {
            name: (
                np.linalg.pinv(np.cov(boxes[self.labels_ == name].T))
                if np.sum(self.labels_ == name) >= MIN_PLACEMENT_LETTERS
                else np.zeros((4, 4))
            )
            for name in self.classes_
        }
        level = self.criterion.placement_level
        self.placement_limit_ = float("inf") if level is None else float(chi2.ppf(level, 4))

    def placement(self, ink: Ink, label: str) -> float:
        """Squared Mahalanobis distance of the ink's box from where ``label`` is written."""
        offset = letter_box(ink) - self.boxes_[label]
        return float(offset @ self.precisions_[label] @ offset)

    def _left_out_distances(self, name: str) -> np.ndarray:
        members = self.shapes_[self.labels_ == name]
        k = self.neighbours_[name]
        out = np.empty(len(members))
        for i, s in enumerate(members):
            d = np.delete(shape_distance(members, s), i)
            out[i] = np.mean(np.partition(d, k - 1)[:k])
        return out

    def _left_out_slip_scores(self) -> np.ndarray:
        out = np.empty(len(self.shapes_))
        for i, s in enumerate(self.shapes_):
            same = np.flatnonzero(self.labels_ == self.labels_[i])
            out[i] = self._slip_score(s, self.shapes_[same[same != i]], self.labels_[i])
        return out

    def _slip_score(self, shape: np.ndarray, members: np.ndarray, label: str) -> float:
        d = shape_distance(members, shape)
        k = self.neighbours_[label]
        nearest = np.argpartition(d, k - 1)[:k]
        return float(min(change_point_score(shape - members[j]) for j in nearest))

    def _check_fitted(self) -> None:
        if not hasattr(self, "shapes_"):
            raise ModeswitchError("the LetterJudge is not fitted: call fit(inks, labels) first")

    def classify(self, shape: np.ndarray) -> str:
        """The majority label of the ``vote_neighbours`` nearest training letters (ties: the
        label of the nearest among the tied)."""
        self._check_fitted()
        d = shape_distance(self.shapes_, shape)
        k = min(self.criterion.vote_neighbours, len(d))
        nearest = np.argsort(d)[:k]
        votes = {name: int(np.sum(self.labels_[nearest] == name)) for name in self.classes_}
        top = max(votes.values())
        return str(next(self.labels_[i] for i in nearest if votes[self.labels_[i]] == top))

    def distance(self, shape: np.ndarray, label: str) -> float:
        """Mean distance to the ``shape_neighbours`` nearest training letters of ``label``."""
        self._check_fitted()
        members = self.shapes_[self.labels_ == label]
        d = shape_distance(members, shape)
        k = self.neighbours_[label]
        return float(np.mean(np.partition(d, k - 1)[:k]))

    def slip_score(self, shape: np.ndarray, label: str) -> float:
        """The change-point statistic of ``shape`` against its nearest letters of ``label``."""
        self._check_fitted()
        return self._slip_score(shape, self.shapes_[self.labels_ == label], label)

    def judge(self, ink: Ink, label: str, handover: int | None = None) -> TaskCheck:
        """Judge a finished letter; ``handover`` is the slot of ``ink`` where the robot took
        over (None: the whole ink is one writer's, nothing to check at a hand-over)."""
        self._check_fitted()
        if label not in self.thresholds_:
            raise ModeswitchError(
                f"no genuine letters of class {label!r} to judge against; "
                f"the judge knows {list(self.classes_)}"
            )
        threshold = self.thresholds_[label]
        gap = _handover_gap(ink, handover)
        shape = self.shape(ink)
        if shape is None:
            return TaskCheck(
                False, None, float("inf"), threshold, gap, float("inf"), ["no ink on the paper"]
            )
        recognised = self.classify(shape)
        distance = self.distance(shape, label)
        reasons = []
        if recognised != label:
            reasons.append(f"reads as {recognised!r}, intended {label!r}")
        if distance > threshold:
            reasons.append(
                f"shape distance {distance:.3f} > {threshold:.3f}, outside the human "
                f"range of {label!r}"
            )
        offset = letter_box(ink) - self.boxes_[label]
        displacement = float(np.max(np.abs(offset)))
        if offset @ self.precisions_[label] @ offset > self.placement_limit_:
            reasons.append(
                f"an edge {displacement * 1000:.1f} mm from where {label!r} is written, "
                f"outside the human range"
            )
        if self.slip_threshold_ < float("inf"):
            slipped = self.slip_score(shape, label)
            if slipped > self.slip_threshold_:
                reasons.append(
                    f"part of the letter shifted against the nearest {label!r} "
                    f"(change-point score {slipped:.4f} > {self.slip_threshold_:.4f})"
                )
        allowed = self.criterion.max_gap_fraction * ink.size
        if gap > allowed:
            reasons.append(
                f"jump of {gap * 1000:.1f} mm at or after the hand-over > {allowed * 1000:.1f} mm"
            )
        return TaskCheck(not reasons, recognised, distance, threshold, gap, displacement, reasons)


def letter_box(ink: Ink) -> np.ndarray:
    """The inked points' box on the page: (left, bottom, right, top)."""
    points = ink.points
    return np.r_[points.min(axis=0), points.max(axis=0)]


def change_point_score(residual: np.ndarray, margin: int = 4) -> float:
    """How much of the mean squared point-wise ``residual`` (P, 2) one change point explains:
    the largest drop of its mean square when the points before and after a point (at least
    ``margin`` on each side) each get their own constant offset."""
    n = len(residual)
    if n < 2 * margin + 1:
        return 0.0
    cumulative = np.cumsum(residual, axis=0)
    split = np.arange(margin, n - margin)
    before = cumulative[split - 1] / split[:, None]
    after = (cumulative[-1] - cumulative[split - 1]) / (n - split)[:, None]
    drop = split * (n - split) / n * np.sum((before - after) ** 2, axis=1)
    return float(np.max(drop) / n)


def _handover_gap(ink: Ink, handover: int | None) -> float:
    """The largest step of the pen path from the slot before the hand-over on (0 without one)."""
    if handover is None or handover < 1 or handover >= ink.path.shape[1]:
        return 0.0
    tail = ink.path[:, handover - 1 :]
    return float(np.max(np.linalg.norm(np.diff(tail, axis=1), axis=0)))


def failure_rates(
    inks: Sequence[Ink],
    labels: Sequence[str],
    judge: LetterJudge,
    handovers: Sequence[int | None] | None = None,
) -> float:
    """Share of ``inks`` the judge rejects as their ``labels``."""
    if not len(inks):
        return float("nan")
    handovers = handovers if handovers is not None else [None] * len(inks)
    rejected = [
        not judge.judge(i, lab, h).success
        for i, lab, h in zip(inks, labels, handovers, strict=True)
    ]
    return float(np.mean(rejected))


def swapped_letters(
    inks: Sequence[Ink], labels: Sequence[str], fractions: Sequence[float], rng: np.random.Generator
) -> tuple[list[Ink], list[str], list[int]]:
    """Letters finished as another class: each letter's ink up to each fraction of its slots,
    then the remainder of a letter of another class (drawn by ``rng``), moved to start where the
    first one stopped. Returns the inks, the intended (first) labels and the hand-over slots."""
    labels = [str(lab) for lab in labels]
    out, intended, handovers = [], [], []
    for i, (ink, label) in enumerate(zip(inks, labels, strict=True)):
        others = [j for j, other in enumerate(labels) if other != label and j != i]
        if not others:
            continue
        for fraction in fractions:
            donor = inks[others[int(rng.integers(len(others)))]]
            cut = int(np.clip(round(fraction * ink.path.shape[1]), 1, ink.path.shape[1] - 1))
            at = int(np.clip(round(fraction * donor.path.shape[1]), 1, donor.path.shape[1] - 1))
            moved = donor.path[:, at:] - donor.path[:, at - 1 : at] + ink.path[:, cut - 1 : cut]
            head = Ink(ink.path[:, :cut], ink.down[:cut])
            out.append(head.then(Ink(moved, donor.down[at:])))
            intended.append(label)
            handovers.append(cut)
    return out, intended, handovers


def calibration_table(
    judge: LetterJudge,
    genuine: tuple[Sequence[Ink], Sequence[str]],
    slipped: tuple[Sequence[Ink], Sequence[str]],
    swapped: tuple[Sequence[Ink], Sequence[str], Sequence[int]],
) -> dict[str, float | int]:
    """How the judge treats held-out letters: genuine ones accepted, slipped and swapped ones
    rejected (fractions), with the number of letters of each kind."""
    return {
        "genuine_accepted": 1.0 - failure_rates(genuine[0], genuine[1], judge),
        "slip_rejected": failure_rates(slipped[0], slipped[1], judge),
        "swapped_rejected": failure_rates(swapped[0], swapped[1], judge, swapped[2]),
        "genuine_letters": len(genuine[0]),
        "slipped_letters": len(slipped[0]),
        "swapped_letters": len(swapped[0]),
    }
