"""Per-slot cost of every recogniser's stream: the FCN, the feature recogniser, the ensemble.

``OMP_NUM_THREADS=1 python -m benchmarks.bench_stream [--data PATH] [--fcn-widths 96,64]``
writes runs/bench/stream_latency.json (data: runs/data/letters.npz, else the quick reproduce's
letters). Each method is fitted on 120 episodes of the data set (the network for one epoch: an
update costs the same whatever its weights; the feature recogniser fully, since its features
are drawn from the data), then timed as ``bench_intent.latency``: one stream, one thread,
per-slot ``update`` around 100 and 1000 observed slots, p50 / p99, on a recorded episode and
on white noise around the channel means (the feature recogniser's worst case), and
``bench_intent.throughput`` for 1, 64 and 1024 streams per call. ``--fcn-widths`` adds
ensembles whose network has fewer filters and dense units (the default network has 128).
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.bench_intent import DEFAULT_DATA, _single_thread, latency, throughput
from benchmarks.bench_open_intent import LETTERS_DATA, first_match
from benchmarks.common import write_result
from modeswitch.data import Dataset, load_dataset
from modeswitch.intent import FCNConfig, IntentConfig, IntentRecogniser, TrainingConfig

TRAINING_EPISODES = 120
REPS = 40


def variants(widths: list[int]) -> dict[str, IntentConfig]:
    one_epoch = TrainingConfig(max_epochs=1)
    out = {m: IntentConfig(method=m, training=one_epoch) for m in ("fcn", "rocket", "ensemble")}
    for width in widths:
        network = FCNConfig(filters=width, dense_units=width)
        out[f"ensemble_fcn{width}"] = IntentConfig(
            method="ensemble", network=network, training=one_epoch
        )
    return out


def stream_input(dataset: Dataset) -> np.ndarray:
    """1010 slots (time, channels): the first episode repeated."""
    k = dataset.episodes[0].k
    return np.tile(k, (1, 1010 // k.shape[1] + 1))[:, :1010].T.astype(np.float32)


def measure(dataset: Dataset, configs: dict[str, IntentConfig], seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    train = dataset.subset(rng.permutation(len(dataset))[:TRAINING_EPISODES])
    x = stream_input(dataset)
    out = {}
    for name, config in configs.items():
        with _single_thread(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # one epoch: the validation warnings say so
            model = IntentRecogniser(config).fit(train, seed=seed)
            start = time.perf_counter()
            noise = rng.standard_normal(x.shape).astype(np.float32) * model.std_ + model.mean_
            timings = {
                "latency_us": latency(model, x, reps=REPS),
                # white noise around the channel means flips about half the feature
                # recogniser's indicators every slot: its worst case
                "latency_us_on_noise": latency(model, noise, reps=REPS),
                "throughput_slot_updates_per_s": throughput(model, dataset.n_channels),
            }
            out[name] = {**timings, "timed_s": round(time.perf_counter() - start, 1)}
        print(name, out[name]["latency_us"], out[name]["latency_us_on_noise"], flush=True)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="bench_stream", description=__doc__)
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--fcn-widths", default="", help="ensembles with narrower networks")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv or [])
    if not args.data.is_file() and args.data == DEFAULT_DATA:
        args.data = first_match(LETTERS_DATA) or args.data  # the quick reproduce's letters
    if not args.data.is_file():
        raise SystemExit(
            f"{args.data}: no data set; build it first with "
            "'modeswitch dataset build --task-set letters --out runs/data/letters.npz'"
        )
    dataset = load_dataset(args.data)
    widths = [int(w) for w in args.fcn_widths.split(",") if w]
    result = {
        "data": str(args.data),
        "channels": dataset.n_channels,
        "classes": len(dataset.classes),
        "load_average_before": list(os.getloadavg()),
        "methods": measure(dataset, variants(widths), args.seed),
        "load_average_after": list(os.getloadavg()),
    }
    print(write_result("stream_latency", result))


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
