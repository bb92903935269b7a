"""``modeswitch reproduce``: the whole pipeline, stage by stage, cached and resumable."""

from __future__ import annotations

import platform
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from modeswitch import __version__
from modeswitch.atomic import write_json
from modeswitch.data.build import BuildSpec, build_dataset
from modeswitch.data.format import load_dataset
from modeswitch.data.inspect import plot_dataset, summarize
from modeswitch.errors import ModeswitchError
from modeswitch.experiments.stages import StageResult, run_stage


@dataclass(frozen=True)
class Profile:
    """Sizes of every stage. ``paper`` follows the paper; ``quick`` fits 10 minutes on 2 cores."""

    name: str
    samples: int
    seed: int = 0


PROFILES = {
    "tiny": Profile("tiny", samples=16),
    "quick": Profile("quick", samples=600),
    "paper": Profile("paper", samples=600),
}


def resolve_profile(name: str, **overrides: Any) -> Profile:
    if name not in PROFILES:
        raise ModeswitchError(f"profile {name!r} is unknown; expected one of {', '.join(PROFILES)}")
    return replace(PROFILES[name], **{k: v for k, v in overrides.items() if v is not None})


def _dataset_stage(root: Path, profile: Profile, data: Path | None) -> tuple[StageResult, Path]:
    if data is not None:
        dataset = load_dataset(data)
        result = run_stage(root, "dataset", {"imported": str(data.resolve())},
                           {"file_mtime": str(data.stat().st_mtime_ns)},
                           lambda work: _copy_dataset(dataset, work))
        return result, result.folder / "dataset.npz"
    spec = BuildSpec(task_set="letters", samples=profile.samples, seed=profile.seed)
    config = {"task_set": spec.task_set, "samples": spec.samples, "seed": spec.seed,
              "testbed": asdict(spec.testbed), "version": __version__}

    def body(work: Path) -> dict[str, Any]:
        dataset = build_dataset(spec)
        dataset.save(work / "dataset.npz")
        return summarize(dataset)

    result = run_stage(root, "dataset", config, {}, body)
    return result, result.folder / "dataset.npz"


def _copy_dataset(dataset: Any, work: Path) -> dict[str, Any]:
    dataset.save(work / "dataset.npz")
    return summarize(dataset)


def reproduce(profile_name: str, out: Path, data: Path | None = None,
              seed: int | None = None) -> dict[str, Any]:
    """Run every stage of the profile into ``out``; return the results dictionary."""
    profile = resolve_profile(profile_name, seed=seed)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    data_stage, data_path = _dataset_stage(out, profile, data)
    timings["dataset"] = data_stage.seconds
    dataset = load_dataset(data_path)
    start = time.perf_counter()
    figures = [str(p.relative_to(out)) for p in plot_dataset(dataset, out / "figures")]
    timings["dataset_plots"] = time.perf_counter() - start
    results = {
        "profile": profile.name,
        "config": {"profile": asdict(profile), "data": str(data) if data else None},
        "dataset": {**data_stage.summary, "path": str(data_path.relative_to(out)),
                    "cached": data_stage.cached},
        "figures": figures,
        "timings_s": timings,
        "software": {"modeswitch": __version__, "python": platform.python_version()},
    }
    write_json(out / "results.json", results)
    return results
