"""``modeswitch reproduce``: the whole pipeline, stage by stage, cached and resumable.

data set -> intent CV (fig. 3, eps_c, out-of-fold beliefs) -> trajectory CV (table II, eps_t in
both mappings) -> agent (figs. 4, 5, headline) -> analytic sweeps (figs. 6-9) -> report.html.
Each stage's folder is keyed by a hash of its configuration and of its inputs' keys, so a rerun
skips finished stages and a changed stage reruns with everything downstream of it. The profiles
and stage versions are in ``experiments.profiles``.
"""

from __future__ import annotations

import functools
import platform
import shutil
import subprocess
import time
from dataclasses import asdict, dataclass, field, replace
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from modeswitch import __version__, paper, parallel
from modeswitch.atomic import write_json
from modeswitch.completion import CompletionModel, ErrorCurve
from modeswitch.data.build import BuildConfig, build_dataset
from modeswitch.data.format import Dataset, load_dataset
from modeswitch.data.inspect import plot_dataset, summarise
from modeswitch.errors import ModeswitchError, renamed_names
from modeswitch.experiments.agent_stage import (
    AgentStageConfig,
    AgentUnits,
    belief_table,
    run_agent_stage,
)
from modeswitch.experiments.analytic import analytic_results, plot_analytic
from modeswitch.experiments.browser_check import check_report_in_browser, find_chromium
from modeswitch.experiments.intent_stage import (
    fold_indices,
    load_oof_beliefs,
    run_intent_stage,
)
from modeswitch.experiments.profiles import (
    DIFFERENCES,
    PROFILES,
    STAGE_VERSIONS,
    ProfileConfig,
    resolve_profile,
)
from modeswitch.experiments.report import write_report
from modeswitch.experiments.session_stage import run_session_stage
from modeswitch.experiments.stages import StageResult, config_hash, run_stage, stage_finished
from modeswitch.experiments.tasks import stage_tasks, task_report
from modeswitch.experiments.trajectory_stage import run_trajectory_stage, start_cross_validation
from modeswitch.parallel import SERIAL, BatchRecord, recording, shared_workers, when_workers_stop
from modeswitch.switching import EpisodeTable, recipe
from modeswitch.switching.baselines import ThresholdPolicy
from modeswitch.trajectory import CrossValidation

__all__ = [
    "DIFFERENCES",
    "PROFILES",
    "STAGE_VERSIONS",
    "ProfileConfig",
    "check_own_data",
    "reproduce",
    "reproduce_profile",
    "resolve_profile",
]


@dataclass
class _Run:
    root: Path  # the folder whose stages/ holds the stage cache
    profile: ProfileConfig
    progress: bool
    timings: dict[str, float] = field(default_factory=dict)
    keys: dict[str, str] = field(default_factory=dict)
    tasks: dict[str, dict[str, Any]] = field(default_factory=dict)
    ahead: list[Path] = field(default_factory=list)  # the folders of batches started ahead

    def stage(
        self, name: str, config: dict[str, Any], inputs: tuple[str, ...], body: Any
    ) -> StageResult:
        versioned = _versioned(name, config)
        batches: list[BatchRecord] = []

        def recorded(work: Path) -> dict[str, Any]:
            with recording() as found:
                try:
                    return body(work)
                finally:
                    batches.extend(found)

        result = run_stage(self.root, name, versioned, {k: self.keys[k] for k in inputs}, recorded)
        self.keys[name] = result.key
        self.timings[name] = result.seconds
        self.tasks[name] = stage_tasks(result.seconds, result.cached, batches)
        return result

    def ahead_folder(
        self, name: str, config: dict[str, Any], inputs: dict[str, str]
    ) -> Path | None:
        """An empty folder, beside the stage's, for what a batch of it started ahead writes (on
        the file system of the stage cache, emptied by the next run that starts it, removed at
        the run's end); None when ``stage`` will take the stage from the cache, so nothing is
        to start. ``inputs``: the keys of its inputs, by stage (those that have not run yet:
        ``key_of``)."""
        key = self.key_of(name, config, inputs)
        if stage_finished(self.root, name, key):
            return None
        folder = self.root / "stages" / f".{name}-{key}.ahead"
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(parents=True, exist_ok=True)
        self.ahead.append(folder)
        return folder

    def key_of(self, name: str, config: dict[str, Any], inputs: dict[str, str]) -> str:
        """The key ``stage`` gives the stage, before it runs."""
        return config_hash(_versioned(name, config), inputs)


def _versioned(name: str, config: dict[str, Any]) -> dict[str, Any]:
    return {**config, "stage_version": STAGE_VERSIONS[name], "modeswitch": __version__}


def _dataset_stage(run: _Run, data: Path | None) -> tuple[StageResult, Path]:
    if data is not None:
        dataset = load_dataset(data)
        config: dict[str, Any] = {
            "imported": str(data.resolve()),
            "mtime_ns": data.stat().st_mtime_ns,
        }

        def body(work: Path) -> dict[str, Any]:
            dataset.save(work / "dataset.npz")
            return summarise(dataset)
    else:
        spec = BuildConfig(task_set="letters", samples=run.profile.samples, seed=run.profile.seed)
        config = {
            "task_set": spec.task_set,
            "samples": spec.samples,
            "seed": spec.seed,
            "testbed": asdict(spec.testbed),
        }

        def body(work: Path) -> dict[str, Any]:
            built = build_dataset(spec, progress=run.progress)
            built.save(work / "dataset.npz")
            return summarise(built)

    result = run.stage("dataset", config, (), body)
    return result, result.folder / "dataset.npz"


def reproduce(
    profile_name: str,
    out: Path,
    data: Path | None = None,
    seed: int | None = None,
    progress: bool = True,
    backend: str = SERIAL,
    address: str | None = None,
) -> dict[str, Any]:
    """Run every stage of the profile into ``out``; return the results dictionary.

    ``backend``: ``serial`` (this process and the stages' own worker processes) or ``ray``
    (the stages' independent units as Ray tasks, on a local Ray or the cluster at
    ``address``); it changes neither the stage cache keys nor the results."""
    profile = resolve_profile(profile_name, seed)
    start = time.perf_counter()
    with parallel.backend(backend, address):
        started = time.perf_counter() - start
        return reproduce_profile(profile, out, data, progress, backend_start_s=started)


def reproduce_profile(
    profile: ProfileConfig,
    out: Path,
    data: Path | None = None,
    progress: bool = True,
    cache: Path | None = None,
    backend_start_s: float = 0.0,
) -> dict[str, Any]:
    """``reproduce`` of a resolved profile on the backend in force (``parallel.backend``);
    ``cache``: the folder whose ``stages/`` holds the stage cache (default ``out``: runs of
    several profiles, a sweep's points, can share one). Writes ``out/tasks.json``: the wall
    time of every stage and of every one of its jobs, and what that projects to on N
    machines."""
    if data is not None:
        check_own_data(load_dataset(data), profile, data)  # before anything is written
    out.mkdir(parents=True, exist_ok=True)
    run = _Run(cache or out, profile, progress)
    stages = tqdm(total=7, desc=f"reproduce ({profile.name})", unit="stage", disable=not progress)
    start = time.perf_counter()
    try:
        with shared_workers():  # one pool of workers for every stage's batches
            results = _run_stages(run, profile, stages, data, out, progress)
    finally:
        stages.close()
        for folder in run.ahead:  # once no job started ahead can write there any more
            when_workers_stop(functools.partial(shutil.rmtree, folder, ignore_errors=True))
    total = time.perf_counter() - start + backend_start_s
    write_json(out / "tasks.json", task_report(run.tasks, total, backend_start_s))
    return results


def check_own_data(dataset: Dataset, profile: ProfileConfig, path: Path) -> None:
    """A user's data set can go through the profile: two classes or more, each with an episode
    in every cross-validation fold."""
    counts = np.bincount(dataset.labels, minlength=len(dataset.classes))
    present = counts[counts > 0]
    if present.size < 2 or present.min() < profile.intent.folds:
        raise ModeswitchError(
            f"{path}: the {profile.name} profile's {profile.intent.folds}-fold cross-validation "
            f"needs two classes or more with at least {profile.intent.folds} episodes each; "
            f"the data set has {dict(zip(dataset.classes, counts.tolist(), strict=True))}"
        )


def _run_stages(
    run: _Run,
    profile: ProfileConfig,
    stages: Any,
    data: Path | None,
    out: Path,
    progress: bool,
) -> dict[str, Any]:
    data_stage, data_path = _dataset_stage(run, data)
    dataset = load_dataset(data_path)
    figures = {path.stem: path for path in plot_dataset(dataset, out / "figures")}
    stages.update()

    intent_config = asdict(profile.intent)
    ahead = _trajectory_cv_ahead(run, dataset, intent_config)
    try:
        intent = run.stage(
            "intent",
            intent_config,
            ("dataset",),
            lambda work: run_intent_stage(dataset, profile.intent, work, progress),
        )
        figures["fig3"] = intent.folder / "fig3_accuracy_vs_observation.png"
        stages.update()

        test_idx = fold_indices(dataset, profile.intent.folds, profile.intent.seed)[0]
        trajectory = _trajectory(run, dataset, test_idx, intent.folder, ahead)
    finally:
        if ahead is not None:
            ahead.cancel()  # nothing left to drop once the stage collected it
    if trajectory is not None:
        figures["fig_trajectory"] = trajectory.folder / "closed_loop_50pct.png"
        figures["fig_completion"] = trajectory.folder / "completion_failure.png"
    stages.update()

    agent, other_agent = _agent_stages(run, intent, trajectory)
    figures["fig4"] = agent.folder / "fig4_dqn_training.png"
    figures["fig5"] = agent.folder / "fig5_task_example.png"
    stages.update()

    model = CompletionModel.from_description(agent.summary["completion"])
    sessions = None
    if trajectory is not None:
        rule = agent.summary["threshold"]
        variants = {
            "threshold": (
                ThresholdPolicy(rule["tau"], rule["min_time"], len(dataset.classes)),
                model,
            )
        }
        sessions = run.stage(
            "sessions",
            asdict(profile.sessions),
            ("intent", "trajectory", "agent", "agent_other_mapping"),
            lambda work: run_session_stage(
                dataset,
                test_idx,
                intent.folder / "intent_fold0.safetensors",
                trajectory.folder / "completion_model",
                agent.folder / "agent",
                model,
                profile.sessions,
                work,
                progress,
                variants,
            ),
        )
        figures["fig8_measured"] = sessions.folder / "fig8_measured_success_vs_loss.png"
        figures["fig9_measured"] = sessions.folder / "fig9_measured_success_vs_rho.png"
        figures["timeline"] = sessions.folder / "session_timeline.png"
    stages.update()

    start = time.perf_counter()
    paper_model = replace(model, form="paper", calibration=None)  # the paper's figs. 6-9
    mapping = profile.agent.eps_t_mapping
    analytic = {mapping: analytic_results(paper_model)}
    if trajectory is not None:
        other = "executed" if mapping == "rrmse" else "rrmse"
        analytic[other] = analytic_results(
            replace(paper_model, eps_t=ErrorCurve.load(trajectory.folder / f"eps_t_{other}.json"))
        )
    figures.update(plot_analytic(analytic, out / "figures", agent.summary["psi"]))
    run.timings["analytic"] = time.perf_counter() - start
    stages.update()

    results = _results(profile, data, data_stage, dataset, intent, trajectory, agent, analytic, run)
    results["sessions"] = sessions.summary if sessions is not None else None
    results["agent_other_mapping"] = other_agent.summary if other_agent is not None else None
    write_report(results, figures, out / "report.html", DIFFERENCES)
    results["report_check"] = _browser_check(out / "report.html")
    write_json(out / "results.json", results)
    stages.update()
    return results


def _browser_check(report: Path) -> dict[str, Any]:
    """Render the report in headless Chromium when it is installed: does every image load?"""
    if find_chromium() is None:
        return {"checked": False, "reason": "Chromium is not installed"}
    try:
        return {"checked": True, **check_report_in_browser(report)}
    except (ModeswitchError, OSError, subprocess.SubprocessError) as exc:
        return {"checked": False, "reason": str(exc)}


def _executes(dataset: Dataset) -> bool:
    """Executing on the Panda needs its joint angles and the pen path."""
    return all(f"q{i}" in dataset.channels for i in range(1, 8)) and dataset.has_ee


def _trajectory_config(profile: ProfileConfig) -> dict[str, Any]:
    # the re-planned completions follow the agent's error-detection rule
    margin = recipe.detection_margin(profile.agent.reward, profile.agent.env)
    return {**asdict(profile.trajectory), "replan_margin": margin}


def _trajectory_cv_ahead(
    run: _Run, dataset: Dataset, intent_config: dict[str, Any]
) -> CrossValidation | None:
    """The trajectory stage's cross-validation, started before the intent stage: it needs only
    the data set: its first fits start on the idle workers, the rest take those the intent
    folds leave idle (3 or 5 folds on 2 workers). None where the
    trajectory stage does not run or will come from the cache."""
    if not _executes(dataset):
        return None
    keys = {"dataset": run.keys["dataset"]}
    keys["intent"] = run.key_of("intent", intent_config, keys)
    scratch = run.ahead_folder("trajectory", _trajectory_config(run.profile), keys)
    if scratch is None:
        return None
    return start_cross_validation(dataset, run.profile.trajectory, run.progress, scratch)


def _trajectory(
    run: _Run,
    dataset: Dataset,
    test_idx: Any,
    intent_folder: Path,
    started: CrossValidation | None = None,
) -> StageResult | None:
    if not _executes(dataset):
        return None
    profile = run.profile
    config = _trajectory_config(profile)

    def body(work: Path) -> dict[str, Any]:
        beliefs = load_oof_beliefs(intent_folder / "oof_beliefs.npz")[0]
        return run_trajectory_stage(
            dataset,
            test_idx,
            profile.trajectory,
            work,
            run.progress,
            beliefs,
            config["replan_margin"],
            started,
        )

    return run.stage("trajectory", config, ("dataset", "intent"), body)


def eps_t_file(mapping: str, agent: AgentStageConfig) -> str:
    """The trajectory stage's eps_t curve for ``mapping``: a re-planning agent's executed
    curve is the one measured under re-planning (on the tasks that ended on the right
    intention: the environment fails the others itself)."""
    replans = recipe.replans(agent.reward, agent.env)
    return (
        f"eps_t_{mapping}_replan.json"
        if mapping == "executed" and replans
        else (f"eps_t_{mapping}.json")
    )


def _paper_eps_t() -> ErrorCurve:
    """The paper's LSTM testing RRMSE as eps_t, and no failure once the task is observed."""
    return ErrorCurve(
        "eps_t",
        [*paper.RRMSE_OBSERVATION_PCT, 100],
        [*paper.LSTM_EPS_T, 0.0],
        mapping="rrmse",
        source="the paper's LSTM testing RRMSE (no trajectory stage ran)",
    )


def _agent_stages(
    run: _Run, intent: StageResult, trajectory: StageResult | None
) -> tuple[StageResult, StageResult | None]:
    """The agent on the profile's eps_t mapping and, with a trajectory stage, the agent on the
    other one, whose units are started first: its first units start on the idle workers, the
    rest take those the first stage leaves idle (its last round, its evaluation in this
    process)."""
    profile = run.profile
    eps_c = ErrorCurve.load(intent.folder / "eps_c.json")
    upstream = ("intent", "trajectory") if trajectory is not None else ("intent",)
    mapping = profile.agent.eps_t_mapping
    eps_t = (
        ErrorCurve.load(trajectory.folder / eps_t_file(mapping, profile.agent))
        if trajectory
        else _paper_eps_t()
    )
    ahead = None
    if trajectory is not None:
        other_mapping = "executed" if mapping == "rrmse" else "rrmse"
        other_config = replace(
            profile.agent,
            eps_t_mapping=other_mapping,
            seeds=profile.agent.seeds[: max(profile.agent.other_mapping_seeds, 1)],
        )
        other_eps_t = ErrorCurve.load(trajectory.folder / eps_t_file(other_mapping, profile.agent))
        inputs = {k: run.keys[k] for k in upstream}
        scratch = run.ahead_folder("agent_other_mapping", asdict(other_config), inputs)
        if scratch is not None:
            table, fold = _agent_inputs(intent.folder)
            ahead = AgentUnits(table, fold, eps_c, other_eps_t, other_config, run.progress, scratch)
    try:
        agent = run.stage(
            "agent",
            asdict(profile.agent),
            upstream,
            lambda work: _agent_body(work, intent.folder, eps_c, eps_t, profile.agent, run),
        )
        other_agent = None
        if trajectory is not None:
            other_agent = run.stage(
                "agent_other_mapping",
                asdict(other_config),
                upstream,
                lambda work: _agent_body(
                    work, intent.folder, eps_c, other_eps_t, other_config, run, ahead
                ),
            )
    finally:
        if ahead is not None:
            ahead.cancel()  # nothing left to drop once the stage collected it
    return agent, other_agent


def _agent_inputs(intent_folder: Path) -> tuple[EpisodeTable, np.ndarray]:
    """The agent's episodes (the out-of-fold beliefs) and the fold of each."""
    beliefs, labels, fold, classes = load_oof_beliefs(intent_folder / "oof_beliefs.npz")
    return belief_table(beliefs, labels, classes), fold


def _agent_body(
    work: Path,
    intent_folder: Path,
    eps_c: ErrorCurve,
    eps_t: ErrorCurve,
    config: AgentStageConfig,
    run: _Run,
    started: AgentUnits | None = None,
) -> dict[str, Any]:
    table, fold = _agent_inputs(intent_folder)
    return run_agent_stage(table, fold, eps_c, eps_t, config, work, run.progress, started)


def _results(
    profile: ProfileConfig,
    data: Path | None,
    data_stage: StageResult,
    dataset: Dataset,
    intent: StageResult,
    trajectory: StageResult | None,
    agent: StageResult,
    analytic: dict[str, Any],
    run: _Run,
) -> dict[str, Any]:
    return {
        "profile": profile.name,
        "config": {"profile": asdict(profile), "data": str(data) if data else None},
        "dataset": {**data_stage.summary, "cached": data_stage.cached},
        "intent": intent.summary,
        "trajectory": trajectory.summary if trajectory else None,
        "agent": agent.summary,
        "analytic": analytic,
        "timings_s": run.timings,
        "stage_keys": run.keys,
        "software": _software(),
    }


def _software() -> dict[str, str]:
    import gymnasium
    import numpy
    import torch

    return {
        "modeswitch": __version__,
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "pybullet": version("pybullet"),
    }


# The names before #18 (one suffix, one spelling) still work, warning that they moved.
__getattr__ = renamed_names(__name__, {"Profile": "ProfileConfig"})
