"""The task-completion model for one operator, with measured eps_c(x) and eps_t(x).

``form="corrected"`` (the default) counts a wrong intention as a failed task whether or not
error detection catches it, and needs both the teleoperated and the autonomous part to succeed;
with an ``IntentCalibration`` the probability that the switched-on intention is right comes from
the recogniser's confidence at the switch instead of the average eps_c(x). ``form="paper"`` is
the paper's section II-B as written. docs/switching.md, "The outcome", compares the two.

``replanning=True`` models the runtime's re-planning protocol (``on_detection="replan"``): a
belief that moves away from the switched-on intention re-plans the robot's remainder instead of
handing back, so the task ends on the recogniser's final intention, right with probability
1 - eps_c(1) whatever the confidence at the switch.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from modeswitch.completion._validation import CompletionParameterError, unit_interval
from modeswitch.completion.calibration import IntentCalibration
from modeswitch.completion.curves import ErrorCurve
from modeswitch.completion.probabilities import (
    autonomous_success,
    corrected_autonomous_success,
    overall_success,
    serial_success,
    teleoperation_success,
)

FORMS = ("corrected", "paper")


@dataclass(frozen=True)
class CompletionModel:
    """P_mu, P_sigma and P_o with the paper's defaults rho = 0.85, eps_d = eps_q = 1e-5.

    ``eps_c`` and ``eps_t`` are the curves saved by the intent and trajectory stages; eps_f,
    the error-detection failure rate, has no paper value and must be measured
    (``error_detection_failure_rate``).
    """

    eps_c: ErrorCurve
    eps_t: ErrorCurve
    eps_f: float
    rho: float = 0.85
    eps_d: float = 1e-5
    eps_q: float = 1e-5
    form: str = "corrected"
    calibration: IntentCalibration | None = None
    replanning: bool = False

    def __post_init__(self) -> None:
        if self.form not in FORMS:
            raise CompletionParameterError(
                f"CompletionModel.form must be one of {list(FORMS)}, got {self.form!r}"
            )
        if self.calibration is not None and not isinstance(self.calibration, IntentCalibration):
            raise CompletionParameterError(
                "CompletionModel.calibration must be an IntentCalibration or None"
            )
        for field in ("eps_c", "eps_t"):
            curve = getattr(self, field)
            if not isinstance(curve, ErrorCurve) or curve.name != field:
                got = curve.name if isinstance(curve, ErrorCurve) else type(curve).__name__
                raise CompletionParameterError(
                    f"CompletionModel.{field} must be an ErrorCurve named {field!r}, got {got!r}"
                )
        for field in ("eps_f", "rho", "eps_d", "eps_q"):
            object.__setattr__(self, field, float(unit_interval(field, getattr(self, field))))

    @classmethod
    def from_files(
        cls,
        eps_c_path: str | Path,
        eps_t_path: str | Path,
        *,
        eps_f: float,
        rho: float = 0.85,
        eps_d: float = 1e-5,
        eps_q: float = 1e-5,
        form: str = "corrected",
        calibration: IntentCalibration | None = None,
    ) -> CompletionModel:
        return cls(
            ErrorCurve.load(eps_c_path),
            ErrorCurve.load(eps_t_path),
            eps_f,
            rho=rho,
            eps_d=eps_d,
            eps_q=eps_q,
            form=form,
            calibration=calibration,
        )

    @property
    def teleoperation_success(self) -> float:
        """P_mu = (1 - eps_q)(1 - eps_d) rho."""
        return float(teleoperation_success(self.eps_q, self.eps_d, self.rho))

    def conventional_success_probability(self) -> float:
        """P_o of conventional teleoperation, which never switches (P_t = 1): P_mu."""
        return self.teleoperation_success

    def p_right(
        self, switch_fraction: ArrayLike, confidence: ArrayLike | None = None
    ) -> np.ndarray | np.float64:
        """P(the intention switched on is right): calibrated from the leading belief at the
        switch when there is a calibration and a confidence, else 1 - eps_c(x); with
        re-planning, the intention the task ends on: 1 - eps_c(1)."""
        x = unit_interval("switch_fraction", switch_fraction)
        if self.replanning:
            return 1.0 - self.eps_c(np.ones_like(np.asarray(x, dtype=np.float64)))
        if self.calibration is not None and confidence is not None:
            return self.calibration(confidence)
        return 1.0 - self.eps_c(x)

    def autonomous_success(
        self, switch_fraction: ArrayLike, confidence: ArrayLike | None = None
    ) -> np.ndarray | np.float64:
        """P_sigma for a switch at observation fraction ``switch_fraction`` (and, corrected,
        leading belief ``confidence`` there)."""
        x = unit_interval("switch_fraction", switch_fraction)
        if self.form == "paper":
            return autonomous_success(self.eps_c(x), self.eps_f, self.eps_t(x))
        return corrected_autonomous_success(self.p_right(x, confidence), self.eps_t(x))

    def success_probability(
        self, p_tele: ArrayLike, switch_fraction: ArrayLike, confidence: ArrayLike | None = None
    ) -> np.ndarray | np.float64:
        """P_o of an episode that spent fraction ``p_tele`` (P_t) of its slots teleoperated and
        whose judged switch to autonomy came at observation fraction ``switch_fraction``."""
        p_sigma = self.autonomous_success(switch_fraction, confidence)
        if self.form == "paper":
            return overall_success(p_tele, self.teleoperation_success, p_sigma)
        return serial_success(p_tele, self.teleoperation_success, p_sigma)

    def describe(self) -> dict[str, object]:
        """The model's parameters, JSON-ready (``from_description`` reads it back)."""
        return {
            "eps_c": self.eps_c.to_dict(),
            "eps_t": self.eps_t.to_dict(),
            "eps_f": self.eps_f,
            "rho": self.rho,
            "eps_d": self.eps_d,
            "eps_q": self.eps_q,
            "form": self.form,
            "calibration": None if self.calibration is None else self.calibration.to_dict(),
            "replanning": self.replanning,
        }

    @classmethod
    def from_agent_meta(cls, meta: dict[str, Any]) -> CompletionModel | None:
        """The model an agent was trained with, from its ``agent.json`` (its ``completion``
        description); None when it has none. A description without rho, eps_d or eps_q takes
        the paper's defaults (0.85, 1e-5, 1e-5)."""
        description = meta.get("completion")
        if not isinstance(description, dict):
            return None
        return cls.from_description({"rho": 0.85, "eps_d": 1e-5, "eps_q": 1e-5, **description})

    @classmethod
    def from_description(cls, data: dict[str, object]) -> CompletionModel:
        calibration = data.get("calibration")
        return cls(
            ErrorCurve.from_dict(data["eps_c"]),
            ErrorCurve.from_dict(data["eps_t"]),
            float(data["eps_f"]),
            rho=float(data["rho"]),  # type: ignore[arg-type]
            eps_d=float(data["eps_d"]),
            eps_q=float(data["eps_q"]),  # type: ignore[arg-type]
            form=str(data.get("form", "paper")),
            calibration=None if calibration is None else IntentCalibration.from_dict(calibration),
            replanning=bool(data.get("replanning", False)),
        )
