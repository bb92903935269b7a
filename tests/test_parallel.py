"""The shared worker pool and the batches submitted ahead of their collection."""

from __future__ import annotations

import os
import time
from concurrent.futures.process import BrokenProcessPool

import pytest

from modeswitch import parallel
from modeswitch.errors import ModeswitchError


def _start_and_hold(job: tuple[str, float]) -> tuple[str, float, float, int]:
    """(name, start, end, pid) of a job that holds its worker for ``job[1]`` seconds."""
    name, hold = job
    start = time.monotonic()
    time.sleep(hold)
    return name, start, time.monotonic(), os.getpid()


def _exit_worker(x: int) -> int:
    if x == 1:
        os._exit(3)  # a worker that dies: killed, out of memory, a crash in a C extension
    time.sleep(0.2)
    return x


def _fail_on_odd(x: int) -> int:
    if x % 2:
        raise ModeswitchError(f"job {x} is odd")
    return x


def test_batches_share_one_pool_and_map_jobs_goes_before_the_batch_submitted_ahead():
    ahead_jobs = [(f"ahead{i}", 0.3) for i in range(4)]
    with parallel.shared_workers(), parallel.recording() as batches:
        ahead = parallel.submit_jobs(_start_and_hold, ahead_jobs, 2, "ahead", progress=False)
        now = parallel.map_jobs(
            _start_and_hold, [("now0", 0.0), ("now1", 0.0)], 2, "now", progress=False
        )
        later = list(ahead.results())
    # two of the batch submitted ahead took the idle workers; map_jobs's jobs came next, before
    # the other two of it
    assert [r[0] for r in later] == [name for name, _ in ahead_jobs]
    first_two_end = min(r[2] for r in later[:2])
    assert all(r[1] >= first_two_end for r in now)
    assert all(r[1] >= min(n[2] for n in now) for r in later[2:])
    # one pool of two processes ran all of them
    assert len({r[3] for r in [*now, *later]}) == 2
    assert [b.desc for b in batches] == ["now", "ahead"]  # recorded when collected
    assert batches[1].ahead_s > 0.0 and len(batches[1].tasks) == 4
    assert parallel._STATE.pool is None and not parallel._STATE.sharing


def test_a_failed_job_is_raised_when_collected_and_the_pool_serves_the_next_batch():
    with parallel.shared_workers():
        failing = parallel.submit_jobs(_fail_on_odd, [0, 1, 2], 2, "odd", progress=False)
        with pytest.raises(ModeswitchError, match="job 1 is odd"):
            list(failing.results())
        assert parallel.map_jobs(_fail_on_odd, [0, 2, 4], 2, "even", progress=False) == [0, 2, 4]
        with pytest.raises(ModeswitchError, match="already collected"):
            list(failing.results())


def test_a_batch_being_collected_goes_before_one_submitted_ahead_earlier():
    with parallel.shared_workers():
        other = parallel.submit_jobs(
            _start_and_hold, [(f"other{i}", 0.3) for i in range(6)], 2, "other", progress=False
        )
        own = parallel.submit_jobs(
            _start_and_hold, [("own0", 0.0), ("own1", 0.0)], 2, "own", progress=False
        )
        mine = list(own.results())
        theirs = list(other.results())
    # the two of ``other`` that took the idle workers finish; then ``own`` (being collected)
    assert all(r[1] >= min(t[2] for t in theirs[:2]) for r in mine)
    assert all(t[1] >= min(r[2] for r in mine) for t in theirs[2:])


def test_a_dead_worker_fails_the_batch_instead_of_hanging_and_a_late_collection_is_an_error():
    dying = pytest.raises(ModeswitchError, match="dying: a worker process died")
    with dying as died, parallel.shared_workers():
        parallel.map_jobs(_exit_worker, [0, 1, 2, 3], 2, "dying", progress=False)
    assert isinstance(died.value.__cause__, BrokenProcessPool)
    with parallel.shared_workers():
        late = parallel.submit_jobs(_start_and_hold, [("late", 5.0)] * 3, 2, "late", progress=False)
    started = time.monotonic()
    with pytest.raises(ModeswitchError, match="ended before this batch was collected"):
        list(late.results())
    assert time.monotonic() - started < 1.0  # the workers were stopped, not waited for


def test_when_workers_stop_waits_for_the_outermost_block():
    called = []
    with parallel.shared_workers():
        with parallel.shared_workers():
            parallel.when_workers_stop(lambda: called.append("inner"))
        assert called == []
    assert called == ["inner"]
    parallel.when_workers_stop(lambda: called.append("now"))
    assert called == ["inner", "now"]


def test_without_a_shared_pool_a_batch_submitted_ahead_runs_when_collected():
    batch = parallel.submit_jobs(_fail_on_odd, [0, 2], 1, "in process", progress=False)
    with parallel.recording() as batches:
        assert list(batch.results()) == [0, 2]
    assert [r.where.endswith(f":{os.getpid()}") for r in batches[0].tasks] == [True, True]
