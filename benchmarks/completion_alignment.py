"""How the task-space completion puts its matched remainders on the plan: chosen on inner splits.

The training episodes of one fold (``--folds 3 --fold 0``: fold 0 of the quick profile's
split; ``--folds 5``: the paper profile's) are cut 2/3 : 1/3
(``benchmarks.judge_selection.inner_splits``): the completions and the ``task`` judge are
fitted on the bank, ``--letters`` letters of the other third are completed at 10, 30, 50, 70
and 90 % observed with the right intention and the estimated horizon, on the simulated Panda,
once per ``TaskSpaceConfig.alignment`` (the other settings the defaults), or once per
variant of ``--variants``, a JSON list of ``TaskSpaceConfig`` settings over the defaults
(``'[{"height_tolerance_m": null}, {}]'``). The held-out fold is never read. ``python -m
benchmarks.completion_alignment [--data PATH] [--letters N] [--folds N --fold K] [--variants
JSON]``; writes runs/bench/completion_alignment_<folds>folds_fold<fold>.json (failure rates of
both criteria per variant, and the reasons of the ``strict`` failures). About 1-3 minutes on
two cores per variant of 60 letters.
"""

from __future__ import annotations

import argparse
import json
import re
import time
from collections import Counter
from dataclasses import replace

import numpy as np

from benchmarks.common import write_result
from benchmarks.judge_selection import inner_splits
from modeswitch.data import load_dataset
from modeswitch.experiments.completions import CompletionStudy, _run_jobs, fit_letter_judge
from modeswitch.trajectory.execution import failure_table
from modeswitch.trajectory.task_space import ALIGNMENTS, TaskSpaceCompletion, TaskSpaceConfig

PCT = (10, 30, 50, 70, 90)
QUICK_FOLDS = 3


def strict_reasons(rows: list[dict]) -> dict[str, int]:
    """How often each kind of ``strict`` failure occurred (numbers left out of the reason)."""
    kinds = Counter(
        re.sub(r"[0-9.]+", "N", reason) for row in rows for reason in row["strict"]["reasons"]
    )
    return dict(sorted(kinds.items()))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="runs/data/letters.npz")
    parser.add_argument("--letters", type=int, default=60)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--folds", type=int, default=QUICK_FOLDS, help="3: quick, 5: paper")
    parser.add_argument("--fold", type=int, default=0)
    parser.add_argument("--variants", default=None, help="JSON list of TaskSpaceConfig settings")
    args = parser.parse_args(argv)
    variants = (
        {json.dumps(v, sort_keys=True): v for v in json.loads(args.variants)}
        if args.variants
        else {a: {"alignment": a} for a in ALIGNMENTS}
    )
    start = time.perf_counter()
    dataset = load_dataset(args.data)
    _folds, _fold, bank, judged = next(
        s for s in inner_splits(dataset) if s[0] == args.folds and s[1] == args.fold
    )
    letters = np.random.default_rng(0).choice(judged, size=args.letters, replace=False)
    letters.sort()
    train = dataset.subset(bank)
    judge = fit_letter_judge(train)
    base = TaskSpaceConfig()
    models = {
        name: TaskSpaceCompletion(replace(base, **settings)).fit(train, progress=False)
        for name, settings in variants.items()
    }
    jobs = {
        (a, p): (
            "task_space",
            m,
            dataset,
            CompletionStudy(letters, (p,), 0),
            judge,
            bank,
            None,
            None,
            False,
        )
        for a, m in models.items()
        for p in PCT
    }
    done = _run_jobs(jobs, args.workers, True)
    out: dict[str, object] = {
        "data": args.data,
        "split": {"folds": args.folds, "fold": args.fold},
        "bank": len(bank),
        "letters": len(letters),
        "observation_pct": list(PCT),
    }
    for a in variants:
        rows = [r for p in PCT for r in done[(a, p)]]
        out[a] = {
            **{c: failure_table(rows, c) for c in ("task", "strict")},
            "strict_reasons": strict_reasons(rows),
        }
        for c in ("task", "strict"):
            print(a, c, [round(f, 3) for f in out[a][c]["failure_rate"]])  # type: ignore[index]
    out["wall_s"] = round(time.perf_counter() - start, 1)
    write_result(f"completion_alignment_{args.folds}folds_fold{args.fold}", out)


if __name__ == "__main__":
    main()
