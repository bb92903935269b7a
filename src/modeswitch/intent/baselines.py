"""Baselines for the benchmark, from aeon (an optional dependency, imported lazily).

Every baseline is trained on the training fold and tested on the held-out episodes' prefixes of
ceil(x L / 100) slots (x = 10 %, ..., 100 % of each episode's own length L), z-normalised with the
training fold's channel statistics: the same folds and prefixes as our recogniser. Two protocols:

Streaming protocol (the information our recogniser has: the prefix, in raw 10 ms slots, but not
what fraction of the task it is; one model for every prefix length):

- ``minirocket``: one MiniRocket classifier trained on ``prefixes_per_episode`` prefixes of every
  training episode, cut at fractions drawn uniformly from [5 %, 100 %] (seeded: the prefixes a
  streaming recogniser meets, as our recogniser is trained), each padded with its last value to a
  common length.
- ``minirocket_grid``: the same classifier trained on the prefixes at exactly the evaluated
  observation percentages. The padding shows the prefix length n, and a classifier that only
  ever saw n = x L at x on the grid learns which (n, shape) pairs occur there: a reference that
  knows the evaluation grid, not a streaming method.
- ``dtw_1nn``: 1-nearest neighbour with (dependent, multivariate) DTW, Sakoe-Chiba window 10 %,
  between a held-out prefix of n slots and the first n slots of every training episode (every
  ``dtw_stride``-th slot of both, documented in the result).

Per-percentage protocol (a reference that also knows the fraction x: one classifier per
observation percentage; aeon's early classifiers need equal-length series, so each prefix is
linearly resampled to m_x = ceil(x M / 100) points, M = ``points``):

- ``minirocket_per_pct``: MiniRocket per observation percentage;
- ``dtw_1nn_per_pct``: 1-NN DTW (window 10 %) per observation percentage;
- ``early_threshold_per_pct``: aeon's ProbabilityThresholdEarlyClassifier with MiniRocket +
  logistic regression at the same classification points, trained on the whole episodes resampled
  to M points (its estimator at point m_x sees their first m_x points, all inside the x % prefix).
  At x it reports the decision it committed to at the first point where its probability reached
  the threshold; before any commitment, its forced prediction at x.
- ``teaser_per_pct``: aeon's TEASER (Schafer and Leser 2020: a one-class SVM per point decides
  whether to trust the estimator, two consecutive agreeing decisions commit) with the same
  MiniRocket + logistic regression estimator and classification points; reported the same way.

Resampling a prefix of x % to a number of points proportional to x tells the classifier how far
through the task it is (a letter written slowly and a short letter cut at 10 % look different):
information a streaming recogniser does not have.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from modeswitch.data import Dataset
from modeswitch.errors import ModeswitchError
from modeswitch.intent.evaluate import prefix_lengths
from modeswitch.intent.model import channel_statistics
from modeswitch.intent.train import TrainingConfig

STREAMING_BASELINES = ("minirocket", "dtw_1nn")
GRID_BASELINES = ("minirocket_grid",)
PER_PCT_BASELINES = (
    "minirocket_per_pct",
    "dtw_1nn_per_pct",
    "early_threshold_per_pct",
    "teaser_per_pct",
)
BASELINES = STREAMING_BASELINES + GRID_BASELINES + PER_PCT_BASELINES
PREFIXES_PER_EPISODE = 10


def require_aeon() -> Any:
    try:
        import aeon
    except ImportError:
        raise ModeswitchError(
            "the baselines need aeon: pip install aeon==1.6.0 (see docs/intent.md)"
        ) from None
    return aeon


def resample(series: np.ndarray, points: int) -> np.ndarray:
    """Linear resampling of (channels, n) onto ``points`` evenly spaced times spanning it."""
    n = series.shape[1]
    if n == 1:
        return np.repeat(series, points, axis=1)
    src = np.linspace(0.0, 1.0, n)
    dst = np.linspace(0.0, 1.0, points)
    return np.stack([np.interp(dst, src, ch) for ch in series])


def prefix_sets(
    dataset: Dataset,
    mean: np.ndarray,
    std: np.ndarray,
    observation_pct: Sequence[float],
    points: int,
) -> list[np.ndarray]:
    """Per observation percentage: (cases, channels, m_x) resampled, normalised prefixes."""
    cuts = prefix_lengths(dataset.lengths, observation_pct)
    out = []
    for j, pct in enumerate(observation_pct):
        m = max(3, int(np.ceil(pct * points / 100 - 1e-9)))
        out.append(
            np.stack(
                [
                    resample((e.k[:, : cuts[i, j]] - mean[:, None]) / std[:, None], m)
                    for i, e in enumerate(dataset.episodes)
                ]
            ).astype(np.float64)
        )
    return out


def evaluate_baseline(
    name: str,
    train: Dataset,
    test: Dataset,
    observation_pct: Sequence[float],
    points: int,
    seed: int,
    dtw_window: float = 0.1,
    dtw_stride: int = 1,
) -> np.ndarray:
    """Accuracy per observation percentage of one baseline trained on ``train``."""
    require_aeon()
    if name not in BASELINES:
        raise ModeswitchError(f"unknown baseline {name!r}; choose from {list(BASELINES)}")
    X, lengths = train.padded(np.float32)
    mean, std = channel_statistics(X, lengths)
    if name in ("early_threshold_per_pct", "teaser_per_pct"):
        return _early_classifier(name, train, test, mean, std, observation_pct, points, seed)
    if name in ("minirocket", "minirocket_grid"):
        train_cuts = (
            prefix_lengths(train.lengths, observation_pct)
            if name == "minirocket_grid"
            else random_prefix_lengths(train.lengths, PREFIXES_PER_EPISODE, seed)
        )
        return _minirocket_pooled(train, test, mean, std, train_cuts, observation_pct, seed)
    if name == "dtw_1nn":
        return _dtw_prefix(train, test, mean, std, observation_pct, dtw_window, dtw_stride)
    train_sets = prefix_sets(train, mean, std, observation_pct, points)
    test_sets = prefix_sets(test, mean, std, observation_pct, points)
    acc = []
    for x_train, x_test in zip(train_sets, test_sets, strict=True):
        clf = _classifier(name, seed, dtw_window).fit(x_train, train.labels)
        acc.append(float(np.mean(clf.predict(x_test) == test.labels)))
    return np.array(acc)


def random_prefix_lengths(
    lengths: np.ndarray, per_episode: int, seed: int, min_fraction: float | None = None
) -> np.ndarray:
    """(cases, per_episode) prefix lengths at fractions drawn uniformly from [min_fraction, 1]
    (default: the shortest prefix our recogniser trains on)."""
    if min_fraction is None:
        min_fraction = TrainingConfig().min_prefix_fraction
    rng = np.random.default_rng(seed)
    fractions = rng.uniform(min_fraction, 1.0, (len(lengths), per_episode))
    return np.clip(np.ceil(fractions * lengths[:, None]).astype(np.int64), 1, lengths[:, None])


def _normalised(dataset: Dataset, mean: np.ndarray, std: np.ndarray) -> list[np.ndarray]:
    return [(e.k - mean[:, None]) / std[:, None] for e in dataset.episodes]


def padded_prefixes(series: list[np.ndarray], cuts: np.ndarray, length: int) -> np.ndarray:
    """(cases * percentages, channels, length): each prefix padded with its last value."""
    out = np.empty((cuts.size, series[0].shape[0], length), dtype=np.float32)
    row = 0
    for s, row_cuts in zip(series, cuts, strict=True):
        for n in row_cuts:
            out[row, :, :n] = s[:, :n]
            out[row, :, n:] = s[:, n - 1 : n]
            row += 1
    return out


def _minirocket_pooled(
    train: Dataset,
    test: Dataset,
    mean: np.ndarray,
    std: np.ndarray,
    train_cuts: np.ndarray,
    observation_pct: Sequence[float],
    seed: int,
) -> np.ndarray:
    from aeon.classification.convolution_based import MiniRocketClassifier

    test_cuts = prefix_lengths(test.lengths, observation_pct)
    length = int(max(train_cuts.max(), test_cuts.max()))
    x_train = padded_prefixes(_normalised(train, mean, std), train_cuts, length)
    y_train = np.repeat(train.labels, train_cuts.shape[1])
    clf = MiniRocketClassifier(random_state=seed).fit(x_train, y_train)
    del x_train
    x_test = padded_prefixes(_normalised(test, mean, std), test_cuts, length)
    predicted = clf.predict(x_test).reshape(len(test), len(observation_pct))
    return (predicted == test.labels[:, None]).mean(axis=0)


def _dtw_prefix(
    train: Dataset,
    test: Dataset,
    mean: np.ndarray,
    std: np.ndarray,
    observation_pct: Sequence[float],
    window: float,
    stride: int,
) -> np.ndarray:
    from aeon.distances import dtw_pairwise_distance

    train_series = [s[:, ::stride].copy() for s in _normalised(train, mean, std)]
    test_series = _normalised(test, mean, std)
    cuts = prefix_lengths(test.lengths, observation_pct)
    correct = np.zeros(cuts.shape, dtype=bool)
    for i, series in enumerate(test_series):
        for j, n in enumerate(cuts[i]):
            prefix = np.ascontiguousarray(series[:, :n:stride], dtype=np.float64)
            m = prefix.shape[1]
            # contiguous float64 copies: numba compiles one signature for every list
            candidates = [np.ascontiguousarray(t[:, :m], dtype=np.float64) for t in train_series]
            distances = dtw_pairwise_distance([prefix], candidates, window=window)[0]
            correct[i, j] = train.labels[int(np.argmin(distances))] == test.labels[i]
    return correct.mean(axis=0)


def _classifier(name: str, seed: int, dtw_window: float) -> Any:
    if name == "minirocket_per_pct":
        from aeon.classification.convolution_based import MiniRocketClassifier

        return MiniRocketClassifier(random_state=seed)
    if name == "dtw_1nn_per_pct":
        from aeon.classification.distance_based import KNeighborsTimeSeriesClassifier

        return KNeighborsTimeSeriesClassifier(
            n_neighbors=1, distance="dtw", distance_params={"window": dtw_window}
        )
    raise ModeswitchError(f"{name!r} is not a per-percentage classifier")


def _early_classifier(
    name: str,
    train: Dataset,
    test: Dataset,
    mean: np.ndarray,
    std: np.ndarray,
    observation_pct: Sequence[float],
    points: int,
    seed: int,
) -> np.ndarray:
    from aeon.classification.convolution_based import MiniRocketClassifier
    from aeon.classification.early_classification import (
        TEASER,
        ProbabilityThresholdEarlyClassifier,
    )
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    def whole(dataset: Dataset) -> np.ndarray:
        return np.stack(
            [resample((e.k - mean[:, None]) / std[:, None], points) for e in dataset.episodes]
        )

    cps = [max(3, int(np.ceil(p * points / 100 - 1e-9))) for p in observation_pct]
    estimator = MiniRocketClassifier(
        random_state=seed,
        estimator=make_pipeline(StandardScaler(), LogisticRegression(C=0.1, max_iter=2000)),
    )
    early = TEASER if name == "teaser_per_pct" else ProbabilityThresholdEarlyClassifier
    clf = early(estimator=estimator, classification_points=cps, random_state=seed)
    clf.fit(whole(train), train.labels)
    # The first m_x points of the resampled episode lie inside its first x % (no peeking ahead).
    x_test = whole(test)
    acc = []
    for cp in cps:
        probas, accepted = clf.predict_proba(x_test[:, :, :cp])
        index = clf._classification_point_dictionary[cp]
        forced = clf.estimators_[index].predict(x_test[:, :, :cp])
        committed = clf.classes_[np.argmax(probas, axis=1)]
        answer = np.where(accepted, committed, forced)
        acc.append(float(np.mean(answer == test.labels)))
    return np.array(acc)
