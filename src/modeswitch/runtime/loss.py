"""Loss processes of the packet channel (independent, Gilbert-Elliott) and jitter pmfs.

A loss model draws one loss indicator per slot from a state it carries between blocks
(``initial_state``, ``sample``); ``runtime.network.PacketChannel`` reads them. See
docs/runtime.md.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from modeswitch.comms import NRLinkConfig
from modeswitch.errors import ModeswitchError


class NetworkParameterError(ModeswitchError, ValueError):
    """A network parameter outside its domain (a ``ValueError`` too)."""


def check_probability(name: str, value: float) -> float:
    """``value`` as a probability in [0, 1]; a ``NetworkParameterError`` naming it otherwise."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise NetworkParameterError(f"{name} must be a number in [0, 1], got {value!r}") from None
    if not 0.0 <= number <= 1.0:  # also rejects NaN
        raise NetworkParameterError(f"{name} must be a probability in [0, 1], got {value!r}")
    return number


def check_slots(name: str, value: int | None, *, allow_none: bool = False) -> int | None:
    """``value`` as a whole number of slots >= 0 (or None where allowed)."""
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise NetworkParameterError(f"{name} must be a whole number of slots >= 0, got {value!r}")
    return int(value)


@functools.lru_cache(maxsize=64)
def default_loss_probability(link: NRLinkConfig | None = None) -> float:
    """The finite-blocklength decoding error of one b-bit packet on a link dimensioned for eps_d.

    The link gets exactly the bandwidth it needs, W_1 = ``link.required_bandwidth()`` (the same
    per-packet bandwidth the cell analysis divides the cell by), and the loss is the decoding
    error probability of b bits in one mini-slot over W_1: eps_d = 1e-5 with the paper's
    defaults. (At the link's configured 1.44 MHz the 256-bit packet has a large margin, 989
    bits per mini-slot, and the decoding error underflows to 0.0; see docs/runtime.md.)
    """
    link = link or NRLinkConfig()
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
        check_probability("BernoulliLoss.p", self.p)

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
            check_probability(f"GilbertElliottLoss.{name}", getattr(self, name))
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
        mean = check_probability("mean_loss_rate", mean_loss_rate)
        h = check_probability("loss_bad", loss_bad)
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
    n = check_slots("max_extra_slots", max_extra_slots)
    assert n is not None
    return tuple([1.0 / (n + 1)] * (n + 1))


def geometric_jitter(p_extra: float, max_extra_slots: int) -> tuple[float, ...]:
    """Jitter pmf: P(j) proportional to (1 - q) q^j for j = 0..max with q = ``p_extra``
    (each further slot of delay with probability q, truncated at max_extra_slots)."""
    q = check_probability("p_extra", p_extra)
    n = check_slots("max_extra_slots", max_extra_slots)
    assert n is not None
    weights = (1.0 - q) * q ** np.arange(n + 1) if q < 1.0 else np.ones(n + 1)
    return tuple(float(w) for w in weights / weights.sum())
