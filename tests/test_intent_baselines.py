"""The baselines' inputs: the same prefixes as the recogniser, resampled (no aeon needed here)."""

from __future__ import annotations

import numpy as np
import pytest

from modeswitch.data import Dataset, Episode
from modeswitch.intent.baselines import (
    evaluate_baseline,
    prefix_sets,
    random_prefix_lengths,
    resample,
)


def test_resample_keeps_end_points_and_linear_shapes() -> None:
    series = np.stack([np.arange(11.0), 2.0 * np.arange(11.0)])
    out = resample(series, 6)
    np.testing.assert_allclose(out, [[0, 2, 4, 6, 8, 10], [0, 4, 8, 12, 16, 20]])
    assert resample(np.ones((1, 1)), 4).shape == (1, 4)


def test_prefix_sets_only_see_the_prefix_and_have_equal_lengths() -> None:
    episodes = [
        Episode(
            label="x",
            k=np.arange(n, dtype=float)[None, :] * np.ones((2, 1)),
            t=0.01 * np.arange(n),
            slot_period_s=0.01,
        )
        for n in (20, 40)
    ]
    data = Dataset(episodes, ("u", "v"), ("x",))
    sets = prefix_sets(data, np.zeros(2), np.ones(2), (10, 50, 100), points=10)
    assert [s.shape for s in sets] == [(2, 2, 3), (2, 2, 5), (2, 2, 10)]
    # a 50 % prefix of 20 slots ends at slot 9, of 40 slots at slot 19: never later
    np.testing.assert_allclose(sets[1][:, 0, -1], [9.0, 19.0])
    np.testing.assert_allclose(sets[2][:, 0, -1], [19.0, 39.0])


def test_random_prefix_lengths_are_seeded_and_inside_each_episode() -> None:
    lengths = np.array([20, 200, 37])
    cuts = random_prefix_lengths(lengths, 50, seed=3)
    assert cuts.shape == (3, 50)
    np.testing.assert_array_equal(cuts, random_prefix_lengths(lengths, 50, seed=3))
    assert (cuts >= 1).all() and (cuts <= lengths[:, None]).all()
    assert (cuts >= np.ceil(0.05 * lengths[:, None])).all()
    # not the evaluation grid: many different lengths per episode
    assert len(np.unique(cuts[1])) > 20


def _two_class_data(n: int = 24, length: int = 60) -> Dataset:
    rng = np.random.default_rng(0)
    episodes = []
    for i in range(n):
        sign = 1.0 if i % 2 else -1.0
        t = np.linspace(0, 1, length)
        k = np.stack([sign * t + 0.05 * rng.standard_normal(length), t])
        episodes.append(
            Episode(label="ab"[i % 2], k=k, t=0.01 * np.arange(length), slot_period_s=0.01)
        )
    return Dataset(episodes, ("u", "v"), ("a", "b"))


@pytest.mark.parametrize("name", ["early_threshold_per_pct", "teaser_per_pct", "minirocket"])
def test_aeon_baselines_learn_an_easy_problem(name: str) -> None:
    pytest.importorskip("aeon")
    data = _two_class_data()
    train, test = data.subset(np.arange(16)), data.subset(np.arange(16, 24))
    acc = evaluate_baseline(name, train, test, (20, 60, 100), points=50, seed=0)
    assert acc.shape == (3,)
    assert acc[-1] == 1.0
