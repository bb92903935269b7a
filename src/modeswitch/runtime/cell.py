"""How many teleoperators one cell's bandwidth sustains, with and without mode switching.

Every packet needs W_1 = ``NRLinkConfig.required_bandwidth()`` (b bits in one mini-slot at
eps_d), so a cell of W_total serves C = floor(W_total / W_1) packets per slot. N operators share
it; an operator transmits in a slot when its per-slot transmit indicator is True (teleoperation
mode; always during a conventional task). Operators run tasks back to back, each repeating its
task's trace with an independent uniformly random phase (they start asynchronously). A slot is
*overloaded* when more than C operators transmit in it; the cell sustains the largest N whose
overload probability stays <= the target (1e-5: the paper's reliability 1 - 1e-5).

Exact answers: at one slot, operator i transmits with probability d_i, the duty (fraction of
True slots) of its trace, independently of the others, so the number transmitting is
Poisson-binomial(d_1..d_N); when each operator draws its trace uniformly from a pool it is
Binomial(N, mean duty). ``monte_carlo_overload`` samples the same thing from the traces
themselves (random traces and phases, windows of consecutive slots) and cross-checks the closed
forms; the mean-based estimate floor(C / mean duty) ignores the tail and overloads about half the
slots. See docs/runtime.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats

from modeswitch.comms import NRLinkConfig
from modeswitch.errors import ModeswitchError

DEFAULT_TARGET = 1e-5
Assignment = Literal["random", "fixed"]


class CellParameterError(ModeswitchError, ValueError):
    """A cell-analysis parameter or trace outside its domain (a ``ValueError`` too)."""


@dataclass(frozen=True)
class TracePool:
    """Per-slot transmit indicators of task traces: ``indicators`` (traces, max_len) bool padded
    with False, ``lengths`` (traces,) the slots of each task."""

    indicators: np.ndarray
    lengths: np.ndarray

    def __post_init__(self) -> None:
        mask, lengths = np.asarray(self.indicators), np.asarray(self.lengths)
        if mask.dtype != bool or mask.ndim != 2 or mask.shape[0] == 0:
            raise CellParameterError(
                f"indicators must be a non-empty 2-D bool array (traces, slots), got dtype "
                f"{mask.dtype} with shape {mask.shape}"
            )
        if lengths.shape != (mask.shape[0],) or not np.issubdtype(lengths.dtype, np.integer):
            raise CellParameterError(
                f"lengths must be {mask.shape[0]} integers, got {lengths.dtype} {lengths.shape}"
            )
        if np.any(lengths < 1) or np.any(lengths > mask.shape[1]):
            raise CellParameterError(f"every length must lie in 1..{mask.shape[1]}")
        if np.any(mask & (np.arange(mask.shape[1]) >= lengths[:, None])):
            raise CellParameterError("indicators must be False after each trace's length")

    @classmethod
    def from_traces(cls, traces: Sequence[ArrayLike]) -> TracePool:
        """From 1-D bool arrays of any lengths, one per task."""
        arrays = [np.asarray(t) for t in traces]
        if not arrays or any(a.ndim != 1 or a.dtype != bool or a.size == 0 for a in arrays):
            raise CellParameterError("traces must be a non-empty list of non-empty 1-D bool arrays")
        lengths = np.array([a.size for a in arrays], dtype=np.int64)
        mask = np.zeros((len(arrays), int(lengths.max())), dtype=bool)
        for i, a in enumerate(arrays):
            mask[i, : a.size] = a
        return cls(mask, lengths)

    @classmethod
    def from_padded(cls, mask: ArrayLike, lengths: ArrayLike | None = None) -> TracePool:
        """From (traces, slots) with per-trace lengths (default: every trace fills the row)."""
        mask = np.asarray(mask)
        if lengths is None:
            lengths = np.full(mask.shape[0] if mask.ndim == 2 else 0, mask.shape[-1])
        lengths = np.asarray(lengths, dtype=np.int64)
        if mask.ndim == 2 and lengths.shape == (mask.shape[0],):
            mask = mask & (np.arange(mask.shape[1]) < lengths[:, None])
        return cls(mask, lengths)

    @classmethod
    def conventional(cls, lengths: ArrayLike) -> TracePool:
        """Conventional teleoperation: a packet in every slot of every task."""
        lengths = np.asarray(lengths, dtype=np.int64).reshape(-1)
        width = int(lengths.max()) if lengths.size else 0
        return cls(np.arange(width) < lengths[:, None], lengths)

    def __len__(self) -> int:
        return int(self.lengths.size)

    @property
    def duty(self) -> np.ndarray:
        """Fraction of each trace's slots with a packet, (traces,)."""
        return self.indicators.sum(axis=1) / self.lengths

    @property
    def mean_duty(self) -> float:
        """Mean duty over traces: the per-slot transmit probability of an operator repeating a
        uniformly drawn trace."""
        return float(self.duty.mean())


def per_packet_bandwidth(link: NRLinkConfig | None = None) -> float:
    """W_1: the bandwidth one b-bit packet needs in one mini-slot at eps_d (Hz)."""
    link = link or NRLinkConfig()
    return float(link.required_bandwidth())


def slot_capacity(total_bandwidth_hz: float, per_packet_bandwidth_hz: float) -> int:
    """C = floor(W_total / W_1), packets one slot can carry."""
    for name, value in (
        ("total_bandwidth_hz", total_bandwidth_hz),
        ("per_packet_bandwidth_hz", per_packet_bandwidth_hz),
    ):
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise CellParameterError(f"{name} must be a finite number > 0, got {value!r}")
    # The relative slack absorbs the last-digit error of a W_1 that divides W_total.
    return math.floor(total_bandwidth_hz / per_packet_bandwidth_hz * (1.0 + 1e-9))


def _check_capacity(capacity: int) -> int:
    if isinstance(capacity, bool) or not isinstance(capacity, int | np.integer) or capacity < 0:
        raise CellParameterError(f"capacity must be an integer >= 0, got {capacity!r}")
    return int(capacity)


def _check_duty(duty: float) -> float:
    if not 0.0 <= duty <= 1.0:
        raise CellParameterError(f"duty must lie in [0, 1], got {duty!r}")
    return float(duty)


def overload_probability(n_operators: ArrayLike, capacity: int, duty: float) -> np.ndarray:
    """P(Binomial(N, duty) > C): the share of slots in which more than C of N operators, each
    transmitting with probability ``duty``, send a packet (vectorised over N)."""
    n = np.asarray(n_operators, dtype=np.int64)
    if np.any(n < 0):
        raise CellParameterError("n_operators must be >= 0")
    return stats.binom.sf(_check_capacity(capacity), n, _check_duty(duty))


def poisson_binomial_overload(duties: ArrayLike, capacity: int) -> np.ndarray:
    """P(K_n > C) for n = 1..len(duties), K_n = number transmitting among the first n operators
    with duties d_1..d_n (exact dynamic programme over counts 0..C and 'more than C')."""
    d = np.asarray(duties, dtype=float).reshape(-1)
    if np.any(~((d >= 0) & (d <= 1))):
        raise CellParameterError("duties must lie in [0, 1]")
    c = _check_capacity(capacity)
    pmf = np.zeros(c + 2)
    pmf[0] = 1.0
    tails = np.empty(d.size)
    for i, p in enumerate(d):
        overflow = pmf[c] * p
        pmf[1 : c + 1] = pmf[1 : c + 1] * (1.0 - p) + pmf[:c] * p
        pmf[0] *= 1.0 - p
        pmf[c + 1] += overflow
        tails[i] = pmf[c + 1]
    return tails


def unscheduled_fraction(n_operators: int, capacity: int, duty: float) -> float:
    """E[(K - C)+] / E[K] for K ~ Binomial(N, duty): the share of packets that find no room."""
    c = _check_capacity(capacity)
    p = _check_duty(duty)
    if n_operators <= c or p == 0.0:
        return 0.0
    k = np.arange(c + 1, n_operators + 1)
    excess = float(np.sum((k - c) * stats.binom.pmf(k, n_operators, p)))
    return excess / (n_operators * p)


def max_operators(capacity: int, duty: float, target: float = DEFAULT_TARGET) -> int:
    """Largest N with P(Binomial(N, duty) > C) <= target (N = C when duty = 1)."""
    c = _check_capacity(capacity)
    p = _check_duty(duty)
    if not 0.0 < target < 1.0:
        raise CellParameterError(f"target must lie strictly between 0 and 1, got {target!r}")
    if p == 0.0:
        raise CellParameterError("duty is 0: operators that never transmit need no bandwidth")
    low, high = c, max(2 * c, c + 1)  # P = 0 for N <= C, so N = C always meets the target
    while overload_probability(high, c, p) <= target:
        low, high = high, 2 * high
    while high - low > 1:
        mid = (low + high) // 2
        if overload_probability(mid, c, p) <= target:
            low = mid
        else:
            high = mid
    return low


def mean_based_operators(capacity: int, duty: float) -> int:
    """floor(C / duty): enough bandwidth on average, blind to the tail."""
    p = _check_duty(duty)
    if p == 0.0:
        raise CellParameterError("duty is 0: operators that never transmit need no bandwidth")
    return math.floor(_check_capacity(capacity) / p * (1.0 + 1e-12))


@dataclass(frozen=True)
class OverloadCurve:
    """Monte Carlo overload against the number of operators n = 1..len.

    overload_probability[n-1]: share of sampled slots with more than C of n operators sending;
    unscheduled_fraction[n-1]: share of their packets beyond C; ``slot_samples`` slots were
    sampled per n, in ``windows`` independent windows of consecutive slots.
    """

    capacity: int
    overload_probability: np.ndarray
    unscheduled_fraction: np.ndarray
    slot_samples: int
    windows: int

    @property
    def n_operators(self) -> np.ndarray:
        return np.arange(1, self.overload_probability.size + 1)

    def max_operators(self, target: float = DEFAULT_TARGET) -> int:
        """Largest n such that every n' <= n has measured overload <= target."""
        above = np.flatnonzero(self.overload_probability > target)
        return int(above[0]) if above.size else int(self.overload_probability.size)

    @property
    def resolution(self) -> float:
        """The smallest overload probability the sample can tell from 0 (rule of three on the
        independent windows): below it a 0 means 'not seen', not 'impossible'."""
        return 3.0 / self.windows


def monte_carlo_overload(
    pool: TracePool,
    capacity: int,
    max_operators: int,
    *,
    windows: int = 2000,
    window_slots: int = 64,
    assignment: Assignment = "random",
    seed: int = 0,
    batch: int = 64,
) -> OverloadCurve:
    """Sample the number of transmitting operators from the traces themselves.

    Each window gives every one of ``max_operators`` operators a trace (uniform from the pool
    with ``assignment="random"``; trace i for operator i with ``"fixed"``, which needs as many
    traces) and a uniform phase, repeats the trace back to back and reads ``window_slots``
    consecutive slots; the count for n operators is the sum over the first n.
    """
    c = _check_capacity(capacity)
    if max_operators < 1 or windows < 1 or window_slots < 1 or batch < 1:
        raise CellParameterError("max_operators, windows, window_slots and batch must be >= 1")
    if assignment == "fixed" and len(pool) < max_operators:
        raise CellParameterError(
            f"assignment='fixed' needs a trace per operator: {len(pool)} traces for "
            f"{max_operators} operators"
        )
    if assignment not in ("random", "fixed"):
        raise CellParameterError(f"assignment must be 'random' or 'fixed', got {assignment!r}")
    rng = np.random.default_rng(seed)
    over = np.zeros(max_operators, dtype=np.int64)
    excess = np.zeros(max_operators, dtype=np.int64)
    sent = np.zeros(max_operators, dtype=np.int64)
    for start in range(0, windows, batch):
        counts = _window_counts(
            pool, max_operators, min(batch, windows - start), window_slots, assignment, rng
        )
        over += np.sum(counts > c, axis=(0, 2))
        excess += np.sum(np.maximum(counts - c, 0), axis=(0, 2))
        sent += np.sum(counts, axis=(0, 2))
    samples = windows * window_slots
    return OverloadCurve(
        c,
        over / samples,
        np.divide(excess, sent, out=np.zeros(max_operators), where=sent > 0),
        samples,
        windows,
    )


def _window_counts(
    pool: TracePool, n: int, b: int, w: int, assignment: Assignment, rng: np.random.Generator
) -> np.ndarray:
    """(b, n, w) cumulative counts: operators 1..n transmitting in each slot of each window."""
    if assignment == "random":
        trace = rng.integers(0, len(pool), size=(b, n))
    else:
        trace = np.broadcast_to(np.arange(n), (b, n))
    length = pool.lengths[trace]
    phase = np.floor(rng.random((b, n)) * length).astype(np.int64)
    slot = (phase[..., None] + np.arange(w)) % length[..., None]
    sending = pool.indicators[trace[..., None], slot]
    return np.cumsum(sending, axis=1, dtype=np.int32)


@dataclass(frozen=True)
class SystemCapacity:
    """One system's answer: mean duty, the exact largest N at the target, the mean-based N and
    its overload, and the Monte Carlo estimate (None when not run)."""

    mean_duty: float
    max_operators: int
    mean_based_operators: int
    overload_at_mean_based: float
    overload_at_max: float
    monte_carlo_max_operators: int | None
    monte_carlo_resolution: float | None


@dataclass(frozen=True)
class CellAnalysis:
    total_bandwidth_hz: float
    per_packet_bandwidth_hz: float
    capacity: int
    target: float
    conventional: SystemCapacity
    switching: SystemCapacity

    @property
    def gain(self) -> float:
        """Operators sustained with switching over without."""
        return self.switching.max_operators / max(self.conventional.max_operators, 1)

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "gain": self.gain}


def system_capacity(
    pool: TracePool,
    capacity: int,
    target: float = DEFAULT_TARGET,
    monte_carlo_windows: int = 0,
    seed: int = 0,
) -> SystemCapacity:
    duty = pool.mean_duty
    exact = max_operators(capacity, duty, target)
    mean_based = mean_based_operators(capacity, duty)
    mc_max, resolution = None, None
    if monte_carlo_windows > 0:
        curve = monte_carlo_overload(
            pool, capacity, max(mean_based, exact) + 1, windows=monte_carlo_windows, seed=seed
        )
        mc_max, resolution = curve.max_operators(target), curve.resolution
    return SystemCapacity(
        duty,
        exact,
        mean_based,
        float(overload_probability(mean_based, capacity, duty)),
        float(overload_probability(exact, capacity, duty)),
        mc_max,
        resolution,
    )


def analyse_cell(
    switching: TracePool,
    conventional: TracePool | None = None,
    *,
    total_bandwidth_hz: float = 20e6,
    link: NRLinkConfig | None = None,
    target: float = DEFAULT_TARGET,
    monte_carlo_windows: int = 0,
    seed: int = 0,
) -> CellAnalysis:
    """Operators one cell sustains at overload <= target, conventional against switching.

    ``conventional`` defaults to the switching traces' tasks with a packet in every slot.
    ``monte_carlo_windows`` > 0 adds the sampled estimate (resolution about 3 / windows).
    """
    if not 0.0 < target < 1.0:
        raise CellParameterError(f"target must lie strictly between 0 and 1, got {target!r}")
    w1 = per_packet_bandwidth(link)
    c = slot_capacity(total_bandwidth_hz, w1)
    conventional = conventional or TracePool.conventional(switching.lengths)
    return CellAnalysis(
        total_bandwidth_hz,
        w1,
        c,
        target,
        system_capacity(conventional, c, target, monte_carlo_windows, seed),
        system_capacity(switching, c, target, monte_carlo_windows, seed + 1),
    )
