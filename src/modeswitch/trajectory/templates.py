"""Class-mean templates on normalised time, and the progress (phase) of a prefix along them.

The runtime does not know how far through the task the operator is. ``ClassTemplates`` estimates
it by scale alignment: the observed prefix, resampled to a fixed number of points, is compared
with the template's first fraction phi (also resampled) for phi on a grid, after removing the
starting value of both and with the least-squares gain (within ``GAIN_RANGE``) applied to the
template, as the operator's movement is larger or smaller than the mean; the best phi gives the
remaining duration H = (t' - 1)(1 - phi)/phi.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from modeswitch.trajectory.features import gather_linear, pad, prefix_points

TEMPLATE_POINTS = 200
ALIGN_POINTS = 32
PHASE_GRID = np.linspace(0.05, 0.995, 190)
GAIN_RANGE = (0.67, 1.5)  # the operator's movement may be this much smaller or larger


def resample_to_phase(x: np.ndarray, n_points: int) -> np.ndarray:
    """(C, T) -> (C, n_points) over normalised time [0, 1]."""
    grid = np.linspace(0.0, x.shape[1] - 1.0, n_points)
    return gather_linear(x[None], grid[None])[0]


class ClassTemplates:
    """Per-class mean trajectory on normalised time plus the prefix-to-template phase aligner."""

    def __init__(self, templates: np.ndarray, mean_length: np.ndarray, scale: np.ndarray) -> None:
        """templates (classes, C, TEMPLATE_POINTS); mean_length per class; scale per channel."""
        self.templates = np.asarray(templates, dtype=np.float64)
        self.mean_length = np.asarray(mean_length, dtype=np.float64)
        self.scale = np.asarray(scale, dtype=np.float64)
        self._segments = self._template_segments()

    @classmethod
    def fit(
        cls, series: Sequence[np.ndarray], labels: np.ndarray, n_classes: int, scale: np.ndarray
    ) -> ClassTemplates:
        """Average each class's (C, T) series on normalised time; a class with none gets zeros."""
        labels = np.asarray(labels)
        templates = np.zeros((n_classes, series[0].shape[0], TEMPLATE_POINTS))
        mean_length = np.full(n_classes, float(np.mean([s.shape[1] for s in series])))
        for c in range(n_classes):
            members = [series[i] for i in np.flatnonzero(labels == c)]
            if members:
                templates[c] = np.mean(
                    [resample_to_phase(s, TEMPLATE_POINTS) for s in members], axis=0
                )
                mean_length[c] = float(np.mean([s.shape[1] for s in members]))
        return cls(templates, mean_length, scale)

    def _template_segments(self) -> np.ndarray:
        """(classes, phases, C, ALIGN_POINTS): each template's first phi, start removed, scaled."""
        grid = np.linspace(0.0, 1.0, ALIGN_POINTS)
        positions = PHASE_GRID[:, None] * grid[None, :] * (TEMPLATE_POINTS - 1)
        out = []
        for template in self.templates:
            tiled = np.broadcast_to(template, (len(PHASE_GRID), *template.shape))
            segment = gather_linear(np.ascontiguousarray(tiled), positions)
            out.append((segment - segment[:, :, :1]) / self.scale[None, :, None])
        return np.stack(out)

    def at_phase(self, label: int, phases: np.ndarray) -> np.ndarray:
        """The class template at normalised times ``phases`` (C, len(phases))."""
        positions = np.clip(phases, 0.0, 1.0) * (TEMPLATE_POINTS - 1)
        return gather_linear(self.templates[label][None], positions[None])[0]

    def remainder_offsets(
        self, labels: np.ndarray, prefix_len: np.ndarray, horizon: np.ndarray, phases: np.ndarray
    ) -> np.ndarray:
        """The template's continuation (N, C, len(phases)) at the remainder ``phases`` of each
        case, as offsets from the template at the last observed slot; the total length of a case
        is prefix_len + horizon slots."""
        total = prefix_len + horizon - 1.0
        now = ((prefix_len - 1.0) / total)[:, None]
        later = ((prefix_len - 1.0)[:, None] + phases[None, :] * horizon[:, None]) / total[:, None]
        chosen = self.templates[np.asarray(labels)]
        scale = TEMPLATE_POINTS - 1
        return gather_linear(chosen, later * scale) - gather_linear(chosen, now * scale)

    def estimate_phase(self, prefixes: Sequence[np.ndarray], labels: np.ndarray) -> np.ndarray:
        """Normalised time of each prefix's last slot, (t'-1)/(T-1), by scale alignment."""
        lengths = np.array([p.shape[1] for p in prefixes], dtype=np.float64)
        points = prefix_points(pad(prefixes), lengths, ALIGN_POINTS)
        points = (points - points[:, :, :1]) / self.scale[None, :, None]
        segments = self._segments[np.asarray(labels)]
        points = points[:, None]
        gain = np.sum(segments * points, axis=(2, 3)) / np.maximum(
            np.sum(segments**2, axis=(2, 3)), 1e-12
        )
        gain = np.clip(gain, *GAIN_RANGE)[:, :, None, None]
        distance = np.mean((gain * segments - points) ** 2, axis=(2, 3))
        return PHASE_GRID[np.argmin(distance, axis=1)]

    def estimate_horizon(self, prefixes: Sequence[np.ndarray], labels: np.ndarray) -> np.ndarray:
        """Remaining slots H after each prefix, from its estimated phase (at least 1)."""
        phase = self.estimate_phase(prefixes, labels)
        lengths = np.array([p.shape[1] for p in prefixes], dtype=np.float64)
        total = (lengths - 1.0) / phase + 1.0
        return np.maximum(np.rint(total - lengths), 1).astype(np.int64)
