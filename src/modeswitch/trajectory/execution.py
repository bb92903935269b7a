"""Closed-loop completion: the ``executed`` eps_t(x) mapping.

Each completion is predicted from the prefix before the switch, executed by an injected
``Executor`` (the PyBullet testbed through ``panda_executor``, or a fake in tests) from the state
where the switch happened, and judged (``trajectory.completion_check``: the ``strict`` and
``task`` criteria, docs/trajectory.md); the failure rate per observation length is eps_t(x).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from modeswitch.data import Dataset, Episode
from modeswitch.errors import ModeswitchError
from modeswitch.trajectory.completion_check import (
    CompletionCheck,
    CompletionTolerance,
    Execution,
    Executor,
    Judge,
    PathClassifier,
    check_completion,
    hausdorff,
    nearest_template_classifier,
    strict_judge,
    task_judge,
)
from modeswitch.trajectory.evaluate import CURVE_PCT, Predictor, prefix_length
from modeswitch.trajectory.replan import PANDA_JOINT_VELOCITY_LIMITS, Replan, replanned_plan

__all__ = [
    "JOINT_NAMES",
    "CompletionCheck",
    "CompletionTolerance",
    "Execution",
    "Executor",
    "Judge",
    "PathClassifier",
    "check_completion",
    "closed_loop_outcomes",
    "executed_failure_curve",
    "failure_curve",
    "failure_table",
    "hausdorff",
    "nearest_template_classifier",
    "panda_executor",
    "strict_judge",
    "task_judge",
    "verdict",
]

JOINT_NAMES = tuple(f"q{i}" for i in range(1, 8))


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
        return Execution.from_recording(record, contact_threshold_n)

    return execute
