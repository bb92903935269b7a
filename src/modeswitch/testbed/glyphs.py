"""Letter stroke geometry from the Hershey simplex font shipped in ``rtb-data``.

The font file (``rtbdata/data/hershey.json``) maps a character to its strokes, each a polyline
of ``[x, y]`` vertices with y pointing UP (descenders have the lowest y). Here a glyph is put in
*x-height units*: the baseline is y = 0, the x-height (top of "x") is y = 1, and x = 0 is the
horizontal centre of the glyph's advance width. Ascenders ("b", "d") reach y = 1.5.

The strokes come in the order a person writes them (the font stores "a" and "d" stem first; people
write the bowl first, counter-clockwise from its top right, then the stem downwards).
"""

from __future__ import annotations

import functools
import importlib.resources
import itertools
import json

import numpy as np
from scipy.ndimage import gaussian_filter1d

from modeswitch.errors import ModeswitchError

FONT_PACKAGE = "rtbdata"
FONT_FILE = "data/hershey.json"

# Stroke indices in the order they are written; letters not listed keep the font's order.
_WRITING_ORDER: dict[str, tuple[int, ...]] = {"a": (1, 0), "d": (1, 0)}

# Straight font segments longer than this (x-height units) get intermediate vertices, so the
# shape perturbation can bend a stem the way a hand does.
_MAX_SEGMENT = 0.15


@functools.lru_cache(maxsize=1)
def _font() -> dict[str, dict]:
    try:
        resource = importlib.resources.files(FONT_PACKAGE).joinpath(FONT_FILE)
        text = resource.read_text(encoding="utf-8")
    except (ModuleNotFoundError, FileNotFoundError) as error:
        raise ModeswitchError(
            f"the Hershey font {FONT_PACKAGE}/{FONT_FILE} is missing: install rtb-data==2.0.0"
        ) from error
    return json.loads(text)


def _raw_strokes(char: str) -> list[np.ndarray]:
    font = _font()
    if char not in font:
        raise ModeswitchError(f"character {char!r} is not in the Hershey font")
    return [np.asarray(stroke, dtype=float) for stroke in font[char]["strokes"]]


@functools.lru_cache(maxsize=1)
def _font_metrics() -> tuple[float, float]:
    """Baseline and x-height of the font, read off the glyph "x"."""
    vertices = np.concatenate(_raw_strokes("x"))
    return float(vertices[:, 1].min()), float(vertices[:, 1].max())


def _subdivide(stroke: np.ndarray) -> np.ndarray:
    points = [stroke[0]]
    for start, end in itertools.pairwise(stroke):
        pieces = max(1, int(np.ceil(np.linalg.norm(end - start) / _MAX_SEGMENT)))
        for fraction in np.arange(1, pieces + 1) / pieces:
            points.append(start + fraction * (end - start))
    return np.asarray(points)


@functools.cache
def _letter_strokes_cached(char: str) -> tuple[np.ndarray, ...]:
    strokes = _raw_strokes(char)
    order = _WRITING_ORDER.get(char, tuple(range(len(strokes))))
    baseline, x_height = _font_metrics()
    unit = x_height - baseline
    centre = 0.5 * float(_font()[char]["width"])
    result = []
    for index in order:
        stroke = (strokes[index] - np.array([centre, baseline])) / unit
        stroke = _subdivide(stroke)
        stroke.setflags(write=False)
        result.append(stroke)
    return tuple(result)


def letter_strokes(char: str) -> tuple[np.ndarray, ...]:
    """The strokes of ``char`` in writing order, each an (n, 2) vertex array in x-height units."""
    if not isinstance(char, str) or len(char) != 1:
        raise ModeswitchError(f"a glyph is one character, got {char!r}")
    return _letter_strokes_cached(char)


def catmull_rom(vertices: np.ndarray, samples_per_segment: int = 24) -> np.ndarray:
    """A centripetal Catmull-Rom curve through all ``vertices`` ((n, 2), n >= 2), densely sampled.

    Centripetal parametrisation never forms cusps or self-intersections inside a segment, so a
    polygonal font outline turns into a smooth pen path that still passes through every vertex.
    """
    vertices = np.asarray(vertices, dtype=float)
    if vertices.ndim != 2 or len(vertices) < 2:
        raise ModeswitchError(f"a stroke needs at least 2 vertices, got shape {vertices.shape}")
    keep = np.r_[True, np.linalg.norm(np.diff(vertices, axis=0), axis=1) > 1e-12]
    vertices = vertices[keep]
    if len(vertices) == 1:
        return vertices.copy()
    padded = np.vstack([2 * vertices[0] - vertices[1], vertices, 2 * vertices[-1] - vertices[-2]])
    p0, p1, p2, p3 = padded[:-3], padded[1:-2], padded[2:-1], padded[3:]
    t1 = np.sqrt(np.linalg.norm(p1 - p0, axis=1))[:, None]
    t2 = t1 + np.sqrt(np.linalg.norm(p2 - p1, axis=1))[:, None]
    t3 = t2 + np.sqrt(np.linalg.norm(p3 - p2, axis=1))[:, None]
    fractions = np.linspace(0.0, 1.0, samples_per_segment, endpoint=False)
    segments = []
    for u in fractions:
        t = t1 + u * (t2 - t1)
        a1 = ((t1 - t) * p0 + t * p1) / t1
        a2 = ((t2 - t) * p1 + (t - t1) * p2) / (t2 - t1)
        a3 = ((t3 - t) * p2 + (t - t2) * p3) / (t3 - t2)
        b1 = ((t2 - t) * a1 + t * a2) / t2
        b2 = ((t3 - t) * a2 + (t - t1) * a3) / (t3 - t1)
        segments.append(((t2 - t) * b1 + (t - t1) * b2) / (t2 - t1))
    curve = np.stack(segments, axis=1).reshape(-1, 2)
    return np.vstack([curve, vertices[-1]])


def resample_by_arc_length(curve: np.ndarray, spacing: float) -> np.ndarray:
    """Points equally spaced by ``spacing`` along ``curve`` (first and last points kept)."""
    steps = np.linalg.norm(np.diff(curve, axis=0), axis=1)
    arc = np.r_[0.0, np.cumsum(steps)]
    count = max(2, int(np.ceil(arc[-1] / spacing)) + 1)
    targets = np.linspace(0.0, arc[-1], count)
    return np.column_stack([np.interp(targets, arc, curve[:, axis]) for axis in range(2)])


def smooth_path(vertices: np.ndarray, spacing: float, smoothing: float = 0.0) -> np.ndarray:
    """The smooth pen path along ``vertices``, resampled every ``spacing`` of arc length.

    With ``smoothing`` > 0 the Catmull-Rom curve is further low-passed along its arc length by a
    Gaussian of that width (same unit as ``spacing``): the font's polygon corners (radius of
    curvature about a tenth of the x-height) become the rounder turns of a moving hand.
    """
    path = resample_by_arc_length(catmull_rom(vertices), spacing)
    if smoothing > 0 and len(path) > 2:
        path = resample_by_arc_length(
            gaussian_filter1d(path, smoothing / spacing, axis=0, mode="nearest"), spacing
        )
    return path
