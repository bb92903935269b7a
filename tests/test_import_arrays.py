"""Importing recordings held as arrays in aeon's (cases, channels, time) layout."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from modeswitch.cli import main
from modeswitch.data import load_dataset
from modeswitch.data.arrays import ArrayImportConfig, import_arrays
from modeswitch.errors import DataError


def saved(tmp_path: Path, name: str = "arrays.npz", **arrays: np.ndarray) -> Path:
    path = tmp_path / name
    np.savez(path, **arrays)
    return path


def cases(n: int = 4, channels: int = 2, time: int = 12) -> np.ndarray:
    return np.arange(n * channels * time, dtype=np.float64).reshape(n, channels, time)


def test_each_case_becomes_an_episode_on_the_slot_grid(tmp_path):
    X = cases()
    path = saved(tmp_path, X=X, y=np.array(["b", "a", "b", "a"]), channels=np.array(["p", "q"]))
    dataset = import_arrays(path, ArrayImportConfig(slot_period_s=0.02))
    assert dataset.classes == ("a", "b") and dataset.channels == ("p", "q")
    assert [dataset.classes[i] for i in dataset.labels] == ["b", "a", "b", "a"]
    np.testing.assert_array_equal(dataset[2].k, X[2])
    np.testing.assert_allclose(dataset[2].t, 0.02 * np.arange(12))


def test_unequal_lengths_by_nan_padding_or_by_lengths(tmp_path):
    X = cases()
    X[1, :, 7:] = np.nan
    X[2, 0, 10:] = np.nan  # one channel's NaN pads the slot too
    padded = import_arrays(saved(tmp_path, X=X, y=np.array([0, 1, 0, 1])))
    assert padded.lengths.tolist() == [12, 7, 10, 12] and padded.channels == ("c0", "c1")
    assert padded.classes == ("0", "1")
    twelve = import_arrays(saved(tmp_path, "n.npz", X=cases(12), y=np.arange(12)))
    assert twelve.classes == tuple(str(i) for i in range(12))  # 2 before 10
    assert twelve.labels.tolist() == list(range(12))
    given = import_arrays(
        saved(tmp_path, "l.npz", X=cases(), y=np.arange(4) % 2, lengths=[5, 6, 7, 8])
    )
    assert given.lengths.tolist() == [5, 6, 7, 8]
    np.testing.assert_array_equal(given[0].k, cases()[0, :, :5])


def test_one_channel_cases_may_drop_the_channel_axis(tmp_path):
    dataset = import_arrays(saved(tmp_path, X=cases(channels=1)[:, 0], y=np.arange(4) % 2))
    assert dataset.n_channels == 1 and dataset.lengths.tolist() == [12] * 4


@pytest.mark.parametrize(
    ("arrays", "pattern"),
    [
        ({"y": np.arange(4)}, r"field 'X': missing: expected \(cases, channels, time\)"),
        ({"X": cases()}, "field 'y': missing"),
        ({"X": cases(), "y": np.arange(3)}, r"field 'y': shape \(3,\), expected \(4,\)"),
        ({"X": cases()[0, 0], "y": np.arange(4)}, r"field 'X': shape \(12,\)"),
        ({"X": cases(), "y": np.array([0.5, 1, 0, 1])}, "whole numbers"),
        ({"X": np.where(np.arange(12) == 3, np.nan, cases()), "y": np.arange(4)}, "NaN at slot 3"),
        ({"X": cases(time=12), "y": np.arange(4), "lengths": [5, 3, 5, 5]}, "case 1: 3 slots"),
        ({"X": cases(), "y": np.arange(4), "lengths": [5, 6, 7, 13]}, "case 3: 13 slots"),
        ({"X": np.full((4, 2, 12), np.inf), "y": np.arange(4)}, "infinite values"),
        ({"X": cases(), "y": np.arange(4), "channels": np.array(["a"])}, "field 'channels'"),
        ({"X": np.zeros((4, 2, 0)), "y": np.arange(4)}, r"shape \(4, 2, 0\): expected .*4 time"),
        ({"X": cases() * 1j, "y": np.arange(4)}, "complex128, expected .* real numbers"),
        ({"X": cases(), "y": np.array([b"\xff", b"a", b"a", b"a"])}, "not UTF-8 text"),
        ({"X": cases(), "y": np.array([1e300, 1, 0, 1])}, "whole numbers"),
        ({"X": cases(), "y": np.array(["a", " ", "a", "b"])}, "case 1: an empty label"),
        (
            {"X": cases(), "y": np.arange(4), "lengths": np.array([2**64 - 5, 5, 5, 5], np.uint64)},
            f"case 0: {2**64 - 5} slots, expected 4 to 12",
        ),
    ],
)
def test_bad_arrays_name_the_file_and_the_field(tmp_path, arrays, pattern):
    with pytest.raises(DataError, match=rf"arrays\.npz.*{pattern}"):
        import_arrays(saved(tmp_path, **arrays))


def test_object_arrays_are_refused_without_unpickling(tmp_path):
    ragged = np.empty(2, dtype=object)
    ragged[0], ragged[1] = np.zeros((1, 5)), np.zeros((1, 7))
    path = tmp_path / "arrays.npz"
    np.savez(path, X=ragged, y=np.arange(2))
    with pytest.raises(
        DataError, match=r"object arrays, which are never unpickled.*padded with NaN"
    ):
        import_arrays(path)


def test_unknown_labels_are_refused(tmp_path):
    path = saved(tmp_path, X=cases(), y=np.array(["a", "b", "a", "c"]))
    with pytest.raises(DataError, match=r"field 'y': unknown labels \['c'\]"):
        import_arrays(path, ArrayImportConfig(classes=("a", "b")))


def test_cli_imports_arrays_and_refuses_the_csv_options(tmp_path, capsys):
    path = saved(tmp_path, X=cases(), y=np.array(["a", "b", "a", "b"]))
    out = tmp_path / "d.npz"
    argv = ["dataset", "import", str(path), "--out", str(out)]
    assert main([*argv, "--slot-period", "0.05"]) == 0
    dataset = load_dataset(out)
    assert len(dataset) == 4 and dataset[0].slot_period_s == 0.05
    out.unlink()
    assert main([*argv, "--label-column", "y"]) == 2
    assert "--label-column: not for an NPZ of arrays" in capsys.readouterr().err
    assert not out.exists()


def test_labels_and_channel_names_are_read_as_the_csv_importer_reads_them(tmp_path):
    path = saved(
        tmp_path,
        X=cases(),
        y=np.array(["a ", " a", "--3", "01"]),
        channels=np.array([b"p", b"q"]),
    )
    dataset = import_arrays(path)
    assert dataset.channels == ("p", "q")  # bytes decoded
    # stripped; the whole numbers first, and '--3' is text, not a number
    assert dataset.classes == ("01", "--3", "a")
    assert [dataset.classes[i] for i in dataset.labels] == ["a", "a", "--3", "01"]
    ties = import_arrays(saved(tmp_path, "t.npz", X=cases(), y=np.array(["1", "01", "1", "01"])))
    assert ties.classes == ("01", "1")  # equal as numbers, ordered as text


def test_a_data_set_file_is_not_imported_again(tmp_path):
    path = saved(tmp_path, X=cases(), y=np.arange(4) % 2)
    import_arrays(path).save(tmp_path / "set.npz")
    with pytest.raises(DataError, match="is a modeswitch data set already"):
        import_arrays(tmp_path / "set.npz")


def test_a_missing_source_or_a_period_that_overflows_is_a_clear_error(tmp_path, capsys):
    out = tmp_path / "d.npz"
    assert main(["dataset", "import", str(tmp_path / "nosuch.npz"), "--out", str(out)]) == 2
    assert "nosuch.npz: no such file or folder" in capsys.readouterr().err
    path = saved(tmp_path, X=cases(), y=np.array([0, 1, 0, 1]))
    with pytest.raises(DataError, match=r"slot_period_s.*makes the last of 12 timestamps overflow"):
        import_arrays(path, ArrayImportConfig(slot_period_s=1e308))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy overflow warning on the way
        code = main(["dataset", "import", str(path), "--out", str(out), "--slot-period", "1e308"])
    assert code == 2 and "overflow" in capsys.readouterr().err and not out.exists()
