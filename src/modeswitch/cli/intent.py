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
from typing import Any

from modeswitch.atomic import json_text, write_json
from modeswitch.cli import arguments
from modeswitch.errors import ModeswitchError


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
    train.add_argument("--data", required=True, help="data set NPZ")
    train.add_argument(
        "--out",
        type=arguments.output_file,
        required=True,
        help="model file to write (.safetensors)",
    )
    _add_training_options(train)
    train.set_defaults(func=_train)

    evaluate = commands.add_parser(
        "eval", help="accuracy per observation length (CV, or a trained model on a data set)"
    )
    evaluate.add_argument("--data", required=True, help="data set NPZ")
    evaluate.add_argument("--model", help="evaluate this trained model on --data (no retraining)")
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
        type=arguments.output_file,
        help="write the result JSON here (input of 'intent plot')",
    )
    evaluate.add_argument(
        "--curve-out", type=arguments.output_file, help="write the error curve eps_c(x) JSON here"
    )
    _add_training_options(evaluate)
    evaluate.set_defaults(func=_eval)

    plot = commands.add_parser("plot", help="accuracy vs observation length PNG")
    plot.add_argument(
        "--results",
        required=True,
        nargs="+",
        help="result JSON(s) of 'intent eval --out' or eps_c curves",
    )
    plot.add_argument("--out", type=arguments.output_file, required=True, help="PNG to write")
    plot.set_defaults(func=_plot)


def _add_training_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("training (defaults: the paper's settings)")
    group.add_argument("--seed", type=arguments.seed, default=0)
    group.add_argument(
        "--method",
        choices=("fcn", "rocket", "ensemble"),
        default=None,
        help="fcn: the causal CNN (default); rocket: the streaming MiniRocket-style feature "
        "recogniser (fits in seconds, suits a few dozen short recordings); ensemble: both",
    )
    group.add_argument(
        "--epochs", type=arguments.positive_int, default=None, help="maximum epochs (default 200)"
    )
    group.add_argument(
        "--patience", type=arguments.positive_int, default=None, help="early stopping (default 10)"
    )
    group.add_argument("--batch-size", type=arguments.positive_int, default=None, help="default 64")
    group.add_argument(
        "--learning-rate", type=arguments.positive_float, default=None, help="Adam, default 1e-3"
    )
    group.add_argument(
        "--filters", type=arguments.positive_int, default=None, help="per conv layer, default 128"
    )
    group.add_argument("--kernels", default=None, help="conv kernel sizes, default 8,5,3")
    group.add_argument("--dilations", default=None, help="conv dilations, default 1,1,1")
    group.add_argument(
        "--min-prefix-fraction",
        type=arguments.probability,
        default=None,
        help="shortest training prefix, as a fraction of its episode (default 0.05)",
    )
    group.add_argument(
        "--prefix-weight-power",
        type=arguments.finite_float,
        default=None,
        help="a prefix of t of L slots weighs (t/L)^p in the loss",
    )
    group.add_argument(
        "--recent-window",
        type=arguments.nonnegative_int,
        default=None,
        help="also pool the features of the last W slots (0: global mean only)",
    )
    group.add_argument(
        "--threads", type=arguments.positive_int, default=None, help="torch threads (default: all)"
    )
    group.add_argument(
        "--quiet",
        "--no-progress",
        dest="quiet",
        action="store_true",
        help="no progress bars (--no-progress: the older name)",
    )


def _params(args: argparse.Namespace, base: Any = None) -> Any:
    from modeswitch.intent import IntentConfig

    values = (base or IntentConfig()).to_dict()
    overrides = {
        "method": args.method,
        "max_epochs": args.epochs,
        "patience": args.patience,
        "batch_size": args.batch_size,
        "learning_rate": args.learning_rate,
        "filters": args.filters,
        "kernel_sizes": _int_list(args.kernels, "--kernels"),
        "dilations": _int_list(args.dilations, "--dilations"),
        "min_prefix_fraction": args.min_prefix_fraction,
        "prefix_weight_power": args.prefix_weight_power,
        "recent_window": args.recent_window,
    }
    values.update({k: v for k, v in overrides.items() if v is not None})
    if args.kernels is not None and args.dilations is None:
        values["dilations"] = [1] * len(values["kernel_sizes"])
    return IntentConfig.from_dict(values)


def _int_list(text: str | None, flag: str) -> list[int] | None:
    if text is None:
        return None
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ModeswitchError(f"{flag} must be comma-separated integers, got {text!r}") from None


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
    model = IntentRecogniser(_params(args)).fit(dataset, seed=args.seed, progress=not args.quiet)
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
        result = evaluate_model(model, dataset, source=f"model {args.model} on {args.data}")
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


def _cv_source(folds: int, only: list[int] | None, data: str) -> str:
    picked = "" if only is None else f" (fold {', '.join(map(str, sorted(set(only))))})"
    return f"{folds}-fold CV{picked} on {data}"


def _plot(args: argparse.Namespace) -> int:
    from modeswitch.intent.plots import plot_accuracy, read_accuracy_json

    plot_accuracy([read_accuracy_json(p) for p in args.results], args.out)
    print(f"wrote {args.out}")
    return 0
