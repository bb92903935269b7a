"""The streaming feature recogniser (method "rocket"): it learns, streaming equals batch, its
files round-trip, bad settings are refused."""

from __future__ import annotations

import dataclasses
import json
import struct
import warnings
from pathlib import Path

import numpy as np
import pytest

from modeswitch.data import Dataset, Episode
from modeswitch.errors import ModelFileError, ModeswitchError
from modeswitch.intent import (
    FCNConfig,
    IntentConfig,
    IntentConfigError,
    IntentRecogniser,
    TrainingConfig,
)
from modeswitch.intent.evaluate import correct_at_observation
from modeswitch.intent.rocket_features import RocketConfig, dilation_grid
from modeswitch.intent.rocket_stream import RocketStream
from modeswitch.intent.streaming import StreamingRecogniser
from test_intent_io import _flat, _rewrite

ROCKET = IntentConfig(method="rocket", rocket=RocketConfig(rocket_features=600))


def two_classes(n: int, offset: int, signal, length: int = 60) -> Dataset:
    """Univariate episodes of two classes: ``signal(sign, t, rng)`` with sign +1 (a) or -1 (b)."""
    rng = np.random.default_rng(offset)
    episodes = []
    for i in range(n):
        label = "ab"[i % 2]
        t = np.arange(length) * 0.01
        k = signal(1.0 if label == "a" else -1.0, t, rng)[None, :]
        episodes.append(Episode(label, k, t, 0.01, operator="u", seed=offset + i))
    return Dataset(episodes, ("x",), ("a", "b"))


def two_slopes(n: int, offset: int) -> Dataset:
    """Rising (a) or falling (b) under noise."""
    return two_classes(n, offset, lambda sign, t, rng: sign * t * 3 + rng.normal(0, 0.3, len(t)))


def wiggles(n_per_class: int = 8, seed: int = 0) -> Dataset:
    """Three channels, three classes of unequal lengths: a sine whose frequency names the class."""
    rng = np.random.default_rng(seed)
    episodes = []
    for c in range(3):
        for _ in range(n_per_class):
            length = int(rng.integers(30, 70))
            u = np.arange(length) / 20.0
            k = np.stack([np.sin((c + 1) * u), np.cos(u) * (c - 1), rng.normal(0, 0.2, length)])
            episodes.append(Episode(f"c{c}", k + rng.normal(0, 0.1, k.shape), 0.01 * u, 0.01))
    return Dataset(episodes, ("p", "q", "r"), ("c0", "c1", "c2"))


@pytest.fixture(scope="module")
def model() -> IntentRecogniser:
    return IntentRecogniser(ROCKET).fit(wiggles(), seed=0)


def test_a_few_dozen_univariate_episodes_with_an_obvious_difference_are_learned() -> None:
    train, test = two_slopes(30, 0), two_slopes(40, 100)
    fitted = IntentRecogniser(ROCKET).fit(train, seed=0)
    correct = correct_at_observation(fitted.belief_trajectories(test), test.labels, [50, 100])
    assert correct.mean(axis=0).tolist() >= [0.9, 0.9]
    assert fitted.training_info_["method"] == "rocket"


def test_streaming_equals_batch_on_every_slot_across_resets(model: IntentRecogniser) -> None:
    assert_streams_as_batch(model)


@pytest.mark.parametrize(
    ("padding", "pooling", "gates"),
    [
        ("edge", ("mean",), 1),
        ("zero", ("mean", "sum", "recent"), 3),
        ("edge", ("sum", "recent"), 5),
    ],
)
def test_every_padding_and_pooling_streams_as_its_batch_beliefs(
    padding: str, pooling: tuple[str, ...], gates: int
) -> None:
    rocket = dataclasses.replace(
        ROCKET.rocket, rocket_padding=padding, rocket_pooling=pooling, rocket_gates=gates
    )
    fitted = IntentRecogniser(dataclasses.replace(ROCKET, rocket=rocket)).fit(wiggles(), seed=0)
    assert_streams_as_batch(fitted)


def assert_streams_as_batch(model: IntentRecogniser) -> None:
    """Two streams, each restarted on fresh episodes, then one alone mid-run."""
    data = wiggles(seed=1)
    beliefs = model.belief_trajectories(data)
    stream = model.stream(n_streams=2)
    order = [(0, 9), (17, 3)]  # episode on stream 0, episode on stream 1; then fresh ones
    for first, second in order:
        stream.reset()
        n = min(len(beliefs[first]), len(beliefs[second]))
        for t in range(n):
            k_t = np.stack([data.episodes[first].k[:, t], data.episodes[second].k[:, t]])
            out = stream.update(k_t)
            np.testing.assert_allclose(out[0], beliefs[first][t], atol=1e-5)
            np.testing.assert_allclose(out[1], beliefs[second][t], atol=1e-5)
    # a reset of the stream whose episode ended restarts that one only
    going = 0 if len(beliefs[first]) > n else 1
    episode = (first, second)[going]
    assert len(beliefs[episode]) > n
    stream.reset(1 - going)
    assert stream.slots_seen[going] == n and stream.slots_seen[1 - going] == 0
    rows = [data.episodes[5].k[:, 0]] * 2
    rows[going] = data.episodes[episode].k[:, n]
    out = stream.update(np.stack(rows))
    np.testing.assert_allclose(out[going], beliefs[episode][n], atol=1e-5)
    np.testing.assert_allclose(out[1 - going], beliefs[5][0], atol=1e-5)


def test_a_long_stream_follows_its_flipped_indicators_exactly(model: IntentRecogniser) -> None:
    """The stream adds or removes only the coefficients of the indicators that flipped; after
    thousands of slots its running share is still the sum over all indicators, and its
    beliefs the batch ones."""
    data = wiggles(seed=2)
    long = np.hstack([e.k for e in data.episodes])[None]  # one stream of ~1200 slots
    beliefs = model.belief_trajectories(long)[0]
    stream = model.stream()
    for t in range(long.shape[2]):
        out = stream.update(long[0, :, t])
        np.testing.assert_allclose(out[0], beliefs[t], atol=1e-5)
    features = model.rocket_.features
    x = (long[0] - model.mean_[:, None]) / model.std_[:, None]
    last = features.indicators(x.astype(np.float32))[-1]
    np.testing.assert_array_equal(stream.indicators[0], last.astype(bool))
    direct = last @ model.rocket_.indicator_coef().astype(np.float64)
    np.testing.assert_allclose(stream._share[0], direct, rtol=0, atol=1e-9)


@pytest.mark.parametrize("features", [84, 252])  # rows 84 and 252: not whole 8-byte words
def test_indicators_that_do_not_fill_whole_words_stream_as_the_batch_ones(features: int) -> None:
    params = IntentConfig(
        method="rocket", rocket=RocketConfig(rocket_features=features, rocket_max_dilations=1)
    )
    data = two_slopes(20, 0)
    model = IntentRecogniser(params).fit(data, seed=0)
    coef = model.rocket_.indicator_coef().astype(np.float64)
    assert len(coef) == features and features % 8
    episodes = [data.episodes[0], data.episodes[1]]
    x = [(e.k - model.mean_[:, None]) / model.std_[:, None] for e in episodes]
    batch = [model.rocket_.features.indicators(v.astype(np.float32)).astype(bool) for v in x]
    beliefs = model.belief_trajectories(data.subset([0, 1]))
    stream = model.stream(2)
    for t in range(episodes[0].k.shape[1]):
        out = stream.update(np.stack([e.k[:, t] for e in episodes]))
        for i in range(2):
            np.testing.assert_array_equal(stream.indicators[i], batch[i][t])
            np.testing.assert_allclose(out[i], beliefs[i][t], atol=1e-6)
            np.testing.assert_allclose(stream._share[i], batch[i][t] @ coef, atol=1e-9)
        assert not stream._indicators[:, features:].any()  # the words' tails stay False


@pytest.mark.parametrize("padding", ["zero", "edge"])
def test_inputs_spanning_twelve_decades_give_the_stream_the_batch_indicators(padding: str) -> None:
    """Channels mixing 1e4 and 1e-8 make float64 round inside the convolutions; summed in one
    order, stream and batch still agree bit for bit, ties with the biases included (episodes
    repeat a pattern exactly, so outputs equal the quantiles they were cut at)."""
    rng = np.random.default_rng(1)
    patterns = []
    for c in range(3):
        half = rng.choice([1e4, 1.0, 1e-4, 1e-8], (12, 5 + 2 * c)) * rng.uniform(0.5, 2, (12, 1))
        patterns.append(np.concatenate([half, -half], axis=1))
    episodes = []
    for i in range(12):
        k = np.tile(patterns[i % 3], (1, 3 + i % 3))
        episodes.append(Episode(f"c{i % 3}", k, np.arange(k.shape[1]) * 0.01, 0.01))
    data = Dataset(episodes, tuple(f"ch{i}" for i in range(12)), ("c0", "c1", "c2"))
    rocket = dataclasses.replace(ROCKET.rocket, rocket_padding=padding)
    model = IntentRecogniser(dataclasses.replace(ROCKET, rocket=rocket)).fit(data, seed=0)
    features = model.rocket_.features
    for episode in data.episodes[:3]:
        x = (episode.k.astype(np.float32) - model.mean_[:, None]) / model.std_[:, None]
        batch = features.indicators(x.astype(np.float32)).astype(bool)
        beliefs = model.belief_trajectories(episode.k[None])[0]
        stream = model.stream()
        for t in range(episode.length):
            out = stream.update(episode.k[:, t])
            np.testing.assert_array_equal(stream.indicators[0], batch[t])
            np.testing.assert_allclose(out[0], beliefs[t], atol=1e-6)


@pytest.fixture(scope="module")
def ensemble() -> IntentRecogniser:
    params = dataclasses.replace(
        ROCKET,
        method="ensemble",
        network=FCNConfig(filters=8, dense_units=8, recent_window=4),
        training=TrainingConfig(max_epochs=3),
    )
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "the validation split holds")
        return IntentRecogniser(params).fit(wiggles(), seed=0)


def test_the_ensemble_streams_the_mean_of_both(ensemble: IntentRecogniser) -> None:
    both, data = ensemble, wiggles()
    beliefs = both.belief_trajectories(data.subset([4]))[0]
    stream = both.stream()
    for t, k_t in enumerate(data.episodes[4].k.T):
        np.testing.assert_allclose(stream.update(k_t[None]), beliefs[t][None], atol=1e-5)
    assert both.network_ is not None and both.rocket_ is not None


@pytest.mark.parametrize("member", ["ensemble", "fcn", "rocket"])
# 1e39: beyond float32; 3e38: within it, beyond it once normalised (channel r's std is 0.2)
@pytest.mark.parametrize("bad", [np.nan, np.inf, 1e39, 3e38])
def test_a_slot_that_is_not_finite_is_refused_and_moves_no_state(
    ensemble: IntentRecogniser, member: str, bad: float
) -> None:
    streams = {
        "ensemble": ensemble.stream,
        "fcn": lambda n: StreamingRecogniser(ensemble._stream_weights(), n),
        "rocket": lambda n: RocketStream(ensemble.rocket_, ensemble.mean_, ensemble.std_, n),
    }
    k = wiggles().episodes[3].k.T  # (time, channels)
    hit, clean = streams[member](2), streams[member](2)
    for t in range(20):
        slot = np.stack([k[t], k[t + 1]])
        hit.update(slot)
        clean.update(slot)
        if t == 9:
            spoiled = slot.astype(np.float64)
            spoiled[1, 2] = bad
            with pytest.raises(ModeswitchError, match="NaN or infinite"):
                hit.update(spoiled)
            for ours, theirs in zip(kernel_state(hit), kernel_state(clean), strict=True):
                np.testing.assert_array_equal(ours, theirs)
    np.testing.assert_array_equal(hit.update(k[20:22]), clean.update(k[20:22]))


def kernel_state(stream) -> list:
    """Every array a stream's compiled step reads or writes (the probabilities saturate, so
    equal outputs alone would not show equal states)."""
    members = (stream._fcn, stream._rocket) if hasattr(stream, "_fcn") else (stream,)
    return [v for m in members for v in m.kernel_state]


def test_save_and_load_round_trip(model: IntentRecogniser, tmp_path: Path) -> None:
    path = tmp_path / "rocket.safetensors"
    model.save(path)
    loaded = IntentRecogniser.load(path)
    assert loaded.params == model.params and loaded.network_ is None
    data = wiggles(seed=2)
    np.testing.assert_array_equal(loaded.predict_proba(data), model.predict_proba(data))


def test_a_corrupt_feature_description_is_refused(model: IntentRecogniser, tmp_path: Path):
    path = tmp_path / "rocket.safetensors"
    model.save(path)
    blob = path.read_bytes()
    (size,) = struct.unpack("<Q", blob[:8])
    header = json.loads(blob[8 : 8 + size])
    meta = json.loads(header["__metadata__"]["modeswitch_intent"])
    meta["rocket"]["gates"] = 2
    header["__metadata__"]["modeswitch_intent"] = json.dumps(meta)
    text = json.dumps(header).encode()
    path.write_bytes(struct.pack("<Q", len(text)) + text + blob[8 + size :])
    with pytest.raises(ModelFileError, match=r"rocket\.coef"):
        IntentRecogniser.load(path)


@pytest.mark.parametrize("padding", [None, "reflect", 0])
def test_a_model_file_with_an_unknown_padding_is_refused(
    model: IntentRecogniser, tmp_path: Path, padding: object
) -> None:
    path = tmp_path / "rocket.safetensors"
    model.save(path)

    def set_padding(meta: dict) -> None:
        meta["rocket"]["padding"] = padding

    _rewrite(path, edit_meta=set_padding)
    with pytest.raises(ModelFileError, match=f"'padding' must be one of .*got {padding!r}"):
        IntentRecogniser.load(path)


def test_predict_proba_is_the_last_belief_of_each_prefix(model: IntentRecogniser) -> None:
    data = wiggles(seed=3)
    X, lengths = data.padded()
    cut = np.maximum(1, lengths // 2)
    proba = model.predict_proba(X, cut)
    beliefs = model.belief_trajectories(data)
    np.testing.assert_allclose(proba, [b[n - 1] for b, n in zip(beliefs, cut, strict=True)])


def test_same_seed_same_model() -> None:
    data = wiggles()
    a = IntentRecogniser(ROCKET).fit(data, seed=4).predict_proba(data)
    b = IntentRecogniser(ROCKET).fit(data, seed=4).predict_proba(data)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"method": "svm"}, "method must be one of"),
        ({"rocket": {"rocket_gates": 0}}, "rocket_gates"),
        ({"rocket": {"rocket_pooling": ["max"]}}, "rocket_pooling"),
        ({"rocket": {"rocket_alphas": [-1.0]}}, "rocket_alphas"),
        ({"rocket": {"rocket_features": 10}}, "rocket_features"),
        ({"rocket": {"rocket_recent": 0}}, "rocket_recent"),
        ({"rocket": {"rocket_min_prefix_fraction": 1.5}}, "rocket_min_prefix_fraction"),
        ({"rocket": {"rocket_padding": "reflect"}}, "rocket_padding"),
    ],
)
def test_bad_settings_are_refused(changes: dict, message: str) -> None:
    with pytest.raises(IntentConfigError, match=message):
        IntentConfig.from_dict(changes)


def test_the_default_is_the_ensemble_and_the_profiles_keep_the_papers_fcn() -> None:
    from modeswitch.experiments.profiles import PROFILES

    assert IntentConfig().method == "ensemble"
    assert {name: p.intent.model.method for name, p in PROFILES.items()} == {
        name: "fcn" for name in PROFILES
    }
    # settings and files from before the choice are the FCN's
    assert IntentConfig.from_dict({"network": {"filters": 8}}).method == "fcn"


def test_the_feature_recogniser_settings_are_their_own_block() -> None:
    assert IntentConfig().rocket == RocketConfig()
    flat = IntentConfig.from_dict({"method": "rocket", "min_prefix_fraction": 0.3})
    assert flat.rocket.rocket_min_prefix_fraction == flat.training.min_prefix_fraction == 0.3


def test_dilations_grow_with_the_longest_training_episode() -> None:
    assert dilation_grid(9, 8).tolist() == [1]
    assert dilation_grid(150, 8).tolist() == [1, 2, 3, 5, 8, 12, 18]


def test_a_file_from_before_the_methods_loads_as_the_fcn(tmp_path: Path) -> None:
    data = wiggles()
    fcn = IntentRecogniser(
        IntentConfig(
            method="fcn",
            network=FCNConfig(filters=4, dense_units=4, recent_window=0),
            training=TrainingConfig(max_epochs=1),
        )
    )
    with pytest.warns(UserWarning):
        fcn.fit(data, seed=0)
    path = tmp_path / "fcn.safetensors"
    fcn.save(path)
    blob = path.read_bytes()
    (size,) = struct.unpack("<Q", blob[:8])
    header = json.loads(blob[8 : 8 + size])
    meta = json.loads(header["__metadata__"]["modeswitch_intent"])
    meta["params"] = {
        k: v for k, v in _flat(meta["params"]).items() if k != "method" and "rocket" not in k
    }
    header["__metadata__"]["modeswitch_intent"] = json.dumps(meta)
    text = json.dumps(header).encode()
    path.write_bytes(struct.pack("<Q", len(text)) + text + blob[8 + size :])
    loaded = IntentRecogniser.load(path)
    assert loaded.params.method == "fcn" and loaded.rocket_ is None
    np.testing.assert_array_equal(loaded.predict_proba(data), fcn.predict_proba(data))


def two_levels(n: int, offset: int) -> Dataset:
    """The same noise about +1 (a) or -1 (b): only the level differs."""
    return two_classes(n, offset, lambda sign, t, rng: sign + rng.normal(0, 0.5, len(t)), 40)


def test_zero_padding_sees_where_a_series_starts_and_edge_padding_cannot() -> None:
    """The kernels sum to zero, so with the first slot repeated before slot 0 every feature is
    blind to a constant offset; with the training mean (zero) before slot 0 the step to the
    first slots shows the level."""
    train, test = two_levels(30, 0), two_levels(40, 100)
    accuracy = {}
    for padding in ("zero", "edge"):
        params = dataclasses.replace(
            ROCKET, rocket=dataclasses.replace(ROCKET.rocket, rocket_padding=padding)
        )
        fitted = IntentRecogniser(params).fit(train, seed=0)
        assert fitted.rocket_ is not None and fitted.rocket_.features.padding == padding
        beliefs = fitted.belief_trajectories(test)
        accuracy[padding] = correct_at_observation(beliefs, test.labels, [50, 100]).mean(0)
    assert accuracy["zero"].min() >= 0.9
    assert accuracy["edge"].max() <= 0.75


def test_a_file_from_before_the_padding_setting_loads_with_edge_padding(tmp_path: Path) -> None:
    params = dataclasses.replace(
        ROCKET, rocket=dataclasses.replace(ROCKET.rocket, rocket_padding="edge")
    )
    edge = IntentRecogniser(params).fit(wiggles(), seed=0)
    path = tmp_path / "edge.safetensors"
    edge.save(path)

    def forget_the_padding(meta: dict) -> None:
        del meta["rocket"]["padding"]
        del meta["params"]["rocket"]["rocket_padding"]

    _rewrite(path, edit_meta=forget_the_padding)
    loaded = IntentRecogniser.load(path)
    assert loaded.rocket_ is not None and loaded.rocket_.features.padding == "edge"
    assert loaded.params.rocket.rocket_padding == "edge"
    data = wiggles(seed=2)
    np.testing.assert_array_equal(loaded.predict_proba(data), edge.predict_proba(data))


def _set(key: str, value: object):
    def edit(meta: dict) -> None:
        meta["rocket"][key] = value

    return edit


def _tensor(name: str, change):
    def edit(tensors: dict) -> None:
        tensors[f"rocket.{name}"] = change(tensors[f"rocket.{name}"].clone())

    return edit


def _first(value: float):
    def change(t):
        t.view(-1)[0] = value
        return t

    return change


@pytest.mark.parametrize(
    ("edit_meta", "edit_tensors", "message"),
    [
        (_set("reference_length", float("inf")), None, "'reference_length' must be a whole"),
        (_set("reference_length", 3.7), None, r"'reference_length' must be a whole .* got 3\.7"),
        (_set("gates", "5"), None, "'gates' must be a whole number in"),
        (_set("recent", 10**12), None, "'recent' must be a whole number in"),
        (None, _tensor("dilations", _first(10**12)), "'rocket.dilations' must be at most"),
        (None, _tensor("views", _first(float("nan"))), "'rocket.views' must be rows of 0 and 1"),
        (None, _tensor("views", _first(1e308)), "'rocket.views' must be rows of 0 and 1"),
        (None, _tensor("intercept", _first(float("nan"))), "'rocket.intercept' holds NaN"),
    ],
)
def test_a_feature_description_out_of_its_range_is_refused_before_any_work(
    model: IntentRecogniser, tmp_path: Path, edit_meta, edit_tensors, message: str
) -> None:
    path = tmp_path / "rocket.safetensors"
    model.save(path)
    _rewrite(path, edit_meta=edit_meta, edit_tensors=edit_tensors)
    with pytest.raises(ModelFileError, match=message):
        IntentRecogniser.load(path)
