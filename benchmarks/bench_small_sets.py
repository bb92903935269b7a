"""The intent recogniser with its defaults on small real recordings shipped with aeon.

Protocol: fit on the archive's train split, score prefixes of the test split at 10..100 %.
Writes runs/bench/intent_small_sets.json. Needs the bench extra (aeon).

    OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.bench_small_sets
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np
import torch

from modeswitch.atomic import write_json
from modeswitch.data import Dataset, Episode
from modeswitch.intent import IntentConfig, IntentRecogniser
from modeswitch.intent.evaluate import correct_at_observation

PCT = (10, 20, 30, 40, 50, 60, 70, 80, 90, 100)


def aeon_dataset(name: str, split: str) -> Dataset:
    from aeon.datasets import load_basic_motions, load_gunpoint

    loader = {"GunPoint": load_gunpoint, "BasicMotions": load_basic_motions}[name]
    x, y = loader(split=split)
    episodes = [
        Episode(
            label=str(label),
            k=series.astype(float),
            t=np.arange(series.shape[1]) * 0.01,
            slot_period_s=0.01,
            operator="archive",
            seed=i,
        )
        for i, (series, label) in enumerate(zip(x, y, strict=True))
    ]
    return Dataset(
        episodes,
        tuple(f"c{i}" for i in range(x.shape[1])),
        tuple(sorted({str(label) for label in y})),
    )


def main() -> None:
    torch.set_num_threads(1)
    rows = {}
    for name in ("GunPoint", "BasicMotions"):
        train, test = aeon_dataset(name, "train"), aeon_dataset(name, "test")
        start = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            model = IntentRecogniser(IntentConfig()).fit(train, seed=0, progress=False)
        correct = correct_at_observation(model.belief_trajectories(test), test.labels, PCT)
        rows[name] = {
            "train_episodes": len(train),
            "test_episodes": len(test),
            "accuracy": [round(float(a), 3) for a in correct.mean(axis=0)],
            "epochs": model.training_info_["epochs"],
            "best_epoch": model.training_info_["best_epoch"],
            "fit_s": round(time.perf_counter() - start, 1),
            "warnings": [str(w.message) for w in caught],
        }
        print(name, rows[name]["accuracy"], f"{rows[name]['fit_s']} s")
    out = Path("runs/bench/intent_small_sets.json")
    write_json(out, {"observation_pct": list(PCT), "sets": rows})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
