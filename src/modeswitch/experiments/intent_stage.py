"""The intent stage of the pipeline: k-fold CV (fig. 3, eps_c) and out-of-fold beliefs.

Every episode's belief trajectory L(t) comes from the fold model that did not train on it, so the
switching agent later trains and is evaluated on beliefs as a deployed recogniser would produce
them, never on a recogniser's memory of its training episodes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.atomic import load_npz, save_npz, write_json
from modeswitch.data import Dataset
from modeswitch.intent import (
    IntentConfig,
    cross_validate,
    stratified_folds,
)
from modeswitch.intent.plots import plot_accuracy


@dataclass(frozen=True)
class IntentStageConfig:
    folds: int = 5
    seed: int = 0
    workers: int = 2  # folds trained at once, one process and one torch thread each
    model: IntentConfig = field(default_factory=IntentConfig)  # what each fold trains


def fold_indices(dataset: Dataset, folds: int, seed: int) -> list[np.ndarray]:
    """The intent CV's test folds (stratified by class, seeded): reused by later stages."""
    return stratified_folds(dataset.labels, folds, seed)


def run_intent_stage(
    dataset: Dataset, config: IntentStageConfig, work: Path, progress: bool = True
) -> dict[str, Any]:
    evaluation = cross_validate(
        dataset,
        config.model,
        folds=config.folds,
        seed=config.seed,
        progress=progress,
        keep_models=True,
        source=f"{config.folds}-fold cross-validation",
        workers=config.workers,
    )
    folds = fold_indices(dataset, config.folds, config.seed)
    beliefs: list[np.ndarray | None] = [None] * len(dataset)
    fold_of = np.zeros(len(dataset), dtype=np.int64)
    for f, (test_idx, model) in enumerate(zip(folds, evaluation.models, strict=True)):
        for i, b in zip(test_idx, model.belief_trajectories(dataset.subset(test_idx)), strict=True):
            beliefs[int(i)] = b
            fold_of[int(i)] = f
    flat = np.concatenate([b for b in beliefs if b is not None]).astype(np.float32)
    offsets = np.concatenate([[0], np.cumsum(dataset.lengths)]).astype(np.int64)
    save_npz(
        work / "oof_beliefs.npz",
        beliefs=flat,
        offsets=offsets,
        labels=dataset.labels,
        fold=fold_of,
        classes=np.array(dataset.classes, dtype=str),
    )
    evaluation.models[0].save(work / "intent_fold0.safetensors")
    report = evaluation.to_json()
    write_json(work / "accuracy.json", report)
    write_json(work / "eps_c.json", evaluation.error_curve())
    plot_accuracy(
        [
            {
                "observation_pct": np.asarray(report["observation_pct"]),
                "accuracy_mean": evaluation.accuracy_mean,
                "accuracy_std": evaluation.accuracy_std,
                "label": f"modeswitch causal CNN ({config.folds}-fold CV)",
            }
        ],
        work / "fig3_accuracy_vs_observation.png",
    )
    return {
        "observation_pct": report["observation_pct"],
        "accuracy_mean": report["accuracy_mean"],
        "accuracy_std": report["accuracy_std"],
        "train_seconds_total": report.get("train_seconds_total"),
        "folds": config.folds,
    }


def load_oof_beliefs(
    path: Path,
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray, tuple[str, ...]]:
    """(beliefs per episode, labels, fold per episode, classes) from ``oof_beliefs.npz``."""
    arrays = load_npz(path)
    flat, offsets = arrays["beliefs"], arrays["offsets"]
    labels, fold = arrays["labels"], arrays["fold"]
    classes = tuple(str(c) for c in arrays["classes"])
    beliefs = [flat[offsets[i] : offsets[i + 1]] for i in range(len(labels))]
    return beliefs, labels, fold, classes
