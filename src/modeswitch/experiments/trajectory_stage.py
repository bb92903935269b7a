"""The trajectory stage: RRMSE table (paper table II), closed-loop completions, eps_t(x).

``rrmse``: the test RRMSE of the LSTM as a failure probability (the paper's evident reading).
``executed``: the failure rate of closed-loop completions on the simulated Panda, for held-out
episodes of the test fold, with the completion methods fitted on the other folds, under the
``task`` criterion of the default method (``eps_t_executed.json``) and under ``strict``
(``eps_t_executed_strict.json``); ``experiments.completions`` runs and judges them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.atomic import save_figure, write_json
from modeswitch.data import Dataset
from modeswitch.errors import ModeswitchError
from modeswitch.experiments.completions import (
    PEN_LIFTED,
    REFERENCES,
    SECOND_HUMAN,
    CompletionStudy,
    checked_references,
    run_completions,
)
from modeswitch.testbed.panda import PandaKinematics, PandaWriter, TestbedConfig
from modeswitch.trajectory import (
    CrossValidation,
    PredictorConfig,
    TrajectoryPredictor,
    rrmse_curve,
    save_predictor,
)
from modeswitch.trajectory.execution import failure_curve, panda_executor
from modeswitch.trajectory.plots import plot_predictions
from modeswitch.trajectory.task_space import TaskSpaceCompletion


@dataclass(frozen=True)
class TrajectoryStageConfig:
    folds: int = 5
    seed: int = 0  # the folds, and each predictor's (which overrides ``predictor.seed``)
    executed_episodes: int = 40
    # 5 %: a third of the agent's judged switches fall between 5 and 10 % of an episode (its
    # time feature divides by the mean length), where a curve measured from 10 % would read the
    # linear rise to 1 at 0 % (docs/runtime.md, "The analytic gap")
    executed_pct: tuple[int, ...] = (5, 10, 20, 30, 40, 50, 60, 70, 80, 90)
    workers: int = 2
    # the completion the agent and the sessions use: chosen on session 4's held-out results
    # (docs/trajectory.md), fixed here so that this run's curve is not picked on itself
    completion: str = "task_space"
    # the reference runs beside the methods: the second human (the floor of strict) and the pen
    # lifted at the hand-over (what the criteria credit a robot that does nothing with)
    references: tuple[str, ...] = REFERENCES
    # what each fold's LSTM and CNN train with (the arch is each method's)
    predictor: PredictorConfig = field(default_factory=PredictorConfig)
    # the CNN's filters, when not ``predictor.hidden`` (the CNN only enters table II; the LSTM's
    # RRMSE is also the paper's eps_t mapping)
    cnn_hidden: int | None = None

    def __post_init__(self) -> None:
        # one spelling per set of runs (the stage's cache key)
        references = checked_references(self.references, "profile field trajectory.references")
        object.__setattr__(self, "references", references)
        if self.cnn_hidden is not None and self.cnn_hidden < 1:
            raise ModeswitchError(
                f"profile field trajectory.cnn_hidden: expected None or >= 1, got {self.cnn_hidden}"
            )

    def predictor_config(self, arch: str) -> PredictorConfig:
        config = replace(self.predictor, arch=arch, seed=self.seed)
        return (
            replace(config, hidden=self.cnn_hidden) if arch == "cnn" and self.cnn_hidden else config
        )


def start_cross_validation(
    dataset: Dataset,
    config: TrajectoryStageConfig,
    progress: bool = True,
    scratch: Path | None = None,
) -> CrossValidation:
    """The stage's cross-validation of the LSTM and the CNN (paper table II), handed to the
    workers now: it needs only the data set, so a pipeline can start it before the stages the
    rest of this one waits for. ``scratch``: where the workers leave the fitted predictors."""
    methods = {
        arch: partial(TrajectoryPredictor, config.predictor_config(arch))
        for arch in ("lstm", "cnn")
    }
    return CrossValidation(
        dataset,
        methods,
        folds=config.folds,
        seed=config.seed,
        progress=progress,
        keep=True,
        workers=config.workers,
        scratch=scratch,
    )


def run_trajectory_stage(
    dataset: Dataset,
    test_idx: np.ndarray,
    config: TrajectoryStageConfig,
    work: Path,
    progress: bool = True,
    beliefs: list[np.ndarray] | None = None,
    replan_margin: float = 0.0,
    started: CrossValidation | None = None,
) -> dict[str, Any]:
    """``beliefs``: the recogniser's out-of-fold beliefs per episode (T, K), for the curves
    with the recognised intention (None: only with the right intention given);
    ``replan_margin``: the agent's detection margin, which the re-planned completions follow;
    ``started``: this stage's ``start_cross_validation``, when the caller started it."""
    expected = {"folds": config.folds, "seed": config.seed, "episodes": len(dataset)}
    if started is not None and {k: started.settings[k] for k in expected} != expected:
        raise ModeswitchError(
            f"run_trajectory_stage: the cross-validation started ahead is another one's "
            f"({ {k: started.settings[k] for k in expected} }, expected {expected})"
        )
    kept: dict[str, TrajectoryPredictor] = {}

    def keep_held_out_lstm(name: str, test: np.ndarray, predictor: Any) -> None:
        if name == "lstm" and np.array_equal(np.sort(test), np.sort(test_idx)):
            kept["lstm"] = predictor

    cv = (started or start_cross_validation(dataset, config, progress)).collect(keep_held_out_lstm)
    write_json(work / "rrmse.json", cv)
    curve_rrmse = rrmse_curve(cv, "lstm")
    write_json(work / "eps_t_rrmse.json", curve_rrmse)
    train_idx = np.setdiff1d(np.arange(len(dataset)), test_idx)
    # The CV's LSTM for the held-out fold when the folds agree, else one trained for it.
    predictor = kept.get("lstm") or TrajectoryPredictor(config.predictor_config("lstm")).fit(
        dataset.subset(train_idx), progress=progress
    )
    save_predictor(predictor, work / "lstm_fold0")
    task_space = TaskSpaceCompletion().fit(dataset.subset(train_idx), progress=progress)
    save_predictor(task_space, work / "task_space_fold0")
    methods = {"task_space": task_space, "lstm": predictor}
    study = CompletionStudy(
        _spread(test_idx, config.executed_episodes), config.executed_pct, config.seed
    )
    completion, rows = run_completions(
        dataset,
        train_idx,
        methods,
        study,
        beliefs,
        config.completion,
        config.workers,
        progress,
        replan_margin,
        config.references,
    )
    default = completion["default_method"]
    save_predictor(methods[default], work / "completion_model")
    source = (
        f"closed-loop completions of {completion['episodes']} held-out episodes by "
        f"{default}, estimated horizon, right intention"
    )
    curve_executed = failure_curve(completion["task"][default], f"{source}; criterion task")
    write_json(work / "eps_t_executed.json", curve_executed)
    write_json(
        work / "eps_t_executed_strict.json",
        failure_curve(completion["strict"][default], f"{source}; criterion strict"),
    )
    if "task_replanned_ended_right" in completion:
        write_json(
            work / "eps_t_executed_replan.json",
            failure_curve(
                completion["task_replanned_ended_right"][default],
                f"closed-loop completions of {completion['episodes']} held-out episodes by "
                f"{default}, estimated horizon, switched on the recogniser's intention and "
                "re-planned where its belief moved, those that ended on the right intention; "
                "criterion task",
            ),
        )
    write_json(work / "executed_details.json", rows)
    plot_completion_failures(completion, work / "completion_failure.png")
    _closed_loop_figure(
        methods[default], dataset, study.episodes[:4], work / "closed_loop_50pct.png"
    )
    summary: dict[str, Any] = {
        "observation_pct": cv["observation_pct"],
        "folds": config.folds,
        "eps_t_rrmse": curve_rrmse,
        "eps_t_executed": curve_executed,
        "executed_episodes": [int(i) for i in study.episodes],
        "completion": completion,
    }
    for name, m in cv["methods"].items():
        summary[name] = {
            k: m[k]
            for k in (
                "train_rrmse_pct",
                "train_rrmse_pct_std",
                "test_rrmse_pct",
                "test_rrmse_pct_std",
                "estimated_test_rrmse_pct",
                "duration_mae_pct_of_remaining",
                "fit_time_s",
            )
        }
    return summary


def plot_completion_failures(completion: dict[str, Any], target: Path) -> None:
    """Failure against observation: each method and the second human, both criteria."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, criterion in zip(axes, ("task", "strict"), strict=True):
        for name, table in completion[criterion].items():
            x = np.asarray(table["observation_pct"])
            y = np.asarray(table["failure_rate"])
            ci = np.asarray(table["ci95"])
            style = {
                SECOND_HUMAN: {"linestyle": "--", "color": "black"},
                PEN_LIFTED: {"linestyle": ":", "color": "grey"},
            }.get(name, {})
            label = {
                SECOND_HUMAN: "second human (floor)",
                PEN_LIFTED: "pen lifted at the hand-over",
            }.get(name, name)
            if name == completion["default_method"]:
                label += " (default)"
            ax.plot(x, y, marker="o", label=label, **style)
            ax.fill_between(x, ci[:, 0], ci[:, 1], alpha=0.15, color=style.get("color"))
        ax.set_title(f"criterion: {criterion}")
        ax.set_xlabel("observed before the hand-over (% of the task)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel(f"failure rate ({completion['episodes']} held-out letters, 95 % CI)")
    axes[0].set_ylim(-0.02, 1.02)
    fig.tight_layout()
    save_figure(fig, target)
    plt.close(fig)


def _closed_loop_figure(
    predictor: Any, dataset: Dataset, indices: np.ndarray, target: Path, fraction: float = 0.5
) -> None:
    """Observed, predicted, executed and true parts of a few letters switched at ``fraction``."""
    from modeswitch.trajectory.evaluate import prefix_length

    executed = {}
    testbed = TestbedConfig.of_dataset(dataset)
    with PandaWriter(testbed) as writer:
        execute = panda_executor(writer, dataset.channels)
        for i in indices:
            episode = dataset.episodes[int(i)]
            switch = prefix_length(episode.length, fraction)
            predicted = predictor.predict(episode.k[:, :switch], episode.label)
            executed[int(i)] = execute(episode, switch, predicted, predictor.channels_).ee
    kinematics = PandaKinematics(testbed)
    try:
        plot_predictions(
            predictor,
            dataset,
            [int(i) for i in indices],
            fraction,
            target,
            fk=kinematics.tip_path,
            oracle_horizon=False,
            executed=executed,
        )
    finally:
        kinematics.close()


def _spread(indices: np.ndarray, n: int) -> np.ndarray:
    """``n`` indices spread evenly over ``indices`` (all of them when there are fewer)."""
    if n >= len(indices):
        return np.asarray(indices)
    return np.asarray(indices)[np.linspace(0, len(indices) - 1, n).round().astype(int)]
