"""Property-based tests of every file the tool reads: random bytes, random CSV grammar, random
NPZ members and random JSON. The property: a valid result or the tool's one-line error
(ModeswitchError), never another exception, and the CLI leaves no partial output behind.

Hypothesis runs derandomized, so the suite stays deterministic."""

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from modeswitch.cli import main
from modeswitch.completion import ErrorCurve
from modeswitch.completion.calibration import IntentCalibration
from modeswitch.data import load_dataset
from modeswitch.data.format import _KINDS as DATASET_FIELDS
from modeswitch.data.importer import import_csv_folder
from modeswitch.errors import ModeswitchError
from modeswitch.switching import EpisodeTable
from modeswitch.switching.dqn import load_agent
from modeswitch.switching.episodes import _TABLE_FIELDS as TABLE_FIELDS
from modeswitch.trajectory import load_predictor
from modeswitch.trajectory.io import FORMAT_NAME, MANIFEST, WEIGHTS
from test_data_format import make_dataset

FUZZ = settings(
    derandomize=True,
    max_examples=150,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=False)
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)


def _loads_or_fails_cleanly(load, path: Path) -> None:
    try:
        load(path)
    except ModeswitchError as exc:
        assert str(exc) and "\n" not in str(exc)


# --- random bytes -----------------------------------------------------------------------------


@FUZZ
@given(blob=st.binary(max_size=400))
def test_random_bytes_never_crash_a_loader(tmp_path, blob):
    path = tmp_path / "blob"
    path.write_bytes(blob)
    for load in (load_dataset, EpisodeTable.load, ErrorCurve.load, IntentCalibration.load):
        _loads_or_fails_cleanly(load, path)
    _loads_or_fails_cleanly(_intent_load, path)
    folder = tmp_path / "model"
    folder.mkdir(exist_ok=True)
    for name in (MANIFEST, WEIGHTS, "agent.json", "q_network.safetensors"):
        (folder / name).write_bytes(blob)
    _loads_or_fails_cleanly(load_predictor, folder)
    _loads_or_fails_cleanly(load_agent, folder)


def _intent_load(path: Path):
    from modeswitch.intent import IntentRecogniser

    return IntentRecogniser.load(path)


# --- random JSON ------------------------------------------------------------------------------


@FUZZ
@given(value=json_values, base=st.sampled_from(["curve", "calibration", "agent", "manifest"]))
def test_random_json_never_crashes_a_loader(tmp_path, value, base):
    path = tmp_path / "f.json"
    if base == "curve":
        curve = ErrorCurve("eps_c", np.array([10.0, 50.0]), np.array([0.5, 0.1]))
        path.write_text(json.dumps(_merged(curve.to_dict(), value)))
        _loads_or_fails_cleanly(ErrorCurve.load, path)
    elif base == "calibration":
        calibration = IntentCalibration((0.5, 1.0), (0.4, 0.9), 10)
        path.write_text(json.dumps(_merged(calibration.to_dict(), value)))
        _loads_or_fails_cleanly(IntentCalibration.load, path)
    else:
        folder = tmp_path / base
        folder.mkdir(exist_ok=True)
        name = "agent.json" if base == "agent" else MANIFEST
        doc = (
            {"format": "modeswitch-dqn-agent"}
            if base == "agent"
            else {"format": FORMAT_NAME, "format_version": 1}
        )
        (folder / name).write_text(json.dumps(_merged(doc, value)))
        _loads_or_fails_cleanly(load_agent if base == "agent" else load_predictor, folder)


def _merged(base: dict, value):
    return {**base, **value} if isinstance(value, dict) else value


# --- random NPZ members -----------------------------------------------------------------------

arrays = st.one_of(
    st.builds(np.array, st.text(max_size=4)),
    st.builds(np.array, st.integers(-5, 5)),
    st.builds(np.array, st.lists(st.integers(-3, 30), max_size=5)),
    st.builds(np.array, st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5)),
    st.builds(np.array, st.lists(st.text(max_size=3), max_size=4)),
    st.builds(lambda n: np.zeros((2, n)), st.integers(0, 25)),
    st.builds(lambda n: np.zeros((n,), dtype=bool), st.integers(0, 25)),
)


def _npz(members: dict[str, np.ndarray]) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **members)
    return buffer.getvalue()


def _members(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


@pytest.fixture(scope="module")
def valid_npz(tmp_path_factory):
    folder = tmp_path_factory.mktemp("valid")
    make_dataset().save(folder / "data.npz")
    beliefs = np.full((19, 2), 0.5)
    EpisodeTable(beliefs, np.array([0, 5, 13, 19]), np.array([0, 1, 0]), ("a", "b")).save(
        folder / "table.npz"
    )
    return {"data": _members(folder / "data.npz"), "table": _members(folder / "table.npz")}


@FUZZ
@given(
    kind=st.sampled_from(["data", "table"]),
    drop=st.booleans(),
    changes=st.dictionaries(
        st.sampled_from(sorted(set(DATASET_FIELDS) | set(TABLE_FIELDS))),
        arrays,
        min_size=1,
        max_size=3,
    ),
)
def test_random_npz_members_never_crash_a_loader(tmp_path, valid_npz, kind, drop, changes):
    members = dict(valid_npz[kind])
    for key, value in changes.items():
        if drop:
            members.pop(key, None)
        else:
            members[key] = value
    path = tmp_path / f"{kind}.npz"
    path.write_bytes(_npz(members))
    _loads_or_fails_cleanly(load_dataset if kind == "data" else EpisodeTable.load, path)


def test_a_zip_that_is_not_an_npz_is_a_clean_error(tmp_path):
    path = tmp_path / "d.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("k.npy", b"not an array")
    with pytest.raises(ModeswitchError):
        load_dataset(path)


# --- random CSV grammar -----------------------------------------------------------------------

cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**40), 10**40).map(str),
    st.sampled_from(["", "nan", "1e39", "-0", "true", "a", " 1", "1,5", '"2"']),
    st.text(alphabet="0123456789.-e ", max_size=6),
)
headers = st.lists(
    st.sampled_from(
        [
            "time",
            "t",
            "x",
            "y",
            "label",
            "ee_x",
            "ee_y",
            "ee_z",
            "pen_down",
            "",
            "x",
            "\ufefftime",
            "force",
        ]
    ),
    min_size=1,
    max_size=6,
)


@FUZZ
@given(
    header=headers,
    rows=st.lists(st.lists(cells, min_size=0, max_size=7), max_size=8),
    sep=st.sampled_from([",", ";", "\t"]),
    bom=st.booleans(),
)
def test_random_csv_imports_cleanly_or_fails_with_one_line(tmp_path, header, rows, sep, bom):
    root = tmp_path / "rec"
    (root / "a").mkdir(parents=True, exist_ok=True)
    text = "\n".join(sep.join(row) for row in [header, *rows]) + "\n"
    (root / "a" / "one.csv").write_bytes(("\ufeff" if bom else "").encode() + text.encode())
    try:
        dataset = import_csv_folder(root)
    except ModeswitchError:
        dataset = None
    out = tmp_path / "out.npz"
    out.unlink(missing_ok=True)
    code = main(["dataset", "import", str(root), "--out", str(out)])
    assert code == (2 if dataset is None else 0)
    assert out.exists() == (dataset is not None)
    if dataset is not None:
        assert len(load_dataset(out)) == len(dataset)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@FUZZ
@given(blob=st.binary(max_size=200))
def test_random_bytes_as_csv_never_crash_the_importer(tmp_path, blob):
    root = tmp_path / "rec"
    (root / "a").mkdir(parents=True, exist_ok=True)
    (root / "a" / "one.csv").write_bytes(blob)
    try:
        import_csv_folder(root)
    except ModeswitchError as exc:
        assert "\n" not in str(exc)
