"""The baselines' inputs: the same prefixes as the recogniser, resampled (no aeon needed here)."""

from __future__ import annotations

import numpy as np

from modeswitch.data import Dataset, Episode
from modeswitch.intent.baselines import prefix_sets, resample


def test_resample_keeps_end_points_and_linear_shapes() -> None:
    series = np.stack([np.arange(11.0), 2.0 * np.arange(11.0)])
    out = resample(series, 6)
    np.testing.assert_allclose(out, [[0, 2, 4, 6, 8, 10], [0, 4, 8, 12, 16, 20]])
    assert resample(np.ones((1, 1)), 4).shape == (1, 4)


def test_prefix_sets_only_see_the_prefix_and_have_equal_lengths() -> None:
    episodes = [Episode(label="x", k=np.arange(n, dtype=float)[None, :] * np.ones((2, 1)),
                        t=0.01 * np.arange(n), slot_period_s=0.01) for n in (20, 40)]
    data = Dataset(episodes, ("u", "v"), ("x",))
    sets = prefix_sets(data, np.zeros(2), np.ones(2), (10, 50, 100), points=10)
    assert [s.shape for s in sets] == [(2, 2, 3), (2, 2, 5), (2, 2, 10)]
    # a 50 % prefix of 20 slots ends at slot 9, of 40 slots at slot 19: never later
    np.testing.assert_allclose(sets[1][:, 0, -1], [9.0, 19.0])
    np.testing.assert_allclose(sets[2][:, 0, -1], [19.0, 39.0])
