"""The intention recogniser: learning, streaming equals batch, determinism, checks at the door."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from modeswitch.data import Dataset, Episode
from modeswitch.errors import ConfigError, ModeswitchError
from modeswitch.intent import (
    FCNConfig,
    IntentConfig,
    IntentConfigError,
    IntentRecogniser,
    TrainingConfig,
    accuracy_at_observation,
    cross_validate,
    prefix_lengths,
    stratified_folds,
)
from modeswitch.intent.network import Architecture, CausalFCN
from modeswitch.intent.train import SmallValidationWarning, prefix_loss

SMALL = IntentConfig(
    network=FCNConfig(filters=16, dense_units=16),
    training=TrainingConfig(batch_size=16, max_epochs=60, patience=10),
)


def curves(
    n_per_class: int = 20,
    n_classes: int = 3,
    n_channels: int = 4,
    seed: int = 0,
    lengths: tuple[int, int] = (40, 60),
    onset: float = 0.3,
) -> Dataset:
    """Noisy multichannel curves whose classes differ only after ``onset`` of each episode."""
    rng = np.random.default_rng(seed)
    episodes = []
    for c in range(n_classes):
        for _ in range(n_per_class):
            n = int(rng.integers(lengths[0], lengths[1] + 1))
            u = np.linspace(0.0, 1.0, n)
            base = np.stack([np.sin(2 * np.pi * (u + ch / n_channels)) for ch in range(n_channels)])
            bump = np.where(u > onset, np.sin(np.pi * (u - onset) / (1 - onset)), 0.0)
            signature = 2.0 * np.cos(np.arange(n_channels) * (c + 1))[:, None]
            k = base + bump[None, :] * signature + 0.3 * rng.standard_normal(base.shape)
            episodes.append(
                Episode(label=f"class{c}", k=k, t=0.01 * np.arange(n), slot_period_s=0.01)
            )
    return Dataset(
        episodes,
        tuple(f"ch{i}" for i in range(n_channels)),
        tuple(f"class{c}" for c in range(n_classes)),
    )


@pytest.fixture(scope="module")
def trained() -> IntentRecogniser:
    return IntentRecogniser(SMALL).fit(curves(), seed=0)


def test_learns_well_above_chance_once_classes_differ(trained: IntentRecogniser) -> None:
    test = curves(seed=1)
    acc = accuracy_at_observation(trained.belief_trajectories(test), test.labels, (20, 60, 100))
    assert acc[1] >= 0.9 and acc[2] >= 0.9  # chance is 1/3
    assert acc[0] < 0.7  # at 20 % the classes are identical: nothing to learn


def test_predict_proba_is_the_belief_at_the_prefix_end(trained: IntentRecogniser) -> None:
    test = curves(n_per_class=3, seed=2)
    X, lengths = test.padded()
    cut = np.maximum(1, lengths // 2)
    proba = trained.predict_proba(X, cut)
    beliefs = trained.belief_trajectories(test)
    np.testing.assert_allclose(
        proba, [b[n - 1] for b, n in zip(beliefs, cut, strict=True)], atol=1e-6
    )
    np.testing.assert_allclose(proba.sum(axis=1), 1.0, atol=1e-5)
    assert [len(b) for b in beliefs] == lengths.tolist()


@pytest.mark.parametrize(
    "kernels,dilations,window",
    [((8, 5, 3), (1, 1, 1), 0), ((3, 3), (2, 4), 0), ((8, 5, 3), (1, 1, 1), 16)],
)
def test_streaming_equals_batch_on_every_prefix(
    kernels: tuple[int, ...], dilations: tuple[int, ...], window: int
) -> None:
    data = curves(n_per_class=4, lengths=(30, 300))
    params = IntentConfig(
        network=FCNConfig(
            filters=16,
            dense_units=8,
            kernel_sizes=kernels,
            dilations=dilations,
            recent_window=window,
        ),
        training=TrainingConfig(max_epochs=2),
    )
    model = IntentRecogniser(params).fit(data, seed=3)
    X, lengths = data.padded()
    beliefs = model.belief_trajectories(data)
    stream = model.stream(len(data))
    worst = 0.0
    for t in range(X.shape[2]):
        out = stream.update(X[:, :, t])
        live = np.flatnonzero(lengths > t)
        worst = max(worst, float(np.abs(out[live] - np.stack([beliefs[i][t] for i in live])).max()))
    assert worst < 1e-5


def test_stream_reset_restarts_one_stream_only(trained: IntentRecogniser) -> None:
    data = curves(n_per_class=1)
    X, _ = data.padded()
    stream = trained.stream(2)
    for t in range(10):
        stream.update(np.stack([X[0, :, t], X[1, :, t]]))
    stream.reset(1)
    assert stream.slots_seen.tolist() == [10, 0]
    out = stream.update(np.stack([X[0, :, 10], X[1, :, 0]]))
    np.testing.assert_allclose(out[1], trained.belief_trajectories(X[1:2], [1])[0][0], atol=1e-5)
    np.testing.assert_allclose(out[0], trained.belief_trajectories(X[0:1], [11])[0][10], atol=1e-5)


def test_stream_reset_also_clears_the_recent_window() -> None:
    data = curves(n_per_class=2)
    params = IntentConfig(
        network=FCNConfig(filters=8, dense_units=8, recent_window=5),
        training=TrainingConfig(max_epochs=1),
    )
    model = IntentRecogniser(params).fit(data, seed=0)
    X, _ = data.padded()
    stream = model.stream(2)
    for t in range(23):  # stream 1 wraps its ring buffer several times, then restarts
        stream.update(np.stack([X[0, :, t], X[1, :, t]]))
    stream.reset(1)
    outs = [stream.update(np.stack([X[0, :, 23 + t], X[1, :, t]])) for t in range(12)]
    expected_1 = model.belief_trajectories(X[1:2], [12])[0]
    expected_0 = model.belief_trajectories(X[0:1], [35])[0][23:]
    np.testing.assert_allclose([o[1] for o in outs], expected_1, atol=1e-5)
    np.testing.assert_allclose([o[0] for o in outs], expected_0, atol=1e-5)


def test_same_seed_same_model_different_seed_different_model() -> None:
    data = curves(n_per_class=6)
    params = IntentConfig(
        network=FCNConfig(filters=8, dense_units=8),
        training=TrainingConfig(batch_size=8, max_epochs=3),
    )
    a = IntentRecogniser(params).fit(data, seed=5).predict_proba(data)
    b = IntentRecogniser(params).fit(data, seed=5).predict_proba(data)
    c = IntentRecogniser(params).fit(data, seed=6).predict_proba(data)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-4


def test_normalisation_is_fitted_on_the_training_data_only() -> None:
    data = curves(n_per_class=4)
    model = IntentRecogniser(
        IntentConfig(
            network=FCNConfig(filters=4, dense_units=4), training=TrainingConfig(max_epochs=1)
        )
    ).fit(data)
    slots = np.concatenate([e.k for e in data.episodes], axis=1)
    np.testing.assert_allclose(model.mean_, slots.mean(axis=1), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(model.std_, slots.std(axis=1), rtol=1e-4)


def test_cross_validation_folds_are_stratified_and_disjoint() -> None:
    labels = np.repeat([0, 1, 2], [10, 12, 8])
    folds = stratified_folds(labels, 5, seed=0)
    assert sorted(np.concatenate(folds).tolist()) == list(range(30))
    for fold in folds:
        assert np.bincount(labels[fold], minlength=3).min() >= 1
    with pytest.raises(ModeswitchError, match="folds"):
        stratified_folds(labels, 9, seed=0)


def test_cross_validate_reports_every_observation_length() -> None:
    data = curves(n_per_class=6, n_classes=2)
    params = IntentConfig(
        network=FCNConfig(filters=8, dense_units=8),
        training=TrainingConfig(batch_size=8, max_epochs=2),
    )
    result = cross_validate(data, params, folds=3, seed=0, progress=False)
    assert result.accuracy.shape == (3, 10)
    curve = result.error_curve()
    assert set(curve) == {"name", "observation_pct", "error_mean", "error_std", "source"}
    assert curve["name"] == "eps_c" and curve["observation_pct"][-1] == 100
    np.testing.assert_allclose(curve["error_mean"], 1 - result.accuracy.mean(axis=0), atol=1e-6)


def test_prefix_lengths_cut_each_episode_at_its_own_length() -> None:
    cuts = prefix_lengths(np.array([10, 331, 1]), (10, 50, 100))
    assert cuts.tolist() == [[1, 5, 10], [34, 166, 331], [1, 1, 1]]


def test_any_channel_and_class_count_works() -> None:
    data = curves(n_per_class=3, n_classes=5, n_channels=1, lengths=(8, 20))
    model = IntentRecogniser(
        IntentConfig(
            network=FCNConfig(filters=4, dense_units=4), training=TrainingConfig(max_epochs=1)
        )
    ).fit(data)
    assert model.predict_proba(data).shape == (15, 5)


@pytest.mark.parametrize(
    "X,lengths,message",
    [
        (np.zeros((2, 4)), None, "dimension"),
        (np.zeros((2, 3, 10)), None, "3 channels"),
        (np.full((1, 4, 10), np.nan), None, "NaN"),
        (np.zeros((2, 4, 10)), [5, 11], r"\[1, 10\]"),
        (np.zeros((2, 4, 10)), [5], "shape"),
        (np.zeros((2, 4, 10)), [2.5, 3], "integers"),
        (np.array([[["a"] * 10] * 4]), None, "real numbers"),
    ],
)
def test_bad_inputs_are_rejected_at_the_door(
    trained: IntentRecogniser, X: np.ndarray, lengths: list | None, message: str
) -> None:
    with pytest.raises(ModeswitchError, match=message):
        trained.predict_proba(X, lengths)


def test_nan_after_the_prefix_is_ignored(trained: IntentRecogniser) -> None:
    X = np.zeros((1, 4, 10), dtype=np.float32)
    X[0, :, 6:] = np.nan
    assert np.isfinite(trained.predict_proba(X, [6])).all()


def test_bad_stream_slots_are_rejected(trained: IntentRecogniser) -> None:
    stream = trained.stream(3)
    with pytest.raises(ModeswitchError, match=r"\(3, 4\)"):
        stream.update(np.zeros((3, 5)))
    with pytest.raises(ModeswitchError, match="NaN"):
        stream.update(np.full((3, 4), np.inf))
    with pytest.raises(ModeswitchError, match="stream_index"):
        stream.reset(3)


def test_dataset_with_other_channels_is_rejected(trained: IntentRecogniser) -> None:
    other = curves(n_per_class=2, n_channels=5)
    with pytest.raises(ModeswitchError, match="channels"):
        trained.belief_trajectories(other)


def test_invalid_hyper_parameters_are_rejected() -> None:
    with pytest.raises(ConfigError, match="kernel_sizes"):
        IntentConfig(network=FCNConfig(kernel_sizes=(8, 5), dilations=(1,)))
    with pytest.raises(ConfigError, match="learning_rate"):
        IntentConfig(training=TrainingConfig(learning_rate=0.0))
    with pytest.raises(ConfigError, match="recent_window"):
        IntentConfig(network=FCNConfig(recent_window=-1))
    with pytest.raises(ConfigError, match="lr_factor"):
        IntentConfig(training=TrainingConfig(lr_patience=3, lr_factor=1.0))
    with pytest.raises(ModeswitchError, match="not fitted"):
        IntentRecogniser().predict_proba(np.zeros((1, 4, 5)))


def _hand_loss(
    net: CausalFCN,
    x: torch.Tensor,
    lengths: list[int],
    y: list[int],
    min_fraction: float,
    power: float,
) -> float:
    logits = net(x)
    per_episode = []
    for i, n in enumerate(lengths):
        start = max(int(np.ceil(n * min_fraction)), 1)
        terms = [
            (t / n) ** power * float(F.cross_entropy(logits[i, t - 1][None], torch.tensor([y[i]])))
            for t in range(start, n + 1)
        ]
        weights = [(t / n) ** power for t in range(start, n + 1)]
        per_episode.append(sum(terms) / sum(weights))
    return float(np.mean(per_episode))


def test_prefix_loss_weights_each_prefix_by_its_fraction_of_the_episode() -> None:
    torch.manual_seed(0)
    net = CausalFCN(
        Architecture(2, 3, filters=4, kernel_sizes=(3,), dilations=(1,), dense_units=4)
    ).eval()
    x = torch.randn(2, 2, 9)
    lengths, y = [9, 5], [2, 0]
    with torch.no_grad():
        for power in (0.0, 1.0, 2.0):
            got = float(prefix_loss(net, x, torch.tensor(lengths), torch.tensor(y), 0.2, power))
            assert abs(got - _hand_loss(net, x, lengths, y, 0.2, power)) < 1e-5


def test_weight_averaging_changes_the_kept_weights_and_stays_seeded() -> None:
    data = curves(n_per_class=4)
    network, base = FCNConfig(filters=8, dense_units=8), dict(batch_size=4, max_epochs=3)
    plain = IntentRecogniser(IntentConfig(network=network, training=TrainingConfig(**base)))
    plain.fit(data, seed=1)
    averaged = [
        IntentRecogniser(
            IntentConfig(network=network, training=TrainingConfig(**base, weight_ema=0.9))
        ).fit(data, seed=1)
        for _ in range(2)
    ]
    X, lengths = data.padded()
    p = [m.predict_proba(X, lengths) for m in (plain, *averaged)]
    np.testing.assert_array_equal(p[1], p[2])
    assert np.abs(p[0] - p[1]).max() > 1e-4


def test_cross_validation_on_two_processes_equals_the_serial_run():
    from test_intent_io import tiny_dataset

    params = IntentConfig(
        network=FCNConfig(filters=4, dense_units=4, kernel_sizes=(3, 2), dilations=(1, 2)),
        training=TrainingConfig(max_epochs=2),
    )
    data = tiny_dataset()
    serial = cross_validate(data, params, folds=2, seed=3, progress=False, keep_models=True)
    parallel = cross_validate(
        data, params, folds=2, seed=3, progress=False, keep_models=True, workers=2
    )
    np.testing.assert_array_equal(serial.accuracy, parallel.accuracy)
    for a, b in zip(serial.models, parallel.models, strict=True):
        episode = data.subset([0])
        np.testing.assert_array_equal(
            a.belief_trajectories(episode)[0], b.belief_trajectories(episode)[0]
        )


def test_a_few_dozen_univariate_episodes_with_an_obvious_difference_are_learned():
    from modeswitch.intent.evaluate import correct_at_observation
    from modeswitch.intent.train import SmallValidationWarning, batch_size_for

    rng = np.random.default_rng(0)

    def episodes(n, offset):
        out = []
        for i in range(n):
            label = "ab"[i % 2]
            slope = 1.0 if label == "a" else -1.0
            t = np.arange(60) * 0.01
            k = (slope * t * 3 + rng.normal(0, 0.3, 60))[None, :]
            out.append(
                Episode(label=label, k=k, t=t, slot_period_s=0.01, operator="u", seed=offset + i)
            )
        return Dataset(out, ("x",), ("a", "b"))

    train, test = episodes(30, 0), episodes(40, 100)
    assert batch_size_for(27, 64) == 7  # an epoch makes at least four updates
    with pytest.warns(SmallValidationWarning, match="too few to stop early on"):
        model = IntentRecogniser(IntentConfig(training=TrainingConfig(max_epochs=60))).fit(
            train, seed=0, progress=False
        )
    correct = correct_at_observation(model.belief_trajectories(test), test.labels, [50, 100])
    assert correct.mean(axis=0).tolist() >= [0.9, 0.9]


def test_the_settings_are_composed_of_one_block_per_part() -> None:
    import dataclasses

    from modeswitch.intent.network import Architecture

    params = IntentConfig(
        network=FCNConfig(filters=9, recent_window=3),
        training=TrainingConfig(batch_size=7, patience=4, weight_ema=0.5, lr_factor=0.25),
    )
    arch = params.architecture(2, 3)
    assert (arch.n_channels, arch.n_classes, arch.filters, arch.recent_window) == (2, 3, 9, 3)
    assert (params.training.batch_size, params.training.patience) == (7, 4)
    # the network's file shape and its settings have the same fields and the same defaults
    shape = {f.name: f.default for f in dataclasses.fields(Architecture)}
    settings = {f.name: f.default for f in dataclasses.fields(FCNConfig)}
    assert {k: shape[k] for k in settings} == settings
    assert IntentConfig.from_dict(params.to_dict()) == params
    with pytest.raises(IntentConfigError, match="must be a TrainingConfig"):
        IntentConfig(training=FCNConfig())  # type: ignore[arg-type]
    with pytest.raises(
        IntentConfigError, match=r"unknown intent hyper-parameter\(s\) \['filter'\]"
    ):
        IntentConfig.from_dict({"network": {"filter": 3}})


def slopes(n: int, length: int = 24) -> Dataset:
    """``n`` short univariate episodes, alternately rising and falling."""
    t = np.arange(length) * 0.01
    return Dataset(
        [
            Episode(label="ab"[i % 2], k=((-1) ** i * t)[None, :], t=t, slot_period_s=0.01)
            for i in range(n)
        ],
        ("x",),
        ("a", "b"),
    )


def test_a_validation_fraction_that_takes_every_episode_of_a_class_is_refused() -> None:
    params = IntentConfig(
        method="fcn", training=TrainingConfig(max_epochs=1, validation_fraction=0.99)
    )
    with pytest.raises(ConfigError, match="holds out every episode of every class"):
        IntentRecogniser(params).fit(slopes(24), progress=False)


def test_an_empty_validation_split_is_warned_of_as_a_small_one() -> None:
    from modeswitch.intent.train import SmallValidationWarning

    # one episode per class: none can be held out, so training monitors its own loss
    params = IntentConfig(method="fcn", training=TrainingConfig(max_epochs=2))
    with pytest.warns(SmallValidationWarning, match="holds no episode .* training on all 2"):
        model = IntentRecogniser(params).fit(slopes(2), progress=False)
    assert model.training_info_["epochs"] == 2


def test_a_fit_on_one_class_names_the_class() -> None:
    one = slopes(4).subset([0, 2])
    with pytest.raises(ModeswitchError, match=r"at least two classes, got episodes of \['a'\]"):
        IntentRecogniser(IntentConfig(method="rocket")).fit(one)


def test_augmentation_perturbs_a_copy_of_each_batch_within_its_bounds() -> None:
    from modeswitch.intent.train import augmented

    x = torch.zeros(3, 2, 40)
    lengths = torch.tensor([40, 25, 10])
    for i, n in enumerate(lengths.tolist()):
        x[i, :, :n] = torch.linspace(-1, 1, n)
    before = x.clone()
    params = TrainingConfig(augment_scale=0.2, augment_noise=0.1, augment_warp=0.25)
    out, out_lengths = augmented(x, lengths, params, np.random.default_rng(0))
    assert torch.equal(x, before)  # the batch itself is left as it was
    assert ((out_lengths >= (lengths * 0.75).floor()) & (out_lengths <= lengths * 1.25)).all()
    assert out.shape == (3, 2, int(out_lengths.max()))
    for i, n in enumerate(out_lengths.tolist()):
        assert torch.all(out[i, :, n:] == 0)  # padding stays padding
        assert 0.5 < float(out[i, :, n - 1].abs().mean()) < 2  # the end is still near +1
    again, _ = augmented(x, lengths, params, np.random.default_rng(0))
    assert torch.equal(out, again)
    # each kind alone: only gains keep the shape and the zero crossings
    gains, same = augmented(x, lengths, TrainingConfig(augment_scale=0.2), np.random.default_rng(1))
    assert torch.equal(same, lengths) and torch.equal(torch.sign(gains), torch.sign(x))
    assert not torch.equal(gains, x)
    with pytest.raises(ConfigError, match="augment_warp must be in"):
        TrainingConfig(augment_warp=0.5)
    with pytest.raises(ConfigError, match=r"augment_scale must be in \[0, 0.3\]"):
        TrainingConfig(augment_scale=0.5)  # a gain below zero would flip a channel
    with pytest.raises(ConfigError, match="augment_noise must be in"):
        TrainingConfig(augment_noise=-0.1)


def test_training_with_augmentation_is_seeded_and_still_learns() -> None:
    params = IntentConfig(
        method="fcn",
        network=FCNConfig(filters=8, dense_units=8),
        training=TrainingConfig(
            max_epochs=30, augment_scale=0.1, augment_noise=0.05, augment_warp=0.1
        ),
    )
    data = slopes(24)
    with pytest.warns(SmallValidationWarning):
        first = IntentRecogniser(params).fit(data, seed=3, progress=False)
    with pytest.warns(SmallValidationWarning):
        second = IntentRecogniser(params).fit(data, seed=3, progress=False)
    beliefs = first.belief_trajectories(data)
    np.testing.assert_array_equal(beliefs[0], second.belief_trajectories(data)[0])
    assert (
        np.mean([np.argmax(b[-1]) == y for b, y in zip(beliefs, data.labels, strict=True)]) == 1.0
    )
