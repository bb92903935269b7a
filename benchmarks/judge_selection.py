"""How the ``task`` criterion's settings were chosen: on inner splits of the training episodes.

Each of the 8 training sets of the quick (3-fold) and paper (5-fold) cross-validation splits of
the default data set is cut into a bank (2/3, the judge is fitted on it) and letters to judge
(1/3: genuine, with the operator-skill slip drawn from another seed, and swapped); the held-out
folds are never read. For each candidate ``TaskCriterion`` the mean and the smallest value over
the 8 of (genuine accepted, slips rejected, swapped rejected). The default is the candidate with
the largest smaller one of the first two means. ``python -m benchmarks.judge_selection [--data
PATH]``; writes runs/bench/judge_selection.json. About 10 minutes on one core.
"""

from __future__ import annotations

import time
from dataclasses import asdict

import numpy as np
from tqdm import tqdm

from benchmarks.common import write_result
from benchmarks.judge_calibration import KINDS, fold_splits, letters_data
from modeswitch.data import Dataset
from modeswitch.experiments.completions import calibrate, episode_ink
from modeswitch.trajectory.criteria import LetterJudge, TaskCriterion

CANDIDATES = {
    "nearest, 98th; box 99.5 %": TaskCriterion(
        shape_neighbours=1, percentile=98.0, placement_level=0.995, slip_percentile=None
    ),
    "nearest, 98th; box 99.9 %": TaskCriterion(
        shape_neighbours=1, percentile=98.0, placement_level=0.999, slip_percentile=None
    ),
    "3 nearest, 98th; box 99.9 %": TaskCriterion(
        percentile=98.0, placement_level=0.999, slip_percentile=None
    ),
    "3 nearest, 99th; box 99.9 %; change point 99th (default)": TaskCriterion(),
    "3 nearest, 99.5th; box 99.9 %; change point 99.5th": TaskCriterion(
        percentile=99.5, slip_percentile=99.5
    ),
    "3 nearest, 100th; box 99.9 %; change point 99th": TaskCriterion(percentile=100.0),
}


def inner_splits(dataset: Dataset, seed: int = 0):
    """(folds, fold, bank, judged) episode indices of each training set, cut 2/3 : 1/3."""
    for _name, folds, fold, train, _test in fold_splits(dataset):
        order = np.random.default_rng([seed, folds, fold]).permutation(train)
        cut = len(train) // 3
        yield folds, fold, np.sort(order[cut:]), np.sort(order[:cut])


def main(argv: list[str] | None = None) -> None:
    start = time.perf_counter()
    path, dataset = letters_data(__doc__, argv)
    splits = list(inner_splits(dataset))
    rows: dict[str, list[dict[str, float]]] = {name: [] for name in CANDIDATES}
    for folds, fold, bank, judged in tqdm(splits, desc="inner splits", unit="split"):
        train = dataset.subset(bank)
        inks, labels = [episode_ink(e) for e in train], [e.label for e in train]
        for name, criterion in CANDIDATES.items():
            judge = LetterJudge(criterion).fit(inks, labels)
            table = calibrate(judge, dataset.subset(judged), 100 + fold)
            rows[name].append({"folds": folds, "fold": fold, **table})
    out: dict[str, object] = {"data": path, "candidates": {}}
    for name, found in rows.items():
        mean = {k: round(float(np.mean([r[k] for r in found])), 4) for k in KINDS}
        low = {k: round(float(np.min([r[k] for r in found])), 4) for k in KINDS}
        out["candidates"][name] = {
            "criterion": asdict(CANDIDATES[name]),
            "mean": mean,
            "min": low,
            "splits": found,
        }
        print(f"{name}: mean {mean} min {low}")
    means = {n: c["mean"] for n, c in out["candidates"].items()}
    out["chosen"] = max(
        means, key=lambda n: min(means[n]["genuine_accepted"], means[n]["slip_rejected"])
    )
    out["wall_s"] = round(time.perf_counter() - start, 1)
    print("chosen:", out["chosen"])
    write_result("judge_selection", out)


if __name__ == "__main__":
    main()
