"""Trajectory predictors against the baselines on the same folds; prediction latency; training time.

``python -m benchmarks.run bench_trajectory``. Data: $MODESWITCH_BENCH_DATA, else
runs/data/letters.npz, else (marked in the result) the synthetic family. Folds:
$MODESWITCH_BENCH_FOLDS (default 5). With $MODESWITCH_BENCH_TRAJECTORY_RESULTS naming the JSON
that ``modeswitch trajectory eval --baselines --out FILE`` wrote on the same data, the
cross-validation is read from it instead of being run again. Writes runs/bench/trajectory.json.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.common import write_result
from modeswitch.data import load_dataset
from modeswitch.trajectory import (
    BASELINES,
    PredictorConfig,
    TrajectoryPredictor,
    cross_validate,
)
from modeswitch.trajectory.evaluate import prefix_length
from modeswitch.trajectory.synthetic import synthetic_dataset
from modeswitch.trajectory.task_space import TaskSpaceCompletion

DEFAULT_DATA = Path("runs/data/letters.npz")
LATENCY_REPEATS = 300


def _dataset() -> tuple[Any, str]:
    path = Path(os.environ.get("MODESWITCH_BENCH_DATA", DEFAULT_DATA))
    if path.is_file():
        return load_dataset(path), str(path)
    return synthetic_dataset(n_per_class=50, seed=0), "synthetic (no data set file found)"


def _latency(
    predictor: Any, dataset: Any, oracle: bool, repeats: int = LATENCY_REPEATS
) -> dict[str, float]:
    """Per-call latency of predicting one remainder from a 50 % prefix, one thread."""
    times = []
    episodes = dataset.episodes
    for i in range(repeats):
        episode = episodes[i % len(episodes)]
        switch = prefix_length(episode.length, 0.5)
        horizon = episode.length - switch if oracle else None
        start = time.perf_counter()
        predictor.predict(episode.k[:, :switch], episode.label, horizon)
        times.append(time.perf_counter() - start)
    ms = np.array(times[10:]) * 1000
    return {
        "p50_ms": round(float(np.percentile(ms, 50)), 3),
        "p99_ms": round(float(np.percentile(ms, 99)), 3),
    }


def _latencies(dataset: Any) -> dict[str, Any]:
    torch.set_num_threads(1)
    out = {}
    for arch in ("lstm", "cnn"):
        predictor = TrajectoryPredictor(arch=arch, max_epochs=1).fit(dataset, progress=False)
        out[arch] = {
            "oracle": _latency(predictor, dataset, True),
            "estimated": _latency(predictor, dataset, False),
        }
    for name, cls in BASELINES.items():
        out[name] = {"oracle": _latency(cls().fit(dataset), dataset, True)}
    if all(f"q{i}" in dataset.channels for i in range(1, 8)):
        # forward kinematics of the prefix, the match, inverse kinematics of the plan
        task_space = TaskSpaceCompletion().fit(dataset, progress=False)
        out["task_space"] = {
            "oracle": _latency(task_space, dataset, True, 60),
            "estimated": _latency(task_space, dataset, False, 60),
        }
    return out


def _verdict(results: dict[str, Any]) -> dict[str, Any]:
    methods = results["methods"]
    baselines = [m for m in methods if m in BASELINES]
    best = np.min([methods[m]["test_rrmse_pct"] for m in baselines], axis=0)
    return {
        f"{arch}_beats_best_baseline": (np.array(methods[arch]["test_rrmse_pct"]) < best).tolist()
        for arch in ("lstm", "cnn")
    } | {"best_baseline_test_rrmse_pct": best.round(4).tolist()}


def main() -> None:
    dataset, source = _dataset()
    folds = int(os.environ.get("MODESWITCH_BENCH_FOLDS", "5"))
    torch.set_num_threads(2)
    reuse = os.environ.get("MODESWITCH_BENCH_TRAJECTORY_RESULTS")
    if reuse:
        results = json.loads(Path(reuse).read_text())
        cv_time = results.get("wall_time_s")
    else:
        methods: dict[str, Any] = {
            arch: (lambda a=arch: TrajectoryPredictor(PredictorConfig(arch=a)))
            for arch in ("lstm", "cnn")
        }
        methods.update(BASELINES)
        start = time.perf_counter()
        results = cross_validate(dataset, methods, folds=folds, seed=0)
        cv_time = round(time.perf_counter() - start, 1)
    write_result(
        "trajectory",
        {
            "data": source,
            "episodes": len(dataset),
            "cross_validation": results,
            "cross_validation_wall_s": cv_time,
            "cross_validation_reused_from": reuse,
            "goal": _verdict(results),
            "latency_one_thread": _latencies(dataset),
            "training_threads": results.get("torch_threads") if reuse else 2,
        },
    )


if __name__ == "__main__":
    main()
