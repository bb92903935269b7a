"""Intent model files: round trip, and clear errors for truncated, corrupt or mismatched files."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import save as save_safetensors

from modeswitch.data import Dataset, Episode
from modeswitch.errors import ModelFileError
from modeswitch.intent import FCNConfig, IntentConfig, IntentRecogniser, TrainingConfig


def tiny_dataset() -> Dataset:
    rng = np.random.default_rng(0)
    episodes = [
        Episode(
            label=str(i % 2),
            k=rng.standard_normal((3, 12)) + i % 2,
            t=0.01 * np.arange(12),
            slot_period_s=0.01,
        )
        for i in range(8)
    ]
    return Dataset(episodes, ("x", "y", "z"), ("0", "1"))


@pytest.fixture(scope="module")
def model() -> IntentRecogniser:
    params = IntentConfig(
        network=FCNConfig(filters=4, dense_units=4, kernel_sizes=(3, 2), dilations=(1, 2)),
        training=TrainingConfig(max_epochs=1),
    )
    return IntentRecogniser(params).fit(tiny_dataset(), seed=0)


@pytest.fixture()
def saved(model: IntentRecogniser, tmp_path: Path) -> Path:
    path = tmp_path / "intent.safetensors"
    model.save(path)
    return path


def _rewrite(path: Path, edit_meta=None, edit_tensors=None) -> None:
    """Rewrite a model file with its JSON and/or tensors changed."""
    data = path.read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    meta = json.loads(json.loads(data[8 : 8 + n])["__metadata__"]["modeswitch_intent"])
    from safetensors.torch import load

    tensors = load(data)
    if edit_meta:
        edit_meta(meta)
    if edit_tensors:
        edit_tensors(tensors)
        meta.pop("weights_sha256", None)  # a consistent file with the wrong weights
    path.write_bytes(save_safetensors(tensors, metadata={"modeswitch_intent": json.dumps(meta)}))


def test_round_trip_keeps_everything(model: IntentRecogniser, saved: Path) -> None:
    loaded = IntentRecogniser.load(saved)
    data = tiny_dataset()
    np.testing.assert_array_equal(loaded.predict_proba(data), model.predict_proba(data))
    assert loaded.classes_ == model.classes_ and loaded.channels_ == model.channels_
    assert loaded.params == model.params
    np.testing.assert_array_equal(loaded.mean_, model.mean_)


def test_the_file_is_plain_safetensors_with_a_json_description(saved: Path) -> None:
    data = saved.read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    meta = json.loads(json.loads(data[8 : 8 + n])["__metadata__"]["modeswitch_intent"])
    assert meta["format"] == "modeswitch-intent" and meta["format_version"] == 1
    assert meta["classes"] == ["0", "1"] and meta["channels"] == ["x", "y", "z"]
    assert len(meta["normalisation"]["mean"]) == 3


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ModelFileError, match="no such model file"):
        IntentRecogniser.load(tmp_path / "nothing.safetensors")


@pytest.mark.parametrize("keep", [0, 5, 40, -10])
def test_truncated_file(saved: Path, keep: int) -> None:
    data = saved.read_bytes()
    saved.write_bytes(data[:keep])
    with pytest.raises(ModelFileError, match=str(saved.name)):
        IntentRecogniser.load(saved)


def test_foreign_file(tmp_path: Path) -> None:
    path = tmp_path / "foreign.safetensors"
    path.write_bytes(save_safetensors({"w": torch.zeros(2)}))
    with pytest.raises(ModelFileError, match="missing or not valid JSON"):
        IntentRecogniser.load(path)
    path.write_bytes(b"PK\x03\x04 this is a zip, not a model" * 4)
    with pytest.raises(ModelFileError, match="not a modeswitch intent model"):
        IntentRecogniser.load(path)


def test_flipped_bytes_in_the_weights_are_caught(model: IntentRecogniser, saved: Path) -> None:
    data = bytearray(saved.read_bytes())
    (n,) = struct.unpack("<Q", data[:8])
    middle = 8 + n + (len(data) - 8 - n) // 2
    data[middle : middle + 4] = bytes(b ^ 0xFF for b in data[middle : middle + 4])
    saved.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="checksum"):
        IntentRecogniser.load(saved)


def test_corrupt_json(saved: Path) -> None:
    data = bytearray(saved.read_bytes())
    start = data.index(b'"modeswitch_intent":"{') + len(b'"modeswitch_intent":"')
    data[start : start + 1] = b"@"  # the description's opening brace
    saved.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="not valid JSON"):
        IntentRecogniser.load(saved)


@pytest.mark.parametrize(
    "edit,message",
    [
        (lambda m: m.update(format_version=99), "newer"),
        (lambda m: m.update(format_version=True), "'format_version' True is not valid"),
        (lambda m: m.update(format="something-else"), "format"),
        (lambda m: m.pop("classes"), "'classes' is missing"),
        (lambda m: m["normalisation"].update(mean=[0.0, 1.0]), "'mean' must hold 3"),
        (lambda m: m["normalisation"].update(std=[1.0, 0.0, 1.0]), "'std' must be positive"),
        (lambda m: m["params"]["network"].update(filters=8), "weight .* has shape"),
        (lambda m: m["params"]["training"].update(bogus=1), "not valid .*newer modeswitch"),
        (lambda m: m["params"].update(bogus=1), "'params' is not valid"),
        (lambda m: m.update(channels=["x", "y"]), "n_channels"),
        (
            lambda m: m["params"]["network"].update(recent_window=True),
            "recent_window must be a whole number, got True",
        ),
        (
            lambda m: m["params"]["network"].update(kernel_sizes="853"),
            "kernel_sizes must be a list of whole numbers",
        ),
        (
            lambda m: m["params"]["network"].update(kernel_sizes=[8.7, 5, 3]),
            r"kernel_sizes must be whole numbers, got \[8\.7, 5, 3\]",
        ),
    ],
)
def test_mismatched_description(saved: Path, edit, message: str) -> None:
    _rewrite(saved, edit_meta=edit)
    with pytest.raises(ModelFileError, match=message):
        IntentRecogniser.load(saved)


@pytest.mark.parametrize(
    "edit,message",
    [
        (lambda t: t.pop("head.bias"), "missing"),
        (lambda t: t.update({"head.bias": torch.zeros(3)}), "shape"),
        (lambda t: t.update({"head.bias": torch.zeros(2, dtype=torch.float64)}), "dtype"),
        (lambda t: t.update({"head.bias": torch.full((2,), float("nan"))}), "NaN"),
    ],
)
def test_mismatched_weights(saved: Path, edit, message: str) -> None:
    _rewrite(saved, edit_tensors=edit)
    with pytest.raises(ModelFileError, match=message):
        IntentRecogniser.load(saved)


def test_save_is_atomic_and_overwrites(model: IntentRecogniser, saved: Path) -> None:
    model.save(saved)
    assert [p.name for p in saved.parent.iterdir()] == [saved.name]


def test_a_file_from_before_the_new_fields_loads_as_trained(tmp_path: Path) -> None:
    newer = ("recent_window", "lr_patience", "lr_factor", "prefix_weight_power", "weight_ema")
    legacy = IntentRecogniser(
        IntentConfig(
            method="fcn",
            network=FCNConfig(filters=4, dense_units=4, recent_window=0),
            training=TrainingConfig(max_epochs=1, prefix_weight_power=0.0),
        )
    )
    legacy.fit(tiny_dataset(), seed=0)
    path = tmp_path / "legacy.safetensors"
    legacy.save(path)

    def drop_new_fields(meta: dict) -> None:
        meta["params"] = {
            k: v for k, v in _flat(meta["params"]).items() if k not in newer and k != "method"
        }
        for key in newer:
            meta["architecture"].pop(key, None)

    _rewrite(path, edit_meta=drop_new_fields)
    loaded = IntentRecogniser.load(path)
    assert loaded.params.network.recent_window == 0
    assert loaded.params.training.prefix_weight_power == 0.0
    np.testing.assert_array_equal(
        loaded.predict_proba(tiny_dataset()), legacy.predict_proba(tiny_dataset())
    )


def _flat(params: dict) -> dict:
    """The settings as files before #18 stored them: one flat list of the blocks' fields (the
    feature recogniser's shared the training's ``min_prefix_fraction``)."""
    rocket = {k: v for k, v in params["rocket"].items() if k != "rocket_min_prefix_fraction"}
    return {"method": params["method"], **params["network"], **params["training"], **rocket}


def test_a_file_with_the_flat_settings_before_the_blocks_loads_with_the_same_ones(
    tmp_path: Path,
) -> None:
    params = IntentConfig(
        network=FCNConfig(filters=4, dense_units=4, recent_window=3),
        training=TrainingConfig(max_epochs=1, min_prefix_fraction=0.2, lr_factor=0.25),
    )
    model = IntentRecogniser(params).fit(tiny_dataset(), seed=0)
    path = tmp_path / "flat.safetensors"
    model.save(path)
    _rewrite(path, edit_meta=lambda meta: meta.update(params=_flat(meta["params"])))
    loaded = IntentRecogniser.load(path)
    assert loaded.params.network == params.network
    assert loaded.params.training == params.training
    assert loaded.params.rocket.rocket_min_prefix_fraction == 0.2
    np.testing.assert_array_equal(
        loaded.predict_proba(tiny_dataset()), model.predict_proba(tiny_dataset())
    )
