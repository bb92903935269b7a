"""Runtime benchmark: the per-slot pipeline's latency on one thread and sessions per core.

``python -m benchmarks.bench_runtime [--data PATH] [--intent MODEL] [--trajectory MODEL]
[--agent AGENT] [--episodes 32]``. Writes runs/bench/runtime.json.

The whole per-slot pipeline (operator side: validation, streaming recogniser, error detection,
policy; packet channel transmit and deliver; teleoperator side: reception, the batched
trajectory prediction in the slot a switch command arrives, the rate-limited joint target) is
timed slot by slot with ``run_control_loop(..., slot_times=...)`` on one thread.

- Latency: one session at a time, p50/p99/max over every slot of ``--episodes`` episodes.
- Sessions per core: N sessions stepping together in one process; a core sustains N in real
  time when the p99 slot time of the batch stays below the slot period (10 ms); the looser
  "mean" count only asks the mean slot time to (prediction spikes absorbed by a buffer).

Without trained models (``--intent`` etc.) it fits the paper-sized architectures for one epoch
on 40 episodes: the cost of a slot does not depend on the weights' values.
"""

from __future__ import annotations

import os

# One thread, as the latency is specified: a multi-threaded BLAS on a shared machine turns the
# recogniser's small matrix products into 4 ms stalls (measured).
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.common import write_result
from modeswitch.data import load_dataset
from modeswitch.runtime import (
    ChannelConfig,
    PacketChannel,
    RuntimeConfig,
    run_control_loop,
)
from modeswitch.runtime.network import BernoulliLoss


def _models(args: argparse.Namespace, dataset: Any) -> tuple[Any, Any, Any, dict[str, Any]]:
    from modeswitch.intent import IntentConfig, IntentRecogniser, TrainingConfig
    from modeswitch.switching.dqn import DQNPolicy, QNetwork, load_agent
    from modeswitch.trajectory import TrajectoryPredictor, load_predictor

    small = dataset.subset(np.arange(0, len(dataset), max(1, len(dataset) // 40))[:40])
    if args.intent:
        recogniser = IntentRecogniser.load(args.intent)
    else:
        recogniser = IntentRecogniser(IntentConfig(training=TrainingConfig(max_epochs=1))).fit(
            small
        )
    if args.trajectory:
        predictor = load_predictor(args.trajectory)
    else:
        predictor = TrajectoryPredictor(max_epochs=1).fit(small, progress=False)
    if args.agent:
        policy, meta = load_agent(args.agent)
    else:
        torch.manual_seed(0)
        policy, meta = DQNPolicy(QNetwork(len(dataset.classes) + 2, (64, 64))), {}
    sources = {
        "intent": str(args.intent or "1-epoch fit, default IntentConfig"),
        "trajectory": str(args.trajectory or "1-epoch fit, default PredictorConfig"),
        "agent": str(args.agent or "untrained QNetwork (64, 64)"),
    }
    return recogniser, predictor, policy, {"sources": sources, "meta": meta}


def switch_at_half(obs: np.ndarray) -> np.ndarray:
    """Switch once at T(t) >= 0.5 (a fixed rule, so every session makes one prediction)."""
    return ((obs[:, -1] == 0) & (obs[:, -2] >= 0.5)).astype(np.int64)


def _slot_times(
    dataset: Any,
    index: np.ndarray,
    recogniser: Any,
    predictor: Any,
    policy: Any,
    config: RuntimeConfig,
) -> np.ndarray:
    commands = [dataset.episodes[int(i)].k for i in index]
    links = [PacketChannel(ChannelConfig(loss=BernoulliLoss(0.01)), seed=int(i)) for i in index]
    times: list[float] = []
    run_control_loop(
        commands,
        links,
        recogniser.stream(len(index)),
        policy,
        predictor,
        dataset.channels,
        len(dataset.classes),
        config,
        slot_times=times,
    )
    return np.asarray(times)


def _stats(times: np.ndarray) -> dict[str, float]:
    return {
        "p50_ms": float(np.percentile(times, 50) * 1e3),
        "p99_ms": float(np.percentile(times, 99) * 1e3),
        "max_ms": float(times.max() * 1e3),
        "mean_ms": float(times.mean() * 1e3),
        "slots": int(times.size),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("runs/data/letters.npz"))
    parser.add_argument("--intent", type=Path, default=None)
    parser.add_argument("--trajectory", type=Path, default=None)
    parser.add_argument("--agent", type=Path, default=None)
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 8, 32, 128])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    dataset = load_dataset(args.data)
    recogniser, predictor, agent_policy, info = _models(args, dataset)
    policy = agent_policy if args.agent else switch_at_half
    # Without an agent the fixed rule would re-switch after every detection fallback of the
    # 1-epoch recogniser; detection off keeps it at one prediction per session.
    config = RuntimeConfig.from_agent_meta(
        info["meta"],
        stall_budget_s=math.inf,
        reference_length=float(dataset.lengths.mean()),
        error_detection=bool(args.agent),
    )
    period = float(dataset[0].slot_period_s)
    rng = np.random.default_rng(0)
    index = rng.choice(len(dataset), size=min(args.episodes, len(dataset)), replace=False)
    single = np.concatenate(
        [
            _slot_times(dataset, index[i : i + 1], recogniser, predictor, policy, config)
            for i in range(index.size)
        ]
    )
    batches = {}
    for n in args.batches:
        chosen = rng.choice(len(dataset), size=n, replace=n > len(dataset))
        started = time.perf_counter()
        times = _slot_times(dataset, chosen, recogniser, predictor, policy, config)
        batches[str(n)] = {
            **_stats(times),
            "wall_s": time.perf_counter() - started,
            "real_time_p99": bool(np.percentile(times, 99) < period),
            "real_time_mean": bool(times.mean() < period),
        }
    by_p99 = max([int(n) for n, row in batches.items() if row["real_time_p99"]], default=0)
    by_mean = max([int(n) for n, row in batches.items() if row["real_time_mean"]], default=0)
    result = {
        "slot_period_ms": period * 1e3,
        "single_session": _stats(single),
        "batched": batches,
        "sessions_per_core_real_time": by_p99,
        "sessions_per_core_mean_throughput": by_mean,
        "policy": "agent" if args.agent else "switch at T >= 0.5 (one prediction/session)",
        "models": info["sources"],
        "episodes": int(index.size),
    }
    write_result("runtime", result)
    print(
        f"one session: p50 {result['single_session']['p50_ms']:.3f} ms, p99 "
        f"{result['single_session']['p99_ms']:.3f} ms per slot; "
        f"{by_p99} sessions per core in real time (p99 < {period * 1e3:.0f} ms), {by_mean} "
        f"by mean slot time"
    )
    for n, row in batches.items():
        print(f"  {n:>4} sessions: p50 {row['p50_ms']:.2f} ms, p99 {row['p99_ms']:.2f} ms")
    return result


if __name__ == "__main__":
    main()
