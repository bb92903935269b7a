"""Handwriting styles of operators, from novice to expert: how fast, how steadily and how
consistently one writes.

Each number is the centre or spread of a per-sample draw in :mod:`modeswitch.testbed.handwriting`.
The trends follow the handwriting literature: skilled writers are faster and more consistent, and
their strokes are made of fewer, longer and more symmetric lognormal sub-movements (the
sigma-lognormal model), while novices pause longer, hesitate within strokes and tremble more.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from modeswitch.errors import ModeswitchError, renamed_names


@dataclass(frozen=True)
class HandwritingStyle:
    """One kind of operator; all times in seconds, lengths as named."""

    name: str
    speed_cm_s: float  # mean pen speed along a stroke
    speed_cv: float  # per-sample spread of that speed (log-normal sigma)
    submovement_cm: float  # mean arc length covered by one lognormal sub-movement
    lognormal_sigma: tuple[float, float]  # range of the sub-movements' log-time spread
    overlap: tuple[float, float]  # range of the fraction of a sub-movement overlapping the next
    pause_s: float  # mean pause with the pen down before a pen lift
    hesitation_prob: float  # probability that a stroke has a mid-stroke hesitation
    hesitation_s: float  # mean length of such a hesitation
    lift_speed_cm_s: float  # peak speed of the in-air move between strokes
    tremor_rms_mm: float  # physiological tremor (8-12 Hz), RMS per axis
    drift_rms_mm: float  # slow (< 1 Hz) wandering of the hand, RMS per axis
    shape_noise: float  # smooth deformation of the glyph, in x-heights
    size_cv: float  # spread of the letter size
    slant_deg: tuple[float, float]  # mean and spread of the forward slant
    aspect_sd: float  # spread of the width/height ratio around 1
    settle_s: float  # mean settle at the start and at the end

    def __post_init__(self) -> None:
        positive = ("speed_cm_s", "submovement_cm", "lift_speed_cm_s", "settle_s")
        for name in positive:
            value = getattr(self, name)
            if not value > 0:
                raise ModeswitchError(f"HandwritingStyle.{name} must be > 0, got {value}")
        for field in fields(self):
            value = getattr(self, field.name)
            if isinstance(value, float) and (not np.isfinite(value) or value < 0):
                raise ModeswitchError(
                    f"HandwritingStyle.{field.name} must be finite and >= 0, got {value}"
                )
        if not 0 <= self.hesitation_prob <= 1:
            raise ModeswitchError(
                f"HandwritingStyle.hesitation_prob must be in [0, 1], got {self.hesitation_prob}"
            )
        low, high = self.lognormal_sigma
        if not 0.05 <= low <= high <= 1.0:
            raise ModeswitchError(
                f"HandwritingStyle.lognormal_sigma must satisfy 0.05 <= low <= high <= 1, "
                f"got {self.lognormal_sigma}"
            )
        low, high = self.overlap
        if not 0 <= low <= high < 1:
            raise ModeswitchError(
                f"HandwritingStyle.overlap must satisfy 0 <= low <= high < 1, got {self.overlap}"
            )


HANDWRITING_STYLES: dict[str, HandwritingStyle] = {
    profile.name: profile
    for profile in (
        HandwritingStyle(
            name="novice",
            speed_cm_s=5.5,
            speed_cv=0.15,
            submovement_cm=1.6,
            lognormal_sigma=(0.30, 0.45),
            overlap=(0.4, 0.6),
            pause_s=0.16,
            hesitation_prob=0.35,
            hesitation_s=0.15,
            lift_speed_cm_s=11.0,
            tremor_rms_mm=0.12,
            drift_rms_mm=0.8,
            shape_noise=0.045,
            size_cv=0.09,
            slant_deg=(6.0, 6.0),
            aspect_sd=0.09,
            settle_s=0.22,
        ),
        HandwritingStyle(
            name="intermediate",
            speed_cm_s=6.1,
            speed_cv=0.14,
            submovement_cm=2.0,
            lognormal_sigma=(0.26, 0.40),
            overlap=(0.45, 0.65),
            pause_s=0.12,
            hesitation_prob=0.20,
            hesitation_s=0.12,
            lift_speed_cm_s=12.0,
            tremor_rms_mm=0.08,
            drift_rms_mm=0.6,
            shape_noise=0.035,
            size_cv=0.07,
            slant_deg=(7.0, 4.5),
            aspect_sd=0.07,
            settle_s=0.2,
        ),
        HandwritingStyle(
            name="proficient",
            speed_cm_s=6.6,
            speed_cv=0.11,
            submovement_cm=2.5,
            lognormal_sigma=(0.22, 0.35),
            overlap=(0.5, 0.7),
            pause_s=0.09,
            hesitation_prob=0.10,
            hesitation_s=0.10,
            lift_speed_cm_s=13.0,
            tremor_rms_mm=0.05,
            drift_rms_mm=0.45,
            shape_noise=0.027,
            size_cv=0.055,
            slant_deg=(8.0, 3.5),
            aspect_sd=0.055,
            settle_s=0.18,
        ),
        HandwritingStyle(
            name="expert",
            speed_cm_s=7.4,
            speed_cv=0.08,
            submovement_cm=3.0,
            lognormal_sigma=(0.18, 0.30),
            overlap=(0.55, 0.75),
            pause_s=0.07,
            hesitation_prob=0.04,
            hesitation_s=0.08,
            lift_speed_cm_s=14.0,
            tremor_rms_mm=0.035,
            drift_rms_mm=0.3,
            shape_noise=0.02,
            size_cv=0.04,
            slant_deg=(9.0, 2.5),
            aspect_sd=0.04,
            settle_s=0.16,
        ),
    )
}


def get_style(name: str) -> HandwritingStyle:
    """The named style, or a clear error listing the known names."""
    if name not in HANDWRITING_STYLES:
        raise ModeswitchError(
            f"unknown handwriting style {name!r}; expected one of {sorted(HANDWRITING_STYLES)}"
        )
    return HANDWRITING_STYLES[name]


def sample_style(rng: np.random.Generator) -> HandwritingStyle:
    """One style drawn uniformly, so a data set mixes every skill level."""
    names = tuple(HANDWRITING_STYLES)
    return HANDWRITING_STYLES[names[int(rng.integers(len(names)))]]


# The names before #18 (one suffix, one spelling) still work, warning that they moved.
__getattr__ = renamed_names(
    __name__,
    {
        "OperatorProfile": "HandwritingStyle",
        "OPERATOR_PROFILES": "HANDWRITING_STYLES",
        "sample_profile": "sample_style",
        "get_profile": "get_style",
    },
)
