"""A per-slot packet channel: loss (independent or Gilbert-Elliott), latency, jitter, delay bound.

Time runs in whole slots. Every slot the channel draws, whether or not a packet is sent, a loss
indicator and an extra (jitter) delay, so that the channel state (in particular the
Gilbert-Elliott good/bad state) evolves with time, not with the traffic. A packet sent in slot t
is then

* lost (decoding error, eps_d) when the slot's loss indicator is set;
* late (queuing-delay violation, eps_q) when its delay latency + jitter exceeds the delay bound
  D_max: the receiver's play-out deadline has passed, so it counts as lost;
* stale when a packet sent *after* it was already delivered in an earlier slot (reordering by
  jitter): the newer command supersedes it, so by default it is dropped (``drop_stale``);
* delivered in slot t + latency + jitter otherwise.

The draws come in blocks of ``BLOCK_SLOTS`` slots from one seeded ``numpy.random.Generator``, and
both interfaces read the same per-slot draws: ``transmit``/``deliver`` (one slot at a time, for a
live pipeline) and ``sample_trace`` (a whole mask of sends at once, for batch sessions) give
identical outcomes on channels built with the same seed. See docs/runtime.md.
"""

from __future__ import annotations

import functools
import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from modeswitch.comms import NRLinkParameters
from modeswitch.errors import ModeswitchError
from modeswitch.stats import binomial_interval  # noqa: F401  (re-exported)

BLOCK_SLOTS = 4096

NOT_SENT = 0
DELIVERED = 1
LOST = 2
LATE = 3
STALE = 4
OUTCOME_NAMES = ("not_sent", "delivered", "lost", "late", "stale")


class NetworkParameterError(ModeswitchError, ValueError):
    """A network parameter outside its domain (a ``ValueError`` too)."""


def _probability(name: str, value: float) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise NetworkParameterError(f"{name} must be a number in [0, 1], got {value!r}") from None
    if not 0.0 <= number <= 1.0:  # also rejects NaN
        raise NetworkParameterError(f"{name} must be a probability in [0, 1], got {value!r}")
    return number


def _slots(name: str, value: int | None, *, allow_none: bool = False) -> int | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise NetworkParameterError(f"{name} must be a whole number of slots >= 0, got {value!r}")
    return int(value)


@functools.lru_cache(maxsize=64)
def default_loss_probability(link: NRLinkParameters | None = None) -> float:
    """The finite-blocklength decoding error of one b-bit packet on a link dimensioned for eps_d.

    The link gets exactly the bandwidth it needs, W_1 = ``link.required_bandwidth()`` (the same
    per-packet bandwidth the cell analysis divides the cell by), and the loss is the decoding
    error probability of b bits in one mini-slot over W_1: eps_d = 1e-5 with the paper's
    defaults. (At the link's configured 1.44 MHz the 256-bit packet has a large margin, 989
    bits per mini-slot, and the decoding error underflows to 0.0; see docs/runtime.md.)
    """
    link = link or NRLinkParameters()
    bandwidth = float(link.required_bandwidth())
    if not math.isfinite(bandwidth):
        raise NetworkParameterError(
            "the link cannot carry its bits_per_slot in one mini-slot at any bandwidth; "
            "raise tx_power_dbm or lower bits_per_slot"
        )
    return float(link.packet_error_probability(bandwidth_hz=bandwidth))


@dataclass(frozen=True)
class BernoulliLoss:
    """Independent loss: each slot's packet is lost with probability ``p``."""

    p: float

    def __post_init__(self) -> None:
        _probability("BernoulliLoss.p", self.p)

    @property
    def mean_loss_rate(self) -> float:
        return float(self.p)

    def sample(self, rng: np.random.Generator, n_slots: int, state: int) -> tuple[np.ndarray, int]:
        return rng.random(n_slots) < self.p, state

    def initial_state(self, rng: np.random.Generator) -> int:
        return 0


@dataclass(frozen=True)
class GilbertElliottLoss:
    """Bursty loss: a two-state Markov chain, good (G) and bad (B), advancing once per slot.

    p_gb = P(G -> B), p_bg = P(B -> G); a packet is lost with probability ``loss_good`` in G and
    ``loss_bad`` in B. With pi_B = p_gb / (p_gb + p_bg) the stationary share of bad slots:

        mean loss rate     = (1 - pi_B) loss_good + pi_B loss_bad
        mean burst length  = P(loss) / P(loss in t, no loss in t+1)   (mean run of losses)
                           = 1 / (1 - loss_bad (1 - p_bg))           when loss_good = 0
                           = 1 / p_bg                                 for the classic Gilbert
                                                                     model (0 in G, 1 in B)
    ``from_mean`` inverts these for loss_good = 0. The chain starts in its stationary law.
    """

    p_gb: float
    p_bg: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self) -> None:
        for name in ("p_gb", "p_bg", "loss_good", "loss_bad"):
            _probability(f"GilbertElliottLoss.{name}", getattr(self, name))
        if self.p_gb + self.p_bg == 0.0:
            raise NetworkParameterError(
                "GilbertElliottLoss: p_gb and p_bg cannot both be 0 (the chain never moves and "
                "has no single stationary law)"
            )

    @classmethod
    def from_mean(
        cls, mean_loss_rate: float, mean_burst_length: float, loss_bad: float = 1.0
    ) -> GilbertElliottLoss:
        """The chain with no loss in G, ``loss_bad`` in B, and the given mean loss and burst.

        pi_B = mean / loss_bad; p_bg = 1 - (1 - 1/L) / loss_bad; p_gb = p_bg pi_B / (1 - pi_B).
        Needs mean < loss_bad and 1 <= L <= 1 / (1 - loss_bad).
        """
        mean = _probability("mean_loss_rate", mean_loss_rate)
        h = _probability("loss_bad", loss_bad)
        burst = float(mean_burst_length)
        if not math.isfinite(burst) or burst < 1.0:
            raise NetworkParameterError(
                f"mean_burst_length must be a finite number of slots >= 1, "
                f"got {mean_burst_length!r}"
            )
        if not 0.0 < mean < h:
            raise NetworkParameterError(
                f"mean_loss_rate must lie strictly between 0 and loss_bad={h}, got {mean!r}"
            )
        p_bg = 1.0 - (1.0 - 1.0 / burst) / h
        if p_bg <= 0.0:
            raise NetworkParameterError(
                f"mean_burst_length {burst} is unreachable with loss_bad={h}: at most "
                f"1 / (1 - loss_bad) = {1.0 / (1.0 - h) if h < 1 else math.inf} slots"
            )
        pi_bad = mean / h
        return cls(p_gb=p_bg * pi_bad / (1.0 - pi_bad), p_bg=p_bg, loss_good=0.0, loss_bad=h)

    @property
    def stationary_bad(self) -> float:
        return self.p_gb / (self.p_gb + self.p_bg)

    @property
    def mean_loss_rate(self) -> float:
        pi_b = self.stationary_bad
        return (1.0 - pi_b) * self.loss_good + pi_b * self.loss_bad

    @property
    def mean_burst_length(self) -> float:
        """Mean length of a run of consecutive lost slots (inf when every slot is lost)."""
        pi = np.array([1.0 - self.stationary_bad, self.stationary_bad])
        h = np.array([self.loss_good, self.loss_bad])
        step = np.array([[1.0 - self.p_gb, self.p_gb], [self.p_bg, 1.0 - self.p_bg]])
        lost = float(pi @ h)
        lost_then_kept = float((pi * h) @ step @ (1.0 - h))
        if lost == 0.0:
            return 0.0
        return math.inf if lost_then_kept == 0.0 else lost / lost_then_kept

    def initial_state(self, rng: np.random.Generator) -> int:
        return int(rng.random() < self.stationary_bad)

    def sample(self, rng: np.random.Generator, n_slots: int, state: int) -> tuple[np.ndarray, int]:
        states = self._states(rng, n_slots, state)
        loss = np.where(states == 1, self.loss_bad, self.loss_good)
        return rng.random(n_slots) < loss, int(states[-1])

    def _states(self, rng: np.random.Generator, n_slots: int, state: int) -> np.ndarray:
        """States of the next n slots after a slot in ``state``, by alternating sojourns.

        A sojourn in a state left with probability p per slot is geometric (>= 1 slots); the
        chain has already spent one slot in ``state``, so the first segment is one shorter.
        """
        leave = np.array([self.p_gb, self.p_bg])
        if leave[state] == 0.0:
            return np.full(n_slots, state, dtype=np.int8)
        segments: list[np.ndarray] = []
        covered, current, first = 0, state, True
        while covered < n_slots:
            pairs = int(n_slots * leave.max()) // 2 + 8
            order = np.array([current, 1 - current])
            p = leave[order]
            if p[1] == 0.0:  # the next state is absorbing: one sojourn, then stay forever
                runs = np.array([rng.geometric(p[0]), n_slots + 1])
            else:
                runs = rng.geometric(np.tile(p, pairs))
            runs[0] -= first
            states = np.tile(order, runs.size // 2 + 1)[: runs.size]
            segments.append(np.repeat(states.astype(np.int8), runs))
            covered += int(runs.sum())
            # The last sojourn ended on a leave: the next batch starts a full sojourn in the
            # other state.
            current, first = int(states[-1]) ^ 1, False
        return np.concatenate(segments)[:n_slots]


LossModel = BernoulliLoss | GilbertElliottLoss


def uniform_jitter(max_extra_slots: int) -> tuple[float, ...]:
    """Jitter pmf: an extra delay of 0..max_extra_slots slots, each equally likely."""
    n = _slots("max_extra_slots", max_extra_slots)
    assert n is not None
    return tuple([1.0 / (n + 1)] * (n + 1))


def geometric_jitter(p_extra: float, max_extra_slots: int) -> tuple[float, ...]:
    """Jitter pmf: P(j) proportional to (1 - q) q^j for j = 0..max with q = ``p_extra``
    (each further slot of delay with probability q, truncated at max_extra_slots)."""
    q = _probability("p_extra", p_extra)
    n = _slots("max_extra_slots", max_extra_slots)
    assert n is not None
    weights = (1.0 - q) * q ** np.arange(n + 1) if q < 1.0 else np.ones(n + 1)
    return tuple(float(w) for w in weights / weights.sum())


@dataclass(frozen=True)
class ChannelConfig:
    """Loss model, fixed latency, jitter pmf and delay bound, all in slots.

    ``jitter_pmf[j]`` is the probability of j extra slots of delay (drawn i.i.d. per slot);
    ``delay_bound_slots`` is D_max (None: no bound); ``drop_stale`` drops a packet overtaken by a
    newer one (True) or delivers it anyway, still counted as stale (False).
    """

    loss: LossModel = field(default_factory=lambda: BernoulliLoss(default_loss_probability()))
    latency_slots: int = 0
    jitter_pmf: tuple[float, ...] = (1.0,)
    delay_bound_slots: int | None = None
    drop_stale: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.loss, BernoulliLoss | GilbertElliottLoss):
            raise NetworkParameterError(
                f"ChannelConfig.loss must be a BernoulliLoss or GilbertElliottLoss, "
                f"got {self.loss!r}"
            )
        _slots("ChannelConfig.latency_slots", self.latency_slots)
        _slots("ChannelConfig.delay_bound_slots", self.delay_bound_slots, allow_none=True)
        pmf = np.asarray(self.jitter_pmf, dtype=float)
        if pmf.ndim != 1 or pmf.size == 0 or np.any(~(pmf >= 0)) or abs(pmf.sum() - 1.0) > 1e-9:
            raise NetworkParameterError(
                f"ChannelConfig.jitter_pmf must be a non-empty sequence of probabilities of "
                f"0, 1, 2, ... extra slots summing to 1, got {self.jitter_pmf!r}"
            )
        object.__setattr__(self, "jitter_pmf", tuple(float(p) for p in pmf))

    @property
    def max_delay_slots(self) -> int:
        return self.latency_slots + len(self.jitter_pmf) - 1

    @property
    def delay_violation_probability(self) -> float:
        """eps_q: P(latency + jitter > D_max) for a packet that was decoded."""
        if self.delay_bound_slots is None:
            return 0.0
        allowed = self.delay_bound_slots - self.latency_slots
        if allowed < 0:
            return 1.0
        return float(max(0.0, 1.0 - sum(self.jitter_pmf[: allowed + 1])))


@dataclass
class ChannelStats:
    """Counts over every packet sent so far (stale ones only once their fate is known)."""

    sent: int = 0
    delivered: int = 0
    lost: int = 0
    late: int = 0
    stale: int = 0

    @property
    def loss_rate(self) -> float:
        """Measured eps_d: lost / sent."""
        return self.lost / self.sent if self.sent else 0.0

    @property
    def delay_violation_rate(self) -> float:
        """Measured eps_q: late / (sent - lost), among the packets that were decoded."""
        decoded = self.sent - self.lost
        return self.late / decoded if decoded else 0.0

    @property
    def delivery_rate(self) -> float:
        """In-time deliveries / sent = (1 - eps_q)(1 - eps_d), stale ones included."""
        return (self.sent - self.lost - self.late) / self.sent if self.sent else 0.0

    def add(self, outcomes: np.ndarray) -> None:
        counts = np.bincount(np.asarray(outcomes, dtype=np.int64).ravel(), minlength=5)
        self.sent += int(counts[DELIVERED] + counts[LOST] + counts[LATE] + counts[STALE])
        self.delivered += int(counts[DELIVERED])
        self.lost += int(counts[LOST])
        self.late += int(counts[LATE])
        self.stale += int(counts[STALE])


@dataclass(frozen=True)
class ChannelTrace:
    """Per-slot fate of a mask of sends; arrays have the mask's shape.

    ``outcome``: NOT_SENT, DELIVERED, LOST, LATE or STALE; ``arrival_slot``: the slot (in the
    row's own slot numbering) the packet reached the receiver, -1 when it did not (not sent,
    lost, late, or stale and dropped); ``delay_slots``: latency + jitter drawn for the slot.
    """

    outcome: np.ndarray
    arrival_slot: np.ndarray
    delay_slots: np.ndarray

    @property
    def delivered(self) -> np.ndarray:
        return self.arrival_slot >= 0

    def stats(self) -> ChannelStats:
        stats = ChannelStats()
        stats.add(self.outcome)
        return stats


class PacketChannel:
    """One operator-to-robot packet channel; see the module docstring and docs/runtime.md."""

    def __init__(self, config: ChannelConfig | None = None, seed: int | None = 0) -> None:
        self.config = config or ChannelConfig()
        self._rng = np.random.default_rng(seed)
        self._pmf = np.asarray(self.config.jitter_pmf)
        self._loss_state = self.config.loss.initial_state(self._rng)
        self._block_start = 0
        self._block_lost = np.zeros(0, dtype=bool)
        self._block_delay = np.zeros(0, dtype=np.int64)
        self._next_slot = 0
        self._in_flight: list[tuple[int, int, int, object]] = []
        self._sequence = 0
        self._latest_delivered = -1
        self._last_delivery_slot = -1
        self.stats = ChannelStats()

    @classmethod
    def from_link(
        cls,
        link: NRLinkParameters | None = None,
        seed: int | None = 0,
        **config: object,
    ) -> PacketChannel:
        """Independent loss at the link's decoding error (``default_loss_probability``)."""
        loss = BernoulliLoss(default_loss_probability(link))
        return cls(ChannelConfig(loss=loss, **config), seed=seed)  # type: ignore[arg-type]

    @property
    def now(self) -> int:
        """The first slot whose draws have not been consumed yet."""
        return self._next_slot

    def _draws(self, start: int, n_slots: int) -> tuple[np.ndarray, np.ndarray]:
        """Loss indicators and delays of slots start..start+n-1 (start >= the current block)."""
        lost, delay = [], []
        while n_slots > 0:
            offset = start - self._block_start
            if offset >= self._block_lost.size:
                self._next_block()
                continue
            take = min(n_slots, self._block_lost.size - offset)
            lost.append(self._block_lost[offset : offset + take])
            delay.append(self._block_delay[offset : offset + take])
            start += take
            n_slots -= take
        if not lost:
            return np.zeros(0, dtype=bool), np.zeros(0, dtype=np.int64)
        return np.concatenate(lost), np.concatenate(delay)

    def _next_block(self) -> None:
        self._block_start += self._block_lost.size
        lost, self._loss_state = self.config.loss.sample(self._rng, BLOCK_SLOTS, self._loss_state)
        jitter = (
            self._rng.choice(self._pmf.size, size=BLOCK_SLOTS, p=self._pmf)
            if self._pmf.size > 1
            else np.zeros(BLOCK_SLOTS, dtype=np.int64)
        )
        self._block_lost = lost
        self._block_delay = self.config.latency_slots + jitter.astype(np.int64)

    def _fate(self, lost: np.ndarray, delay: np.ndarray) -> np.ndarray:
        bound = self.config.delay_bound_slots
        late = np.zeros_like(lost) if bound is None else delay > bound
        return np.where(lost, LOST, np.where(late, LATE, DELIVERED)).astype(np.int8)

    # -- one slot at a time ---------------------------------------------------------------

    def transmit(self, slot: int, payload_id: object) -> None:
        """Send one packet in ``slot`` (slots strictly increasing; at most one per slot)."""
        slot = self._check_slot(slot, self._next_slot, "transmit")
        if slot < self._last_delivery_slot:
            raise NetworkParameterError(
                f"transmit: slot {slot} is before the last deliver() slot "
                f"{self._last_delivery_slot}"
            )
        lost, delay = self._draws(slot, 1)
        self._next_slot = slot + 1
        fate = int(self._fate(lost, delay)[0])
        self.stats.sent += 1
        if fate == LOST:
            self.stats.lost += 1
        elif fate == LATE:
            self.stats.late += 1
        else:
            self._sequence += 1
            arrival = slot + int(delay[0])
            heapq.heappush(self._in_flight, (arrival, slot, self._sequence, payload_id))

    def deliver(self, slot: int) -> list[tuple[object, int]]:
        """Packets reaching the receiver by ``slot``: (payload_id, sent_slot), oldest first.

        A packet older than the newest one delivered in an earlier call is stale: dropped (and
        counted) when ``drop_stale``, otherwise returned and counted.
        """
        slot = self._check_slot(slot, self._last_delivery_slot + 1, "deliver")
        self._last_delivery_slot = slot
        # Slots up to here are in the past for the sender too: its next slot cannot be earlier.
        self._next_slot = max(self._next_slot, slot)
        arrived = []
        while self._in_flight and self._in_flight[0][0] <= slot:
            arrived.append(heapq.heappop(self._in_flight))
        arrived.sort(key=lambda item: (item[0], item[1]))
        out, newest = [], self._latest_delivered
        for arrival_slot, sent_slot, _, payload in arrived:
            is_stale = sent_slot < self._latest_delivered_before(arrival_slot, arrived)
            if is_stale:
                self.stats.stale += 1
                if self.config.drop_stale:
                    continue
            else:
                self.stats.delivered += 1
            out.append((payload, sent_slot))
            newest = max(newest, sent_slot)
        self._latest_delivered = newest
        return out

    def _latest_delivered_before(self, arrival_slot: int, arrived: list) -> int:
        earlier = [s for a, s, _, _ in arrived if a < arrival_slot]
        return max([self._latest_delivered, *earlier])

    def _check_slot(self, slot: int, earliest: int, what: str) -> int:
        if isinstance(slot, bool) or not isinstance(slot, int | np.integer):
            raise NetworkParameterError(f"{what}: slot must be an integer, got {slot!r}")
        if slot < earliest:
            raise NetworkParameterError(
                f"{what}: slot {slot} is in the past (the channel is at slot {earliest}); "
                f"slots must increase"
            )
        return int(slot)

    # -- a whole trace at once ------------------------------------------------------------

    def sample_trace(self, sent_mask: ArrayLike) -> ChannelTrace:
        """Fate of a packet in every slot where ``sent_mask`` is True, vectorised.

        A 1-D mask (n_slots,) covers slots now .. now + n - 1 of this channel, exactly as
        ``transmit`` at those slots with ``deliver`` called every slot would. A 2-D mask
        (sessions, n_slots) is consecutive sessions on this channel, row after row, each with
        its own slot numbering (arrival slots may exceed n_slots - 1: packets still in flight
        at the session's end). The channel moves on by the mask's size.
        """
        mask = np.asarray(sent_mask)
        if mask.dtype != bool or mask.ndim not in (1, 2):
            raise NetworkParameterError(
                f"sent_mask must be a 1-D or 2-D bool array, got dtype {mask.dtype} with "
                f"shape {mask.shape}"
            )
        if self._in_flight:
            raise NetworkParameterError(
                "sample_trace: packets from transmit() are still in flight; use one interface "
                "per channel or deliver them first"
            )
        rows = mask.reshape(-1, mask.shape[-1])
        lost, delay = self._draws(self._next_slot, rows.size)
        self._next_slot += rows.size
        lost, delay = lost.reshape(rows.shape), delay.reshape(rows.shape)
        outcome = np.where(rows, self._fate(lost, delay), NOT_SENT).astype(np.int8)
        arrival = np.where(outcome == DELIVERED, np.arange(rows.shape[1]) + delay, -1)
        for r in range(rows.shape[0]):
            self._mark_stale(outcome[r], arrival[r])
        trace = ChannelTrace(
            outcome.reshape(mask.shape), arrival.reshape(mask.shape), delay.reshape(mask.shape)
        )
        self.stats.add(trace.outcome)
        self._latest_delivered = -1
        return trace

    def _mark_stale(self, outcome: np.ndarray, arrival: np.ndarray) -> None:
        """In place: a packet is stale when a later-sent one arrived in a strictly earlier slot."""
        sent = np.flatnonzero(arrival >= 0)
        if sent.size < 2 or len(self.config.jitter_pmf) == 1:
            return  # a fixed delay never reorders
        order = np.lexsort((sent, arrival[sent]))
        by_arrival, sent_sorted = arrival[sent][order], sent[order]
        running_max = np.maximum.accumulate(sent_sorted)
        group_start = np.searchsorted(by_arrival, by_arrival, side="left")
        newest_before = np.where(group_start > 0, running_max[np.maximum(group_start - 1, 0)], -1)
        stale = sent_sorted[sent_sorted < newest_before]
        outcome[stale] = STALE
        if self.config.drop_stale:
            arrival[stale] = -1


def loss_runs(lost: Sequence[bool] | np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive True values in a 1-D bool array."""
    flags = np.asarray(lost, dtype=np.int8)
    edges = np.diff(np.concatenate([[0], flags, [0]]))
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
