"""``modeswitch dataset``: build, import, inspect and plot data sets."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from modeswitch.atomic import json_text
from modeswitch.cli import arguments


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("dataset", help="build, import, inspect and plot data sets")
    commands = parser.add_subparsers(dest="command", metavar="SUBCOMMAND")
    commands.required = True

    build = commands.add_parser("build", help="record a data set with the simulated testbed")
    build.add_argument("--task-set", choices=("letters", "lasa"), default="letters")
    build.add_argument(
        "--samples",
        type=arguments.positive_int,
        default=None,
        help="episodes (letters: default 600, equal per letter; lasa: default "
        "every demonstration of every shape)",
    )
    build.add_argument("--seed", type=arguments.seed, default=0)
    build.add_argument(
        "--shapes",
        default=None,
        help="lasa: comma-separated shape names (default: four letter-like shapes)",
    )
    build.add_argument(
        "--augment",
        type=arguments.nonnegative_int,
        default=0,
        help="lasa: augmented copies of each demonstration",
    )
    build.add_argument(
        "--workers",
        type=arguments.workers,
        default=None,
        help="processes (default: all cores)",
    )
    build.add_argument("--out", type=arguments.output_file, required=True, help="output .npz file")
    build.set_defaults(func=_build)

    imp = commands.add_parser("import", help="import a folder of CSV recordings")
    imp.add_argument("folder", type=Path)
    imp.add_argument("--out", type=arguments.output_file, required=True, help="output .npz file")
    imp.add_argument("--time-column", default=None)
    imp.add_argument("--label-column", default="label")
    imp.add_argument(
        "--classes",
        default=None,
        help="comma-separated allowed labels (default: every label found)",
    )
    imp.set_defaults(func=_import)

    inspect = commands.add_parser("inspect", help="summarise a data set")
    inspect.add_argument("path", type=Path)
    inspect.add_argument("--json", action="store_true", help="print a JSON object")
    inspect.set_defaults(func=_inspect)

    plot = commands.add_parser("plot", help="PNGs of the paths drawn and of one episode")
    plot.add_argument("path", type=Path)
    plot.add_argument("--out", type=arguments.output_dir, required=True, help="output folder")
    plot.add_argument(
        "--per-class", type=arguments.bounded_int(1, 100, "letters per class"), default=8
    )
    plot.add_argument("--episode", type=arguments.nonnegative_int, default=0)
    plot.set_defaults(func=_plot)


def _split(text: str | None) -> tuple[str, ...] | None:
    return tuple(s.strip() for s in text.split(",") if s.strip()) if text else None


def _build(args: argparse.Namespace) -> int:
    from modeswitch.data.build import BuildSpec, build_dataset
    from modeswitch.data.inspect import format_summary, summarize

    spec = BuildSpec(
        task_set=args.task_set,
        samples=args.samples,
        seed=args.seed,
        lasa_shapes=_split(args.shapes),
        lasa_augment=args.augment,
    )
    start = time.perf_counter()
    dataset = build_dataset(spec, workers=args.workers)
    dataset.save(args.out)
    print(f"wrote {args.out} in {time.perf_counter() - start:.1f} s")
    print(format_summary(summarize(dataset)))
    return 0


def _import(args: argparse.Namespace) -> int:
    from modeswitch.data.importer import ImportOptions, import_csv_folder
    from modeswitch.data.inspect import format_summary, summarize

    options = ImportOptions(
        time_column=args.time_column, label_column=args.label_column, classes=_split(args.classes)
    )
    dataset = import_csv_folder(args.folder, options)
    dataset.save(args.out)
    print(f"wrote {args.out}")
    print(format_summary(summarize(dataset)))
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from modeswitch.data.format import load_dataset
    from modeswitch.data.inspect import format_summary, summarize

    summary = summarize(load_dataset(args.path))
    print(json_text(summary) if args.json else format_summary(summary))
    return 0


def _plot(args: argparse.Namespace) -> int:
    from modeswitch.data.format import load_dataset
    from modeswitch.data.inspect import plot_dataset
    from modeswitch.errors import ModeswitchError

    dataset = load_dataset(args.path)
    if not 0 <= args.episode < len(dataset):
        raise ModeswitchError(
            f"--episode {args.episode} is out of range: the data set has {len(dataset)} episodes"
        )
    for path in plot_dataset(dataset, args.out, per_class=args.per_class, episode=args.episode):
        print(f"wrote {path}")
    return 0
