"""``modeswitch serve robot|operator|both``: the runtime as two processes over real UDP sockets."""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.atomic import json_text, write_json
from modeswitch.cli import arguments
from modeswitch.cli.session import add_network_arguments
from modeswitch.errors import ModeswitchError

LISTENING = "modeswitch robot listening on"


def register(subparsers: argparse._SubParsersAction) -> None:
    group = subparsers.add_parser("serve", help="the runtime over real UDP sockets")
    sub = group.add_subparsers(dest="serve_command", metavar="SUBCOMMAND")
    sub.required = True
    robot = sub.add_parser("robot", help="the robot side: listen for sessions on a UDP port")
    robot.add_argument(
        "--port",
        type=arguments.bounded_int(0, 65535, "UDP port"),
        required=True,
        help="UDP port (0: any free port, printed)",
    )
    robot.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0: all)")
    robot.add_argument(
        "--trajectory",
        type=Path,
        default=None,
        help="trajectory predictor folder (without: every switch falls back)",
    )
    _robot_options(robot)
    robot.add_argument(
        "--sessions",
        type=arguments.positive_int,
        default=None,
        help="serve this many sessions, then exit (default: until interrupted)",
    )
    robot.add_argument(
        "--idle-timeout",
        type=arguments.positive_float,
        default=None,
        help="exit after this many seconds without a session",
    )
    robot.add_argument(
        "--out",
        type=arguments.output_file,
        default=None,
        help="JSON file of every session's robot record (written at exit)",
    )
    robot.add_argument("--json", action="store_true", help="print the records' summary as JSON")
    robot.set_defaults(func=cmd_robot)

    operator = sub.add_parser("operator", help="the operator side of one episode against a robot")
    operator.add_argument("--robot", required=True, metavar="HOST:PORT", help="the robot's address")
    _operator_options(operator)
    operator.add_argument(
        "--trajectory",
        type=Path,
        default=None,
        help="predictor folder: also run the simulated session and compare",
    )
    operator.set_defaults(func=cmd_operator)

    both = sub.add_parser(
        "both",
        help="robot (a subprocess) and operator on localhost, compared with the simulated session",
    )
    _operator_options(both)
    both.add_argument("--trajectory", type=Path, required=True, help="trajectory predictor folder")
    _robot_options(both, slot_period=False)
    both.set_defaults(func=cmd_both)


def _robot_options(p: argparse.ArgumentParser, slot_period: bool = True) -> None:
    if slot_period:
        p.add_argument(
            "--slot-period",
            type=arguments.positive_float,
            default=0.01,
            help="seconds per slot; a HELLO with another period is refused",
        )
    p.add_argument("--lost-packet", choices=("hold", "extrapolate"), default="hold")
    p.add_argument(
        "--silence-timeout-slots",
        type=arguments.positive_int,
        default=50,
        help="slots without a command or heartbeat before a safe stop (default 50)",
    )


def _operator_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, default=Path("runs/data/letters.npz"))
    p.add_argument("--intent", type=Path, required=True, help="intention recogniser model file")
    p.add_argument("--agent", type=Path, required=True, help="agent folder (agent train --out)")
    p.add_argument("--policy", choices=("dqn", "threshold"), default="dqn")
    p.add_argument(
        "--episode",
        type=arguments.nonnegative_int,
        default=None,
        help="data-set index of the episode (default: the first held-out one)",
    )
    add_network_arguments(p)
    p.add_argument("--switch-repeats", type=arguments.slots, default=2)
    p.add_argument(
        "--stall-budget",
        type=arguments.positive_float,
        default=None,
        help="seconds of operator processing per slot before a stall falls back (default: off)",
    )
    p.add_argument(
        "--heartbeat-slots",
        type=arguments.positive_int,
        default=10,
        help="a heartbeat after this many slots without a command (default 10)",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="the robot acknowledges every slot before the next one (deterministic "
        "on a loaded machine; not real time)",
    )
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument("--connect-timeout", type=arguments.positive_float, default=5.0)
    p.add_argument("--json", action="store_true", help="print the report as JSON")


# -------------------------------------------------------------------------------- robot


def cmd_robot(args: argparse.Namespace) -> int:
    from modeswitch.runtime import RuntimeConfig
    from modeswitch.runtime.udp import RobotServer

    predictor = _predictor(args.trajectory) if args.trajectory else None
    config = RuntimeConfig(
        slot_period_s=args.slot_period, lost_packet=args.lost_packet, stall_budget_s=math.inf
    )
    server = RobotServer(
        predictor, config, args.host, args.port, silence_timeout_slots=args.silence_timeout_slots
    )
    host, port = server.address
    print(f"{LISTENING} {host}:{port}", flush=True)
    try:
        records = server.serve(args.sessions, args.idle_timeout)
    except KeyboardInterrupt:
        records = server.records
    finally:
        server.close()
    documents = [r.to_dict() for r in records]
    if args.out is not None:
        write_json(args.out, {"sessions": documents, "drops_outside_sessions": dict(server.drops)})
    brief = [{k: v for k, v in d.items() if k not in _BULKY} for d in documents]
    if args.json:
        print(json_text({"sessions": brief, "drops_outside_sessions": dict(server.drops)}))
    else:
        for d in brief:
            print(
                f"session {d['session']:#010x}: {d['robot_slots']} robot slots from slot "
                f"{d['start_slot']}, {d['ended']}, drops {d['drops']}"
            )
    return 0


_BULKY = ("q_targets", "robot_mode", "delivered", "executed")


def _predictor(path: Path) -> Any:
    from modeswitch.trajectory import load_predictor

    return load_predictor(path)


# ------------------------------------------------------------------------------ operator


def _inputs(args: argparse.Namespace) -> dict[str, Any]:
    """Data set, episode, commands, models, runtime and network of ``session run``."""
    from modeswitch.cli.session import _check_args, _threshold, held_out
    from modeswitch.data import load_dataset
    from modeswitch.intent import IntentRecognizer
    from modeswitch.runtime import OperatorSkill, RuntimeConfig, default_loss_probability
    from modeswitch.runtime.operators import EpisodeOperator
    from modeswitch.runtime.session import channel_config, episode_seed
    from modeswitch.switching.dqn import load_agent

    args.workers = 1
    _check_args(args)
    dataset = load_dataset(args.data)
    recogniser = IntentRecognizer.load(args.intent)
    if tuple(recogniser.channels_) != tuple(dataset.channels):
        raise ModeswitchError(f"{args.intent}: the recogniser's channels differ from {args.data}'s")
    policy, meta = load_agent(args.agent)
    if args.policy == "threshold":
        policy = _threshold(meta, args.agent, len(dataset.classes))
    args.episodes, args.episodes_from = None, None
    index, how = held_out(dataset, meta, args)
    episode = int(index[0]) if args.episode is None else args.episode
    if episode >= len(dataset):
        raise ModeswitchError(
            f"--episode {episode} is outside the data set's 0..{len(dataset) - 1}"
        )
    skill = OperatorSkill(rho=args.rho)
    error = skill.draw([dataset.episodes[episode]], np.random.default_rng(args.seed))[0]
    commands = EpisodeOperator(dataset.episodes[episode], dataset.channels, error, skill).commands
    stall = math.inf if args.stall_budget is None else args.stall_budget
    runtime = RuntimeConfig.from_agent_meta(
        meta,
        stall_budget_s=stall,
        lost_packet=getattr(args, "lost_packet", "hold"),
        switch_repeats=args.switch_repeats,
        slot_period_s=float(dataset[0].slot_period_s),
    )
    loss = default_loss_probability() if args.loss is None else args.loss
    return {
        "dataset": dataset,
        "episode": episode,
        "held_out": bool(np.isin(episode, index)),
        "selection": how,
        "commands": commands,
        "recogniser": recogniser,
        "policy": policy,
        "runtime": runtime,
        "network": channel_config(loss, args.burst, args.latency, args.jitter, args.delay_bound),
        "network_seed": episode_seed(args.seed, episode),
    }


def _run_operator(
    inputs: dict[str, Any], address: tuple[str, int], args: argparse.Namespace
) -> Any:
    from modeswitch.runtime.udp import run_operator

    dataset = inputs["dataset"]
    return run_operator(
        inputs["commands"],
        inputs["recogniser"].stream(1),
        inputs["policy"],
        dataset.channels,
        len(dataset.classes),
        address,
        inputs["runtime"],
        network=inputs["network"],
        seed=inputs["network_seed"],
        lockstep=args.lockstep,
        heartbeat_slots=args.heartbeat_slots,
        connect_timeout_s=args.connect_timeout,
    )


def _simulate(inputs: dict[str, Any], predictor: Any) -> Any:
    from modeswitch.runtime import PacketChannel, run_control_loop

    dataset = inputs["dataset"]
    return run_control_loop(
        [inputs["commands"]],
        [PacketChannel(inputs["network"], seed=inputs["network_seed"])],
        inputs["recogniser"].stream(1),
        inputs["policy"],
        predictor,
        dataset.channels,
        len(dataset.classes),
        inputs["runtime"],
    )[0]


def _report(inputs: dict[str, Any], record: Any, args: argparse.Namespace) -> dict[str, Any]:
    net = inputs["network"]
    return {
        "transport": "udp",
        "lockstep": bool(args.lockstep),
        "episode": inputs["episode"],
        "held_out": inputs["held_out"],
        "episode_selection": inputs["selection"],
        "network": {
            "loss_model": type(net.loss).__name__,
            "mean_loss_rate": float(net.loss.mean_loss_rate),
            "latency_slots": net.latency_slots,
            "max_jitter_slots": len(net.jitter_pmf) - 1,
            "seed": inputs["network_seed"],
        },
        "operator": record.to_dict(),
    }


def _simulated_summary(sim: Any) -> dict[str, Any]:
    return {
        "slots": sim.slots,
        "packets_sent": sim.packets_sent,
        "packets_delivered": int((sim.sent & sim.delivered).sum()),
        "comm_load": sim.packets_sent / sim.slots,
        "paper_bits_per_slot": 256 * sim.packets_sent / sim.slots,
        "events": [(e.slot, e.kind) for e in sim.events],
    }


def _operator_side_equal(sim: Any, record: Any) -> dict[str, bool]:
    fields = {"mode": record.mode, "sent": record.sent, "intention": record.intention}
    out = {k: bool(np.array_equal(getattr(sim, k), np.asarray(v))) for k, v in fields.items()}
    out["transmitted"] = (
        sorted(record.transmitted) == np.flatnonzero(sim.sent & sim.delivered).tolist()
    )
    out["events"] = [(e.slot, e.kind) for e in sim.events] == [
        (e.slot, e.kind) for e in record.events
    ]
    out["equal"] = all(out.values())
    return out


def cmd_operator(args: argparse.Namespace) -> int:
    from modeswitch.runtime.udp import parse_address

    address = parse_address(args.robot)
    inputs = _inputs(args)
    predictor = _checked_predictor(args.trajectory, inputs) if args.trajectory else None
    record = _run_operator(inputs, address, args)
    report = _report(inputs, record, args)
    if predictor is not None:
        sim = _simulate(inputs, predictor)
        report["simulated"] = _simulated_summary(sim)
        report["equal_to_simulation"] = _operator_side_equal(sim, record)
    _emit(report, args)
    return 0


def _checked_predictor(path: Path, inputs: dict[str, Any]) -> Any:
    from modeswitch.trajectory.io import check_fits

    predictor = _predictor(path)
    check_fits(predictor, inputs["dataset"], path, "the data set")
    return predictor


# ---------------------------------------------------------------------------------- both


def cmd_both(args: argparse.Namespace) -> int:
    from modeswitch.runtime.udp import RobotRecord, compare, control_result

    inputs = _inputs(args)
    predictor = _checked_predictor(args.trajectory, inputs)
    with tempfile.TemporaryDirectory(prefix="modeswitch-serve-") as folder:
        out = Path(folder) / "robot.json"
        robot, port = _start_robot(args, inputs, out)
        try:
            record = _run_operator(inputs, ("127.0.0.1", port), args)
            robot.wait(timeout=30)
        finally:
            if robot.poll() is None:
                robot.kill()
        document = _read_robot(out, robot)
    robot_record = RobotRecord.from_dict(document)
    sim = _simulate(inputs, predictor)
    n_classes = len(inputs["dataset"].classes)
    report = _report(inputs, record, args)
    report["robot"] = {k: v for k, v in document.items() if k not in _BULKY}
    report["simulated"] = _simulated_summary(sim)
    report["equal_to_simulation"] = compare(sim, control_result(record, robot_record, n_classes))
    _emit(report, args)
    return 0


def _start_robot(args: argparse.Namespace, inputs: dict[str, Any], out: Path) -> tuple[Any, int]:
    command = [
        sys.executable,
        "-m",
        "modeswitch",
        "serve",
        "robot",
        "--port",
        "0",
        "--sessions",
        "1",
        "--idle-timeout",
        str(args.connect_timeout + 5),
        "--out",
        str(out),
        "--trajectory",
        str(args.trajectory),
        "--lost-packet",
        args.lost_packet,
        "--slot-period",
        repr(inputs["runtime"].slot_period_s),
        "--silence-timeout-slots",
        str(args.silence_timeout_slots),
    ]
    robot = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert robot.stdout is not None
    line = robot.stdout.readline()
    if not line.startswith(LISTENING):
        robot.kill()
        error = robot.stderr.read() if robot.stderr else ""
        raise ModeswitchError(f"the robot process did not start: {(line + error).strip()}")
    return robot, int(line.rsplit(":", 1)[1])


def _read_robot(out: Path, robot: Any) -> dict[str, Any]:
    import json

    if robot.returncode != 0 or not out.is_file():
        error = robot.stderr.read() if robot.stderr else ""
        raise ModeswitchError(
            f"the robot process failed (exit {robot.returncode}): {error.strip()}"
        )
    sessions = json.loads(out.read_text())["sessions"]
    if not sessions:
        raise ModeswitchError("the robot process served no session")
    return sessions[0]


def _emit(report: dict[str, Any], args: argparse.Namespace) -> None:
    if args.json:
        print(json_text(report))
        return
    op = report["operator"]
    load, timing = op["load"], op["timing"]
    print(
        f"episode {report['episode']} ({'held out' if report['held_out'] else 'not held out'}),"
        f" {load['slots']} slots over UDP{' (lockstep)' if report['lockstep'] else ''}"
    )
    print(
        f"packets {load['packets_sent']} ({load['command_datagrams']} datagrams sent, the rest "
        f"lost by the channel model); {load['command_datagram_bits']} bits per datagram: "
        f"{load['bits_per_slot']:.1f} bits/slot (paper's b = 256: "
        f"{load['paper_bits_per_slot']:.1f}); heartbeats {load['heartbeat_datagrams']}"
    )
    if timing and timing["lateness"].get("slots"):
        late = timing["lateness"]
        print(
            f"operator slot lateness p50/p99/max {late['p50_ms']:.3f}/{late['p99_ms']:.3f}/"
            f"{late['max_ms']:.3f} ms"
        )
    robot = report.get("robot")
    if robot:
        print(f"robot: {robot['robot_slots']} slots, {robot['ended']}, drops {robot['drops']}")
        late = (robot.get("timing") or {}).get("lateness", {})
        if late.get("slots"):
            print(
                f"robot slot lateness p50/p99/max {late['p50_ms']:.3f}/{late['p99_ms']:.3f}/"
                f"{late['max_ms']:.3f} ms"
            )
    if "equal_to_simulation" in report:
        eq = report["equal_to_simulation"]
        verdict = "yes" if eq["equal"] else f"no ({[k for k, v in eq.items() if not v]})"
        print(f"equal to the simulated session: {verdict}")
