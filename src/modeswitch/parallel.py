"""Independent jobs on worker processes or Ray tasks, in order, with a progress bar.

One torch thread per worker: on a small machine two single-threaded processes train two models
faster than one process with two threads (measured in docs/benchmarks.md). Workers are spawned,
not forked: a forked child of a process that has run torch's thread pool can hang.

The backend is chosen by whoever runs the pipeline, not by the stages (their configurations are
their cache keys, and the backend changes neither those nor the results): inside
``with backend("ray"):`` every job of ``map_jobs`` and ``iterate_jobs`` is a Ray task of one CPU,
on the local machine or on the cluster ``ray.init`` connects to. A task that fails or whose
worker is lost is submitted again, up to ``RAY_RETRIES`` times, each time with a warning that
names it; one that still fails raises a ``ModeswitchError`` naming the job. ``recording()``
collects the wall time of every job, the per-task breakdown of docs/benchmarks.md.

Inside ``with shared_workers():`` (the pipeline runs in one) the serial backend's batches share
one pool of worker processes for the whole block, started once, and ``submit_jobs`` hands a
batch to it ahead of time: its jobs start on the workers that are idle, and where jobs wait for
a worker, those of ``map_jobs`` and of a batch being collected go first (a running job is never
stopped for another). Its results are collected later, by the stage that needs them. Outside
that block a batch submitted ahead runs when it is collected.
"""

from __future__ import annotations

import functools
import heapq
import itertools
import multiprocessing
import os
import socket
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from typing import Any, TypeVar

from tqdm.auto import tqdm

from modeswitch.errors import ModeswitchError, ModeswitchWarning

Job = TypeVar("Job")

SERIAL = "serial"
RAY = "ray"
BACKENDS = (SERIAL, RAY)
RAY_RETRIES = 2  # submissions after the first, for a task that raised or whose worker was lost
RAY_MISSING = "--backend ray needs the extra 'ray': pip install -e '.[ray]'"


@dataclass
class TaskRecord:
    """One job: its wall time where it ran, how many submissions it took and where it ran."""

    index: int
    seconds: float
    attempts: int
    where: str


@dataclass
class BatchRecord:
    """One batch (a call of ``map_jobs``/``iterate_jobs``, or a ``JobBatch`` collected): its
    wall time and its jobs."""

    desc: str
    backend: str
    seconds: float = 0.0  # from its collection's start to its last result
    tasks: list[TaskRecord] = field(default_factory=list)
    # how long before its collection it was handed to the workers (``submit_jobs``)
    ahead_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class _State:
    backend: str = SERIAL
    recorders: list[list[BatchRecord]] = field(default_factory=list)
    sharing: bool = False  # inside ``shared_workers()``
    pool: _WorkerPool | None = None  # its pool, started by the first batch that needs one
    at_end: list[Callable[[], None]] = field(default_factory=list)  # ``when_workers_stop``


_STATE = _State()


def one_torch_thread() -> None:
    import torch

    torch.set_num_threads(1)


def current_backend() -> str:
    return _STATE.backend


def out_of_process(workers: int) -> bool:
    """Whether ``map_jobs(..., workers)`` runs its jobs outside this process (more than one
    worker, or the Ray backend): the jobs must then be picklable and hand back what they make."""
    return workers > 1 or _STATE.backend == RAY


def import_ray() -> Any:
    """``ray``, or the one-line error that says how to install it."""
    os.environ.setdefault("RAY_DISABLE_USAGE_STATS", "1")
    try:
        import ray
    except ImportError:
        raise ModeswitchError(RAY_MISSING) from None
    return ray


@contextmanager
def backend(name: str, address: str | None = None) -> Iterator[None]:
    """Run the jobs of ``map_jobs``/``iterate_jobs`` on ``name`` (``serial``: this process or
    the callers' worker processes; ``ray``: Ray tasks) inside the block.

    With ``ray``, a Ray already initialised in this process is used as it is; otherwise
    ``ray.init`` starts a new local Ray on this machine's cores (``address`` None) or connects
    to the cluster at ``address`` (``auto``: the one ``ray start`` or ``RAY_ADDRESS`` names),
    and the block's end shuts it down again."""
    if name not in BACKENDS:
        raise ModeswitchError(f"backend {name!r} is unknown; expected one of {', '.join(BACKENDS)}")
    if name == SERIAL and address is not None:
        raise ModeswitchError("--address names a Ray cluster; it needs --backend ray")
    started = False
    if name == RAY:
        ray = import_ray()
        if not ray.is_initialized():
            _init_ray(ray, address)
            started = True
    previous, _STATE.backend = _STATE.backend, name
    try:
        yield
    finally:
        _STATE.backend = previous
        if started:
            import_ray().shutdown()


def _init_ray(ray: Any, address: str | None) -> None:
    import logging

    try:  # "local": a new Ray of this machine's cores, even where `ray start` left one running
        ray.init(address=address or "local", include_dashboard=False, logging_level=logging.WARNING)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        where = f"the Ray cluster at {address!r}" if address else "a local Ray"
        raise ModeswitchError(f"cannot start {where}: {exc}") from exc


@contextmanager
def recording() -> Iterator[list[BatchRecord]]:
    """Collect a ``BatchRecord`` for every call of ``map_jobs``/``iterate_jobs`` in the block."""
    batches: list[BatchRecord] = []
    _STATE.recorders.append(batches)
    try:
        yield batches
    finally:
        _STATE.recorders.remove(batches)


def map_jobs(
    func: Callable[[Job], Any],
    jobs: Sequence[Job],
    workers: int,
    desc: str,
    unit: str = "job",
    progress: bool = True,
) -> list[Any]:
    """``[func(job) for job in jobs]``, on ``workers`` processes when there is more than one,
    or as Ray tasks inside ``with backend("ray")``.

    ``func`` must be a module-level function (it is sent to the workers by reference). The
    results come back in the order of ``jobs``; an exception in a job is raised here (on Ray,
    after ``RAY_RETRIES`` more tries, as a ``ModeswitchError``) and the batch's jobs not
    started are dropped (a pool of the batch's own is stopped; a shared one runs on).
    """
    return list(iterate_jobs(func, jobs, workers, desc, unit, progress))


def iterate_jobs(
    func: Callable[[Job], Any],
    jobs: Sequence[Job],
    workers: int,
    desc: str,
    unit: str = "job",
    progress: bool = True,
) -> Iterator[Any]:
    """Like ``map_jobs``, yielding each result as soon as it and those before it are done."""
    submission = _submit(func, jobs, workers, desc, _FOREGROUND)
    yield from _collect(submission, len(jobs), desc, unit, progress, 0.0)


class JobBatch:
    """A batch of jobs handed to the workers now (``submit_jobs``), collected later."""

    def __init__(
        self,
        func: Callable[[Job], Any],
        jobs: Sequence[Job],
        workers: int,
        desc: str,
        unit: str = "job",
        progress: bool = True,
    ) -> None:
        self._size, self._desc, self._unit, self._progress = len(jobs), desc, unit, progress
        self._submitted_at = time.perf_counter()
        self._submission = _submit(func, jobs, workers, desc, _AHEAD)
        self._collected = False

    def results(self) -> Iterator[Any]:
        """The results in the order of the jobs, each as soon as it and those before it are
        done (once: a batch is collected by one consumer). Its jobs still waiting for a worker
        go first from now on."""
        if self._collected:
            raise ModeswitchError(f"{self._desc}: the batch's results were already collected")
        self._collected = True
        ahead = time.perf_counter() - self._submitted_at
        self._submission.promote()
        return _collect(self._submission, self._size, self._desc, self._unit, self._progress, ahead)

    def cancel(self) -> None:
        """Drop the jobs that have not started (a consumer that will not collect them)."""
        self._submission.cancel()


def submit_jobs(
    func: Callable[[Job], Any],
    jobs: Sequence[Job],
    workers: int,
    desc: str,
    unit: str = "job",
    progress: bool = True,
) -> JobBatch:
    """``map_jobs``'s batch handed to the workers now and collected later, by
    ``JobBatch.results()``: on the shared pool of ``shared_workers()`` (its jobs start on idle
    workers; those that wait let ``map_jobs``'s go first) or as Ray tasks; elsewhere it runs
    when it is collected."""
    return JobBatch(func, jobs, workers, desc, unit, progress)


@contextmanager
def shared_workers() -> Iterator[None]:
    """Inside the block, the serial backend's batches of more than one job share one pool of
    worker processes (sized by the first that asks for one; a batch that asks for another
    number of workers gets a pool of its own). Nested blocks share the outermost's."""
    if _STATE.sharing:
        yield
        return
    _STATE.sharing = True
    finished = False
    try:
        yield
        finished = True
    finally:
        pool, _STATE.pool, _STATE.sharing = _STATE.pool, None, False
        if pool is not None:
            pool.shut(finished)
        callbacks, _STATE.at_end = _STATE.at_end, []
        for callback in callbacks:
            callback()


def when_workers_stop(callback: Callable[[], None]) -> None:
    """Call ``callback`` once no worker of a shared pool can run any more: at the end of the
    outermost ``shared_workers()`` block, or now outside one (to remove the folders jobs that
    may still run write into)."""
    if _STATE.sharing:
        _STATE.at_end.append(callback)
    else:
        callback()


_FOREGROUND, _AHEAD = 0, 1  # a shared worker takes ``map_jobs``'s jobs first


class _Submission:
    """Jobs on their way: ``results(bar)`` yields (result, record) in the jobs' order."""

    def results(self, bar: Any) -> Iterator[tuple[Any, TaskRecord]]:
        raise NotImplementedError

    def cancel(self) -> None:
        """Drop the jobs not started."""

    def promote(self) -> None:
        """Let the jobs still waiting go first (their consumer waits for them now)."""


class _AtCollection(_Submission):
    """Jobs that run when collected: in this process, or on a pool of their own."""

    def __init__(self, func: Callable[[Job], Any], jobs: Sequence[Job], workers: int) -> None:
        self.func, self.jobs, self.workers = func, jobs, workers

    def results(self, bar: Any) -> Iterator[tuple[Any, TaskRecord]]:
        if self.workers <= 1 or len(self.jobs) <= 1:
            return _in_process(self.func, self.jobs, bar)
        return _on_pool(self.func, self.jobs, self.workers, bar)


def _submit(
    func: Callable[[Job], Any], jobs: Sequence[Job], workers: int, desc: str, priority: int
) -> _Submission:
    if _STATE.backend == RAY and jobs:
        return _OnRay(func, jobs, desc)
    pool = _shared_pool(workers) if workers > 1 and len(jobs) > 1 else None
    if pool is not None:
        return _OnSharedPool(pool, func, jobs, priority, desc)
    return _AtCollection(func, jobs, workers)


def _collect(
    submission: _Submission, size: int, desc: str, unit: str, progress: bool, ahead_s: float
) -> Iterator[Any]:
    bar = tqdm(total=size, desc=desc, unit=unit, disable=not progress)
    batch = BatchRecord(desc, _STATE.backend, ahead_s=ahead_s)
    start = time.perf_counter()
    results: Iterator[tuple[Any, TaskRecord]] | None = None
    try:
        results = submission.results(bar)
        for result, record in results:
            batch.tasks.append(record)
            yield result
    finally:
        if results is not None:
            results.close()  # a consumer that stopped early: stop the pool or cancel the tasks
        submission.cancel()
        bar.close()
        batch.seconds = time.perf_counter() - start
        for recorder in _STATE.recorders:
            recorder.append(batch)


def _shared_pool(workers: int) -> _WorkerPool | None:
    if not _STATE.sharing or _STATE.backend != SERIAL:
        return None
    if _STATE.pool is None:
        _STATE.pool = _WorkerPool(workers)
    return _STATE.pool if _STATE.pool.size == workers else None


class _WorkerPool:
    """Spawned worker processes (one torch thread each) kept for a ``shared_workers()``
    block. A job waits here until a worker is idle; of those waiting, the lowest priority
    number goes first, then the first submitted. A worker that dies breaks the pool: every job
    not finished then fails with ``BrokenProcessPool``, none hangs."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._executor = ProcessPoolExecutor(
            size, mp_context=multiprocessing.get_context("spawn"), initializer=one_torch_thread
        )
        self._lock = threading.Lock()
        self._waiting: list[tuple[int, int, Callable[..., Any], Any, Future[Any]]] = []
        self._running: set[Future[Any]] = set()
        self._order = itertools.count()
        self._ended: ModeswitchError | None = None  # set by ``shut``

    def submit(self, func: Callable[[Job], Any], job: Job, priority: int) -> Future[Any]:
        future: Future[Any] = Future()
        with self._lock:
            heapq.heappush(self._waiting, (priority, next(self._order), func, job, future))
            started = self._start_waiting()
        self._watch(started)
        return future

    def promote(self, futures: Sequence[Future[Any]]) -> None:
        """Give those of ``futures`` still waiting the first priority (a batch being
        collected: its consumer waits for it now)."""
        wanted = set(futures)
        with self._lock:
            self._waiting = [
                (_FOREGROUND if entry[-1] in wanted else entry[0], *entry[1:])
                for entry in self._waiting
            ]
            heapq.heapify(self._waiting)

    def _start_waiting(self) -> list[tuple[Future[Any], Future[Any]]]:
        """Hand waiting jobs to idle workers (the lock held); the callbacks that settle them
        are added after the lock is released (a job already done runs its callback at once)."""
        started = []
        while len(self._running) < self.size and self._waiting:
            *_, func, job, future = heapq.heappop(self._waiting)
            if not future.set_running_or_notify_cancel():
                continue  # cancelled while it waited
            try:
                started.append((future, self._executor.submit(_timed, func, job)))
            except Exception as exc:  # a broken or shut pool
                future.set_exception(exc)
                continue
            self._running.add(future)
        return started

    def _watch(self, started: list[tuple[Future[Any], Future[Any]]]) -> None:
        for future, in_worker in started:
            in_worker.add_done_callback(functools.partial(self._settle, future))

    def _settle(self, future: Future[Any], in_worker: Future[Any]) -> None:
        with self._lock:
            self._running.discard(future)  # before its consumer can see it done
            started = self._start_waiting()
        if not future.done():
            if self._ended is not None or in_worker.cancelled():
                future.set_exception(self._ended or ModeswitchError("the pool was shut"))
            elif in_worker.exception() is not None:
                future.set_exception(in_worker.exception())  # type: ignore[arg-type]
            else:
                future.set_result(in_worker.result())
        self._watch(started)

    def shut(self, finished: bool) -> None:
        """Close the pool at the block's end: its idle workers exit; after a failed block, or
        while jobs still run, they are stopped at once. A batch collected after this fails
        with a clear error instead of waiting for ever."""
        ended = ModeswitchError("the shared_workers() block ended before this batch was collected")
        with self._lock:
            self._ended = ended
            unfinished = [entry[-1] for entry in self._waiting] + list(self._running)
            self._waiting.clear()
            self._running.clear()
        if not (finished and not unfinished):
            # ProcessPoolExecutor cannot stop a running job itself (before Python 3.14)
            for process in list(self._executor._processes.values()):
                process.terminate()
        self._executor.shutdown(wait=True, cancel_futures=True)
        for future in unfinished:
            if not future.done():
                future.set_exception(ended)


class _OnSharedPool(_Submission):
    def __init__(
        self,
        pool: _WorkerPool,
        func: Callable[[Job], Any],
        jobs: Sequence[Job],
        priority: int,
        desc: str,
    ) -> None:
        self.pool, self.desc = pool, desc
        self.futures = [pool.submit(func, job, priority) for job in jobs]

    def promote(self) -> None:
        self.pool.promote(self.futures)

    def results(self, bar: Any) -> Iterator[tuple[Any, TaskRecord]]:
        for index, future in enumerate(self.futures):
            try:
                result, seconds, where = future.result()
            except BrokenProcessPool as exc:
                raise ModeswitchError(
                    f"{self.desc}: a worker process died (killed, out of memory or a crash in "
                    f"native code) while job {index + 1} of {len(self.futures)} was running or "
                    "waiting; the run stops"
                ) from exc
            bar.update()
            yield result, TaskRecord(index, seconds, 1, where)

    def cancel(self) -> None:
        for future in self.futures:
            future.cancel()


def _timed(func: Callable[[Job], Any], job: Job) -> tuple[Any, float, str]:
    start = time.perf_counter()
    result = func(job)
    return result, time.perf_counter() - start, f"{socket.gethostname()}:{os.getpid()}"


def _in_process(
    func: Callable[[Job], Any], jobs: Sequence[Job], bar: Any
) -> Iterator[tuple[Any, TaskRecord]]:
    for index, job in enumerate(jobs):
        result, seconds, where = _timed(func, job)
        bar.update()
        yield result, TaskRecord(index, seconds, 1, where)


def _on_pool(
    func: Callable[[Job], Any], jobs: Sequence[Job], workers: int, bar: Any
) -> Iterator[tuple[Any, TaskRecord]]:
    pool = multiprocessing.get_context("spawn").Pool(
        min(workers, len(jobs)), initializer=one_torch_thread
    )
    try:
        timed = pool.imap(functools.partial(_timed, func), jobs)
        for index, (result, seconds, where) in enumerate(timed):
            bar.update()
            yield result, TaskRecord(index, seconds, 1, where)
    except BaseException:
        pool.terminate()
        raise
    else:
        pool.close()  # a clean exit: terminating a finished pool leaks its semaphores
    finally:
        pool.join()


def _ray_task(func: Callable[[Job], Any], job: Job) -> tuple[Any, float, str]:
    """The body of every Ray task: one torch thread, then the job, timed."""
    one_torch_thread()
    return _timed(func, job)


@functools.cache
def _remote_task() -> Any:
    # Ray's own retries are off: the driver resubmits, so that every retry is reported.
    return import_ray().remote(num_cpus=1, max_retries=0, retry_exceptions=False)(_ray_task)


class _OnRay(_Submission):
    """Every job a Ray task, submitted now; the bar moves as tasks finish, the results come
    in order, a failed task is submitted again (``_retry_or_raise``)."""

    def __init__(self, func: Callable[[Job], Any], jobs: Sequence[Job], desc: str) -> None:
        self.ray, self.task = import_ray(), _remote_task()
        self.func, self.jobs, self.desc = func, jobs, desc
        self.func_ref = self.ray.put(func)
        self.attempts = [1] * len(jobs)
        self.pending = {self.task.remote(self.func_ref, job): i for i, job in enumerate(jobs)}

    def results(self, bar: Any) -> Iterator[tuple[Any, TaskRecord]]:
        ray, pending, attempts = self.ray, self.pending, self.attempts
        done: dict[int, tuple[Any, TaskRecord]] = {}
        next_index = 0
        try:
            while pending:
                (ref,), _ = ray.wait(list(pending), num_returns=1)
                index = pending.pop(ref)
                try:
                    result, seconds, where = ray.get(ref)
                except Exception as exc:
                    _retry_or_raise(exc, index, len(self.jobs), attempts, self.desc, self.func)
                    attempts[index] += 1
                    pending[self.task.remote(self.func_ref, self.jobs[index])] = index
                    continue
                done[index] = (result, TaskRecord(index, seconds, attempts[index], where))
                bar.update()
                while next_index in done:
                    yield done.pop(next_index)
                    next_index += 1
        finally:
            self.cancel()

    def cancel(self) -> None:
        for ref in self.pending:
            self.ray.cancel(ref, force=True)
        self.pending.clear()


def _retry_or_raise(
    exc: Exception,
    index: int,
    total: int,
    attempts: list[int],
    desc: str,
    func: Callable[..., Any],
) -> None:
    """Warn and return when the job may be tried again; raise when it may not: a
    ``ModeswitchError`` of the job's own (a bad input fails every time) as it is, any other
    failure after ``RAY_RETRIES`` retries as a ``ModeswitchError`` naming the job."""
    cause = getattr(exc, "cause", None) or exc
    if isinstance(cause, ModeswitchError):
        raise cause from None
    name = f"{desc}: job {index + 1} of {total} ({getattr(func, '__name__', type(func).__name__)})"
    reason = f"{type(cause).__name__}: {_first_line(cause)}"
    if attempts[index] > RAY_RETRIES:
        raise ModeswitchError(
            f"{name} failed on every one of {attempts[index]} Ray tries; the last: {reason}"
        ) from exc
    warnings.warn(
        f"{name} failed on Ray try {attempts[index]} of {RAY_RETRIES + 1} ({reason}); "
        "submitting it again",
        ModeswitchWarning,
        stacklevel=2,
    )


def _first_line(exc: BaseException) -> str:
    lines = [line for line in str(exc).splitlines() if line.strip()]
    return lines[0].strip() if lines else "no message"
