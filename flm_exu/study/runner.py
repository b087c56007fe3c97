"""Running a list of cases: :func:`run_cases` looks each up in the cache, computes the
missing ones (in this process, on local worker processes or on a Dask cluster) with a
progress bar, and caches every result as it arrives; SIGINT and SIGTERM stop a run at once
and keep what has finished."""

from __future__ import annotations

import os
import signal
import threading
import time
from contextlib import contextmanager
from typing import Iterable

from .. import _checks
from ..results import SimulationResult
from .cache import ResultCache
from .cases import Case, _run_one
from .cores import _cpu_sample, usable_cores
from .distributed import _run_dask
from .errors import StudyInterrupted
from .summary import RunReport
from .scheduler import AdaptiveScheduler, PoolScheduler


def run_cases(cases: Iterable[Case], *, jobs: int | None = None, scheduler: str | None = None,
              cache: ResultCache | None = None, fresh: bool = False,
              progress: bool = True, connect_timeout: float = 5.0,
              worker_timeout: float = 10.0) -> RunReport:
    """Run the cases that are not in the cache; return all results.

    Each finished result is cached as it arrives, so an interrupted run (Ctrl-C, SIGTERM, a
    killed process) resumes where it stopped. A case whose worker process dies (killed, out
    of memory, crashed) fails with a message saying so; the other cases still run.

    Parameters
    ----------
    cases : iterable of Case
    jobs : int, optional
        Local worker processes; 1 runs in this process. More than the cores, or than the
        cases to compute, is capped (the cap is in ``RunReport.notes``). Default (None):
        this process runs each model's first cases (imports, the numba compile, the first
        CMS basis: once, before any worker) and every cheap case, and starts workers only on
        idle cores for dear cases worth more than their start (see
        :class:`~flm_exu.study.scheduler.AdaptiveScheduler`). With
        an idle core, the models' one-off preparations (the CMS bases, by the model modules'
        ``preparation`` / ``prepare`` hooks) worth more than that go to one worker started
        at once, the dearest group first, while this process runs the other cases and
        takes the cheapest groups itself when nothing else is left (see
        :mod:`flm_exu.study.preparations`).
        Measured, ``flm-study run paper`` (48 cases, 36 to compute), 2 shared cores under a
        load average of 3.5-9, best of 2 interleaved rounds, wall [CPU] s: from empty result,
        basis and numba caches ``--jobs 1`` 25.0 [22.6], ``--jobs 2`` 27.8 [29.4], default
        28.4 [25.1] (it started no worker: the same work as ``--jobs 1``); with a warm numba
        cache 21.9 [21.5], 25.5 [30.7] and 24.7 [20.4]. Before this rule (same
        rounds) ``--jobs 1`` took 33.6 [32.1] and ``--jobs 2`` 39.5 [49.4]: each worker
        compiled numba again. A worker forced on the paper study under that load made it
        1.5-1.7x slower, hence the idle-core rule (see :class:`AdaptiveScheduler`).
        With the CMS bases prepared in a worker and built 26-34 % cheaper
        (2026-12-20, load average 1.6-1.9, 2 interleaved rounds, the CLI from empty caches):
        default 20.0 and 17.9 s [28.3, 26.6 s CPU] against 28.3 and 25.3 s [30.4, 26.8] at
        448a27c; at load 2-4.3 (no idle core, so no worker) 24.3 and 28.0 s against
        27.6 and 33.4 s with ``--jobs 1``.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:8786``) to run the cases on
        instead of local processes.
    cache : ResultCache, str or path-like, optional
        Where results are stored: a cache, or a folder (``ResultCache(folder)``); default
        ``default_cache_dir() / "results"``.
    fresh : bool
        Recompute every case, ignoring (and replacing) cached results.
    progress : bool
        Show a progress bar (cases done, time left).
    connect_timeout : float
        Seconds to wait for the Dask scheduler to answer [s].
    worker_timeout : float
        Seconds to wait for the Dask scheduler to have at least one worker [s].

    Raises
    ------
    StudyError
        Before any case is simulated: the cache folder cannot be written, the scheduler
        cannot be reached or has no worker.
    StudyInterrupted
        SIGTERM (or SIGINT, as ``KeyboardInterrupt``) stopped the run; the workers are
        stopped within about a second and the finished cases are cached.
    """
    start, start_cpu = time.perf_counter(), _cpu_sample()
    if jobs is not None:
        jobs = _checks.integer("run_cases", "jobs", jobs, low=1)
    for name, value in (("connect_timeout", connect_timeout), ("worker_timeout", worker_timeout)):
        _checks.real("run_cases", name, value, low=0.0, low_open=True, unit="s")
    cases = list(cases)
    if cache is None:
        cache = ResultCache()
    elif isinstance(cache, (str, os.PathLike)):
        cache = ResultCache(cache)           # a folder of results
    elif not isinstance(cache, ResultCache):
        raise TypeError(f"run_cases: cache must be a ResultCache, a folder path or None, got "
                        f"{type(cache).__name__}")
    report = RunReport(cases=cases, results={})
    todo: dict[str, Case] = {}
    # the check each key is expected to fail: such a failure is cached like a success
    # (a failure that may not recur, a solver's or another check's, is not)
    expect = {}
    for case in cases:
        if case.expected_failure:
            expect.setdefault(case.key(), case.expected_failure)

    def as_expected(key: str, result: SimulationResult) -> bool:
        return (not result.success and key in expect
                and result.stats.get("failed_check") == expect[key])

    for case in cases:
        key = case.key()
        if key in report.results or key in todo:
            continue
        stored, reason = (None, "") if fresh else cache.lookup(key, case)
        if reason:
            report.notes.append(f"cache file not used, recomputed: {reason}")
        if stored is not None and (stored.success or as_expected(key, stored)):
            report.results[key] = stored
            report.cached.append(key)
            if not stored.success:
                report.failures.append((case, stored.message))
        else:
            todo[key] = case
    if not todo:
        report.wall_time = time.perf_counter() - start
        return report
    cache.check_writable()          # before any work, not after it
    cache_error: list[str] = []

    def finish(key: str, result: SimulationResult | None, message: str) -> None:
        if result is None:
            report.failures.append((todo[key], message))
            return
        report.results[key] = result
        report.computed.append(key)
        if not result.success:
            report.failures.append((todo[key], result.message))
            if not as_expected(key, result):
                return                 # a failed run is not cached: it is retried next time
        try:
            cache.save(key, result, todo[key])
        except OSError as exc:         # e.g. disk full: keep the result, say it is not cached
            if not cache_error:
                cache_error.append(str(exc))
                report.notes.append(f"results could not be cached in {cache.folder} ({exc})")

    cores = usable_cores()
    if jobs is not None and jobs > cores and not scheduler:
        report.notes.append(f"jobs={jobs} capped at {cores}, the number of cores")
    n_workers = min(jobs or cores, cores, len(todo))

    bar = _progress_bar(len(todo), progress)
    try:
        with _sigterm_raises():
            if scheduler:
                _run_dask(todo, finish, bar, scheduler, connect_timeout, worker_timeout)
            elif jobs is None and n_workers > 1:
                AdaptiveScheduler(todo, finish, bar, n_workers - 1, report, cores,
                                  start_cpu).run()
            elif n_workers <= 1:
                for key, case in todo.items():
                    finish(key, *_run_one(case))
                    bar.update(1)
            else:
                PoolScheduler(todo, finish, bar, n_workers).run()
                report.in_workers = [k for k in todo if k in report.results]
                report.workers_started = n_workers
    finally:
        bar.close()
        report.wall_time = time.perf_counter() - start
    return report


@contextmanager
def _sigterm_raises():
    """SIGTERM raises :class:`StudyInterrupted` (as Ctrl-C raises KeyboardInterrupt), so
    that the workers are stopped and the finished results kept (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise StudyInterrupted(signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _progress_bar(total: int, enabled: bool):
    if not enabled or total == 0:   # tqdm.auto warns in a notebook without ipywidgets
        from tqdm import tqdm
    else:
        from tqdm.auto import tqdm

    return tqdm(total=total, disable=not enabled or total == 0, unit="case",
                desc="simulating", dynamic_ncols=True)

