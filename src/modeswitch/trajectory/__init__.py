"""Trajectory-level prediction: the robot finishes the task on its own (paper section III-B).

LSTM and CNN predictors of the remaining joint trajectory from the observed prefix and the task
label, baselines, the RRMSE metric, cross-validation, the eps_t(x) curves and the closed-loop
completion check. See docs/trajectory.md and docs/metrics.md.
"""

from modeswitch.trajectory.baselines import (
    BASELINES,
    ClassMeanTemplate,
    ConstantVelocity,
    ProMPBaseline,
)
from modeswitch.trajectory.evaluate import (
    CURVE_PCT,
    OBSERVATION_PCT,
    PAPER_RRMSE_PCT,
    CrossValidation,
    cross_validate,
    kfold_splits,
    prefix_cases,
    rrmse_curve,
    write_curve,
)
from modeswitch.trajectory.execution import (
    CompletionCheck,
    CompletionTolerance,
    Execution,
    check_completion,
    executed_failure_curve,
    nearest_template_classifier,
    panda_executor,
)
from modeswitch.trajectory.io import load_predictor, save_predictor
from modeswitch.trajectory.metrics import channel_scale, duration_error, rrmse
from modeswitch.trajectory.train import PredictorConfig, TrajectoryPredictor

__all__ = [
    "BASELINES",
    "CURVE_PCT",
    "OBSERVATION_PCT",
    "PAPER_RRMSE_PCT",
    "ClassMeanTemplate",
    "CompletionCheck",
    "CompletionTolerance",
    "ConstantVelocity",
    "CrossValidation",
    "Execution",
    "PredictorConfig",
    "ProMPBaseline",
    "TrajectoryPredictor",
    "channel_scale",
    "check_completion",
    "cross_validate",
    "duration_error",
    "executed_failure_curve",
    "kfold_splits",
    "load_predictor",
    "nearest_template_classifier",
    "panda_executor",
    "prefix_cases",
    "rrmse",
    "rrmse_curve",
    "save_predictor",
    "write_curve",
]
