"""Independent jobs on worker processes, in order, with a progress bar.

One torch thread per worker: on a small machine two single-threaded processes train two models
faster than one process with two threads (measured in docs/benchmarks.md). Workers are spawned,
not forked: a forked child of a process that has run torch's thread pool can hang.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from tqdm.auto import tqdm

Job = TypeVar("Job")


def one_torch_thread() -> None:
    import torch

    torch.set_num_threads(1)


def map_jobs(
    func: Callable[[Job], Any],
    jobs: Sequence[Job],
    workers: int,
    desc: str,
    unit: str = "job",
    progress: bool = True,
) -> list[Any]:
    """``[func(job) for job in jobs]``, on ``workers`` processes when there is more than one.

    ``func`` must be a module-level function (it is sent to the workers by reference). The
    results come back in the order of ``jobs``; an exception in a job stops the pool and is
    raised here.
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
    bar = tqdm(total=len(jobs), desc=desc, unit=unit, disable=not progress)
    try:
        if workers <= 1 or len(jobs) <= 1:
            for job in jobs:
                yield func(job)
                bar.update()
            return
        pool = multiprocessing.get_context("spawn").Pool(
            min(workers, len(jobs)), initializer=one_torch_thread
        )
        try:
            for result in pool.imap(func, jobs):
                yield result
                bar.update()
        except BaseException:
            pool.terminate()
            raise
        else:
            pool.close()  # a clean exit: terminating a finished pool leaks its semaphores
        finally:
            pool.join()
    finally:
        bar.close()
