"""modeswitch.comms against the paper's formulas, recomputed here with math and NormalDist."""

import dataclasses
import math
from statistics import NormalDist

import numpy as np
import pytest

from modeswitch.comms import (
    CommsParameterError,
    NRLinkConfig,
    achievable_rate,
    communication_load,
    decoding_error_probability,
    load_reduction,
    max_bits,
    received_snr,
    required_bandwidth,
    umi_street_canyon_path_loss_db,
    users_supported,
)
from modeswitch.errors import ModeswitchError

LINK = {
    "tx_power_w": 0.2,
    "large_scale_gain": 1e-10,
    "small_scale_gain": 1.0,
    "noise_psd_w_per_hz": 4e-21,
}  # alpha g P / N0 = 5e9 Hz


def reference_rate(snr: float, n: float, eps: float, log_term: bool = False) -> float:
    capacity = math.log2(1.0 + snr)
    dispersion = (1.0 - (1.0 + snr) ** -2) * math.log2(math.e) ** 2
    q_inverse = -NormalDist().inv_cdf(eps)  # Q^-1(eps); inv_cdf(1 - eps) would round eps
    rate = capacity - math.sqrt(dispersion / n) * q_inverse
    return rate + math.log2(n) / (2.0 * n) if log_term else rate


@pytest.mark.parametrize("log_term", [False, True])
@pytest.mark.parametrize("snr", [0.05, 1.0, 10.0, 1000.0])
@pytest.mark.parametrize("n", [20.0, 100.0, 1428.5])
@pytest.mark.parametrize("eps", [1e-1, 1e-5, 1e-9])
def test_rate_matches_the_formula(snr, n, eps, log_term):
    expected = reference_rate(snr, n, eps, log_term)
    assert achievable_rate(snr, n, eps, log_term=log_term) == pytest.approx(expected, rel=1e-9)
    assert max_bits(snr, n, eps, log_term=log_term) == pytest.approx(n * expected, rel=1e-9)


def test_rate_at_0_db_by_hand():
    # C = 1, V = 0.75 (log2 e)^2, Q^-1(1e-5) = 4.264891, n = 100
    expected = 1.0 - math.sqrt(0.75 * math.log2(math.e) ** 2 / 100.0) * 4.264890794
    assert achievable_rate(1.0, 100, 1e-5) == pytest.approx(expected, rel=1e-8)


def test_rate_tends_to_capacity_as_blocklength_grows():
    snr, eps = 3.0, 1e-5
    n = 10.0 ** np.arange(2, 11)
    gap = math.log2(1 + snr) - achievable_rate(snr, n, eps)
    assert np.all(gap > 0) and np.all(np.diff(gap) < 0)
    assert gap[-1] < 1e-3
    # the gap shrinks exactly as sqrt(V / n) Q^-1(eps)
    dispersion = (1 - (1 + snr) ** -2) * math.log2(math.e) ** 2
    np.testing.assert_allclose(
        gap * np.sqrt(n), math.sqrt(dispersion) * -NormalDist().inv_cdf(eps), rtol=1e-9
    )


def test_rate_grows_with_error_probability_and_blocklength():
    eps = np.logspace(-12, -0.5, 30)
    assert np.all(np.diff(achievable_rate(2.0, 200, eps)) > 0)
    n = np.logspace(1, 6, 30)
    assert np.all(np.diff(achievable_rate(2.0, n, 1e-5)) > 0)


def test_decoding_error_probability_inverts_max_bits():
    snr, n = np.array([0.5, 2.0, 30.0]), np.array([150.0, 300.0, 900.0])
    eps = np.array([1e-2, 1e-5, 1e-8])
    for log_term in (False, True):
        bits = max_bits(snr, n, eps, log_term=log_term)
        back = decoding_error_probability(bits, snr, n, log_term=log_term)
        np.testing.assert_allclose(back, eps, rtol=1e-6)


def test_decoding_error_probability_against_the_formula():
    snr, n, bits = 4.0, 250.0, 400.0
    capacity = math.log2(5.0)
    dispersion = (1 - 5.0**-2) * math.log2(math.e) ** 2
    expected = 1 - NormalDist().cdf((n * capacity - bits) / math.sqrt(n * dispersion))
    assert decoding_error_probability(bits, snr, n) == pytest.approx(expected, rel=1e-9)


def test_rate_broadcasts_like_numpy():
    snr = np.array([[1.0], [2.0], [3.0]])
    n = np.array([50.0, 100.0, 200.0, 400.0])
    out = achievable_rate(snr, n, 1e-5)
    assert out.shape == (3, 4)
    assert out[2, 1] == pytest.approx(reference_rate(3.0, 100.0, 1e-5), rel=1e-9)
    assert np.shape(achievable_rate(1.0, 100, 1e-5)) == ()
    assert max_bits(snr, n, np.full((1, 4), 1e-3)).shape == (3, 4)


def test_received_snr_is_alpha_g_p_over_n0_w():
    assert received_snr(1e6, **LINK) == pytest.approx(0.2 * 1e-10 / (4e-21 * 1e6))


@pytest.mark.parametrize("bits", [32.0, 256.0, 4096.0])
@pytest.mark.parametrize("tau", [3.6e-5, 1e-3])
@pytest.mark.parametrize("eps", [1e-3, 1e-5])
@pytest.mark.parametrize("log_term", [False, True])
def test_required_bandwidth_round_trips_with_max_bits(bits, tau, eps, log_term):
    width = required_bandwidth(bits, tau, eps, log_term=log_term, **LINK)
    carried = max_bits(received_snr(width, **LINK), tau * width, eps, log_term=log_term)
    assert carried == pytest.approx(bits, rel=1e-9)
    assert carried >= bits
    narrower = width * (1 - 1e-6)
    assert max_bits(received_snr(narrower, **LINK), tau * narrower, eps, log_term=log_term) < bits


def test_required_bandwidth_finds_the_smallest_of_two_crossings():
    # Low power: the bits per block peak (about 25.8) and fall back to about 21.9 as W grows,
    # so 23 bits are carried on a bounded band of W; the answer is its lower edge.
    link = {**LINK, "tx_power_w": 1e5 * 4e-21 / 1e-10}  # alpha g P / N0 = 1e5 Hz
    tau, eps, bits = 1e-3, 1e-9, 23.0
    width = required_bandwidth(bits, tau, eps, **link)
    grid = np.geomspace(width / 1000, width * (1 - 1e-6), 5000)
    assert np.all(max_bits(received_snr(grid, **link), tau * grid, eps) < bits)
    wide = 1e9
    assert max_bits(received_snr(wide, **link), tau * wide, eps) < bits
    assert max_bits(received_snr(width, **link), tau * width, eps) >= bits


def test_required_bandwidth_is_infinite_when_power_is_too_low():
    weak = {**LINK, "tx_power_w": 1e-12}
    assert required_bandwidth(256, 7e-5, 1e-5, **weak) == np.inf
    assert users_supported(1e9, 256, 7e-5, 1e-5, **weak) == 0


def test_required_bandwidth_broadcasts_and_matches_scalar_calls():
    bits = np.array([[64.0], [256.0]])
    eps = np.array([1e-3, 1e-5, 1e-7])
    widths = required_bandwidth(bits, 7e-5, eps, **LINK)
    assert widths.shape == (2, 3)
    assert np.all(np.diff(widths, axis=1) > 0) and np.all(widths[1] > widths[0])
    for i, j in np.ndindex(widths.shape):
        single = required_bandwidth(bits[i, 0], 7e-5, eps[j], **LINK)
        assert single == pytest.approx(widths[i, j], rel=1e-12)


def test_users_supported_is_the_band_over_the_per_user_bandwidth():
    width = required_bandwidth(256, 7e-5, 1e-5, **LINK)
    assert users_supported(10 * width, 256, 7e-5, 1e-5, **LINK) == 10
    assert users_supported(10.5 * width, 256, 7e-5, 1e-5, **LINK) == 10
    assert users_supported(0.99 * width, 256, 7e-5, 1e-5, **LINK) == 0
    many = users_supported(np.array([1e6, 1e7, 1e8]), 256, 7e-5, 1e-5, **LINK)
    np.testing.assert_array_equal(many, np.floor(np.array([1e6, 1e7, 1e8]) / width))


def test_communication_load_is_d_over_z_times_b():
    assert communication_load(30, 100, 256) == pytest.approx(76.8)
    assert communication_load(0, 100, 256) == 0.0
    np.testing.assert_allclose(
        communication_load(np.array([10, 50, 100]), 100, 256), [25.6, 128.0, 256.0]
    )
    assert load_reduction(30, 120) == pytest.approx(0.75)


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: achievable_rate(1.0, 100, 0.0), "error_probability"),
        (lambda: achievable_rate(1.0, 100, 1.0), "error_probability"),
        (lambda: achievable_rate(1.0, 100, [1e-5, 1.5]), "error_probability"),
        (lambda: achievable_rate(0.0, 100, 1e-5), "snr"),
        (lambda: achievable_rate(-1.0, 100, 1e-5), "snr"),
        (lambda: achievable_rate(1.0, 0, 1e-5), "blocklength"),
        (lambda: achievable_rate(np.nan, 100, 1e-5), "snr"),
        (lambda: max_bits(1.0, -5, 1e-5), "blocklength"),
        (lambda: decoding_error_probability(0, 1.0, 100), "bits"),
        (lambda: required_bandwidth(0, 1e-4, 1e-5, **LINK), "bits"),
        (lambda: required_bandwidth(256, 0, 1e-5, **LINK), "duration_s"),
        (lambda: required_bandwidth(256, 1e-4, 2.0, **LINK), "error_probability"),
        (lambda: required_bandwidth(256, 1e-4, 1e-5, **{**LINK, "tx_power_w": 0}), "tx_power_w"),
        (lambda: users_supported(0, 256, 1e-4, 1e-5, **LINK), "total_bandwidth_hz"),
        (lambda: communication_load(120, 100, 256), "tele_slots"),
        (lambda: communication_load(-1, 100, 256), "tele_slots"),
        (lambda: communication_load(10, 0, 256), "task_slots"),
        (lambda: communication_load(10, 100, 0), "bits_per_slot"),
        (lambda: NRLinkConfig(numerology=7), "numerology"),
        (lambda: NRLinkConfig(minislot_symbols=0), "minislot_symbols"),
        (lambda: NRLinkConfig(bandwidth_hz=-1.0), "bandwidth_hz"),
        (lambda: NRLinkConfig(decoding_error_probability=0.0), "decoding_error_probability"),
        (lambda: NRLinkConfig(distance_m=5.0), "distance_m"),
        (lambda: NRLinkConfig(path_loss_model="rma"), "path_loss_model"),
        (lambda: NRLinkConfig().snr(0.0), "bandwidth_hz"),
    ],
)
def test_invalid_values_name_the_parameter(call, name):
    with pytest.raises(CommsParameterError, match=name) as caught:
        call()
    assert isinstance(caught.value, ValueError) and isinstance(caught.value, ModeswitchError)


def test_invalid_value_message_shows_the_value():
    with pytest.raises(CommsParameterError, match=r"error_probability.*1\.5"):
        achievable_rate(1.0, 100, 1.5)


def test_nr_numerology_and_minislot():
    for mu, spacing in enumerate([15e3, 30e3, 60e3, 120e3]):
        link = NRLinkConfig(numerology=mu)
        assert link.subcarrier_spacing_hz == spacing
        assert link.minislot_duration_s == pytest.approx(2 * 1e-3 / 2**mu / 14)
    link = NRLinkConfig(numerology=1, minislot_symbols=4, bandwidth_hz=2e6)
    assert link.blocklength() == pytest.approx(4 * 0.5e-3 / 14 * 2e6)


def test_nr_defaults_are_the_papers():
    link = NRLinkConfig()
    assert link.bits_per_slot == 256
    assert link.decoding_error_probability == 1e-5
    assert link.queuing_delay_violation_probability == 1e-5
    assert link.noise_psd_dbm_per_hz == -174.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        link.bits_per_slot = 32  # type: ignore[misc]


def test_umi_path_loss_against_tr_38_901():
    d3d = math.hypot(100.0, 8.5)
    los = 32.4 + 21 * math.log10(d3d) + 20 * math.log10(3.5)
    nlos = 35.3 * math.log10(d3d) + 22.4 + 21.3 * math.log10(3.5)
    assert umi_street_canyon_path_loss_db(100.0, 3.5e9, line_of_sight=True) == pytest.approx(los)
    assert umi_street_canyon_path_loss_db(100.0, 3.5e9) == pytest.approx(max(los, nlos))
    # beyond the breakpoint d'BP = 4 (10 - 1)(1.5 - 1) 3.5e9 / c, about 210 m
    breakpoint_m = 4 * 9 * 0.5 * 3.5e9 / 299_792_458.0
    far = math.hypot(1000.0, 8.5)
    los_far = (
        32.4
        + 40 * math.log10(far)
        + 20 * math.log10(3.5)
        - 9.5 * math.log10(breakpoint_m**2 + 8.5**2)
    )
    assert umi_street_canyon_path_loss_db(1000.0, 3.5e9, line_of_sight=True) == pytest.approx(
        los_far
    )


def test_nr_link_snr_and_bits_from_first_principles():
    link = NRLinkConfig()
    path_loss = umi_street_canyon_path_loss_db(100.0, 3.5e9)
    received_dbm = 23.0 - path_loss
    noise_dbm = -174.0 + 10 * math.log10(link.bandwidth_hz)
    snr = 10 ** ((received_dbm - noise_dbm) / 10)
    assert link.snr() == pytest.approx(snr, rel=1e-9)
    n = link.minislot_duration_s * link.bandwidth_hz
    assert link.bits_per_minislot() == pytest.approx(n * reference_rate(snr, n, 1e-5), rel=1e-9)
    assert link.bits_per_minislot() > link.bits_per_slot  # the default link carries its packet


def test_nr_link_required_bandwidth_and_users():
    link = NRLinkConfig()
    width = link.required_bandwidth()
    assert link.bits_per_minislot(bandwidth_hz=width) == pytest.approx(256, rel=1e-9)
    assert link.packet_error_probability(bandwidth_hz=width) == pytest.approx(1e-5, rel=1e-6)
    assert link.users_supported(20e6) == math.floor(20e6 / width)
    assert link.required_bandwidth(bits=1024) > width
