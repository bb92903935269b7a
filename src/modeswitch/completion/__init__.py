"""Task completion probability: the paper's P_mu, P_sigma and P_o with measured error curves."""

from modeswitch.completion._validation import CompletionParameterError
from modeswitch.completion.curves import CURVE_NAMES, ErrorCurve
from modeswitch.completion.model import CompletionModel
from modeswitch.completion.probabilities import (
    autonomous_success,
    error_detection_failure_rate,
    overall_success,
    teleoperation_success,
)

__all__ = [
    "CURVE_NAMES",
    "CompletionModel",
    "CompletionParameterError",
    "ErrorCurve",
    "autonomous_success",
    "error_detection_failure_rate",
    "overall_success",
    "teleoperation_success",
]
