"""``modeswitch reproduce``: run the paper's evaluation end to end."""

from __future__ import annotations

import argparse
from pathlib import Path

from modeswitch.atomic import json_text
from modeswitch.cli import arguments
from modeswitch.errors import ModeswitchError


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
    add_backend_arguments(parser)
    arguments.add_quiet(parser)
    parser.set_defaults(func=_reproduce)


def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--backend",
        default="serial",
        choices=("serial", "ray"),
        help="serial (default) or ray: each stage's independent units as Ray tasks "
        "(pip install -e '.[ray]')",
    )
    parser.add_argument(
        "--address",
        default=None,
        help="the Ray cluster to run on (ray.init's address, 'auto' for the one 'ray start' "
        "started here; default: a new local Ray on this machine's cores); needs --backend ray",
    )


def check_backend_arguments(args: argparse.Namespace) -> None:
    """Before anything runs: --address only with Ray, and Ray installed."""
    if args.address is not None and args.backend != "ray":
        raise ModeswitchError("--address names a Ray cluster; it needs --backend ray")
    if args.backend == "ray":
        from modeswitch.parallel import import_ray

        import_ray()


def _reproduce(args: argparse.Namespace) -> int:
    from modeswitch.experiments.reproduce import reproduce

    check_backend_arguments(args)
    out = args.out or arguments.checked(arguments.output_dir, Path("runs") / args.profile)
    results = reproduce(
        args.profile,
        out,
        data=args.data,
        seed=args.seed,
        backend=args.backend,
        address=args.address,
        progress=not args.quiet,
    )
    print(
        json_text(
            {
                "out": str(out),
                "report": str(out / "report.html"),
                "results": str(out / "results.json"),
                "tasks": str(out / "tasks.json"),
                "backend": args.backend,
                "timings_s": results["timings_s"],
            }
        )
    )
    return 0
