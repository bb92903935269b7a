"""Task-level prediction: recognise the user's intention from a partial trajectory, slot by slot.

See ``docs/intent.md``. The main objects:

- ``IntentRecogniser(IntentConfig(method, network=FCNConfig(...), training=TrainingConfig(...)))``
  ``.fit(dataset)``: the causal FCN classifier; ``predict_proba``,
  ``belief_trajectories`` (L(t) at every slot), ``stream(n)``, ``save``/``load``.
- ``StreamingRecogniser``: slot-by-slot L(t) for many streams at a constant cost per slot.
- ``cross_validate`` / ``evaluate_model``: accuracy against observation length and eps_c(x).
"""

from modeswitch.errors import ConfigError, renamed_names
from modeswitch.intent.config import IntentConfig, IntentConfigError, config_from_flat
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
from modeswitch.intent.model import IntentRecogniser
from modeswitch.intent.network import FCNConfig
from modeswitch.intent.rocket_features import RocketConfig
from modeswitch.intent.streaming import StreamingRecogniser
from modeswitch.intent.train import TrainingConfig

__all__ = [
    "OBSERVATION_PCT",
    "FCNConfig",
    "IntentConfig",
    "IntentConfigError",
    "IntentEvaluation",
    "IntentRecogniser",
    "RocketConfig",
    "StreamingRecogniser",
    "TrainingConfig",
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
        "IntentParamError": "modeswitch.errors.ConfigError",
        "IntentRecognizer": "IntentRecogniser",
        "StreamingRecognizer": "StreamingRecogniser",
    },
    # IntentParams took the blocks' fields flat; its errors are now the blocks' ConfigError
    objects={"IntentParams": config_from_flat, "IntentParamError": ConfigError},
)
