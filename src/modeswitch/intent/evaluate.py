"""Accuracy against observation length: k-fold cross-validation by episode and the eps_c curve.

Observation length x % of an episode of L slots is the prefix of max(1, ceil(x L / 100)) slots:
each held-out episode is cut at a fraction of its own length, as in the paper's figure.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.atomic import write_json
from modeswitch.data import Dataset
from modeswitch.errors import ModeswitchError
from modeswitch.intent.inputs import check_dataset_matches
from modeswitch.intent.model import IntentConfig, IntentRecogniser
from modeswitch.parallel import map_jobs, out_of_process

OBSERVATION_PCT: tuple[int, ...] = (10, 20, 30, 40, 50, 60, 70, 80, 90, 100)


def prefix_lengths(lengths: np.ndarray, observation_pct: Sequence[float]) -> np.ndarray:
    """(cases, len(observation_pct)) prefix lengths in slots, each in [1, length]."""
    pct = np.asarray(observation_pct, dtype=np.float64)
    if pct.ndim != 1 or np.any(pct <= 0) or np.any(pct > 100):
        raise ModeswitchError(f"observation percentages must lie in (0, 100], got {pct.tolist()}")
    raw = np.ceil(np.asarray(lengths, dtype=np.float64)[:, None] * pct[None, :] / 100.0 - 1e-9)
    return np.clip(raw.astype(np.int64), 1, np.asarray(lengths)[:, None])


def accuracy_at_observation(
    beliefs: Sequence[np.ndarray],
    labels: np.ndarray,
    observation_pct: Sequence[float] = OBSERVATION_PCT,
) -> np.ndarray:
    """Accuracy of argmax L at each observation percentage, from per-slot belief trajectories."""
    return correct_at_observation(beliefs, labels, observation_pct).mean(axis=0)


def correct_at_observation(
    beliefs: Sequence[np.ndarray],
    labels: np.ndarray,
    observation_pct: Sequence[float] = OBSERVATION_PCT,
) -> np.ndarray:
    """(episodes, observation lengths) bool: argmax L names the episode's class there."""
    lengths = np.array([len(b) for b in beliefs])
    cuts = prefix_lengths(lengths, observation_pct)
    predicted = np.array(
        [[np.argmax(b[n - 1]) for n in row] for b, row in zip(beliefs, cuts, strict=True)]
    )
    return predicted == np.asarray(labels)[:, None]


def accuracy_per_class(
    correct: np.ndarray, labels: np.ndarray, classes: Sequence[str]
) -> dict[str, list[float]]:
    """Accuracy at each observation length over the episodes of each class (pooled)."""
    labels = np.asarray(labels)
    return {
        name: _rounded(correct[labels == c].mean(axis=0))
        for c, name in enumerate(classes)
        if np.any(labels == c)
    }


def stratified_folds(labels: np.ndarray, folds: int, seed: int) -> list[np.ndarray]:
    """Test indices of each fold; every class is spread evenly over the folds."""
    labels = np.asarray(labels)
    if folds < 2:
        raise ModeswitchError(f"cross-validation needs at least 2 folds, got {folds}")
    counts = np.bincount(labels)
    if folds > len(labels) or counts[counts > 0].min() < folds:
        raise ModeswitchError(
            f"{folds} folds need at least {folds} episodes of every class; the "
            f"smallest class has {counts[counts > 0].min()}"
        )
    rng = np.random.default_rng(seed)
    assignment = np.empty(len(labels), dtype=np.int64)
    position = 0
    for c in np.flatnonzero(counts):
        members = rng.permutation(np.flatnonzero(labels == c))
        assignment[members] = (position + np.arange(len(members))) % folds
        position += len(members)
    return [np.flatnonzero(assignment == f) for f in range(folds)]


def model_label_indices(dataset: Dataset, classes: Sequence[str]) -> np.ndarray:
    """Each episode's label as an index into the model's ``classes``."""
    index = {name: i for i, name in enumerate(classes)}
    return np.array([index[e.label] for e in dataset.episodes], dtype=np.int64)


@dataclass
class IntentEvaluation:
    """Accuracy per observation percentage, per fold (one row for a single model)."""

    observation_pct: list[float]
    accuracy: np.ndarray  # (folds, len(observation_pct))
    mode: str  # "cross-validation" or "model"
    source: str
    info: dict[str, Any] = field(default_factory=dict)
    models: list[IntentRecogniser] = field(default_factory=list, repr=False)

    @property
    def accuracy_mean(self) -> np.ndarray:
        return self.accuracy.mean(axis=0)

    @property
    def accuracy_std(self) -> np.ndarray:
        """Sample std over folds (ddof=1); 0 for a single model."""
        if len(self.accuracy) < 2:
            return np.zeros(self.accuracy.shape[1])
        return self.accuracy.std(axis=0, ddof=1)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": "intent_accuracy",
            "mode": self.mode,
            "source": self.source,
            "observation_pct": list(self.observation_pct),
            "accuracy_mean": _rounded(self.accuracy_mean),
            "accuracy_std": _rounded(self.accuracy_std),
            "accuracy_per_fold": [_rounded(row) for row in self.accuracy],
            **self.info,
        }

    def error_curve(self) -> dict[str, Any]:
        """eps_c(x) = 1 - accuracy, in the schema modeswitch.completion.ErrorCurve reads."""
        return {
            "name": "eps_c",
            "observation_pct": list(self.observation_pct),
            "error_mean": _rounded(1.0 - self.accuracy_mean),
            "error_std": _rounded(self.accuracy_std),
            "source": self.source,
        }

    def table(self) -> str:
        """Accuracy per observation length; mean and std over folds, or one model's alone."""
        if len(self.accuracy) < 2:
            rows = ["observation %  accuracy"]
            rows += [
                f"{p:>12g}  {m:>8.4f}"
                for p, m in zip(self.observation_pct, self.accuracy_mean, strict=True)
            ]
            return "\n".join(rows)
        rows = [f"observation %  accuracy mean  std ({len(self.accuracy)} folds)"]
        rows += [
            f"{p:>12g}  {m:>13.4f}  {s:.4f}"
            for p, m, s in zip(
                self.observation_pct, self.accuracy_mean, self.accuracy_std, strict=True
            )
        ]
        return "\n".join(rows)


def _rounded(values: np.ndarray) -> list[float]:
    return [round(float(v), 6) for v in values]


def write_error_curve(path: str | Path, evaluation: IntentEvaluation) -> None:
    write_json(path, evaluation.error_curve())


def evaluate_model(
    model: IntentRecogniser,
    dataset: Dataset,
    source: str = "",
    observation_pct: Sequence[float] = OBSERVATION_PCT,
) -> IntentEvaluation:
    """Accuracy of a trained model on ``dataset`` (meaningful when it was not trained on it)."""
    check_dataset_matches(dataset, model.channels_, model.classes_)
    beliefs = model.belief_trajectories(dataset)
    labels = model_label_indices(dataset, model.classes_)
    correct = correct_at_observation(beliefs, labels, observation_pct)
    return IntentEvaluation(
        list(observation_pct),
        correct.mean(axis=0)[None, :],
        "model",
        source or "trained model",
        {
            "episodes": len(dataset),
            "accuracy_per_class": accuracy_per_class(correct, labels, model.classes_),
        },
    )


@dataclass(frozen=True)
class _FoldJob:
    dataset: Dataset
    params: IntentConfig
    fold: int
    test_idx: np.ndarray
    seed: int
    observation_pct: tuple[float, ...]
    model_path: Path | None  # where to save the trained model, when the caller keeps it
    progress: bool


def _train_fold(job: _FoldJob) -> tuple[np.ndarray, dict[str, Any]]:
    """(correct per test episode and observation length, fold details); in a worker process."""
    train_idx = np.setdiff1d(np.arange(len(job.dataset)), job.test_idx)
    started = time.perf_counter()
    model = IntentRecogniser(job.params).fit(
        job.dataset.subset(train_idx), seed=job.seed, progress=job.progress
    )
    test = job.dataset.subset(job.test_idx)
    correct = correct_at_observation(
        model.belief_trajectories(test), test.labels, job.observation_pct
    )
    if job.model_path is not None:
        model.save(job.model_path)
    detail = {
        "fold": job.fold,
        "test_episodes": len(job.test_idx),
        "epochs": model.training_info_.get("epochs"),
        "best_epoch": model.training_info_.get("best_epoch"),
        "seconds": round(time.perf_counter() - started, 2),
    }
    return correct, detail


def cross_validate(
    dataset: Dataset,
    params: IntentConfig | None = None,
    folds: int = 5,
    seed: int = 0,
    observation_pct: Sequence[float] = OBSERVATION_PCT,
    progress: bool = True,
    source: str = "",
    keep_models: bool = False,
    only_folds: Sequence[int] | None = None,
    workers: int = 1,
) -> IntentEvaluation:
    """k-fold CV by episode: train on k-1 folds (normalisation included), test on the rest.

    ``keep_models`` keeps each fold's trained recogniser in the result's ``models``;
    ``only_folds`` runs just those folds of the same seeded split (fold f trains with seed + f);
    ``workers`` > 1 trains that many folds at once, one process and one torch thread each.
    """
    params = params or IntentConfig()
    test_folds = stratified_folds(dataset.labels, folds, seed)
    run = list(range(folds)) if only_folds is None else sorted(set(only_folds))
    if not run or not all(0 <= f < folds for f in run):
        raise ModeswitchError(f"folds to run must be in 0..{folds - 1}, got {only_folds}")
    with tempfile.TemporaryDirectory(prefix="modeswitch-intent-cv-") as scratch:
        jobs = [
            _FoldJob(
                dataset,
                params,
                f,
                test_folds[f],
                seed + f,
                tuple(observation_pct),
                Path(scratch) / f"fold{f}.safetensors" if keep_models else None,
                progress and not out_of_process(workers),
            )
            for f in run
        ]
        done = map_jobs(_train_fold, jobs, workers, "intent CV", "fold", progress)
        rows = [correct.mean(axis=0) for correct, _ in done]
        fold_info = [detail for _, detail in done]
        pooled = np.concatenate([correct for correct, _ in done])
        pooled_labels = np.concatenate([dataset.labels[test_folds[f]] for f in run])
        models = [IntentRecogniser.load(job.model_path) for job in jobs if job.model_path]
    info = {
        "folds": folds,
        "seed": seed,
        "episodes": len(dataset),
        "params": params.to_dict(),
        **({} if only_folds is None else {"folds_run": run}),
        "fold_details": fold_info,
        "train_seconds_total": round(sum(d["seconds"] for d in fold_info), 2),
        "accuracy_per_class": accuracy_per_class(pooled, pooled_labels, dataset.classes),
    }
    return IntentEvaluation(
        list(observation_pct),
        np.array(rows),
        "cross-validation",
        source or f"{folds}-fold cross-validation",
        info,
        models,
    )
