"""Small statistics shared by every stage (it imports only modeswitch.errors, so any package may
use it)."""

from __future__ import annotations

import math

from modeswitch.errors import ModeswitchError


def binomial_interval(successes: int, trials: int, z: float = 4.0) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (z = 4: about 1 - 6e-5 coverage)."""
    if trials <= 0:
        raise ModeswitchError(f"trials must be > 0, got {trials}")
    p = successes / trials
    denominator = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)
