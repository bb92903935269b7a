"""Human-like handwriting of a, b, c, d: the operator's reference for the ``letters`` task.

Geometry: the Hershey glyph (:mod:`.glyphs`), deformed per sample by a smooth random field (the
hand never draws the same shape twice), then slanted, stretched, scaled and placed; each stroke
becomes a smooth Catmull-Rom path, resampled by arc length.

Kinematics: the sigma-lognormal model of Plamondon's kinematic theory. A stroke is a chain of
overlapping sub-movements, each with a lognormal speed profile
``v_i(t) = D_i / (sigma_i sqrt(2 pi) (t - t0_i)) exp(-(ln(t - t0_i) - mu_i)^2 / (2 sigma_i^2))``,
and the pen moves along the stroke's path with the summed speed; the distance travelled is the
sum of the lognormal CDFs, so it is smooth and never goes backwards. Between strokes the pen
lifts (minimum-jerk rise, in-air move, minimum-jerk descent). Physiological tremor (8-12 Hz) and a
slow drift of the hand are added to x and y; z is exactly 0 wherever the pen is down.

The paper frame: x right, y up the page, z above the paper, metres. The origin is the centre of
the nominal letter box (glyph centre, halfway between the baseline and the ascender line), so
every letter lies within about +-3.5 cm of it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from modeswitch.errors import ModeswitchError
from modeswitch.testbed.glyphs import letter_strokes, smooth_path
from modeswitch.testbed.operators import HandwritingStyle
from modeswitch.testbed.pen_motion import (
    LIFT_MOVE,
    MAX_PEN_SPEED_M_S,
    PATH_SPACING_M,
    TREMOR_HZ,
    Motion,
    Piece,
    Style,
    evaluate_pieces,
    hold,
    min_jerk,
    narrowband_signal,
    pen_lift,
    stroke_motion,
    submovements,
    vertical_move,
)
from modeswitch.testbed.reference import Reference, check_slot_period, slot_times

LETTERS: tuple[str, ...] = ("a", "b", "c", "d")

X_HEIGHT_M = 0.035  # nominal x-height: "a", "c" are 3.5 cm tall, "b", "d" 5.25 cm
ASCENDER = 1.5  # ascender line in x-heights (Hershey simplex)
PATH_SMOOTHING_M = 0.002  # low-pass width along the path (rounds the font's polygon corners)
LIFT_HEIGHT_M = (0.004, 0.009)  # range of the pen-lift height


def _sample_style(rng: np.random.Generator, profile: HandwritingStyle) -> Style:
    speed_factor = float(np.exp(rng.normal(0.0, profile.speed_cv)))
    slant_mean, slant_sd = profile.slant_deg
    return Style(
        x_height_m=X_HEIGHT_M * float(np.exp(rng.normal(0.0, profile.size_cv))),
        aspect=float(np.exp(rng.normal(0.0, profile.aspect_sd))),
        slant_rad=float(np.deg2rad(rng.normal(slant_mean, slant_sd))),
        rotation_rad=float(np.deg2rad(rng.normal(0.0, 0.5 * slant_sd))),
        offset_m=rng.normal(0.0, 0.002, size=2),
        speed_m_s=0.01 * profile.speed_cm_s * speed_factor,
        lift_speed_m_s=0.01 * profile.lift_speed_cm_s * speed_factor,
        lift_height_m=float(rng.uniform(*LIFT_HEIGHT_M)),
    )


def _smooth_field(rng: np.random.Generator, amplitude: float) -> Callable[[np.ndarray], np.ndarray]:
    """A random, spatially smooth displacement field (x-height units) made of a few plane waves."""
    modes = 3
    angles = rng.uniform(0.0, 2.0 * np.pi, size=(2, modes))
    wavenumbers = rng.uniform(0.8, 2.0, size=(2, modes))
    phases = rng.uniform(0.0, 2.0 * np.pi, size=(2, modes))
    gains = rng.normal(0.0, amplitude / np.sqrt(modes / 2.0), size=(2, modes))
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=-1) * wavenumbers[..., None]

    def displace(points: np.ndarray) -> np.ndarray:
        arguments = np.einsum("nd,amd->nam", points, directions) + phases
        return np.sum(gains * np.sin(arguments), axis=-1)

    return displace


def _letter_paths(
    letter: str,
    style: Style,
    profile: HandwritingStyle,
    field: Callable[[np.ndarray], np.ndarray],
    rng: np.random.Generator,
) -> list[np.ndarray]:
    """The sample's pen-down paths in metres, paper frame, each equally spaced by arc length."""
    shear = np.array([[style.aspect, np.tan(style.slant_rad)], [0.0, 1.0]])
    cos, sin = np.cos(style.rotation_rad), np.sin(style.rotation_rad)
    rotation = np.array([[cos, -sin], [sin, cos]])
    centre = np.array([0.0, 0.5 * ASCENDER])
    paths = []
    for stroke in letter_strokes(letter):
        jitter = rng.normal(0.0, 0.2 * profile.shape_noise, size=stroke.shape)
        vertices = stroke + field(stroke) + jitter - centre
        vertices = vertices @ (rotation @ shear).T * style.x_height_m + style.offset_m
        paths.append(smooth_path(vertices, PATH_SPACING_M, PATH_SMOOTHING_M))
    return paths


def _lift_duration(start: np.ndarray, end: np.ndarray, style: Style) -> float:
    """Long enough to rise and descend, and for a minimum-jerk move at the in-air peak speed."""
    peak_speed = min(style.lift_speed_m_s, MAX_PEN_SPEED_M_S)
    move_s = 1.875 * float(np.linalg.norm(end - start)) / peak_speed
    return max(0.3, move_s / (LIFT_MOVE[1] - LIFT_MOVE[0]))


def _jittered(rng: np.random.Generator, mean_s: float) -> float:
    """A positive duration around ``mean_s`` (gamma, shape 6: about +-40 %)."""
    return float(rng.gamma(6.0, mean_s / 6.0))


def _timeline(
    paths: list[np.ndarray], style: Style, profile: HandwritingStyle, rng: np.random.Generator
) -> list[Piece]:
    pieces: list[Piece] = []
    clock = 0.0

    def add(duration_s: float, motion: Motion, fraction: Callable | None = None) -> None:
        nonlocal clock
        pieces.append(Piece(clock, duration_s, motion, fraction))
        clock += duration_s

    lift = style.lift_height_m
    descent_s = 0.12 + 0.4 * _jittered(rng, profile.settle_s)
    add(_jittered(rng, 0.3 * profile.settle_s), hold(paths[0][0], lift))
    add(descent_s, vertical_move(paths[0][0], lift, 0.0, descent_s))
    add(_jittered(rng, 0.2 * profile.settle_s), hold(paths[0][0], 0.0))
    for index, path in enumerate(paths):
        length = PATH_SPACING_M * (len(path) - 1)
        plan = submovements(length, style, profile, rng)
        add(
            plan.duration_s,
            stroke_motion(path, plan),
            lambda tau, plan=plan, length=length: plan.progress(tau) / max(length, 1e-12),
        )
        add(_jittered(rng, profile.pause_s), hold(path[-1], 0.0))
        if index + 1 < len(paths):
            target = paths[index + 1][0]
            lift_s = _lift_duration(path[-1], target, style)
            add(lift_s, pen_lift(path[-1], target, lift, lift_s))
            add(_jittered(rng, 0.3 * profile.pause_s), hold(target, 0.0))
    rise_s = 0.12 + 0.4 * _jittered(rng, profile.settle_s)
    add(rise_s, vertical_move(paths[-1][-1], 0.0, lift, rise_s))
    add(_jittered(rng, 0.3 * profile.settle_s), hold(paths[-1][-1], lift))
    return pieces


@dataclass(frozen=True)
class _Writing:
    """One sample written out: its timeline and its hand noise, evaluable at any time."""

    pieces: list[Piece]
    tremor: Callable[[np.ndarray], np.ndarray]
    drift: Callable[[np.ndarray], np.ndarray]

    @property
    def duration_s(self) -> float:
        return self.pieces[-1].start_s + self.pieces[-1].duration_s

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pen xy (T, 2) with the hand's noise, and height z (T,) at times ``t``."""
        xy, z = evaluate_pieces(self.pieces, t)
        xy += self.tremor(t)
        xy += self.drift(t)
        return xy, z

    def progress(self, t: float) -> float:
        """Piece index plus the fraction of that piece done at time ``t``."""
        starts = np.array([piece.start_s for piece in self.pieces])
        index = int(np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1))
        piece = self.pieces[index]
        tau = np.array([min(max(t - piece.start_s, 0.0), piece.duration_s)])
        return index + float(piece.progress(tau)[0])

    def time_at(self, progress: float) -> float:
        """The first time this writing reaches ``progress`` (see ``progress``)."""
        index = int(np.clip(np.floor(progress), 0, len(self.pieces) - 1))
        piece = self.pieces[index]
        wanted = min(max(progress - index, 0.0), 1.0)
        taus = np.linspace(0.0, piece.duration_s, 2001)
        done = np.maximum.accumulate(piece.progress(taus))
        return piece.start_s + float(np.interp(wanted, done, taus))


def _write(
    letter: str,
    style: Style,
    field: Callable[[np.ndarray], np.ndarray],
    profile: HandwritingStyle,
    rng: np.random.Generator,
) -> _Writing:
    paths = _letter_paths(letter, style, profile, field, rng)
    pieces = _timeline(paths, style, profile, rng)
    tremor = narrowband_signal(rng, TREMOR_HZ, 1e-3 * profile.tremor_rms_mm)
    drift = narrowband_signal(rng, (0.1, 0.8), 1e-3 * profile.drift_rms_mm)
    return _Writing(pieces, tremor, drift)


def _reference(
    letter: str,
    t: np.ndarray,
    xy: np.ndarray,
    z: np.ndarray,
    period: float,
    profile: HandwritingStyle,
) -> Reference:
    pen_down = z <= 0.0
    z = np.where(pen_down, 0.0, z)
    return Reference(
        label=letter,
        t=t,
        xyz=np.column_stack([xy, z]),
        pen_down=pen_down,
        slot_period_s=period,
        operator=profile.name,
    )


def _check_letter(letter: str) -> None:
    if letter not in LETTERS:
        raise ModeswitchError(f"unknown letter {letter!r}; expected one of {list(LETTERS)}")


def letter_reference(
    letter: str,
    rng: np.random.Generator,
    profile: HandwritingStyle,
    slot_period_s: float = 0.01,
) -> Reference:
    """One handwritten sample of ``letter`` by an operator of ``profile``, one row per slot.

    Everything random comes from ``rng``: the same generator state gives identical arrays.
    """
    _check_letter(letter)
    if not isinstance(profile, HandwritingStyle):
        raise ModeswitchError(f"profile must be a HandwritingStyle, got {type(profile).__name__}")
    period = check_slot_period(slot_period_s)
    style = _sample_style(rng, profile)
    writing = _write(letter, style, _smooth_field(rng, profile.shape_noise), profile, rng)
    t = slot_times(writing.duration_s, period)
    xy, z = writing.at(t)
    return _reference(letter, t, xy, z, period, profile)


def letter_continuation(
    letter: str,
    rng: np.random.Generator,
    profile: HandwritingStyle,
    switch_slot: int,
    future_rng: np.random.Generator,
    slot_period_s: float = 0.01,
    blend_s: float = 0.3,
) -> Reference:
    """A second human: the sample ``letter_reference(letter, rng, profile)`` would give, slot
    for slot, before ``switch_slot``; from there the same letter, by the same writer (style and
    glyph deformation), written on with fresh randomness from ``future_rng`` (the vertices'
    jitter, the sub-movements, pauses, tremor and drift).

    The second sample is entered at the same point of the writing (the same piece of the
    timeline, the same fraction of it); the difference between the two writers' pens there
    fades out along a minimum-jerk profile over ``blend_s``, so the pen path is continuous.
    """
    _check_letter(letter)
    period = check_slot_period(slot_period_s)
    style = _sample_style(rng, profile)
    field = _smooth_field(rng, profile.shape_noise)
    first = _write(letter, style, field, profile, rng)
    t_first = slot_times(first.duration_s, period)
    if not 1 <= switch_slot < len(t_first):
        raise ModeswitchError(f"switch_slot must be in 1..{len(t_first) - 1}, got {switch_slot}")
    second = _write(letter, style, field, profile, future_rng)
    entry = second.time_at(first.progress(float(t_first[switch_slot])))
    past_xy, past_z = first.at(t_first[: switch_slot + 1])
    steps = np.arange(int(np.floor((second.duration_s - entry) / period)) + 1)
    future_xy, future_z = second.at(entry + steps * period)
    fade = 1.0 - min_jerk(steps * period / blend_s)
    future_xy += np.outer(fade, past_xy[-1] - future_xy[0])
    xy = np.vstack([past_xy[:-1], future_xy])
    z = np.concatenate([past_z[:-1], future_z])
    return _reference(letter, np.arange(len(z)) * period, xy, z, period, profile)


def nominal_letter_path(letter: str, x_height_m: float = X_HEIGHT_M) -> list[np.ndarray]:
    """The undeformed glyph's pen paths in metres, paper frame (for templates and plots)."""
    _check_letter(letter)
    centre = np.array([0.0, 0.5 * ASCENDER])
    return [
        smooth_path((stroke - centre) * x_height_m, PATH_SPACING_M, PATH_SMOOTHING_M)
        for stroke in letter_strokes(letter)
    ]
