"""How often the recogniser's leading intention is right, given how confident it is.

The corrected P_sigma needs the probability that the intention switched on is the operator's.
eps_c(x) averages it over every episode at fraction x; a policy that switches when the belief is
confident meets far fewer errors than that average (the CNN's beliefs are also overconfident:
on the default data set, slots whose leading belief is 0.7-0.8 are right 38 % of the time). The
calibration maps the leading belief max_k L_k(t) to P(argmax L(t) is right), fitted on held-out
beliefs (the out-of-fold ones) by isotonic regression (pool-adjacent-violators) over
equal-count bins, so the map rises with confidence and is read off by linear interpolation.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from modeswitch.atomic import write_json
from modeswitch.completion._validation import CompletionParameterError, unit_interval

FORMAT = "modeswitch-intent-calibration"


@dataclass(frozen=True)
class IntentCalibration:
    """P(the leading intention is right | leading belief), piecewise linear in the belief.

    confidence: increasing leading-belief values in [0, 1]; accuracy: non-decreasing P(right)
    at those values; samples: how many slots the fit saw.
    """

    confidence: tuple[float, ...]
    accuracy: tuple[float, ...]
    samples: int = 0

    def __post_init__(self) -> None:
        c = np.asarray(self.confidence, dtype=float)
        a = np.asarray(self.accuracy, dtype=float)
        if c.ndim != 1 or c.size < 1 or c.shape != a.shape:
            raise CompletionParameterError(
                "IntentCalibration needs as many accuracy values as confidence values, at least one"
            )
        if np.any(np.diff(c) <= 0) or np.any(np.diff(a) < -1e-12):
            raise CompletionParameterError(
                "IntentCalibration: confidence must increase and accuracy must not decrease"
            )
        unit_interval("confidence", c)
        unit_interval("accuracy", a)
        object.__setattr__(self, "confidence", tuple(float(v) for v in c))
        object.__setattr__(self, "accuracy", tuple(float(v) for v in a))

    @classmethod
    def fit(
        cls, beliefs: Sequence[np.ndarray] | np.ndarray, labels: ArrayLike, bins: int = 40
    ) -> IntentCalibration:
        """From belief trajectories (one (T_i, K) array per episode, or one (N, K) array with
        one label per row) and their true class indices."""
        if isinstance(beliefs, np.ndarray) and beliefs.ndim == 2:
            rows, truth = beliefs, np.asarray(labels, dtype=np.int64)
        else:
            rows = np.concatenate([np.asarray(b, dtype=float) for b in beliefs])
            truth = np.concatenate(
                [np.full(len(b), int(y)) for b, y in zip(beliefs, labels, strict=True)]
            )
        if rows.ndim != 2 or rows.shape[0] != truth.shape[0] or rows.shape[0] == 0:
            raise CompletionParameterError("IntentCalibration.fit needs one label per belief row")
        if bins < 1:
            raise CompletionParameterError(f"IntentCalibration.fit: bins must be >= 1, got {bins}")
        confidence = rows.max(axis=1)
        right = (rows.argmax(axis=1) == truth).astype(float)
        order = np.argsort(confidence, kind="stable")
        groups = np.array_split(order, min(bins, order.size))
        centre = np.array([confidence[g].mean() for g in groups])
        rate = np.array([right[g].mean() for g in groups])
        weight = np.array([g.size for g in groups], dtype=float)
        fitted = isotonic(rate, weight)
        centre, keep = np.unique(centre, return_index=True)
        return cls(tuple(centre), tuple(np.maximum.accumulate(fitted[keep])), int(order.size))

    def __call__(self, leading_belief: ArrayLike) -> np.ndarray | np.float64:
        x = unit_interval("leading_belief", leading_belief)
        out = np.interp(x, self.confidence, self.accuracy)
        return out if np.ndim(out) else np.float64(out)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "confidence": list(self.confidence),
            "accuracy": list(self.accuracy),
            "samples": self.samples,
        }

    @classmethod
    def from_dict(cls, data: Any, path: str | Path | None = None) -> IntentCalibration:
        where = f"{path}: " if path else ""
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise CompletionParameterError(f"{where}field 'format' must be {FORMAT!r}")
        try:
            return cls(
                tuple(data["confidence"]), tuple(data["accuracy"]), int(data.get("samples", 0))
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise CompletionParameterError(f"{where}not an intent calibration ({exc})") from None

    def save(self, path: str | Path) -> None:
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> IntentCalibration:
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CompletionParameterError(f"{path}: not a readable calibration ({exc})") from None
        return cls.from_dict(data, path)


def isotonic(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The non-decreasing sequence closest to ``values`` in weighted least squares (PAV)."""
    blocks: list[list[float]] = []  # [mean, weight, count]
    for v, w in zip(np.asarray(values, float), np.asarray(weights, float), strict=True):
        blocks.append([v, w, 1])
        while len(blocks) > 1 and blocks[-2][0] > blocks[-1][0]:
            v2, w2, n2 = blocks.pop()
            v1, w1, n1 = blocks.pop()
            blocks.append([(v1 * w1 + v2 * w2) / (w1 + w2), w1 + w2, n1 + n2])
    return np.concatenate([np.full(int(n), m) for m, _, n in blocks])
