"""Task-level prediction: recognise the user's intention from a partial trajectory, slot by slot.

See ``docs/intent.md``. The main objects:

- ``IntentRecognizer(IntentParams()).fit(dataset)``: the causal FCN classifier; ``predict_proba``,
  ``belief_trajectories`` (L(t) at every slot), ``stream(n)``, ``save``/``load``.
- ``StreamingRecognizer``: slot-by-slot L(t) for many streams at a constant cost per slot.
- ``cross_validate`` / ``evaluate_model``: accuracy against observation length and eps_c(x).
"""

from modeswitch.intent.evaluate import (
    OBSERVATION_PCT,
    IntentEvaluation,
    accuracy_at_observation,
    cross_validate,
    evaluate_model,
    prefix_lengths,
    stratified_folds,
    write_error_curve,
)
from modeswitch.intent.model import IntentParamError, IntentParams, IntentRecognizer
from modeswitch.intent.streaming import StreamingRecognizer

__all__ = [
    "OBSERVATION_PCT",
    "IntentEvaluation",
    "IntentParamError",
    "IntentParams",
    "IntentRecognizer",
    "StreamingRecognizer",
    "accuracy_at_observation",
    "cross_validate",
    "evaluate_model",
    "prefix_lengths",
    "stratified_folds",
    "write_error_curve",
]
