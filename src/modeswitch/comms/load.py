"""Communication load D = d / Z * b bits per slot (the paper's section II-A)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from modeswitch.comms._validation import (
    CommsParameterError,
    non_negative,
    positive,
    scalar_or_array,
)


def _teleoperation_share(tele_slots: ArrayLike, task_slots: ArrayLike) -> np.ndarray:
    d = non_negative("tele_slots", tele_slots)
    z = positive("task_slots", task_slots)
    over = d > z
    if over.any():
        d_b, z_b = np.broadcast_arrays(d, z)
        raise CommsParameterError(
            f"tele_slots must not exceed task_slots, got tele_slots={d_b[over].flat[0]!r} "
            f"> task_slots={z_b[over].flat[0]!r}"
        )
    return d / z


def communication_load(
    tele_slots: ArrayLike, task_slots: ArrayLike, bits_per_slot: ArrayLike
) -> np.ndarray | np.float64:
    """D = d / Z * b: average bits per slot over a task of Z slots, d of them teleoperated."""
    share = _teleoperation_share(tele_slots, task_slots)
    return scalar_or_array(share * positive("bits_per_slot", bits_per_slot))


def load_reduction(tele_slots: ArrayLike, task_slots: ArrayLike) -> np.ndarray | np.float64:
    """1 - d / Z: the fraction of conventional teleoperation's load that mode switching saves."""
    return scalar_or_array(1.0 - _teleoperation_share(tele_slots, task_slots))
