"""Per-slot latency of the recogniser on both backends: ours (the compiled stream, ``--backend
torch``; key ``numpy`` in the JSON, as before session 18) against the exported step on
onnxruntime (``--backend onnx``), one thread.

``OMP_NUM_THREADS=1 python -m benchmarks.bench_onnx [--model MODEL] [--slots 2000]`` writes
runs/bench/onnx_latency.json. Without ``--model`` the recogniser is the default architecture
(128 filters, kernels 8-5-3, recent window 16) with untrained weights for the letters' 27
channels and 4 classes: an update costs the same whatever the weights' values. The backends
take turns of 100 slots on the same inputs (which goes first alternates), so a loaded machine
slows both alike; the largest belief difference between them is recorded too. Also timed: the
exported step module itself run by torch, and one LSTM completion call on both backends.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from benchmarks.common import write_result
from modeswitch.intent import IntentConfig, IntentRecogniser
from modeswitch.intent.network import CausalFCN
from modeswitch.intent.onnx_export import OnnxIntentModel, initial_state, step_module
from modeswitch.onnx_support import export_module, inference_session
from modeswitch.trajectory.models import N_HORIZON_FEATURES, LSTMPredictorNet

WARMUP = 100
BLOCK = 100


def _single_thread() -> Any:
    torch.set_num_threads(1)
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1)


def default_model(n_channels: int = 27, n_classes: int = 4, seed: int = 0) -> IntentRecogniser:
    """The default architecture, untrained, with unit normalisation."""
    model = IntentRecogniser(IntentConfig(method="fcn"))  # the exported method
    torch.manual_seed(seed)
    model.network_ = CausalFCN(model.params.architecture(n_channels, n_classes)).eval()
    model.classes_ = tuple(f"class{i}" for i in range(n_classes))
    model.channels_ = tuple(f"ch{i}" for i in range(n_channels))
    model.mean_ = np.zeros(n_channels, dtype=np.float32)
    model.std_ = np.ones(n_channels, dtype=np.float32)
    return model


def _torch_step(model: IntentRecogniser, n: int) -> Callable[[np.ndarray], np.ndarray]:
    """The exported module itself, run by torch, carrying its state like the graph."""
    step, layout = step_module(model)
    step.eval()
    state = [torch.from_numpy(a) for a in initial_state(layout, n).values()]

    def update(k: np.ndarray) -> np.ndarray:
        nonlocal state
        with torch.inference_mode():
            beliefs, *state = step(torch.from_numpy(k), *state)
        return beliefs.numpy()

    return update


def _percentiles(samples: list[float]) -> dict[str, float]:
    us = np.asarray(samples[WARMUP:]) / 1e3
    return {
        "p50_us": round(float(np.percentile(us, 50)), 1),
        "p99_us": round(float(np.percentile(us, 99)), 1),
        "mean_us": round(float(us.mean()), 1),
        "slots": int(us.size),
    }


def stream_latency(model: IntentRecogniser, n: int, slots: int, seed: int = 0) -> dict[str, Any]:
    """Per-call latency of ``n`` sessions updated together, for each backend. The backends
    run the same slots in turns of ``BLOCK`` slots each (a backend's weights stay in the
    cache within a turn, as on a robot computer running one of them)."""
    backends = {
        "numpy": model.stream(n).update,
        "onnxruntime": OnnxIntentModel.from_recogniser(model).stream(n).update,
        "torch_step": _torch_step(model, n),
    }
    rng = np.random.default_rng(seed)
    inputs = rng.standard_normal((WARMUP + slots, n, len(model.channels_))).astype(np.float32)
    times: dict[str, list[float]] = {name: [] for name in backends}
    worst = 0.0
    with _single_thread():
        for turn, first in enumerate(range(0, len(inputs), BLOCK)):
            order = list(backends) if turn % 2 == 0 else list(reversed(backends))
            out = {
                name: _timed_block(backends[name], inputs[first : first + BLOCK], times[name])
                for name in order
            }
            worst = max(worst, float(np.abs(out["onnxruntime"] - out["numpy"]).max()))
    return {
        "sessions": n,
        **{name: _percentiles(v) for name, v in times.items()},
        "max_abs_difference": worst,
    }


def _timed_block(
    update: Callable[[np.ndarray], np.ndarray], block: np.ndarray, times: list[float]
) -> np.ndarray:
    out = []
    for k in block:
        start = time.perf_counter_ns()
        out.append(update(k))
        times.append(time.perf_counter_ns() - start)
    return np.stack(out)


def completion_latency(reps: int = 300, seed: int = 0) -> dict[str, Any]:
    """One default LSTM completion call (7 joints, 4 classes, 40 steps, 128 cells) per backend."""
    torch.manual_seed(seed)
    net = LSTMPredictorNet(7, 4, output_points=32).eval()
    steps = torch.randn(1, 40, 2 * 7 + 4 + N_HORIZON_FEATURES)
    dynamic = {"steps": {0: "cases"}, "offsets": {0: "cases"}}
    session = inference_session(export_module(net, (steps,), ["steps"], ["offsets"], dynamic))
    feeds = {"steps": steps.numpy()}

    def torch_call() -> np.ndarray:
        with torch.inference_mode():
            return net(steps).numpy()

    calls = {"torch": torch_call, "onnxruntime": lambda: session.run(["offsets"], feeds)[0]}
    times: dict[str, list[float]] = {name: [] for name in calls}
    with _single_thread():
        for _ in range(WARMUP + reps):
            for name, call in calls.items():
                start = time.perf_counter_ns()
                call()
                times[name].append(time.perf_counter_ns() - start)
    worst = float(np.abs(torch_call() - calls["onnxruntime"]()).max())
    return {**{name: _percentiles(v) for name, v in times.items()}, "max_abs_difference": worst}


def markdown(result: dict[str, Any]) -> str:
    lines = [
        "| sessions per call | backend | p50 (µs) | p99 (µs) | mean (µs) |",
        "|---|---|---|---|---|",
    ]
    names = {
        "numpy": "ours (`--backend torch`)",
        "onnxruntime": "onnxruntime (`--backend onnx`)",
        "torch_step": "the exported module in torch",
    }
    for row in result["streaming"]:
        for key, label in names.items():
            r = row[key]
            lines.append(
                f"| {row['sessions']} | {label} | {r['p50_us']} | {r['p99_us']} | {r['mean_us']} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="a trained intent model file")
    parser.add_argument("--slots", type=int, default=2000, help="timed slots per case")
    parser.add_argument("--sessions", type=int, nargs="+", default=[1, 64])
    args = parser.parse_args(argv)
    model = default_model() if args.model is None else IntentRecogniser.load(args.model)
    started = time.perf_counter()
    result = {
        "model": args.model or "default architecture, untrained (27 channels, 4 classes)",
        "threads": 1,
        "streaming": [stream_latency(model, n, args.slots) for n in args.sessions],
        "completion_call": completion_latency(),
    }
    result["wall_s"] = round(time.perf_counter() - started, 1)
    write_result("onnx_latency", result)
    print(markdown(result))
    call = result["completion_call"]
    print(
        f"LSTM completion call p50/p99: torch {call['torch']['p50_us']}/"
        f"{call['torch']['p99_us']} µs, onnxruntime {call['onnxruntime']['p50_us']}/"
        f"{call['onnxruntime']['p99_us']} µs"
    )


if __name__ == "__main__":
    main()
