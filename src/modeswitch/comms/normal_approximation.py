"""Finite-blocklength normal approximation of the achievable rate (the paper's eq. for B_m).

    B = C - sqrt(V / n) Q^-1(eps)                       bits per channel use (bits/s/Hz)
    C = log2(1 + snr),  V = (1 - (1 + snr)^-2) (log2 e)^2,  n = tau W

Yang, Durisi, Koch and Polyanskiy, "Quasi-static multiple-antenna fading channels at finite
blocklength", IEEE Trans. Inf. Theory 60(7), 2014 -- the paper's reference for this formula.
``log_term=True`` adds the third-order term log2(n) / (2n) of Polyanskiy, Poor and Verdu (2010);
the paper leaves it out, so it is off by default.

Every function broadcasts its array arguments against each other like a numpy ufunc and
returns a numpy scalar when all inputs are scalars.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import ndtr, ndtri

from modeswitch.comms._validation import (
    open_probability,
    positive,
    scalar_or_array,
)

LOG2_E = float(np.log2(np.e))


def inverse_q(error_probability: ArrayLike) -> np.ndarray:
    """Q^-1(eps), the inverse of the Gaussian tail Q(x) = P[N(0, 1) > x]; eps in (0, 1)."""
    eps = open_probability("error_probability", error_probability)
    return -ndtri(eps)


def received_snr(
    bandwidth_hz: ArrayLike,
    *,
    tx_power_w: ArrayLike,
    large_scale_gain: ArrayLike,
    small_scale_gain: ArrayLike,
    noise_psd_w_per_hz: ArrayLike,
) -> np.ndarray | np.float64:
    """gamma = alpha g P / (N0 W), linear (not dB)."""
    return scalar_or_array(
        _received_power_over_n0(tx_power_w, large_scale_gain, small_scale_gain, noise_psd_w_per_hz)
        / positive("bandwidth_hz", bandwidth_hz)
    )


def _received_power_over_n0(
    tx_power_w: ArrayLike,
    large_scale_gain: ArrayLike,
    small_scale_gain: ArrayLike,
    noise_psd_w_per_hz: ArrayLike,
) -> np.ndarray:
    """alpha g P / N0 in Hz: the bandwidth at which the SNR would be exactly 1."""
    return (
        positive("large_scale_gain", large_scale_gain)
        * positive("small_scale_gain", small_scale_gain)
        * positive("tx_power_w", tx_power_w)
        / positive("noise_psd_w_per_hz", noise_psd_w_per_hz)
    )


def shannon_capacity(snr: ArrayLike) -> np.ndarray | np.float64:
    """C = log2(1 + snr) bits per channel use; snr linear and > 0."""
    return scalar_or_array(_capacity(positive("snr", snr)))


def channel_dispersion(snr: ArrayLike) -> np.ndarray | np.float64:
    """V = (1 - (1 + snr)^-2) (log2 e)^2 in bits^2 per channel use; snr linear and > 0."""
    return scalar_or_array(_dispersion(positive("snr", snr)))


def _capacity(snr: np.ndarray) -> np.ndarray:
    return np.log1p(snr) * LOG2_E


def _dispersion(snr: np.ndarray) -> np.ndarray:
    # 1 - (1+snr)^-2 written with expm1 so that it keeps its digits at very low SNR.
    return -np.expm1(-2.0 * np.log1p(snr)) * LOG2_E**2


def _rate(snr: np.ndarray, n: np.ndarray, q_inv: np.ndarray, log_term: bool) -> np.ndarray:
    rate = _capacity(snr) - np.sqrt(_dispersion(snr) / n) * q_inv
    if log_term:
        rate = rate + np.log2(n) / (2.0 * n)
    return rate


def achievable_rate(
    snr: ArrayLike,
    blocklength: ArrayLike,
    error_probability: ArrayLike,
    *,
    log_term: bool = False,
) -> np.ndarray | np.float64:
    """B in bits per channel use (bits/s/Hz) at decoding error probability ``error_probability``.

    ``blocklength`` is n = tau W channel uses and need not be an integer. The approximation is
    returned as written, so it is negative where n or the SNR is too small to carry anything.
    """
    snr_a = positive("snr", snr)
    n = positive("blocklength", blocklength)
    return scalar_or_array(_rate(snr_a, n, inverse_q(error_probability), log_term))


def max_bits(
    snr: ArrayLike,
    blocklength: ArrayLike,
    error_probability: ArrayLike,
    *,
    log_term: bool = False,
) -> np.ndarray | np.float64:
    """n B: the most information bits one block of n channel uses carries at that error.

    Real-valued (no floor to whole bits) and, like ``achievable_rate``, negative where the
    approximation says nothing fits; callers that need whole bits apply ``np.floor``.
    """
    n = positive("blocklength", blocklength)
    return scalar_or_array(
        n * np.asarray(achievable_rate(snr, n, error_probability, log_term=log_term))
    )


def decoding_error_probability(
    bits: ArrayLike,
    snr: ArrayLike,
    blocklength: ArrayLike,
    *,
    log_term: bool = False,
) -> np.ndarray | np.float64:
    """The error probability at which a block of n channel uses carries exactly ``bits`` bits.

    Solves b = n C - sqrt(n V) Q^-1(eps) [+ log2(n) / 2] for eps:
    eps = Q((n C - b [+ log2(n) / 2]) / sqrt(n V)). The inverse of ``max_bits`` in eps.
    """
    b = positive("bits", bits)
    snr_a = positive("snr", snr)
    n = positive("blocklength", blocklength)
    margin = n * _capacity(snr_a) - b
    if log_term:
        margin = margin + 0.5 * np.log2(n)
    return scalar_or_array(ndtr(-margin / np.sqrt(n * _dispersion(snr_a))))
