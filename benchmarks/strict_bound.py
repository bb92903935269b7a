"""How much of the operator's remainder an early prefix can tell: a bound on ``strict``.

``strict`` asks a completion to reproduce the operator's own remainder (symmetric Hausdorff
within 10 % of the letter's size). The second human, its floor, keeps the writer's style (size,
slant, aspect, rotation, glyph deformation), which an early prefix does not show: at 5 %
observed the pen has not yet touched the paper in most letters. For a letter whose prefix holds
no ink, a completion knows the class, the pen's position at the hand-over and the time, no
more; whatever it draws is one guess for every letter with that prefix. This benchmark measures,
per class and observation, the best such guess among the remainders of the training letters
(each moved to start at the operator's pen), chosen in hindsight on the judged letters
themselves (so an optimistic estimate): the share of letters it reproduces within the
tolerance. One minus that share is about the least ``strict`` failure any completion can have on
letters without ink; beside it the share of prefixes that hold ink at all.

``python -m benchmarks.strict_bound [--data PATH]``: fold 0 of the quick (3-fold) and paper
(5-fold) splits of the default data set, the guesses from the training episodes, the judged
letters the held-out ones; writes runs/bench/strict_bound.json. About 2 minutes on one core.
"""

from __future__ import annotations

import time

import numpy as np
from tqdm import tqdm

from benchmarks.common import write_result
from benchmarks.judge_calibration import fold_splits, letters_data
from modeswitch.data import Dataset
from modeswitch.trajectory.completion_check import CompletionTolerance, hausdorff
from modeswitch.trajectory.evaluate import prefix_length

PCT = (5, 10, 20, 30, 50)


def remainder(dataset: Dataset, index: int, pct: int) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """The pen at the hand-over (2,), the remaining pen-down path (N, 2), the letter's size and
    whether the prefix holds ink."""
    episode = dataset.episodes[index]
    switch = prefix_length(episode.length, pct / 100)
    pen, xy = np.asarray(episode.pen_down, dtype=bool), episode.ee[:2]
    size = float(np.max(np.ptp(xy[:, pen], axis=1)))
    return xy[:, switch - 1], xy[:, switch:][:, pen[switch:]].T, size, bool(pen[:switch].any())


def best_guess(
    dataset: Dataset, guesses: np.ndarray, judged: np.ndarray, pct: int, tolerance: float
) -> dict[str, float]:
    """The share of ``judged`` (one class) that the best one of ``guesses`` reproduces, over
    all of them and over those whose prefix holds no ink."""
    targets = [remainder(dataset, int(i), pct) for i in judged]
    hits = np.zeros((len(guesses), len(targets)), dtype=bool)
    for a, j in enumerate(guesses):
        start, path, _, _ = remainder(dataset, int(j), pct)
        for b, (pen, truth, size, _) in enumerate(targets):
            hits[a, b] = hausdorff(path - start + pen, truth) <= tolerance * size
    inkless = np.array([not t[3] for t in targets])
    return {
        "letters": len(targets),
        "with_ink": int((~inkless).sum()),
        "best_share": float(hits.mean(axis=1).max()),
        "best_share_without_ink": float(hits[:, inkless].mean(axis=1).max())
        if inkless.any()
        else float("nan"),
    }


def pooled(rows: list[dict[str, float]]) -> dict[str, float]:
    letters = sum(r["letters"] for r in rows)
    inkless = [(r["letters"] - r["with_ink"], r["best_share_without_ink"]) for r in rows]
    without = sum(n for n, _ in inkless)
    return {
        "prefix_with_ink": round(sum(r["with_ink"] for r in rows) / letters, 4),
        "least_failure": round(1 - sum(r["letters"] * r["best_share"] for r in rows) / letters, 4),
        "least_failure_without_ink": round(1 - sum(n * s for n, s in inkless if n) / without, 4)
        if without
        else None,
    }


def main(argv: list[str] | None = None) -> None:
    start = time.perf_counter()
    path, dataset = letters_data(__doc__, argv)
    tolerance = CompletionTolerance().relative_deviation
    labels = np.array([e.label for e in dataset.episodes])
    out: dict[str, object] = {"data": path, "relative_deviation": tolerance, "pct": list(PCT)}
    splits = [s for s in fold_splits(dataset) if s[2] == 0]
    for name, _folds, _fold, train, test in tqdm(splits, desc="splits", unit="split"):
        table = {}
        for pct in PCT:
            rows = [
                best_guess(
                    dataset, train[labels[train] == c], test[labels[test] == c], pct, tolerance
                )
                for c in dataset.classes
            ]
            table[str(pct)] = pooled(rows)
            print(name, pct, table[str(pct)], flush=True)
        out[name] = table
    out["wall_s"] = round(time.perf_counter() - start, 1)
    write_result("strict_bound", out)


if __name__ == "__main__":
    main()
