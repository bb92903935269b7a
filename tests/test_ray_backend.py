"""The Ray backend (the 'ray' extra; skipped without it, run by .ci/run after installing it):
the tiny profile on a local Ray of 2 CPUs writes the serial run's results, stage by stage; a
task whose worker dies or that raises is submitted again, with a warning; one that keeps
failing is a clear error naming the job."""

import json
import os
import socket
import sys
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from modeswitch import parallel  # noqa: E402
from modeswitch.data import build  # noqa: E402
from modeswitch.errors import ModeswitchError, ModeswitchWarning  # noqa: E402
from modeswitch.experiments import reproduce as rep  # noqa: E402

pytestmark = pytest.mark.ray

# Wall times, and what they are measured on: the only fields of results.json that may differ.
TIMINGS = ("timings_s", "software")


def comparable(results: dict) -> dict:
    """results.json less its wall times (and whether the data set stage was cached)."""
    out = json.loads(json.dumps({k: v for k, v in results.items() if k not in TIMINGS}))
    out["dataset"].pop("cached")
    out["intent"].pop("train_seconds_total")
    for method in ("lstm", "cnn"):
        out["trajectory"][method].pop("fit_time_s")
    return out


@pytest.fixture(scope="module")
def local_ray():
    os.environ.setdefault("RAY_DISABLE_USAGE_STATS", "1")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    # the jobs below live in this test module, which the Ray workers cannot import
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def both_runs(local_ray, tmp_path_factory):
    root = tmp_path_factory.mktemp("backends")
    serial = rep.reproduce("tiny", root / "serial", progress=False)
    on_ray = rep.reproduce("tiny", root / "ray", progress=False, backend="ray")
    return root, serial, on_ray


def test_ray_results_equal_the_serial_results(both_runs):
    root, serial, on_ray = both_runs
    written = {b: json.loads((root / b / "results.json").read_text()) for b in ("serial", "ray")}
    assert comparable(written["ray"]) == comparable(written["serial"])
    assert on_ray["stage_keys"] == serial["stage_keys"]  # the backend is not in the cache key


def test_ray_run_records_every_task(both_runs):
    root, _, _ = both_runs
    tasks = json.loads((root / "ray" / "tasks.json").read_text())
    assert tasks["backend"] == "ray"
    summary = tasks["summary"]
    for stage in ("intent", "trajectory", "agent", "agent_other_mapping", "sessions"):
        assert summary[stage]["tasks"] >= 1 and summary[stage]["retries"] == 0
    assert summary["intent"]["tasks"] == 2  # the two folds
    assert summary["dataset"]["tasks"] == 1  # 16 letters, one task of up to 25
    assert summary["sessions"]["tasks"] == 4  # main, loss sweep, rho sweep, threshold variant
    places = {t["where"] for b in tasks["stages"]["trajectory"]["batches"] for t in b["tasks"]}
    assert f"{socket.gethostname()}:{os.getpid()}" not in places  # in Ray's workers, not here
    serial = json.loads((root / "serial" / "tasks.json").read_text())
    # trajectory: 4 CV fits, 8 completion runs (4 kinds x 2 lengths), and 2 each for the
    # recognised intention's and the re-planned switches' re-executions
    assert serial["backend"] == "serial" and serial["summary"]["trajectory"]["tasks"] == 16
    projection = serial["projection_s"]
    assert projection["1"] >= projection["2"] >= projection["critical_path"] > 0


def test_a_ray_rerun_resumes_from_the_cache(both_runs):
    root, _, _ = both_runs
    first = json.loads((root / "ray" / "results.json").read_text())
    rep.reproduce("tiny", root / "ray", progress=False, backend="ray")
    tasks = json.loads((root / "ray" / "tasks.json").read_text())
    assert all(entry["cached"] for entry in tasks["summary"].values())
    again = json.loads((root / "ray" / "results.json").read_text())
    assert comparable(again) == comparable(first)


def test_the_data_set_build_on_ray_equals_the_serial_build(local_ray, monkeypatch):
    monkeypatch.setattr(build, "RAY_EPISODES_PER_TASK", 2)  # 3 tasks, the last one short
    spec = build.BuildConfig(samples=5, seed=3)
    serial = build.build_dataset(spec, workers=1, progress=False)
    with parallel.recording() as batches, parallel.backend("ray"):
        on_ray = build.build_dataset(spec, progress=False)
    assert [len(b.tasks) for b in batches] == [3]
    assert [e.seed for e in on_ray] == [e.seed for e in serial]
    for a, b in zip(serial, on_ray, strict=True):
        assert a.label == b.label
        for name in ("k", "t", "ee", "pen_down"):
            assert (getattr(a, name) == getattr(b, name)).all()
            assert getattr(b, name).flags.writeable


def crash_once(job: tuple[str, int]) -> int:
    """Job 1's worker dies the first time; every job returns ten times its number."""
    folder, number = job
    marker = Path(folder) / f"crashed-{number}"
    if number == 1 and not marker.exists():
        marker.touch()
        os._exit(1)
    return 10 * number


def always_fails(number: int) -> int:
    if number == 1:
        raise RuntimeError("boom on purpose")
    return number


def bad_input(number: int) -> int:
    raise ModeswitchError(f"job {number} has a bad input")


def test_a_lost_worker_is_retried_and_reported(local_ray, tmp_path):
    jobs = [(str(tmp_path), n) for n in range(3)]
    with (
        parallel.backend("ray"),
        parallel.recording() as batches,
        pytest.warns(ModeswitchWarning, match=r"crashing: job 2 of 3 \(crash_once\) failed on Ray"),
    ):
        results = parallel.map_jobs(crash_once, jobs, 1, "crashing", progress=False)
    assert results == [0, 10, 20]
    assert [t.attempts for t in batches[0].tasks] == [1, 2, 1]


def test_a_task_failing_on_every_try_is_a_clear_error(local_ray):
    with (
        parallel.backend("ray"),
        pytest.warns(ModeswitchWarning, match="submitting it again") as warned,
        pytest.raises(ModeswitchError, match=r"failing: job 2 of 2 .*3 Ray tries.*boom on purpose"),
    ):
        parallel.map_jobs(always_fails, [0, 1], 1, "failing", progress=False)
    assert len([w for w in warned if issubclass(w.category, ModeswitchWarning)]) == 2


def test_a_modeswitch_error_of_the_job_is_raised_at_once(local_ray):
    with (
        parallel.backend("ray"),
        pytest.raises(ModeswitchError, match=r"^job 0 has a bad input$"),
    ):
        parallel.map_jobs(bad_input, [0], 1, "bad", progress=False)
