"""UDP runtime benchmark: the slot clocks of an operator and a robot process on localhost.

``python -m benchmarks.bench_udp [--data PATH] [--intent MODEL] [--trajectory MODEL]
[--agent AGENT] [--slots 1000] [--loss 0.05]``. Writes runs/bench/udp.json.

The robot side (``runtime.udp.RobotServer``) runs in a forked process, the operator side
(``run_operator``) in this one, real time at the data set's slot period (10 ms), over held-out-
sized episodes back to back until ``--slots`` operator slots have run. Measured per slot on each
side: lateness (how long after its absolute deadline the slot began) and processing time against
the slot budget, p50/p99/max; the measured load (datagrams and bytes) beside b = 256 bits; and
whether every session equals the simulated loop on the same models and seeds.

Without trained models it runs cost-free stand-ins (uniform beliefs, switch at T >= 0.5, a linear
continuation as the "prediction"): the transport and the clocks alone.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import multiprocessing
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import write_result
from modeswitch.data import load_dataset
from modeswitch.runtime import (
    BernoulliLoss,
    ChannelConfig,
    PacketChannel,
    RuntimeConfig,
    run_control_loop,
)
from modeswitch.runtime.udp import RobotRecord, RobotServer, compare, control_result, run_operator


class Uniform:
    """Stand-in recogniser: equal beliefs but a slight lead for class 0."""

    def __init__(self, n_classes: int) -> None:
        self.k = n_classes

    def reset(self, stream_index: Any = None) -> None:
        pass

    def update(self, k_t: Any) -> np.ndarray:
        out = np.full((1, self.k), 1.0 / (self.k + 1), dtype=np.float32)
        out[0, 0] += 1.0 / (self.k + 1)
        return out


class Line:
    """Stand-in predictor: continue each joint at its last rate for 100 slots."""

    channels_ = tuple(f"q{i}" for i in range(1, 8))

    def predict_many(self, prefixes: Any, labels: Any, horizons: Any = None) -> list[np.ndarray]:
        return [p[:7, -1:] + (p[:7, -1:] - p[:7, -2:-1]) * np.arange(1, 101) for p in prefixes]


def switch_at_half(obs: np.ndarray) -> np.ndarray:
    return ((obs[:, -1] == 0) & (obs[:, -2] >= 0.5)).astype(np.int64)


def _models(args: argparse.Namespace, n_classes: int) -> tuple[Any, Any, Any, dict[str, Any]]:
    if not args.intent:
        return (lambda: Uniform(n_classes)), Line(), switch_at_half, {}
    from modeswitch.intent import IntentRecogniser
    from modeswitch.switching.dqn import load_agent
    from modeswitch.trajectory import load_predictor

    recogniser = IntentRecogniser.load(args.intent)
    policy, meta = load_agent(args.agent)
    return (lambda: recogniser.stream(1)), load_predictor(args.trajectory), policy, meta


def _robot(predictor: Any, config: RuntimeConfig, sessions: int, pipe: Any) -> None:
    server = RobotServer(predictor, config)
    pipe.send(server.address)
    records = server.serve(sessions, idle_timeout_s=60)
    server.close()
    pipe.send([(r.to_dict(), r.clock.processing, r.clock.lateness) for r in records])


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("runs/data/letters.npz"))
    parser.add_argument("--intent", type=Path, default=None)
    parser.add_argument("--trajectory", type=Path, default=None)
    parser.add_argument("--agent", type=Path, default=None)
    parser.add_argument("--slots", type=int, default=1000)
    parser.add_argument("--loss", type=float, default=0.05)
    args = parser.parse_args(argv)
    dataset = load_dataset(args.data)
    make_recogniser, predictor, policy, meta = _models(args, len(dataset.classes))
    config = RuntimeConfig.from_agent_meta(
        meta, stall_budget_s=float("inf"), slot_period_s=float(dataset[0].slot_period_s),
        **({} if args.intent else {"reference_length": float(dataset.lengths.mean()),
                                    "error_detection": False}),
    )  # fmt: skip
    chosen, total = [], 0
    for i in np.random.default_rng(0).permutation(len(dataset)):
        chosen.append(int(i))
        total += dataset.episodes[int(i)].length
        if total >= args.slots:
            break
    network = ChannelConfig(loss=BernoulliLoss(args.loss))
    ctx = multiprocessing.get_context("fork")
    mine, theirs = ctx.Pipe()
    robot = ctx.Process(target=_robot, args=(predictor, config, len(chosen), theirs))
    robot.start()
    address = mine.recv()
    started = time.perf_counter()
    operators = [
        run_operator(dataset.episodes[i].k, make_recogniser(), policy, dataset.channels,
                     len(dataset.classes), address, config, network=network, seed=i)
        for i in chosen
    ]  # fmt: skip
    wall = time.perf_counter() - started
    robots = mine.recv()
    robot.join()
    equal = []
    for i, op, (doc, _, _) in zip(chosen, operators, robots, strict=True):
        sim = run_control_loop([dataset.episodes[i].k], [PacketChannel(network, seed=i)],
                               make_recogniser(), policy, predictor, dataset.channels,
                               len(dataset.classes), config)[0]  # fmt: skip
        rec = RobotRecord.from_dict(doc)
        same = compare(sim, control_result(op, rec, len(dataset.classes)))
        equal.append([k for k, v in same.items() if not v])
    result = _summary(args, config, operators, robots, equal, wall)
    write_result("udp", result)
    _print(result)
    return result


def _timing(lateness: list[float], processing: list[float], budget: float) -> dict[str, Any]:
    from modeswitch.runtime.udp import timing_summary

    return {"lateness": timing_summary(lateness), "processing": timing_summary(processing, budget)}


def _summary(
    args: Any, config: Any, operators: list, robots: list, equal: list, wall: float
) -> dict:
    period = config.slot_period_s
    op_late = [x for op in operators for x in op.clock.lateness]
    op_proc = [x for op in operators for x in op.clock.processing]
    rb_proc = [x for _, p, _ in robots for x in p]
    rb_late = [x for _, _, late in robots for x in late]
    loads = [op.load() for op in operators]
    slots = sum(x["slots"] for x in loads)
    command_bytes = sum(x["command_bytes"] for x in loads)
    return {
        "slot_period_ms": period * 1e3,
        "sessions": len(operators),
        "operator_slots": slots,
        "wall_s": wall,
        "loss": args.loss,
        "models": "trained" if args.intent else "stand-ins (uniform beliefs, line prediction)",
        "operator": _timing(op_late, op_proc, period),
        "robot": _timing(rb_late, rb_proc, period),
        "load": {
            "packets_sent": sum(x["packets_sent"] for x in loads),
            "command_datagrams": sum(x["command_datagrams"] for x in loads),
            "command_bytes": command_bytes,
            "heartbeat_datagrams": sum(x["heartbeat_datagrams"] for x in loads),
            "bits_per_command_datagram": loads[0]["command_datagram_bits"],
            "bits_per_slot": 8 * command_bytes / slots,
            "paper_bits_per_slot": 256 * sum(x["packets_sent"] for x in loads) / slots,
        },
        "robot_drops": {k: sum(d["drops"][k] for d, _, _ in robots) for k in robots[0][0]["drops"]},
        "robot_late_datagrams": sum(d["late_datagrams"] for d, _, _ in robots),
        "sessions_equal_to_simulation": sum(not e for e in equal),
        "fields_differing_per_session": equal,
    }


def _print(r: dict[str, Any]) -> None:
    for side in ("operator", "robot"):
        late, proc = r[side]["lateness"], r[side]["processing"]
        print(
            f"{side}: lateness p50/p99/max {late['p50_ms']:.3f}/{late['p99_ms']:.3f}/"
            f"{late['max_ms']:.3f} ms; processing p50/p99/max {proc['p50_ms']:.3f}/"
            f"{proc['p99_ms']:.3f}/{proc['max_ms']:.3f} ms, {proc['over_budget']} slots over "
            f"{proc['budget_ms']:.0f} ms"
        )
    load = r["load"]
    print(
        f"{r['operator_slots']} slots, {r['sessions']} sessions "
        f"({r['sessions_equal_to_simulation']} equal to simulation; "
        f"{r['robot_late_datagrams']} datagrams missed their deadline); "
        f"{load['command_datagrams']} datagrams of "
        f"{load['bits_per_command_datagram']} bits: {load['bits_per_slot']:.1f} bits/slot against "
        f"the paper's {load['paper_bits_per_slot']:.1f} (b = 256)"
    )


if __name__ == "__main__":
    main()
