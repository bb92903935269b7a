"""Intention recogniser benchmark: streaming latency and throughput, accuracy against baselines.

``python -m benchmarks.bench_intent [--data PATH] [--folds 5] [--skip-baselines]`` (or
``make bench``). Writes runs/bench/intent.json and runs/bench/intent.md (markdown tables).

- Latency: one stream, one thread, per-slot ``update`` time around observation lengths 100 and
  1000 slots (p50/p99 over repeated runs); it must not grow with the length.
- Throughput: slot-updates per second for 1, 64 and 1024 streams updated in one call.
- Accuracy: our k-fold CV and each baseline (see modeswitch.intent.baselines) on the same folds,
  the same held-out episodes and the same prefixes (10 %, ..., 100 % of each episode). Baselines
  named ``*_per_pct`` also know which fraction of the task a prefix is (a reference, not a
  streaming method); the others have the same information as our recogniser.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.common import BENCH_DIR, write_result
from modeswitch.atomic import atomic_open, write_json
from modeswitch.data import load_dataset
from modeswitch.intent import (
    OBSERVATION_PCT,
    IntentConfig,
    IntentRecogniser,
    TrainingConfig,
    cross_validate,
    stratified_folds,
)
from modeswitch.intent.baselines import (
    BASELINES,
    GRID_BASELINES,
    PER_PCT_BASELINES,
    evaluate_baseline,
)

DEFAULT_DATA = Path(os.environ.get("MODESWITCH_INTENT_DATA", "runs/data/letters.npz"))


def _single_thread() -> Any:
    torch.set_num_threads(1)
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1)


def latency(model: Any, stream_input: np.ndarray, reps: int = 200) -> dict[str, Any]:
    """Per-slot latency (microseconds) of one stream at about 100 and 1000 observed slots."""
    windows = {"100": range(90, 110), "1000": range(990, 1010)}
    samples: dict[str, list[float]] = {k: [] for k in windows}
    stream = model.stream(1)
    with _single_thread():
        for _ in range(reps):
            stream.reset()
            for t in range(1010):
                start = time.perf_counter_ns()
                stream.update(stream_input[t : t + 1])
                elapsed = (time.perf_counter_ns() - start) / 1e3
                for key, window in windows.items():
                    if t in window:
                        samples[key].append(elapsed)
    return {
        f"length_{k}": {
            "p50_us": round(float(np.percentile(v, 50)), 2),
            "p99_us": round(float(np.percentile(v, 99)), 2),
            "samples": len(v),
        }
        for k, v in samples.items()
    }


def throughput(
    model: Any, n_channels: int, streams: tuple[int, ...] = (1, 64, 1024), seconds: float = 1.0
) -> dict[str, float]:
    """Slot-updates per second when ``n`` streams are updated in one call (one thread)."""
    out = {}
    rng = np.random.default_rng(0)
    with _single_thread():
        for n in streams:
            stream = model.stream(n)
            x = rng.standard_normal((n, n_channels)).astype(np.float32)
            calls, start = 0, time.perf_counter()
            while time.perf_counter() - start < seconds:
                stream.update(x)
                calls += 1
            out[str(n)] = round(n * calls / (time.perf_counter() - start), 1)
    return out


def markdown(result: dict[str, Any]) -> str:
    pct = result["observation_pct"]
    lines = [
        "### Intention recogniser: accuracy (%) on held-out episodes, mean ± std over "
        f"{result['folds']} folds",
        "",
        "| method | information | " + " | ".join(f"{p:g} %" for p in pct) + " |",
        "|---" * (len(pct) + 2) + "|",
    ]
    for name, acc in result["accuracy"].items():
        cells = [
            f"{100 * m:.1f} ± {100 * s:.1f}" for m, s in zip(acc["mean"], acc["std"], strict=True)
        ]
        lines.append(f"| {name} | {_information(name)} | " + " | ".join(cells) + " |")
    lat = result["latency_us"]
    lines += [
        "",
        "### Streaming recogniser, one thread",
        "",
        "| observation length | p50 (µs) | p99 (µs) |",
        "|---|---|---|",
    ]
    lines += [
        f"| {k.split('_')[1]} slots | {v['p50_us']} | {v['p99_us']} |" for k, v in lat.items()
    ]
    lines += ["", "| streams per call | slot-updates/s |", "|---|---|"]
    lines += [f"| {n} | {v:,.0f} |" for n, v in result["throughput_slot_updates_per_s"].items()]
    lines += ["", "| stage | seconds |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in result["timings_s"].items()]
    return "\n".join(lines) + "\n"


def _information(name: str) -> str:
    if name in PER_PCT_BASELINES:
        return "knows x"
    if name in GRID_BASELINES:
        return "knows the grid"
    return "streaming"


def _summary(rows: np.ndarray) -> dict[str, list[float]]:
    std = rows.std(axis=0, ddof=1) if len(rows) > 1 else np.zeros(rows.shape[1])
    return {
        "mean": [round(float(v), 4) for v in rows.mean(axis=0)],
        "std": [round(float(v), 4) for v in std],
        "per_fold": [[round(float(v), 4) for v in r] for r in rows],
    }


def _our_accuracy(
    args: argparse.Namespace, dataset: Any, timings: dict[str, float]
) -> tuple[np.ndarray, list[int], Any]:
    """Our CV accuracy (folds, pct), epochs per fold, and a model for the latency runs."""
    if args.ours_results is None:
        start = time.perf_counter()
        ours = cross_validate(
            dataset,
            IntentConfig(training=TrainingConfig(max_epochs=args.max_epochs)),
            folds=args.folds,
            seed=args.seed,
            keep_models=True,
            source=f"bench on {args.data}",
        )
        timings["modeswitch_cv"] = round(time.perf_counter() - start, 1)
        return ours.accuracy, [d["epochs"] for d in ours.info["fold_details"]], ours.models[0]
    saved = json.loads(args.ours_results.read_text())
    if (saved.get("folds"), saved.get("seed"), saved.get("mode")) != (
        args.folds,
        args.seed,
        "cross-validation",
    ):
        raise SystemExit(f"{args.ours_results}: not a {args.folds}-fold CV with seed {args.seed}")
    timings["modeswitch_cv (from file)"] = saved.get("train_seconds_total", float("nan"))
    epochs = [d["epochs"] for d in saved.get("fold_details", [])]
    return np.array(saved["accuracy_per_fold"]), epochs, _timing_model(args, dataset)


def _timing_model(args: argparse.Namespace, dataset: Any) -> Any:
    """The model whose streaming cost is measured: --model, else the default architecture
    trained for one epoch (the cost of an update does not depend on the weights' values)."""
    if args.model is not None:
        return IntentRecogniser.load(args.model)
    subset = dataset.subset(np.arange(min(len(dataset), 64)))
    return IntentRecogniser(IntentConfig(training=TrainingConfig(max_epochs=1))).fit(
        subset, seed=args.seed
    )


def baseline_accuracy(
    name: str, dataset: Any, test_folds: list[np.ndarray], args: argparse.Namespace
) -> np.ndarray:
    """(folds, pct) accuracy of one baseline; each fold is cached under ``args.cache`` (JSON
    keyed by the data file, seed and settings), so an interrupted run resumes."""
    rows = []
    for f, test_idx in enumerate(test_folds):
        cache = _cache_file(args, name, f)
        if cache is not None and cache.is_file():
            rows.append(np.array(json.loads(cache.read_text())["accuracy"]))
            print(f"  {name} fold {f} (cached {cache}): {np.round(100 * rows[-1], 1).tolist()}")
            continue
        train_idx = np.setdiff1d(np.arange(len(dataset)), test_idx)
        started = time.perf_counter()
        rows.append(
            evaluate_baseline(
                name,
                dataset.subset(train_idx),
                dataset.subset(test_idx),
                OBSERVATION_PCT,
                args.baseline_points,
                args.seed + f,
                dtw_stride=args.dtw_stride,
            )
        )
        if cache is not None:
            write_json(
                cache,
                {
                    "baseline": name,
                    "fold": f,
                    "accuracy": rows[-1].tolist(),
                    "seconds": round(time.perf_counter() - started, 1),
                },
            )
        print(f"  {name} fold {f}: {np.round(100 * rows[-1], 1).tolist()}")
    return np.array(rows)


def _cache_file(args: argparse.Namespace, name: str, fold: int) -> Path | None:
    if args.cache is None:
        return None
    key = (
        f"{Path(args.data).stem}_k{args.folds}_s{args.seed}_p{args.baseline_points}"
        f"_d{args.dtw_stride}"
    )
    return Path(args.cache) / key / f"{name}_fold{fold}.json"


def run(args: argparse.Namespace, baselines: tuple[str, ...]) -> dict[str, Any]:
    data, folds, seed, points = args.data, args.folds, args.seed, args.baseline_points
    dataset = load_dataset(data)
    timings: dict[str, float] = {}
    accuracy: dict[str, Any] = {}
    test_folds = stratified_folds(dataset.labels, folds, seed)
    for name in baselines:
        start = time.perf_counter()
        accuracy[name] = _summary(baseline_accuracy(name, dataset, test_folds, args))
        timings[name] = round(time.perf_counter() - start, 1)
    our_rows, epochs, model = _our_accuracy(args, dataset, timings)
    accuracy = {"modeswitch": _summary(our_rows), **accuracy}
    episode = dataset.episodes[0]
    stream_input = np.tile(episode.k.T, (1010 // episode.length + 1, 1))[:1010]
    return {
        "data": str(data),
        "episodes": len(dataset),
        "channels": dataset.n_channels,
        "classes": list(dataset.classes),
        "folds": folds,
        "seed": seed,
        "observation_pct": list(OBSERVATION_PCT),
        "baseline_points": points,
        "dtw_stride": args.dtw_stride,
        "accuracy": accuracy,
        "epochs_per_fold": epochs,
        "load_average_before_latency": list(os.getloadavg()),
        "latency_us": latency(model, stream_input.astype(np.float32)),
        "throughput_slot_updates_per_s": throughput(model, dataset.n_channels),
        "timings_s": timings,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="bench_intent", description=__doc__)
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--folds", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-epochs", type=int, default=TrainingConfig().max_epochs)
    parser.add_argument(
        "--baseline-points",
        type=int,
        default=100,
        help="per-pct baselines resample a 100 %% prefix to this many points",
    )
    parser.add_argument("--dtw-stride", type=int, default=1, help="dtw_1nn uses every n-th slot")
    parser.add_argument("--baselines", default=",".join(BASELINES))
    parser.add_argument("--skip-baselines", action="store_true")
    parser.add_argument(
        "--cache",
        type=Path,
        default=BENCH_DIR / "intent_baselines",
        help="per-fold baseline results (resume); 'none' to disable",
    )
    parser.add_argument(
        "--ours-results",
        type=Path,
        default=None,
        help="reuse our CV from 'intent eval --out' (same folds and seed); "
        "read after the baselines have run",
    )
    parser.add_argument(
        "--model",
        type=Path,
        default=None,
        help="model file for the latency runs (with --ours-results)",
    )
    args = parser.parse_args(argv or [])
    if not args.data.is_file():
        raise SystemExit(
            f"{args.data}: no data set; build it first with "
            "'modeswitch dataset build --task-set letters "
            "--out runs/data/letters.npz'"
        )
    if args.cache is not None and str(args.cache) == "none":
        args.cache = None
    baselines = () if args.skip_baselines else tuple(b for b in args.baselines.split(",") if b)
    started = time.perf_counter()
    result = run(args, baselines)
    result["timings_s"]["total"] = round(time.perf_counter() - started, 1)
    write_result("intent", result)
    table = markdown(result)
    with atomic_open(BENCH_DIR / "intent.md") as handle:
        handle.write(table)
    print(table)


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
