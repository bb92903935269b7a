"""``modeswitch serve robot|operator|both``: the runtime as two processes over real UDP sockets."""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

from modeswitch.atomic import json_text, write_json
from modeswitch.cli import arguments
from modeswitch.cli.serve_run import (
    LISTENING,
    checked_predictor,
    load_trajectory_predictor,
    operator_report,
    operator_side_equal,
    print_report,
    read_robot_record,
    run_operator_process,
    session_inputs,
    simulate_session,
    simulated_summary,
    start_robot_process,
)
from modeswitch.cli.session import add_network_arguments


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
        type=arguments.output_file_of(".json"),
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

    predictor = load_trajectory_predictor(args.trajectory) if args.trajectory else None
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


# ------------------------------------------------------------------------------ operator


def cmd_operator(args: argparse.Namespace) -> int:
    from modeswitch.runtime.udp import parse_address

    address = parse_address(args.robot)
    inputs = session_inputs(args)
    predictor = checked_predictor(args.trajectory, inputs) if args.trajectory else None
    record = run_operator_process(inputs, address, args)
    report = operator_report(inputs, record, args)
    if predictor is not None:
        sim = simulate_session(inputs, predictor)
        report["simulated"] = simulated_summary(sim)
        report["equal_to_simulation"] = operator_side_equal(sim, record)
    print_report(report, args)
    return 0


# ---------------------------------------------------------------------------------- both


def cmd_both(args: argparse.Namespace) -> int:
    from modeswitch.runtime.udp import RobotRecord, compare, control_result

    inputs = session_inputs(args)
    predictor = checked_predictor(args.trajectory, inputs)
    with tempfile.TemporaryDirectory(prefix="modeswitch-serve-") as folder:
        out = Path(folder) / "robot.json"
        robot, port = start_robot_process(args, inputs, out)
        try:
            record = run_operator_process(inputs, ("127.0.0.1", port), args)
            robot.wait(timeout=30)
        finally:
            if robot.poll() is None:
                robot.kill()
        document = read_robot_record(out, robot)
    robot_record = RobotRecord.from_dict(document)
    sim = simulate_session(inputs, predictor)
    n_classes = len(inputs["dataset"].classes)
    report = operator_report(inputs, record, args)
    report["robot"] = {k: v for k, v in document.items() if k not in _BULKY}
    report["simulated"] = simulated_summary(sim)
    report["equal_to_simulation"] = compare(sim, control_result(record, robot_record, n_classes))
    print_report(report, args)
    return 0
