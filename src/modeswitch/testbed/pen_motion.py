"""The pen's motion for the handwriting model: pieces of a timeline (sigma-lognormal strokes
along a path, holds, vertical moves, minimum-jerk pen lifts), the writing style they follow, and
the tremor and drift signals added to the hand. ``testbed.handwriting`` assembles them."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from modeswitch.testbed.operators import HandwritingStyle

PATH_SPACING_M = 1e-4  # arc-length resolution of the pen paths
TREMOR_HZ = (8.0, 12.0)
_LOGNORMAL_SPAN = 3.0  # a sub-movement lasts from -3 to +3 sigma of its log-time (99.7 %)
MAX_PEN_SPEED_M_S = 0.15  # fastest planned pen speed, writing or in the air (before tremor)
_LIFT_RISE = 0.3  # fraction of a pen lift spent rising (and as much descending)
LIFT_MOVE = (0.15, 0.85)  # fraction of a pen lift during which the pen moves sideways

# A piece of the timeline: tau (seconds since the piece began) -> (xy (n, 2), z (n,)).
Motion = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Style:
    """One sample's way of writing: drawn once per letter from the operator profile."""

    x_height_m: float
    aspect: float
    slant_rad: float
    rotation_rad: float
    offset_m: np.ndarray
    speed_m_s: float
    lift_speed_m_s: float
    lift_height_m: float


@dataclass(frozen=True)
class Piece:
    start_s: float
    duration_s: float
    motion: Motion
    # tau -> how far through the piece (0..1); None: tau / duration (time is progress)
    fraction: Callable[[np.ndarray], np.ndarray] | None = None

    def progress(self, tau: np.ndarray) -> np.ndarray:
        if self.fraction is not None:
            return self.fraction(tau)
        if self.duration_s <= 0:
            return np.ones_like(tau)
        return np.clip(tau / self.duration_s, 0.0, 1.0)


def min_jerk(u: np.ndarray) -> np.ndarray:
    """The minimum-jerk position profile 10u^3 - 15u^4 + 6u^5 on [0, 1], held outside."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u * u)


@dataclass(frozen=True)
class Submovements:
    """A stroke's lognormal sub-movements: effective starts and spans (s), log-time spreads
    and lengths (m)."""

    starts: np.ndarray
    spans: np.ndarray
    sigmas: np.ndarray
    distances: np.ndarray

    def slowed(self, factor: float) -> Submovements:
        return Submovements(self.starts * factor, self.spans * factor, self.sigmas, self.distances)

    @property
    def duration_s(self) -> float:
        return float(np.max(self.starts + self.spans))

    def cumulative(self, tau: np.ndarray) -> np.ndarray:
        """Summed lognormal CDFs: the distance covered by time ``tau``."""
        mus = np.log(self.spans / (2.0 * np.sinh(_LOGNORMAL_SPAN * self.sigmas)))
        onsets = self.starts - np.exp(mus - _LOGNORMAL_SPAN * self.sigmas)
        lag = np.maximum(tau[:, None] - onsets, 1e-12)
        return np.sum(self.distances * ndtr((np.log(lag) - mus) / self.sigmas), axis=1)

    def progress(self, tau: np.ndarray) -> np.ndarray:
        """Distance along the stroke, from exactly 0 at tau = 0 to its length at the end."""
        duration = self.duration_s
        begin, end = self.cumulative(np.array([0.0, duration]))
        scaled = (self.cumulative(np.clip(tau, 0.0, duration)) - begin) / (end - begin)
        return self.distances.sum() * np.clip(scaled, 0.0, 1.0)

    def peak_speed(self) -> float:
        tau = np.linspace(0.0, self.duration_s, 400)
        return float(np.max(np.diff(self.progress(tau)) / np.diff(tau)))


def submovements(
    length_m: float, style: Style, profile: HandwritingStyle, rng: np.random.Generator
) -> Submovements:
    """Plan a stroke as overlapping lognormal sub-movements (sigma-lognormal model).

    The stroke takes about ``length / speed``; a sub-movement may overlap the next by the
    profile's fraction, or, in a hesitation, the next one waits. A plan faster than the speed
    limit is slowed down uniformly.
    """
    count = max(2, round(length_m / (0.01 * profile.submovement_cm)))
    overlaps = rng.uniform(*profile.overlap, size=count - 1)
    gaps = np.zeros(count - 1)
    if rng.random() < profile.hesitation_prob:
        where = int(rng.integers(count - 1))
        gaps[where] = rng.gamma(4.0, profile.hesitation_s / 4.0)
        overlaps[where] = 0.0
    target_s = length_m / style.speed_m_s
    base_s = target_s / (1.0 + np.sum(1.0 - overlaps))
    spans = base_s * np.exp(rng.normal(0.0, 0.1, size=count))
    plan = Submovements(
        starts=np.r_[0.0, np.cumsum(spans[:-1] * (1.0 - overlaps) + gaps)],
        spans=spans,
        sigmas=rng.uniform(*profile.lognormal_sigma, size=count),
        distances=length_m * spans / spans.sum(),
    )
    peak = plan.peak_speed()
    return plan.slowed(peak / MAX_PEN_SPEED_M_S) if peak > MAX_PEN_SPEED_M_S else plan


def along_path(path: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """Points at the given arc-length distances on an equally spaced path."""
    position = np.clip(distance / PATH_SPACING_M, 0.0, len(path) - 1.0)
    low = np.minimum(np.floor(position).astype(int), len(path) - 2)
    fraction = (position - low)[:, None]
    return path[low] * (1.0 - fraction) + path[low + 1] * fraction


def stroke_motion(path: np.ndarray, plan: Submovements) -> Motion:
    def motion(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return along_path(path, plan.progress(tau)), np.zeros(len(tau))

    return motion


def hold(point: np.ndarray, height_m: float) -> Motion:
    def motion(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.tile(point, (len(tau), 1)), np.full(len(tau), height_m)

    return motion


def vertical_move(point: np.ndarray, from_m: float, to_m: float, duration_s: float) -> Motion:
    def motion(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z = from_m + (to_m - from_m) * min_jerk(tau / duration_s)
        return np.tile(point, (len(tau), 1)), z

    return motion


def pen_lift(start: np.ndarray, end: np.ndarray, height_m: float, duration_s: float) -> Motion:
    """Rise, move through the air and descend; the move starts only once the pen is clear."""

    def motion(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = tau / duration_s
        z = height_m * (min_jerk(u / _LIFT_RISE) - min_jerk((u - 1.0 + _LIFT_RISE) / _LIFT_RISE))
        begin, finish = LIFT_MOVE
        xy = start + np.outer(min_jerk((u - begin) / (finish - begin)), end - start)
        return xy, z

    return motion


def evaluate_pieces(pieces: list[Piece], t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    starts = np.array([piece.start_s for piece in pieces])
    owner = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(pieces) - 1)
    xy = np.empty((len(t), 2))
    z = np.empty(len(t))
    for index, piece in enumerate(pieces):
        mask = owner == index
        if mask.any():
            xy[mask], z[mask] = piece.motion(np.minimum(t[mask] - piece.start_s, piece.duration_s))
    return xy, z


def narrowband_signal(
    rng: np.random.Generator, band_hz: tuple[float, float], rms: float
) -> Callable[[np.ndarray], np.ndarray]:
    """A smooth random signal t -> (T, 2): a few sinusoids in ``band_hz``, slowly
    amplitude-modulated. Everything random is drawn now, so it can be evaluated at any times."""
    components = 3
    frequencies = rng.uniform(*band_hz, size=(components, 2))
    phases = rng.uniform(0.0, 2.0 * np.pi, size=(components, 2))
    weights = rng.rayleigh(1.0, size=(components, 2))
    envelope_hz = rng.uniform(0.3, 1.2, size=(components, 2))
    envelope_phase = rng.uniform(0.0, 2.0 * np.pi, size=(components, 2))
    expected_rms = np.sqrt(0.5 * 1.125 * np.sum(weights**2, axis=0))

    def signal(t: np.ndarray) -> np.ndarray:
        angle = 2.0 * np.pi * t[:, None, None] * frequencies + phases
        envelope = 1.0 + 0.5 * np.sin(2.0 * np.pi * t[:, None, None] * envelope_hz + envelope_phase)
        return np.sum(weights * envelope * np.sin(angle), axis=1) * (rms / expected_rms)

    return signal


def physiological_tremor(rng: np.random.Generator, t: np.ndarray, rms_m: float) -> np.ndarray:
    """Physiological tremor (8-12 Hz, narrow band, waxing and waning) in x and y, (T, 2) metres."""
    return narrowband_signal(rng, TREMOR_HZ, rms_m)(t)


def slow_drift(rng: np.random.Generator, t: np.ndarray, rms_m: float) -> np.ndarray:
    """The hand's slow wandering (0.1-0.8 Hz) in x and y, (T, 2) metres."""
    return narrowband_signal(rng, (0.1, 0.8), rms_m)(t)
