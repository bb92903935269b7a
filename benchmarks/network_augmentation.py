"""Does augmenting the network's training batches make it a better member of the ensemble?

``OMP_NUM_THREADS=1 python -m benchmarks.network_augmentation [--sets GunPoint,LASA-4/3]
[--seeds 5] [--variants default,scale,...]`` fits, per set of the open benchmark and seed
(0, 1000, ...), the network alone with each augmentation setting and the feature recogniser
once, scores the test prefixes at 10 .. 100 % as ``bench_open_intent`` does, and averages the
network's probabilities with the feature recogniser's (the default ensemble's rule). Beside
them streaming MiniRocket, fitted with the same seeds. Writes
``runs/bench/network_augmentation.json``: per set and row, the mean accuracy over seeds and
the lengths from 30 % where it is below streaming MiniRocket (issue 15's goal). Every fit's
beliefs are kept in ``runs/bench/network_augmentation_units/``, named by a digest of the
member, seed, settings and data; ``--resume`` reuses those whose name matches.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from benchmarks import bench_open_intent as open_bench
from benchmarks.common import BENCH_DIR, write_result
from modeswitch.atomic import atomic_path
from modeswitch.intent import IntentConfig, IntentRecogniser, TrainingConfig
from modeswitch.intent.evaluate import prefix_lengths

UNITS = BENCH_DIR / "network_augmentation_units"
VARIANTS: dict[str, dict[str, float]] = {
    "default": {},
    "scale": {"augment_scale": 0.1},
    "noise": {"augment_noise": 0.1},
    "warp": {"augment_warp": 0.1},
    "all": {"augment_scale": 0.1, "augment_noise": 0.05, "augment_warp": 0.1},
    "all2": {"augment_scale": 0.2, "augment_noise": 0.1, "augment_warp": 0.2},
}


def beliefs_at_cuts(model: IntentRecogniser, split: open_bench.Split) -> np.ndarray:
    """(test series, observation lengths, classes) beliefs at the benchmark's cuts."""
    beliefs = model.belief_trajectories(split.test)
    cuts = prefix_lengths(split.test.lengths, open_bench.PCT)
    return np.stack(
        [np.stack([b[n - 1] for n in row]) for b, row in zip(beliefs, cuts, strict=True)]
    )


def member(method: str, training: dict[str, float]) -> IntentConfig:
    return IntentConfig(method=method, training=TrainingConfig(**training))


def fit_member(split: open_bench.Split, params: IntentConfig, seed: int) -> np.ndarray:
    open_bench.one_thread()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the small validation split's, on GunPoint
        model = IntentRecogniser(params).fit(split.train, seed=seed)
    return beliefs_at_cuts(model, split)


def unit_name(member: str, seed: int, settings: dict[str, Any], data: str) -> str:
    """A unit's file name: what its fit depends on, the code aside (the member, the seed, the
    complete settings and a digest of the split's series)."""
    key = json.dumps({"member": member, "seed": seed, "settings": settings, "data": data})
    return f"{member}.{seed}.{hashlib.sha1(key.encode()).hexdigest()[:12]}.npz"


def unit(path: Path, make: Any, resume: bool) -> np.ndarray:
    if resume and path.is_file():
        with np.load(path, allow_pickle=False) as saved:
            return saved["a"]
    array = np.asarray(make())
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, a=array)
    return array


def shortfall(accuracy: np.ndarray, baseline: np.ndarray) -> dict[str, float]:
    """The lengths from 30 % where ``accuracy`` is below the baseline, and by how much."""
    return {
        str(pct): round(float(baseline[j] - accuracy[j]), 4)
        for j, pct in enumerate(open_bench.PCT)
        if pct >= open_bench.GOAL_STREAMING_FROM_PCT and accuracy[j] < baseline[j] - open_bench.TIE
    }


def run_set(
    name: str, variants: list[str], seeds: list[int], bar: tqdm, resume: bool
) -> dict[str, Any]:
    split = open_bench.set_splits(name, None)[0]
    labels = split.test.labels[:, None]
    folder = UNITS / name.replace("/", "_")
    data = open_bench.split_digest(split)

    def accuracy(beliefs: list[np.ndarray]) -> np.ndarray:
        return np.mean([b.argmax(-1) == labels for b in beliefs], axis=0).mean(axis=0)

    def fitted(name: str, seed: int, settings: dict[str, Any], make: Any) -> np.ndarray:
        out = unit(folder / unit_name(name, seed, settings, data), make, resume)
        bar.update()
        return out

    def fitted_member(params: IntentConfig, seed: int) -> np.ndarray:
        return fitted(
            params.method, seed, params.to_dict(), lambda: fit_member(split, params, seed)
        )

    smr = open_bench.static_settings()
    streaming = [
        fitted("smr", s, smr, lambda s=s: open_bench.minirocket_streaming(split, s).correct)
        for s in seeds
    ]
    rocket = [fitted_member(member("rocket", {}), s) for s in seeds]
    baseline = np.mean(streaming, axis=0).mean(axis=0)
    rows = {"streaming MiniRocket": baseline, "feature recogniser": accuracy(rocket)}
    for variant in variants:
        network = [fitted_member(member("fcn", VARIANTS[variant]), s) for s in seeds]
        rows[f"network, {variant}"] = accuracy(network)
        rows[f"ensemble, {variant}"] = accuracy(
            [(n + r) / 2 for n, r in zip(network, rocket, strict=True)]
        )
    return {
        "rows": {k: open_bench.rounded(v, 3) for k, v in rows.items()},
        "short_of_streaming": {k: shortfall(v, baseline) for k, v in rows.items()},
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", default="GunPoint,LASA-4/3")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument(
        "--resume", action="store_true", help="reuse the units whose settings and data are the same"
    )
    args = parser.parse_args(argv)
    sets, variants = args.sets.split(","), args.variants.split(",")
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        parser.error(f"unknown --variants {unknown}; known: {sorted(VARIANTS)}")
    seeds = [s * 1000 for s in range(args.seeds)]
    started = time.perf_counter()
    with tqdm(total=len(sets) * len(seeds) * (2 + len(variants)), desc="fits", unit="fit") as bar:
        results = {name: run_set(name, variants, seeds, bar, args.resume) for name in sets}
    for name, result in results.items():
        for row, acc in result["rows"].items():
            short = result["short_of_streaming"][row]
            print(f"{name:9s} {row:22s} {' '.join(f'{a:.3f}' for a in acc)}  short {short}")
    write_result(
        "network_augmentation",
        {
            "seeds": seeds,
            "observation_pct": list(open_bench.PCT),
            "variants": {v: VARIANTS[v] for v in variants},
            "sets": results,
            "seconds": round(time.perf_counter() - started, 1),
        },
    )


if __name__ == "__main__":
    main()
