"""Cached pipeline stages: a stage's output folder is keyed by a hash of its configuration and
inputs, so a rerun skips finished stages and an interrupted run resumes at the first unfinished one.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from modeswitch.atomic import write_json
from modeswitch.errors import ModeswitchWarning

DONE_FILE = "stage.json"


def config_hash(config: dict[str, Any], inputs: dict[str, str] | None = None) -> str:
    """A short stable hash of a JSON-able configuration and the hashes of the stage's inputs."""
    blob = json.dumps({"config": config, "inputs": inputs or {}}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


@dataclass(frozen=True)
class StageResult:
    name: str
    key: str
    folder: Path
    cached: bool
    seconds: float
    summary: dict[str, Any]


def run_stage(
    root: Path,
    name: str,
    config: dict[str, Any],
    inputs: dict[str, str],
    body: Callable[[Path], dict[str, Any]],
) -> StageResult:
    """Run ``body(work_folder)`` unless a finished folder for this (name, config, inputs) exists.

    ``body`` writes its files into the work folder and returns a JSON-able summary. The folder is
    renamed into place only when the body finished, so an interrupted stage leaves nothing that
    looks finished.
    """
    key = config_hash(config, inputs)
    folder = root / "stages" / f"{name}-{key}"
    marker = folder / DONE_FILE
    if marker.is_file():
        record, problem = _cached_record(folder)
        if record is not None:
            return StageResult(name, key, folder, True, float(record["seconds"]), record["summary"])
        warnings.warn(
            f"{folder}: the cached stage is damaged ({problem}); recomputing it",
            ModeswitchWarning,
            stacklevel=2,
        )
    work = root / "stages" / f".{name}-{key}.partial"
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    start = time.perf_counter()
    try:
        summary = body(work)
    except Exception:  # a failed stage leaves nothing behind; it starts afresh next time anyway
        shutil.rmtree(work, ignore_errors=True)
        raise
    seconds = time.perf_counter() - start
    write_json(
        work / DONE_FILE,
        {
            "name": name,
            "key": key,
            "config": config,
            "inputs": inputs,
            "seconds": seconds,
            "summary": summary,
            "files": _checksums(work),
        },
    )
    if folder.exists():
        shutil.rmtree(folder)
    work.rename(folder)
    return StageResult(name, key, folder, False, seconds, summary)


def stage_finished(root: Path, name: str, key: str) -> bool:
    """Whether ``run_stage`` would take the stage keyed ``key`` from the cache under ``root``."""
    folder = root / "stages" / f"{name}-{key}"
    return (folder / DONE_FILE).is_file() and _cached_record(folder)[0] is not None


def _checksums(folder: Path) -> dict[str, str]:
    """SHA-256 of every file the stage wrote, by path relative to its folder."""
    return {
        path.relative_to(folder).as_posix(): _sha256(path)
        for path in sorted(folder.rglob("*"))
        if path.is_file() and path.name != DONE_FILE
    }


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _cached_record(folder: Path) -> tuple[dict[str, Any] | None, str]:
    """The finished stage's record, or None and why it cannot be trusted (an unreadable
    stage.json, a file missing or changed since the stage wrote it)."""
    try:
        record = json.loads((folder / DONE_FILE).read_text(encoding="utf-8"))
        float(record["seconds"])
        if not isinstance(record["summary"], dict):
            raise TypeError("summary is not an object")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return None, f"{DONE_FILE} unreadable: {exc.__class__.__name__}"
    for relative, digest in (record.get("files") or {}).items():
        path = folder / relative
        if not path.is_file():
            return None, f"{relative} is missing"
        if _sha256(path) != digest:
            return None, f"{relative} changed since the stage wrote it"
    return record, ""
