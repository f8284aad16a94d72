"""Batch solving: many (problem, method) jobs in-process, in a process pool or on Dask.

One code path for every batch user (``mrta-opt compare``, dataset builds,
studies): jobs go to the executor given, results come back as they finish.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from mrta_opt.errors import InvalidOptionError
from mrta_opt.problem import Problem, require_problem
from mrta_opt.registry import check_int
from mrta_opt.solution import Solution

__all__ = ["MAX_WORKERS", "Job", "JobResult", "exit_with_parent", "limit_threads", "run_jobs"]

#: seconds between a pool worker's checks that the process that made the pool lives
PARENT_POLL_S = 0.2
#: the most worker processes a local pool may have (``workers``): each is a whole Python
#: process with its own solver state, and more than this is a typo, not a machine
MAX_WORKERS = 1024


@dataclass(frozen=True)
class Job:
    """One solve: ``solve(problem, method, **options)``."""

    problem: Problem
    method: str
    options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        require_problem("Job", self.problem)
        if not isinstance(self.method, str):
            raise InvalidOptionError(f"Job: method must be a method name, got {self.method!r}")
        if not isinstance(self.options, Mapping):
            raise InvalidOptionError(f"Job: options must be a mapping, got {self.options!r}")
        bad = [k for k in self.options if not isinstance(k, str)]
        if bad:
            raise InvalidOptionError(
                f"Job: option names must be strings (keyword arguments of solve); got "
                f"{', '.join(repr(k) for k in bad[:5])}"
            )


@dataclass(frozen=True)
class JobResult:
    """The outcome of ``jobs[index]``: a solution, or the skip error's message."""

    index: int
    solution: Solution | None
    error: str | None = None


def limit_threads() -> None:
    """One BLAS / torch thread per worker process (the machines here have 2 cores)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _parent_alive(pid: int, first_ppid: int) -> bool:
    if os.getppid() != first_ppid:  # reparented: the parent (or forkserver) is gone
        return False
    if pid == first_ppid:
        return True
    try:  # forkserver / spawn helpers: also watch the process that made the pool
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _watch_parent(pid: int, first_ppid: int, interval: float) -> None:
    while _parent_alive(pid, first_ppid):
        time.sleep(interval)
    os._exit(70)  # the parent died (e.g. SIGKILL): nobody will read our results


def exit_with_parent(parent_pid: int, interval: float = PARENT_POLL_S) -> None:
    """Make this process exit when ``parent_pid`` dies (pool workers call it at start).

    A daemon thread checks every ``interval`` seconds whether this process
    was reparented (``os.getppid()`` changed) or ``parent_pid`` is gone, and
    then ends the process with ``os._exit``. A pool's workers otherwise
    outlive a parent killed with SIGKILL, blocked forever on their task
    queue. Portable: it needs only ``os.getppid`` and ``os.kill(pid, 0)``.

    Parameters
    ----------
    parent_pid : int
        The process that owns this worker's pool.
    interval : float
        Seconds between checks.
    """
    first_ppid = os.getppid()
    if not _parent_alive(parent_pid, first_ppid):
        os._exit(70)
    watcher = threading.Thread(
        target=_watch_parent,
        args=(parent_pid, first_ppid, interval),
        name="mrta-opt-parent-watchdog",
        daemon=True,
    )
    watcher.start()


def _pool_context() -> Any:
    """The start method of local pools: forkserver where the platform has it, else spawn."""
    import multiprocessing

    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _init_worker(parent_pid: int) -> None:
    limit_threads()
    exit_with_parent(parent_pid)


def _run(index: int, job: Job, skip: tuple[type[BaseException], ...]) -> JobResult:
    from mrta_opt.solve import solve

    try:
        return JobResult(index, solve(job.problem, job.method, **job.options))
    except skip as exc:
        return JobResult(index, None, str(exc))


def _worker(index: int, job: Job, skip: tuple[type[BaseException], ...]) -> JobResult:
    limit_threads()
    return _run(index, job, skip)


def _is_dask(executor: Any) -> bool:
    return type(executor).__module__.split(".")[0] == "distributed"


def run_jobs(
    jobs: Sequence[Job],
    *,
    executor: Any = None,
    workers: int = 1,
    skip: tuple[type[BaseException], ...] = (),
) -> Iterator[JobResult]:
    """Solve every job and yield its result as soon as it is done.

    Parameters
    ----------
    jobs : sequence of Job
        What to solve; ``JobResult.index`` refers to this sequence.
    executor : concurrent.futures.Executor or distributed.Client, optional
        Where to solve. Default: this process when ``workers <= 1``, else a
        local process pool of ``workers`` processes (one BLAS/torch thread
        each) whose workers exit when this process dies, even by SIGKILL
        (:func:`exit_with_parent`).
    workers : int
        Size of the default pool, from 1 to :data:`MAX_WORKERS` (1024).
    skip : tuple of exception types
        Errors that mark a job as skipped (``solution=None``, ``error`` set)
        instead of stopping the batch, e.g. ``ProblemTooLargeError``.

    Yields
    ------
    JobResult
        In completion order (job order when run in this process).

    Raises
    ------
    InvalidOptionError
        On the first ``next()``, before anything is solved: for ``workers``
        outside ``[1, MAX_WORKERS]``, a ``skip`` that is not a tuple of
        exception types, ``jobs`` that are not a sequence of :class:`Job`,
        or an ``executor`` of another kind.
    """
    from concurrent.futures import Executor, ProcessPoolExecutor, as_completed

    check_int("run_jobs", "workers", workers, minimum=1, maximum=MAX_WORKERS)
    if executor is not None and not (isinstance(executor, Executor) or _is_dask(executor)):
        raise InvalidOptionError(
            "run_jobs: executor must be a concurrent.futures.Executor or a distributed.Client, "
            f"got {type(executor).__name__}"
        )
    if not isinstance(skip, tuple) or not all(
        isinstance(e, type) and issubclass(e, BaseException) for e in skip
    ):
        raise InvalidOptionError(f"run_jobs: skip must be a tuple of exception types, got {skip!r}")
    if isinstance(jobs, (str, bytes)) or not isinstance(jobs, Iterable):
        raise InvalidOptionError(f"run_jobs: jobs must be a sequence of Job, got {jobs!r}")
    jobs = list(jobs)
    bad = [k for k, job in enumerate(jobs) if not isinstance(job, Job)]
    if bad:
        raise InvalidOptionError(f"run_jobs: jobs must be Job objects; entry {bad[0]} is "
                                 f"{type(jobs[bad[0]]).__name__}")  # fmt: skip
    if not jobs:
        return
    if executor is None and workers <= 1:
        for k, job in enumerate(jobs):
            yield _run(k, job, skip)
        return
    own_pool = None
    if executor is None:
        # Workers start from a fresh forkserver, not a fork of this process: a
        # forked child inherits the solvers' thread pools (HiGHS, torch's OpenMP)
        # in whatever state they are and can deadlock on its first solve; a
        # study after a milp solve in the same script hung that way.
        own_pool = ProcessPoolExecutor(
            max_workers=workers, initializer=_init_worker, initargs=(os.getpid(),),
            mp_context=_pool_context(),
        )  # fmt: skip
        executor = own_pool
    try:
        if isinstance(executor, Executor):
            futures = [executor.submit(_worker, k, job, skip) for k, job in enumerate(jobs)]
            for fut in as_completed(futures):
                yield fut.result()
        elif _is_dask(executor):
            from distributed import as_completed as dask_completed

            futures = [
                executor.submit(_worker, k, job, skip, pure=False) for k, job in enumerate(jobs)
            ]
            for fut in dask_completed(futures):
                yield fut.result()
        else:  # pragma: no cover - refused above
            raise InvalidOptionError(
                f"run_jobs: executor of type {type(executor).__name__} is not supported"
            )
    finally:
        if own_pool is not None:
            own_pool.shutdown(cancel_futures=True)
