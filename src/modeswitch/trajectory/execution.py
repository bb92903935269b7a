"""Closed-loop completion: the success check and the ``executed`` eps_t(x) mapping.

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

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from modeswitch.data import Dataset, Episode
from modeswitch.errors import ModeswitchError
from modeswitch.trajectory.evaluate import CURVE_PCT, Predictor, prefix_length
from modeswitch.trajectory.replan import PANDA_JOINT_VELOCITY_LIMITS, Replan, replanned_plan

JOINT_NAMES = tuple(f"q{i}" for i in range(1, 8))


@dataclass(frozen=True)
class Execution:
    """What the robot did: pen-tip path (3, H) in metres; pen contact per slot (H,) or None."""

    ee: np.ndarray
    pen_contact: np.ndarray | None = None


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


@dataclass
class _Failed:
    """A completion that could not be judged: it never ran or left the workspace."""

    reasons: list[str]
    success: bool = False


def _outcome(
    predictor: Predictor,
    episode: Episode,
    switch: int,
    label: str,
    executor: Executor,
    judges: dict[str, Judge],
    channels: tuple[str, ...],
    oracle_horizon: bool,
    workspace: float,
    replans: Sequence[Replan] = (),
    dataset_channels: Sequence[str] = (),
) -> dict[str, Any]:
    """Each judge's check of one completion (re-planned as ``replans`` say: the robot's plan
    from the prefix and its own path, ``replan.replanned_plan``); a completion that raises, is
    not finite or leaves the workspace (goes farther than ``workspace`` letter sizes from the
    hand-over point) fails every judge, with the reason."""
    horizon = episode.length - switch if oracle_horizon else None
    try:
        prefix = episode.k[:, :switch]
        if replans:
            limit = np.asarray(PANDA_JOINT_VELOCITY_LIMITS) * episode.slot_period_s
            predicted = replanned_plan(
                predictor,
                prefix,
                label,
                replans,
                dataset_channels,
                episode.slot_period_s,
                horizon,
                step_limit=limit,
            )
            channels = JOINT_NAMES
        else:
            horizons = None if horizon is None else [horizon]
            predicted = predictor.predict_many([prefix], [label], horizons)[0]
        if not np.all(np.isfinite(predicted)):
            raise ModeswitchError("the predicted remainder holds NaN or infinite values")
        execution = executor(episode, switch, predicted, channels)
        far = float(
            np.max(np.linalg.norm(execution.ee - episode.ee[:, switch - 1 : switch], axis=0))
        )
        limit = workspace * max(float(np.max(np.ptp(episode.ee[:2], axis=1))), 1e-9)
        if not np.isfinite(far) or far > limit:
            raise ModeswitchError(
                f"the execution left the workspace ({far:.3g} from the "
                f"hand-over point > {limit:.3g}, {workspace} letter sizes)"
            )
    except (ModeswitchError, ArithmeticError, np.linalg.LinAlgError, _simulator_error()) as exc:
        # a completion that fails is a failed task, never a crash (a bug still raises)
        failed = _Failed([f"completion failed: {type(exc).__name__}: {exc}"])
        return dict.fromkeys(judges, failed)
    return {name: judge(episode, switch, execution) for name, judge in judges.items()}


def _simulator_error() -> type[Exception]:
    """The physics simulator's own error type (pybullet.error), when it is installed."""
    try:
        import pybullet

        return pybullet.error
    except ImportError:  # pragma: no cover - pybullet is a dependency
        return ModeswitchError


def closed_loop_outcomes(
    predictor: Predictor,
    dataset: Dataset,
    executor: Executor,
    judges: dict[str, Judge],
    *,
    indices: Sequence[int] | np.ndarray | None = None,
    observation_pct: Sequence[int] = CURVE_PCT,
    intentions: dict[tuple[int, int], str] | None = None,
    oracle_horizon: bool = False,
    workspace: float = 3.0,
    progress: bool = True,
    replans: dict[tuple[int, int], Sequence[Replan]] | None = None,
) -> list[dict[str, Any]]:
    """Execute the predictor's completion of each held-out episode (``indices``) at each
    observation length and judge it by every judge; one row per (episode, pct) with
    ``success`` and ``reasons`` per judge. ``intentions[(episode, pct)]`` is the label the
    completion is conditioned on (default: the episode's own, the right intention);
    ``replans[(episode, pct)]`` the re-plans that follow (default: none)."""
    if not dataset.has_ee:
        raise ModeswitchError(
            "closed-loop completions need a data set with pen paths (ee); this one has none"
        )
    chosen = np.arange(len(dataset)) if indices is None else np.asarray(indices, dtype=np.int64)
    channels = tuple(predictor.channels_)
    rows = []
    bar = tqdm(
        total=len(observation_pct) * len(chosen),
        desc="closed-loop completions",
        unit="run",
        disable=not progress,
    )
    for pct in observation_pct:
        for i in chosen:
            episode = dataset.episodes[int(i)]
            switch = prefix_length(episode.length, pct / 100)
            label = (intentions or {}).get((int(i), int(pct)), episode.label)
            checks = _outcome(
                predictor,
                episode,
                switch,
                label,
                executor,
                judges,
                channels,
                oracle_horizon,
                workspace,
                (replans or {}).get((int(i), int(pct)), ()),
                dataset.channels,
            )
            rows.append(
                {
                    "episode": int(i),
                    "observation_pct": int(pct),
                    "intention": label,
                    "replans": [
                        [r.offset, r.label] for r in (replans or {}).get((int(i), int(pct)), ())
                    ],
                    **{name: verdict(c) for name, c in checks.items()},
                }
            )
            bar.update()
    bar.close()
    return rows


def verdict(check: Any) -> dict[str, Any]:
    """A check as a JSON-ready row entry: its success and its reasons."""
    return {"success": bool(check.success), "reasons": list(check.reasons)}


def failure_table(rows: Sequence[dict[str, Any]], judge: str) -> dict[str, Any]:
    """Failure rate per observation length of one judge, with 95 % Wilson intervals."""
    from modeswitch.stats import binomial_interval

    pct = sorted({int(r["observation_pct"]) for r in rows})
    rates, ci = [], []
    for p in pct:
        outcomes = [not r[judge]["success"] for r in rows if r["observation_pct"] == p]
        failures = int(np.sum(outcomes))
        rates.append(round(failures / len(outcomes), 6))
        low, high = binomial_interval(failures, len(outcomes), z=1.96)
        ci.append([round(low, 6), round(high, 6)])
    return {
        "observation_pct": pct,
        "failure_rate": rates,
        "ci95": ci,
        "episodes": len({r["episode"] for r in rows}),
    }


def failure_curve(table: dict[str, Any], source: str) -> dict[str, Any]:
    """An eps_t curve (mapping ``executed``) from a ``failure_table``, with eps_t(100 %) = 0 and,
    when the table starts later, eps_t(0) = 1: nothing was measured before its first length, and
    a completion from nothing observed is not credited (linear in between, as every curve)."""
    if not table["observation_pct"]:  # nothing was measured: no completion is credited
        return {
            "name": "eps_t",
            "mapping": "executed",
            "observation_pct": [0, 99, 100],
            "error_mean": [1.0, 1.0, 0.0],
            "source": f"{source} (no such completion: none credited)",
        }
    n = table["episodes"]
    stds = [round(float(np.sqrt(p * (1 - p) / n)), 6) for p in table["failure_rate"]]
    head = 0 if table["observation_pct"][0] == 0 else 1
    return {
        "name": "eps_t",
        "mapping": "executed",
        "observation_pct": [0] * head + [*table["observation_pct"], 100],
        "error_mean": [1.0] * head + [*table["failure_rate"], 0.0],
        "error_std": [0.0] * head + [*stds, 0.0],
        "source": source,
    }


def executed_failure_curve(
    predictor: Predictor,
    dataset: Dataset,
    executor: Executor,
    *,
    classifier: PathClassifier | None = None,
    tolerance: CompletionTolerance | None = None,
    indices: Sequence[int] | np.ndarray | None = None,
    observation_pct: Sequence[int] = CURVE_PCT,
    oracle_horizon: bool = False,
    progress: bool = True,
    source: str = "",
    details: list[dict[str, Any]] | None = None,
    judge: Judge | None = None,
) -> dict[str, Any]:
    """eps_t(x) in the ``executed`` mapping: the failure rate of closed-loop completions under
    one criterion (``judge``; default ``strict`` with ``classifier`` and ``tolerance``).
    error_std is the binomial standard error of the rate; each outcome and its reasons are
    appended to ``details`` when given."""
    judges = {"check": judge or strict_judge(classifier, tolerance)}
    rows = closed_loop_outcomes(
        predictor,
        dataset,
        executor,
        judges,
        indices=indices,
        observation_pct=observation_pct,
        oracle_horizon=oracle_horizon,
        progress=progress,
    )
    if details is not None:
        details.extend(
            {"episode": r["episode"], "observation_pct": r["observation_pct"], **r["check"]}
            for r in rows
        )
    table = failure_table(rows, "check")
    return failure_curve(
        table,
        source
        or (
            f"closed-loop completions of {table['episodes']} episodes, "
            f"{'oracle' if oracle_horizon else 'estimated'} horizon"
        ),
    )


def nearest_template_classifier(
    dataset: Dataset, points: int = 64, plane_axes: tuple[int, int] = (0, 1)
) -> PathClassifier:
    """A path classifier for the recognition check: the class whose mean pen path (resampled to
    ``points`` on normalised time, start and size removed) is nearest in the writing plane."""
    if not dataset.has_ee:
        raise ModeswitchError("a path classifier needs a data set with end-effector paths")

    def shape(path: np.ndarray) -> np.ndarray:
        grid = np.linspace(0, path.shape[1] - 1, points)
        xy = np.stack([np.interp(grid, np.arange(path.shape[1]), path[a]) for a in plane_axes])
        xy = xy - xy[:, :1]
        return xy / max(float(np.max(np.ptp(xy, axis=1))), 1e-9)

    means = {
        c: np.mean([shape(e.ee) for e in dataset if e.label == c], axis=0)
        for c in dataset.classes
        if any(e.label == c for e in dataset)
    }

    def classify(path: np.ndarray) -> str:
        s = shape(np.asarray(path, dtype=np.float64))
        return min(means, key=lambda c: float(np.sum((means[c] - s) ** 2)))

    return classify


def panda_executor(
    writer: Any, dataset_channels: Sequence[str], contact_threshold_n: float = 0.5
) -> Executor:
    """An executor on the simulated Panda: ``writer`` is a ``modeswitch.testbed`` PandaWriter
    (``execute(q_start, v_start, q_targets (H, 7))`` returning a Recording with ``tip`` (H, 3)
    and ``contact_force`` (H,)). The arm starts from the recorded q and v of the last observed
    slot; contact is a pen-paper normal force above ``contact_threshold_n``."""
    names = list(dataset_channels)
    q_rows = [names.index(f"q{i}") for i in range(1, 8)]
    v_rows = [names.index(f"v{i}") for i in range(1, 8)] if "v1" in names else None

    def execute(
        episode: Episode, switch: int, predicted: np.ndarray, channels: tuple[str, ...]
    ) -> Execution:
        joints = [channels.index(f"q{i}") for i in range(1, 8)]
        q_start = episode.k[q_rows, switch - 1]
        v_start = episode.k[v_rows, switch - 1] if v_rows is not None else np.zeros(7)
        record = writer.execute(q_start, v_start, predicted[joints].T)
        return Execution(
            ee=np.asarray(record.tip).T,
            pen_contact=np.asarray(record.contact_force) > contact_threshold_n,
        )

    return execute
