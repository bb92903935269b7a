"""``modeswitch sweep``: reproduce runs over a grid of values and seeds, one table and figure."""

from __future__ import annotations

import argparse
from pathlib import Path

from modeswitch.atomic import json_text
from modeswitch.cli import arguments
from modeswitch.cli.reproduce import add_backend_arguments, check_backend_arguments

# The keys of modeswitch.experiments.sweep.GRID_KEYS (kept here too: the parser must not import
# the pipeline, and tests/test_ray_backend.py checks that the two agree).
GRID_KEYS = ("rho", "loss", "psi")


def grid_axis(text: str) -> tuple[str, tuple[float, ...]]:
    """``KEY=V1,V2,...``: a swept key and its values, each a probability in [0, 1]."""
    key, sep, values = text.partition("=")
    key = key.strip()
    if not sep or not values.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=V1,V2,..., got {text!r}")
    if key not in GRID_KEYS:
        raise argparse.ArgumentTypeError(
            f"unknown key {key!r} in {text!r}; expected one of {', '.join(GRID_KEYS)}"
        )
    parsed = tuple(arguments.probability(v.strip()) for v in values.split(","))
    if len(set(parsed)) != len(parsed):
        raise argparse.ArgumentTypeError(f"{key} lists a value twice in {text!r}")
    return key, parsed


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sweep", help="reproduce runs over a grid of values and seeds: one table and figure"
    )
    parser.add_argument("--profile", default="quick", choices=("tiny", "quick", "paper"))
    parser.add_argument(
        "--grid",
        type=grid_axis,
        action="append",
        required=True,
        metavar="KEY=V1,V2,...",
        help=f"a swept key ({', '.join(GRID_KEYS)}) and its values; repeat for more keys",
    )
    parser.add_argument(
        "--seeds",
        type=arguments.bounded_int(1, 1000, "profile seeds 0 .. N-1"),
        default=1,
        help="run every point for the profile seeds 0 .. N-1 (each its own data set)",
    )
    parser.add_argument(
        "--out",
        type=arguments.output_dir,
        default=None,
        help="output folder (runs/sweep-PROFILE): sweep.csv, sweep.json, sweep.png, "
        "points/*/seed*/, and the shared stages/",
    )
    add_backend_arguments(parser)
    arguments.add_quiet(parser)
    parser.set_defaults(func=_sweep)


def _sweep(args: argparse.Namespace) -> int:
    from modeswitch.errors import ModeswitchError
    from modeswitch.experiments.sweep import sweep

    grid: dict[str, tuple[float, ...]] = {}
    for key, values in args.grid:
        if key in grid:
            raise ModeswitchError(f"--grid {key} is given twice; list all its values in one")
        grid[key] = values
    check_backend_arguments(args)
    default = Path("runs") / f"sweep-{args.profile}"
    out = args.out or arguments.checked(arguments.output_dir, default)
    table = sweep(
        args.profile,
        grid,
        args.seeds,
        out,
        progress=not args.quiet,
        backend=args.backend,
        address=args.address,
    )
    print(
        json_text(
            {
                "out": str(out),
                "table": str(out / "sweep.csv"),
                "json": str(out / "sweep.json"),
                "figure": str(out / "sweep.png"),
                "runs": len(table["rows"]),
                "backend": args.backend,
                "seconds": table["seconds"],
            }
        )
    )
    return 0
