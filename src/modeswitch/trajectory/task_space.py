"""Task-space completion: the robot finishes the letter a human of the training set would have.

The paper's predictors (LSTM, CNN) extrapolate the joint angles; an error of a few per cent of a
joint's range is several millimetres at the pen, and the letter goes wrong. ``TaskSpaceCompletion``
works on the pen path instead:

1. Fit: every training episode's pen-tip path (forward kinematics of its recorded joint angles,
   so the pen's press into the paper is in its height) is kept, per class, with its prefixes at
   ``phase_candidates`` cut points, each resampled to ``match_points`` points along its path.
2. Match: the observed prefix (forward kinematics of the received joint angles) is resampled the
   same way and compared with every candidate prefix of the intended class after a least-squares
   fit of scale and position. The cost adds four squared, dimensionless terms, each divided by
   the spread it tolerates: the shape residual (``shape_tolerance`` of the letter's size), the
   path length so far (``length_tolerance``), the elapsed-time ratio (``time_tolerance``, log)
   and the scale (``scale_tolerance``, log).
3. Complete: the best candidates' remainders, scaled by the fitted scale and moved to start
   at the robot's pen (continuity at the hand-over), with their pen lifts and presses, at the
   observed speed: the remaining duration is the candidate's remaining time divided by the
   observed elapsed-time ratio (a nearest-neighbour estimate learned from the training letters).
4. Execute: the pen targets become joint targets by the testbed's inverse kinematics, solved
   slot by slot from the last observed posture, so the completion plugs into the same executor
   and runtime as the joint-space predictors.

The remainders of the best candidates of ``neighbours`` distinct letters are averaged (each
scaled and moved, its duration the mean of theirs, the pen's height with the path): 5 by
default, chosen on an inner split of the training letters (``task`` failure at 10-90 % observed:
0-2.5 % with 5, 0-12.5 % with 1). They are averaged stroke by stroke (``alignment="strokes"``):
those that share the commonest sequence of pen-down and pen-up runs, each run on its own
normalised time with its mean share of the remaining time, so that the pen lifts on the same
slots in every one of them (on normalised remaining time, the old way, a lift that comes at
different times in the matched letters became a half-lifted pen over the union of their
lifts). On a pen-down run each match is taken where it has drawn the same fraction of the
run's path (``alignment="strokes_arc"``, session 19): averaged at equal times, letters drawn at
different speeds met at different points of a bowl, and the mean cut it short. See
docs/trajectory.md.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from numbers import Real
from typing import Any, Protocol

import numpy as np
from scipy.ndimage import gaussian_filter1d
from tqdm import tqdm

from modeswitch.data import Dataset
from modeswitch.errors import ModeswitchError
from modeswitch.testbed.panda_model import TestbedConfig

JOINT_CHANNELS = tuple(f"q{i}" for i in range(1, 8))
ALIGNMENTS = ("time", "strokes", "strokes_arc")


class Kinematics(Protocol):
    """What the completion needs from the robot model (the testbed's ``PandaKinematics``)."""

    def tip_path(self, q: np.ndarray) -> np.ndarray: ...

    def joint_path(self, tips: np.ndarray, q_start: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class TaskSpaceConfig:
    """Settings of ``TaskSpaceCompletion`` (module docstring)."""

    match_points: int = 32
    phase_candidates: int = 80
    smoothing_slots: float = 3.0
    shape_tolerance: float = 0.02
    length_tolerance: float = 0.1
    time_tolerance: float = 0.3
    scale_tolerance: float = 0.12
    scale_range: tuple[float, float] = (0.7, 1.4)
    time_ratio_range: tuple[float, float] = (0.67, 1.5)
    neighbours: int = 5
    # The pen's height at the cut against the robot's pen at the hand-over (metres; None: not
    # compared, before session 19): a pen resting in a pause and one already rising have the
    # same pen path. Chosen on inner splits (benchmarks.completion_alignment).
    height_tolerance_m: float | None = 0.002
    # How the matched remainders are put on the plan's slots before they are averaged:
    # "strokes", stroke by stroke (the pen-down and pen-up runs of the matches that share the
    # commonest run pattern, each run on its own normalised time), so that every match lifts
    # and lowers the pen on the same slots; "strokes_arc" (session 19), the same runs, but on a
    # pen-down run every match is taken where it has drawn the same fraction of the run's path
    # (the mean fraction at that slot), so that a bowl drawn at different speeds is averaged
    # point by point instead of cut short; "time", each on its own normalised remaining time
    # (before session 12). Chosen on inner splits (benchmarks.completion_alignment).
    alignment: str = "strokes_arc"
    lift_threshold_m: float = 0.002  # a pen tip this far above its lowest point is lifted
    min_run_slots: int = 3  # shorter runs join the run before them (a first run: the next)

    def __post_init__(self) -> None:
        if not (4 <= self.match_points <= 4096 and 2 <= self.phase_candidates <= 4096) or not (
            1 <= self.neighbours <= 4096
        ):
            raise ModeswitchError(
                "TaskSpaceConfig needs match_points in [4, 4096], phase_candidates in [2, 4096] "
                "and neighbours in [1, 4096]"
            )
        for name in ("shape_tolerance", "length_tolerance", "time_tolerance", "scale_tolerance"):
            if not getattr(self, name) > 0:
                raise ModeswitchError(f"TaskSpaceConfig.{name} must be > 0")
        height = self.height_tolerance_m
        if height is not None and (
            isinstance(height, bool) or not isinstance(height, Real) or not 0 < height < np.inf
        ):
            raise ModeswitchError(
                f"TaskSpaceConfig.height_tolerance_m must be > 0 or None, "
                f"got {self.height_tolerance_m!r}"
            )
        for name in ("scale_range", "time_ratio_range"):
            low, high = getattr(self, name)
            if not 0 < low <= 1 <= high:
                raise ModeswitchError(f"TaskSpaceConfig.{name} must satisfy 0 < low <= 1 <= high")
        if self.alignment not in ALIGNMENTS:
            raise ModeswitchError(
                f"TaskSpaceConfig.alignment must be one of {list(ALIGNMENTS)}, "
                f"got {self.alignment!r}"
            )
        if not (self.lift_threshold_m > 0 and self.min_run_slots >= 1):
            raise ModeswitchError(
                "TaskSpaceConfig needs lift_threshold_m > 0 and min_run_slots >= 1"
            )
        object.__setattr__(self, "scale_range", tuple(float(v) for v in self.scale_range))
        object.__setattr__(self, "time_ratio_range", tuple(float(v) for v in self.time_ratio_range))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TaskSpaceConfig:
        known = cls.__dataclass_fields__
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ModeswitchError(f"unknown task-space completion settings {unknown}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


@dataclass
class _Candidates:
    """One class's candidate prefixes: (M, P, 2) shapes, and per candidate the letter index,
    the cut slot, the path length to the cut and the letter's size."""

    shapes: np.ndarray
    letter: np.ndarray
    cut: np.ndarray
    length: np.ndarray
    size: np.ndarray
    height: np.ndarray  # the pen tip's height in the last slot before the cut


@dataclass
class _Match:
    letter: int
    cut: int
    scale: float
    time_ratio: float
    cost: float


def _smooth(xy: np.ndarray, slots: float) -> np.ndarray:
    return gaussian_filter1d(xy, slots, axis=1, mode="nearest") if slots > 0 else xy


def _arc(xy: np.ndarray) -> np.ndarray:
    return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=1), axis=0))]


def pen_runs(down: np.ndarray, min_slots: int = 1) -> list[tuple[bool, int, int]]:
    """(pen down, first slot, slot after the last) of each run of a pen state; a run shorter
    than ``min_slots`` joins the one before it, and a short first run the one after it."""
    down = np.asarray(down, dtype=bool)
    if down.size == 0:
        return []
    edges = np.flatnonzero(np.diff(down.astype(np.int8))) + 1
    starts, stops = np.r_[0, edges], np.r_[edges, down.size]
    runs: list[tuple[bool, int, int]] = []
    for start, stop in zip(starts.tolist(), stops.tolist(), strict=True):
        state = bool(down[start])
        if runs and (stop - start < min_slots or runs[-1][0] == state):
            runs[-1] = (runs[-1][0], runs[-1][1], stop)
        elif len(runs) == 1 and runs[0][2] - runs[0][1] < min_slots:
            runs[0] = (state, 0, stop)
        else:
            runs.append((state, start, stop))
    return runs


def _slot_at_fraction(fraction: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """The (fractional) slot where a non-decreasing ``fraction`` per slot first reaches each of
    ``wanted``, linear within the slot it is reached in (a rest, where it stays flat, is passed
    at its first slot, and the move after it starts at its last)."""
    after = np.clip(np.searchsorted(fraction, wanted, side="left"), 1, len(fraction) - 1)
    low, gap = fraction[after - 1], fraction[after] - fraction[after - 1]
    step = np.divide(wanted - low, gap, out=np.zeros_like(gap), where=gap > 0)
    return after - 1 + np.clip(step, 0.0, 1.0)


def _resample(xy: np.ndarray, arc: np.ndarray, end: int, points: int) -> np.ndarray:
    """``xy[:, :end]`` at ``points`` points equally spaced along its path (P, 2)."""
    along = arc[:end]
    if along[-1] <= 1e-12:
        return np.repeat(xy[:, end - 1][None], points, axis=0)
    where = np.linspace(0.0, along[-1], points)
    keep = np.r_[np.diff(along) > 0, True]
    return np.stack([np.interp(where, along[keep], xy[a, :end][keep]) for a in range(2)], axis=1)


@dataclass
class TaskSpaceCompletion:
    """Finish the task along the pen path of the best-matching training letter (module
    docstring). Predicts the joint angles q1..q7 like the joint-space predictors."""

    config: TaskSpaceConfig = field(default_factory=TaskSpaceConfig)
    kinematics: Kinematics | None = None
    name: str = "task_space"

    def __post_init__(self) -> None:
        self.channels_ = JOINT_CHANNELS
        self.testbed_: TestbedConfig | None = None  # the robot that recorded the bank

    def __getstate__(self) -> dict[str, Any]:
        """Picklable for worker processes: the robot model is rebuilt there on first use."""
        return {**self.__dict__, "kinematics": None}

    # ---- fitting -------------------------------------------------------------------------
    def _robot(self) -> Kinematics:
        if self.kinematics is None:
            from modeswitch.testbed.panda import PandaKinematics

            self.kinematics = PandaKinematics(self.testbed_)
        return self.kinematics

    def fit(self, dataset: Dataset, progress: bool = True) -> TaskSpaceCompletion:
        missing = [c for c in JOINT_CHANNELS if c not in dataset.channels]
        if missing:
            raise ModeswitchError(
                f"task-space completion needs the joint angles q1..q7 to find "
                f"the pen path; the data set lacks {missing}"
            )
        rows = dataset.channel_rows(JOINT_CHANNELS, "the task-space completion")
        self.testbed_ = TestbedConfig.of_dataset(dataset)
        if getattr(self.kinematics, "config", self.testbed_) != self.testbed_:
            self.kinematics.close()  # type: ignore[union-attr]  # a Panda of another testbed
            self.kinematics = None
        robot = self._robot()
        tips = [
            robot.tip_path(e.k[rows])
            for e in tqdm(
                dataset.episodes, desc="task-space bank", unit="letter", disable=not progress
            )
        ]
        return self._set_bank(
            tips,
            dataset.labels,
            dataset.classes,
            dataset.channels,
            float(dataset.episodes[0].slot_period_s),
        )

    def _set_bank(
        self,
        tips: Sequence[np.ndarray],
        labels: np.ndarray,
        classes: Sequence[str],
        input_channels: Sequence[str],
        slot_period_s: float,
    ) -> TaskSpaceCompletion:
        self.tips_ = [np.asarray(t, dtype=np.float64) for t in tips]
        self.labels_ = np.asarray(labels, dtype=np.int64)
        self.classes_ = tuple(classes)
        self.input_channels_ = tuple(input_channels)
        self.slot_period_s_ = slot_period_s
        self.mean_length_ = float(np.mean([t.shape[1] for t in self.tips_]))
        self._smoothed = [_smooth(t[:2], self.config.smoothing_slots) for t in self.tips_]
        self._down = [t[2] <= t[2].min() + self.config.lift_threshold_m for t in self.tips_]
        self._candidates = {c: self._class_candidates(c) for c in range(len(self.classes_))}
        return self

    def _class_candidates(self, label: int) -> _Candidates | None:
        shapes, letter, cut, length, size, height = [], [], [], [], [], []
        for j in np.flatnonzero(self.labels_ == label):
            xy = self._smoothed[j]
            arc = _arc(xy)
            extent = float(np.max(np.ptp(xy, axis=1)))
            for m in np.unique(
                np.linspace(2, xy.shape[1] - 1, self.config.phase_candidates).round().astype(int)
            ):
                shapes.append(_resample(xy, arc, m, self.config.match_points))
                letter.append(j)
                cut.append(m)
                length.append(arc[m - 1])
                size.append(extent)
                height.append(self.tips_[j][2, m - 1])
        if not shapes:
            return None
        return _Candidates(
            np.stack(shapes),
            np.asarray(letter),
            np.asarray(cut),
            np.asarray(length),
            np.asarray(size),
            np.asarray(height),
        )

    def _check_fitted(self) -> None:
        if not hasattr(self, "tips_"):
            raise ModeswitchError("the task-space completion is not fitted: call fit() first")

    # ---- prediction ----------------------------------------------------------------------
    def _label_index(self, label: int | str) -> int:
        if isinstance(label, str):
            if label not in self.classes_:
                raise ModeswitchError(
                    f"unknown label {label!r}; expected one of {list(self.classes_)}"
                )
            return self.classes_.index(label)
        index = int(label)
        if not 0 <= index < len(self.classes_):
            raise ModeswitchError(f"label index {index} outside 0..{len(self.classes_) - 1}")
        return index

    def _joint_prefix(self, prefix: np.ndarray) -> np.ndarray:
        prefix = np.asarray(prefix, dtype=np.float64)
        if prefix.ndim != 2 or prefix.shape[0] != len(self.input_channels_) or prefix.shape[1] < 2:
            raise ModeswitchError(
                f"a prefix must be ({len(self.input_channels_)} channels, >= 2 "
                f"slots), got {prefix.shape}"
            )
        return prefix[[self.input_channels_.index(c) for c in JOINT_CHANNELS]]

    def _matches(self, observed_tip: np.ndarray, label: int) -> list[_Match]:
        """The best candidate of each of the ``neighbours`` best letters, best first."""
        c, cfg = self._candidates.get(label), self.config
        if c is None:
            raise ModeswitchError(f"no training letters of class {self.classes_[label]!r}")
        xy = _smooth(observed_tip[:2], cfg.smoothing_slots)
        arc = _arc(xy)
        slots = xy.shape[1]
        observed = _resample(xy, arc, slots, cfg.match_points)
        q_centred = observed - observed.mean(axis=0)
        p_centred = c.shapes - c.shapes.mean(axis=1, keepdims=True)
        power = np.sum(p_centred**2, axis=(1, 2))
        fitted = np.sum(p_centred * q_centred[None], axis=(1, 2)) / np.maximum(power, 1e-18)
        scale = np.where(power > 1e-12, np.clip(fitted, *cfg.scale_range), 1.0)
        residual = q_centred[None] - scale[:, None, None] * p_centred
        shape_err = np.sqrt(np.mean(np.sum(residual**2, axis=2), axis=1)) / c.size
        length_err = (arc[-1] - scale * c.length) / c.size
        time_err = np.log(slots / c.cut)
        cost = (
            (shape_err / cfg.shape_tolerance) ** 2
            + (length_err / cfg.length_tolerance) ** 2
            + (time_err / cfg.time_tolerance) ** 2
            + (np.log(scale) / cfg.scale_tolerance) ** 2
        )
        if cfg.height_tolerance_m is not None and np.isfinite(observed_tip[2, -1]):
            cost = cost + ((observed_tip[2, -1] - c.height) / cfg.height_tolerance_m) ** 2
        out: list[_Match] = []
        for i in np.argsort(cost, kind="stable"):  # ties: the earlier letter of the bank
            if any(m.letter == c.letter[i] for m in out):
                continue
            ratio = float(np.clip(slots / c.cut[i], *cfg.time_ratio_range))
            out.append(
                _Match(int(c.letter[i]), int(c.cut[i]), float(scale[i]), ratio, float(cost[i]))
            )
            if len(out) == cfg.neighbours:
                break
        return out

    def _horizon(self, matches: list[_Match]) -> int:
        lengths = [(self.tips_[m.letter].shape[1] - m.cut) * m.time_ratio for m in matches]
        return max(1, round(float(np.mean(lengths))))

    def _pen_plan(
        self, observed_tip: np.ndarray, matches: list[_Match], horizon: int
    ) -> np.ndarray:
        """World pen-tip targets (3, H): each match's remainder, scaled, moved to the robot's
        pen and put on ``horizon`` slots (``config.alignment``), averaged over the matches, the
        pen's height too. Aligned by time, the lifts fall where the averaged path is between
        strokes (taking the best match's height instead put the pen down off the averaged
        stroke: docs/trajectory.md); aligned by strokes, every match lifts on the same slots."""
        if self.config.alignment.startswith("strokes"):
            matches, times = self._stroke_times(matches, horizon)
        else:
            times = [
                m.cut + np.arange(horizon) * (self.tips_[m.letter].shape[1] - m.cut) / horizon
                for m in matches
            ]
        plans = []
        for m, where in zip(matches, times, strict=True):
            tip, xy = self.tips_[m.letter], self._smoothed[m.letter]
            grid = np.arange(tip.shape[1])
            plan_xy = np.stack([np.interp(where, grid, xy[a]) for a in range(2)])
            anchor = np.stack([np.interp(m.cut - 1, grid, xy[a]) for a in range(2)])
            plan_xy = m.scale * (plan_xy - anchor[:, None]) + observed_tip[:2, -1:]
            plans.append(np.vstack([plan_xy, np.interp(where, grid, tip[2])[None]]))
        return np.mean(plans, axis=0)

    def _stroke_times(
        self, matches: list[_Match], horizon: int
    ) -> tuple[list[_Match], list[np.ndarray]]:
        """The matches whose remainders share the commonest pattern of pen-down and pen-up runs
        (ties: the better match's), and for each the slot of its own letter at every plan slot:
        run by run, the run's share of the plan the mean share of the remaining time, its
        slots spread over the run's own first to last slot (never into the next run)."""
        runs = [pen_runs(self._down[m.letter][m.cut :], self.config.min_run_slots) for m in matches]
        patterns = [tuple(state for state, _, _ in r) for r in runs]
        common = max(patterns, key=lambda p: (patterns.count(p), -patterns.index(p)))
        kept = [i for i, p in enumerate(patterns) if p == common]
        shares = np.mean(
            [[(stop - start) / runs[i][-1][2] for _, start, stop in runs[i]] for i in kept], axis=0
        )
        edges = np.round(np.r_[0.0, np.cumsum(shares)] * horizon).astype(int)
        edges[1:] = np.maximum(edges[1:], 1)  # the plan starts on the current run, at the cut
        edges[-1] = horizon
        letters = [matches[i].letter for i in kept]
        times = [[] for _ in kept]
        for r, (a, b) in enumerate(itertools.pairwise(edges)):
            spans = [(matches[i].cut + runs[i][r][1], matches[i].cut + runs[i][r][2]) for i in kept]
            where = [np.linspace(start, stop - 1, b - a) for start, stop in spans]
            if self.config.alignment == "strokes_arc" and common[r]:
                where = self._equal_arc(letters, spans, b - a) or where
            for k, w in enumerate(where):
                times[k].append(w)
        return [matches[i] for i in kept], [np.concatenate(t) for t in times]

    def _equal_arc(
        self, letters: list[int], spans: list[tuple[int, int]], slots: int
    ) -> list[np.ndarray] | None:
        """For a pen-down run of each matched letter (its slots ``spans``): the slots where each
        has come the same fraction of its run's path, the mean fraction at each of ``slots``
        equal steps of time, so that the average is taken over the same point of the stroke
        (None where a run draws no path)."""
        fractions = []
        for j, (start, stop) in zip(letters, spans, strict=True):
            arc = _arc(self._smoothed[j][:, start:stop])
            if arc[-1] <= 1e-9:
                return None
            fractions.append(arc / arc[-1])
        steps = np.linspace(0.0, 1.0, slots)
        progress = [np.interp(steps * (len(f) - 1), np.arange(len(f)), f) for f in fractions]
        mean = np.mean(progress, axis=0)
        starts = [start for start, _ in spans]
        return [s + _slot_at_fraction(f, mean) for s, f in zip(starts, fractions, strict=True)]

    def estimate_horizon(
        self, prefixes: Sequence[np.ndarray], labels: Sequence[int | str] | np.ndarray
    ) -> np.ndarray:
        """Remaining slots by the matched letters' remaining time at the observed speed."""
        self._check_fitted()
        robot = self._robot()
        out = []
        for prefix, label in zip(prefixes, labels, strict=True):
            tip = robot.tip_path(self._joint_prefix(prefix))
            out.append(self._horizon(self._matches(tip, self._label_index(label))))
        return np.asarray(out, dtype=np.int64)

    def predict_many(
        self,
        prefixes: Sequence[np.ndarray],
        labels: Sequence[int | str] | np.ndarray,
        horizons: Sequence[int] | np.ndarray | None = None,
    ) -> list[np.ndarray]:
        """Joint-angle remainders (7, H) for each prefix (all input channels, >= 2 slots)."""
        self._check_fitted()
        if horizons is not None and len(horizons) != len(prefixes):
            raise ModeswitchError(f"{len(horizons)} horizons for {len(prefixes)} prefixes")
        robot = self._robot()
        out = []
        for i, (prefix, label) in enumerate(zip(prefixes, labels, strict=True)):
            q = self._joint_prefix(prefix)
            tip = robot.tip_path(q)
            matches = self._matches(tip, self._label_index(label))
            horizon = self._horizon(matches) if horizons is None else int(horizons[i])
            if horizon < 1:
                raise ModeswitchError(f"horizon must be at least 1 slot, got {horizon}")
            out.append(robot.joint_path(self._pen_plan(tip, matches, horizon), q[:, -1]))
        return out

    def predict(
        self, prefix: np.ndarray, label: int | str, horizon: int | None = None
    ) -> np.ndarray:
        return self.predict_many([prefix], [label], None if horizon is None else [horizon])[0]
