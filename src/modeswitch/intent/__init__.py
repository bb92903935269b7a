"""Task-level prediction: recognise the user's intention from a partial trajectory, slot by slot.

See ``docs/intent.md``. The main objects:

- ``IntentRecogniser(IntentConfig()).fit(dataset)``: the causal FCN classifier; ``predict_proba``,
  ``belief_trajectories`` (L(t) at every slot), ``stream(n)``, ``save``/``load``.
- ``StreamingRecogniser``: slot-by-slot L(t) for many streams at a constant cost per slot.
- ``cross_validate`` / ``evaluate_model``: accuracy against observation length and eps_c(x).
"""

from modeswitch.errors import renamed_names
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
from modeswitch.intent.model import IntentConfig, IntentConfigError, IntentRecogniser
from modeswitch.intent.streaming import StreamingRecogniser

__all__ = [
    "OBSERVATION_PCT",
    "IntentConfig",
    "IntentConfigError",
    "IntentEvaluation",
    "IntentRecogniser",
    "StreamingRecogniser",
    "accuracy_at_observation",
    "cross_validate",
    "evaluate_model",
    "prefix_lengths",
    "stratified_folds",
    "write_error_curve",
]

# The names before #18 (one suffix, one spelling) still work, warning that they moved.
__getattr__ = renamed_names(
    __name__,
    {
        "IntentParams": "IntentConfig",
        "IntentParamError": "IntentConfigError",
        "IntentRecognizer": "IntentRecogniser",
        "StreamingRecognizer": "StreamingRecogniser",
    },
)
