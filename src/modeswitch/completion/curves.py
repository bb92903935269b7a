"""Error probability against observation fraction: eps_c(x) from intent, eps_t(x) from trajectory.

JSON schema (one object per file; unknown keys are ignored)::

    {"name": "eps_c" | "eps_t",
     "mapping": "rrmse" | "executed" | ...,   optional, how the errors were obtained
     "observation_pct": [10, 20, ...],        strictly increasing, each in [0, 100]
     "error_mean": [0.4, 0.2, ...],           one per point, each in [0, 1]
     "error_std": [0.05, 0.03, ...],          optional, one per point, each >= 0
     "source": "runs/quick/intent/...",       optional, free text}

Between measured points the curve is linear in x; outside them it is clamped to the first and
last measured value (so a curve measured from 10 % returns its 10 % value at x = 0.05).
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from modeswitch.atomic import write_json
from modeswitch.completion._validation import (
    CompletionParameterError,
    scalar_or_array,
    unit_interval,
)
from modeswitch.errors import DataError

CURVE_NAMES = ("eps_c", "eps_t")


@dataclass(frozen=True, eq=False)
class ErrorCurve:
    """A measured error curve; call it with observation fractions x in [0, 1]."""

    name: str
    observation_pct: np.ndarray
    error_mean: np.ndarray
    error_std: np.ndarray | None = None
    mapping: str | None = None
    source: str | None = None

    def __post_init__(self) -> None:
        checked = _validated(self._raw(), path=None)
        for field, value in checked.items():
            object.__setattr__(self, field, value)

    def _raw(self) -> dict[str, Any]:
        return {
            key: getattr(self, key)
            for key in ("name", "observation_pct", "error_mean", "error_std", "mapping", "source")
        }

    def __call__(self, observation_fraction: ArrayLike) -> np.ndarray | np.float64:
        """Mean error at each observation fraction (linear between points, clamped outside)."""
        return self._interpolate(observation_fraction, self.error_mean)

    def std_at(self, observation_fraction: ArrayLike) -> np.ndarray | np.float64:
        """Standard deviation of the error at each fraction, interpolated like the mean."""
        if self.error_std is None:
            raise CompletionParameterError(f"error curve {self.name!r} has no error_std")
        return self._interpolate(observation_fraction, self.error_std)

    def _interpolate(self, observation_fraction: ArrayLike, values: np.ndarray):
        x = unit_interval("observation_fraction", observation_fraction)
        return scalar_or_array(np.interp(100.0 * x, self.observation_pct, values))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ErrorCurve):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name}
        if self.mapping is not None:
            out["mapping"] = self.mapping
        out["observation_pct"] = self.observation_pct.tolist()
        out["error_mean"] = self.error_mean.tolist()
        if self.error_std is not None:
            out["error_std"] = self.error_std.tolist()
        if self.source is not None:
            out["source"] = self.source
        return out

    @classmethod
    def from_dict(cls, data: Any, *, path: str | Path | None = None) -> ErrorCurve:
        """Build from a parsed JSON object; a bad field raises DataError naming path and field."""
        if not isinstance(data, Mapping):
            raise DataError(path, f"expected a JSON object, got {type(data).__name__}")
        missing = [k for k in ("name", "observation_pct", "error_mean") if k not in data]
        if missing:
            raise DataError(path, "required field is missing", field=missing[0])
        checked = _validated(
            {
                k: data.get(k)
                for k in ("name", "observation_pct", "error_mean", "error_std", "mapping", "source")
            },
            path,
        )
        return cls(**checked)

    def save(self, path: str | Path) -> None:
        """Write the curve as JSON, atomically."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> ErrorCurve:
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise DataError(path, "error-curve file not found") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise DataError(path, f"cannot read the error-curve file: {exc}") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise DataError(path, f"not valid JSON: {exc}") from None
        return cls.from_dict(data, path=path)

    @classmethod
    def from_accuracy(
        cls,
        observation_pct: Sequence[float],
        accuracy_mean: Sequence[float],
        accuracy_std: Sequence[float] | None = None,
        *,
        source: str | None = None,
    ) -> ErrorCurve:
        """eps_c(x) = 1 - accuracy(x) from an intention recogniser's accuracy curve."""
        mean = 1.0 - np.asarray(accuracy_mean, dtype=float)
        std = None if accuracy_std is None else np.asarray(accuracy_std, dtype=float)
        return cls("eps_c", np.asarray(observation_pct, dtype=float), mean, std, source=source)


def _validated(raw: Mapping[str, Any], path: str | Path | None) -> dict[str, Any]:
    name = raw["name"]
    if name not in CURVE_NAMES:
        raise DataError(path, f"expected one of {list(CURVE_NAMES)}, got {name!r}", field="name")
    pct = _number_array(raw["observation_pct"], "observation_pct", path, None)
    _expect(pct.size > 0, path, "observation_pct", "needs at least one point")
    _expect(
        bool(np.all((pct >= 0) & (pct <= 100))),
        path,
        "observation_pct",
        f"each value must lie in [0, 100], got {pct.tolist()}",
    )
    _expect(
        bool(np.all(np.diff(pct) > 0)),
        path,
        "observation_pct",
        f"must be strictly increasing, got {pct.tolist()}",
    )
    mean = _number_array(raw["error_mean"], "error_mean", path, pct.size)
    _expect(
        bool(np.all((mean >= 0) & (mean <= 1))),
        path,
        "error_mean",
        f"each value must lie in [0, 1], got {mean.tolist()}",
    )
    std = None
    if raw.get("error_std") is not None:
        std = _number_array(raw["error_std"], "error_std", path, pct.size)
        _expect(
            bool(np.all(std >= 0)),
            path,
            "error_std",
            f"each value must be >= 0, got {std.tolist()}",
        )
    out = {"name": name, "observation_pct": pct, "error_mean": mean, "error_std": std}
    for key in ("mapping", "source"):
        value = raw.get(key)
        _expect(
            value is None or isinstance(value, str),
            path,
            key,
            f"must be a string when given, got {value!r}",
        )
        out[key] = value
    return out


def _number_array(value: Any, field: str, path: str | Path | None, size: int | None) -> np.ndarray:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    _expect(
        isinstance(value, Sequence) and not isinstance(value, str),
        path,
        field,
        f"expected a list of numbers, got {value!r}",
    )
    ok = all(
        isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) for v in value
    )
    _expect(ok, path, field, f"expected finite numbers only, got {list(value)!r}")
    if size is not None:
        _expect(
            len(value) == size,
            path,
            field,
            f"expected {size} values (one per observation_pct), got {len(value)}",
        )
    array = np.array(value, dtype=float)
    array.setflags(write=False)
    return array


def _expect(ok: bool, path: str | Path | None, field: str, problem: str) -> None:
    if not ok:
        raise DataError(path, problem, field=field)
