"""One stratified split for the recogniser and the trajectory predictor, each with its old rule
for small classes: the same indices as the two functions it replaced, for every case tried."""

import numpy as np
import pytest

from modeswitch.data.splits import held_out_count, stratified_split


def intent_split_before(labels, fraction, rng):  # intent/train.py before #18
    val = []
    for c in np.unique(labels):
        members = rng.permutation(np.flatnonzero(labels == c))
        n_val = round(fraction * len(members)) if len(members) >= 2 else 0
        if fraction > 0 and len(members) >= 2:
            n_val = max(1, n_val)
        val.extend(members[:n_val].tolist())
    val_idx = np.array(sorted(val), dtype=np.int64)
    return np.setdiff1d(np.arange(len(labels)), val_idx), val_idx


def trajectory_split_before(labels, fraction, rng):  # trajectory/train.py before #18
    held = []
    for c in np.unique(labels):
        members = rng.permutation(np.flatnonzero(labels == c))
        n_held = round(fraction * len(members))
        if len(members) >= 2:
            n_held = min(max(n_held, 1), len(members) - 1)
        held.extend(members[:n_held].tolist())
    held_arr = np.array(sorted(held), dtype=np.int64)
    return np.setdiff1d(np.arange(len(labels)), held_arr), held_arr


CLASS_SIZES = [(1,), (2,), (1, 2, 3), (5, 1, 8), (40, 40, 40, 40), (3, 7, 2, 1)]
FRACTIONS = [0.0, 0.1, 0.15, 0.25, 0.5, 0.6, 0.75, 0.9, 0.99]


@pytest.mark.parametrize("sizes", CLASS_SIZES)
@pytest.mark.parametrize(
    ("keep_one", "before"), [(False, intent_split_before), (True, trajectory_split_before)]
)
def test_each_rule_gives_the_indices_its_old_function_gave(sizes, keep_one, before):
    labels = np.random.default_rng(7).permutation(np.repeat(np.arange(len(sizes)), sizes))
    for fraction in FRACTIONS:
        for seed in range(3):
            new = stratified_split(labels, fraction, np.random.default_rng(seed), keep_one=keep_one)
            old = before(labels, fraction, np.random.default_rng(seed))
            np.testing.assert_array_equal(new[0], old[0])
            np.testing.assert_array_equal(new[1], old[1])


def test_the_rules_differ_at_the_edges():
    # a class of one member: never held out by the recogniser's rule, rounded by the other's
    assert (held_out_count(1, 0.6, keep_one=False), held_out_count(1, 0.6, keep_one=True)) == (0, 1)
    # a small class at a large fraction: the predictor's rule keeps one member
    assert (held_out_count(2, 0.8, keep_one=False), held_out_count(2, 0.8, keep_one=True)) == (2, 1)
    # no fraction: the recogniser's rule holds none out, the predictor's still one
    assert (held_out_count(5, 0.0, keep_one=False), held_out_count(5, 0.0, keep_one=True)) == (0, 1)


def test_the_split_is_a_partition_stratified_by_class():
    labels = np.repeat(np.arange(4), 20)
    kept, held = stratified_split(labels, 0.25, np.random.default_rng(0))
    assert sorted([*kept, *held]) == list(range(80))
    assert np.bincount(labels[held]).tolist() == [5, 5, 5, 5]
