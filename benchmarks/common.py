"""Shared helpers for benchmarks: where results go and how the machine is described."""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path
from typing import Any

from modeswitch.atomic import write_json

BENCH_DIR = Path(os.environ.get("MODESWITCH_BENCH_DIR", "runs/bench"))


def machine() -> dict[str, Any]:
    import numpy
    import torch

    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }


def write_result(name: str, result: dict[str, Any]) -> Path:
    """Write ``runs/bench/<name>.json`` atomically with the machine description and a timestamp."""
    path = BENCH_DIR / f"{name}.json"
    write_json(path, {"benchmark": name, "machine": machine(),
                      "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                      **result})
    print(f"wrote {path}")
    return path
