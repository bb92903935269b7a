"""Importing a folder of CSV recordings, and every way such a folder can be wrong."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from modeswitch.cli import main
from modeswitch.data import load_dataset
from modeswitch.data.importer import ImportConfig, import_csv_folder
from modeswitch.errors import DataError


def write_csv(path: Path, header: list[str], rows: list[list[object]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [",".join(header)] + [",".join(str(c) for c in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def good_rows(n=6, offset=0.0):
    return [[round(0.02 * i, 3), offset + i, 2 * i] for i in range(n)]


@pytest.fixture()
def folder(tmp_path: Path) -> Path:
    root = tmp_path / "rec"
    write_csv(root / "wave" / "one.csv", ["time", "x", "y"], good_rows(6))
    write_csv(root / "wave" / "two.csv", ["time", "x", "y"], good_rows(9, 1.0))
    write_csv(root / "circle" / "three.csv", ["time", "x", "y"], good_rows(7, 2.0))
    return root


def test_import_by_subfolder_label(folder):
    dataset = import_csv_folder(folder)
    assert dataset.classes == ("circle", "wave")
    assert dataset.channels == ("x", "y")
    assert sorted(dataset.lengths.tolist()) == [6, 7, 9]
    circle = next(e for e in dataset if e.label == "circle")
    np.testing.assert_allclose(circle.k[0], 2.0 + np.arange(7))
    assert circle.slot_period_s == pytest.approx(0.02)


def test_label_column_and_optional_paths(tmp_path):
    header = ["t", "label", "force", "ee_x", "ee_y", "ee_z", "pen_down"]
    rows = [[0.01 * i, "a", i, 0.1 * i, 0, 0, i % 2] for i in range(5)]
    write_csv(tmp_path / "r" / "x.csv", header, rows)
    dataset = import_csv_folder(tmp_path / "r")
    assert dataset.channels == ("force",) and dataset.classes == ("a",)
    assert dataset[0].ee.shape == (3, 5)
    np.testing.assert_array_equal(dataset[0].pen_down, [False, True, False, True, False])


def expect_error(root: Path, pattern: str, **options):
    with pytest.raises(DataError, match=pattern):
        import_csv_folder(root, ImportConfig(**options))


def test_columns_that_differ_from_the_others(folder):
    write_csv(folder / "wave" / "zz.csv", ["time", "x", "z"], good_rows(6))
    expect_error(folder, r"zz\.csv, row 1: columns \['time', 'x', 'z'\] differ")


def test_missing_time_column(tmp_path):
    write_csv(tmp_path / "r" / "a" / "f.csv", ["x", "y"], [[1, 2]] * 6)
    expect_error(tmp_path / "r", r"f\.csv: no time column")


def test_non_numeric_cell_names_row_and_column(folder):
    rows = good_rows(6)
    rows[3][2] = "oops"
    write_csv(folder / "wave" / "bad.csv", ["time", "x", "y"], rows)
    expect_error(folder, r"bad\.csv, row 5, column 'y': 'oops' is not a number")


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_nan_or_infinite_values(folder, value):
    rows = good_rows(6)
    rows[2][1] = value
    write_csv(folder / "wave" / "bad.csv", ["time", "x", "y"], rows)
    expect_error(folder, r"bad\.csv, row 4, column 'x'.*not finite")


def test_values_float32_cannot_store_are_rejected_at_import(folder, tmp_path):
    rows = good_rows(6)
    rows[3][2] = "1e39"
    write_csv(folder / "wave" / "big.csv", ["time", "x", "y"], rows)
    expect_error(folder, r"big\.csv, row 5, column 'y'.*outside the range")


def test_a_byte_order_mark_before_the_header_is_ignored(tmp_path):
    path = write_csv(
        tmp_path / "r" / "a" / "x.csv", ["time", "x"], [[0.01 * i, i] for i in range(5)]
    )
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    dataset = import_csv_folder(tmp_path / "r")
    assert dataset.channels == ("x",) and dataset.lengths.tolist() == [5]


def test_timestamps_that_do_not_increase(folder):
    rows = good_rows(6)
    rows[4][0] = rows[3][0]
    write_csv(folder / "wave" / "bad.csv", ["time", "x", "y"], rows)
    expect_error(folder, r"bad\.csv, row 6, column 'time': timestamps must increase")


def test_too_few_slots(folder):
    write_csv(folder / "wave" / "short.csv", ["time", "x", "y"], good_rows(2))
    expect_error(folder, r"short\.csv: 2 slots, expected at least")


def test_empty_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    expect_error(tmp_path / "empty", "holds no .csv files")


def test_not_a_folder(tmp_path):
    expect_error(tmp_path / "missing", "not a folder")


def test_unknown_label(folder):
    expect_error(folder, r"unknown label 'wave'", classes=("circle",))


def test_missing_label(tmp_path):
    write_csv(tmp_path / "r" / "top.csv", ["time", "x", "y"], good_rows(6))
    expect_error(tmp_path / "r", r"top\.csv: missing label")


def test_ragged_row(folder):
    path = folder / "wave" / "ragged.csv"
    path.write_text("time,x,y\n0,1,2\n0.1,1\n0.2,1,2\n0.3,1,2\n0.4,1,2\n")
    expect_error(folder, r"ragged\.csv, row 3: 2 cells, expected 3")


def test_cli_import_writes_a_loadable_file(folder, tmp_path, capsys):
    out = tmp_path / "out.npz"
    assert main(["dataset", "import", str(folder), "--out", str(out)]) == 0
    assert len(load_dataset(out)) == 3


def test_cli_error_is_clear_and_leaves_nothing_behind(folder, tmp_path):
    rows = good_rows(6)
    rows[1][1] = "x1"
    write_csv(folder / "wave" / "bad.csv", ["time", "x", "y"], rows)
    out = tmp_path / "out.npz"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "modeswitch.cli",
            "dataset",
            "import",
            str(folder),
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "bad.csv, row 3, column 'x'" in proc.stderr
    assert not out.exists() and list(tmp_path.glob(".out.npz*")) == []


def test_cli_load_error_for_a_truncated_file(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 truncated")
    proc = subprocess.run(
        [sys.executable, "-m", "modeswitch.cli", "dataset", "inspect", str(bad)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "bad.npz" in proc.stderr


def test_a_label_column_named_by_the_user_must_be_there(folder):
    # the folder's files label themselves by sub-folder, which a named column must not replace
    expect_error(folder, r"circle.*three\.csv, column 'lab': no column 'lab'", label_column="lab")
    header = ["time", "lab", "x"]
    write_csv(folder.parent / "own" / "f.csv", header, [[0.01 * i, "z", i] for i in range(5)])
    dataset = import_csv_folder(folder.parent / "own", ImportConfig(label_column="lab"))
    assert dataset.classes == ("z",) and dataset.channels == ("x",)


def test_a_column_of_labels_under_another_name_points_to_the_option(tmp_path):
    rows = [[0.01 * i, "a", i] for i in range(5)]
    write_csv(tmp_path / "r" / "x.csv", ["time", "Label", "x"], rows)
    expect_error(tmp_path / "r", r"column 'Label': 'a' is not a number.*--label-column Label")


def test_cli_import_refuses_to_write_over_one_of_the_recordings(folder, capsys):
    target = folder / "wave" / "one.csv"
    before = target.read_bytes()
    with pytest.raises(SystemExit) as stopped:  # only an .npz may be written: never a CSV
        main(["dataset", "import", str(folder), "--out", str(target)])
    assert stopped.value.code == 2
    assert "expected a file name ending in '.npz'" in capsys.readouterr().err
    assert target.read_bytes() == before
