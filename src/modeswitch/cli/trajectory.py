"""``modeswitch trajectory``: train, evaluate and plot the trajectory-level predictors."""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path
from typing import Any

from modeswitch.atomic import json_text, write_json
from modeswitch.cli import arguments
from modeswitch.cli.settings_options import (
    add_settings_options,
    apply_settings,
    settings_overrides,
    warn_unused,
)
from modeswitch.errors import ModeswitchError
from modeswitch.trajectory.train import PredictorConfig

ARCHS = ("lstm", "cnn")
TASK_SPACE = "task_space"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("trajectory", help="trajectory-level predictors (LSTM, CNN)")
    commands = parser.add_subparsers(dest="command", metavar="SUBCOMMAND")
    commands.required = True

    train = commands.add_parser("train", help="train a predictor on a whole data set")
    train.add_argument("--data", type=Path, required=True)
    train.add_argument(
        "--model",
        choices=(*ARCHS, TASK_SPACE),
        default="lstm",
        help="lstm or cnn (joint space, the paper's) or task_space (the pen path "
        "of the best-matching training letter, docs/trajectory.md)",
    )
    train.add_argument(
        "--out", type=arguments.output_dir, required=True, help="output model folder"
    )
    _add_training_options(train)
    train.set_defaults(func=_train)

    ev = commands.add_parser("eval", help="RRMSE per observation length (k-fold CV) and eps_t")
    ev.add_argument("--data", type=Path, required=True)
    ev.add_argument(
        "--model",
        type=_kind_or_folder,
        default="both",
        help="lstm, cnn or both: cross-validate (default both); or a trained model "
        "folder: measure it on every episode of --data (./lstm for a folder named lstm)",
    )
    ev.add_argument("--folds", type=arguments.positive_int, default=5)
    ev.add_argument(
        "--baselines",
        action="store_true",
        help="also cross-validate constant velocity, class template and ProMP",
    )
    ev.add_argument("--json", action="store_true", help="print the results as JSON")
    ev.add_argument(
        "--out",
        type=arguments.output_file_of(".json"),
        default=None,
        help="write the full results JSON here",
    )
    ev.add_argument(
        "--curve-out",
        type=arguments.output_file_of(".json"),
        default=None,
        help="write eps_t(x) (mapping rrmse) of the LSTM (or the model) here",
    )
    ev.add_argument(
        "--executed-curve-out",
        type=arguments.output_file_of(".json"),
        default=None,
        help="with a model folder: execute its completions of every episode of "
        "--data (held-out data) on the simulated Panda and write eps_t(x) "
        "(mapping executed) here",
    )
    ev.add_argument(
        "--criterion",
        choices=("task", "strict"),
        default="task",
        help="success criterion of --executed-curve-out (docs/trajectory.md)",
    )
    ev.add_argument(
        "--train-data",
        type=Path,
        default=None,
        help="the model's training data: the complete letters the criteria judge "
        "against (default --data itself, which then judges letters it has seen)",
    )
    _add_training_options(ev)
    ev.set_defaults(func=_eval)

    plot = commands.add_parser("plot", help="PNG: observed, predicted and true parts")
    plot.add_argument("--data", type=Path, required=True)
    plot.add_argument("--model", type=Path, required=True, help="trained model folder")
    plot.add_argument(
        "--out", type=arguments.output_file_of(".png"), required=True, help="output PNG"
    )
    plot.add_argument("--episodes", type=arguments.positive_int, default=4)
    plot.add_argument(
        "--observation",
        type=arguments.observed_percent,
        default=50.0,
        help="observed %% of the task",
    )
    plot.add_argument(
        "--estimated-horizon",
        action="store_true",
        help="let the model estimate the remaining duration",
    )
    plot.add_argument("--seed", type=arguments.seed, default=0, help="which episodes are drawn")
    plot.add_argument(
        "--executed",
        action="store_true",
        help="also execute each prediction on the simulated Panda and draw it",
    )
    plot.set_defaults(func=_plot)


def _add_training_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=arguments.seed, default=0)
    parser.add_argument(
        "--channels",
        default=None,
        help="comma-separated channels to predict (default: q*, else all)",
    )
    parser.add_argument("--threads", type=arguments.positive_int, default=2, help="torch threads")
    arguments.add_quiet(parser)
    group = parser.add_argument_group(
        "predictor settings (PredictorConfig, trajectory/train.py; --model picks the arch)"
    )
    add_settings_options(group, PredictorConfig, skip=("arch", "channels", "seed"))


def _config(args: argparse.Namespace, arch: str) -> Any:
    channels = None if args.channels is None else tuple(c.strip() for c in args.channels.split(","))
    if channels is not None and not all(channels):
        raise ModeswitchError(
            f"--channels {args.channels!r}: expected channel names separated by commas"
        )
    return apply_settings(
        PredictorConfig,
        None,
        {
            **settings_overrides(args, PredictorConfig),
            "arch": arch,
            "seed": args.seed,
            "channels": channels,
        },
    )


def _set_threads(threads: int) -> None:
    import torch

    torch.set_num_threads(max(1, threads))


def _train(args: argparse.Namespace) -> int:
    from modeswitch.data import load_dataset
    from modeswitch.trajectory import TrajectoryPredictor, save_predictor
    from modeswitch.trajectory.io import check_model_target

    _set_threads(args.threads)
    check_model_target(args.out)  # before the work, not after it
    dataset = load_dataset(args.data)
    if args.model == TASK_SPACE:
        from modeswitch.trajectory.task_space import TaskSpaceCompletion

        warn_unused(args, [PredictorConfig], "they train the LSTM and CNN, not task_space")

        bank = TaskSpaceCompletion().fit(dataset, progress=not args.quiet)
        save_predictor(bank, args.out)
        print(f"wrote {args.out}: task_space, a bank of {len(bank.tips_)} letters")
        return 0
    predictor = TrajectoryPredictor(_config(args, args.model)).fit(dataset, progress=not args.quiet)
    save_predictor(predictor, args.out)
    h = predictor.history_
    print(
        f"wrote {args.out}: {args.model}, {len(h.val_loss)} epochs (best {h.best_epoch + 1}, "
        f"validation MSE {min(h.val_loss):.5f}) in {h.train_time_s:.1f} s"
    )
    return 0


_KINDS = ("lstm", "cnn", "both")


def _kind_or_folder(text: str) -> str | Path:
    """A model kind to cross-validate, as given; anything else is the path of a model folder
    (a Path, so that no output of the command may replace a file in it)."""
    return text if text in _KINDS else Path(text)


def _eval(args: argparse.Namespace) -> int:
    from modeswitch.data import load_dataset
    from modeswitch.trajectory import rrmse_curve, write_curve

    if args.model in _KINDS and Path(args.model).is_dir():
        warnings.warn(
            f"--model {args.model}: cross-validating the model kind; for the folder of that "
            f"name, write --model ./{args.model}",
            stacklevel=1,
        )
    if args.executed_curve_out is not None and args.model in _KINDS:
        raise ModeswitchError("--executed-curve-out needs --model MODEL_FOLDER")
    _set_threads(args.threads)
    dataset = load_dataset(args.data)
    start = time.perf_counter()
    if args.model in _KINDS:
        results = _cross_validate(args, dataset)
        curve_method = "lstm" if "lstm" in results["methods"] else args.model
    elif Path(args.model).is_dir() or Path(args.model).exists():
        warn_unused(args, [PredictorConfig], "a model folder is evaluated as trained")
        results = _measure_model(args, dataset)
        curve_method = "model"
    else:
        raise ModeswitchError(
            f"--model {str(args.model)!r}: no such folder; expected lstm, cnn, both or a "
            "model folder"
        )
    curve = _executed_curve(args, dataset) if args.executed_curve_out is not None else None
    results["wall_time_s"] = round(time.perf_counter() - start, 1)
    results["torch_threads"] = args.threads
    results["data"] = str(args.data)
    if curve is not None:
        results["executed_eps_t"] = curve
    # every output once all of the work has succeeded: a failure leaves none of them
    if args.out is not None:
        write_json(args.out, results)
    if args.curve_out is not None:
        write_curve(args.curve_out, rrmse_curve(results, curve_method))
    if curve is not None:
        write_curve(args.executed_curve_out, curve)
    print(json_text(results) if args.json else format_table(results))
    return 0


def _cross_validate(args: argparse.Namespace, dataset: Any) -> dict[str, Any]:
    from modeswitch.trajectory import BASELINES, TrajectoryPredictor, cross_validate

    archs = ARCHS if args.model == "both" else (args.model,)
    methods: dict[str, Any] = {
        arch: (lambda a=arch: TrajectoryPredictor(_config(args, a))) for arch in archs
    }
    if args.baselines:
        channels = _config(args, "lstm").channels
        methods.update(
            {name: (lambda c=cls: c(channels=channels)) for name, cls in BASELINES.items()}
        )
    return cross_validate(
        dataset, methods, folds=args.folds, seed=args.seed, progress=not args.quiet
    )


def _measure_model(args: argparse.Namespace, dataset: Any) -> dict[str, Any]:
    """A trained model on every episode of the data: test RRMSE only, a single 'fold'."""
    import numpy as np

    from modeswitch.trajectory import CURVE_PCT, OBSERVATION_PCT, load_predictor
    from modeswitch.trajectory.evaluate import measure_fold

    predictor = load_predictor(args.model)
    _check_fits(predictor, dataset, args)
    every = np.arange(len(dataset))
    fold = measure_fold(
        predictor, dataset, every, every, OBSERVATION_PCT, CURVE_PCT, "episode_range"
    )
    zeros = [0.0] * len(OBSERVATION_PCT)
    method = {
        "test_rrmse_pct": fold["test"],
        "test_rrmse_pct_std": zeros,
        "curve_test_rrmse_pct": fold["curve"],
        "curve_test_rrmse_pct_std": [0.0] * len(CURVE_PCT),
        "estimated_test_rrmse_pct": fold["estimated"],
        "estimated_test_rrmse_pct_std": zeros,
        "duration_mae_slots": fold["dur_slots"],
        "duration_mae_pct_of_remaining": fold["dur_pct_remaining"],
        "duration_mae_pct_of_task": fold["dur_pct_task"],
        "model": str(args.model),
        "arch": getattr(predictor.config, "arch", predictor.name),
    }
    return {
        "observation_pct": list(OBSERVATION_PCT),
        "curve_pct": list(CURVE_PCT),
        "folds": 1,
        "seed": getattr(predictor.config, "seed", None),
        "normaliser": "episode_range",
        "episodes": len(dataset),
        "methods": {"model": method},
    }


def format_table(results: dict[str, Any]) -> str:
    """The paper's table: RRMSE (%) per observation length, mean +- std over folds."""
    pct = results["observation_pct"]
    lines = [
        f"RRMSE (%) over {results['folds']} fold(s), {results['episodes']} episodes "
        "(oracle horizon unless marked 'estimated')",
        f"{'method':<20}{'error':<22}" + "".join(f"{p:>10}%{'':6}" for p in pct),
    ]
    rows = (
        ("train_rrmse_pct", "training RRMSE"),
        ("test_rrmse_pct", "testing RRMSE"),
        ("estimated_test_rrmse_pct", "testing, estimated"),
        ("duration_mae_pct_of_remaining", "duration MAE % rem."),
    )
    for name, m in results["methods"].items():
        for key, title in rows:
            if key not in m:
                continue
            cells = "".join(
                f"{mean:>10.2f} ±{std:>5.2f}"
                for mean, std in zip(m[key], m.get(f"{key}_std", [0] * len(pct)), strict=True)
            )
            lines.append(f"{name:<20}{title:<22}{cells}")
    for arch, paper in results.get("paper_rrmse_pct", {}).items():
        if arch in results["methods"]:
            for key, title in (("train", "training RRMSE"), ("test", "testing RRMSE")):
                lines.append(
                    f"{'paper ' + arch:<20}{title:<22}"
                    + "".join(f"{v:>10.2f}{'':7}" for v in paper[key])
                )
    return "\n".join(line.rstrip() for line in lines)


def _plot(args: argparse.Namespace) -> int:
    import numpy as np

    from modeswitch.data import load_dataset
    from modeswitch.trajectory import load_predictor
    from modeswitch.trajectory.plots import plot_predictions

    dataset = load_dataset(args.data)
    predictor = load_predictor(args.model)
    _check_fits(predictor, dataset, args)
    rng = np.random.default_rng(args.seed)
    chosen = rng.choice(len(dataset), size=min(args.episodes, len(dataset)), replace=False)
    indices = sorted(chosen.tolist())
    executed = _execute_for_plot(args, dataset, predictor, indices) if args.executed else None
    plot_predictions(
        predictor,
        dataset,
        indices,
        args.observation / 100,
        args.out,
        fk=_panda_fk(predictor.channels_, dataset),
        oracle_horizon=not args.estimated_horizon,
        executed=executed,
    )
    print(f"wrote {args.out}")
    return 0


def _execute_for_plot(
    args: argparse.Namespace, dataset: Any, predictor: Any, indices: list[int]
) -> dict[int, Any]:
    """Executed pen paths of the plotted predictions, with each completion's verdict printed."""
    from modeswitch.trajectory import check_completion, nearest_template_classifier, panda_executor
    from modeswitch.trajectory.evaluate import prefix_length

    writer = _panda_writer(dataset, predictor.channels_)
    execute = panda_executor(writer, dataset.channels)
    classify = nearest_template_classifier(dataset)
    out = {}
    try:
        for i in indices:
            episode = dataset.episodes[i]
            switch = prefix_length(episode.length, args.observation / 100)
            horizon = None if args.estimated_horizon else episode.length - switch
            predicted = predictor.predict(episode.k[:, :switch], episode.label, horizon)
            execution = execute(episode, switch, predicted, predictor.channels_)
            check = check_completion(
                episode.ee[:, :switch],
                execution,
                episode.ee,
                episode.label,
                episode.pen_down,
                classify,
            )
            print(
                f"episode {i} ({episode.label}): "
                f"{'completed' if check.success else 'failed: ' + '; '.join(check.reasons)}"
            )
            out[i] = execution.ee
    finally:
        writer.close()
    return out


def _executed_curve(args: argparse.Namespace, dataset: Any) -> dict[str, Any]:
    from modeswitch.data import load_dataset
    from modeswitch.experiments.completions import fit_letter_judge
    from modeswitch.trajectory import executed_failure_curve, load_predictor, panda_executor
    from modeswitch.trajectory.execution import (
        nearest_template_classifier,
        strict_judge,
        task_judge,
    )

    predictor = load_predictor(args.model)
    _check_fits(predictor, dataset, args)
    train = load_dataset(args.train_data) if args.train_data is not None else dataset
    judge = (
        task_judge(fit_letter_judge(train))
        if args.criterion == "task"
        else strict_judge(nearest_template_classifier(train))
    )
    writer = _panda_writer(dataset, predictor.channels_)
    try:
        return executed_failure_curve(
            predictor,
            dataset,
            panda_executor(writer, dataset.channels),
            judge=judge,
            progress=not args.quiet,
            source=f"closed-loop completions on the simulated Panda by {args.model} of every "
            f"episode of {args.data}, estimated horizon, criterion {args.criterion}",
        )
    finally:
        writer.close()


def _panda_writer(dataset: Any, channels: tuple[str, ...]) -> Any:
    """The simulated Panda, configured as the one that recorded the data set."""

    if channels != tuple(f"q{i}" for i in range(1, 8)):
        raise ModeswitchError(
            "closed-loop execution needs a model that predicts q1..q7 of the "
            f"Panda; this one predicts {list(channels)}"
        )
    from modeswitch.testbed.panda import PandaWriter, TestbedConfig

    return PandaWriter(TestbedConfig.of_dataset(dataset))


def _panda_fk(channels: tuple[str, ...], dataset: Any) -> Any:
    """The Panda's pen-tip forward kinematics when the model predicts its 7 joint angles."""
    if channels != tuple(f"q{i}" for i in range(1, 8)):
        return None
    try:
        from modeswitch.testbed.panda import PandaKinematics, TestbedConfig
    except ImportError:
        return None
    return PandaKinematics(TestbedConfig.of_dataset(dataset)).tip_path


def _check_fits(predictor: Any, dataset: Any, args: argparse.Namespace) -> None:
    from modeswitch.trajectory.io import check_fits

    check_fits(predictor, dataset, args.model, args.data)
