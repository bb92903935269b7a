"""The paper profile's completion study for the default method, without the rest of the profile.

Fold 0 of the paper profile's 5 folds (seed 0); the task-space completion and the task criterion
fitted on the other 480 episodes; 120 held-out letters at 10..90 % observed; the second human
beside it; the calibration table and the duration error. ``python -m
benchmarks.completion_paper_fold`` after ``modeswitch dataset build --task-set letters --samples
600 --seed 0 --out runs/data/letters.npz`` (or ``--data`` a reproduce run's
``stages/dataset-*/dataset.npz``; ``--no-second-human`` leaves out the floor, which does not
depend on the completion: half the time); writes runs/bench/completion_paper_fold.json.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.common import write_result
from modeswitch.data import load_dataset
from modeswitch.experiments.completions import (
    SECOND_HUMAN,
    CompletionStudy,
    _run_jobs,
    calibrate,
    duration_errors,
    fit_letter_judge,
)
from modeswitch.experiments.intent_stage import fold_indices
from modeswitch.trajectory.execution import failure_table
from modeswitch.trajectory.task_space import TaskSpaceCompletion

PCT = (10, 20, 30, 40, 50, 60, 70, 80, 90)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="runs/data/letters.npz")
    parser.add_argument("--no-second-human", action="store_true")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    dataset = load_dataset(args.data)
    test = fold_indices(dataset, 5, 0)[0]
    train = np.setdiff1d(np.arange(len(dataset)), test)
    model = TaskSpaceCompletion().fit(dataset.subset(train), progress=False)
    judge = fit_letter_judge(dataset.subset(train))
    runs = {"task_space": model, **({} if args.no_second_human else {SECOND_HUMAN: None})}
    jobs = {
        # a worker's job: kind, predictor, data, study, judge, training episodes, intentions,
        # re-plans (None: the right intention, nothing re-planned), progress
        (name, p): (
            name,
            m,
            dataset,
            CompletionStudy(test, (p,), 0),
            judge,
            train,
            None,
            None,
            False,
        )
        for name, m in runs.items()
        for p in PCT
    }
    done = _run_jobs(jobs, 2, True)
    out = {
        "data": args.data,
        "calibration": calibrate(judge, dataset.subset(test), 0),
        "episodes": len(test),
        "duration_mae_pct_of_remaining": duration_errors(
            model, dataset, CompletionStudy(test, PCT, 0)
        ),
    }
    for name in runs:
        rows = [r for p in PCT for r in done[(name, p)]]
        out[name] = {c: failure_table(rows, c) for c in ("task", "strict")}
    out["wall_s"] = round(time.perf_counter() - start, 1)
    write_result("completion_paper_fold", out)


if __name__ == "__main__":
    main()
