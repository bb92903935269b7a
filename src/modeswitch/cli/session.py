"""``modeswitch session run``: closed-loop sessions, conventional against the proposed framework."""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.atomic import json_text
from modeswitch.cli import arguments
from modeswitch.errors import ModeswitchError


def register(subparsers: argparse._SubParsersAction) -> None:
    group = subparsers.add_parser("session", help="simulated teleoperation sessions")
    sub = group.add_subparsers(dest="session_command", metavar="SUBCOMMAND")
    sub.required = True
    p = sub.add_parser("run", help="conventional and proposed on the same operators and network")
    p.add_argument("--data", type=Path, default=Path("runs/data/letters.npz"))
    p.add_argument("--intent", type=Path, required=True, help="intention recogniser model file")
    p.add_argument("--trajectory", type=Path, required=True, help="trajectory predictor folder")
    p.add_argument("--agent", type=Path, required=True, help="agent folder (agent train --out)")
    p.add_argument(
        "--policy",
        choices=("dqn", "threshold"),
        default="dqn",
        help="the proposed system's switching policy: the agent's DQN, or the "
        "threshold rule tuned beside it (agent.json's 'threshold')",
    )
    p.add_argument(
        "--episodes",
        type=arguments.positive_int,
        default=None,
        help="how many held-out episodes (default: all of them)",
    )
    p.add_argument(
        "--episodes-from",
        type=Path,
        default=None,
        help="file of episode indices (JSON list, or integers separated by spaces, "
        "commas or newlines); default: the agent's held-out split",
    )
    add_network_arguments(p)
    p.add_argument("--lost-packet", choices=("hold", "extrapolate"), default="hold")
    p.add_argument(
        "--switch-repeats",
        type=arguments.slots,
        default=2,
        help="autonomous slots after a switch that repeat its command, one packet each "
        "(default 2; 0: sent once)",
    )
    p.add_argument(
        "--on-detection",
        choices=("fallback", "replan"),
        default=None,
        help="when the belief leaves the switched-on intention in autonomous mode: hand back "
        "to the operator, or re-plan autonomously on the new one (default: the agent's)",
    )
    p.add_argument(
        "--stall-budget",
        type=arguments.positive_float,
        default=None,
        help="seconds per slot before a stall falls back (default: off in simulation)",
    )
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument(
        "--workers",
        type=arguments.workers,
        default=1,
        help="processes for the PyBullet execution",
    )
    p.add_argument(
        "--backend",
        choices=("torch", "onnx"),
        default="torch",
        help="where the recogniser and an lstm/cnn predictor run: our own code (default) "
        "or onnxruntime, exported in memory (needs the onnx extra)",
    )
    p.add_argument("--json", action="store_true", help="print the full report as JSON")
    p.add_argument(
        "--timeline",
        type=arguments.output_file_of(".png"),
        default=None,
        help="PNG timeline of one session",
    )
    p.add_argument("--timeline-episode", type=arguments.nonnegative_int, default=0)
    arguments.add_quiet(p)
    p.set_defaults(func=cmd_run)


def read_indices(path: Path) -> list[int]:
    """Episode indices from a JSON list or a text file of integers."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise ModeswitchError(f"{path}: cannot read the episode index file ({exc})") from None
    except UnicodeDecodeError as exc:
        raise ModeswitchError(
            f"{path}: not a UTF-8 text file (byte {exc.start}); expected episode indices as text"
        ) from None
    try:
        values = json.loads(text)
    except json.JSONDecodeError:
        values = [v for v in re.split(r"[\s,]+", text.strip()) if v]
    if isinstance(values, dict):
        values = values.get("indices", values.get("test", []))
    if not isinstance(values, list):  # a file holding one index
        values = [values]
    out = [_index(v) for v in values]
    if any(v is None for v in out):
        bad = values[out.index(None)]
        raise ModeswitchError(f"{path}: expected a list of integer episode indices, found {bad!r}")
    if not out:
        raise ModeswitchError(f"{path}: holds no episode indices")
    indices = [int(v) for v in out if v is not None]
    if repeated := sorted({v for v in indices if indices.count(v) > 1}):
        raise ModeswitchError(
            f"{path}: episodes {repeated} are listed more than once; expected each once "
            "(a repeat would count twice in the success rate)"
        )
    return indices


def _index(value: Any) -> int | None:
    """An episode index written as an integer ("3" or 3, not 3.5, true or 3.0)."""
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    if isinstance(value, str) and re.fullmatch(r"[+-]?\d+", value.strip()):
        return int(value)
    return None


def held_out(
    dataset: Any, meta: dict[str, Any], args: argparse.Namespace
) -> tuple[np.ndarray, str]:
    """(indices, how they were chosen): index file, else the agent's split, else the last N."""
    split = meta.get("split") if isinstance(meta.get("split"), dict) else {}
    if args.episodes_from is not None:
        index, how = np.asarray(read_indices(args.episodes_from)), f"from {args.episodes_from}"
    elif "test_episodes" in split:
        index = np.asarray(split["test_episodes"], dtype=np.int64)
        how = f"the agent's held-out episodes (fold {split.get('test_fold', '?')})"
    elif "test_fraction" in split:
        from modeswitch.switching import split_indices

        index = split_indices(dataset.labels, float(split["test_fraction"]), int(split["seed"]))[1]
        how = (
            f"the agent's held-out split (test_fraction {split['test_fraction']}, seed "
            f"{split['seed']})"
        )
    else:
        n = args.episodes or len(dataset)
        index, how = np.arange(max(0, len(dataset) - n), len(dataset)), f"the last {n} episodes"
    if args.episodes is not None:
        if args.episodes < 1:
            raise ModeswitchError(f"--episodes must be >= 1, got {args.episodes}")
        index = index[: args.episodes]
    bad = index[(index < 0) | (index >= len(dataset))]
    if bad.size:
        raise ModeswitchError(
            f"episode index {int(bad[0])} ({how}) is outside the data set's "
            f"0..{len(dataset) - 1} ({args.data})"
        )
    return index.astype(np.int64), how


def threshold_policy(meta: dict[str, Any], agent: Path, n_classes: int) -> Any:
    from modeswitch.switching.baselines import ThresholdPolicy

    return ThresholdPolicy.from_agent_meta(meta, str(agent / "agent.json"), n_classes)


def _on_onnxruntime(recogniser: Any, predictor: Any) -> tuple[Any, Any]:
    """The recogniser and (an lstm/cnn) predictor exported in memory, run on onnxruntime."""
    from modeswitch.intent.onnx_export import OnnxIntentModel
    from modeswitch.onnx_support import require_onnxruntime
    from modeswitch.trajectory.onnx_export import on_onnxruntime

    require_onnxruntime()
    return OnnxIntentModel.from_recogniser(recogniser), on_onnxruntime(predictor)


def check_session_args(args: argparse.Namespace) -> None:
    if args.loss is not None and not 0.0 <= args.loss <= 1.0:
        raise ModeswitchError(f"--loss must be a probability in [0, 1], got {args.loss}")
    if args.burst is not None and not args.burst >= 1.0:
        raise ModeswitchError(f"--burst must be a mean burst length >= 1 slot, got {args.burst}")
    if not 0.0 <= args.rho <= 1.0:
        raise ModeswitchError(f"--rho must lie in [0, 1], got {args.rho}")
    if args.latency < 0 or args.jitter < 0:
        raise ModeswitchError("--latency and --jitter must be >= 0 slots")
    if args.workers < 1:
        raise ModeswitchError(f"--workers must be >= 1, got {args.workers}")


def cmd_run(args: argparse.Namespace) -> int:
    check_session_args(args)
    from modeswitch.completion import CompletionModel
    from modeswitch.data import load_dataset
    from modeswitch.intent import IntentRecogniser
    from modeswitch.runtime import OperatorSkill, RuntimeConfig, default_loss_probability
    from modeswitch.runtime.session import (
        PandaSessionExecutor,
        SessionModels,
        SessionSetup,
        channel_config,
        plot_timeline,
        run_sessions,
    )
    from modeswitch.switching.agent_files import check_agent_classes
    from modeswitch.switching.dqn import load_agent
    from modeswitch.trajectory import load_predictor, nearest_template_classifier
    from modeswitch.trajectory.io import check_fits

    dataset = load_dataset(args.data)
    recogniser = IntentRecogniser.load(args.intent)
    predictor = load_predictor(args.trajectory)
    check_fits(predictor, dataset, args.trajectory, args.data)
    policy, meta = load_agent(args.agent)
    check_agent_classes(args.agent, meta, dataset.classes, args.data)
    if args.policy == "threshold":
        policy = threshold_policy(meta, args.agent, len(dataset.classes))
    if tuple(recogniser.channels_) != tuple(dataset.channels):
        raise ModeswitchError(f"{args.intent}: the recogniser's channels differ from {args.data}'s")
    if args.backend == "onnx":
        recogniser, predictor = _on_onnxruntime(recogniser, predictor)
    index, how = held_out(dataset, meta, args)
    if args.timeline is not None and args.timeline_episode >= index.size:
        raise ModeswitchError(
            f"--timeline-episode {args.timeline_episode} is not among the "
            f"{index.size} episodes of this run (0..{index.size - 1})"
        )
    train = np.setdiff1d(np.arange(len(dataset)), index)
    classifier = nearest_template_classifier(dataset.subset(train if train.size else index))
    loss = default_loss_probability() if args.loss is None else args.loss
    stall = math.inf if args.stall_budget is None else args.stall_budget
    runtime = RuntimeConfig.from_agent_meta(
        meta,
        stall_budget_s=stall,
        lost_packet=args.lost_packet,
        switch_repeats=args.switch_repeats,
        slot_period_s=float(dataset[0].slot_period_s),
        **({} if args.on_detection is None else {"on_detection": args.on_detection}),
    )
    models = SessionModels(recogniser, policy, predictor, tuple(recogniser.classes_))
    report = run_sessions(
        dataset,
        index,
        models,
        PandaSessionExecutor.for_dataset(dataset),
        SessionSetup(
            network=channel_config(loss, args.burst, args.latency, args.jitter, args.delay_bound),
            skill=OperatorSkill(rho=args.rho),
            runtime=runtime,
            completion=CompletionModel.from_agent_meta(meta),
            classifier=classifier,
            seed=args.seed,
            workers=args.workers,
            progress=not args.quiet,
        ),
    )
    summary = {
        **report.summary,
        "episode_selection": how,
        "inputs": {
            "data": str(args.data),
            "intent": str(args.intent),
            "trajectory": str(args.trajectory),
            "agent": str(args.agent),
            "policy": args.policy,
            "backend": args.backend,
        },
    }
    if args.timeline is not None:
        plot_timeline(report, args.timeline, args.timeline_episode)
        summary["timeline"] = str(args.timeline)
    if args.json:
        print(json_text(summary))
        return 0
    _print(summary)
    return 0


def _print(summary: dict[str, Any]) -> None:
    net = summary["network"]
    print(
        f"{summary['episodes']} episodes ({summary['episode_selection']}), rho = "
        f"{summary['rho']}, loss {net['mean_loss_rate']:.3g} ({net['loss_model']}), latency "
        f"{net['latency_slots']}, jitter 0..{net['max_jitter_slots']}"
    )
    print(
        f"{'system':<13} {'load':>6} {'bits/slot':>9} {'success':>8} {'95% CI':>13} "
        f"{'analytic':>8} {'switch/ep':>9} {'fallb/ep':>8}"
    )
    for name, row in summary["systems"].items():
        analytic = "-" if row["analytic_p_o"] is None else f"{row['analytic_p_o']:.3f}"
        low, high = row["success_ci95"]
        print(
            f"{name:<13} {row['comm_load']:>6.3f} {row['bits_per_slot']:>9.1f} "
            f"{row['success_rate']:>8.3f} {f'[{low:.2f}, {high:.2f}]':>13} {analytic:>8} "
            f"{row['switches_per_episode']:>9.2f} {row['fallbacks_per_episode']:>8.2f}"
        )
    cell = summary["cell"]
    print(
        f"load reduction {summary['load_reduction']:.1%}; one 20 MHz cell sustains "
        f"{cell['conventional']['max_operators']} conventional / "
        f"{cell['switching']['max_operators']} switching operators at 1 - 1e-5"
    )
    if "timeline" in summary:
        print(f"wrote {summary['timeline']}")


def add_network_arguments(p: argparse.ArgumentParser) -> None:
    """The network and operator options of every command that runs sessions."""
    p.add_argument(
        "--loss",
        type=arguments.probability,
        default=None,
        help="packet loss probability (default: the finite-blocklength eps_d, 1e-5)",
    )
    p.add_argument(
        "--burst",
        type=arguments.finite_float,
        default=None,
        help="mean burst length in slots (> 1: Gilbert-Elliott loss)",
    )
    p.add_argument("--latency", type=arguments.slots, default=0, help="fixed delay, slots")
    p.add_argument(
        "--jitter",
        type=arguments.slots,
        default=0,
        help="uniform extra delay 0..MAX slots",
    )
    p.add_argument("--delay-bound", type=arguments.slots, default=None, help="D_max, slots (eps_q)")
    p.add_argument("--rho", type=arguments.probability, default=0.85, help="operator coefficient")
