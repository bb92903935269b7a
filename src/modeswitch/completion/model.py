"""The paper's task-completion model for one operator, with measured eps_c(x) and eps_t(x)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from modeswitch.completion._validation import CompletionParameterError, unit_interval
from modeswitch.completion.curves import ErrorCurve
from modeswitch.completion.probabilities import (
    autonomous_success,
    overall_success,
    teleoperation_success,
)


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

    def __post_init__(self) -> None:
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
    ) -> CompletionModel:
        return cls(
            ErrorCurve.load(eps_c_path),
            ErrorCurve.load(eps_t_path),
            eps_f,
            rho=rho,
            eps_d=eps_d,
            eps_q=eps_q,
        )

    @property
    def teleoperation_success(self) -> float:
        """P_mu = (1 - eps_q)(1 - eps_d) rho."""
        return float(teleoperation_success(self.eps_q, self.eps_d, self.rho))

    def conventional_success_probability(self) -> float:
        """P_o of conventional teleoperation, which never switches (P_t = 1): P_mu."""
        return self.teleoperation_success

    def autonomous_success(self, switch_fraction: ArrayLike) -> np.ndarray | np.float64:
        """P_sigma with eps_c and eps_t read off their curves at the final switch's fraction."""
        x = unit_interval("switch_fraction", switch_fraction)
        return autonomous_success(self.eps_c(x), self.eps_f, self.eps_t(x))

    def success_probability(
        self, p_tele: ArrayLike, switch_fraction: ArrayLike
    ) -> np.ndarray | np.float64:
        """P_o of an episode that spent fraction ``p_tele`` (P_t) of its slots teleoperated and
        switched to autonomy for the last time at observation fraction ``switch_fraction``."""
        return overall_success(
            p_tele, self.teleoperation_success, self.autonomous_success(switch_fraction)
        )
