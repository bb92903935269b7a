"""The trajectory stage: RRMSE table (paper table II), eps_t(x) in both mappings.

``rrmse``: the test RRMSE of the LSTM as a failure probability (the paper's evident reading).
``executed``: the failure rate of closed-loop completions on the simulated Panda, for held-out
episodes of the test fold, with the predictor trained on the other folds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.atomic import write_json
from modeswitch.data import Dataset
from modeswitch.testbed.panda import PandaKinematics, PandaWriter
from modeswitch.trajectory import (
    PredictorConfig,
    TrajectoryPredictor,
    cross_validate,
    executed_failure_curve,
    rrmse_curve,
    save_predictor,
)
from modeswitch.trajectory.execution import nearest_template_classifier, panda_executor
from modeswitch.trajectory.plots import plot_predictions


@dataclass(frozen=True)
class TrajectoryStageConfig:
    folds: int = 5
    seed: int = 0
    max_epochs: int = 1000
    executed_episodes: int = 40
    executed_pct: tuple[int, ...] = (10, 20, 30, 40, 50, 60, 70, 80, 90)

    def predictor(self, arch: str) -> PredictorConfig:
        return PredictorConfig(arch=arch, max_epochs=self.max_epochs, seed=self.seed)


def run_trajectory_stage(dataset: Dataset, test_idx: np.ndarray, config: TrajectoryStageConfig,
                         work: Path, progress: bool = True) -> dict[str, Any]:
    methods = {arch: (lambda a=arch: TrajectoryPredictor(config.predictor(a)))
               for arch in ("lstm", "cnn")}
    kept: dict[str, TrajectoryPredictor] = {}

    def keep_held_out_lstm(name: str, test: np.ndarray, predictor: Any) -> None:
        if name == "lstm" and np.array_equal(np.sort(test), np.sort(test_idx)):
            kept["lstm"] = predictor

    cv = cross_validate(dataset, methods, folds=config.folds, seed=config.seed, progress=progress,
                        on_fit=keep_held_out_lstm)
    write_json(work / "rrmse.json", cv)
    curve_rrmse = rrmse_curve(cv, "lstm")
    write_json(work / "eps_t_rrmse.json", curve_rrmse)
    train_idx = np.setdiff1d(np.arange(len(dataset)), test_idx)
    # The CV's LSTM for the held-out fold when the folds agree, else one trained for it.
    predictor = kept.get("lstm") or TrajectoryPredictor(config.predictor("lstm")).fit(
        dataset.subset(train_idx), progress=progress)
    save_predictor(predictor, work / "lstm_fold0")
    chosen = _spread(test_idx, config.executed_episodes)
    details: list[dict[str, Any]] = []
    with PandaWriter() as writer:
        curve_executed = executed_failure_curve(
            predictor, dataset, panda_executor(writer, dataset.channels),
            classifier=nearest_template_classifier(dataset.subset(train_idx)),
            indices=chosen, observation_pct=config.executed_pct, progress=progress,
            details=details)
    _closed_loop_figure(predictor, dataset, chosen[:4], work / "closed_loop_50pct.png")
    write_json(work / "eps_t_executed.json", curve_executed)
    write_json(work / "executed_details.json", details)
    summary: dict[str, Any] = {"observation_pct": cv["observation_pct"], "folds": config.folds,
                               "eps_t_rrmse": curve_rrmse, "eps_t_executed": curve_executed,
                               "executed_episodes": [int(i) for i in chosen]}
    for name, m in cv["methods"].items():
        summary[name] = {k: m[k] for k in ("train_rrmse_pct", "train_rrmse_pct_std",
                                           "test_rrmse_pct", "test_rrmse_pct_std",
                                           "estimated_test_rrmse_pct",
                                           "duration_mae_pct_of_remaining", "fit_time_s")}
    return summary


def _closed_loop_figure(predictor: TrajectoryPredictor, dataset: Dataset, indices: np.ndarray,
                        target: Path, fraction: float = 0.5) -> None:
    """Observed, predicted, executed and true parts of a few letters switched at ``fraction``."""
    from modeswitch.trajectory.evaluate import prefix_length

    executed = {}
    with PandaWriter() as writer:
        execute = panda_executor(writer, dataset.channels)
        for i in indices:
            episode = dataset.episodes[int(i)]
            switch = prefix_length(episode.length, fraction)
            predicted = predictor.predict(episode.k[:, :switch], episode.label)
            executed[int(i)] = execute(episode, switch, predicted, predictor.channels_).ee
    kinematics = PandaKinematics()
    try:
        plot_predictions(predictor, dataset, [int(i) for i in indices], fraction, target,
                         fk=kinematics.tip_path, oracle_horizon=False, executed=executed)
    finally:
        kinematics.close()


def _spread(indices: np.ndarray, n: int) -> np.ndarray:
    """``n`` indices spread evenly over ``indices`` (all of them when there are fewer)."""
    if n >= len(indices):
        return np.asarray(indices)
    return np.asarray(indices)[np.linspace(0, len(indices) - 1, n).round().astype(int)]
