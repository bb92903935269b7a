"""``modeswitch sweep``: a grid of reproduce runs, one per point and seed, in one table and figure.

Every point is a reproduce run of the profile with the swept values put into its stage
configurations (``GRID_KEYS``); the seed is the profile's (the data set's), so each seed builds
its own data set and trains its own models. All runs share one stage cache (``OUT/stages``): a
point that changes only the sessions (``rho``, ``loss``) reuses the data set, the recogniser,
the predictors and the agent of its seed, and a rerun of an interrupted sweep skips every
finished stage. The runs go one after another on the backend in force; on Ray each run's
units are Ray tasks.
"""

from __future__ import annotations

import csv
import io
import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from modeswitch import parallel
from modeswitch.atomic import atomic_open, save_figure, write_json
from modeswitch.errors import ModeswitchError

# grid key -> (stage, what it sets): the sessions' operator coefficient and packet loss (the
# agent is trained as before), the agent's task-success target psi (its constraint).
GRID_KEYS = {
    "rho": ("sessions", "the sessions' operator coefficient rho (SessionStageConfig.rho)"),
    "loss": ("sessions", "the sessions' packet loss probability (SessionStageConfig.loss)"),
    "psi": ("agent", "the agent's task-success target psi (EnvConfig.psi)"),
}
SYSTEMS = ("conventional", "proposed")
METRICS = ("success_rate", "comm_load")
COLUMNS = tuple(f"{s}_{m}" for s in SYSTEMS for m in METRICS)


@dataclass(frozen=True)
class SweepRun:
    point: dict[str, float]
    seed: int
    folder: Path


def points(grid: dict[str, Sequence[float]]) -> list[dict[str, float]]:
    """Every combination of the grid's values, the first key varying slowest."""
    for key, values in grid.items():
        if key not in GRID_KEYS:
            raise ModeswitchError(
                f"grid key {key!r} is unknown; expected one of {', '.join(GRID_KEYS)}"
            )
        if not values:
            raise ModeswitchError(f"grid key {key!r} has no values")
    keys = list(grid)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*grid.values())]


def apply_point(profile: Any, point: dict[str, float]) -> Any:
    """The profile with the point's values in its stage configurations."""
    sessions, agent = profile.sessions, profile.agent
    if "rho" in point:
        sessions = replace(sessions, rho=float(point["rho"]))
    if "loss" in point:
        sessions = replace(sessions, loss=float(point["loss"]))
    if "psi" in point:
        agent = replace(agent, env={**agent.env, "psi": float(point["psi"])})
    return replace(profile, sessions=sessions, agent=agent)


def point_name(point: dict[str, float]) -> str:
    return "_".join(f"{key}={value:g}" for key, value in point.items()) or "base"


def sweep(
    profile_name: str,
    grid: dict[str, Sequence[float]],
    seeds: int,
    out: Path,
    progress: bool = True,
    backend: str = parallel.SERIAL,
    address: str | None = None,
) -> dict[str, Any]:
    """Run the grid for seeds 0 .. ``seeds`` - 1 into ``out``; write ``sweep.csv``,
    ``sweep.json`` and ``sweep.png``; return the table."""
    from modeswitch.experiments.reproduce import resolve_profile

    resolve_profile(profile_name)  # an unknown profile fails before anything runs
    if seeds < 1:
        raise ModeswitchError(f"a sweep needs at least one seed, got {seeds}")
    todo = [
        SweepRun(point, seed, out / "points" / point_name(point) / f"seed{seed}")
        for point in points(grid)
        for seed in range(seeds)
    ]
    start = time.perf_counter()
    with parallel.backend(backend, address), parallel.shared_workers():  # one pool for all
        rows = _run_all(profile_name, todo, out, progress)
    table = summarise(profile_name, grid, seeds, rows, backend, time.perf_counter() - start)
    write_table(table, out)
    return table


def _run_all(
    profile_name: str, todo: list[SweepRun], out: Path, progress: bool
) -> list[dict[str, Any]]:
    from modeswitch.experiments.reproduce import reproduce_profile, resolve_profile

    rows = []
    bar = tqdm(todo, desc=f"sweep ({profile_name})", unit="run", disable=not progress)
    for run in bar:
        bar.set_postfix_str(f"{point_name(run.point)} seed {run.seed}")
        profile = apply_point(resolve_profile(profile_name, run.seed), run.point)
        started = time.perf_counter()
        results = reproduce_profile(profile, run.folder, progress=False, cache=out)
        rows.append(_row(run, results, time.perf_counter() - started, out))
    return rows


def _row(run: SweepRun, results: dict[str, Any], seconds: float, out: Path) -> dict[str, Any]:
    sessions = results.get("sessions")
    if sessions is None:
        raise ModeswitchError(f"{run.folder}: the run has no sessions stage to read")
    systems = sessions["summary"]["systems"]
    measured = {f"{s}_{m}": float(systems[s][m]) for s in SYSTEMS for m in METRICS}
    return {
        **run.point,
        "seed": run.seed,
        **measured,
        "seconds": seconds,
        "results": str((run.folder / "results.json").relative_to(out)),
    }


def summarise(
    profile_name: str,
    grid: dict[str, Sequence[float]],
    seeds: int,
    rows: list[dict[str, Any]],
    backend: str,
    seconds: float,
) -> dict[str, Any]:
    """The table: a row per point and seed, and per point the mean and sample standard
    deviation over the seeds."""
    keys = list(grid)
    aggregate = []
    for point in points(grid):
        mine = [r for r in rows if all(r[k] == point[k] for k in keys)]
        entry: dict[str, Any] = {**point, "seeds": len(mine)}
        for column in COLUMNS:
            values = np.array([r[column] for r in mine], dtype=float)
            entry[f"{column}_mean"] = float(values.mean())
            entry[f"{column}_std"] = float(values.std(ddof=1)) if values.size > 1 else 0.0
        aggregate.append(entry)
    return {
        "profile": profile_name,
        "grid": {k: [float(v) for v in values] for k, values in grid.items()},
        "grid_applies_to": {k: GRID_KEYS[k][1] for k in keys},
        "seeds": list(range(seeds)),
        "backend": backend,
        "seconds": seconds,
        "rows": rows,
        "aggregate": aggregate,
    }


def write_table(table: dict[str, Any], out: Path) -> None:
    write_json(out / "sweep.json", table)
    with atomic_open(out / "sweep.csv", "w") as handle:
        handle.write(csv_text(table))
    plot_sweep(table, out / "sweep.png")


def csv_text(table: dict[str, Any]) -> str:
    """A row per point and seed, then a ``mean`` and a ``std`` row per point (in ``seed``)."""
    keys = list(table["grid"])
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow([*keys, "seed", *COLUMNS])
    for row in table["rows"]:
        writer.writerow([*(row[k] for k in keys), row["seed"], *(row[c] for c in COLUMNS)])
    for entry in table["aggregate"]:
        for stat in ("mean", "std"):
            values = (entry[f"{c}_{stat}"] for c in COLUMNS)
            writer.writerow([*(entry[k] for k in keys), stat, *values])
    return buffer.getvalue()


def plot_sweep(table: dict[str, Any], path: Path) -> None:
    """Success (top) and load (bottom) against each swept key (columns): the mean over the
    seeds with their standard deviation, a line per system and per value of the other keys."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(table["grid"])
    fig, axes = plt.subplots(
        2, len(keys), figsize=(4.5 * len(keys), 7), squeeze=False, sharey="row"
    )
    for column, key in enumerate(keys):
        for row, metric in enumerate(METRICS):
            _plot_panel(axes[row][column], table, key, metric)
        axes[0][column].legend(fontsize=7)
    fig.suptitle(
        f"sweep of the {table['profile']} profile: mean ± std over {len(table['seeds'])} seeds"
    )
    save_figure(fig, path)
    plt.close(fig)


def _plot_panel(ax: Any, table: dict[str, Any], key: str, metric: str) -> None:
    others = [k for k in table["grid"] if k != key]
    groups = sorted({tuple(e[k] for k in others) for e in table["aggregate"]})
    markers = "osd^v<>p*h"
    styles = {"conventional": ("tab:red", "--", "none"), "proposed": ("tab:blue", "-", None)}
    for system in SYSTEMS:
        colour, line, face = styles[system]  # conventional hollow: it shows where they agree
        for g, group in enumerate(groups):
            entries = [e for e in table["aggregate"] if tuple(e[k] for k in others) == group]
            entries.sort(key=lambda e: e[key])
            label = ", ".join([system, *(f"{k}={v:g}" for k, v in zip(others, group, strict=True))])
            ax.errorbar(
                [e[key] for e in entries],
                [e[f"{system}_{metric}_mean"] for e in entries],
                yerr=[e[f"{system}_{metric}_std"] for e in entries],
                marker=markers[g % len(markers)],
                markersize=9 if face else 6,
                markerfacecolor=face,
                linestyle=line,
                color=colour,
                capsize=3,
                label=label,
            )
    ax.set_xlabel(key)
    ax.set_ylabel(
        "measured task success" if metric == "success_rate" else "load (packets sent per slot)"
    )
    ax.grid(alpha=0.3)
