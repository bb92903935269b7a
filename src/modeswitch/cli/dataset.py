"""``modeswitch dataset``: build, import, inspect and plot data sets."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING

from modeswitch.atomic import json_text
from modeswitch.cli import arguments
from modeswitch.errors import ModeswitchError

if TYPE_CHECKING:
    from modeswitch.data.format import Dataset


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("dataset", help="build, import, inspect and plot data sets")
    commands = parser.add_subparsers(dest="command", metavar="SUBCOMMAND")
    commands.required = True

    build = commands.add_parser("build", help="record a data set with the simulated testbed")
    build.add_argument("--task-set", choices=("letters", "lasa"), default="letters")
    build.add_argument(
        "--samples",
        # a simulated letter takes about 0.5 s of one core (480 in 127 s on two): 10^6, a week
        type=arguments.bounded_int(1, 1_000_000, "episodes"),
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
    build.add_argument(
        "--out", type=arguments.output_file_of(".npz"), required=True, help="output .npz file"
    )
    arguments.add_quiet(build)
    build.set_defaults(func=_build)

    imp = commands.add_parser(
        "import",
        help="import a folder of CSV recordings, an NPZ of arrays (aeon's layout), or ROS bags "
        "and MCAP files",
    )
    imp.add_argument(
        "sources",
        nargs="*",
        type=Path,
        metavar="SOURCE",
        help="a folder of CSV files; an .npz of arrays X (cases, channels, time) and y (labels); "
        "or recordings: rosbag2 folders, .bag, .mcap or .db3 files",
    )
    imp.add_argument(
        "--out", type=arguments.output_file_of(".npz"), required=True, help="output .npz file"
    )
    imp.add_argument(
        "--classes",
        default=None,
        help="comma-separated allowed labels (default: every label found)",
    )
    csv = imp.add_argument_group("CSV folders")
    csv.add_argument(
        "--time-column",
        default=None,
        help="column of each row's time in seconds (default: the first of time, t, timestamp, "
        "time_s)",
    )
    csv.add_argument(
        "--label-column",
        default=None,
        help="column of each file's label, the same in every row (default: a 'label' column "
        "where a file has one, else the name of the sub-folder the file sits in)",
    )
    ros = imp.add_argument_group("ROS bags and MCAP files (docs/data-format.md)")
    ros.add_argument(
        "--bag", type=Path, action="append", default=[], help="a recording (repeatable)"
    )
    ros.add_argument(
        "--mapping",
        type=arguments.input_file,
        default=None,
        help="channel mapping TOML (default: Panda joint states and wrench, 27 channels)",
    )
    split = ros.add_mutually_exclusive_group()
    split.add_argument(
        "--label-topic", default=None, help="std_msgs/msg/String topic whose labels cut episodes"
    )
    split.add_argument(
        "--segments",
        type=arguments.input_file,
        default=None,
        help="CSV of start,end,label[,bag] (seconds from the bag's start) cutting episodes",
    )
    split.add_argument(
        "--label", default=None, help="label of whole-bag episodes (default: the bag's folder)"
    )
    ros.add_argument(
        "--slot-period",
        type=arguments.positive_float,
        default=None,
        help="seconds per slot: of the grid the topics are resampled onto, or of an NPZ's time "
        "steps (default: 0.01)",
    )
    ros.add_argument(
        "--max-gap",
        type=arguments.positive_float,
        default=None,
        help="longest stretch in seconds a topic may go without messages (default: 0.1)",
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
    from modeswitch.data.build import BuildConfig, build_dataset
    from modeswitch.data.inspect import format_summary, summarise

    spec = BuildConfig(
        task_set=args.task_set,
        samples=args.samples,
        seed=args.seed,
        lasa_shapes=_split(args.shapes),
        lasa_augment=args.augment,
    )
    start = time.perf_counter()
    dataset = build_dataset(spec, workers=args.workers, progress=not args.quiet)
    dataset.save(args.out)
    print(f"wrote {args.out} in {time.perf_counter() - start:.1f} s")
    print(format_summary(summarise(dataset)))
    return 0


_BAG_OPTIONS = ("mapping", "label_topic", "segments", "label", "slot_period", "max_gap")
_CSV_OPTIONS = ("time_column", "label_column")


def _import(args: argparse.Namespace) -> int:
    from modeswitch.data.arrays import is_array_file
    from modeswitch.data.inspect import format_summary, summarise
    from modeswitch.data.rosbag import check_bag_folder, recording_kind

    sources = [*args.sources, *args.bag]
    if not sources:
        raise ModeswitchError(
            "dataset import needs a folder of CSV files or one or more recordings "
            "(rosbag2 folders, .bag, .mcap or .db3 files)"
        )
    # --out ends in .npz, so it never replaces a CSV recording nor is read as one next time
    if missing := [str(p) for p in sources if not p.exists()]:
        raise ModeswitchError(
            f"{', '.join(missing)}: no such file or folder; expected a folder of CSV files, an "
            ".npz of arrays, or recordings (rosbag2 folders, .bag, .mcap or .db3 files)"
        )
    if len(sources) == 1 and not args.bag and is_array_file(sources[0]):
        dataset = _import_arrays(args, sources[0])
    elif args.bag or all(recording_kind(p) is not None for p in sources):
        dataset = _import_bags(args, sources)
    elif len(sources) == 1:
        check_bag_folder(sources[0])
        dataset = _import_csv(args, sources[0])
    else:
        others = [str(p) for p in sources if recording_kind(p) is None]
        raise ModeswitchError(
            f"{others} are not recordings (rosbag2 folders, .bag, .mcap or .db3 files); "
            "a CSV folder or an NPZ of arrays is imported on its own"
        )
    dataset.save(args.out)
    print(f"wrote {args.out}")
    print(format_summary(summarise(dataset)))
    return 0


def _given(args: argparse.Namespace, names: tuple[str, ...]) -> list[str]:
    return [f"--{n.replace('_', '-')}" for n in names if getattr(args, n) is not None]


def _import_arrays(args: argparse.Namespace, path: Path) -> Dataset:
    from modeswitch.data.arrays import DEFAULT_SLOT_PERIOD_S, ArrayImportConfig, import_arrays

    others = tuple(name for name in (*_BAG_OPTIONS, *_CSV_OPTIONS) if name != "slot_period")
    if wrong := _given(args, others):
        raise ModeswitchError(
            f"{', '.join(wrong)}: not for an NPZ of arrays like {str(path)!r} (X, y; "
            "docs/data-format.md), which takes --slot-period and --classes"
        )
    options = ArrayImportConfig(
        slot_period_s=args.slot_period or DEFAULT_SLOT_PERIOD_S, classes=_split(args.classes)
    )
    return import_arrays(path, options)


def _import_csv(args: argparse.Namespace, folder: Path) -> Dataset:
    from modeswitch.data.importer import ImportConfig, import_csv_folder

    if wrong := _given(args, _BAG_OPTIONS):
        raise ModeswitchError(
            f"{', '.join(wrong)}: for ROS bags and MCAP files only, and {str(folder)!r} is "
            "not one (a rosbag2 folder holds metadata.yaml)"
        )
    options = ImportConfig(
        time_column=args.time_column,
        label_column=args.label_column,
        classes=_split(args.classes),
    )
    return import_csv_folder(folder, options)


def _import_bags(args: argparse.Namespace, bags: list[Path]) -> Dataset:
    from modeswitch.data.rosbag import BagConfig, ChannelMapping, import_bags, load_mapping

    if wrong := _given(args, _CSV_OPTIONS):
        raise ModeswitchError(f"{', '.join(wrong)}: for CSV folders only, not for recordings")
    defaults = BagConfig()
    options = BagConfig(
        mapping=load_mapping(args.mapping) if args.mapping else ChannelMapping(),
        slot_period_s=args.slot_period or defaults.slot_period_s,
        max_gap_s=args.max_gap or defaults.max_gap_s,
        label_topic=args.label_topic,
        segments=args.segments,
        label=args.label,
        classes=_split(args.classes),
    )
    return import_bags(bags, options)


def _inspect(args: argparse.Namespace) -> int:
    from modeswitch.data.format import load_dataset
    from modeswitch.data.inspect import format_summary, summarise

    summary = summarise(load_dataset(args.path))
    print(json_text(summary) if args.json else format_summary(summary))
    return 0


def _plot(args: argparse.Namespace) -> int:
    from modeswitch.data.format import load_dataset
    from modeswitch.data.inspect import plot_dataset

    dataset = load_dataset(args.path)
    if not 0 <= args.episode < len(dataset):
        raise ModeswitchError(
            f"--episode {args.episode} is out of range: the data set has {len(dataset)} episodes"
        )
    for path in plot_dataset(dataset, args.out, per_class=args.per_class, episode=args.episode):
        print(f"wrote {path}")
    return 0
