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

import heapq
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from modeswitch.comms import NRLinkConfig
from modeswitch.runtime.loss import (
    BernoulliLoss,
    GilbertElliottLoss,
    LossModel,
    NetworkParameterError,
    check_slots,
    default_loss_probability,
    geometric_jitter,
    uniform_jitter,
)
from modeswitch.stats import binomial_interval

__all__ = [
    "BLOCK_SLOTS",
    "DELIVERED",
    "LATE",
    "LOST",
    "NOT_SENT",
    "OUTCOME_NAMES",
    "STALE",
    "BernoulliLoss",
    "ChannelConfig",
    "ChannelStats",
    "ChannelTrace",
    "GilbertElliottLoss",
    "LossModel",
    "NetworkParameterError",
    "PacketChannel",
    "binomial_interval",
    "default_loss_probability",
    "geometric_jitter",
    "loss_runs",
    "uniform_jitter",
]

BLOCK_SLOTS = 4096

NOT_SENT = 0
DELIVERED = 1
LOST = 2
LATE = 3
STALE = 4
OUTCOME_NAMES = ("not_sent", "delivered", "lost", "late", "stale")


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
        check_slots("ChannelConfig.latency_slots", self.latency_slots)
        check_slots("ChannelConfig.delay_bound_slots", self.delay_bound_slots, allow_none=True)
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
        link: NRLinkConfig | None = None,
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
