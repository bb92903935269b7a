"""``modeswitch intent``: train, evaluate and plot the user intention recogniser.

- ``intent train --data PATH --out MODEL``: train on the whole data set, write the model file.
- ``intent eval --data PATH [--folds K]``: k-fold cross-validation by episode (retrains per fold).
- ``intent eval --data PATH --model MODEL``: evaluate a trained model on a (held-out) data set.
  With ``--model`` and ``--folds`` both, CV retrains with the model's recorded hyper-parameters.
- ``intent plot --results JSON --out PNG``: accuracy against observation length with std band.
"""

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
from modeswitch.errors import ModeswitchError, ModeswitchWarning
from modeswitch.intent import FCNConfig, IntentConfig, RocketConfig, TrainingConfig
from modeswitch.intent.config import IntentConfigError

# Option names from before they were generated from the settings (#18).
_OLD_FLAGS = {"max_epochs": ("--epochs",), "kernel_sizes": ("--kernels",)}
_BLOCKS = (FCNConfig, TrainingConfig, RocketConfig)


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "intent",
        description=__doc__,
        help="user intention recogniser (task-level predictor)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(dest="intent_command", metavar="ACTION")
    commands.required = True

    train = commands.add_parser("train", help="train on a data set and write a model file")
    train.add_argument("--data", type=Path, required=True, help="data set NPZ")
    train.add_argument(
        "--out",
        type=arguments.output_file_of(".safetensors"),
        required=True,
        help="model file to write (.safetensors)",
    )
    _add_training_options(train)
    train.set_defaults(func=_train)

    evaluate = commands.add_parser(
        "eval", help="accuracy per observation length (CV, or a trained model on a data set)"
    )
    evaluate.add_argument("--data", type=Path, required=True, help="data set NPZ")
    evaluate.add_argument(
        "--model", type=Path, help="evaluate this trained model on --data (no retraining)"
    )
    evaluate.add_argument(
        "--folds",
        type=arguments.positive_int,
        default=None,
        help="k-fold cross-validation by episode (default 5 without --model)",
    )
    evaluate.add_argument(
        "--fold",
        type=arguments.nonnegative_int,
        action="append",
        default=None,
        metavar="I",
        help="run only fold I of the k-fold split (repeatable; fold I "
        "trains with seed + I, as in the full CV)",
    )
    evaluate.add_argument("--json", action="store_true", help="print the result as JSON")
    evaluate.add_argument(
        "--out",
        type=arguments.output_file_of(".json"),
        help="write the result JSON here (input of 'intent plot')",
    )
    evaluate.add_argument(
        "--curve-out",
        type=arguments.output_file_of(".json"),
        help="write the error curve eps_c(x) JSON here",
    )
    _add_training_options(evaluate)
    evaluate.set_defaults(func=_eval)

    plot = commands.add_parser("plot", help="accuracy vs observation length PNG")
    plot.add_argument(
        "--results",
        type=Path,
        required=True,
        nargs="+",
        help="result JSON(s) of 'intent eval --out' or eps_c curves",
    )
    plot.add_argument(
        "--out", type=arguments.output_file_of(".png"), required=True, help="PNG to write"
    )
    plot.set_defaults(func=_plot)


def _add_training_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(
        "training (defaults: the ensemble; the network's settings are the paper's)"
    )
    group.add_argument("--seed", type=arguments.seed, default=0)
    group.add_argument(
        "--method",
        choices=("fcn", "rocket", "ensemble"),
        default=None,
        help="ensemble (default): the mean of the causal CNN and the feature recogniser, the "
        "most accurate of the three on the open benchmark's real recordings (docs/intent.md); "
        "fcn: the causal CNN alone (the paper's, the fastest per slot); rocket: the "
        "streaming MiniRocket-style feature recogniser alone (fits in seconds)",
    )
    for block in _BLOCKS:
        add_settings_options(group, block, aliases=_OLD_FLAGS)
    group.add_argument(
        "--threads", type=arguments.positive_int, default=None, help="torch threads (default: all)"
    )
    arguments.add_quiet(group, "--no-progress")  # --no-progress: the name before #18


def _params(args: argparse.Namespace, base: Any = None) -> Any:
    """The settings of the options given, over ``base`` (default: the defaults)."""
    base = base or IntentConfig()
    network = settings_overrides(args, FCNConfig)
    if "kernel_sizes" in network and "dilations" not in network:
        network["dilations"] = (1,) * len(network["kernel_sizes"])
    rocket = settings_overrides(args, RocketConfig)
    training = settings_overrides(args, TrainingConfig)
    if "min_prefix_fraction" in training:  # one option for both, as before the blocks
        rocket.setdefault("rocket_min_prefix_fraction", training["min_prefix_fraction"])
    method = args.method if args.method is not None else base.method
    try:
        return IntentConfig(
            method=method,
            network=apply_settings(FCNConfig, base.network, network),
            training=apply_settings(TrainingConfig, base.training, training),
            rocket=apply_settings(RocketConfig, base.rocket, rocket),
        )
    except IntentConfigError as exc:
        raise ModeswitchError(str(exc)) from None


def _set_threads(args: argparse.Namespace) -> None:
    if args.threads is not None:
        import torch

        if args.threads < 1:
            raise ModeswitchError(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)


def _train(args: argparse.Namespace) -> int:
    from modeswitch.data import load_dataset
    from modeswitch.intent import IntentRecogniser

    _set_threads(args)
    dataset = load_dataset(args.data)
    params = _params(args)
    try:
        model = IntentRecogniser(params).fit(dataset, seed=args.seed, progress=not args.quiet)
    except ModeswitchError as exc:
        raise ModeswitchError(f"training on {args.data}: {exc}") from None
    model.save(args.out)
    info = model.training_info_
    trained = (
        f"{info['epochs']} epochs (best {info['best_epoch'] + 1})"
        if "epochs" in info
        else f"{info['rocket']['features']} features"
    )
    print(
        f"wrote {args.out}: {len(dataset)} episodes, {len(model.classes_)} classes, "
        f"method {model.params.method}, {trained}, {info['seconds']:.1f} s"
    )
    return 0


def _eval(args: argparse.Namespace) -> int:
    from modeswitch.data import load_dataset
    from modeswitch.intent import IntentRecogniser, cross_validate, evaluate_model

    _set_threads(args)
    dataset = load_dataset(args.data)
    started = time.perf_counter()
    model = IntentRecogniser.load(args.model) if args.model else None
    if args.fold is not None and model is not None and args.folds is None:
        raise ModeswitchError("--fold picks folds of a cross-validation: give --folds too")
    if model is not None and args.folds is None:
        as_trained = "--model without --folds evaluates that model as trained"
        warn_unused(args, _BLOCKS, as_trained)
        if args.method is not None and args.method != model.params.method:
            warnings.warn(
                f"--method {args.method} ignored: {as_trained} (method {model.params.method})",
                ModeswitchWarning,
                stacklevel=1,
            )
        source = f"model {args.model} on {args.data}"
        try:
            result = evaluate_model(model, dataset, source=source)
        except ModeswitchError as exc:
            raise ModeswitchError(f"{source}: {exc}") from None
    else:
        folds = 5 if args.folds is None else args.folds
        params = _params(args, model.params if model is not None else None)
        result = cross_validate(
            dataset,
            params,
            folds=folds,
            seed=args.seed,
            progress=not args.quiet,
            only_folds=args.fold,
            source=_cv_source(folds, args.fold, args.data),
        )
    result.info["data"] = str(args.data)
    result.info["wall_seconds"] = round(time.perf_counter() - started, 2)
    if args.out:
        write_json(args.out, result.to_json())
    if args.curve_out:
        write_json(args.curve_out, result.error_curve())
    if args.json:
        print(json_text(result.to_json()))
    else:
        print(f"{result.source} ({result.info['wall_seconds']:.1f} s)")
        print(result.table())
    return 0


def _cv_source(folds: int, only: list[int] | None, data: Path) -> str:
    picked = "" if only is None else f" (fold {', '.join(map(str, sorted(set(only))))})"
    return f"{folds}-fold CV{picked} on {data}"


def _plot(args: argparse.Namespace) -> int:
    from modeswitch.intent.plots import plot_accuracy, read_accuracy_json

    plot_accuracy([read_accuracy_json(p) for p in args.results], args.out)
    print(f"wrote {args.out}")
    return 0
