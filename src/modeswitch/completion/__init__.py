"""Task completion probability: the paper's P_mu, P_sigma and P_o with measured error curves."""

from modeswitch.completion._validation import CompletionParameterError
from modeswitch.completion.calibration import IntentCalibration
from modeswitch.completion.curves import CURVE_NAMES, ErrorCurve
from modeswitch.completion.model import FORMS, CompletionModel
from modeswitch.completion.probabilities import (
    autonomous_success,
    corrected_autonomous_success,
    error_detection_failure_rate,
    overall_success,
    serial_success,
    teleoperation_success,
)

__all__ = [
    "CURVE_NAMES",
    "FORMS",
    "CompletionModel",
    "CompletionParameterError",
    "ErrorCurve",
    "IntentCalibration",
    "autonomous_success",
    "corrected_autonomous_success",
    "error_detection_failure_rate",
    "overall_success",
    "serial_success",
    "teleoperation_success",
]
