"""Trajectory predictors: shapes, learning a synthetic family, baselines, metric, folds, curve."""

from __future__ import annotations

import numpy as np
import pytest

from modeswitch.errors import ModeswitchError
from modeswitch.trajectory import (
    ClassMeanTemplate,
    ConstantVelocity,
    PredictorConfig,
    ProMPBaseline,
    TrajectoryPredictor,
    cross_validate,
    kfold_splits,
    prefix_cases,
    rrmse,
    rrmse_curve,
)
from modeswitch.trajectory.features import rebuild_remainder, select_channels
from modeswitch.trajectory.synthetic import synthetic_dataset

FAST = {"max_epochs": 60, "patience": 15, "prefixes_per_episode": 6, "learning_rate": 3e-3}


@pytest.fixture(scope="module")
def data():
    return synthetic_dataset(n_per_class=16, seed=3)


@pytest.fixture(scope="module")
def fitted(data):
    return TrajectoryPredictor(arch="lstm", **FAST).fit(
        data.subset(range(0, len(data), 2)), progress=False
    )


def _test_rrmse(predictor, data, fraction):
    held_out = np.arange(1, len(data), 2)
    cases = prefix_cases(data, held_out, fraction, predictor.channels_)
    predicted = predictor.predict_many(cases.prefixes, cases.labels, cases.horizons)
    return np.mean(
        [rrmse(p, t, s) for p, t, s in zip(predicted, cases.remainders, cases.scales, strict=True)]
    )


def test_prediction_shapes_and_derived_rates(fitted, data):
    episode = data.episodes[1]
    assert fitted.channels_ == ("q1", "q2", "q3")
    out = fitted.predict(episode.k[:, :40], episode.label, horizon=25)
    assert out.shape == (3, 25) and out.dtype == np.float64
    estimated = fitted.predict(episode.k[:, :40], episode.label)
    assert estimated.shape[0] == 3 and estimated.shape[1] >= 1
    kin = fitted.predict_kinematics(episode.k[:, :40], episode.label, horizon=25)
    assert set(kin) == {f"{k}{i}" for k in "qva" for i in (1, 2, 3)}
    np.testing.assert_allclose(kin["v1"][1:-1], np.gradient(kin["q1"], 0.01)[1:-1], rtol=1e-9)


def test_lstm_and_cnn_fit_far_better_than_constant_velocity(fitted, data):
    train = data.subset(range(0, len(data), 2))
    cnn = TrajectoryPredictor(arch="cnn", **FAST).fit(train, progress=False)
    cv = ConstantVelocity().fit(train)
    for fraction in (0.5, 0.7):
        baseline = _test_rrmse(cv, data, fraction)
        assert _test_rrmse(fitted, data, fraction) < baseline / 4
        assert _test_rrmse(cnn, data, fraction) < baseline / 4


def test_training_is_deterministic(data):
    small = data.subset(range(0, 24))
    config = PredictorConfig(arch="cnn", max_epochs=3, patience=3, seed=7)
    a = TrajectoryPredictor(config).fit(small, progress=False)
    b = TrajectoryPredictor(config).fit(small, progress=False)
    assert a.history_.val_loss == b.history_.val_loss
    prefix = small.episodes[0].k[:, :30]
    np.testing.assert_array_equal(a.predict(prefix, "a", 10), b.predict(prefix, "a", 10))


def test_template_and_promp_baselines_use_the_class_shape(data):
    train = data.subset(range(0, len(data), 2))
    cv = _test_rrmse(ConstantVelocity().fit(train), data, 0.5)
    assert _test_rrmse(ClassMeanTemplate().fit(train), data, 0.5) < cv / 2
    assert _test_rrmse(ProMPBaseline().fit(train), data, 0.5) < cv / 2


def test_estimated_horizon_beats_the_mean_length_guess(fitted, data):
    held_out = np.arange(1, len(data), 2)
    cases = prefix_cases(data, held_out, 0.6, fitted.channels_)
    estimate = fitted.estimate_horizon(cases.prefixes, cases.labels)
    error = np.mean(np.abs(estimate - cases.horizons))
    prefix_len = cases.lengths - cases.horizons
    guess = np.maximum(fitted.templates_.mean_length[cases.labels] - prefix_len, 1)
    assert error < 0.8 * np.mean(np.abs(guess - cases.horizons))


def test_rrmse_is_scale_free_and_zero_for_a_perfect_prediction():
    rng = np.random.default_rng(0)
    true = rng.normal(size=(2, 50))
    noisy = true + 0.1
    scale = np.ptp(true, axis=1)
    assert rrmse(true, true, scale) == 0.0
    value = rrmse(noisy, true, scale)
    assert rrmse(noisy * 1000, true * 1000, scale * 1000) == pytest.approx(value)
    assert value == pytest.approx(100 * np.mean(0.1 / scale))
    # A short prediction holds its last value; a long one is cut.
    assert rrmse(true[:, :10], true, scale) > 0
    assert rrmse(np.concatenate([true, true], axis=1), true, scale) == 0.0


def test_rebuilt_remainder_starts_at_the_last_value_and_hits_the_points():
    offsets = np.array([[1.0, 2.0, 3.0, 4.0]])
    out = rebuild_remainder(offsets, np.array([10.0]), horizon=8)
    assert out.shape == (1, 8)
    np.testing.assert_allclose(out[0, [1, 3, 5, 7]], [11, 12, 13, 14])


def test_kfold_splits_partition_the_episodes_by_class():
    labels = np.repeat([0, 1, 2], 10)
    splits = kfold_splits(labels, 5, seed=1)
    tests = np.concatenate([t for _, t in splits])
    assert sorted(tests.tolist()) == list(range(30))
    for train, test in splits:
        assert not set(train) & set(test)
        assert np.bincount(labels[test]).tolist() == [2, 2, 2]
    assert [t.tolist() for _, t in splits] == [t.tolist() for _, t in kfold_splits(labels, 5, 1)]


def test_cross_validation_reports_the_table_and_the_curve(data):
    fits = []
    results = cross_validate(
        data,
        {"constant_velocity": ConstantVelocity, "class_template": ClassMeanTemplate},
        folds=3,
        seed=0,
        progress=False,
        on_fit=lambda name, test, p: fits.append((name, test.tolist(), p)),
    )
    assert [(n, t) for n, t, _ in fits][::2] == [
        ("constant_velocity", t.tolist()) for _, t in kfold_splits(data.labels, 3, 0)
    ]
    assert all(isinstance(p, ClassMeanTemplate) for n, _, p in fits if n == "class_template")
    m = results["methods"]["class_template"]
    assert len(m["test_rrmse_pct"]) == 5 and len(m["train_rrmse_pct_std"]) == 5
    assert m["test_rrmse_pct"][-1] < m["test_rrmse_pct"][0]
    curve = rrmse_curve(results, "class_template")
    assert set(curve) == {"name", "mapping", "observation_pct", "error_mean", "error_std", "source"}
    assert curve["mapping"] == "rrmse" and curve["observation_pct"][-1] == 100
    assert curve["error_mean"][-1] == 0.0
    assert curve["error_mean"][4] == pytest.approx(m["test_rrmse_pct"][0] / 100, abs=1e-5)


def test_bad_parameters_and_inputs_are_rejected(fitted, data):
    with pytest.raises(ModeswitchError, match="arch"):
        PredictorConfig(arch="gru")
    with pytest.raises(ModeswitchError, match="batch_size"):
        TrajectoryPredictor(batch_size=0)
    with pytest.raises(ModeswitchError, match="not in the data set"):
        select_channels(data.channels, ["q9"])
    with pytest.raises(ModeswitchError, match=r"channels \['q1'\] are named twice"):
        select_channels(data.channels, ["q1", "q1"])
    with pytest.raises(ModeswitchError, match="shape"):
        fitted.predict(np.zeros((2, 10)), "a", 5)
    with pytest.raises(ModeswitchError, match="label"):
        fitted.predict(data.episodes[0].k[:, :10], "z", 5)
    with pytest.raises(ModeswitchError, match="not fitted"):
        TrajectoryPredictor().predict(data.episodes[0].k[:, :10], "a", 5)
    # each message says what was expected; an even kernel would not keep the prefix's length
    for bad, expected in (
        ({"arch": "cnn", "kernel_size": 4}, r"kernel_size = 4, expected >= 1, and odd for the CNN"),
        ({"output_points": 32.5}, "output_points = 32.5, expected a whole number"),
        ({"hidden": -1}, r"hidden = -1, expected in \[1, 8192\]"),
        ({"horizon_scaling": float("nan")}, r"horizon_scaling = nan, expected in \[0, 1\]"),
    ):
        with pytest.raises(ModeswitchError, match=expected):
            PredictorConfig(**bad)
    PredictorConfig(arch="lstm", kernel_size=4, prefix_points=4, recent_slots=0)  # no kernel
    # one episode per class leaves nothing to stop early on
    with pytest.raises(ModeswitchError, match=r"the validation split .* is empty"):
        TrajectoryPredictor(max_epochs=1).fit(synthetic_dataset(n_per_class=1, seed=0))


def test_cross_validation_on_two_processes_equals_the_serial_run(data):
    from functools import partial

    config = PredictorConfig(
        hidden=8, max_epochs=2, prefix_points=12, recent_slots=4, output_points=8
    )
    methods = {"lstm": partial(TrajectoryPredictor, config)}
    kept = {}

    def keep(workers):
        return lambda name, test, p: kept.setdefault(workers, []).append(
            p.predict(data[int(test[0])].k[:, :20], data[int(test[0])].label, 5)
        )

    serial = cross_validate(data, methods, folds=2, seed=0, progress=False, on_fit=keep(1))
    parallel = cross_validate(
        data, methods, folds=2, seed=0, progress=False, on_fit=keep(2), workers=2
    )
    for name in ("test_rrmse_pct", "train_rrmse_pct", "estimated_test_rrmse_pct"):
        assert serial["methods"]["lstm"][name] == parallel["methods"]["lstm"][name]
    for a, b in zip(kept[1], kept[2], strict=True):  # on_fit saw the same predictors
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)
