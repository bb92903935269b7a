"""Cached stages: finished stages are skipped, a changed configuration reruns, partial work is
never mistaken for finished work."""

import pytest

from modeswitch.experiments.stages import run_stage


def test_finished_stage_is_skipped_and_changed_config_reruns(tmp_path):
    calls = []

    def body(work):
        calls.append(work)
        (work / "out.txt").write_text("done")
        return {"value": len(calls)}

    first = run_stage(tmp_path, "s", {"a": 1}, {}, body)
    again = run_stage(tmp_path, "s", {"a": 1}, {}, body)
    changed = run_stage(tmp_path, "s", {"a": 2}, {}, body)
    assert len(calls) == 2
    assert not first.cached and again.cached and not changed.cached
    assert again.summary == {"value": 1} and changed.summary == {"value": 2}
    assert (first.folder / "out.txt").read_text() == "done"
    assert first.folder != changed.folder


def test_interrupted_stage_leaves_no_finished_folder(tmp_path):
    def crash(work):
        (work / "half.txt").write_text("half")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        run_stage(tmp_path, "s", {"a": 1}, {}, crash)
    assert list((tmp_path / "stages").iterdir()) == []  # no finished folder, no partial one
    result = run_stage(tmp_path, "s", {"a": 1}, {}, lambda work: {"ok": True})
    assert not result.cached and result.summary == {"ok": True}
    assert not (result.folder / "half.txt").exists()


def test_changed_inputs_rerun(tmp_path):
    a = run_stage(tmp_path, "s", {"a": 1}, {"data": "hash1"}, lambda w: {})
    b = run_stage(tmp_path, "s", {"a": 1}, {"data": "hash2"}, lambda w: {})
    assert a.key != b.key and not b.cached


@pytest.mark.parametrize("damage", ["truncate marker", "truncate output", "delete output"])
def test_a_damaged_cached_stage_is_recomputed_with_a_warning(tmp_path, damage):
    calls = []

    def body(work):
        calls.append(1)
        (work / "out.npz").write_bytes(b"x" * 1000)
        return {"value": len(calls)}

    first = run_stage(tmp_path, "s", {"a": 1}, {}, body)
    if damage == "truncate marker":
        marker = first.folder / "stage.json"
        marker.write_text(marker.read_text()[:20])
    elif damage == "truncate output":
        (first.folder / "out.npz").write_bytes(b"x" * 10)
    else:
        (first.folder / "out.npz").unlink()
    with pytest.warns(UserWarning, match="damaged"):
        healed = run_stage(tmp_path, "s", {"a": 1}, {}, body)
    assert not healed.cached and calls == [1, 1]
    assert (healed.folder / "out.npz").read_bytes() == b"x" * 1000
    assert run_stage(tmp_path, "s", {"a": 1}, {}, body).cached  # and stays healed
