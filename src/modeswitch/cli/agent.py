"""``modeswitch agent train|eval|plot|synth-beliefs``: the mode-switching DQN and its baselines."""

from __future__ import annotations

import argparse
import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.atomic import json_text, write_bytes, write_json
from modeswitch.cli import arguments
from modeswitch.cli.settings_options import add_settings_options, settings_overrides
from modeswitch.completion import FORMS, CompletionModel, ErrorCurve
from modeswitch.errors import ModeswitchError
from modeswitch.switching import EnvConfig, EpisodeTable, recipe
from modeswitch.switching.agent_files import check_agent_classes
from modeswitch.switching.baselines import (
    ThresholdPolicy,
    conventional_policy,
    fit_threshold,
    oracle_results,
)
from modeswitch.switching.dqn import DQNConfig, load_agent, save_agent, train
from modeswitch.switching.env import REWARDS
from modeswitch.switching.evaluate import evaluate_policies, trace_episode

# Settings with a command-line option of their own above (or, reference_length and reward,
# set from the data and --reward).
_DQN_FLAGS_ABOVE = ("total_steps", "num_envs", "seed")
_ENV_FLAGS_ABOVE = (
    "psi",
    "reward",
    "outcome",
    "slot_reward",
    "detection_margin",
    "reference_length",
)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("agent", help="train and evaluate the mode-switching agent")
    sub = parser.add_subparsers(dest="command", metavar="ACTION")
    sub.required = True
    _register_train(sub)
    p = sub.add_parser("eval", help="DQN and baselines on the held-out episodes")
    p.add_argument("--agent", required=True, type=Path)
    p.add_argument("--beliefs", type=Path, help="override the belief table the agent trained on")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_eval)
    p = sub.add_parser("plot", help="training curve and one task example (PNG)")
    p.add_argument("--agent", required=True, type=Path)
    p.add_argument(
        "--out", type=arguments.output_dir, help="folder for the PNGs (default: the agent folder)"
    )
    p.add_argument(
        "--episode",
        type=arguments.nonnegative_int,
        default=0,
        help="index into the held-out episodes",
    )
    p.set_defaults(func=cmd_plot)
    p = sub.add_parser("synth-beliefs", help="a synthetic belief table and error curves")
    p.add_argument(
        "--out",
        required=True,
        type=arguments.output_file_of(".npz"),
        help="belief table NPZ to write",
    )
    p.add_argument(
        "--episodes", type=arguments.bounded_int(1, 1_000_000, "synthetic episodes"), default=600
    )
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument(
        "--curves", type=arguments.output_dir, help="folder for realistic eps_c.json and eps_t.json"
    )
    p.set_defaults(func=cmd_synth)


def _register_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the DQN (resumes from --out's last checkpoint)")
    src = p.add_argument_group("inputs: a belief table and error curves, or the upstream models")
    src.add_argument("--beliefs", type=Path, help="belief table NPZ (EpisodeTable.save)")
    src.add_argument(
        "--eps-c",
        type=Path,
        help="eps_c curve JSON (default: measured from the training split's beliefs)",
    )
    src.add_argument("--eps-t", type=Path, help="eps_t curve JSON")
    src.add_argument("--data", type=Path, help="data set NPZ (with --intent)")
    src.add_argument("--intent", type=Path, help="intention recogniser model")
    p.add_argument("--out", required=True, type=arguments.output_dir, help="agent folder to write")
    p.add_argument(
        "--eps-f",
        type=arguments.probability,
        help="error-detection failure probability (default: measured on the training split)",
    )
    p.add_argument("--rho", type=arguments.probability, default=0.85)
    p.add_argument("--eps-d", type=arguments.probability, default=1e-5)
    p.add_argument("--eps-q", type=arguments.probability, default=1e-5)
    p.add_argument("--psi", type=arguments.probability, default=0.85)
    p.add_argument(
        "--reward",
        choices=REWARDS,
        default="constrained",
        help="constrained: mean task success >= psi (Lagrangian); paper: the paper's",
    )
    p.add_argument(
        "--form",
        choices=FORMS,
        default="corrected",
        help="completion model: corrected (a wrong intention fails) or the paper's",
    )
    p.add_argument(
        "--outcome",
        choices=("analytic", "sampled"),
        default="analytic",
        help="what earns the paper reward's bonus",
    )
    p.add_argument(
        "--slot-reward",
        type=arguments.finite_float,
        help="reward per autonomous slot (default: the recipe's, switching/recipe.py)",
    )
    p.add_argument(
        "--detection-margin",
        type=arguments.finite_float,
        help="error detection acts when the leading belief beats the switched-on intention's "
        "by more than this (default: the recipe's, switching/recipe.py)",
    )
    p.add_argument("--steps", type=arguments.training_steps, default=DQNConfig.total_steps)
    p.add_argument(
        "--num-envs",
        type=arguments.environments,
        help="parallel environments (default: the recipe's)",
    )
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument("--test-fraction", type=arguments.open_fraction, default=0.2)
    p.add_argument("--no-resume", action="store_true")
    arguments.add_quiet(p)
    dqn = p.add_argument_group(
        "DQN settings (DQNConfig, switching/dqn_config.py); default: the recipe's "
        "(switching/recipe.py) where it sets one, else the value shown"
    )
    add_settings_options(dqn, DQNConfig, skip=_DQN_FLAGS_ABOVE)
    env = p.add_argument_group(
        "environment settings (EnvConfig, switching/env_config.py); default: the recipe's "
        "where it sets one, else the value shown"
    )
    add_settings_options(env, EnvConfig, skip=_ENV_FLAGS_ABOVE)
    p.set_defaults(func=cmd_train)


def _load_inputs(args: argparse.Namespace) -> tuple[EpisodeTable, dict[str, Any]]:
    if args.beliefs is not None:
        return EpisodeTable.load(args.beliefs), {"beliefs": str(args.beliefs)}
    if args.data is None or args.intent is None:
        raise ModeswitchError("give --beliefs NPZ, or --data PATH with --intent MODEL")
    from modeswitch.data import load_dataset

    try:
        from modeswitch.intent import IntentRecogniser  # type: ignore[attr-defined]
    except ImportError:
        raise ModeswitchError(
            "the intention recogniser (modeswitch.intent) is not available; "
            "pass --beliefs NPZ instead"
        ) from None
    dataset = load_dataset(args.data)
    recogniser = IntentRecogniser.load(args.intent)
    beliefs = recogniser.belief_trajectories(dataset)
    table = EpisodeTable.from_trajectories(beliefs, dataset.labels, dataset.classes)
    return table, {"data": str(args.data), "intent": str(args.intent)}


def _curves(args: argparse.Namespace, train_table: EpisodeTable) -> tuple[ErrorCurve, ErrorCurve]:
    from modeswitch.switching.synthetic import measured_belief_error

    if args.eps_t is None:
        raise ModeswitchError(
            "--eps-t JSON is required (the trajectory stage's eps_t curve, "
            "eps_t_executed.json for the closed-loop one)"
        )
    eps_t = ErrorCurve.load(args.eps_t)
    if args.eps_c is not None:
        return ErrorCurve.load(args.eps_c), eps_t
    pct = np.arange(10.0, 101.0, 10.0)
    eps_c = ErrorCurve(
        "eps_c",
        pct,
        measured_belief_error(train_table, pct),
        source="measured from the training split's beliefs",
    )
    return eps_c, eps_t


def cmd_train(args: argparse.Namespace) -> int:
    table, sources = _load_inputs(args)
    train_table, _ = table.split(args.test_fraction, args.seed)
    eps_c, eps_t = _curves(args, train_table)
    options = {"psi": args.psi, "outcome": args.outcome, **settings_overrides(args, EnvConfig)}
    if args.slot_reward is not None:
        options["slot_reward"] = args.slot_reward
    if args.detection_margin is not None:
        options["detection_margin"] = args.detection_margin
    env_config = recipe.env_config(train_table, args.reward, **options)
    model = recipe.completion_model(
        eps_c,
        eps_t,
        train_table,
        env_config,
        rho=args.rho,
        eps_d=args.eps_d,
        eps_q=args.eps_q,
        form=args.form,
        eps_f=args.eps_f,
    )
    eps_f = model.eps_f
    sizes = {"num_envs": args.num_envs} if args.num_envs is not None else {}
    given = settings_overrides(args, DQNConfig)
    config = DQNConfig(
        **recipe.dqn_overrides(env_config, total_steps=args.steps, seed=args.seed, **sizes, **given)
    )
    policy, log = train(
        config,
        train_table,
        model,
        env_config,
        out_dir=args.out,
        resume=not args.no_resume,
        eval_table=None,
        progress=not args.quiet,
    )
    fit = fit_threshold(train_table, model, env_config, seed=args.seed)
    extra = {
        "inputs": sources,
        "split": {"test_fraction": args.test_fraction, "seed": args.seed},
        "completion": model.describe(),
        "threshold": {
            "tau": fit.tau,
            "min_time": fit.min_time,
            "feasible": fit.feasible,
            "train_comm_load_reduction": fit.comm_load_reduction,
            "train_task_completion": fit.task_completion,
        },
        "classes": list(table.classes),
    }
    save_agent(args.out, policy, config, env_config, extra)
    write_json(args.out / "training_log.json", log)
    write_bytes(args.out / "training_log.csv", _csv(log).encode())
    print(
        f"wrote {args.out} ({len(log)} log rows, eps_f = {eps_f:.4f}, threshold tau = "
        f"{fit.tau}, min_time = {fit.min_time})"
    )
    return 0


def _csv(rows: list[dict[str, float]]) -> str:
    keys = sorted({k for row in rows for k in row}, key=lambda k: (k != "step", k))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=keys)
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _recorded_beliefs(agent: Path, recorded: str) -> Path | None:
    """agent.json's belief table: as recorded (relative to where training ran), else relative to
    the agent folder (the pipeline writes it there)."""
    if not recorded:
        return None
    as_recorded = Path(recorded)
    return as_recorded if as_recorded.is_file() else agent / recorded


def _agent_context(agent: Path, beliefs: Path | None, can_pass_beliefs: bool = True):
    policy, meta = load_agent(agent)
    path = beliefs or _recorded_beliefs(Path(agent), meta.get("inputs", {}).get("beliefs", ""))
    if path is None or not path.is_file():
        where = f"is not at {str(path)!r}" if path else "is not named in agent.json"
        todo = "pass --beliefs NPZ" if can_pass_beliefs else "put it back"
        raise ModeswitchError(f"{agent}: {todo} (the table the agent trained on {where})")
    table = EpisodeTable.load(path)
    check_agent_classes(agent, meta, table.classes, path)
    try:
        split = meta["split"]
        if "test_episodes" in split:  # the reproduce pipeline's held-out fold
            test_table = table.subset(_episode_indices(split["test_episodes"], table, agent))
        else:
            _, test_table = table.split(float(split["test_fraction"]), int(split["seed"]))
        model = CompletionModel.from_description(meta["completion"])
        env_config = EnvConfig.from_dict(meta["env"])
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise ModeswitchError(
            f"{Path(agent) / 'agent.json'}: fields 'split', 'completion' and "
            f"'env' are missing or malformed ({exc.__class__.__name__}: "
            f"{exc})"
        ) from None
    return policy, meta, test_table, model, env_config


def _episode_indices(values: Any, table: EpisodeTable, agent: Path) -> np.ndarray:
    n = table.n_episodes
    if not (
        isinstance(values, list)
        and values
        and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v < n for v in values)
    ):
        raise ModeswitchError(
            f"{Path(agent) / 'agent.json'}: field 'split.test_episodes' must list episode "
            f"indices in 0..{n - 1} of the belief table"
        )
    return np.asarray(values, dtype=np.int64)


def _read_log(path: Path) -> list[dict[str, float]]:
    try:
        log = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModeswitchError(f"{path}: not a readable training log ({exc})") from None
    if not isinstance(log, list) or not log or not all(isinstance(row, dict) for row in log):
        raise ModeswitchError(f"{path}: expected a non-empty JSON list of log rows")
    for i, row in enumerate(log):
        bad = [k for k, v in row.items() if not (v is None or isinstance(v, int | float))]
        missing = [k for k in _LOG_FIELDS if k not in row]
        if bad or missing:
            raise ModeswitchError(
                f"{path}: row {i} needs the fields {list(_LOG_FIELDS)}, numbers only "
                f"(missing {missing}, not numbers {bad})"
            )
    return log


_LOG_FIELDS = ("step", "P_o", "load_reduction", "epsilon")  # what the training curve plots


def evaluate_agent(agent: Path, beliefs: Path | None = None) -> dict[str, Any]:
    """The eval report: per policy summaries on the held-out episodes, and the goals."""
    policy, meta, test_table, model, env_config = _agent_context(agent, beliefs)
    threshold = ThresholdPolicy.from_agent_meta(
        meta, str(Path(agent) / "agent.json"), test_table.n_classes
    )
    policies = {
        "dqn": policy,
        "conventional": conventional_policy,
        "threshold": threshold,
        "oracle": oracle_results(test_table, model, env_config),
    }
    results = evaluate_policies(policies, test_table, model, env_config)
    dqn, oracle = results["dqn"], results["oracle"]
    goals = {
        "dqn_half_load_removed": dqn["comm_load_reduction"] >= 0.5,
        "dqn_p_o_at_least_psi": dqn["task_completion_probability"] >= env_config.psi,
        "dqn_task_success_at_least_psi": dqn["task_success"] >= env_config.psi,
        "dqn_vs_oracle_reduction": dqn["comm_load_reduction"]
        / max(oracle["comm_load_reduction"], 1e-12),
    }
    return {
        "episodes": test_table.n_episodes,
        "psi": env_config.psi,
        "outcome": env_config.outcome,
        "policies": results,
        "goals": goals,
    }


def cmd_eval(args: argparse.Namespace) -> int:
    report = evaluate_agent(args.agent, args.beliefs)
    if args.json:
        print(json_text(report))
        return 0
    print(
        f"{report['episodes']} held-out episodes, psi = {report['psi']}, outcome "
        f"{report['outcome']}"
    )
    print(
        f"{'policy':<13}{'load red.':>10}{'P_o':>8}{'task':>8}{'success':>9}{'switches':>10}"
        f"{'fallbacks':>10}"
    )
    for name, r in report["policies"].items():
        print(
            f"{name:<13}{r['comm_load_reduction']:>10.3f}{r['task_completion_probability']:>8.3f}"
            f"{r['task_success']:>8.3f}{r['success_rate']:>9.3f}{r['switches']:>10.2f}"
            f"{r['fallbacks']:>10.2f}"
        )
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from modeswitch.switching.plots import plot_task_example, plot_training_curve

    policy, _, test_table, model, env_config = _agent_context(args.agent, None, False)
    out = args.out or arguments.checked(arguments.output_dir, args.agent)
    log_path = args.agent / "training_log.json"
    if not log_path.is_file():
        raise ModeswitchError(f"{log_path}: no training log (train the agent first)")
    if not 0 <= args.episode < test_table.n_episodes:
        raise ModeswitchError(f"--episode must be in [0, {test_table.n_episodes})")
    plot_training_curve(_read_log(log_path), out / "training_curve.png", env_config.psi)
    trace = trace_episode(policy, test_table, model, env_config, args.episode)
    plot_task_example(trace, out / "task_example.png")
    print(f"wrote {out / 'training_curve.png'} and {out / 'task_example.png'}")
    return 0


_CURVES = ("eps_c", "eps_t")  # the error curves synth-beliefs writes into --curves


def cmd_synth(args: argparse.Namespace) -> int:
    from modeswitch.switching import synthetic

    # --out ends in .npz, so it is never one of the curves' files
    curve_files = [] if args.curves is None else [args.curves / f"{n}.json" for n in _CURVES]
    synthetic.SyntheticBeliefs().table(args.episodes, args.seed).save(args.out)
    if args.curves is not None:
        ErrorCurve(
            "eps_c",
            np.array(synthetic.REALISTIC_EPS_C_PCT),
            np.array(synthetic.REALISTIC_EPS_C),
            source="synthetic",
        ).save(curve_files[0])
        ErrorCurve(
            "eps_t",
            np.array(synthetic.PAPER_EPS_T_PCT),
            np.array(synthetic.PAPER_EPS_T),
            mapping="rrmse",
            source="paper table (LSTM testing RRMSE)",
        ).save(curve_files[1])
    print(f"wrote {args.out}")
    return 0
