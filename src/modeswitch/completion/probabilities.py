"""Task completion probability in each mode and overall (the paper's section II-B).

    P_mu    = (1 - eps_q) (1 - eps_d) rho                         teleoperation
    P_sigma = ((1 - eps_c) + eps_c (1 - eps_f)) (1 - eps_t)       autonomous
    P_o     = P_t P_mu + P_a P_sigma,   P_a = 1 - P_t

and the corrected forms this project uses by default (docs/switching.md, "The outcome"):

    P_sigma = P_right (1 - eps_t)              a wrong intention fails, caught or not: the
                                               robot has already drawn part of another letter
    P_o     = (1 - P_t (1 - P_mu)) P_sigma     the task needs both parts: no operator or
                                               network failure while teleoperated, and a
                                               completion that finishes the letter

All functions broadcast their arguments like numpy ufuncs and reject values outside [0, 1].
"""

from __future__ import annotations

import numbers

import numpy as np
from numpy.typing import ArrayLike

from modeswitch.completion._validation import (
    CompletionParameterError,
    scalar_or_array,
    unit_interval,
)


def teleoperation_success(
    eps_q: ArrayLike, eps_d: ArrayLike, rho: ArrayLike
) -> np.ndarray | np.float64:
    """P_mu: no queuing-delay violation, no decoding error and no operator error."""
    q = unit_interval("eps_q", eps_q)
    d = unit_interval("eps_d", eps_d)
    r = unit_interval("rho", rho)
    return scalar_or_array((1.0 - q) * (1.0 - d) * r)


def autonomous_success(
    eps_c: ArrayLike, eps_f: ArrayLike, eps_t: ArrayLike
) -> np.ndarray | np.float64:
    """P_sigma: the intention is right, or wrong and caught by error detection; then the
    predicted trajectory completes the task."""
    c = unit_interval("eps_c", eps_c)
    f = unit_interval("eps_f", eps_f)
    t = unit_interval("eps_t", eps_t)
    return scalar_or_array(((1.0 - c) + c * (1.0 - f)) * (1.0 - t))


def overall_success(
    p_tele: ArrayLike, p_mu: ArrayLike, p_sigma: ArrayLike
) -> np.ndarray | np.float64:
    """P_o = P_t P_mu + (1 - P_t) P_sigma, with ``p_tele`` = P_t."""
    pt = unit_interval("p_tele", p_tele)
    mu = unit_interval("p_mu", p_mu)
    sigma = unit_interval("p_sigma", p_sigma)
    return scalar_or_array(pt * mu + (1.0 - pt) * sigma)


def corrected_autonomous_success(p_right: ArrayLike, eps_t: ArrayLike) -> np.ndarray | np.float64:
    """P_sigma when only a right intention can finish the task: P_right (1 - eps_t)."""
    right = unit_interval("p_right", p_right)
    t = unit_interval("eps_t", eps_t)
    return scalar_or_array(right * (1.0 - t))


def serial_success(
    p_tele: ArrayLike, p_mu: ArrayLike, p_sigma: ArrayLike
) -> np.ndarray | np.float64:
    """P_o = (1 - P_t (1 - P_mu)) P_sigma: an operator or network failure during the
    teleoperated share P_t fails the task, and so does a failed autonomous completion. Never
    switching, or falling back for good (P_t = 1: no autonomous part), is P_mu."""
    pt = unit_interval("p_tele", p_tele)
    mu = unit_interval("p_mu", p_mu)
    sigma = unit_interval("p_sigma", p_sigma)
    return scalar_or_array((1.0 - pt * (1.0 - mu)) * np.where(pt < 1.0, sigma, 1.0))


def error_detection_failure_rate(
    n_wrong_switches: int, n_detected: int, *, if_no_wrong_switches: float | None = None
) -> float:
    """eps_f: the fraction of wrong-intention switches to autonomy that error detection missed.

    ``n_wrong_switches`` counts switches to autonomous mode made on a wrong intention;
    ``n_detected`` counts those after which the error-detection mechanism fell back to
    teleoperation. eps_f = (n_wrong_switches - n_detected) / n_wrong_switches. With no wrong
    switch there is nothing to measure: the estimate is ``if_no_wrong_switches`` when given,
    otherwise a ``CompletionParameterError`` is raised.
    """
    wrong = _count("n_wrong_switches", n_wrong_switches)
    detected = _count("n_detected", n_detected)
    if detected > wrong:
        raise CompletionParameterError(
            f"n_detected must not exceed n_wrong_switches, got {detected} > {wrong}"
        )
    if wrong == 0:
        if if_no_wrong_switches is None:
            raise CompletionParameterError(
                "eps_f is undefined with n_wrong_switches=0; pass if_no_wrong_switches"
            )
        return float(unit_interval("if_no_wrong_switches", if_no_wrong_switches))
    return (wrong - detected) / wrong


def _count(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise CompletionParameterError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)
