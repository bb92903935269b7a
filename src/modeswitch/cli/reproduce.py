"""``modeswitch reproduce``: run the paper's evaluation end to end."""

from __future__ import annotations

import argparse
from pathlib import Path

from modeswitch.atomic import json_text
from modeswitch.cli import arguments


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("reproduce", help="run the whole pipeline and write a report")
    parser.add_argument("--profile", default="quick", choices=("tiny", "quick", "paper"))
    parser.add_argument(
        "--out", type=arguments.output_dir, default=None, help="output folder (runs/PROFILE)"
    )
    parser.add_argument(
        "--data",
        type=arguments.input_file,
        default=None,
        help="use this data set instead of building the testbed's",
    )
    parser.add_argument("--seed", type=arguments.seed, default=None)
    parser.set_defaults(func=_reproduce)


def _reproduce(args: argparse.Namespace) -> int:
    from modeswitch.experiments.reproduce import reproduce

    out = args.out or arguments.checked(arguments.output_dir, Path("runs") / args.profile)
    results = reproduce(args.profile, out, data=args.data, seed=args.seed)
    print(
        json_text(
            {
                "out": str(out),
                "report": str(out / "report.html"),
                "results": str(out / "results.json"),
                "timings_s": results["timings_s"],
            }
        )
    )
    return 0
