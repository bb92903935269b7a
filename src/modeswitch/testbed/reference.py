"""The operator's end-effector reference for one writing task, in the paper frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modeswitch.errors import ModeswitchError


@dataclass(frozen=True)
class Reference:
    """What the operator commands, one row per slot.

    ``xyz`` is in metres in the PAPER frame: x to the right, y up the page (away from the
    writer), z the pen-tip height above the paper (0 touching, > 0 lifted). ``pen_down`` is
    True where the operator intends ink; there z is exactly 0.
    """

    label: str
    t: np.ndarray
    xyz: np.ndarray
    pen_down: np.ndarray
    slot_period_s: float
    operator: str

    def __post_init__(self) -> None:
        slots = len(self.t)
        if self.t.shape != (slots,) or slots < 2:
            raise ModeswitchError(f"Reference.t must be (T,) with T >= 2, got {self.t.shape}")
        if self.xyz.shape != (slots, 3):
            raise ModeswitchError(f"Reference.xyz must be ({slots}, 3), got {self.xyz.shape}")
        if self.pen_down.shape != (slots,) or self.pen_down.dtype != bool:
            raise ModeswitchError(
                f"Reference.pen_down must be a ({slots},) bool array, "
                f"got {self.pen_down.shape} {self.pen_down.dtype}"
            )
        if not self.slot_period_s > 0:
            raise ModeswitchError(f"slot_period_s must be > 0, got {self.slot_period_s}")
        for array in (self.t, self.xyz, self.pen_down):
            array.setflags(write=False)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    @property
    def slots(self) -> int:
        return len(self.t)


def check_slot_period(slot_period_s: float) -> float:
    """The slot period as a float, or a clear error when it is not a sensible positive time."""
    period = float(slot_period_s)
    if not 1e-4 <= period <= 0.1:
        raise ModeswitchError(f"slot_period_s must be in [0.0001, 0.1] s, got {slot_period_s}")
    return period


def slot_times(duration_s: float, slot_period_s: float) -> np.ndarray:
    """Slot timestamps 0, dt, 2 dt, ... covering ``duration_s``."""
    count = int(np.floor(duration_s / slot_period_s + 1e-9)) + 1
    return np.arange(count) * slot_period_s
