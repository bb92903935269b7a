"""Shared helpers for benchmarks: where results go and how the machine is described."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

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


def float_list(text: str) -> list[float]:
    """A comma-separated list of numbers (an argparse type)."""
    return [float(v) for v in text.split(",")]


class AgentRun(NamedTuple):
    """What a reproduce run's agent stage trained on and produced (fold ``fold`` per episode)."""

    profile: Any
    table: Any
    fold: np.ndarray
    eps_c: Any
    eps_t_path: Path
    eps_t: Any
    policy: Any
    meta: dict[str, Any]


def agent_run(run: Path, profile_name: str) -> AgentRun:
    """The out-of-fold belief table, the curves (the executed eps_t) and the seed-0 agent of
    the reproduce run at ``run``."""
    from modeswitch.completion import ErrorCurve
    from modeswitch.experiments.agent_stage import belief_table
    from modeswitch.experiments.intent_stage import load_oof_beliefs
    from modeswitch.experiments.reproduce import eps_t_file, resolve_profile
    from modeswitch.switching.dqn import load_agent

    profile = resolve_profile(profile_name)
    intent = run_stage(run, "intent")
    beliefs, labels, fold, classes = load_oof_beliefs(intent / "oof_beliefs.npz")
    eps_t_path = run_stage(run, "trajectory") / eps_t_file("executed", profile.agent)
    policy, meta = load_agent(run_stage(run, "agent") / "agent")
    return AgentRun(
        profile,
        belief_table(beliefs, labels, classes),
        fold,
        ErrorCurve.load(intent / "eps_c.json"),
        eps_t_path,
        ErrorCurve.load(eps_t_path),
        policy,
        meta,
    )
