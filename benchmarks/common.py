"""Shared helpers for benchmarks: where results go and how the machine is described."""

from __future__ import annotations

import json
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
    write_json(
        path,
        {
            "benchmark": name,
            "machine": machine(),
            "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            **result,
        },
    )
    print(f"wrote {path}")
    return path


def sb3_scoring_callback(points: list[dict[str, Any]], every: int, score: Any) -> Any:
    """An SB3 callback that, every ``every`` env steps, scores the greedy policy with
    ``score(policy)`` and appends ``{"step", "wall_s", **score}`` to ``points``; the wall time
    counts training only, not the scoring."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Score(BaseCallback):
        def _on_training_start(self) -> None:
            self.train_s, self.mark = 0.0, time.perf_counter()

        def _on_step(self) -> bool:
            if self.num_timesteps % every == 0:
                self.train_s += time.perf_counter() - self.mark
                policy = lambda obs: self.model.predict(obs, deterministic=True)[0]  # noqa: E731
                points.append({"step": self.num_timesteps, "wall_s": self.train_s, **score(policy)})
                self.mark = time.perf_counter()
            return True

    return Score()


def run_stage(run: Path, name: str) -> Path:
    """The stage folder a reproduce run at ``run`` used (its results.json's stage keys; the
    unkeyed name when the run has none)."""
    results = run / "results.json"
    if results.is_file():
        key = json.loads(results.read_text()).get("stage_keys", {}).get(name)
        if key:
            return run / "stages" / f"{name}-{key}"
    return run / "stages" / name
