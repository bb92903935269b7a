"""How many teleoperators one cell sustains, from per-slot transmit traces."""

import numpy as np
import pytest
from scipy import stats

from modeswitch.comms import NRLinkConfig
from modeswitch.errors import ModeswitchError
from modeswitch.runtime.cell import (
    CellParameterError,
    TracePool,
    analyse_cell,
    max_operators,
    mean_based_operators,
    monte_carlo_overload,
    overload_probability,
    per_packet_bandwidth,
    poisson_binomial_overload,
    slot_capacity,
    unscheduled_fraction,
)
from modeswitch.runtime.network import binomial_interval

LENGTHS = np.random.default_rng(0).integers(150, 650, size=200)


def _switching_pool(share: float) -> TracePool:
    """Teleoperation for the first ``share`` of each task, autonomous afterwards."""
    mask = np.arange(LENGTHS.max()) < np.round(share * LENGTHS)[:, None]
    return TracePool.from_padded(mask, LENGTHS)


@pytest.mark.parametrize("total", [5e6, 20e6, 100e6])
def test_conventional_teleoperation_sustains_exactly_floor_of_w_total_over_w1(total):
    link = NRLinkConfig()
    analysis = analyse_cell(
        TracePool.conventional(LENGTHS), total_bandwidth_hz=total, monte_carlo_windows=50
    )
    expected = int(np.floor(total / link.required_bandwidth()))
    assert analysis.capacity == expected == int(link.users_supported(total))
    conventional = analysis.conventional
    assert conventional.mean_duty == 1.0
    assert conventional.max_operators == conventional.mean_based_operators == expected
    assert conventional.monte_carlo_max_operators == expected
    assert analysis.switching.max_operators == expected  # all-True "switching" traces too


def test_half_duty_sustains_more_operators_but_fewer_than_the_mean_suggests():
    analysis = analyse_cell(_switching_pool(0.5), total_bandwidth_hz=20e6)
    c = analysis.capacity
    switching = analysis.switching
    assert switching.mean_duty == pytest.approx(0.5, abs=0.01)
    assert analysis.conventional.max_operators == c
    assert c < switching.max_operators < switching.mean_based_operators
    assert switching.mean_based_operators == pytest.approx(2 * c, abs=2)
    assert switching.overload_at_max <= 1e-5
    assert overload_probability(switching.max_operators + 1, c, switching.mean_duty) > 1e-5
    assert switching.overload_at_mean_based > 0.1
    assert analysis.gain == switching.max_operators / c


def test_max_operators_is_the_boundary_of_the_target():
    for capacity, duty, target in [(61, 0.5, 1e-5), (10, 0.2, 1e-3), (200, 0.35, 1e-7)]:
        n = max_operators(capacity, duty, target)
        assert stats.binom.sf(capacity, n, duty) <= target < stats.binom.sf(capacity, n + 1, duty)
    assert max_operators(40, 1.0) == 40
    assert mean_based_operators(40, 0.5) == 80


def test_monte_carlo_agrees_with_the_exact_binomial_tail_for_iid_bernoulli_traces():
    rng = np.random.default_rng(1)
    pool = TracePool.from_padded(rng.random((400, 300)) < 0.3)
    capacity = 20
    curve = monte_carlo_overload(pool, capacity, 90, windows=40_000, window_slots=1, seed=2)
    exact = overload_probability(curve.n_operators, capacity, pool.mean_duty)
    checked = 0
    for n in range(1, 91):
        successes = round(curve.overload_probability[n - 1] * curve.slot_samples)
        low, high = binomial_interval(successes, curve.slot_samples)
        assert low <= exact[n - 1] <= high, n
        checked += exact[n - 1] > 1e-3
    assert checked > 30
    for n in (60, 75, 90):
        assert curve.unscheduled_fraction[n - 1] == pytest.approx(
            unscheduled_fraction(n, capacity, pool.mean_duty), rel=0.1
        )


def test_fixed_assignment_follows_the_poisson_binomial_of_the_traces_duties():
    duties = np.linspace(0.1, 0.9, 60)
    rng = np.random.default_rng(4)
    pool = TracePool.from_padded(rng.random((60, 2000)) < duties[:, None])
    capacity = 25
    curve = monte_carlo_overload(
        pool, capacity, 60, windows=30_000, window_slots=1, assignment="fixed", seed=3
    )
    exact = poisson_binomial_overload(pool.duty, capacity)
    for n in range(30, 61, 5):
        successes = round(curve.overload_probability[n - 1] * curve.slot_samples)
        low, high = binomial_interval(successes, curve.slot_samples)
        assert low <= exact[n - 1] <= high, n
    assert exact[-1] > 0.05


def test_poisson_binomial_with_equal_duties_is_the_binomial_tail():
    tails = poisson_binomial_overload(np.full(150, 0.4), 40)
    assert tails == pytest.approx(stats.binom.sf(40, np.arange(1, 151), 0.4), rel=1e-9, abs=1e-300)
    assert tails[:40].max() == 0.0


def test_windows_of_consecutive_slots_give_the_same_marginal():
    pool = _switching_pool(0.5)
    curve = monte_carlo_overload(pool, 30, 80, windows=3000, window_slots=32, seed=5)
    exact = overload_probability(curve.n_operators, 30, pool.mean_duty)
    assert curve.overload_probability[59] == pytest.approx(exact[59], abs=0.03)
    assert curve.overload_probability[79] == pytest.approx(exact[79], abs=0.03)
    assert curve.max_operators(0.05) == pytest.approx(int(np.flatnonzero(exact > 0.05)[0]), abs=3)


def test_traces_of_varying_length_and_their_duties():
    pool = TracePool.from_traces([np.array([True, False]), np.array([True, True, True, False])])
    assert pool.lengths.tolist() == [2, 4]
    assert pool.duty == pytest.approx([0.5, 0.75])
    assert pool.mean_duty == pytest.approx(0.625)
    assert TracePool.conventional([3, 5]).duty == pytest.approx([1.0, 1.0])


def test_per_packet_bandwidth_and_capacity():
    link = NRLinkConfig()
    assert per_packet_bandwidth() == pytest.approx(float(link.required_bandwidth()))
    assert slot_capacity(10.0, 2.5) == 4
    assert slot_capacity(9.99, 2.5) == 3


@pytest.mark.parametrize(
    ("build", "words"),
    [
        (lambda: TracePool(np.ones((2, 3)), np.array([3, 3])), "bool"),
        (lambda: TracePool(np.ones((2, 3), dtype=bool), np.array([3])), "lengths"),
        (lambda: TracePool(np.ones((2, 3), dtype=bool), np.array([2, 3])), "after each trace"),
        (lambda: TracePool.from_traces([]), "non-empty"),
        (lambda: slot_capacity(-1.0, 2.0), "total_bandwidth_hz"),
        (lambda: max_operators(10, 0.5, target=0.0), "target"),
        (lambda: max_operators(10, 0.0), "duty is 0"),
        (lambda: overload_probability(5, -1, 0.5), "capacity"),
        (lambda: overload_probability(5, 2, 1.5), "duty"),
        (
            lambda: monte_carlo_overload(_switching_pool(0.5), 5, 500, assignment="fixed"),
            "trace per operator",
        ),
        (lambda: analyse_cell(_switching_pool(0.5), target=2.0), "target"),
    ],
)
def test_bad_inputs_raise_clear_errors(build, words):
    with pytest.raises(CellParameterError, match=words) as info:
        build()
    assert isinstance(info.value, ModeswitchError)
