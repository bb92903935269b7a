"""Running and judging the sessions (``run_sessions``): both systems' control loops on the same
operators and network draws, the robot's executions (identical target sequences run once), and
each task's verdict. ``runtime.session`` describes the whole.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np
from tqdm import tqdm

from modeswitch.data import Dataset, Episode
from modeswitch.runtime.config import Policy, RuntimeConfig
from modeswitch.runtime.network import ChannelConfig, PacketChannel
from modeswitch.runtime.operators import EpisodeOperator
from modeswitch.runtime.pipeline import ControlResult, run_control_loop
from modeswitch.runtime.session_setup import (
    SYSTEMS,
    PathClassifier,
    SessionError,
    SessionExecutor,
    SessionModels,
    SessionReport,
    SessionSetup,
    SystemRun,
    episode_seed,
)
from modeswitch.runtime.session_summary import summarise
from modeswitch.switching.baselines import conventional_policy
from modeswitch.trajectory.completion_check import CompletionTolerance, Execution, strict_judge
from modeswitch.trajectory.criteria import LetterJudge
from modeswitch.trajectory.ink import Ink


def run_sessions(
    dataset: Dataset,
    indices: Sequence[int] | np.ndarray,
    models: SessionModels,
    executor: SessionExecutor,
    setup: SessionSetup | None = None,
    systems: Sequence[str] = SYSTEMS,
    **options: Any,
) -> SessionReport:
    """Sessions of both systems on episodes ``indices`` of ``dataset`` (module docstring).

    ``setup``: how they run (``SessionSetup``); ``systems``: which of them (only the proposed
    one: a variant whose conventional sessions another run has made, on the same operators and
    network draws); ``options``: fields of ``setup`` to replace, by name (``network=``,
    ``skill=``, ``seed=`` ...)."""
    systems = tuple(systems)
    if not systems or any(s not in SYSTEMS for s in systems) or len(set(systems)) < len(systems):
        raise SessionError(f"systems must be some of {list(SYSTEMS)}, got {list(systems)}")
    index = _check_inputs(dataset, indices, models)
    setup = SessionSetup.of(setup, **options).resolved()
    assert setup.network is not None and setup.skill is not None and setup.runtime is not None
    episodes = [dataset.episodes[int(i)] for i in index]
    errors = setup.skill.draw(episodes, np.random.default_rng(setup.seed))
    operators = [
        EpisodeOperator(e, dataset.channels, errors[j], setup.skill) for j, e in enumerate(episodes)
    ]
    seeds = [episode_seed(setup.seed, int(i)) for i in index]
    cache: dict[tuple[int, str], Execution] = {}
    bar = tqdm(
        total=len(systems) * len(episodes),
        desc="sessions",
        unit="session",
        disable=not setup.progress,
    )
    runs = {}
    for system in (s for s in SYSTEMS if s in systems):
        policy = conventional_policy if system == "conventional" else models.policy
        results = _control(
            operators,
            seeds,
            setup.network,
            models,
            policy,
            dataset.channels,
            setup.runtime,
            setup.batch_size,
        )
        executions = _execute(episodes, results, executor, cache, setup.workers, bar)
        runs[system] = _judge(
            operators, results, executions, setup.classifier, setup.tolerance, setup.letters
        )
    bar.close()
    report = SessionReport(index, tuple(dataset.classes), episodes, errors, runs)
    report.summary = summarise(report, setup)
    return report


def _check_inputs(dataset: Dataset, indices: Any, models: SessionModels) -> np.ndarray:
    index = np.asarray(indices, dtype=np.int64).reshape(-1)
    if index.size == 0:
        raise SessionError("no episodes to run: the episode selection is empty")
    if np.any(index < 0) or np.any(index >= len(dataset)):
        raise SessionError(f"episode indices must lie in 0..{len(dataset) - 1}")
    if not dataset.has_ee:
        raise SessionError(
            "sessions need a data set with end-effector paths (the success "
            "check compares pen paths)"
        )
    if tuple(models.classes) != tuple(dataset.classes):
        raise SessionError(
            f"the models' classes {list(models.classes)} differ from the data "
            f"set's {list(dataset.classes)}"
        )
    return index


def _control(
    operators: list[EpisodeOperator],
    seeds: list[int],
    network: ChannelConfig,
    models: SessionModels,
    policy: Policy,
    channels: Sequence[str],
    runtime: RuntimeConfig,
    batch_size: int,
) -> list[ControlResult]:
    out: list[ControlResult] = []
    for start in range(0, len(operators), batch_size):
        batch = operators[start : start + batch_size]
        links = [PacketChannel(network, seed=s) for s in seeds[start : start + batch_size]]
        out.extend(
            run_control_loop(
                [op.commands for op in batch],
                links,
                models.recogniser.stream(len(batch)),
                policy,
                models.predictor,
                channels,
                len(models.classes),
                runtime,
            )
        )
    return out


def _execute(
    episodes: list[Episode],
    results: list[ControlResult],
    executor: SessionExecutor,
    cache: dict[tuple[int, str], Execution],
    workers: int,
    bar: tqdm,
) -> list[Execution]:
    """Executions, reusing identical target sequences (conventional and proposed often agree)."""
    keys = [
        (j, hashlib.sha1(np.ascontiguousarray(r.q_targets).tobytes()).hexdigest())
        for j, r in enumerate(results)
    ]
    todo = sorted({k for k in keys if k not in cache})
    if workers > 1 and len(todo) > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(min(workers, len(todo))) as pool:
            done = pool.map(
                executor, [episodes[j] for j, _ in todo], [results[j].q_targets for j, _ in todo]
            )
            for key, execution in zip(todo, done, strict=True):
                cache[key] = execution
                bar.update()
    else:
        for key in todo:
            cache[key] = executor(episodes[key[0]], results[key[0]].q_targets)
            bar.update()
    bar.update(len(keys) - len(todo))
    return [cache[k] for k in keys]


def _judge(
    operators: list[EpisodeOperator],
    results: list[ControlResult],
    executions: list[Execution],
    classifier: PathClassifier | None,
    tolerance: CompletionTolerance | None,
    letters: LetterJudge | None,
) -> SystemRun:
    checks, reached = [], []
    whole_task = strict_judge(classifier, tolerance)
    for op, result, execution in zip(operators, results, executions, strict=True):
        checks.append(whole_task(op.episode, 0, execution))  # judged from slot 0: the whole task
        reached.append(op.error_reaches_robot(result.executed_command))
    reached_arr = np.asarray(reached, dtype=bool)
    strict = np.array([c.success for c in checks], dtype=bool) & ~reached_arr
    if letters is None:
        return SystemRun(results, executions, checks, reached_arr, strict, "strict", strict)
    task_checks = [
        letters.judge(Ink.from_path(x.ee, x.pen_contact), op.episode.label)
        for op, x in zip(operators, executions, strict=True)
    ]
    task = np.array([c.success for c in task_checks], dtype=bool) & ~reached_arr
    return SystemRun(results, executions, checks, reached_arr, task, "task", strict, task_checks)
