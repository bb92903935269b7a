"""Bandwidth a user needs for b bits per transmission, and how many such users share a band.

The SNR falls as the bandwidth grows (gamma = alpha g P / (N0 W)), so the bits a block carries,
f(W) = tau W B(gamma(W), tau W), is not monotone in W in general: at low power it rises to a
maximum and then falls back towards its wideband limit. ``required_bandwidth`` therefore looks
for the *smallest* W with f(W) >= b: it scans a log-spaced grid from far below the rate scale
b / tau to far above the SNR-1 bandwidth alpha g P / N0 (where gamma < 1e-6 and f has reached its
limit), takes the first grid cell where f crosses b and bisects that bracket in log W.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from modeswitch.comms._validation import positive, scalar_or_array
from modeswitch.comms.normal_approximation import (
    _rate,
    _received_power_over_n0,
    inverse_q,
)

GRID_POINTS = 1024
BISECTION_STEPS = 60
GRID_MARGIN = 1e6
CHUNK = 2048


def required_bandwidth(
    bits: ArrayLike,
    duration_s: ArrayLike,
    error_probability: ArrayLike,
    *,
    tx_power_w: ArrayLike,
    large_scale_gain: ArrayLike,
    small_scale_gain: ArrayLike,
    noise_psd_w_per_hz: ArrayLike,
    log_term: bool = False,
) -> np.ndarray | np.float64:
    """Smallest bandwidth W (Hz) with max_bits(gamma(W), duration_s W, eps) >= bits.

    ``np.inf`` where no bandwidth suffices (the transmit power is too low for ``bits`` in
    ``duration_s`` at that error probability). The answer is the feasible end of a bisection
    bracket, so it always carries the bits; its relative precision is about 1e-12.
    """
    arrays = np.broadcast_arrays(
        positive("bits", bits),
        positive("duration_s", duration_s),
        inverse_q(error_probability),
        _received_power_over_n0(tx_power_w, large_scale_gain, small_scale_gain, noise_psd_w_per_hz),
    )
    shape = arrays[0].shape
    flat = [np.ascontiguousarray(a).reshape(-1) for a in arrays]
    result = np.empty(flat[0].size)
    for start in range(0, result.size, CHUNK):
        part = slice(start, start + CHUNK)
        result[part] = _solve_chunk(*(a[part] for a in flat), log_term=log_term)
    return scalar_or_array(result.reshape(shape))


def _bits_margin(
    bandwidth: np.ndarray,
    bits: np.ndarray,
    tau: np.ndarray,
    q_inv: np.ndarray,
    snr_bandwidth: np.ndarray,
    log_term: bool,
) -> np.ndarray:
    n = tau * bandwidth
    return n * _rate(snr_bandwidth / bandwidth, n, q_inv, log_term) - bits


def _solve_chunk(
    bits: np.ndarray,
    tau: np.ndarray,
    q_inv: np.ndarray,
    snr_bandwidth: np.ndarray,
    *,
    log_term: bool,
) -> np.ndarray:
    rate_bandwidth = bits / tau
    # Below log_lo a block has n <= 1e-6 b channel uses and carries < 1e-3 b bits at any SNR
    # a float can hold; above log_hi the SNR is < 1e-6 and f(W) has settled on its limit.
    log_lo = np.log(np.minimum(snr_bandwidth, rate_bandwidth) / GRID_MARGIN)
    log_hi = np.log(np.maximum(snr_bandwidth, rate_bandwidth) * GRID_MARGIN)
    steps = np.linspace(0.0, 1.0, GRID_POINTS)
    log_grid = log_lo[:, None] + steps[None, :] * (log_hi - log_lo)[:, None]
    col = (bits[:, None], tau[:, None], q_inv[:, None], snr_bandwidth[:, None])
    feasible = _bits_margin(np.exp(log_grid), *col, log_term) >= 0
    found = feasible.any(axis=1)
    first = np.maximum(np.argmax(feasible, axis=1), 1)
    rows = np.arange(bits.size)
    low, high = log_grid[rows, first - 1], log_grid[rows, first]
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (low + high)
        ok = _bits_margin(np.exp(mid), bits, tau, q_inv, snr_bandwidth, log_term) >= 0
        high = np.where(ok, mid, high)
        low = np.where(ok, low, mid)
    return np.where(found, np.exp(high), np.inf)


def users_supported(
    total_bandwidth_hz: ArrayLike,
    bits_per_slot: ArrayLike,
    duration_s: ArrayLike,
    error_probability: ArrayLike,
    *,
    tx_power_w: ArrayLike,
    large_scale_gain: ArrayLike,
    small_scale_gain: ArrayLike,
    noise_psd_w_per_hz: ArrayLike,
    log_term: bool = False,
) -> np.ndarray | np.int64:
    """How many users, each sending ``bits_per_slot`` bits in ``duration_s``, fit in a band.

    Every user gets its own orthogonal share of exactly ``required_bandwidth`` (the same
    channel and power for all), so the count is floor(W_total / W_required); 0 where one user
    alone cannot be served. Any bandwidth that serves a user is at least W_required, so no
    other split of the band serves more users.
    """
    total = positive("total_bandwidth_hz", total_bandwidth_hz)
    needed = np.asarray(
        required_bandwidth(
            bits_per_slot,
            duration_s,
            error_probability,
            tx_power_w=tx_power_w,
            large_scale_gain=large_scale_gain,
            small_scale_gain=small_scale_gain,
            noise_psd_w_per_hz=noise_psd_w_per_hz,
            log_term=log_term,
        )
    )
    # The relative slack absorbs the last-digit error of a bandwidth that divides W_total.
    count = np.floor(total / needed * (1.0 + 1e-9))
    return scalar_or_array(np.where(np.isfinite(needed), count, 0).astype(np.int64))
