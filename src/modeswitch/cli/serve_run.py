"""What ``modeswitch serve operator|both`` run: the session's inputs (as ``session run`` picks
them), the operator process, its simulated twin, the robot subprocess, and the printed report."""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.atomic import json_text
from modeswitch.errors import ModeswitchError

LISTENING = "modeswitch robot listening on"


def load_trajectory_predictor(path: Path) -> Any:
    from modeswitch.trajectory import load_predictor

    return load_predictor(path)


def session_inputs(args: argparse.Namespace) -> dict[str, Any]:
    """Data set, episode, commands, models, runtime and network of ``session run``."""
    from modeswitch.cli.session import check_session_args, held_out, threshold_policy
    from modeswitch.data import load_dataset
    from modeswitch.intent import IntentRecogniser
    from modeswitch.runtime import OperatorSkill, RuntimeConfig, default_loss_probability
    from modeswitch.runtime.operators import EpisodeOperator
    from modeswitch.runtime.session import channel_config, episode_seed
    from modeswitch.switching.agent_files import check_agent_classes
    from modeswitch.switching.dqn import load_agent

    args.workers = 1
    check_session_args(args)
    dataset = load_dataset(args.data)
    recogniser = IntentRecogniser.load(args.intent)
    if tuple(recogniser.channels_) != tuple(dataset.channels):
        raise ModeswitchError(f"{args.intent}: the recogniser's channels differ from {args.data}'s")
    policy, meta = load_agent(args.agent)
    check_agent_classes(args.agent, meta, dataset.classes, args.data)
    if args.policy == "threshold":
        policy = threshold_policy(meta, args.agent, len(dataset.classes))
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


def run_operator_process(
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


def simulate_session(inputs: dict[str, Any], predictor: Any) -> Any:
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


def operator_report(
    inputs: dict[str, Any], record: Any, args: argparse.Namespace
) -> dict[str, Any]:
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


def simulated_summary(sim: Any) -> dict[str, Any]:
    return {
        "slots": sim.slots,
        "packets_sent": sim.packets_sent,
        "packets_delivered": int((sim.sent & sim.delivered).sum()),
        "comm_load": sim.packets_sent / sim.slots,
        "paper_bits_per_slot": 256 * sim.packets_sent / sim.slots,
        "events": [(e.slot, e.kind) for e in sim.events],
    }


def operator_side_equal(sim: Any, record: Any) -> dict[str, bool]:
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


def checked_predictor(path: Path, inputs: dict[str, Any]) -> Any:
    from modeswitch.trajectory.io import check_fits

    predictor = load_trajectory_predictor(path)
    check_fits(predictor, inputs["dataset"], path, "the data set")
    return predictor


def start_robot_process(
    args: argparse.Namespace, inputs: dict[str, Any], out: Path
) -> tuple[Any, int]:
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


def read_robot_record(out: Path, robot: Any) -> dict[str, Any]:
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


def print_report(report: dict[str, Any], args: argparse.Namespace) -> None:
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
