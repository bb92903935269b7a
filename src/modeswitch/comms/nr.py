"""One 5G NR uplink, operator to base station, with the paper's defaults (docs/comms.md).

Numerology after 3GPP TS 38.211 (subcarrier spacing 15 * 2^mu kHz, 14 OFDM symbols per slot with
the normal cyclic prefix), a mini-slot of a few symbols as the transmission duration tau
(PUSCH mapping type B, TS 38.214), the mean path loss of the 3GPP TR 38.901 UMi-Street Canyon
model (no shadow fading) and a thermal noise floor of -174 dBm/Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from modeswitch.comms._validation import CommsParameterError, positive
from modeswitch.comms.bandwidth import required_bandwidth, users_supported
from modeswitch.comms.normal_approximation import (
    decoding_error_probability,
    max_bits,
    received_snr,
)
from modeswitch.errors import renamed_names

SPEED_OF_LIGHT_M_PER_S = 299_792_458.0
SYMBOLS_PER_SLOT = 14
UMI_EFFECTIVE_ENVIRONMENT_HEIGHT_M = 1.0

PathLossModel = Literal["umi_los", "umi_nlos"]


def dbm_to_watts(dbm: ArrayLike) -> np.ndarray:
    return 10.0 ** ((np.asarray(dbm, dtype=float) - 30.0) / 10.0)


def db_to_linear(db: ArrayLike) -> np.ndarray:
    return 10.0 ** (np.asarray(db, dtype=float) / 10.0)


def umi_street_canyon_path_loss_db(
    distance_2d_m: float,
    carrier_frequency_hz: float,
    *,
    bs_height_m: float = 10.0,
    ut_height_m: float = 1.5,
    line_of_sight: bool = False,
) -> float:
    """Mean path loss of TR 38.901 Table 7.4.1-1, UMi-Street Canyon, in dB (10 m to 5 km)."""
    if not 10.0 <= distance_2d_m <= 5000.0:
        raise CommsParameterError(
            f"distance_m must lie in [10, 5000] m (the range of the TR 38.901 UMi model), "
            f"got {distance_2d_m!r}"
        )
    fc_ghz = carrier_frequency_hz / 1e9
    d3d = math.hypot(distance_2d_m, bs_height_m - ut_height_m)
    breakpoint_m = (
        4.0
        * (bs_height_m - UMI_EFFECTIVE_ENVIRONMENT_HEIGHT_M)
        * (ut_height_m - UMI_EFFECTIVE_ENVIRONMENT_HEIGHT_M)
        * carrier_frequency_hz
        / SPEED_OF_LIGHT_M_PER_S
    )
    if distance_2d_m <= breakpoint_m:
        los = 32.4 + 21.0 * math.log10(d3d) + 20.0 * math.log10(fc_ghz)
    else:
        los = (
            32.4
            + 40.0 * math.log10(d3d)
            + 20.0 * math.log10(fc_ghz)
            - 9.5 * math.log10(breakpoint_m**2 + (bs_height_m - ut_height_m) ** 2)
        )
    if line_of_sight:
        return los
    nlos = 35.3 * math.log10(d3d) + 22.4 + 21.3 * math.log10(fc_ghz) - 0.3 * (ut_height_m - 1.5)
    return max(los, nlos)


@dataclass(frozen=True)
class NRLinkConfig:
    """A 5G NR link carrying one teleoperation packet of ``bits_per_slot`` bits per slot.

    The packet goes out in one mini-slot of ``minislot_symbols`` OFDM symbols (tau) over
    ``bandwidth_hz`` (W), so the blocklength is n = tau W. Defaults and their sources are
    listed in docs/comms.md; ``bits_per_slot``, ``decoding_error_probability`` and
    ``queuing_delay_violation_probability`` are the paper's (b = 256, eps_d = eps_q = 1e-5).
    """

    numerology: int = 1
    minislot_symbols: int = 2
    bandwidth_hz: float = 1.44e6
    carrier_frequency_hz: float = 3.5e9
    path_loss_model: PathLossModel = "umi_nlos"
    distance_m: float = 100.0
    bs_height_m: float = 10.0
    ut_height_m: float = 1.5
    tx_power_dbm: float = 23.0
    small_scale_gain: float = 1.0
    noise_psd_dbm_per_hz: float = -174.0
    noise_figure_db: float = 0.0
    bits_per_slot: int = 256
    decoding_error_probability: float = 1e-5
    queuing_delay_violation_probability: float = 1e-5

    def __post_init__(self) -> None:
        _check(self.numerology in range(7), "numerology", self.numerology, "an integer 0..6")
        _check(
            self.minislot_symbols in range(1, SYMBOLS_PER_SLOT + 1),
            "minislot_symbols",
            self.minislot_symbols,
            "an integer 1..14",
        )
        for name in ("bandwidth_hz", "carrier_frequency_hz", "small_scale_gain", "bits_per_slot"):
            value = getattr(self, name)
            _check(math.isfinite(value) and value > 0, name, value, "> 0")
        _check(
            self.path_loss_model in ("umi_los", "umi_nlos"),
            "path_loss_model",
            self.path_loss_model,
            "'umi_los' or 'umi_nlos'",
        )
        _check(
            self.bs_height_m > self.ut_height_m > UMI_EFFECTIVE_ENVIRONMENT_HEIGHT_M,
            "ut_height_m",
            self.ut_height_m,
            "above 1 m and below bs_height_m",
        )
        for name in ("tx_power_dbm", "noise_psd_dbm_per_hz", "noise_figure_db"):
            _check(math.isfinite(getattr(self, name)), name, getattr(self, name), "finite")
        for name in ("decoding_error_probability", "queuing_delay_violation_probability"):
            value = getattr(self, name)
            _check(0.0 < value < 1.0, name, value, "strictly between 0 and 1")
        self.path_loss_db  # noqa: B018 -- rejects a distance outside the model's range now

    @property
    def subcarrier_spacing_hz(self) -> float:
        return 15e3 * 2**self.numerology

    @property
    def slot_duration_s(self) -> float:
        return 1e-3 / 2**self.numerology

    @property
    def ofdm_symbol_duration_s(self) -> float:
        """Mean symbol length with the normal cyclic prefix: a slot over its 14 symbols."""
        return self.slot_duration_s / SYMBOLS_PER_SLOT

    @property
    def minislot_duration_s(self) -> float:
        """tau, the transmission duration of one packet."""
        return self.minislot_symbols * self.ofdm_symbol_duration_s

    @property
    def path_loss_db(self) -> float:
        return umi_street_canyon_path_loss_db(
            self.distance_m,
            self.carrier_frequency_hz,
            bs_height_m=self.bs_height_m,
            ut_height_m=self.ut_height_m,
            line_of_sight=self.path_loss_model == "umi_los",
        )

    @property
    def large_scale_gain(self) -> float:
        """alpha, linear: 10^(-path loss / 10)."""
        return float(db_to_linear(-self.path_loss_db))

    @property
    def tx_power_w(self) -> float:
        return float(dbm_to_watts(self.tx_power_dbm))

    @property
    def noise_psd_w_per_hz(self) -> float:
        """N0 including the receiver noise figure."""
        return float(dbm_to_watts(self.noise_psd_dbm_per_hz + self.noise_figure_db))

    def _channel(self) -> dict[str, float]:
        return {
            "tx_power_w": self.tx_power_w,
            "large_scale_gain": self.large_scale_gain,
            "small_scale_gain": self.small_scale_gain,
            "noise_psd_w_per_hz": self.noise_psd_w_per_hz,
        }

    def snr(self, bandwidth_hz: ArrayLike | None = None) -> np.ndarray | np.float64:
        """gamma = alpha g P / (N0 W), linear, at ``bandwidth_hz`` (default: this link's W)."""
        return received_snr(self._bandwidth(bandwidth_hz), **self._channel())

    def blocklength(self, bandwidth_hz: ArrayLike | None = None) -> np.ndarray | np.float64:
        """n = tau W channel uses in one mini-slot."""
        return (self.minislot_duration_s * self._bandwidth(bandwidth_hz))[()]

    def bits_per_minislot(
        self,
        error_probability: ArrayLike | None = None,
        bandwidth_hz: ArrayLike | None = None,
        *,
        log_term: bool = False,
    ) -> np.ndarray | np.float64:
        """n B: bits one mini-slot carries (real-valued; default eps = eps_d)."""
        return max_bits(
            self.snr(bandwidth_hz),
            self.blocklength(bandwidth_hz),
            self._error(error_probability),
            log_term=log_term,
        )

    def packet_error_probability(
        self,
        bits: ArrayLike | None = None,
        bandwidth_hz: ArrayLike | None = None,
        *,
        log_term: bool = False,
    ) -> np.ndarray | np.float64:
        """Decoding error probability of a ``bits``-bit packet (default b) in one mini-slot."""
        return decoding_error_probability(
            self._bits(bits),
            self.snr(bandwidth_hz),
            self.blocklength(bandwidth_hz),
            log_term=log_term,
        )

    def required_bandwidth(
        self,
        bits: ArrayLike | None = None,
        error_probability: ArrayLike | None = None,
        *,
        log_term: bool = False,
    ) -> np.ndarray | np.float64:
        """Smallest W that carries ``bits`` (default b) in one mini-slot at eps (default eps_d)."""
        return required_bandwidth(
            self._bits(bits),
            self.minislot_duration_s,
            self._error(error_probability),
            log_term=log_term,
            **self._channel(),
        )

    def users_supported(
        self,
        total_bandwidth_hz: ArrayLike,
        bits: ArrayLike | None = None,
        error_probability: ArrayLike | None = None,
        *,
        log_term: bool = False,
    ) -> np.ndarray | np.int64:
        """How many operators with this link fit in ``total_bandwidth_hz``, each at its W."""
        return users_supported(
            total_bandwidth_hz,
            self._bits(bits),
            self.minislot_duration_s,
            self._error(error_probability),
            log_term=log_term,
            **self._channel(),
        )

    def _bandwidth(self, bandwidth_hz: ArrayLike | None) -> np.ndarray:
        return positive("bandwidth_hz", self.bandwidth_hz if bandwidth_hz is None else bandwidth_hz)

    def _bits(self, bits: ArrayLike | None) -> ArrayLike:
        return self.bits_per_slot if bits is None else bits

    def _error(self, error_probability: ArrayLike | None) -> ArrayLike:
        return self.decoding_error_probability if error_probability is None else error_probability


def _check(ok: bool, name: str, value: object, expected: str) -> None:
    if not ok:
        raise CommsParameterError(f"NRLinkConfig.{name} must be {expected}, got {value!r}")


# The names before #18 (one suffix, one spelling) still work, warning that they moved.
__getattr__ = renamed_names(__name__, {"NRLinkParameters": "NRLinkConfig"})
