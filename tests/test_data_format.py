"""The data set file format: round trip, padded view and rejection of bad files."""

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from modeswitch.atomic import save_npz
from modeswitch.data import FORMAT_VERSION, Dataset, Episode, load_dataset
from modeswitch.errors import DataError


def make_dataset(lengths=(5, 8, 6), channels=("c0", "c1"), with_ee=True) -> Dataset:
    rng = np.random.default_rng(0)
    episodes = []
    for i, n in enumerate(lengths):
        episodes.append(
            Episode(
                label="ab"[i % 2],
                k=rng.normal(size=(len(channels), n)),
                t=np.arange(n) * 0.01,
                slot_period_s=0.01,
                ee=rng.normal(size=(3, n)) if with_ee else None,
                pen_down=(np.arange(n) % 3 > 0) if with_ee else None,
                operator=f"op{i}",
                seed=i,
            )
        )
    return Dataset(episodes, channels, ("a", "b"), {"task_set": "test"})


def test_round_trip_keeps_every_field(tmp_path):
    original = make_dataset()
    original.save(tmp_path / "d.npz")
    loaded = load_dataset(tmp_path / "d.npz")
    assert loaded.channels == original.channels and loaded.classes == original.classes
    assert loaded.metadata["task_set"] == "test"
    assert loaded.metadata["format_version"] == FORMAT_VERSION
    for a, b in zip(original, loaded, strict=True):
        assert a.label == b.label and a.operator == b.operator and a.seed == b.seed
        np.testing.assert_allclose(a.k, b.k, rtol=1e-6)  # stored as float32
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_allclose(a.ee, b.ee, rtol=1e-6)
        np.testing.assert_array_equal(a.pen_down, b.pen_down)


def test_round_trip_without_optional_paths(tmp_path):
    make_dataset(with_ee=False).save(tmp_path / "d.npz")
    loaded = load_dataset(tmp_path / "d.npz")
    assert not loaded.has_ee and loaded[0].pen_down is None


def test_padded_view_is_cases_channels_time():
    dataset = make_dataset(lengths=(5, 8, 6))
    x, lengths = dataset.padded()
    assert x.shape == (3, 2, 8) and x.dtype == np.float32
    np.testing.assert_array_equal(lengths, [5, 8, 6])
    np.testing.assert_allclose(x[0, :, :5], dataset[0].k, rtol=1e-6)
    assert np.all(x[0, :, 5:] == 0)
    np.testing.assert_array_equal(dataset.labels, [0, 1, 0])


def test_truncated_file_is_rejected(tmp_path):
    make_dataset().save(tmp_path / "d.npz")
    blob = (tmp_path / "d.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(DataError, match=r"cut\.npz.*truncated or foreign"):
        load_dataset(tmp_path / "cut.npz")


def test_foreign_npz_names_the_missing_field(tmp_path):
    save_npz(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(DataError, match=r"other\.npz.*field 'format_version'"):
        load_dataset(tmp_path / "other.npz")


def test_not_a_zip_is_rejected(tmp_path):
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(DataError, match="truncated or foreign") as raised:
        load_dataset(tmp_path / "text.npz")
    # numpy's own reason (a pickle it refuses, which the user could load 'unsafely') is not it
    assert "not an NPZ archive" in str(raised.value) and "pickle" not in str(raised.value)


def test_load_npz_reads_arrays_only(tmp_path):
    import zipfile

    from modeswitch.atomic import load_npz

    with pytest.raises(FileNotFoundError):  # an OSError, as the callers expect
        load_npz(tmp_path / "none.npz")
    with zipfile.ZipFile(tmp_path / "raw.npz", "w") as archive:
        archive.writestr("X", b"not an array")  # numpy would hand this back as bytes
    with pytest.raises(ValueError, match="member 'X' is not a numpy array"):
        load_npz(tmp_path / "raw.npz")


def test_a_single_array_file_or_a_folder_is_not_a_data_set(tmp_path):
    np.save(tmp_path / "x.npy", np.zeros((2, 1, 9)))
    with pytest.raises(DataError, match=r"x\.npy: not a readable .* not an NPZ archive"):
        load_dataset(tmp_path / "x.npy")
    with pytest.raises(DataError, match=r"is a folder; expected a data set file .*dataset import"):
        load_dataset(tmp_path)


def _rewrite(path, **changes):
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays.update(changes)
    save_npz(path, **arrays)


def test_newer_format_version_is_rejected(tmp_path):
    path = tmp_path / "d.npz"
    make_dataset().save(path)
    _rewrite(path, format_version=np.array(FORMAT_VERSION + 1))
    with pytest.raises(DataError, match="newer than this modeswitch reads"):
        load_dataset(path)


def test_inconsistent_shapes_are_rejected(tmp_path):
    path = tmp_path / "d.npz"
    make_dataset().save(path)
    _rewrite(path, lengths=np.array([5, 8, 7]))
    with pytest.raises(DataError, match="field 'k'"):
        load_dataset(path)


def test_nan_in_stored_channels_is_rejected(tmp_path):
    path = tmp_path / "d.npz"
    make_dataset().save(path)
    with np.load(path, allow_pickle=False) as npz:
        k = npz["k"].copy()
    k[1, 3] = np.nan
    _rewrite(path, k=k)
    with pytest.raises(DataError, match="NaN"):
        load_dataset(path)


def test_object_arrays_are_never_written(tmp_path):
    with pytest.raises(TypeError, match="pickle"):
        save_npz(tmp_path / "x.npz", bad=np.array([{"a": 1}], dtype=object))


def test_metadata_is_plain_json(tmp_path):
    make_dataset().save(tmp_path / "d.npz")
    with zipfile.ZipFile(tmp_path / "d.npz") as archive:
        assert "metadata_json.npy" in archive.namelist()
    with np.load(tmp_path / "d.npz", allow_pickle=False) as npz:
        assert json.loads(str(npz["metadata_json"]))["task_set"] == "test"


def test_dataset_rejects_unknown_labels():
    with pytest.raises(DataError, match="label 'z'"):
        Dataset([Episode("z", np.zeros((1, 5)), np.arange(5.0), 0.01)], ("c",), ("a",))


def _zip_patched(source: Path, target: Path, patch) -> Path:
    """``source``'s bytes with ``patch(bytearray)`` applied, written to ``target``."""
    data = bytearray(source.read_bytes())
    patch(data)
    target.write_bytes(bytes(data))
    return target


def test_load_npz_refuses_damaged_members_and_sizes_it_cannot_hold(tmp_path):
    import struct
    import zipfile

    from modeswitch.atomic import load_npz

    good = tmp_path / "good.npz"
    np.savez_compressed(good, X=np.arange(4096, dtype=np.float64))
    with zipfile.ZipFile(good) as archive:
        info = archive.getinfo("X.npy")
    name_len, extra_len = struct.unpack("<HH", good.read_bytes()[26:30])
    data_at = info.header_offset + 30 + name_len + extra_len

    def flip_data(data):  # the deflated stream no longer inflates
        for i in range(data_at + 40, data_at + 80):
            data[i] ^= 0xFF

    def method_99(data):  # a compression method zipfile does not know
        for at in (4 + 4, data.rindex(b"PK\x01\x02") + 10):
            data[at : at + 2] = struct.pack("<H", 99)

    def encrypted(data):  # the "encrypted" flag, in both headers
        for at in (6, data.rindex(b"PK\x01\x02") + 8):
            data[at] |= 0x01

    for patch in (flip_data, method_99, encrypted):
        bad = _zip_patched(good, tmp_path / f"{patch.__name__}.npz", patch)
        with pytest.raises((ValueError, zipfile.BadZipFile)):
            load_npz(bad)
        with pytest.raises(DataError, match="not a readable"):
            load_dataset(bad)
    # a header that declares far more data than the member holds: numpy would allocate it
    header = {"descr": "<f8", "fortran_order": False, "shape": (10**6, 10**6, 100)}
    member = tmp_path / "X.npy"
    with open(member, "wb") as handle:
        np.lib.format.write_array_header_1_0(handle, header)
        handle.write(b"\0" * 8)
    with zipfile.ZipFile(tmp_path / "huge.npz", "w") as archive:
        archive.write(member, "X.npy")
    with pytest.raises(
        ValueError, match=r"member 'X.npy' declares shape \(1000000, 1000000, 100\)"
    ):
        load_npz(tmp_path / "huge.npz")
