"""The per-slot packet channel: loss models, latency, jitter, delay bound, reordering."""

import math

import numpy as np
import pytest

from modeswitch.comms import NRLinkConfig
from modeswitch.errors import ModeswitchError
from modeswitch.runtime.network import (
    DELIVERED,
    LATE,
    LOST,
    NOT_SENT,
    STALE,
    BernoulliLoss,
    ChannelConfig,
    GilbertElliottLoss,
    NetworkParameterError,
    PacketChannel,
    binomial_interval,
    default_loss_probability,
    geometric_jitter,
    loss_runs,
    uniform_jitter,
)


def _all_sent(n: int) -> np.ndarray:
    return np.ones(n, dtype=bool)


def test_default_loss_is_the_finite_blocklength_error_of_a_link_dimensioned_for_eps_d():
    link = NRLinkConfig()
    p = default_loss_probability()
    assert p == pytest.approx(link.decoding_error_probability, rel=1e-6)
    assert p == pytest.approx(
        float(link.packet_error_probability(bandwidth_hz=link.required_bandwidth())), rel=1e-12
    )
    # At the configured 1.44 MHz the 256-bit packet has a huge margin: no measurable loss.
    assert float(link.packet_error_probability()) < 1e-100
    assert ChannelConfig().loss == BernoulliLoss(p)


@pytest.mark.parametrize("p", [0.02, 0.3])
def test_bernoulli_loss_rate_lies_in_a_binomial_interval(p):
    trace = PacketChannel(ChannelConfig(loss=BernoulliLoss(p)), seed=3).sample_trace(
        _all_sent(200_000)
    )
    stats = trace.stats()
    low, high = binomial_interval(stats.lost, stats.sent)
    assert low <= p <= high
    assert stats.loss_rate == pytest.approx(p, rel=0.05)


def test_only_sent_slots_count_and_loss_draws_do_not_depend_on_the_traffic():
    config = ChannelConfig(loss=BernoulliLoss(0.2))
    every = PacketChannel(config, seed=1).sample_trace(_all_sent(5000))
    mask = np.random.default_rng(0).random(5000) < 0.4
    some = PacketChannel(config, seed=1).sample_trace(mask)
    assert np.all(some.outcome[~mask] == NOT_SENT)
    assert np.array_equal(some.outcome[mask], every.outcome[mask])
    assert some.stats().sent == mask.sum()


def test_gilbert_elliott_from_mean_inverts_the_formulas():
    ge = GilbertElliottLoss.from_mean(0.05, 4.0)
    assert ge.p_bg == pytest.approx(0.25)
    assert ge.p_gb == pytest.approx(0.25 * 0.05 / 0.95)
    assert ge.mean_loss_rate == pytest.approx(0.05)
    assert ge.mean_burst_length == pytest.approx(4.0)
    partial = GilbertElliottLoss.from_mean(0.1, 2.0, loss_bad=0.8)
    assert partial.mean_loss_rate == pytest.approx(0.1)
    assert partial.mean_burst_length == pytest.approx(2.0)


@pytest.mark.parametrize(
    "loss",
    [GilbertElliottLoss.from_mean(0.05, 4.0), GilbertElliottLoss(0.3, 0.6, 0.1, 0.7)],
    ids=["gilbert", "elliott"],
)
def test_gilbert_elliott_measured_mean_loss_and_burst_length_match(loss):
    trace = PacketChannel(ChannelConfig(loss=loss), seed=11).sample_trace(_all_sent(2_000_000))
    lost = trace.outcome == LOST
    assert lost.mean() == pytest.approx(loss.mean_loss_rate, rel=0.05)
    assert loss_runs(lost).mean() == pytest.approx(loss.mean_burst_length, rel=0.05)


def test_gilbert_elliott_losses_are_bursty_where_bernoulli_ones_are_not():
    n = 500_000
    ge = PacketChannel(ChannelConfig(loss=GilbertElliottLoss.from_mean(0.05, 8.0)), seed=2)
    iid = PacketChannel(ChannelConfig(loss=BernoulliLoss(0.05)), seed=2)
    ge_runs = loss_runs(ge.sample_trace(_all_sent(n)).outcome == LOST)
    iid_runs = loss_runs(iid.sample_trace(_all_sent(n)).outcome == LOST)
    assert iid_runs.mean() == pytest.approx(1 / 0.95, rel=0.05)
    assert ge_runs.mean() > 6.0


def test_latency_and_jitter_bounds_are_respected_and_the_pmf_is_followed():
    pmf = geometric_jitter(0.5, 3)
    config = ChannelConfig(loss=BernoulliLoss(0.0), latency_slots=2, jitter_pmf=pmf)
    trace = PacketChannel(config, seed=5).sample_trace(_all_sent(100_000))
    delay = trace.delay_slots
    assert delay.min() == 2 and delay.max() == 5
    measured = np.bincount(delay - 2, minlength=4) / delay.size
    assert measured == pytest.approx(pmf, abs=0.01)
    arrived = trace.arrival_slot >= 0
    slots = np.arange(delay.size)
    assert np.array_equal(trace.arrival_slot[arrived], slots[arrived] + delay[arrived])


def test_delay_bound_turns_late_packets_into_delay_violations():
    config = ChannelConfig(
        loss=BernoulliLoss(0.1), latency_slots=1, jitter_pmf=uniform_jitter(4), delay_bound_slots=3
    )
    assert config.delay_violation_probability == pytest.approx(2 / 5)
    trace = PacketChannel(config, seed=8).sample_trace(_all_sent(100_000))
    assert np.all((trace.outcome == LATE) == ((trace.delay_slots > 3) & (trace.outcome != LOST)))
    assert np.all(trace.arrival_slot[trace.outcome == LATE] == -1)
    stats = trace.stats()
    low, high = binomial_interval(stats.late, stats.sent - stats.lost)
    assert low <= 0.4 <= high
    assert stats.delivery_rate == pytest.approx(
        (1 - stats.loss_rate) * (1 - stats.delay_violation_rate)
    )


def _naive_stale(arrival: np.ndarray) -> np.ndarray:
    """A packet is stale when a packet sent later arrived in a strictly earlier slot."""
    stale = np.zeros(arrival.size, dtype=bool)
    for s in np.flatnonzero(arrival >= 0):
        later = np.flatnonzero(arrival >= 0)
        later = later[later > s]
        stale[s] = np.any(arrival[later] < arrival[s])
    return stale


@pytest.mark.parametrize("drop_stale", [True, False])
def test_reordered_packets_are_marked_stale(drop_stale):
    config = ChannelConfig(
        loss=BernoulliLoss(0.1),
        latency_slots=1,
        jitter_pmf=uniform_jitter(3),
        drop_stale=drop_stale,
    )
    mask = np.random.default_rng(4).random(3000) < 0.7
    trace = PacketChannel(config, seed=9).sample_trace(mask)
    on_time = np.where(trace.outcome != LOST, np.arange(mask.size) + trace.delay_slots, -1)
    on_time[~mask] = -1
    expected = _naive_stale(on_time)
    assert expected.sum() > 50
    assert np.array_equal(trace.outcome == STALE, expected)
    assert np.all((trace.arrival_slot[expected] == -1) == drop_stale)


@pytest.mark.parametrize("drop_stale", [True, False])
def test_slot_by_slot_interface_matches_the_vectorised_trace(drop_stale):
    config = ChannelConfig(
        loss=GilbertElliottLoss.from_mean(0.1, 3.0),
        latency_slots=1,
        jitter_pmf=uniform_jitter(3),
        delay_bound_slots=3,
        drop_stale=drop_stale,
    )
    mask = np.random.default_rng(1).random(9000) < 0.6  # spans more than two draw blocks
    trace = PacketChannel(config, seed=21).sample_trace(mask)
    channel = PacketChannel(config, seed=21)
    arrival = np.full(mask.size, -1)
    for slot in range(mask.size + config.max_delay_slots + 1):
        if slot < mask.size and mask[slot]:
            channel.transmit(slot, ("cmd", slot))
        for payload, sent in channel.deliver(slot):
            assert payload == ("cmd", sent)
            arrival[sent] = slot
    assert np.array_equal(arrival, trace.arrival_slot)
    assert channel.stats == trace.stats()


def test_traces_are_deterministic_from_the_seed():
    config = ChannelConfig(loss=GilbertElliottLoss.from_mean(0.2, 2.0), jitter_pmf=(0.5, 0.5))
    a = PacketChannel(config, seed=7).sample_trace(_all_sent(10_000))
    b = PacketChannel(config, seed=7).sample_trace(_all_sent(10_000))
    c = PacketChannel(config, seed=8).sample_trace(_all_sent(10_000))
    assert np.array_equal(a.outcome, b.outcome) and np.array_equal(a.delay_slots, b.delay_slots)
    assert not np.array_equal(a.outcome, c.outcome)


def test_a_2d_mask_is_consecutive_sessions_on_one_channel():
    config = ChannelConfig(loss=GilbertElliottLoss.from_mean(0.2, 5.0))
    rows = PacketChannel(config, seed=3).sample_trace(np.ones((4, 1000), dtype=bool))
    flat = PacketChannel(config, seed=3).sample_trace(_all_sent(4000))
    assert rows.outcome.shape == (4, 1000)
    assert np.array_equal(rows.outcome.reshape(-1), flat.outcome)
    assert rows.arrival_slot[2, 10] in (-1, 10)


def test_no_loss_and_total_loss_edge_cases():
    perfect = PacketChannel(ChannelConfig(loss=BernoulliLoss(0.0)), seed=0)
    assert np.all(perfect.sample_trace(_all_sent(10_000)).outcome == DELIVERED)
    dead = PacketChannel(ChannelConfig(loss=BernoulliLoss(1.0)), seed=0)
    trace = dead.sample_trace(_all_sent(10_000))
    assert np.all(trace.outcome == LOST) and dead.stats.loss_rate == 1.0
    never_bad = PacketChannel(ChannelConfig(loss=GilbertElliottLoss(0.0, 0.5)), seed=0)
    assert not np.any(never_bad.sample_trace(_all_sent(10_000)).outcome == LOST)
    always_bad = PacketChannel(ChannelConfig(loss=GilbertElliottLoss(0.5, 0.0)), seed=0)
    assert np.all(always_bad.sample_trace(_all_sent(10_000)).outcome == LOST)
    assert GilbertElliottLoss(0.5, 0.0).mean_burst_length == math.inf


def test_a_bound_below_the_latency_loses_everything_decoded():
    config = ChannelConfig(loss=BernoulliLoss(0.0), latency_slots=3, delay_bound_slots=2)
    assert config.delay_violation_probability == 1.0
    stats = PacketChannel(config, seed=0).sample_trace(_all_sent(100)).stats()
    assert stats.late == 100 and stats.delay_violation_rate == 1.0


@pytest.mark.parametrize(
    ("build", "words"),
    [
        (lambda: BernoulliLoss(1.5), "BernoulliLoss.p"),
        (lambda: BernoulliLoss(float("nan")), "BernoulliLoss.p"),
        (lambda: GilbertElliottLoss(-0.1, 0.5), "p_gb"),
        (lambda: GilbertElliottLoss(0.1, 0.5, loss_bad=2.0), "loss_bad"),
        (lambda: GilbertElliottLoss(0.0, 0.0), "cannot both be 0"),
        (lambda: GilbertElliottLoss.from_mean(0.05, 0.5), "mean_burst_length"),
        (lambda: GilbertElliottLoss.from_mean(0.9, 4.0, loss_bad=0.8), "mean_loss_rate"),
        (lambda: GilbertElliottLoss.from_mean(0.05, 10.0, loss_bad=0.5), "unreachable"),
        (lambda: ChannelConfig(latency_slots=-1), "latency_slots"),
        (lambda: ChannelConfig(latency_slots=1.5), "latency_slots"),
        (lambda: ChannelConfig(delay_bound_slots=-2), "delay_bound_slots"),
        (lambda: ChannelConfig(jitter_pmf=(0.5, 0.6)), "jitter_pmf"),
        (lambda: ChannelConfig(jitter_pmf=(1.5, -0.5)), "jitter_pmf"),
        (lambda: ChannelConfig(loss=0.1), "BernoulliLoss or GilbertElliottLoss"),
        (lambda: uniform_jitter(-1), "max_extra_slots"),
    ],
)
def test_bad_parameters_raise_clear_errors(build, words):
    with pytest.raises(NetworkParameterError, match=words) as info:
        build()
    assert isinstance(info.value, ModeswitchError)


def test_slots_must_move_forward():
    channel = PacketChannel(ChannelConfig(loss=BernoulliLoss(0.0)), seed=0)
    channel.transmit(5, "a")
    with pytest.raises(NetworkParameterError, match="in the past"):
        channel.transmit(5, "b")
    assert channel.deliver(5) == [("a", 5)]
    with pytest.raises(NetworkParameterError, match="in the past"):
        channel.deliver(4)
    with pytest.raises(NetworkParameterError, match="bool array"):
        channel.sample_trace(np.ones(4))
