"""Cached pipeline stages: a stage's output folder is keyed by a hash of its configuration and
inputs, so a rerun skips finished stages and an interrupted run resumes at the first unfinished one.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from modeswitch.atomic import write_json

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


def run_stage(root: Path, name: str, config: dict[str, Any], inputs: dict[str, str],
              body: Callable[[Path], dict[str, Any]]) -> StageResult:
    """Run ``body(work_folder)`` unless a finished folder for this (name, config, inputs) exists.

    ``body`` writes its files into the work folder and returns a JSON-able summary. The folder is
    renamed into place only when the body finished, so an interrupted stage leaves nothing that
    looks finished.
    """
    key = config_hash(config, inputs)
    folder = root / "stages" / f"{name}-{key}"
    marker = folder / DONE_FILE
    if marker.is_file():
        record = json.loads(marker.read_text())
        return StageResult(name, key, folder, True, float(record["seconds"]), record["summary"])
    work = root / "stages" / f".{name}-{key}.partial"
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    start = time.perf_counter()
    summary = body(work)
    seconds = time.perf_counter() - start
    write_json(work / DONE_FILE, {"name": name, "key": key, "config": config, "inputs": inputs,
                                  "seconds": seconds, "summary": summary})
    if folder.exists():
        shutil.rmtree(folder)
    work.rename(folder)
    return StageResult(name, key, folder, False, seconds, summary)
