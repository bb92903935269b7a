"""The ``task`` criterion's calibration on every fold of the quick and paper profiles' splits.

For each fold of the 3-fold (quick) and 5-fold (paper) cross-validation by episode of the
default data set: the ``LetterJudge`` fitted on the training episodes' complete letters, then
the calibration table on the held-out ones (genuine letters accepted, letters carrying the
operator-skill slip rejected, letters finished as another class rejected), exactly as the
trajectory stage computes it for its fold. ``python -m benchmarks.judge_calibration [--data
PATH]`` after ``modeswitch dataset build --task-set letters --samples 600 --seed 0 --out
runs/data/letters.npz`` (or with a reproduce run's ``stages/dataset-*/dataset.npz``); writes
runs/bench/judge_calibration.json. About 1 minute on one core.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Iterator
from dataclasses import asdict

import numpy as np
from tqdm import tqdm

from benchmarks.common import write_result
from modeswitch.data import Dataset, load_dataset
from modeswitch.experiments.completions import calibrate, fit_letter_judge
from modeswitch.experiments.intent_stage import fold_indices
from modeswitch.trajectory.criteria import TaskCriterion

SPLITS = {"quick": 3, "paper": 5}
KINDS = ("genuine_accepted", "slip_rejected", "swapped_rejected")


def letters_data(description: str, argv: list[str] | None) -> tuple[str, Dataset]:
    """The ``--data`` argument (default: the default data set's usual path) and its data set."""
    parser = argparse.ArgumentParser(description=description.splitlines()[0])
    parser.add_argument("--data", default="runs/data/letters.npz")
    path = parser.parse_args(argv).data
    return path, load_dataset(path)


def fold_splits(dataset: Dataset) -> Iterator[tuple[str, int, int, np.ndarray, np.ndarray]]:
    """(split name, folds, fold, training indices, held-out indices) of every fold of both
    splits, the folds of ``intent_stage.fold_indices`` that the stages use."""
    for name, folds in SPLITS.items():
        for fold in range(folds):
            test = fold_indices(dataset, folds, fold)[0]
            yield name, folds, fold, np.setdiff1d(np.arange(len(dataset)), test), test


def main(argv: list[str] | None = None) -> None:
    start = time.perf_counter()
    path, dataset = letters_data(__doc__, argv)
    out: dict[str, object] = {"data": path, "criterion": asdict(TaskCriterion())}
    tables: dict[str, list[dict[str, float]]] = {name: [] for name in SPLITS}
    splits = list(fold_splits(dataset))
    for name, _folds, fold, train, test in tqdm(splits, desc="calibrating", unit="fold"):
        judge = fit_letter_judge(dataset.subset(train))
        tables[name].append({"fold": fold, **calibrate(judge, dataset.subset(test), 0)})
    for name, rows in tables.items():
        out[name] = {
            "folds": rows,
            "mean": {k: round(float(np.mean([r[k] for r in rows])), 4) for k in KINDS},
            "min": {k: round(float(np.min([r[k] for r in rows])), 4) for k in KINDS},
        }
        print(name, "mean", out[name]["mean"], "min", out[name]["min"])
    out["wall_s"] = round(time.perf_counter() - start, 1)
    write_result("judge_calibration", out)


if __name__ == "__main__":
    main()
