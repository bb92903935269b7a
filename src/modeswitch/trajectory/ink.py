"""Ink: what a pen leaves on the paper, and the shape of a finished letter.

A letter's ink is its pen path in the writing plane where the pen touches the paper, in writing
order. ``letter_shape`` resamples it to a fixed number of points equally spaced along the ink
(the jumps between strokes, made with the pen up, add no length) and removes position and scale
(centroid to the origin, root-mean-square radius to 1), so two letters compare point by point
whatever their size, speed or place on the page. See docs/trajectory.md, "Success criteria".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from modeswitch.errors import ModeswitchError

PLANE_AXES = (0, 1)


@dataclass(frozen=True)
class Ink:
    """A pen path in the writing plane (2, T) and where it touches the paper (T,) bool."""

    path: np.ndarray
    down: np.ndarray

    def __post_init__(self) -> None:
        path = np.asarray(self.path, dtype=np.float64)
        down = np.asarray(self.down, dtype=bool)
        if path.ndim != 2 or path.shape[0] != 2 or down.shape != (path.shape[1],):
            raise ModeswitchError(
                f"ink needs a (2, T) path and a (T,) pen state, got {path.shape} and {down.shape}"
            )
        object.__setattr__(self, "path", path)
        object.__setattr__(self, "down", down)

    @classmethod
    def from_path(cls, ee: np.ndarray, down: np.ndarray | None) -> Ink:
        """Ink from a (3, T) pen-tip path; ``down`` None means the pen touches throughout."""
        if ee is None:
            raise ModeswitchError(
                "ink needs a pen-tip path; this episode has none (the data "
                "set records no end-effector path ee)"
            )
        ee = np.asarray(ee, dtype=np.float64)
        if ee.ndim != 2 or ee.shape[0] < 2:
            raise ModeswitchError(f"a pen-tip path must be shaped (3, T), got {ee.shape}")
        mask = np.ones(ee.shape[1], dtype=bool) if down is None else np.asarray(down, bool)
        return cls(ee[list(PLANE_AXES)], mask)

    def then(self, other: Ink) -> Ink:
        """This ink followed by ``other`` (the operator's part, then the robot's)."""
        return Ink(
            np.concatenate([self.path, other.path], axis=1), np.concatenate([self.down, other.down])
        )

    @property
    def points(self) -> np.ndarray:
        """The inked points (N, 2)."""
        return self.path[:, self.down].T

    @property
    def size(self) -> float:
        """The larger side of the ink's bounding box (0 without ink)."""
        points = self.points
        return float(np.max(np.ptp(points, axis=0))) if len(points) > 1 else 0.0

    @property
    def length(self) -> float:
        """Total length of the inked strokes."""
        return float(np.sum(_ink_steps(self.path, self.down)))


def _ink_steps(path: np.ndarray, down: np.ndarray) -> np.ndarray:
    """Length of each step between consecutive inked slots (0 across a pen-up gap)."""
    index = np.flatnonzero(down)
    if index.size < 2:
        return np.zeros(0)
    points = path[:, index]
    steps = np.linalg.norm(np.diff(points, axis=1), axis=0)
    return np.where(np.diff(index) == 1, steps, 0.0)


def letter_shape(ink: Ink, points: int = 64, smoothing_slots: float = 2.0) -> np.ndarray | None:
    """The ink's shape: ``points`` points (points, 2) equally spaced along the ink, centroid at
    the origin and RMS radius 1; None when there is (almost) no ink. ``smoothing_slots``
    low-passes the path first (the hand's 8-12 Hz tremor adds length but not shape)."""
    path = ink.path
    if smoothing_slots > 0 and path.shape[1] > 2:
        path = gaussian_filter1d(path, smoothing_slots, axis=1, mode="nearest")
    index = np.flatnonzero(ink.down)
    if index.size < 4:
        return None
    steps = _ink_steps(path, ink.down)
    along = np.r_[0.0, np.cumsum(steps)]
    if along[-1] <= 0:
        return None
    where = np.linspace(0.0, along[-1], points)
    inked = path[:, index]
    # np.interp needs increasing positions: a pen-up gap repeats one; the later point wins there.
    keep = np.r_[np.diff(along) > 0, True]
    xy = np.stack([np.interp(where, along[keep], inked[a, keep]) for a in range(2)], axis=1)
    xy -= xy.mean(axis=0)
    radius = float(np.sqrt(np.mean(np.sum(xy**2, axis=1))))
    return xy / radius if radius > 0 else None


def shape_distance(shapes: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """Root-mean-square point-wise distance between each of ``shapes`` (M, P, 2) and ``shape``
    (P, 2), in units of the RMS radius."""
    return np.sqrt(np.mean(np.sum((shapes - shape[None]) ** 2, axis=2), axis=1))
